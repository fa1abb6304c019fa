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
from typing import Any, Sequence

import numpy as np

from omr_codegen.errors import ConfigError
from omr_codegen.sensing import PERFECT, Sensing, load_sensing
from omr_codegen.spec import number, read_input_text, read_toml, refuse_unknown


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

    @cached_property
    def _spline(self):
        from scipy.interpolate import CubicSpline

        q = np.array(self.poses, dtype=float)
        q[:, 2] = np.unwrap(q[:, 2])
        return CubicSpline(np.array(self.times), q, axis=0, bc_type=self.ends)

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

_SECTIONS = {
    "reference": {"ax", "x_period", "ay", "y_period", "t_rotate", "rate"},
    "initial": {"x0", "y0", "theta0"},
    "plant": {"tau_coulomb", "omega_coulomb", "c_roll", "v_roll", "u_deadband"},
    "payload": {"mass", "inertia", "time"},
}


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by its bare name (``circle``, ``lemniscate``) or a TOML
    file (a path, or a name with a separator or ending in ``.toml``:
    :func:`names_a_file`).

    Raises :class:`ConfigError` naming the key for anything missing, unknown,
    non-finite or out of range, and for a bare name that is not a shipped scenario.
    """
    text_name = str(name_or_path)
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
        refuse_unknown(sub, keys, where, f"{section}.")
        sections[section] = {}
        for key in sorted(keys):
            signed = section == "initial" or key == "t_rotate" or key == "rate"
            positive = key in ("x_period", "y_period", "omega_coulomb", "v_roll", "ax", "ay")
            value = number(sub, key, where, minimum=-MAX_MAGNITUDE if signed else 0.0,
                           strict=positive or signed, prefix=f"{section}.", maximum=MAX_MAGNITUDE)
            sections[section][key] = value
    duration = number(table, "duration", where, maximum=MAX_DURATION)
    raw_windows = table.get("windows", {})
    if not isinstance(raw_windows, dict):
        raise ConfigError("[windows]", raw_windows, "a table of name = [t_start, t_end]", where)
    windows = []
    for wname, span in raw_windows.items():
        if not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_ .+-]{0,39}", wname) or wname == "whole run":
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
            raise ConfigError("reference.csv", str(path), "a CSV file whose first line is the header t,x,y,theta",
                              where)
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
    return SplineReference(tuple(times), tuple(poses), ends, source=str(ref.get("csv", "")))


def check_sampling(scenario: Scenario, T_s: float) -> None:
    """Raise :class:`ConfigError` for a window of ``scenario`` that holds no sample at
    ``T_s`` (one lying between two samples), naming the window's key."""
    for wname, a, b in scenario.windows:
        first = math.ceil(a / T_s - 1e-9)
        if first * T_s > b + 1e-9 * T_s:
            raise ConfigError(f"windows.{wname}", [a, b], f"a window holding at least one sample of T_s = {T_s:g} s",
                              scenario.where)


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
