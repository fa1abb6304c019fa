"""The paper's experiments: reference trajectories with their derivatives, and the
shipped scenarios (``data/scenarios/*.toml``) that also carry the plant's unmodeled
effects, the payload and the metric windows.

One module owns the references so the controllers, the co-simulation master, the
example data and the tests all see the same signals. A reference is a planar path
``(x_d, y_d)`` made of sinusoids plus a heading that is held at zero and then
ramps: ``theta_d = 0`` for ``t < t_rotate``, ``rate (t - t_rotate)`` after.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from omr_codegen.errors import ConfigError
from omr_codegen.spec import number, read_toml, refuse_unknown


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

_SECTIONS = {
    "reference": {"ax", "x_period", "ay", "y_period", "t_rotate", "rate"},
    "initial": {"x0", "y0", "theta0"},
    "plant": {"tau_coulomb", "omega_coulomb", "c_roll", "v_roll", "u_deadband"},
    "payload": {"mass", "inertia", "time"},
}


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name (``circle``, ``lemniscate``) or a TOML file.

    Raises :class:`ConfigError` naming the key for anything missing, unknown,
    non-finite or out of range.
    """
    text_name = str(name_or_path)
    if text_name in SHIPPED:
        table, _, where = read_toml(None, f"scenarios/{text_name}.toml")
        name = text_name
    else:
        path = Path(name_or_path)
        if path.suffix != ".toml" and not path.exists():
            raise ConfigError("--scenario", text_name, f"one of {', '.join(SHIPPED)} or a TOML file")
        table, _, where = read_toml(path, "")
        name = path.stem
    refuse_unknown(table, {"duration", "windows", *_SECTIONS}, where)
    for section in ("reference", "initial", "plant"):
        if not isinstance(table.get(section), dict):
            raise ConfigError(f"[{section}]", table.get(section, "<missing>"), "a table", where)
    sections: dict[str, dict[str, float]] = {}
    for section, keys in _SECTIONS.items():
        if section not in table:
            continue
        sub = table[section]
        if not isinstance(sub, dict):
            raise ConfigError(f"[{section}]", sub, "a table", where)
        refuse_unknown(sub, keys, where, f"{section}.")
        sections[section] = {}
        for key in sorted(keys):
            signed = section == "initial" or key == "t_rotate" or key == "rate"
            positive = key in ("x_period", "y_period", "omega_coulomb", "v_roll", "ax", "ay")
            sections[section][key] = number(sub, key, where, minimum=-math.inf if signed else 0.0,
                                            strict=positive or signed, prefix=f"{section}.")
    duration = number(table, "duration", where)
    windows = []
    for wname, span in (table.get("windows") or {}).items():
        if (not isinstance(span, list) or len(span) != 2 or not all(isinstance(v, (int, float)) and
                                                                     not isinstance(v, bool) for v in span)
                or not 0 <= span[0] < span[1] <= duration):
            raise ConfigError(f"windows.{wname}", span, f"[t_start, t_end] with 0 <= t_start < t_end <= {duration:g}",
                              where)
        windows.append((wname, float(span[0]), float(span[1])))
    ref = sections["reference"]
    reference = Reference(ax=ref["ax"], wx=2 * math.pi / ref["x_period"], ay=ref["ay"],
                          wy=2 * math.pi / ref["y_period"], t_rotate=ref["t_rotate"], rate=ref["rate"])
    return Scenario(name=name, duration=duration, reference=reference, initial=sections["initial"],
                    plant=sections["plant"], payload=sections.get("payload"), windows=tuple(windows))
