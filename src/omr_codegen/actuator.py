"""What a reference asks of the motors: the voltages the robot needs to follow it
exactly, checked against ``u_max`` before any run (docs/paper-decisions.md section 10).

The feedforward voltage is the plant's own equations solved for the input: along the
reference, ``B(0) u_eff = M(0) T(theta_d)^T qdd_d - rhs_0`` in the body frame, where
``rhs_0`` is everything the plant FMU's right-hand side holds besides the input (eq. 1's
``(C + D) qdot``, Coulomb friction, rolling resistance, the payload when it is on), with
the minimum-norm ``u_eff`` a controller's allocation would command; the driver's gain and
dead band are then undone. A reference that needs more than ``u_max`` cannot be
followed by any controller: the motors saturate, the loop gain falls toward the lower
edge of the stable window, and the run says more about the actuator than the controller.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import TYPE_CHECKING, Mapping

import numpy as np

from omr_codegen.errors import ConfigError
from omr_codegen.scenarios import Scenario

if TYPE_CHECKING:  # SymPy and the lowering are imported where they are used: a cached
    # Headroom unpickles without them
    from omr_codegen.lower import Lowered

__all__ = ["Headroom", "SaturationError", "required_voltages", "check_headroom"]


@dataclass(frozen=True)
class Headroom:
    """The largest motor voltage a reference needs (``peak``, V), when (``time``, s) and
    on which motor (1-based), against the limit ``u_max`` (V)."""

    scenario: str
    peak: float
    time: float
    motor: int
    u_max: float

    @property
    def holds(self) -> bool:
        return self.peak <= self.u_max

    @property
    def fraction(self) -> float:
        return self.peak / self.u_max

    def text(self) -> str:
        return (f"{self.scenario} needs {self.peak:.3g} V of u_max = {self.u_max:g} V ({100 * self.fraction:.0f} %) "
                f"at t = {self.time:.3g} s on motor {self.motor}")

    def as_dict(self) -> dict[str, float | int | str]:
        return {"scenario": self.scenario, "peak": self.peak, "time": self.time, "motor": self.motor,
                "u_max": self.u_max}


class SaturationError(ConfigError):
    """A scenario needs more voltage than the motors have."""

    def __init__(self, headroom: Headroom, option: str = "--allow-saturation", where: str = ""):
        self.headroom, self.option = headroom, option
        super().__init__("--scenario", headroom.scenario, "a reference the robot can drive within u_max", where)

    def line(self) -> str:
        place = f"{self.where}: " if self.where else ""
        return (f"{place}{self.headroom.text()}: no controller can follow it without saturating (the motors' "
                f"limit; {self.option} runs it anyway)")


_EQUATIONS: "weakref.WeakKeyDictionary[Lowered, tuple]" = weakref.WeakKeyDictionary()


def _equations(lowered: Lowered) -> tuple:
    """``lowered``'s plant equations as NumPy functions of ``(nu, payload_on, parameters,
    geometry)``: ``(M(0), B(0))`` and the right-hand side without the input (made once
    per lowering)."""
    if lowered not in _EQUATIONS:
        import sympy as sp

        from omr_codegen.lower import NU
        from omr_codegen.model import geometry_symbols

        M0, rhs, sym, on, u_eff = lowered.plant_equations
        geometry = [s for wheel in geometry_symbols(len(u_eff)) for s in wheel]
        args = (*NU, on, *sym.values(), *geometry)
        B0 = rhs.jacobian(sp.Matrix(u_eff))
        rest = rhs.subs({u: 0 for u in u_eff})
        _EQUATIONS[lowered] = (sp.lambdify(args, [M0, B0], "numpy"), sp.lambdify(args, list(rest), "numpy"))
    return _EQUATIONS[lowered]


def required_voltages(lowered: Lowered, scenario: Scenario, plant: Mapping[str, float] | None = None,
                      payload: bool = True) -> Headroom:
    """The :class:`Headroom` of ``scenario``'s reference on ``lowered``'s robot, sampled
    every ``T_s`` of its controller and against its ``u_max``: the plant's parameters are
    the robot's, the scenario's effects (and payload, with ``payload``) and ``plant`` on
    top (e.g. a study sample's true robot, or ``drive_gain``)."""
    from omr_codegen.model import geometry_symbols
    from omr_codegen.spec import plant_start_values

    robot, u_max, T_s = lowered.robot, lowered.controller.u_max, lowered.controller.T_s
    M0, rhs, sym, on, u_eff = lowered.plant_equations
    count = len(u_eff)
    values = {**plant_start_values(robot), **scenario.plant_parameters(payload), **dict(plant or {})}
    defaults = {"payload_mass": 0.0, "payload_inertia": 0.0, "u_max": u_max, "u_deadband": 0.0, "drive_gain": 1.0,
                "tau_coulomb": 0.0, "omega_coulomb": 1.0, "c_roll": 0.0, "v_roll": 1e-3}
    geometry = {}
    for i, (X, Y, A, B) in enumerate(geometry_symbols(count), start=1):
        h, rho = values[f"wheel{i}_heading"], values[f"wheel{i}_roller"]
        geometry.update({X: values[f"wheel{i}_x"], Y: values[f"wheel{i}_y"],
                         A: math.cos(h) - math.tan(rho) * math.sin(h), B: math.sin(h) + math.tan(rho) * math.cos(h)})
    numbers = {s: float(values.get(name, defaults.get(name, 0.0))) for name, s in sym.items()}
    f_MB, f_rest = _equations(lowered)
    constants = (*numbers.values(), *geometry.values())
    n = int(round(scenario.duration / T_s)) + 1
    t = np.arange(n) * T_s
    q_d, dq_d, ddq_d = (np.asarray(a, float) for a in scenario.reference(t))
    t_on = values.get("payload_time", math.inf) if payload and scenario.payload else math.inf
    flag = (t >= t_on).astype(float)
    c, s = np.cos(q_d[2]), np.sin(q_d[2])

    def body(v: np.ndarray) -> np.ndarray:  # T(theta_d)^T v, per sample
        return np.stack([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])

    nu, acc = body(dq_d), body(ddq_d)
    r0 = np.stack([np.broadcast_to(np.asarray(r, dtype=float), (n,))
                   for r in f_rest(nu[0], nu[1], nu[2], flag, *constants)])
    gain, band = numbers[sym["drive_gain"]], numbers[sym["u_deadband"]]
    u = np.zeros((count, n))
    for state in (0.0, 1.0):
        pick = flag == state
        if pick.any():
            M, B = (np.array(m, dtype=float) for m in f_MB(0.0, 0.0, 0.0, state, *constants))
            u[:, pick] = np.linalg.pinv(B) @ (M @ acc[:, pick] - r0[:, pick]) / gain
    u = u + np.sign(u) * band
    k = int(np.argmax(np.abs(u).max(axis=0)))
    i = int(np.argmax(np.abs(u[:, k])))
    worst = (float(abs(u[i, k])), float(t[k]), i + 1)
    return Headroom(scenario.name, worst[0], worst[1], worst[2], u_max)


def check_headroom(headroom: Headroom, allow_saturation: bool, where: str = "") -> str | None:
    """Refuse (:class:`SaturationError`, naming ``where``, the scenario's file) a reference
    that needs more than ``u_max``, or with ``allow_saturation`` return the warning line to
    print; None when it fits."""
    if headroom.holds:
        return None
    if not allow_saturation:
        raise SaturationError(headroom, where=where)
    return f"{headroom.text()}: the motors will saturate (--allow-saturation)"
