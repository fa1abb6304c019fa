"""First-principles dynamic model of an omnidirectional robot on N >= 3 omni or mecanum
wheels at any mounting layout (the paper's three-wheel robot is one such layout).

The derivation follows Lagrange-d'Alembert for a system with nonholonomic
rolling constraints:

1. Coordinates: the body pose ``q = (x, y, theta)`` in the world frame and the
   N motor-shaft angles ``phi_i`` (wheel angle = ``phi_i / n``).
2. Kinetic energy: body translation and rotation plus the N rotors
   (``I_0``, motor + gear + wheel referred to the motor shaft).
3. Generalized forces on the motor shafts from the DC motor (armature
   resistance ``R_a``, back-EMF ``k_b``, torque constant ``k_t``; inductance
   neglected, the electrical time constant being far below the mechanical one)
   and viscous friction ``b_0``.
4. Rolling without slip along each wheel's traction direction,
   ``(r/n) phidot_i = t_i(theta) . v_contact_i`` with ``t_i = d_i + tan(roller_i) d_i_perp``
   from its mounting (:class:`Wheel`); the free rollers leave the other direction free.
   These constraints are nonholonomic, so they enter
   through Lagrange multipliers: ``E(Q) = A(Q)^T lambda`` with ``A Qdot = 0``.
5. The multipliers are eliminated by projecting onto the constraint null space
   ``Qdot = S(q) qdot`` (``A S = 0``, hence ``S^T A^T lambda = 0``), with
   ``Qddot = S qddot + Sdot qdot``. The ``Sdot`` term is where the Coriolis-like
   matrix ``C`` comes from; substituting the constraints into the Lagrangian first
   (the naive way) loses it.

The derivation runs once per wheel count on generic geometry symbols; the robot's exact
geometry goes in at the end (:func:`derive_layout`). The reduced equations are divided by ``p2 = n k_t / (r R_a)`` (the wheel-rim force
per volt) to give the paper's eq. 1, ``M qdd + C qd + D qd = B(theta) u``.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Callable

import sympy as sp

from omr_codegen.errors import ModelError
from omr_codegen.spec import RobotSpec, traction_direction

#: Drive-direction angles of wheels 1, 2, 3 in the body frame (docs/paper-decisions.md section 2).
WHEEL_DRIVE_ANGLES = (2 * sp.pi / 3, -2 * sp.pi / 3, sp.Integer(0))


@dataclass(frozen=True)
class Wheel:
    """One wheel's mounting, in the body frame, as exact SymPy numbers (or symbols).

    ``x, y``: the contact point (m). ``heading``: the rolling direction, where the
    wheel pushes the robot when its motor turns forward with the rollers locked (rad,
    from body x, counter-clockwise). ``roller``: the angle from the rolling direction
    to the axis of the roller touching the floor, counter-clockwise seen from above
    (0 for an omni wheel, +-pi/4 for a mecanum wheel). The rolling constraint is
    ``(r/n) phidot = (d + tan(roller) d_perp) . v_contact`` with
    ``d = (cos heading, sin heading)`` and ``d_perp`` = ``d`` turned +90 degrees.
    """

    x: sp.Expr
    y: sp.Expr
    heading: sp.Expr
    roller: sp.Expr = sp.Integer(0)

    def traction(self) -> sp.Matrix:
        """``d + tan(roller) d_perp``, the body-frame direction the constraint projects on
        (:func:`omr_codegen.spec.traction_direction`)."""
        return sp.Matrix(traction_direction(self.heading, self.roller, sp.cos, sp.sin, sp.tan))


def polar_wheel(angle: sp.Expr, distance: sp.Expr, heading: sp.Expr, roller: sp.Expr = sp.Integer(0)) -> Wheel:
    """A wheel whose contact point is at ``distance`` from the centre, at ``angle``."""
    return Wheel(distance * sp.cos(angle), distance * sp.sin(angle), heading, roller)


def paper_layout(L_0: sp.Expr | None = None) -> tuple[Wheel, ...]:
    """The paper's wheels 1, 2, 3 (the columns of eq. 1's B): contact points at 30, 150
    and 270 degrees at distance ``L_0`` (the symbol by default), each heading 90
    degrees ahead of its position angle (docs/paper-decisions.md section 2)."""
    L_0 = PARAMS["L_0"] if L_0 is None else L_0
    return tuple(polar_wheel(a - sp.pi / 2, L_0, a) for a in WHEEL_DRIVE_ANGLES)


#: Physical parameter symbols, positive, named like the paper's.
PARAMS: dict[str, sp.Symbol] = {name: sp.Symbol(name, positive=True) for name in RobotSpec.names()}

#: Pose, velocity, acceleration and input symbols of the reduced model.
Q = sp.symbols("x y theta", real=True)
DQ = sp.symbols("dx dy dtheta", real=True)
DDQ = sp.symbols("ddx ddy ddtheta", real=True)
U = sp.symbols("u1 u2 u3", real=True)


def inputs(count: int) -> tuple[sp.Symbol, ...]:
    """The motor-voltage symbols ``u1 .. u<count>`` (:data:`U` for three wheels)."""
    return tuple(sp.Symbol(f"u{i + 1}", real=True) for i in range(count))


@dataclass(frozen=True)
class RobotModel:
    """The derived model, eq. 1: ``M qdd + C qd + D qd = B u``.

    Attributes are SymPy matrices over :data:`Q`, :data:`DQ` and :data:`PARAMS`.
    ``wheel_map`` maps ``qdot`` to motor-shaft speeds (``phidot = wheel_map qdot``);
    ``contact_jacobians[i]`` maps ``qdot`` to the world-frame velocity of wheel i's
    contact point; ``kinetic_energy`` is over ``Q, DQ`` and the motor speeds
    ``phi_dots``; ``p0, p1, p2`` are the paper's groupings.
    """

    M: sp.Matrix
    C: sp.Matrix
    D: sp.Matrix
    B: sp.Matrix
    p0: sp.Expr
    p1: sp.Expr
    p2: sp.Expr
    wheel_map: sp.Matrix
    contact_jacobians: tuple[sp.Matrix, ...]
    kinetic_energy: sp.Expr
    phi_dots: tuple[sp.Symbol, ...]
    wheels: tuple["Wheel", ...] = ()
    generic: "RobotModel | None" = None

    @property
    def wheel_count(self) -> int:
        """N, the number of wheels (and motors, and columns of B)."""
        return self.B.cols

    def eom_residual(self, tau: sp.Matrix | None = None) -> sp.Matrix:
        """``M qdd + (C + D) qd - tau``; ``tau`` defaults to ``B u``."""
        tau = self.B * sp.Matrix(inputs(self.B.cols)) if tau is None else tau
        return self.M * sp.Matrix(DDQ) + (self.C + self.D) * sp.Matrix(DQ) - tau

    def matrices(self) -> dict[str, sp.Matrix]:
        """The four matrices of eq. 1 by name."""
        return {"M": self.M, "C": self.C, "D": self.D, "B": self.B}


def substitutions(robot: RobotSpec) -> dict[sp.Symbol, float]:
    """The substitution ``{symbol: value}`` for a robot's parameters."""
    return {PARAMS[name]: value for name, value in robot.parameters().items()}


def canonical(expr: sp.Expr) -> sp.Expr:
    """``expr`` in a canonical form modulo ``sin^2 + cos^2 = 1``, so that an identity
    holds exactly when this returns 0.

    The expression is expanded into a sum of monomials in the parameters and in
    ``sin a``, ``cos a`` of each angle ``a`` it holds; every power ``sin^k a`` becomes
    ``sin^(k mod 2) a (1 - cos^2 a)^(k div 2)``. For polynomials in sine and cosine
    with coefficients that are sums of monomials (everything the derivation forms)
    this is the remainder by a Groebner basis, hence unique: no heuristic
    simplification is involved, and it costs an expansion. The expansion runs in
    python-flint's exact multivariate polynomials over Q (:func:`_canonical_flint`);
    an expression holding floating-point numbers takes SymPy's ``expand`` instead.
    """
    expr = sp.sympify(expr)
    if not expr.atoms(sp.Float):
        return _canonical_flint(expr)
    return _canonical_sympy(expr)


def _canonical_sympy(expr: sp.Expr) -> sp.Expr:
    """:func:`canonical` by SymPy's ``expand`` (the reference implementation)."""
    expr = sp.expand(expr)
    args = sorted({a.args[0] for a in expr.atoms(sp.sin, sp.cos)}, key=sp.default_sort_key)
    for arg in args:
        s, c = sp.Dummy("s"), sp.Dummy("c")
        expr = sp.expand(expr.xreplace({sp.sin(arg): s, sp.cos(arg): c}))
        terms = []
        for term in sp.Add.make_args(expr):
            k = term.as_powers_dict().get(s, 0)
            terms.append(term / s**k * s ** (k % 2) * (1 - c**2) ** (k // 2) if k >= 2 else term)
        expr = sp.expand(sp.Add(*terms)).xreplace({s: sp.sin(arg), c: sp.cos(arg)})
    return expr


def _canonical_flint(expr: sp.Expr) -> sp.Expr:
    """:func:`canonical` in exact polynomial arithmetic (python-flint's ``fmpq_mpoly``).

    Every symbol, every ``sin a`` and ``cos a``, and every other non-polynomial part
    (a radical, a function, a negative power of a sum) becomes a generator; a
    negative power of a symbol gets a generator of its own, netted against the
    symbol's at the end (``x x^-1 = 1``, a ring homomorphism, so netting once at the
    end equals netting everywhere). Then ``sin^k a`` is rewritten as above and the
    sum rebuilt as a SymPy expression.
    """
    from math import comb

    from flint import fmpq, fmpq_mpoly_ctx

    gens: dict[sp.Expr, int] = {}
    inverse: dict[sp.Symbol, sp.Expr] = {}
    angles: dict[sp.Expr, None] = {}

    def scan(e: sp.Expr) -> None:
        if e.is_Rational:
            return
        if e.is_Symbol:
            gens.setdefault(e, len(gens))
        elif e.is_Add or e.is_Mul:
            for a in e.args:
                scan(a)
        elif e.is_Pow and e.exp.is_Integer:
            if e.exp < 0 and e.base.is_Symbol:
                gens.setdefault(e.base, len(gens))
                inverse.setdefault(e.base, sp.Dummy())
                gens.setdefault(inverse[e.base], len(gens))
            elif e.exp < 0:
                gens.setdefault(e, len(gens))
            else:
                scan(e.base)
        elif isinstance(e, (sp.sin, sp.cos)):
            angles.setdefault(e.args[0], None)
            gens.setdefault(sp.sin(e.args[0]), len(gens))
            gens.setdefault(sp.cos(e.args[0]), len(gens))
        else:
            gens.setdefault(e, len(gens))

    scan(expr)
    if not gens:
        return expr
    ctx = fmpq_mpoly_ctx.get(tuple(f"g{i}" for i in range(len(gens))), "lex")
    gen_polys = ctx.gens()
    memo: dict[sp.Expr, object] = {}

    def build(e: sp.Expr):
        if e.is_Rational:
            return ctx.constant(fmpq(int(e.p), int(e.q)))
        if e in memo:
            return memo[e]
        if e.is_Add:
            out = ctx.constant(0)
            for a in e.args:
                out += build(a)
        elif e.is_Mul:
            out = ctx.constant(1)
            for a in e.args:
                out *= build(a)
        elif e.is_Pow and e.exp.is_Integer and e.exp < 0 and e.base.is_Symbol:
            out = gen_polys[gens[inverse[e.base]]] ** int(-e.exp)
        elif e.is_Pow and e.exp.is_Integer and e.exp >= 0:
            out = build(e.base) ** int(e.exp)
        else:
            out = gen_polys[gens[e]]
        memo[e] = out
        return out

    poly = build(expr)
    order = list(gens)
    n = len(order)
    net = [(gens[x], gens[d]) for x, d in inverse.items()]
    pairs = [(gens[sp.sin(a)], gens[sp.cos(a)]) for a in angles]
    terms: dict[tuple[int, ...], object] = {}
    for exps, coeff in poly.to_dict().items():
        exps = list(exps)
        for i, j in net:
            exps[i], exps[j] = exps[i] - exps[j], 0
        expanded = [(exps, coeff)]
        for si, ci in pairs:
            k = exps[si]
            if k < 2:
                continue
            out = []
            for base, c in expanded:
                for j in range(k // 2 + 1):
                    e2 = list(base)
                    e2[si] = k % 2
                    e2[ci] = base[ci] + 2 * j
                    out.append((e2, c * comb(k // 2, j) * (-1) ** j))
            expanded = out
        for e2, c in expanded:
            key = tuple(e2)
            terms[key] = terms.get(key, 0) + c
    parts = []
    for key, c in terms.items():
        if c == 0:
            continue
        factors = [order[i] ** k for i, k in enumerate(key) if k]
        parts.append(sp.Mul(sp.Rational(int(c.p), int(c.q)), *factors))
    return sp.Add(*parts)


def _canonical_matrix(mat: sp.Matrix) -> sp.Matrix:
    return mat.applyfunc(canonical)


def abstract_constants(expr: sp.Expr) -> tuple[sp.Expr, dict[sp.Symbol, sp.Expr]]:
    """``expr`` with each trigonometric function of a number (a wheel's angles)
    replaced by its own free symbol, and the map back."""
    atoms = sorted({a for a in expr.atoms(sp.sin, sp.cos, sp.tan) if not a.args[0].free_symbols},
                   key=sp.default_sort_key)
    names = {a: sp.Dummy(real=True) for a in atoms}
    return expr.xreplace(names), {d: a for a, d in names.items()}


def is_identically_zero(expr: sp.Expr) -> bool:
    """True when ``expr`` is zero for every value of its symbols; never a guess.

    First with the trigonometric constants of the geometry as free symbols (zero then
    is zero for any geometry, and fast), then with their Pythagorean identities too
    (:func:`canonical`). False means no proof was found.
    """
    return canonical(abstract_constants(sp.sympify(expr))[0]) == 0 or canonical(expr) == 0


def is_zero_matrix(mat: sp.Matrix) -> bool:
    """True when every entry of ``mat`` is identically zero (:func:`is_identically_zero`)."""
    return all(is_identically_zero(e) for e in mat)


def derive(robot: RobotSpec | None = None) -> RobotModel:
    """Derive eq. 1 for ``robot``'s wheel layout (cached; pure).

    Only the robot's geometry enters: its shared parameters stay symbols. A robot
    without wheel tables (and ``None``, the default) has the paper's layout with
    ``L_0`` a symbol.
    """
    return derive_layout(paper_layout() if robot is None else robot_layout(robot))


def robot_layout(robot: RobotSpec) -> tuple[Wheel, ...]:
    """The exact wheel layout of ``robot``: its ``[[wheel]]`` tables, or the paper's
    layout with the symbol ``L_0`` for a file without them."""
    if robot.wheels is None:
        return paper_layout()
    deg = lambda d: sp.Rational(d) * sp.pi / 180  # noqa: E731
    wheels = []
    for w in robot.wheels:
        if w.x is not None:
            x, y = sp.Rational(w.x), sp.Rational(w.y)
        else:
            x, y = sp.Rational(w.distance) * sp.cos(deg(w.angle_deg)), sp.Rational(w.distance) * sp.sin(deg(w.angle_deg))
        wheels.append(Wheel(x, y, deg(w.heading_deg), deg(w.roller_deg)))
    return tuple(wheels)


def geometry_symbols(count: int) -> tuple[tuple[sp.Symbol, sp.Symbol, sp.Symbol, sp.Symbol], ...]:
    """Wheel i's generic geometry: contact point ``X_i, Y_i`` and the direction
    ``(A_i, B_i) = d_i + tan(roller_i) d_i_perp`` its rolling constraint projects on."""
    return tuple(sp.symbols(f"X{i} Y{i} A{i} B{i}", real=True) for i in range(1, count + 1))


def geometry_values(wheels: tuple[Wheel, ...]) -> dict[sp.Symbol, sp.Expr]:
    """``{X_i: x_i, Y_i: y_i, A_i: ..., B_i: ...}`` for a layout, exact."""
    out: dict[sp.Symbol, sp.Expr] = {}
    for (X, Y, A_, B_), w in zip(geometry_symbols(len(wheels)), wheels):
        traction = w.traction()
        out.update({X: w.x, Y: w.y, A_: traction[0], B_: traction[1]})
    return out


@lru_cache(maxsize=8)
def derive_layout(wheels: tuple[Wheel, ...]) -> RobotModel:
    """Eq. 1 for an exact wheel layout: :func:`derive_generic` with the geometry put in.

    ``wheels`` gives each wheel's mounting (:class:`Wheel`) in exact numbers or
    symbols; wheel i drives motor i (column i of B, input ``u<i+1>``). Returns a
    :class:`RobotModel` with M, C, D 3x3 and B 3xN, its ``generic`` field the
    model over the geometry symbols.
    """
    generic = derive_generic(len(wheels))
    geometry = geometry_values(wheels)
    put = lambda mat: _canonical_matrix(mat.xreplace(geometry))  # noqa: E731
    return RobotModel(
        M=put(generic.M), C=put(generic.C), D=put(generic.D), B=put(generic.B),
        p0=generic.p0, p1=generic.p1, p2=generic.p2,
        wheel_map=put(generic.wheel_map), contact_jacobians=tuple(put(J) for J in generic.contact_jacobians),
        kinetic_energy=generic.kinetic_energy.xreplace(geometry), phi_dots=generic.phi_dots,
        wheels=wheels, generic=generic,
    )


def _affine(vec: sp.Matrix, syms: tuple[sp.Symbol, ...], what: str,
            zero_rest: bool = False) -> tuple[sp.Matrix, sp.Matrix]:
    """``vec = J syms + rest`` for a vector affine in ``syms``: returns ``(J, rest)`` in
    canonical form, J's columns read off by setting one symbol to 1 and the others
    to 0 (exact, and cheaper than differentiating). Raises :class:`ModelError` when
    ``vec`` is not affine in them (J or rest still holds one), or, with
    ``zero_rest``, when ``rest`` is not zero."""
    zero = {s: sp.Integer(0) for s in syms}
    base = vec.xreplace(zero)
    cols = []
    for s in syms:
        point = dict(zero)
        point[s] = sp.Integer(1)
        cols.append(vec.xreplace(point) - base)
    J = _canonical_matrix(sp.Matrix.hstack(*cols))
    rest = _canonical_matrix(vec - J * sp.Matrix(syms))
    if any(e.has(*syms) for e in (*J, *rest)):
        raise ModelError(what, "nonlinear", f"affine in {', '.join(map(str, syms))}")
    if zero_rest and any(e != 0 for e in rest):
        raise ModelError(what, rest, f"linear in {', '.join(map(str, syms))}")
    return J, rest


@lru_cache(maxsize=8)
def derive_generic(count: int) -> RobotModel:
    """Derive ``M qdd + C qd + D qd = B u`` symbolically for ``count`` wheels on
    generic geometry symbols (:func:`geometry_symbols`; cached; pure).

    Its identities are then polynomial in the geometry symbols and in sin/cos theta,
    which :func:`canonical` decides exactly whatever the angles will be (cos(5 pi/9)
    has no radical form to simplify with). Raises :class:`ModelError` if an internal
    consistency check of the derivation fails (it never should).
    """
    P = PARAMS
    m, I_v, r, I_0 = P["m"], P["I_v"], P["r"], P["I_0"]
    k_t, k_b, n, b_0, R_a = P["k_t"], P["k_b"], P["n"], P["b_0"], P["R_a"]
    N = count

    # Coordinates Q = (x, y, theta, phi_1..phi_N), their rates and accelerations, as
    # plain symbols; d/dt along a trajectory is the chain rule (_rate), which is
    # what SymPy's d/dt of functions of t computes, without their bookkeeping.
    phis = sp.symbols(f"phi1:{N + 1}", real=True)
    phidot_syms = tuple(sp.Symbol(f"dphi{i + 1}", real=True) for i in range(N))
    phiddot = sp.symbols(f"ddphi1:{N + 1}", real=True)
    coords = sp.Matrix([*Q, *phis])
    vel = sp.Matrix([*DQ, *phidot_syms])
    acc = sp.Matrix([*DDQ, *phiddot])
    th = Q[2]

    def rate(expr: sp.Expr) -> sp.Expr:
        """d/dt of an expression in (coords, vel), along trajectories."""
        return sum((expr.diff(c) * v for c, v in zip([*coords, *vel], [*vel, *acc])), sp.Integer(0))

    # Geometry: each contact point and the direction its rolling constraint projects
    # the contact velocity on, both turned into the world frame.
    rot = sp.Matrix([[sp.cos(th), -sp.sin(th)], [sp.sin(th), sp.cos(th)]])
    centre = sp.Matrix([Q[0], Q[1]])
    drives, contacts = [], []
    for X, Y, A_, B_ in geometry_symbols(N):
        drives.append(rot * sp.Matrix([A_, B_]))
        contacts.append(centre + rot * sp.Matrix([X, Y]))
    contact_vel = [c.applyfunc(rate) for c in contacts]

    # Energy and generalized (non-conservative) forces on the full coordinates.
    T = (m * (DQ[0] ** 2 + DQ[1] ** 2) + I_v * DQ[2] ** 2) / 2
    T += sum(I_0 * v**2 for v in phidot_syms) / 2
    u = sp.Matrix(inputs(N))
    forces = sp.zeros(3 + N, 1)
    for i, v in enumerate(phidot_syms):
        current = (u[i] - k_b * v) / R_a
        forces[3 + i] = k_t * current - b_0 * v

    # Rolling constraints A(Q) Qdot = 0 (nonholonomic: linear in velocities).
    constraints = sp.Matrix([r / n * phidot_syms[i] - (contact_vel[i].T * drives[i])[0] for i in range(N)])
    A = constraints.jacobian(vel)

    # Null space of A: each constraint gives its motor's speed.
    dq_syms = sp.Matrix(DQ)
    # Constraint i holds phidot_i alone, with the coefficient r/n (never zero): its
    # unique solution is phidot_i = (n/r) t_i . v_contact_i, and A S = 0 proves it.
    wheel_speeds = sp.Matrix([n / r * (contact_vel[i].T * drives[i])[0] for i in range(N)])
    W, _ = _affine(wheel_speeds, DQ, "wheel speeds", zero_rest=True)
    S = sp.Matrix.vstack(sp.eye(3), W)
    if not is_zero_matrix(A * S):
        raise ModelError("A S", A * S, "zero: S must span the constraint null space")

    # Lagrange-d'Alembert: E = d/dt dT/dQdot - dT/dQ - F = A^T lambda. Split E into
    # its inertial part (from T) and the generalized forces.
    E_inertial = sp.Matrix([rate(T.diff(v)) - T.diff(c) for c, v in zip(coords, vel)])

    # Project with S^T (the multipliers drop out) and substitute the constraint
    # Qdot = S qdot, Qddot = S qddot + Sdot qdot.
    Sdot = S.diff(th) * DQ[2]
    full_vel = S * dq_syms
    full_acc = S * sp.Matrix(DDQ) + Sdot * dq_syms
    on_manifold = {v: full_vel[3 + i] for i, v in enumerate(phidot_syms)}
    on_manifold.update({a_: full_acc[3 + i] for i, a_ in enumerate(phiddot)})

    def reduce(expr: sp.Matrix) -> sp.Matrix:
        return (S.T * expr).xreplace(on_manifold)

    inertial = reduce(E_inertial)
    generalized = reduce(forces)

    M_r, h_T = _affine(inertial, DDQ, "inertial forces")
    G_r, rest = _affine(generalized, tuple(u), "generalized forces")
    minus_D, _ = _affine(rest, DQ, "dissipative forces", zero_rest=True)
    D_r = -minus_D

    # The Coriolis-like matrix in its canonical (Christoffel) factorization for the
    # constrained system: C = S^T (M_f Sdot + C_f S), with C_f from the Christoffel
    # symbols of the full mass matrix M_f.
    M_f = sp.hessian(T, vel)
    C_f = sp.zeros(3 + N, 3 + N)
    for k in range(3 + N):
        for j in range(3 + N):
            C_f[k, j] = sum(
                ((M_f[k, j].diff(coords[i]) + M_f[k, i].diff(coords[j]) - M_f[i, j].diff(coords[k])) / 2 * vel[i]
                 for i in range(3 + N)), sp.Integer(0))
    C_r = _canonical_matrix((S.T * (M_f * Sdot + C_f * S)).xreplace(on_manifold))
    if not is_zero_matrix(C_r * dq_syms - h_T):
        raise ModelError("C qdot", C_r * dq_syms, "equal to the velocity terms of the reduced equations")

    # Normalize by the wheel-rim force per volt: eq. 1 has tau = B u.
    p0 = n**2 * I_0 / r**2
    p1 = n**2 / r**2 * (b_0 + k_t * k_b / R_a)
    p2 = n * k_t / (r * R_a)
    normalize = lambda mat: _canonical_matrix(mat / p2)  # noqa: E731

    wheel_map = _canonical_matrix(W)
    contact_jac = tuple(_canonical_matrix(v.jacobian(dq_syms)) for v in contact_vel)
    return RobotModel(
        M=normalize(M_r), C=normalize(C_r), D=normalize(D_r), B=normalize(G_r),
        p0=p0, p1=p1, p2=p2,
        wheel_map=wheel_map, contact_jacobians=contact_jac,
        kinetic_energy=T, phi_dots=phidot_syms,
    )


def numeric_matrices(model: RobotModel, robot: RobotSpec) -> dict[str, sp.Matrix]:
    """M, C, D, B with the robot's parameter values substituted (still in theta, dtheta),
    in floating point: fresh copies of what :func:`per_robot` keeps for this model and
    robot (the substitution is a structural ``xreplace``: the keys are symbols)."""
    def make() -> dict[str, sp.Matrix]:
        subs = substitutions(robot)
        return {name: mat.xreplace(subs).evalf() for name, mat in model.matrices().items()}

    return {name: mat.copy() for name, mat in per_robot(model, robot, "numeric matrices", make).items()}


#: :func:`per_robot`'s products: ``(weak reference to a model, {(robot digest, what): product})``.
_PER_ROBOT: list[tuple[weakref.ref, dict[tuple[str, str], Any]]] = []


def per_robot(model: RobotModel, robot: RobotSpec, what: str, make: Callable[[], Any]) -> Any:
    """``make()``, made once per process for this model, ``robot`` and ``what`` (a name
    for the product): the numeric forms of the model that the design, the closed loop and
    the certificate each need. A model equal to one seen before (the same derivation read
    back from the cache by another verb of the same process) shares its products. Kept
    while the model is alive; the product must not be mutated by the caller."""
    _PER_ROBOT[:] = [entry for entry in _PER_ROBOT if entry[0]() is not None]
    products = next((found for ref, found in _PER_ROBOT if ref() is model), None)
    if products is None:
        products = next((found for ref, found in _PER_ROBOT if ref() == model), {})
        _PER_ROBOT.append((weakref.ref(model), products))
    key = (robot.digest(), what)
    if key not in products:
        products[key] = make()
    return products[key]


def _cache_clear() -> None:
    derive_layout.cache_clear()
    derive_generic.cache_clear()


derive.cache_clear = _cache_clear  # type: ignore[attr-defined]
