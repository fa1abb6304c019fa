"""The paper's experiments: reference trajectories with their derivatives, and the
shipped scenarios (``data/scenarios/*.toml``) that also carry the plant's unmodeled
effects, the payload and the metric windows.

One module owns the references so the controllers, the co-simulation master, the
example data and the tests all see the same signals. The built-in references
(:class:`Reference`) are a planar path ``(x_d, y_d)`` made of sinusoids plus a heading
that is held at zero and then ramps: ``theta_d = 0`` for ``t < t_rotate``,
``rate (t - t_rotate)`` after. Any other path is a :class:`SplineReference`: timed
poses from a CSV file or the scenario's ``waypoints``, through which SciPy's cubic
spline passes with continuous velocity and acceleration.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from omr_codegen.errors import ConfigError
from omr_codegen.sensing import PERFECT, Sensing, load_sensing
from omr_codegen.spec import Written, number, read_input_text, read_toml, refuse_unknown


@dataclass(frozen=True)
class Reference:
    """``x_d = ax cos(wx t)``, ``y_d = ay sin(wy t)``, heading held then ramped.

    Lengths in m, frequencies in rad/s, ``t_rotate`` in s, ``rate`` in rad/s.
    """

    ax: float
    wx: float
    ay: float
    wy: float
    t_rotate: float
    rate: float

    def __call__(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_d, dq_d, ddq_d)`` at time(s) ``t``; each has a leading axis of 3."""
        t = np.asarray(t, dtype=float)
        ramp = t >= self.t_rotate
        q = np.stack([self.ax * np.cos(self.wx * t), self.ay * np.sin(self.wy * t),
                      np.where(ramp, self.rate * (t - self.t_rotate), 0.0)])
        dq = np.stack([-self.ax * self.wx * np.sin(self.wx * t), self.ay * self.wy * np.cos(self.wy * t),
                       np.where(ramp, self.rate, 0.0)])
        ddq = np.stack([-self.ax * self.wx**2 * np.cos(self.wx * t), -self.ay * self.wy**2 * np.sin(self.wy * t),
                        np.zeros_like(t)])
        return q, dq, ddq


#: A spline reference's end conditions (``scipy.interpolate.CubicSpline``'s ``bc_type``):
#: ``clamped`` starts and ends at rest (zero velocity), ``natural`` with zero acceleration.
SPLINE_ENDS = ("clamped", "natural")

#: Most poses a spline reference may have.
MAX_POSES = 1_000_000


@dataclass(frozen=True)
class SplineReference:
    """A reference through timed poses ``(t_i, x_i, y_i, theta_i)``: a cubic spline per
    coordinate (``scipy.interpolate.CubicSpline``, ``ends`` one of :data:`SPLINE_ENDS`),
    so the pose, velocity and acceleration are continuous between the first and the
    last time and the pose passes through every given one. Headings are unwrapped
    first (a heading given in (-pi, pi] turns smoothly). Before the first time and
    after the last the first or last pose is held (velocity and acceleration 0; with
    ``natural`` ends the velocity then jumps to 0). Times in s, lengths in m, angles in rad.
    """

    times: tuple[float, ...]
    poses: tuple[tuple[float, float, float], ...]
    ends: str = "clamped"
    source: str = field(default="", compare=False)
    warnings: tuple[str, ...] = field(default=(), compare=False)

    @cached_property
    def _spline(self):
        import warnings

        from scipy.interpolate import CubicSpline

        q = np.array(self.poses, dtype=float)
        q[:, 2] = np.unwrap(q[:, 2])
        # Poses 1e-300 s apart overflow the solve: that spline is refused by
        # :func:`spline_extremes`'s caller with a reason, not with SciPy's warnings.
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            return CubicSpline(np.array(self.times), q, axis=0, bc_type=self.ends)

    def extremes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The spline's exact extremes between the first and the last pose, per
        coordinate (x, y, theta): ``(low, high, rate, acceleration)``, the least and
        the greatest value, and the largest magnitude of the first and the second
        derivative, each an array of 3 (non-finite where the spline is). Each piece
        is a cubic: its extremes lie at the piece's ends or where its derivative is
        zero, so they are found exactly, not by sampling."""
        c = self._spline.c  # (4, pieces, 3): coefficients of s^3, s^2, s, 1 on [0, h]
        h = np.diff(np.array(self.times))[:, None] * np.ones((1, 3))
        with np.errstate(all="ignore"):
            a, b, v, q0 = c
            ends = [q0, ((a * h + b) * h + v) * h + q0]
            candidates = list(ends)
            disc = b * b - 3 * a * v  # roots of 3a s^2 + 2b s + v
            root = np.sqrt(np.where(disc >= 0, disc, np.nan))
            for sign in (1.0, -1.0):
                s = np.where(a != 0, (-b + sign * root) / (3 * a), np.where(b != 0, -v / (2 * b), np.nan))
                inside = (s > 0) & (s < h)
                candidates.append(np.where(inside, ((a * s + b) * s + v) * s + q0, q0))
            vals = np.stack(candidates)
            rates = [v, (3 * a * h + 2 * b) * h + v]
            s = np.where(a != 0, -b / (3 * a), np.nan)
            rates.append(np.where((s > 0) & (s < h), (3 * a * s + 2 * b) * s + v, v))
            accelerations = np.stack([2 * b, 6 * a * h + 2 * b])
            low, high = vals.min(axis=(0, 1)), vals.max(axis=(0, 1))
            rate = np.abs(np.stack(rates)).max(axis=(0, 1))
            acceleration = np.abs(accelerations).max(axis=(0, 1))
        finite = np.isfinite(c).all(axis=(0, 1))
        return tuple(np.where(finite, x, np.nan) for x in (low, high, rate, acceleration))  # type: ignore[return-value]

    def __call__(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_d, dq_d, ddq_d)`` at time(s) ``t``; each has a leading axis of 3."""
        t = np.asarray(t, dtype=float)
        sp = self._spline
        tc = np.clip(t, self.times[0], self.times[-1])
        inside = ((t >= self.times[0]) & (t <= self.times[-1]))[..., None]
        q, dq, ddq = sp(tc), np.where(inside, sp(tc, 1), 0.0), np.where(inside, sp(tc, 2), 0.0)
        return np.moveaxis(q, -1, 0), np.moveaxis(dq, -1, 0), np.moveaxis(ddq, -1, 0)


@dataclass(frozen=True)
class Scenario:
    """A shipped or user-supplied experiment: reference, duration, initial posture, the
    plant's unmodeled effects, an optional payload and named metric windows."""

    name: str
    duration: float
    reference: Reference
    initial: dict[str, float]
    plant: dict[str, float]
    payload: dict[str, float] | None
    windows: tuple[tuple[str, float, float], ...]
    warnings: tuple[str, ...] = ()
    where: str = ""
    sensing: Sensing = PERFECT

    def plant_parameters(self, payload: bool = True) -> dict[str, float]:
        """Start values for the plant FMU: initial posture, effects, and the payload."""
        params = {**self.initial, **self.plant}
        if payload and self.payload:
            params.update(payload_mass=self.payload["mass"], payload_inertia=self.payload["inertia"],
                          payload_time=self.payload["time"])
        return params

    def all_windows(self) -> list[tuple[str, float, float]]:
        """The whole run first, then the scenario's named windows."""
        return [("whole run", 0.0, self.duration), *self.windows]

    def digest(self) -> str:
        """SHA-256 of everything that shapes a run of this scenario, as loaded (so the
        same experiment written in two files, or through two paths, has one digest, and
        an edit to a spline's CSV changes it): not where it was read from."""
        import dataclasses
        import hashlib
        import json

        content = dataclasses.asdict(self)
        for key in ("where", "warnings"):
            content.pop(key)
        if isinstance(self.reference, SplineReference):
            content["reference"] = {"times": self.reference.times, "poses": self.reference.poses,
                                    "ends": self.reference.ends}
        blob = json.dumps(content, sort_keys=True, separators=(",", ":"), default=repr)
        return hashlib.sha256(blob.encode()).hexdigest()


SHIPPED = ("circle", "lemniscate")


def names_a_file(name: str | Path) -> bool:
    """The one rule between a shipped scenario's (or study's) name and a file: a
    :class:`~pathlib.Path`, or text with a path separator or ending in ``.toml``, names
    a file; anything else is a bare name, which only a shipped one answers to (never a
    file or directory of that name in the working directory)."""
    import os

    if isinstance(name, Path):
        return True
    return "/" in name or os.sep in name or bool(os.altsep and os.altsep in name) or name.endswith(".toml")


def file_or_name(what: str, shipped: Sequence[str], name: str) -> str:
    """What a refused bare ``name`` (see :func:`names_a_file`) was expected to be: one of
    the ``shipped`` ``what``s, or a file, with how to name one called ``name``."""
    return (f"a shipped {what} ({', '.join(shipped)}) or a {what} file: a path with a '/' or a name ending in "
            f".toml" + (f" (./{name} for the file of that name)" if name else ""))

#: Longest scenario accepted, s (the co-simulation also bounds its sample count).
MAX_DURATION = 1e5

#: Largest magnitude of any other scenario value (m, s, rad, N m, kg ...): the
#: controllers' input limit (OMR_INPUT_LIMIT), beyond any real experiment.
MAX_MAGNITUDE = 1e6

_SPLINE_KEYS = {"csv", "waypoints", "ends"}

#: A metric window's name (``[windows]``); "whole run" is every run's own.
WINDOW_NAME = r"[A-Za-z0-9_][A-Za-z0-9_ .+-]{0,39}"

#: Keys a scenario may leave out: ``[plant] h_max``, the plant's largest RK4 step (s;
#: the plant FMU's default, 1 ms, when absent), for a stiff robot (:func:`check_plant_step`).
_OPTIONAL = {"h_max"}

#: The largest ``h_max`` the plant FMU accepts, s (its start value, and its maximum).
H_MAX = 1e-3

_SECTIONS = {
    "reference": {"ax", "x_period", "ay", "y_period", "t_rotate", "rate"},
    "initial": {"x0", "y0", "theta0"},
    "plant": {"tau_coulomb", "omega_coulomb", "c_roll", "v_roll", "u_deadband", "h_max"},
    "payload": {"mass", "inertia", "time"},
}


def section_numbers(sub: dict, section: str, keys, where: str) -> dict[str, float]:
    """The numbers of one section table of a scenario file (``[initial]``, ``[plant]``,
    ...): unknown keys refused, each of ``keys`` within its :func:`scenario_bounds`, an
    optional one left out when the file leaves it out. Raises :class:`ConfigError` naming
    ``section.key``."""
    refuse_unknown(sub, keys, where, f"{section}.")
    out = {}
    for key in sorted(keys):
        if key in _OPTIONAL and key not in sub:
            continue
        minimum, strict, maximum = scenario_bounds(section, key)
        out[key] = number(sub, key, where, minimum=minimum, strict=strict, prefix=f"{section}.", maximum=maximum)
    return out


def scenario_bounds(section: str, key: str) -> tuple[float, bool, float]:
    """The range a scenario accepts for ``[section] key`` (a key of :data:`_SECTIONS`):
    ``(minimum, strict, maximum)``, the value ``> minimum`` (``>=`` when not ``strict``)
    and ``<= maximum``. The loader and the JSON Schema (:mod:`omr_codegen.schema`) read it."""
    if key == "h_max":
        return 0.0, True, H_MAX
    signed = section == "initial" or key == "t_rotate" or key == "rate"
    positive = key in ("x_period", "y_period", "omega_coulomb", "v_roll", "ax", "ay")
    return (-MAX_MAGNITUDE if signed else 0.0), positive or signed, MAX_MAGNITUDE


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by its bare name (``circle``, ``lemniscate``) or a TOML
    file (a path, or a name with a separator or ending in ``.toml``:
    :func:`names_a_file`).

    Raises :class:`ConfigError` naming the key for anything missing, unknown,
    non-finite or out of range, and for a bare name that is not a shipped scenario.
    """
    text_name = str(name_or_path)
    if text_name == "":
        raise ConfigError("--scenario", "", f"one of {', '.join(SHIPPED)} or a TOML file name")
    shipped = not names_a_file(name_or_path)
    if shipped:
        if text_name not in SHIPPED:
            raise ConfigError("--scenario", text_name, file_or_name("scenario", SHIPPED, text_name))
        table, _, where = read_toml(None, f"scenarios/{text_name}.toml")
        name = text_name
    else:
        path = Path(name_or_path)
        table, _, where = read_toml(path, "", "--scenario")
        name = path.stem
    if table.get("kind", "closed-loop") != "closed-loop":
        raise ConfigError("kind", table["kind"], '"closed-loop" (a reference the controllers track; an open-loop '
                          'scenario, kind = "open-loop", runs with `omr-codegen simulate --scenario FILE` and no '
                          "--controller)", where)
    table = {k: v for k, v in table.items() if k != "kind"}
    refuse_unknown(table, {"duration", "windows", "sensing", *_SECTIONS}, where)
    spline = None
    if isinstance(table.get("reference"), dict) and _SPLINE_KEYS & set(table["reference"]):
        spline = _spline_reference(table["reference"], where, None if shipped else Path(where).parent)
        table = {**table, "reference": {}}
    warnings: list[str] = []
    for section in ("reference", "initial", "plant"):
        if not isinstance(table.get(section), dict):
            raise ConfigError(f"[{section}]", table.get(section, "<missing>"), "a table", where)
    sections: dict[str, dict[str, float]] = {}
    for section, keys in _SECTIONS.items():
        if section not in table or (section == "reference" and spline is not None):
            continue
        sub = table[section]
        if not isinstance(sub, dict):
            raise ConfigError(f"[{section}]", sub, "a table", where)
        sections[section] = section_numbers(sub, section, keys, where)
    duration = number(table, "duration", where, maximum=MAX_DURATION)
    raw_windows = table.get("windows", {})
    if not isinstance(raw_windows, dict):
        raise ConfigError("[windows]", raw_windows, "a table of name = [t_start, t_end]", where)
    windows = []
    for wname, span in raw_windows.items():
        if not re.fullmatch(WINDOW_NAME, wname) or wname == "whole run":
            raise ConfigError(f"windows.{wname!r}", span, "a window name of letters, digits, '_', ' ', '.', '+', '-' "
                              "(at most 40, not 'whole run', which every run has)", where)
        if (not isinstance(span, list) or len(span) != 2 or not all(isinstance(v, (int, float)) and
                                                                     not isinstance(v, bool) for v in span)
                or not all(math.isfinite(float(v)) for v in span) or not 0 <= span[0] < span[1] <= duration):
            raise ConfigError(f"windows.{wname}", span, f"[t_start, t_end] with 0 <= t_start < t_end <= {duration:g}",
                              where)
        windows.append((wname, float(span[0]), float(span[1])))
    if "payload" in sections and sections["payload"]["time"] >= duration:
        warnings.append(f"{where}: payload.time = {sections['payload']['time']:g} s >= duration = {duration:g} s: "
                        "the payload never applies")
    if spline is not None:
        reference: Reference | SplineReference = spline
        warnings.extend(spline.warnings)
        if spline.times[-1] < duration:
            warnings.append(f"{where}: the reference ends at t = {spline.times[-1]:g} s < duration = {duration:g} s: "
                            "its last pose is held after that")
    else:
        ref = sections["reference"]
        reference = Reference(ax=ref["ax"], wx=2 * math.pi / ref["x_period"], ay=ref["ay"],
                              wy=2 * math.pi / ref["y_period"], t_rotate=ref["t_rotate"], rate=ref["rate"])
    return Scenario(name=name, duration=duration, reference=reference, initial=sections["initial"],
                    plant=sections["plant"], payload=sections.get("payload"), windows=tuple(windows),
                    warnings=tuple(warnings), where=where, sensing=load_sensing(table.get("sensing"), where))


def _spline_reference(ref: dict[str, Any], where: str, base: Path | None) -> SplineReference:
    """The :class:`SplineReference` of a ``[reference]`` table with ``csv = FILE`` (a
    header ``t,x,y,theta`` then one pose a row; relative to the scenario file) or
    ``waypoints = [[t, x, y, theta], ...]``, and ``ends`` (default ``clamped``)."""
    refuse_unknown(ref, _SPLINE_KEYS, where, "reference.")
    if ("csv" in ref) == ("waypoints" in ref):
        raise ConfigError("reference", sorted(ref), "either reference.csv or reference.waypoints (not both)", where)
    ends = ref.get("ends", "clamped")
    if ends not in SPLINE_ENDS:
        raise ConfigError("reference.ends", ends, " or ".join(f'"{e}"' for e in SPLINE_ENDS), where)
    if "csv" in ref:
        raw = ref["csv"]
        if not isinstance(raw, str) or not raw:
            raise ConfigError("reference.csv", raw, "a CSV file name (t,x,y,theta per row)", where)
        path = Path(raw) if base is None or Path(raw).is_absolute() else base / raw
        try:
            text = read_input_text(path, "reference.csv", "CSV file")
        except ConfigError as exc:  # say which scenario file names it
            raise ConfigError(exc.field, exc.value, exc.expected, where) from None
        lines = [(i, line.strip()) for i, line in enumerate(text.splitlines(), start=1)]
        lines = [(i, line) for i, line in lines if line and not line.startswith("#")]
        if not lines or [c.strip() for c in lines[0][1].split(",")] != ["t", "x", "y", "theta"]:
            found = f"{lines[0][1][:60]!r}" if lines else "nothing but comments"
            raise ConfigError("reference.csv", str(path), "a CSV file whose first line is the header t,x,y,theta "
                              f"(it is {found})", where)
        rows, keys = [], []
        for i, line in lines[1:]:
            cells = line.split(",")
            try:
                row = [float(c) for c in cells]
            except ValueError:
                row = []
            keys.append(f"reference.csv line {i}")
            rows.append(row if len(row) == 4 else line)
    else:
        raw = ref["waypoints"]
        if not isinstance(raw, list):
            raise ConfigError("reference.waypoints", raw, "a list of [t, x, y, theta]", where)
        rows = [[float(v) for v in row] if isinstance(row, list) and len(row) == 4 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in row) else row for row in raw]
        keys = [f"reference.waypoints[{i}]" for i in range(len(rows))]
    if not 2 <= len(rows) <= MAX_POSES:
        key = "reference.csv" if "csv" in ref else "reference.waypoints"
        raise ConfigError(key, f"{len(rows)} poses", f"2 to {MAX_POSES:,} timed poses [t, x, y, theta]", where)
    times, poses = [], []
    for key, row in zip(keys, rows):
        if not isinstance(row, list) or len(row) != 4 or not all(math.isfinite(v) and abs(v) <= MAX_MAGNITUDE
                                                                 for v in row):
            raise ConfigError(key, row, f"[t, x, y, theta]: four finite numbers of magnitude <= {MAX_MAGNITUDE:g}",
                              where)
        if (times and row[0] <= times[-1]) or row[0] < 0:
            raise ConfigError(key, row, f"a time >= 0 after the previous pose's t = {times[-1] if times else 0:g} s",
                              where)
        times.append(row[0])
        poses.append((row[1], row[2], row[3]))
    spline = SplineReference(tuple(times), tuple(poses), ends, source=str(ref.get("csv", "")))
    check_spline(spline, "reference.csv" if "csv" in ref else "reference.waypoints",
                 str(path) if "csv" in ref else f"{len(times)} poses", where)
    return spline


#: How far beyond its poses' range (a share of that range) a spline may swing before
#: the scenario warns: a cubic through well-spaced poses swings a few per cent.
OVERSHOOT = 0.5

_UNITS = (("x_d", "m"), ("y_d", "m"), ("theta_d", "rad"))


def check_spline(spline: SplineReference, key: str, value: Any, where: str) -> list[str]:
    """Refuse a spline reference the controllers would refuse at run time, and say
    where it swings far beyond its poses.

    The pose, rate and acceleration of every coordinate must stay finite and within
    the controllers' input limit (:data:`MAX_MAGNITUDE`, OMR_INPUT_LIMIT): else
    :class:`ConfigError` naming ``key`` (``reference.csv`` or ``reference.waypoints``)
    and ``value`` says which quantity reaches what. Returns warning lines (also
    stored on the spline as ``warnings``) for a coordinate that leaves its poses'
    range by more than :data:`OVERSHOOT` of that range: poses close in time between
    distant ones make a cubic swing (three poses at 0, 0.001 and 10 s reach 2222 m).
    """
    low, high, rate, acceleration = spline.extremes()
    times = np.array(spline.times)
    gaps = np.diff(times)
    hint = (f" (the poses' times are {gaps.min():.3g} s apart at the closest and {gaps.max():.3g} s at the "
            "farthest: add poses between distant ones or space them evenly)")
    for j, (name, unit) in enumerate(_UNITS):
        for what, extreme, per in (("value", max(abs(low[j]), abs(high[j])), ""), ("rate", rate[j], "/s"),
                                   ("acceleration", acceleration[j], "/s^2")):
            if not np.isfinite(extreme):
                raise ConfigError(key, value, f"poses a cubic spline can pass through in double precision: its "
                                  f"{name} {what} is not finite" + hint, where)
            if extreme > MAX_MAGNITUDE:
                raise ConfigError(key, value, f"poses whose spline stays within the controllers' input limit of "
                                  f"{MAX_MAGNITUDE:g}: its {name} {what} reaches {extreme:.4g} {unit}{per}" + hint,
                                  where)
    poses = np.array(spline.poses, dtype=float)
    poses[:, 2] = np.unwrap(poses[:, 2])
    lines = []
    for j, (name, unit) in enumerate(_UNITS):
        span = poses[:, j].max() - poses[:, j].min()
        beyond = max(poses[:, j].min() - low[j], high[j] - poses[:, j].max())
        if beyond > OVERSHOOT * span + 1e-9 * (1 + np.abs(poses[:, j]).max()):
            lines.append(f"{where}: {key}: the spline's {name} swings {beyond:.4g} {unit} beyond its poses' range "
                         f"({poses[:, j].min():.4g} to {poses[:, j].max():.4g} {unit}): it reaches {low[j]:.4g} to "
                         f"{high[j]:.4g} {unit}" + hint)
    object.__setattr__(spline, "warnings", tuple(lines))
    return lines


def check_sampling(scenario: Scenario, T_s: float) -> None:
    """Raise :class:`ConfigError` for a window of ``scenario`` that holds no sample at
    ``T_s`` (one lying between two samples), naming the window's key."""
    for wname, a, b in scenario.windows:
        first = math.ceil(a / T_s - 1e-9)
        if first * T_s > b + 1e-9 * T_s:
            raise ConfigError(f"windows.{wname}", [a, b], f"a window holding at least one sample of T_s = {T_s:g} s",
                              scenario.where)


#: Classical RK4's stability limit on the negative real axis: ``|R(z)| <= 1`` for real
#: ``z = -h lambda`` down to -2.785 (R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24).
RK4_STABILITY = 2.785


def plant_decay_rate(model: Any, robot: Any, plant: Mapping[str, float], payload: Mapping[str, float] | None = None
                     ) -> float:
    """The fastest decay rate of the plant at rest, 1/s: the largest eigenvalue of
    ``M(0)^-1 D_rest``, the plant FMU's equations linearized about rest, where they are
    stiffest (the smooth Coulomb and rolling-resistance signs are steepest at zero
    speed). ``D_rest`` is eq. 1's ``D`` plus the slopes of the scenario's ``plant``
    effects at rest: Coulomb friction ``tau_coulomb / omega_coulomb`` at each motor
    shaft (``W^T W``) and rolling resistance ``c_roll N / v_roll`` at each contact
    point (``J_i^T J_i``), over ``p2`` as the plant scales them. With ``payload`` (the
    scenario's table), the larger of the rates without it and with it."""
    import dataclasses

    import sympy as sp

    from omr_codegen.lower import GRAVITY
    from omr_codegen.model import Q, substitutions

    def numeric(mat: Any, subs: Mapping[Any, float]) -> np.ndarray:
        return np.array(sp.Matrix(mat).subs(Q[2], 0).subs(subs).evalf(30).tolist(), dtype=float)

    rates = []
    for extra in ({"mass": 0.0, "inertia": 0.0}, *([payload] if payload else [])):
        heavier = dataclasses.replace(robot, m=robot.m + extra["mass"], I_v=robot.I_v + extra["inertia"])
        subs = substitutions(heavier)
        M, D = numeric(model.M, subs), numeric(model.D, subs)
        W = numeric(model.wheel_map, subs)
        p2 = float(sp.sympify(model.p2).subs(subs))
        coulomb = plant.get("tau_coulomb", 0.0) / plant.get("omega_coulomb", 1.0)
        rolling = plant.get("c_roll", 0.0) * heavier.m * GRAVITY / robot.wheel_count / plant.get("v_roll", 1e-3)
        damping = D + coulomb * W.T @ W / p2
        for J in model.contact_jacobians:
            J0 = numeric(J, subs)
            damping = damping + rolling * J0.T @ J0 / p2
        rates.append(float(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M, damping))))))
    return max(rates)


def nice_step(bound: float) -> float:
    """The largest step of the form 1, 2 or 5 times a power of ten that is at most ``bound``."""
    exponent = math.floor(math.log10(bound))
    for mantissa in (5.0, 2.0, 1.0):
        if mantissa * 10.0**exponent <= bound:
            return float(f"{mantissa * 10.0**exponent:.1g}")
    return float(f"{10.0 ** (exponent - 1) * 5:.1g}")


def check_plant_step(scenario: Scenario, model: Any, robot: Any, T_s: float, robot_where: str,
                     fixed: str = "") -> float:
    """Refuse, before any build, a co-simulation whose plant the fixed-step RK4 would
    integrate into a non-finite state: one whose fastest mode at rest
    (:func:`plant_decay_rate`) times the plant's step ``h_max`` (the scenario's
    ``[plant] h_max``, else the FMU's 1 ms) exceeds :data:`RK4_STABILITY`.

    Where a smaller step works (at most the plant FMU's cap of substeps per
    communication step ``T_s``), :class:`ConfigError` names ``plant.h_max`` and the
    value to set in the scenario (``fixed``, when the caller's scenarios cannot be
    edited, says so and what to do instead); where none does, it names the robot
    (``robot_where``): the plant cannot be co-simulated. Returns the decay rate, 1/s.
    """
    from omr_codegen.fmu.spec import MAX_STEPS_PER_CALL

    rate = plant_decay_rate(model, robot, scenario.plant, scenario.payload)
    h_max = scenario.plant.get("h_max", H_MAX)
    stable = RK4_STABILITY / rate if rate > 0 else math.inf
    if h_max <= stable:
        return rate
    why = (f"the plant's fastest mode at rest decays at {rate:.3g} 1/s (eq. 1's damping, and this scenario's "
           f"friction slopes at rest), and fixed-step RK4 diverges for steps above {RK4_STABILITY:g} / that = "
           f"{stable:.3g} s")
    substeps = math.ceil(T_s / nice_step(stable / 2))
    if substeps <= MAX_STEPS_PER_CALL:
        shipped = " (copy the shipped scenario into a file to set it)" if scenario.where.startswith("<built-in") else ""
        advice = fixed or f"set h_max = {nice_step(stable / 2):g} under [plant] in the scenario{shipped}"
        raise ConfigError("plant.h_max", h_max, f"a step of at most {stable:.3g} s for this robot: {why}; {advice} "
                          f"({substeps:,} RK4 substeps per T_s = {T_s:g} s)", scenario.where)
    raise ConfigError("the plant's fastest mode", Written(f"{rate:.3g} 1/s"), f"a plant the co-simulation can "
                      f"integrate: {why}, which needs {T_s / stable:.3g} RK4 substeps per T_s = {T_s:g} s, beyond "
                      f"the plant FMU's {MAX_STEPS_PER_CALL:,}; no h_max can, so this robot cannot be co-simulated "
                      "(its motors' electrical damping, k_t k_b n^2 / (R_a r^2), or the friction slopes are too "
                      "large for its inertia)", robot_where)


def example_recording(T_s: float, duration: float = 10.0, lag: float = 0.1) -> str:
    """A synthetic recording for the generated example program, sampled at ``T_s``: the
    circle reference, and a measured pose that lags it by ``lag`` seconds (starting at
    rest at its start). CSV text with the header ``t,x,y,theta,x_d,y_d,theta_d``."""
    n = int(round(duration / T_s)) + 1
    t = np.arange(n) * T_s
    circle = load_scenario("circle").reference
    q_d, _, _ = circle(t)
    q, _, _ = circle(np.maximum(t - lag, 0.0))
    rows = ["# Synthetic recording: circle reference (paper section 4.1); measured pose lags it by "
            f"{lag:g} s.", "t,x,y,theta,x_d,y_d,theta_d"]
    for k in range(n):
        rows.append(",".join([f"{t[k]:.2f}"] + [f"{v:.9f}" for v in (*q[:, k], *q_d[:, k])]))
    return "\n".join(rows) + "\n"
