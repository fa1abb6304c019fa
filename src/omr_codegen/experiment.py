"""Experiment design for identification (issue 21, item 4): the motor voltages a robot
replays so that its log determines eq. 1 (``omr-codegen identify --design-experiment``).

One function, :func:`design_experiment`, takes the derived model, the robot, u_max and
T_s, a duration and an arena, and returns an :class:`Experiment`: a voltage sequence
(``experiment.csv``: ``t, u1..uN``, each row held until the next, what firmware
replays) and the same sequence as an open-loop scenario (``experiment.toml``,
:mod:`omr_codegen.openloop`) that ``omr-codegen simulate`` runs through the plant FMU.

What is chosen, and why:

- **The band comes from the robot's own time constants.** Each body channel of eq. 1
  at rest is ``M(0) nudot + D(0) nu = B(0) u``: its poles are the eigenvalues of
  ``M(0)^-1 D(0)`` (:func:`channel_poles`; 45.5 and 47.1 1/s for the paper's robot). Below
  a pole the response measures D, above it M: the band runs from the slowest pole's
  corner over :data:`BELOW` to the fastest's times :data:`ABOVE`, capped at half the
  bandwidth of ``identify``'s state-variable filter (content above it is filtered
  out before the fit).
- **A multisine, one set of lines per motor.** The lines lie on a grid of ``1/P``
  (``P`` the longest period at most :data:`MAX_PERIOD` that divides the duration) and
  are dealt out to the motors in turn, so no two motors share a frequency: over the
  whole log each channel has zero mean and the channels are uncorrelated (exactly, up
  to rounding). Schroeder phases keep each channel's crest factor low; each channel
  is scaled to peak at the same amplitude, at most :data:`AMPLITUDE` of u_max (the
  log is refused by ``identify`` when a voltage reaches u_max: the driver clips).
- **The robot stays in the arena.** The sequence is simulated on the nominal robot
  from rest at the arena's centre (the plant's own RK4 equations, :func:`lower.plant_rk4`,
  no friction); while the footprint (a circle through the farthest contact point)
  leaves the arena, the amplitude is scaled by the ratio of the room to the excursion
  (times 0.95, up to :data:`SCALINGS` times). An arena too small for
  :data:`MIN_AMPLITUDE` of u_max is refused. The design's record says the amplitude,
  the band, the poles and the pose's extent.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from omr_codegen.errors import ConfigError
from omr_codegen.spec import RobotSpec

__all__ = ["Experiment", "design_experiment", "channel_poles", "parse_arena", "multisine", "simulate_pose",
           "AMPLITUDE", "MIN_AMPLITUDE", "BELOW", "ABOVE", "MAX_PERIOD", "DEFAULT_ARENA", "VOLTAGES_CSV",
           "SCENARIO_TOML"]

#: The largest amplitude, as a fraction of u_max (headroom below the driver's clip).
AMPLITUDE = 0.9

#: The smallest amplitude an arena may force, as a fraction of u_max: below it the
#: log's signal is too small beside Coulomb friction and the encoders' quantisation.
MIN_AMPLITUDE = 0.1

#: The band's lower edge: the slowest channel pole's corner frequency over this.
BELOW = 5.0

#: The band's upper edge: the fastest channel pole's corner frequency times this.
ABOVE = 2.0

#: The longest period of the multisine, s (its line spacing is at least 1 / this).
MAX_PERIOD = 20.0

#: How many times the amplitude is scaled down to fit the arena before giving up.
SCALINGS = 12

#: The default arena, metres (``--arena``).
DEFAULT_ARENA = "4x4"

#: The file names the design writes.
VOLTAGES_CSV = "experiment.csv"
SCENARIO_TOML = "experiment.toml"

_ARENA = re.compile(r"([0-9]+(?:\.[0-9]*)?|\.[0-9]+)[xX]([0-9]+(?:\.[0-9]*)?|\.[0-9]+)")


def parse_arena(text: str) -> tuple[float, float]:
    """``--arena WxH`` (metres, such as ``4x4`` or ``3.5x6``) as ``(W, H)``; raises
    :class:`ConfigError` for anything else or a side that is not positive and finite."""
    m = _ARENA.fullmatch(text.strip())
    sides = (float(m.group(1)), float(m.group(2))) if m else (0.0, 0.0)
    if not m or not all(math.isfinite(s) and 0 < s <= 1e4 for s in sides):
        raise ConfigError("--arena", text[:40], "WxH in metres, two numbers > 0 and <= 10000 (such as 4x4)")
    return sides


def channel_poles(model: Any, robot: RobotSpec) -> np.ndarray:
    """The poles of eq. 1's body channels at rest, 1/s, ascending: the eigenvalues of
    ``M(0)^-1 D(0)`` of ``model`` (derived for ``robot``) at ``robot``'s values."""
    import sympy as sp

    from omr_codegen.model import Q, substitutions

    subs = substitutions(robot)
    M = np.array(sp.Matrix(model.M).subs(Q[2], 0).subs(subs).evalf(30).tolist(), dtype=float)
    D = np.array(sp.Matrix(model.D).subs(Q[2], 0).subs(subs).evalf(30).tolist(), dtype=float)
    return np.sort(np.real(np.linalg.eigvals(np.linalg.solve(M, D))))


def multisine(n: int, T_s: float, count: int, band: tuple[float, float], spacing: float) -> tuple[np.ndarray,
                                                                                                   list[list[float]]]:
    """``count`` multisines of ``n`` samples at ``T_s``, each peaking at 1: the grid
    ``k * spacing`` (Hz) inside ``band`` dealt out to the channels in turn (channel i
    the lines i, i + count, ...), equal amplitudes, Schroeder phases. Returns ``(u, lines)``:
    ``u`` (n x count) and each channel's frequencies. Raises :class:`ConfigError` when
    the band holds fewer than two lines a channel."""
    first, last = math.ceil(band[0] / spacing - 1e-9), math.floor(band[1] / spacing + 1e-9)
    grid = np.arange(max(first, 1), last + 1) * spacing
    if len(grid) < 2 * count:
        raise ConfigError("--duration", round(n * T_s, 9), f"a duration whose line spacing ({spacing:g} Hz) puts at "
                          f"least two lines a motor in the band {band[0]:.3g}-{band[1]:.3g} Hz")
    t = np.arange(n) * T_s
    u = np.zeros((n, count))
    lines = []
    for i in range(count):
        freqs = grid[i::count]
        K = len(freqs)
        phases = -np.pi * np.arange(1, K + 1) * np.arange(K) / K
        u[:, i] = np.cos(2 * np.pi * np.outer(t, freqs) + phases).sum(axis=1)
        u[:, i] /= np.abs(u[:, i]).max()
        lines.append([float(f) for f in freqs])
    return u, lines


def _plant_values(robot: RobotSpec, u_max: float) -> tuple[list[str], np.ndarray]:
    """The plant kernel's parameter names and values for ``robot`` with the plant FMU's
    defaults (no friction, no payload) and ``u_max``."""
    from omr_codegen.fmu import plant_spec
    from omr_codegen.lower import plant_parameters, plant_start_values

    values = {v.name: float(v.start) for v in plant_spec(robot).variables if v.causality == "parameter"}
    values.update(plant_start_values(robot))
    values.update(u_max=u_max, tau_coulomb=0.0, c_roll=0.0, u_deadband=0.0, payload_mass=0.0, payload_inertia=0.0)
    names = list(plant_parameters(robot.wheel_count))
    return names, np.array([values[k] for k in names])


def simulate_pose(model: Any, robot: RobotSpec, u: np.ndarray, T_s: float, u_max: float) -> np.ndarray:
    """The nominal robot's pose (n + 1 x 3: x, y, theta) from rest at the origin, each
    row of ``u`` (n x N, V) held over ``T_s``: the plant's RK4 step
    (:func:`omr_codegen.lower.plant_rk4`, the plant FMU's equations) at steps of at
    most the FMU's 1 ms, no friction."""
    import casadi as ca

    from omr_codegen.lower import plant_rk4, plant_state_size
    from omr_codegen.scenarios import H_MAX

    _, p = _plant_values(robot, u_max)
    rk4 = plant_rk4(model)
    substeps = max(1, math.ceil(T_s / H_MAX - 1e-9))
    h = T_s / substeps
    x = ca.SX.sym("x", plant_state_size(robot.wheel_count))
    v = ca.SX.sym("u", robot.wheel_count)
    nxt = x
    for _ in range(substeps):
        nxt = rk4(nxt, v, ca.DM(p), 0, h)
    step = ca.Function("sample", [x, v], [nxt])
    states = step.mapaccum("run", len(u))(ca.DM.zeros(x.numel()), ca.DM(np.ascontiguousarray(u.T)))
    out = np.zeros((len(u) + 1, 3))
    out[1:] = np.array(states).T[:, :3]
    return out


def _footprint(robot: RobotSpec) -> float:
    """The radius of the robot's footprint, m: its farthest contact point from the centre."""
    from omr_codegen.lower import plant_start_values

    start = plant_start_values(robot)
    return max(math.hypot(start[f"wheel{i}_x"], start[f"wheel{i}_y"]) for i in range(1, robot.wheel_count + 1))


@dataclass(frozen=True)
class Experiment:
    """A designed experiment: ``u`` (n x N, V) at ``T_s`` (s), row k held over
    ``[k T_s, (k + 1) T_s)``; ``band`` (Hz) and ``lines`` (each motor's frequencies);
    ``poles`` (1/s) the channel poles the band came from; ``amplitude`` (V) each
    channel's peak and ``u_max`` (V); ``arena`` (m, W x H) and ``footprint`` (m); ``extent``
    the nominal simulation's ``(x_min, x_max, y_min, y_max)`` (m, centre of the robot)
    and ``scalings`` how often the amplitude was scaled down to fit; ``robot_sha256``
    the robot's digest."""

    u: np.ndarray
    T_s: float
    band: tuple[float, float]
    lines: list[list[float]]
    poles: tuple[float, ...]
    amplitude: float
    u_max: float
    arena: tuple[float, float]
    footprint: float
    extent: tuple[float, float, float, float]
    scalings: int
    robot_sha256: str

    @property
    def duration(self) -> float:
        return round(len(self.u) * self.T_s, 9)

    def csv_text(self) -> str:
        """``experiment.csv``: the header ``t,u1..uN``, a row per sample (t to 1 ns, the
        voltages to 1 uV)."""
        count = self.u.shape[1]
        rows = [",".join(["t", *(f"u{i}" for i in range(1, count + 1))])]
        for k, row in enumerate(self.u):
            rows.append(",".join([f"{k * self.T_s:.9g}", *(f"{v:.6f}" for v in row)]))
        return "\n".join(rows) + "\n"

    def scenario_toml(self, csv_name: str = VOLTAGES_CSV) -> str:
        """``experiment.toml``: the open-loop scenario (:mod:`omr_codegen.openloop`) that
        replays ``csv_name`` on the plant from rest, friction off (edit ``[plant]`` to
        put in estimates), with the design in its comments."""
        from omr_codegen import __version__
        from omr_codegen.identify import HELD_SMOOTHING

        lo, hi = self.band
        x0, x1, y0, y1 = self.extent
        lines = [
            f"# Designed by omr-codegen {__version__} identify --design-experiment (issue 21): an open-loop",
            "# scenario (voltages in, no controller); `omr-codegen simulate --scenario THIS_FILE --out DIR` writes the",
            "# log `omr-codegen identify --log` reads.",
            f"# robot sha256: {self.robot_sha256}",
            f"# channel poles of M(0)^-1 D(0): {', '.join(f'{p:.4g}' for p in self.poles)} 1/s",
            f"# band {lo:.4g}-{hi:.4g} Hz, {sum(map(len, self.lines))} lines on a "
            f"{(self.lines[0][1] - self.lines[0][0]) / len(self.lines):.4g} Hz grid dealt out to the {len(self.lines)} "
            "motors in turn (no two share one: uncorrelated, zero mean)",
            f"# amplitude {self.amplitude:.4g} V of u_max = {self.u_max:g} V, scaled down {self.scalings} time(s) to fit "
            f"the {self.arena[0]:g} x {self.arena[1]:g} m arena",
            f"# nominal robot from the centre: x {x0:.3f} .. {x1:.3f} m, y {y0:.3f} .. {y1:.3f} m (footprint radius "
            f"{self.footprint:.3f} m)",
            "",
            'kind = "open-loop"',
            f"duration = {self.duration!r}",
            "",
            "[input]",
            f'csv = "{csv_name}"',
            "",
            "[initial]",
            "x0 = 0.0",
            "y0 = 0.0",
            "theta0 = 0.0",
            "",
            "[plant]",
            "tau_coulomb = 0.0",
            f"omega_coulomb = {HELD_SMOOTHING['omega_coulomb']!r}",
            "c_roll = 0.0",
            f"v_roll = {HELD_SMOOTHING['v_roll']!r}",
            "u_deadband = 0.0",
        ]
        return "\n".join(lines) + "\n"

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready record of the design (not the voltages)."""
        return {"T_s": self.T_s, "duration": self.duration, "samples": len(self.u), "band_hz": list(self.band),
                "lines_hz": self.lines, "channel_poles": list(self.poles), "amplitude": self.amplitude,
                "u_max": self.u_max, "arena": list(self.arena), "footprint": self.footprint,
                "extent": dict(zip(("x_min", "x_max", "y_min", "y_max"), self.extent)), "scalings": self.scalings,
                "robot_sha256": self.robot_sha256}


def design_experiment(model: Any, robot: RobotSpec, u_max: float, T_s: float, duration: float,
                      arena: tuple[float, float]) -> Experiment:
    """Design the experiment for ``robot`` (``model`` derived for it) whose drivers clip
    at ``u_max`` (V), sampled at ``T_s`` (s), ``duration`` s long, in an ``arena`` of
    W x H metres (see the module docstring for each choice).

    Returns an :class:`Experiment`. Raises :class:`ConfigError` for a duration that
    gives a log ``identify`` would refuse as too short or too few lines in the band, and
    for an arena the robot cannot stay in at :data:`MIN_AMPLITUDE` of u_max.
    """
    from omr_codegen.cosim import MAX_SAMPLES
    from omr_codegen.identify import FILTER_FRACTION, MIN_SAMPLES

    from omr_codegen.scenarios import MAX_DURATION

    if not (math.isfinite(duration) and 0 < duration <= MAX_DURATION):
        raise ConfigError("--duration", duration, f"a duration > 0 and <= {MAX_DURATION:g} s")
    n = int(round(duration / T_s))
    if n < MIN_SAMPLES:
        raise ConfigError("--duration", duration, f"at least {MIN_SAMPLES * T_s:g} s ({MIN_SAMPLES} samples of T_s = "
                          f"{T_s:g} s: what identify needs)")
    if n > MAX_SAMPLES:
        raise ConfigError("--duration", duration, f"at most {MAX_SAMPLES * T_s:g} s ({MAX_SAMPLES:,} samples of "
                          f"T_s = {T_s:g} s, the co-simulation's bound)")
    footprint = _footprint(robot)
    if min(arena) <= 2 * footprint:
        raise ConfigError("--arena", f"{arena[0]:g}x{arena[1]:g}", f"an arena wider than the robot's footprint "
                          f"({2 * footprint:.3g} m across)")
    poles = channel_poles(model, robot)
    if not np.all(np.isfinite(poles)) or poles[0] <= 0:
        raise ConfigError("robot", robot.digest()[:12], "a robot whose channels are damped (M(0)^-1 D(0) has "
                          "eigenvalues > 0)")
    w_filter = FILTER_FRACTION * math.pi / T_s  # identify's state-variable filter, rad/s
    lo = poles[0] / (2 * math.pi) / BELOW
    hi = min(poles[-1] / (2 * math.pi) * ABOVE, 0.5 * w_filter / (2 * math.pi))
    total = n * T_s
    periods = math.ceil(total / MAX_PERIOD - 1e-9)
    spacing = periods / total
    shape, lines = multisine(n, T_s, robot.wheel_count, (lo, hi), spacing)
    room = np.array(arena) / 2 - footprint
    amplitude = AMPLITUDE * u_max
    scalings = 0
    while True:
        pose = simulate_pose(model, robot, amplitude * shape, T_s, u_max)
        excursion = max(np.abs(pose[:, 0]).max() / room[0], np.abs(pose[:, 1]).max() / room[1])
        if excursion <= 1.0:
            break
        if scalings == SCALINGS or amplitude * 0.95 / excursion < MIN_AMPLITUDE * u_max:
            raise ConfigError("--arena", f"{arena[0]:g}x{arena[1]:g}", f"an arena the robot stays in at "
                              f"{MIN_AMPLITUDE:.0%} of u_max or more: at {amplitude:.3g} V its centre reaches "
                              f"{np.abs(pose[:, 0]).max():.3g} m in x and {np.abs(pose[:, 1]).max():.3g} m in y "
                              f"(footprint radius {footprint:.3g} m); give a larger arena or a shorter --duration")
        amplitude *= 0.95 / excursion
        scalings += 1
    extent = (float(pose[:, 0].min()), float(pose[:, 0].max()), float(pose[:, 1].min()), float(pose[:, 1].max()))
    return Experiment(u=amplitude * shape, T_s=T_s, band=(float(lo), float(hi)), lines=lines,
                      poles=tuple(float(p) for p in poles), amplitude=float(amplitude), u_max=u_max,
                      arena=arena, footprint=footprint, extent=extent, scalings=scalings,
                      robot_sha256=robot.digest())
