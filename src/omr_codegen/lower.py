"""Lower the symbolic model and control laws to CasADi functions.

Three discrete-time kernels come out of here:

- :func:`pofc_step`: one sample of POFC (docs/paper-decisions.md sections 4-5). The observer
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
  (docs/paper-decisions.md section 6), with every nominal parameter of the robot.
- :func:`plant_rhs` and :func:`plant_rk4`: the plant of eq. 1 plus the effects it
  leaves out (see :func:`plant_acceleration`), with the parameters as run-time inputs;
  :func:`plant_kernels` splits the RK4 step into its parameter-only part, evaluated once
  per FMU step, and the rest, evaluated every substep.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import math

import casadi as ca
import mpmath
import sympy as sp

from omr_codegen.model import DQ, PARAMS, Q, RobotModel, numeric_matrices, substitutions
from omr_codegen.observer import observer_gains, observer_system
from omr_codegen.precision import round_to
# CHANNELS and plant_start_values are defined in spec (no SymPy there) and stay importable from here
from omr_codegen.spec import CHANNELS, ControllerSpec, RobotSpec, plant_start_values, traction_direction

_CASADI_MODULE = {
    "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "sqrt": ca.sqrt, "tanh": ca.tanh, "exp": ca.exp,
    "Abs": ca.fabs, "Min": ca.fmin, "Max": ca.fmax, "pi": float(sp.pi), "sign": ca.sign,
}


def to_double(value: sp.Expr | float) -> float:
    """``value`` as a double: +-inf where it overflows, nan where it is not a number
    (the health checks then flag it; nothing raises on an extreme value)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf
    except TypeError:
        return math.nan


def to_casadi(exprs: sp.Matrix, symbols: list[sp.Symbol], values: list[ca.SX]) -> ca.SX:
    """Evaluate SymPy ``exprs`` on CasADi ``values`` substituted for ``symbols``.

    Returns a column ``SX`` of ``len(exprs)`` entries.
    """
    # Exact numbers beyond a double's integer range become doubles first (CasADi cannot
    # take a Python integer of hundreds of digits; an overflow becomes inf, which the
    # certificate's health checks then report instead of the generator crashing).
    def as_double(e: sp.Expr) -> sp.Expr:
        big = {n: sp.Float(to_double(n)) for n in e.atoms(sp.Rational) if abs(n.p) > 2**53 or n.q > 2**53}
        return e.xreplace(big) if big else e

    fn = sp.lambdify(symbols, [as_double(e) for e in exprs], modules=[_CASADI_MODULE, {"oo": ca.inf}])
    out = fn(*values)
    return ca.vertcat(*[ca.SX(v) if not isinstance(v, ca.SX) else v for v in out])


def clip(x: ca.SX, limit: float | ca.SX) -> ca.SX:
    """Elementwise saturation to ``+-limit`` (a number or an SX) as branch-free selects."""
    return ca.vertcat(*[ca.if_else(x[i] > limit, limit, ca.if_else(x[i] < -limit, -limit, x[i]))
                        for i in range(x.numel())])


#: 2 pi in two parts for a Cody-Waite reduction: the high part has 8 significant bits, so
#: ``k * _TWO_PI_HI`` is exact in single precision for ``|k| < 2^16`` (``|angle| < 4e5``
#: rad) and in double far beyond; the low part carries the rest of 2 pi.
_TWO_PI_HI = 6.28125
with mpmath.workdps(50):
    _TWO_PI_LO = float(2 * mpmath.pi - _TWO_PI_HI)


def reduce_angle(angle: ca.SX, centre: str = "round") -> ca.SX:
    """``angle - 2 pi k`` for the integer ``k`` that brings it to about ``[-pi, pi]``.

    ``centre="round"`` takes the nearest multiple (theta before sin and cos, so the libm's
    slow large-argument path never runs); ``centre="wrap"`` takes ``k = ceil((a - pi) / 2 pi)``,
    the (-pi, pi] wrap of a heading error. Either way an angle already in range gives
    ``k = 0`` and comes back bit for bit, in either precision.
    """
    inv = 1 / (2 * math.pi)
    k = ca.floor(angle * inv + 0.5) if centre == "round" else ca.ceil((angle - math.pi) * inv)
    return (angle - k * _TWO_PI_HI) - k * _TWO_PI_LO


def heading_error(q: ca.SX, q_d: ca.SX) -> ca.SX:
    """``q - q_d`` with the heading error wrapped to (-pi, pi], so the controller does
    not depend on how many turns the robot (or the reference) has made."""
    e = q - q_d
    return ca.vertcat(e[0], e[1], reduce_angle(e[2], "wrap"))


def trig_of(theta_expr: sp.Matrix, theta: sp.Symbol) -> tuple[sp.Matrix, sp.Symbol, sp.Symbol]:
    """Replace ``sin(theta)``, ``cos(theta)`` by symbols, so the kernel evaluates each once."""
    s, c = sp.symbols("sin_theta cos_theta", real=True)
    return theta_expr.subs({sp.sin(theta): s, sp.cos(theta): c}), s, c


@dataclass(frozen=True)
class Allocation:
    """How a controller turns the virtual input ``tau`` (world frame) into N motor
    voltages: ``B(theta) = T(theta) B0`` (:func:`~omr_codegen.passivity.body_rotation`),
    and the minimum-norm right inverse ``u = B^T (B B^T)^-1 tau = P0 T(theta)^T tau``.

    ``B0`` and ``P0`` are exact (the robot's geometry in), as SymPy matrices 3xN and Nx3.
    """

    B0: sp.Matrix
    P0: sp.Matrix

    @property
    def count(self) -> int:
        return self.B0.cols


def allocation(model: RobotModel, robot: RobotSpec) -> Allocation:
    """The :class:`Allocation` of ``model`` at ``robot``'s geometry (``L_0`` for the
    paper's layout; B holds no other parameter). ``B0`` is exact; ``P0`` is computed from
    it in 50-digit arithmetic (mpmath), so its entries are rounded once, whatever the
    angles (an exact inverse of cos(2 pi/9)-style entries costs minutes). Raises
    :class:`ModelError` when ``B0 B0^T`` is singular (the certificate says why)."""
    from omr_codegen.errors import ModelError

    B0 = model.B.subs(Q[2], 0).subs(substitutions(robot)).applyfunc(sp.expand)
    with mpmath.workdps(50):
        Bm = mpmath.matrix([[mpmath.mpmathify(str(B0[i, k].evalf(60))) for k in range(B0.cols)]
                            for i in range(B0.rows)])
        G = Bm * Bm.T
        # The rank test on B's rows scaled to unit length: the theta row is L_0 times
        # the others (1e12 for L_0 = 1e12), which no more makes B singular than 1e-12 does.
        lengths = [mpmath.sqrt(G[i, i]) for i in range(G.rows)]
        unit = mpmath.matrix([[G[i, k] / (lengths[i] * lengths[k]) if lengths[i] * lengths[k] else 0
                               for k in range(G.cols)] for i in range(G.rows)])
        if min(lengths) == 0 or abs(mpmath.det(unit)) <= mpmath.mpf(10) ** -40:
            raise ModelError("B", "B(0) B(0)^T singular", "full row rank: every motion of the body driven by "
                             "some wheel (see `omr-codegen verify`)")
        P = Bm.T * mpmath.inverse(G)
        P0 = sp.Matrix(B0.cols, B0.rows, lambda i, k: sp.Float(mpmath.nstr(P[i, k], 45), 45))
    return Allocation(B0=B0, P0=P0)


def to_body(theta_sc: tuple[ca.SX, ca.SX], v: ca.SX) -> ca.SX:
    """``T(theta)^T v``: a world-frame (x, y, theta) vector in the body frame."""
    s, c = theta_sc
    return ca.vertcat(c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2])


def to_world(theta_sc: tuple[ca.SX, ca.SX], v: ca.SX) -> ca.SX:
    """``T(theta) v``: a body-frame (x, y, theta) vector in the world frame."""
    s, c = theta_sc
    return ca.vertcat(c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


def constant_product(mat: sp.Matrix, v: ca.SX) -> ca.SX:
    """``mat v`` for an exact constant matrix, its entries rounded once to double."""
    rows = []
    for i in range(mat.rows):
        acc = 0
        for k in range(mat.cols):
            value = to_double(mat[i, k].evalf(30))
            if value != 0.0:
                acc = acc + value * v[k]
        rows.append(acc)
    return ca.vertcat(*rows)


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


def zoh(F: sp.Matrix, G: sp.Matrix, T_s: float, digits: int = 50,
        precision: str = "double") -> tuple[list[list[float]], list[list[float]]]:
    """Exact zero-order-hold discretisation of ``x' = F x + G v`` over ``T_s``.

    Uses ``expm([[F, G], [0, 0]] T_s) = [[Phi, Gamma], [0, I]]`` in ``digits``-digit
    arithmetic (mpmath), then rounds once to ``precision`` ("double" or "single"; a
    single value is returned as the double that holds it exactly). Returns ``(Phi, Gamma)``.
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
        Phi = [[round_to(E[i, j], precision) for j in range(n)] for i in range(n)]
        Gamma = [[round_to(E[i, n + j], precision) for j in range(k)] for i in range(n)]
    return Phi, Gamma


def require_resolved(controller: ControllerSpec) -> None:
    """Raise ``ValueError`` unless ``controller``'s input gain is known: "matched" and
    "centred" are computed from the robot's model by
    :func:`omr_codegen.design.resolve_controller` before anything is lowered."""
    if not controller.resolved:
        raise ValueError(f"the POFC input gain {controller.pofc.input_gain!r} is not resolved: "
                         "pass the controller through omr_codegen.design.resolve_controller first")


def discrete_observers(controller: ControllerSpec, precision: str = "double") -> list[DiscreteObserver]:
    """The three channels' observers, exactly discretised at ``controller.T_s`` and
    rounded once to ``precision``; the input ``tau`` enters through the channel's input
    gain ``b_hat`` (``Gamma_tau`` is b_hat times the paper's)."""
    require_resolved(controller)
    out = []
    g = controller.pofc
    for j, channel in enumerate(CHANNELS):
        system = observer_system(g.order)
        gains = observer_gains(g.order, g.omega_o[j])
        subs = {**dict(zip(system.lam, gains)), system.Lambda: _exact(g.Lambda[j]), system.b: _exact(g.b_hat[j])}
        rhs = sp.Matrix(system.rhs).subs(subs)
        F = rhs.jacobian(sp.Matrix(system.states))
        G = rhs.jacobian(sp.Matrix([system.e, system.tau]))
        Phi, Gamma = zoh(F, G, controller.T_s, precision=precision)
        out.append(DiscreteObserver(
            channel=channel, state_names=tuple(str(s) for s in system.states),
            gains=tuple(float(x) for x in gains), Phi=tuple(map(tuple, Phi)),
            Gamma_e=tuple(row[0] for row in Gamma), Gamma_tau=tuple(row[1] for row in Gamma),
        ))
    return out


@lru_cache(maxsize=None)
def _observer_matrices(order: int):
    """``(F, G)`` of one channel's continuous observer (``x' = F x + G [e, tau]``) as a
    NumPy function of ``(lambda_0 .. lambda_{p+1}, Lambda, b_hat)``."""
    system = observer_system(order)
    rhs = sp.Matrix(system.rhs)
    F = rhs.jacobian(sp.Matrix(system.states))
    G = rhs.jacobian(sp.Matrix([system.e, system.tau]))
    return sp.lambdify((*system.lam, system.Lambda, system.b), (F, G), "numpy")


def approximate_observers(controller: ControllerSpec) -> list[DiscreteObserver]:
    """The three channels' observers discretised in double precision (SciPy's ``expm``,
    not the 50-digit exponential of :func:`discrete_observers`): for a design's search,
    which closes the loop many times; what is emitted and certified is
    :func:`discrete_observers`'s."""
    import numpy as np
    import scipy.linalg

    require_resolved(controller)
    g = controller.pofc
    names = tuple(str(s) for s in observer_system(g.order).states)
    out = []
    for j, channel in enumerate(CHANNELS):
        gains = tuple(float(x) for x in observer_gains(g.order, g.omega_o[j]))
        F, G = (np.array(m, dtype=float) for m in _observer_matrices(g.order)(*gains, g.Lambda[j], g.b_hat[j]))
        n = F.shape[0]
        aug = np.zeros((n + 2, n + 2))
        aug[:n, :n], aug[:n, n:] = F, G
        E = scipy.linalg.expm(aug * controller.T_s)
        out.append(DiscreteObserver(channel=channel, state_names=names, gains=gains,
                                    Phi=tuple(map(tuple, E[:n, :n].tolist())),
                                    Gamma_e=tuple(E[:n, n].tolist()), Gamma_tau=tuple(E[:n, n + 1].tolist())))
    return out


def pofc_state_size(controller: ControllerSpec) -> int:
    """Length of the observer state vector: 3 channels x (p + 2) states."""
    return 3 * (controller.pofc.order + 2)


def pofc_state_layout(controller: ControllerSpec) -> list[str]:
    """Index-to-quantity map of the state: quantity-major, ``xhat[3 k + j]``."""
    names = observer_system(controller.pofc.order).states
    return [f"{name}_{ch}" for name in map(str, names) for ch in CHANNELS]


def pofc_step(model: RobotModel, robot: RobotSpec, controller: ControllerSpec,
              name: str = "omr_pofc_kernel", *, observers: "tuple[DiscreteObserver, ...] | None" = None,
              alloc: "Allocation | None" = None, precision: str = "double") -> ca.Function:
    """One POFC sample as a CasADi function, for ``model`` at ``robot``'s geometry.

    ``(xhat[3(p+2)], q[3], q_d[3]) -> (u[N], xhat_next[3(p+2)], w_hat[3])``. The state
    is quantity-major (see :func:`pofc_state_layout`); ``w_hat`` is the disturbance
    estimate before the update (w1_hat, the paper's Fig. 4c). The virtual input is
    allocated by the minimum-norm right inverse (:class:`Allocation`), each motor
    clipped to ``+-u_max``, and the observer is fed ``B(theta) u_clipped``. Of the robot,
    only the wheel geometry enters here; the input gain ``b_hat`` comes with ``controller``
    (for "matched" and "centred" computed from the model by :mod:`omr_codegen.design`). The
    heading error is wrapped to (-pi, pi] and
    theta reduced before sin/cos; the ZOH matrices are rounded once to ``precision``.
    """
    require_resolved(controller)
    p = controller.pofc.order
    nst = p + 2
    alloc = allocation(model, robot) if alloc is None else alloc
    xhat = ca.SX.sym("xhat", 3 * nst)
    q = ca.SX.sym("q", 3)
    q_d = ca.SX.sym("q_d", 3)

    system = observer_system(p)
    observers = discrete_observers(controller, precision) if observers is None else observers
    e = heading_error(q, q_d)
    tau = []
    for j in range(3):
        gains = observer_gains(p, controller.pofc.omega_o[j])
        subs = {**dict(zip(system.lam, gains)), system.Lambda: _exact(controller.pofc.Lambda[j])}
        # Eq. 12 with the input gain: tau = (-K_d (d/dt e1_hat + Lambda e) - w1_hat) / b_hat,
        # d/dt e1_hat from the observer's rhs (b_hat = 1: the paper's law, bit for bit).
        law = (-_exact(controller.pofc.K_d[j]) * (system.rhs[0] + system.Lambda * system.e)
               - system.states[2]) / _exact(controller.pofc.b_hat[j])
        law = sp.expand(law.subs(subs))
        symbols = [system.e, *system.states]
        values = [e[j], *[xhat[3 * k + j] for k in range(nst)]]
        tau.append(to_casadi(sp.Matrix([law]), symbols, values))
    tau = ca.vertcat(*tau)

    theta_r = reduce_angle(q[2])
    sc = (ca.sin(theta_r), ca.cos(theta_r))
    u = clip(constant_product(alloc.P0, to_body(sc, tau)), controller.u_max)
    tau_applied = to_world(sc, constant_product(alloc.B0, u))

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


def rac_step(model: RobotModel, robot: RobotSpec, controller: ControllerSpec,
             name: str = "omr_rac_kernel", *, alloc: "Allocation | None" = None) -> ca.Function:
    """Resolved acceleration control on the nominal model, as a CasADi function.

    ``u = B^+ [M (qdd_d - K_d edot - K_p e) + (C + D) qdot]``, ``B^+`` the minimum-norm
    right inverse (:class:`Allocation`), each motor clipped to ``+-u_max``;
    ``(q, dq, q_d, dq_d, ddq_d) -> u[N]``. Every nominal parameter of ``robot`` enters.
    """
    alloc = allocation(model, robot) if alloc is None else alloc
    # the robot's values in floating point (numeric_matrices, made once per robot): the
    # law's expansion then multiplies numbers, not the exact trigonometric constants of
    # a layout without radical forms
    num = numeric_matrices(model, robot)
    M, CD = num["M"], num["C"] + num["D"]
    q, dq, q_d, dq_d, ddq_d = (ca.SX.sym(n, 3) for n in ("q", "dq", "q_d", "dq_d", "ddq_d"))
    Kp, Kd = controller.rac.K_p, controller.rac.K_d
    e, theta_r = heading_error(q, q_d), reduce_angle(q[2])
    a = ca.vertcat(*[ddq_d[j] - Kd[j] * (dq[j] - dq_d[j]) - Kp[j] * e[j] for j in range(3)])
    a_sym = sp.symbols("a0:3")
    law, s_sym, c_sym = trig_of((M * sp.Matrix(a_sym) + CD * sp.Matrix(DQ)).applyfunc(sp.expand), Q[2])
    sc = (ca.sin(theta_r), ca.cos(theta_r))
    tau = to_casadi(law, [s_sym, c_sym, *DQ, *a_sym], [sc[0], sc[1], dq[0], dq[1], dq[2], a[0], a[1], a[2]])
    u = ca.cse(clip(constant_product(alloc.P0, to_body(sc, tau)), controller.u_max))
    return ca.Function(name, [q, dq, q_d, dq_d, ddq_d], [u], ["q", "dq", "q_d", "dq_d", "ddq_d"], ["u"])


# --------------------------------------------------------------------------- #
# The plant
# --------------------------------------------------------------------------- #

#: Standard gravity, m/s^2 (normal load on the wheels).
GRAVITY = 9.80665

#: The unmodeled effects' parameters of the plant kernel, after the robot's.
PLANT_EFFECTS = ("tau_coulomb", "omega_coulomb", "c_roll", "v_roll", "payload_mass", "payload_inertia",
                 "u_max", "u_deadband", "drive_gain")

#: Each wheel's geometry parameters of the plant kernel: contact point (m), heading
#: and roller angle (rad); ``wheel<i>_<name>``.
WHEEL_PARAMS = ("x", "y", "heading", "roller")


def plant_parameters(count: int) -> tuple[str, ...]:
    """The run-time parameters of the plant kernel for ``count`` wheels, in the order
    of its ``p`` input: the shared robot parameters, each wheel's geometry, then the
    effects eq. 1 leaves out."""
    wheels = tuple(f"wheel{i}_{k}" for i in range(1, count + 1) for k in WHEEL_PARAMS)
    return (*RobotSpec.shared_names(), *wheels, *PLANT_EFFECTS)


#: The body-frame velocity ``nu = T(theta)^T qdot`` the plant's equations are written in.
NU = sp.symbols("nu_x nu_y nu_theta", real=True)


@dataclass(frozen=True)
class PlantTerms:
    """The plant's body-frame equations term by term (:func:`plant_terms`), on
    :data:`NU`, the geometry symbols, ``symbols``, ``payload_on`` and ``u_eff``:

        M0 a = B0 u_eff - CD0(nu) nu + (W0^T tau_c + sum_i J0_i^T F_i) / p2,

    ``qdd = T(theta) a``, with the Coulomb torques ``tau_c = -tau_coulomb phidot /
    sqrt(phidot^2 + omega_coulomb^2)`` at ``phidot = W0 nu`` and the rolling resistance
    ``F_i = -c_roll normal v_i / sqrt(v_i . v_i + v_roll^2)`` at ``v_i = J0_i nu``.
    ``CD0`` is ``C + D`` at ``qdot = nu`` (so ``CD0 nu`` is a polynomial in :data:`NU`);
    every matrix is at ``theta = 0``, and only ``M0`` and ``normal`` carry the payload.
    """

    M0: sp.Matrix
    B0: sp.Matrix
    CD0: sp.Matrix
    W0: sp.Matrix
    J0: tuple[sp.Matrix, ...]
    p2: sp.Expr
    normal: sp.Expr
    symbols: dict[str, sp.Symbol]
    payload_on: sp.Symbol
    u_eff: tuple[sp.Symbol, ...]

    def rhs(self) -> sp.Matrix:
        """The right-hand side of ``M0 a = rhs``, summed (:func:`plant_acceleration`)."""
        sym, nu = self.symbols, sp.Matrix(NU)
        phidot = self.W0 * nu
        tau_c = sp.Matrix([-sym["tau_coulomb"] * w / sp.sqrt(w**2 + sym["omega_coulomb"] ** 2) for w in phidot])
        forces = self.W0.T * tau_c
        for J0 in self.J0:
            v = J0 * nu
            speed = sp.sqrt(v.dot(v) + sym["v_roll"] ** 2)
            forces += J0.T * (-sym["c_roll"] * self.normal / speed * v)
        return self.B0 * sp.Matrix(self.u_eff) - self.CD0 * nu + forces / self.p2


def plant_terms(model: RobotModel) -> PlantTerms:
    """The plant's equations in the body frame, term by term (:class:`PlantTerms`):
    eq. 1 on the generic geometry of ``model``'s wheel count plus the unmodeled effects.

    Every matrix of the derived model turns with the body, ``X(theta) = T X(0) T^T``
    (``B = T B(0)``; checked here, identically in the geometry, and proven for the
    robot by the certificate), so the plant evaluates them at ``theta = 0`` on the
    body-frame velocity ``nu = T^T qdot`` (:data:`NU`): the same equations, with no
    trigonometry of theta inside them.

    - voltage saturation at ``u_max``, a symmetric driver dead band ``u_deadband`` and
      the drivers' voltage gain ``drive_gain`` (volts at the motor per volt commanded: it
      multiplies eq. 1's B; the inputs ``u`` here are the voltages *after* those, ``u_eff``);
    - Coulomb friction ``tau_coulomb`` at each motor shaft with a smooth sign,
      ``-tau_coulomb phidot / sqrt(phidot^2 + omega_coulomb^2)``, mapped to the pose
      through the rolling constraint (virtual power: ``Q = W^T tau``);
    - roller-floor rolling resistance at each contact point, opposing the contact
      point's velocity: ``F_i = -c_roll N_i v_i / sqrt(|v_i|^2 + v_roll^2)`` with the
      normal load shared equally, ``N_i = (m + payload) g / N`` (the mass centre at
      the body's centre; a real robot's off-centre load is a study's business);
    - the payload: ``m -> m + payload_mass``, ``I_v -> I_v + payload_inertia`` when on.

    Raises :class:`ModelError` if a matrix of the model does not turn with the body.
    """
    from omr_codegen.errors import ModelError
    from omr_codegen.passivity import rotates_with_body

    generic = model.generic if model.generic is not None else model
    count = generic.B.cols
    for name, mat, sides in (("M", generic.M, 2), ("C", generic.C, 2), ("D", generic.D, 2), ("B", generic.B, 1)):
        if not rotates_with_body(mat, sides):
            raise ModelError(name, "X(theta)", "T(theta) X(0) T(theta)^T: the matrices must turn with the body")
    sym = {name: PARAMS.get(name, sp.Symbol(name, nonnegative=True)) for name in (*RobotSpec.shared_names(),
                                                                                    *PLANT_EFFECTS)}
    on = sp.Symbol("payload_on", nonnegative=True)
    u_eff = sp.symbols(f"u_eff1:{count + 1}", real=True)
    m_eff = sym["m"] + on * sym["payload_mass"]
    I_eff = sym["I_v"] + on * sym["payload_inertia"]
    at_0 = {Q[2]: 0}
    body = {dq: nu for dq, nu in zip(DQ, NU)}
    grow = {PARAMS["m"]: m_eff, PARAMS["I_v"]: I_eff}
    CD0 = (generic.C + generic.D).subs(at_0).subs(body)
    return PlantTerms(
        M0=generic.M.subs(at_0).subs(grow).applyfunc(sp.expand), B0=generic.B.subs(at_0),
        CD0=CD0, W0=generic.wheel_map.subs(at_0),
        J0=tuple(J.subs(at_0) for J in generic.contact_jacobians), p2=generic.p2,
        normal=m_eff * GRAVITY / count, symbols=sym, payload_on=on, u_eff=u_eff)


def plant_acceleration(model: RobotModel) -> tuple[sp.Matrix, sp.Matrix, dict[str, sp.Symbol], sp.Symbol,
                                                   tuple[sp.Symbol, ...]]:
    """The plant's equations in the body frame, ``M(0) nudot_rel = rhs`` with
    ``qdd = T(theta) M(0)^-1 rhs`` (:func:`plant_terms`, summed).

    Returns ``(M(0), rhs, symbols, payload_on, u_eff)`` over :data:`NU`, the geometry
    symbols (:func:`~omr_codegen.model.geometry_symbols`) and ``symbols``. Raises
    :class:`ModelError` if a matrix of the model does not turn with the body.
    """
    terms = plant_terms(model)
    return terms.M0, terms.rhs(), terms.symbols, terms.payload_on, terms.u_eff


#: The plant's two formulations of the same equations (:func:`plant_rhs`).
PLANT_FORMS = ("factored", "direct")


def plant_rhs(model: RobotModel, name: str = "omr_plant_rhs", form: str = "factored",
              terms: PlantTerms | None = None, heading: str = "state") -> ca.Function:
    """The plant's right-hand side ``(x[6+N], u[N], p[NP], payload_on) -> xdot[6+N]``
    (``heading="input"``: ``(x, sc[2], u, p, payload_on)``, the sine and cosine of the
    heading given rather than computed from ``x[2]``, which is then not read: for
    :func:`plant_rk4`'s stages).

    ``x = [x, y, theta, vx, vy, omega, phi1 .. phiN]`` (world frame; ``phi_i`` the
    true angle of motor shaft i, integrated from ``phidot = W(theta) qdot``, which
    feeds back into nothing: the pose evolves exactly as without it), ``p`` ordered as
    :func:`plant_parameters`. The voltages ``u`` are saturated to ``u_max``, passed
    through the dead band ``u_deadband`` and scaled by ``drive_gain`` first; the true
    robot's geometry and parameters are inputs, never baked in. ``terms`` is
    :func:`plant_terms` of ``model`` when the caller has it. ``form`` (:data:`PLANT_FORMS`) is how
    ``M(0) a = rhs`` (:class:`PlantTerms`) becomes code, the same equations either way:

    - ``"factored"`` (the FMU's): every matrix multiplied through by ``M(0)^-1`` first,
      ``a = K_B u_eff - sum_j G_j m_j(nu) + K_W tau_c / p2 + sum_i K_i F_i / p2`` with
      ``K_B = M(0)^-1 B0``, ``G_j = M(0)^-1`` times the coefficient of the monomial
      ``m_j(nu)`` of ``CD0(nu) nu``, ``K_W = M(0)^-1 W0^T``, ``K_i = M(0)^-1 J0_i^T``:
      these depend on the parameters only, so :func:`plant_kernels` computes them once
      per run, and a substep does no solve and one division per wheel (each effect's
      scale over its regularised norm, the wheel's two norms sharing the division:
      :func:`_paired_reciprocals`);
    - ``"direct"``: ``M(0) a = rhs`` solved as written, the expanded SymPy ``rhs`` put in
      (the plant before the factored form; the tests compare the two).
    """
    from omr_codegen.model import geometry_symbols

    if form not in PLANT_FORMS:
        raise ValueError(f"form: {form!r}, expected one of {PLANT_FORMS}")
    terms = plant_terms(model) if terms is None else terms
    sym, on, u_eff = terms.symbols, terms.payload_on, terms.u_eff
    count = len(u_eff)
    names = plant_parameters(count)
    x, u = ca.SX.sym("x", plant_state_size(count)), ca.SX.sym("u", count)
    p, flag = ca.SX.sym("p", len(names)), ca.SX.sym("payload_on")
    pv = {n: p[i] for i, n in enumerate(names)}
    u_sat, db = clip(u, pv["u_max"]), pv["u_deadband"]
    u_db = [pv["drive_gain"] * ca.if_else(u_sat[i] > db, u_sat[i] - db, ca.if_else(u_sat[i] < -db, u_sat[i] + db, 0))
            for i in range(count)]
    geometry_syms, geometry_vals = [], []
    for i, (X, Y, A_, B_) in enumerate(geometry_symbols(count), start=1):
        h, rho = pv[f"wheel{i}_heading"], pv[f"wheel{i}_roller"]
        geometry_syms += [X, Y, A_, B_]
        geometry_vals += [pv[f"wheel{i}_x"], pv[f"wheel{i}_y"], *traction_direction(h, rho, ca.cos, ca.sin, ca.tan)]
    if heading not in ("state", "input"):
        raise ValueError(f"heading: {heading!r}, expected 'state' or 'input'")
    sc_in = ca.SX.sym("sc", 2)
    sc = (ca.sin(x[2]), ca.cos(x[2])) if heading == "state" else (sc_in[0], sc_in[1])
    nu = to_body(sc, x[3:6])
    param_syms = [on, *sym.values(), *geometry_syms]
    param_vals = [flag, *[pv[n] for n in sym], *geometry_vals]

    def matrix(mat: sp.Matrix, symbols: list, values: list) -> ca.SX:
        return ca.reshape(to_casadi(sp.Matrix(list(mat.T)), symbols, values), mat.rows, mat.cols)

    M_sx = matrix(terms.M0, param_syms, param_vals)
    W0 = matrix(terms.W0, param_syms, param_vals)
    phidot = ca.mtimes(W0, nu)
    if form == "direct":
        symbols, values = [*NU, *u_eff, *param_syms], [nu[0], nu[1], nu[2], *u_db, *param_vals]
        a = ca.solve(M_sx, to_casadi(terms.rhs(), symbols, values))
    else:
        # the polynomial CD0(nu) nu as coefficient vectors G_j of its monomials m_j(nu)
        polys = [sp.Poly(sp.expand(e), *NU) for e in terms.CD0 * sp.Matrix(NU)]
        monomials = sorted({m for poly in polys for m in poly.monoms()}, reverse=True)
        coefs = sp.Matrix([[poly.coeff_monomial(m) for m in monomials] for poly in polys])
        columns = [terms.B0, coefs, terms.W0.T, *[J.T for J in terms.J0]]
        K = ca.solve(M_sx, matrix(sp.Matrix.hstack(*columns), param_syms, param_vals))
        pe = {n: pv[n] for n in sym}
        p2 = to_casadi(sp.Matrix([terms.p2]), param_syms, param_vals)
        normal = to_casadi(sp.Matrix([terms.normal]), param_syms, param_vals)
        at = 0
        K_B, at = K[:, at:at + count], at + count
        G, at = K[:, at:at + len(monomials)], at + len(monomials)
        K_W, at = K[:, at:at + count], at + count
        a = ca.mtimes(K_B, ca.vertcat(*u_db))
        a -= ca.mtimes(G, ca.vertcat(*[_monomial(nu, powers) for powers in monomials]))
        # each effect's scale over its regularised norm, wheel i's two norms sharing one
        # division (:func:`_paired_reciprocals`)
        coulomb = -pe["tau_coulomb"] / p2
        rolling = -pe["c_roll"] * normal / p2
        v = [ca.mtimes(matrix(J0, param_syms, param_vals), nu) for J0 in terms.J0]
        shaft = [ca.sqrt(phidot[i] ** 2 + pe["omega_coulomb"] ** 2) for i in range(count)]
        contact = [ca.sqrt(ca.dot(v_i, v_i) + pe["v_roll"] ** 2) for v_i in v]
        s_c, s_r = [], []
        for i in range(count):
            (f_c, f_r), twice = _paired_reciprocals(shaft[i], contact[i])
            s_c.append((phidot[i] * ((0.5 * coulomb) * f_c)) * twice)
            s_r.append((v[i] * ((0.5 * rolling) * f_r)) * twice)
        a += ca.mtimes(K_W, ca.vertcat(*s_c))
        for i in range(count):
            K_i, at = K[:, at:at + 2], at + 2
            a += ca.mtimes(K_i, s_r[i])
    qdd = to_world(sc, a)
    # phidot = W(theta) qdot = W(0) nu: the wheel map turns with the body too
    xdot = ca.cse(ca.vertcat(x[3:6], qdd, phidot))
    if heading == "input":
        return ca.Function(name, [x, sc_in, u, p, flag], [xdot], ["x", "sc", "u", "p", "payload_on"], ["xdot"])
    return ca.Function(name, [x, u, p, flag], [xdot], ["x", "u", "p", "payload_on"], ["xdot"])


def _paired_reciprocals(a: ca.SX, b: ca.SX) -> tuple[tuple[ca.SX, ca.SX], ca.SX]:
    """``1/a`` and ``1/b`` from one division, for two positive numbers: returns
    ``((b, a), 2 / (a b))``, so that ``s / a = (s/2 * b) * (2 / (a b))`` and ``s / b =
    (s/2 * a) * (2 / (a b))``, the halved scale ``s/2`` (exact) parameter-only and the
    division's result multiplied in last. (``2``, not ``1``: CasADi turns a product with
    ``1 / y`` back into a division by ``y``, one per product; scaling by two rounds
    nothing.) The square roots and divisions of the substep share one unit of the CPU,
    so a division fewer a wheel shortens it. The norms are at least their regularisers
    (``omega_coulomb``, ``v_roll``: the FMU takes them from 1e-12), so the product is a
    normal double wherever the norms are."""
    return (b, a), 2 / (a * b)


def _monomial(v: ca.SX, powers: tuple[int, ...]) -> ca.SX:
    """``prod_i v[i] ** powers[i]`` as plain products (1 for no factor)."""
    out = None
    for i, k in enumerate(powers):
        for _ in range(k):
            out = v[i] if out is None else out * v[i]
    return ca.SX(1) if out is None else out


def generic_wheel_map(model: RobotModel) -> sp.Matrix:
    """``W(theta)`` (N x 3) on the generic geometry of ``model``'s wheel count:
    the motor-shaft speeds ``phidot = W qdot`` (rad/s, after the gear ``n``)."""
    return (model.generic if model.generic is not None else model).wheel_map


def plant_state_size(count: int) -> int:
    """The plant kernel's state length for ``count`` wheels: pose, world-frame
    velocity and the N motor-shaft angles."""
    return 6 + count


#: How :func:`plant_rk4` finds the sine and cosine of each stage's heading.
PLANT_TURNS = ("trig", "small")

#: The largest turn of a stage's heading from the step's, rad, that ``turn="small"``
#: takes by :func:`_turn_sin_cos`'s series (to below 1e-19 there): 0.1 rad is 100 rad/s
#: of body rotation at a 1-ms substep.
SMALL_TURN = 0.1


def _turn_sin_cos(delta: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``(sin delta, cos delta)`` by their Taylor series through delta^9 and delta^10, in
    Horner form with the coefficients as doubles (no division): for ``|delta| <=``
    :data:`SMALL_TURN` the first omitted terms are below 3e-19 and 3e-21, far under a
    double's rounding of the results."""
    d2 = delta * delta
    sin = delta * (1 + d2 * (-1 / 6 + d2 * (1 / 120 + d2 * (-1 / 5040 + d2 * (1 / 362880)))))
    cos = 1 + d2 * (-1 / 2 + d2 * (1 / 24 + d2 * (-1 / 720 + d2 * (1 / 40320 + d2 * (-1 / 3628800)))))
    return sin, cos


def plant_rk4(model: RobotModel, name: str = "omr_plant_kernel", form: str = "factored",
              terms: PlantTerms | None = None, turn: str = "trig") -> ca.Function:
    """One classical RK4 step of :func:`plant_rhs` (of ``form``) with ``u`` held:
    ``(x[6+N], u[N], p[NP], payload_on, h) -> x_next[6+N]``.

    ``turn`` (:data:`PLANT_TURNS`) is how each stage's ``sin``/``cos`` of the heading are
    found: ``"trig"``, from the stage's heading ``theta + c h omega_s`` by the C library's
    sine and cosine, four times a step; ``"small"``, turned from the step's own by the
    stage's ``delta = c h omega_s`` (``sin(theta + delta) = sin theta cos delta + cos
    theta sin delta``, :func:`_turn_sin_cos`'s series), the same numbers to rounding
    while every ``|delta| <=`` :data:`SMALL_TURN`. The small-turn step takes the step's
    ``sc = (sin theta, cos theta)`` as a sixth input (the caller's C computes both of one
    angle in one call) and also returns ``small``: 1 when every turn was small, else 0
    (the caller takes the ``"trig"`` step then)."""
    if turn not in PLANT_TURNS:
        raise ValueError(f"turn: {turn!r}, expected one of {PLANT_TURNS}")
    xdot = plant_rhs(model, form=form, terms=terms, heading="input")
    count, n_p = xdot.size1_in(2), xdot.size1_in(3)
    x, u = ca.SX.sym("x", plant_state_size(count)), ca.SX.sym("u", count)
    p, flag, h = ca.SX.sym("p", n_p), ca.SX.sym("payload_on"), ca.SX.sym("h")
    sc0 = ca.SX.sym("sc", 2)
    s0, c0 = (ca.sin(x[2]), ca.cos(x[2])) if turn == "trig" else (sc0[0], sc0[1])
    holds = []

    def stage(x_s: ca.SX, delta: ca.SX) -> ca.SX:
        if turn == "trig":
            sc = ca.vertcat(ca.sin(x_s[2]), ca.cos(x_s[2]))
        else:
            sd, cd = _turn_sin_cos(delta)
            sc = ca.vertcat(s0 * cd + c0 * sd, c0 * cd - s0 * sd)
            holds.append(ca.fabs(delta) <= SMALL_TURN)
        return xdot(x_s, sc, u, p, flag)

    k1 = xdot(x, ca.vertcat(s0, c0), u, p, flag)
    k2 = stage(x + h / 2 * k1, h / 2 * k1[2])
    k3 = stage(x + h / 2 * k2, h / 2 * k2[2])
    k4 = stage(x + h * k3, h * k3[2])
    x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    inputs, names = [x, u, p, flag, h], ["x", "u", "p", "payload_on", "h"]
    if turn == "trig":
        return ca.Function(name, inputs, [ca.cse(x_next)], names, ["x_next"])
    # one graph for both outputs (each made common apart would compute the stages twice);
    # the flag a product of the three tests (no fmax: a library call in C)
    both = ca.cse(ca.vertcat(x_next, holds[0] * holds[1] * holds[2]))
    return ca.Function(name, [*inputs, sc0], [both[:-1], both[-1]], [*names, "sc"], ["x_next", "small"])


@dataclass(frozen=True)
class PlantKernels:
    """The plant's RK4 step (:func:`plant_rk4`) in three parts, by how often their
    inputs change, so a substep does not redo what the parameters or the held voltages
    decide (the factored mass matrix, the wheel geometry's trigonometry, the normal
    loads; the saturated voltages and their accelerations):

    - ``constants(p[NP], payload_on, h) -> c[NC]``: every purely parametric
      subexpression of the step, evaluated once per run and piece of constant payload
      flag and substep (the plant FMU keeps it until one of them changes);
    - ``inputs(u[N], c[NC]) -> d[ND]``: every subexpression of the voltages and ``c``
      alone, once per communication step (the voltages are held over it);
    - ``step(x[6+N], d[ND]) -> x_next[6+N]``: the rest, once per substep;
    - ``step_eq1(x[6+N], d[ND]) -> x_next[6+N]``: ``step`` with the entries of ``d``
      that vanish when ``tau_coulomb`` and ``c_roll`` are 0 put in as 0 (eq. 1 alone: no
      regularised norms, no square roots), for the plant FMU to take when both are.
      It is ``step`` with the terms that are exactly zero left out, so it gives the
      same numbers;
    - ``step_small(x[6+N], d[ND], sc[2]) -> (x_next[6+N], small)`` and
      ``step_eq1_small``: the same two steps with each stage's heading turned from the
      step's (``sc``: sine and cosine of ``x[2]``) by a series rather than by the C
      library's sine and cosine (``plant_rk4(turn="small")``); where ``small`` is 0 (a
      stage turned more than :data:`SMALL_TURN`) the FMU takes ``step`` or ``step_eq1``
      instead. None when :func:`plant_kernels` was given no small-turn step.

    ``step(x, inputs(u, constants(p, on, h)))`` is ``plant_rk4(x, u, p, on, h)`` to
    rounding (the same operations on the same numbers, grouped by CasADi's
    ``extract_parametric``), and ``step_small`` the small-turn step's.
    """

    constants: ca.Function
    inputs: ca.Function
    step: ca.Function
    step_eq1: ca.Function
    step_small: ca.Function | None = None
    step_eq1_small: ca.Function | None = None


#: The plant parameters whose zero turns an unmodeled effect off entirely (the Coulomb
#: friction and the rolling resistance: :attr:`PlantKernels.step_eq1`).
EFFECT_SCALES = ("tau_coulomb", "c_roll")


def plant_kernels(rk4: ca.Function, small: ca.Function | None = None) -> PlantKernels:
    """Split :func:`plant_rk4`'s step ``rk4`` (``turn="trig"``), and the small-turn step
    ``small`` when given (``turn="small"``, of the same model), into
    :class:`PlantKernels`: one ``constants`` and one ``inputs`` serve all of them."""
    x, u, p, flag, h = (rk4.sx_in(i) for i in range(rk4.n_in()))
    sc = ca.SX.sym("sc", 2)
    nx = rk4.size1_out(0)
    steps = [rk4(x, u, p, flag, h), *(small(x, u, p, flag, h, sc) if small is not None else ())]
    expr, extracted, parametric = ca.extract_parametric(ca.cse(ca.vertcat(*steps)), ca.vertcat(p, flag, h),
                                                        {"extract_trivial": True, "prefix": "c_"})
    c = ca.vertcat(*extracted)
    constants = ca.Function("omr_plant_constants", [p, flag, h], [ca.vertcat(*parametric)],
                            ["p", "payload_on", "h"], ["c"])
    expr, extracted, held = ca.extract_parametric(expr, ca.vertcat(u, c), {"extract_trivial": True, "prefix": "d_"})
    d = ca.vertcat(*extracted)
    inputs = ca.Function("omr_plant_inputs", [u, c], [ca.cse(ca.vertcat(*held))], ["u", "c"], ["d"])

    def kernels(name: str, e: ca.SX) -> tuple[ca.Function, ca.Function | None]:
        trig = ca.Function(name, [x, d], [ca.cse(e[:nx])], ["x", "d"], ["x_next"])
        if small is None:
            return trig, None
        turned = ca.cse(e[nx:])
        return trig, ca.Function(f"{name}_small", [x, d, sc], [turned[:nx], turned[nx]], ["x", "d", "sc"],
                                 ["x_next", "small"])

    step, step_small = kernels("omr_plant_kernel", expr)
    # the entries of d that are identically zero with the effects off
    names = plant_parameters(rk4.size1_in(1))
    scales = ca.vertcat(*[p[names.index(n)] for n in EFFECT_SCALES])
    held_off = ca.substitute(inputs(u, constants(p, flag, h)), scales, ca.DM.zeros(len(EFFECT_SCALES)))
    vanish = [j for j in range(held_off.numel()) if ca.is_equal(ca.simplify(held_off[j]), 0)]
    if not vanish:
        raise ValueError("no entry of the plant's held part vanishes with the effects off")
    eq1 = ca.substitute(expr, ca.vertcat(*[d[j] for j in vanish]), ca.DM.zeros(len(vanish)))
    step_eq1, step_eq1_small = kernels("omr_plant_kernel_eq1", eq1)
    return PlantKernels(constants, inputs, step, step_eq1, step_small, step_eq1_small)


# --------------------------------------------------------------------------- #
# The pipeline's lowering stage
# --------------------------------------------------------------------------- #


class Lowered:
    """Everything the emitters and the certificate's health checks need, lowered from
    the model once: the two controller kernels, the plant kernel, the observers and the
    allocation. Each is computed when first asked for, then kept (so a certificate that
    fails on its gains never pays for the exact discretisation). Built by :func:`lower`.
    """

    def __init__(self, model: RobotModel, robot: RobotSpec, controller: ControllerSpec,
                 precision: str = "double"):
        from omr_codegen import precision as precisions

        self.model, self.robot, self.controller = model, robot, controller
        self.precision = precisions.get(precision).name

    @cached_property
    def allocation(self) -> Allocation:
        return allocation(self.model, self.robot)

    @cached_property
    def observers(self) -> tuple[DiscreteObserver, ...]:
        return tuple(discrete_observers(self.controller, self.precision))

    @cached_property
    def pofc(self) -> ca.Function:
        return pofc_step(self.model, self.robot, self.controller, observers=self.observers,
                         alloc=self.allocation, precision=self.precision)

    @cached_property
    def rac(self) -> ca.Function:
        return rac_step(self.model, self.robot, self.controller, alloc=self.allocation)

    @cached_property
    def plant(self) -> PlantKernels:
        return plant_kernels(plant_rk4(self.model, terms=self.plant_terms),
                             plant_rk4(self.model, terms=self.plant_terms, turn="small"))

    @cached_property
    def plant_terms(self) -> PlantTerms:
        """:func:`plant_terms` of the model (the plant's equations, symbolic, term by term)."""
        return plant_terms(self.model)

    @property
    def plant_equations(self) -> tuple:
        """``(M(0), rhs, symbols, payload_on, u_eff)`` as :func:`plant_acceleration` gives
        them, from :attr:`plant_terms`."""
        terms = self.plant_terms
        return terms.M0, terms.rhs(), terms.symbols, terms.payload_on, terms.u_eff

    @property
    def wheel_count(self) -> int:
        return self.model.B.cols

    @property
    def plant_parameters(self) -> tuple[str, ...]:
        return plant_parameters(self.wheel_count)


def lower(model: RobotModel, robot: RobotSpec, controller: ControllerSpec, precision: str = "double") -> Lowered:
    """Lower ``model`` (derived for ``robot``) and the control laws to CasADi functions
    (each on first use, see :class:`Lowered`), for C of ``precision`` ("double" or
    "single": the observer matrices are rounded to it)."""
    return Lowered(model, robot, controller, precision)
