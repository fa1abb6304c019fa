"""Lower the symbolic model and control laws to CasADi functions.

Three discrete-time kernels come out of here:

- :func:`pofc_step`: one sample of POFC (READING.md section 3). The observer
  (reconstructed eq. 9) is linear and time-invariant per channel, so it is
  discretised **exactly** under a zero-order hold of its inputs ``e`` and ``tau``
  over the sample (the matrix exponential is computed at generation time, in
  50-digit arithmetic so the rounded coefficients do not depend on the BLAS).
  The control law is eq. 12 with ``d/dt e1_hat`` from the observer's own
  right-hand side, ``u = B(theta)^-1 tau`` (closed form), clipped to
  ``+-u_max``; the observer is fed the torque actually applied,
  ``B(theta) u_clipped``, so saturation does not wind it up. Only ``L_0`` of the
  robot enters.
- :func:`rac_step`: resolved acceleration control, the model-based baseline
  (READING.md section 4), with every nominal parameter of the robot.
- :func:`plant_functions`: the plant of eq. 1 plus the effects it leaves out
  (see :mod:`omr_codegen.fmu`), with the parameters as run-time inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import mpmath
import sympy as sp

from omr_codegen.model import DQ, PARAMS, Q, RobotModel, derive, substitutions
from omr_codegen.observer import observer_gains, observer_system
from omr_codegen.spec import ControllerSpec, RobotSpec

CHANNELS = ("x", "y", "theta")

_CASADI_MODULE = {
    "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "sqrt": ca.sqrt, "tanh": ca.tanh, "exp": ca.exp,
    "Abs": ca.fabs, "Min": ca.fmin, "Max": ca.fmax, "pi": float(sp.pi), "sign": ca.sign,
}


def to_casadi(exprs: sp.Matrix, symbols: list[sp.Symbol], values: list[ca.SX]) -> ca.SX:
    """Evaluate SymPy ``exprs`` on CasADi ``values`` substituted for ``symbols``.

    Returns a column ``SX`` of ``len(exprs)`` entries.
    """
    fn = sp.lambdify(symbols, list(exprs), modules=[_CASADI_MODULE])
    out = fn(*values)
    return ca.vertcat(*[ca.SX(v) if not isinstance(v, ca.SX) else v for v in out])


def clip(x: ca.SX, limit: float) -> ca.SX:
    """Elementwise saturation to ``+-limit`` as branch-free selects (no libm calls)."""
    return ca.vertcat(*[ca.if_else(x[i] > limit, limit, ca.if_else(x[i] < -limit, -limit, x[i]))
                        for i in range(x.numel())])


def trig_of(theta_expr: sp.Matrix, theta: sp.Symbol) -> tuple[sp.Matrix, sp.Symbol, sp.Symbol]:
    """Replace ``sin(theta)``, ``cos(theta)`` by symbols, so the kernel evaluates each once."""
    s, c = sp.symbols("sin_theta cos_theta", real=True)
    return theta_expr.subs({sp.sin(theta): s, sp.cos(theta): c}), s, c


def input_map(model: RobotModel) -> tuple[sp.Matrix, sp.Matrix]:
    """``B(theta)`` and its closed-form inverse ``B^T (B B^T)^-1``, in sin/cos of theta only."""
    B = model.B.applyfunc(lambda e: sp.expand(sp.expand_trig(e)))
    BBt = (B * B.T).applyfunc(lambda e: sp.simplify(sp.expand_trig(e)))
    B_inv = (B.T * BBt.inv()).applyfunc(sp.expand)
    return B, B_inv


# --------------------------------------------------------------------------- #
# POFC
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class DiscreteObserver:
    """One channel's observer, exactly discretised: ``x+ = Phi x + Gamma_e e + Gamma_tau tau``.

    ``state_names`` order the per-channel state (``e1_hat, e2_hat, w1_hat, ...``);
    ``gains`` are lambda_0 .. lambda_{p+1}. Matrices are lists of floats.
    """

    channel: str
    state_names: tuple[str, ...]
    gains: tuple[float, ...]
    Phi: tuple[tuple[float, ...], ...]
    Gamma_e: tuple[float, ...]
    Gamma_tau: tuple[float, ...]


def _exact(value: float) -> sp.Rational:
    """A float as the exact rational it stores."""
    return sp.Rational(value)


def _mp(value: sp.Expr | float) -> mpmath.mpf:
    """An exact rational as an mpmath number at the working precision."""
    r = sp.Rational(value)
    return mpmath.mpf(r.p) / r.q


def zoh(F: sp.Matrix, G: sp.Matrix, T_s: float, digits: int = 50) -> tuple[list[list[float]], list[list[float]]]:
    """Exact zero-order-hold discretisation of ``x' = F x + G v`` over ``T_s``.

    Uses ``expm([[F, G], [0, 0]] T_s) = [[Phi, Gamma], [0, I]]`` in ``digits``-digit
    arithmetic (mpmath), then rounds to double. Returns ``(Phi, Gamma)``.
    """
    n, k = F.shape[0], G.shape[1]
    with mpmath.workdps(digits):
        h = _mp(T_s)
        aug = mpmath.zeros(n + k, n + k)
        for i in range(n):
            for j in range(n):
                aug[i, j] = _mp(F[i, j]) * h
            for j in range(k):
                aug[i, n + j] = _mp(G[i, j]) * h
        E = mpmath.expm(aug)
        Phi = [[float(E[i, j]) for j in range(n)] for i in range(n)]
        Gamma = [[float(E[i, n + j]) for j in range(k)] for i in range(n)]
    return Phi, Gamma


def discrete_observers(controller: ControllerSpec) -> list[DiscreteObserver]:
    """The three channels' observers, exactly discretised at ``controller.T_s``."""
    out = []
    g = controller.pofc
    for j, channel in enumerate(CHANNELS):
        system = observer_system(g.order)
        gains = observer_gains(g.order, g.omega_o[j])
        subs = {**dict(zip(system.lam, gains)), system.Lambda: _exact(g.Lambda[j])}
        rhs = sp.Matrix(system.rhs).subs(subs)
        F = rhs.jacobian(sp.Matrix(system.states))
        G = rhs.jacobian(sp.Matrix([system.e, system.tau]))
        Phi, Gamma = zoh(F, G, controller.T_s)
        out.append(DiscreteObserver(
            channel=channel, state_names=tuple(str(s) for s in system.states),
            gains=tuple(float(x) for x in gains), Phi=tuple(map(tuple, Phi)),
            Gamma_e=tuple(row[0] for row in Gamma), Gamma_tau=tuple(row[1] for row in Gamma),
        ))
    return out


def pofc_state_size(controller: ControllerSpec) -> int:
    """Length of the observer state vector: 3 channels x (p + 2) states."""
    return 3 * (controller.pofc.order + 2)


def pofc_state_layout(controller: ControllerSpec) -> list[str]:
    """Index-to-quantity map of the state: quantity-major, ``xhat[3 k + j]``."""
    names = observer_system(controller.pofc.order).states
    return [f"{name}_{ch}" for name in map(str, names) for ch in CHANNELS]


def pofc_step(robot: RobotSpec, controller: ControllerSpec, name: str = "omr_pofc_kernel") -> ca.Function:
    """One POFC sample as a CasADi function.

    ``(xhat[3(p+2)], q[3], q_d[3]) -> (u[3], xhat_next[3(p+2)], w_hat[3])``. The state
    is quantity-major (see :func:`pofc_state_layout`); ``w_hat`` is the disturbance
    estimate before the update (w1_hat, the paper's Fig. 4c).
    """
    p = controller.pofc.order
    nst = p + 2
    model = derive()
    B, B_inv = input_map(model)
    L0 = {PARAMS["L_0"]: _exact(robot.L_0)}
    xhat = ca.SX.sym("xhat", 3 * nst)
    q = ca.SX.sym("q", 3)
    q_d = ca.SX.sym("q_d", 3)
    theta = Q[2]

    system = observer_system(p)
    observers = discrete_observers(controller)
    e = q - q_d
    tau = []
    for j in range(3):
        gains = observer_gains(p, controller.pofc.omega_o[j])
        subs = {**dict(zip(system.lam, gains)), system.Lambda: _exact(controller.pofc.Lambda[j])}
        # Eq. 12: tau = -K_d (d/dt e1_hat + Lambda e) - w1_hat, from the observer's rhs.
        law = -_exact(controller.pofc.K_d[j]) * (system.rhs[0] + system.Lambda * system.e) - system.states[2]
        law = sp.expand(law.subs(subs))
        symbols = [system.e, *system.states]
        values = [e[j], *[xhat[3 * k + j] for k in range(nst)]]
        tau.append(to_casadi(sp.Matrix([law]), symbols, values))
    tau = ca.vertcat(*tau)

    sin_q, cos_q = ca.sin(q[2]), ca.cos(q[2])
    t_sym, v_sym = sp.symbols("t0:3"), sp.symbols("v0:3")
    law, s_sym, c_sym = trig_of(B_inv.subs(L0) * sp.Matrix(t_sym), theta)
    u_raw = to_casadi(law, [s_sym, c_sym, *t_sym], [sin_q, cos_q, tau[0], tau[1], tau[2]])
    u = clip(u_raw, controller.u_max)
    applied, s_sym, c_sym = trig_of(B.subs(L0) * sp.Matrix(v_sym), theta)
    tau_applied = to_casadi(applied, [s_sym, c_sym, *v_sym], [sin_q, cos_q, u[0], u[1], u[2]])

    nxt = [None] * (3 * nst)
    for j, obs in enumerate(observers):
        for i in range(nst):
            acc = obs.Gamma_e[i] * e[j] + obs.Gamma_tau[i] * tau_applied[j]
            for k in range(nst):
                acc += obs.Phi[i][k] * xhat[3 * k + j]
            nxt[3 * i + j] = acc
    w_hat = xhat[6:9]
    u, x_next = ca.cse(u), ca.cse(ca.vertcat(*nxt))
    return ca.Function(name, [xhat, q, q_d], [u, x_next, w_hat],
                       ["xhat", "q", "q_d"], ["u", "xhat_next", "w_hat"])


# --------------------------------------------------------------------------- #
# RAC
# --------------------------------------------------------------------------- #


def rac_step(robot: RobotSpec, controller: ControllerSpec, name: str = "omr_rac_kernel") -> ca.Function:
    """Resolved acceleration control on the nominal model, as a CasADi function.

    ``u = B^-1 [M (qdd_d - K_d edot - K_p e) + (C + D) qdot]``, clipped to ``+-u_max``;
    ``(q, dq, q_d, dq_d, ddq_d) -> u``.
    """
    model = derive()
    _, B_inv = input_map(model)
    subs = substitutions(robot)
    M = model.M.subs(subs)
    CD = (model.C + model.D).subs(subs)
    q, dq, q_d, dq_d, ddq_d = (ca.SX.sym(n, 3) for n in ("q", "dq", "q_d", "dq_d", "ddq_d"))
    Kp, Kd = controller.rac.K_p, controller.rac.K_d
    a = ca.vertcat(*[ddq_d[j] - Kd[j] * (dq[j] - dq_d[j]) - Kp[j] * (q[j] - q_d[j]) for j in range(3)])
    a_sym = sp.symbols("a0:3")
    law, s_sym, c_sym = trig_of(B_inv.subs(subs) * (M * sp.Matrix(a_sym) + CD * sp.Matrix(DQ)), Q[2])
    u_raw = to_casadi(law, [s_sym, c_sym, *DQ, *a_sym],
                      [ca.sin(q[2]), ca.cos(q[2]), dq[0], dq[1], dq[2], a[0], a[1], a[2]])
    u = ca.cse(clip(u_raw, controller.u_max))
    return ca.Function(name, [q, dq, q_d, dq_d, ddq_d], [u], ["q", "dq", "q_d", "dq_d", "ddq_d"], ["u"])
