"""The passivity certificate of eq. 1, proven symbolically.

Every check holds for *all* positive parameter values, not only the prototype's:
positivity is decided by SymPy's assumptions on the positive parameter symbols,
and an expression whose sign cannot be proven counts as a failure (a check never
passes by default). Each check reports ``holds`` and a short ``detail``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import sympy as sp

from omr_codegen.model import DDQ, DQ, Q, RobotModel, abstract_constants, canonical, is_zero_matrix, substitutions
from omr_codegen.spec import RobotSpec


@dataclass(frozen=True)
class Check:
    """One certified property: its name, whether it holds, and why."""

    name: str
    holds: bool
    detail: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "holds", bool(self.holds))  # never a NumPy or SymPy boolean

    def as_dict(self) -> dict[str, object]:
        return {"name": self.name, "holds": self.holds, "detail": self.detail}


@dataclass(frozen=True)
class Certificate:
    """A list of checks; it holds when every check holds. ``closed_loop`` carries the
    closed-loop analysis its gate was decided on (:mod:`omr_codegen.closedloop`), when
    the certificate has one, for ``verify`` and the stamp of generated files."""

    checks: tuple[Check, ...] = field(default_factory=tuple)
    closed_loop: object = field(default=None, compare=False)

    @property
    def holds(self) -> bool:
        return all(c.holds for c in self.checks)

    @property
    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.holds]

    def __add__(self, other: "Certificate") -> "Certificate":
        loop = other.closed_loop if other.closed_loop is not None else self.closed_loop
        return Certificate(self.checks + other.checks, loop)

    def as_dict(self) -> dict[str, object]:
        return {"holds": self.holds, "checks": [c.as_dict() for c in self.checks]}

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of every check (name, result, detail)."""
        import hashlib
        import json

        blob = json.dumps(self.as_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    def summary(self) -> str:
        """One line: how many checks hold, and the failing ones by name."""
        n, bad = len(self.checks), self.failures
        if not bad:
            return f"holds ({n} of {n} checks)"
        return f"FAILS ({n - len(bad)} of {n} checks hold; failing: {', '.join(c.name for c in bad)})"


def _is_zero(mat: sp.Matrix) -> bool:
    return is_zero_matrix(mat)


#: Digits to which a number's sign is decided (SymPy's evalf guarantees them).
SIGN_DIGITS = 50


def _sign(number: sp.Expr) -> int | None:
    """The sign of an exact real number: -1, 0, 1, or None when undecided."""
    if number.is_zero:
        return 0
    try:
        value = number.evalf(SIGN_DIGITS, strict=True)
    except (sp.core.evalf.PrecisionExhausted, TypeError, ValueError):
        value = None
    if value is not None and value.is_Number and abs(value) > sp.Float(10) ** (10 - SIGN_DIGITS):
        return 1 if value > 0 else -1
    return 0 if sp.simplify(number) == 0 else None


def provably_positive(expr: sp.Expr, back: dict[sp.Symbol, sp.Expr] | None = None) -> bool:
    """True only when ``expr > 0`` is proven for all values of its (positive) symbols.

    The canonical expansion is a sum of monomials in the symbols with exact numeric
    coefficients (wheel geometry). With every symbol positive, it is positive when
    every coefficient is >= 0 and one is > 0; each coefficient's sign is decided
    exactly or to :data:`SIGN_DIGITS` guaranteed digits. Otherwise SymPy's
    assumptions decide, on the factored form. Undecided is False. ``back`` maps
    stand-in symbols in ``expr`` to the constants they stand for
    (:func:`~omr_codegen.model.abstract_constants`).
    """
    expr = sp.sympify(expr)
    if back:
        expr_ = expr
    else:
        expr_, back = abstract_constants(expr)
    symbols = sorted(expr_.free_symbols - set(back), key=str)
    expr = expr_.xreplace(back)
    if symbols and all(s.is_positive for s in symbols):
        abstracted = expr_
        coefficients: dict[sp.Expr, sp.Expr] = {}
        for term in sp.Add.make_args(sp.expand(abstracted)):
            coeff, monomial = term.as_independent(*symbols, as_Add=False)
            coefficients[monomial] = coefficients.get(monomial, 0) + coeff
        signs = [_sign(c.xreplace(back)) for c in coefficients.values()]
        if None not in signs and min(signs) >= 0 and max(signs) > 0:
            return True
    e = canonical(expr)
    return e.is_positive is True or sp.factor(e).is_positive is True


def _symmetric(name: str, mat: sp.Matrix) -> Check:
    ok = _is_zero(mat - mat.T)
    return Check(f"{name} symmetric", ok, f"{name} - {name}^T = 0" if ok else f"{name} - {name}^T != 0")


def body_rotation(theta: sp.Expr = Q[2]) -> sp.Matrix:
    """``T(theta) = diag(R(theta), 1)``: body-frame generalized forces to world-frame."""
    c, s = sp.cos(theta), sp.sin(theta)
    return sp.Matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rotates_with_body(mat: sp.Matrix, sides: int = 2) -> bool:
    """True when ``mat(theta) = T(theta) mat(0) T(theta)^T`` (``sides=2``) or
    ``T(theta) mat(0)`` (``sides=1``) identically: the matrix is the body-frame one
    seen from the world, so its definiteness and rank do not depend on theta."""
    T = body_rotation()
    at_0 = mat.subs(Q[2], 0)
    return _is_zero(mat - (T * at_0 * T.T if sides == 2 else T * at_0))


def _positive_definite(name: str, mat: sp.Matrix) -> Check:
    """Sylvester's criterion on ``mat(0)`` after proving ``mat(theta) = T mat(0) T^T``
    (for a constant matrix that is trivial): every leading principal minor provably
    positive."""
    if not rotates_with_body(mat):
        return Check(f"{name} positive definite", False,
                     f"{name}(theta) != T(theta) {name}(0) T(theta)^T: its definiteness would depend on theta")
    body = mat.subs(Q[2], 0)
    stand_in, back = _abstract_matrix(body)
    for k in range(1, mat.rows + 1):
        minor = stand_in[:k, :k].det(method="berkowitz")
        if not provably_positive(minor, back):
            return Check(f"{name} positive definite", False,
                         f"leading minor {k} = {minor} is not provably positive for all positive parameters")
    moving = "" if body == mat else f"; {name}(theta) = T(theta) {name}(0) T(theta)^T, so for every theta"
    return Check(f"{name} positive definite", True,
                 f"all {mat.rows} leading principal minors are positive for all positive parameters{moving}")


def _abstract_matrix(mat: sp.Matrix) -> tuple[sp.Matrix, dict[sp.Symbol, sp.Expr]]:
    """:func:`~omr_codegen.model.abstract_constants` over a whole matrix (one map)."""
    flat, back = abstract_constants(sp.Matrix([list(mat)]))
    return sp.Matrix(mat.rows, mat.cols, list(flat)), back


def _time_derivative(mat: sp.Matrix) -> sp.Matrix:
    """d/dt of a matrix of (q, qdot), along trajectories."""
    coords = list(Q) + list(DQ)
    rates = list(DQ) + list(DDQ)
    return mat.applyfunc(lambda e: sum(e.diff(c) * r for c, r in zip(coords, rates)))


def _eigenvalue_bounds(M: sp.Matrix, robot: RobotSpec | None, definite: Check) -> Check:
    """Property 1: ``lambda_min ||x||^2 <= x^T M(theta) x <= lambda_max ||x||^2`` with
    bounds independent of theta. ``definite`` is M's :func:`_positive_definite` check,
    which proved ``M(theta) = T M(0) T^T`` (a similarity, so the eigenvalues are those
    of ``M(0)``) and ``M(0)`` positive definite: the bounds are closed forms when
    ``M(0)`` is diagonal, positive by that definiteness otherwise, and quoted at the
    robot's values."""
    name = "Property 1 eigenvalue bounds"
    if not definite.holds:
        return Check(name, False, f"the bounds need M positive definite for every theta, not proven: {definite.detail}")
    body = M.subs(Q[2], 0)
    diagonal = _is_zero(body - sp.diag(*body.diagonal()))
    if diagonal:
        eigs = [canonical(e) for e in body.diagonal()]
        ok = all(provably_positive(e) for e in eigs)
        detail = f"lambda(M) = {{{', '.join(map(str, eigs))}}} for every theta"
    else:
        ok = True
        detail = "lambda(M(theta)) = lambda(M(0)) for every theta, all positive as M(0) is positive definite"
    if robot is not None:
        import numpy as np

        at = np.array(body.subs(substitutions(robot)).evalf(30).tolist(), dtype=float)
        values = np.linalg.eigvalsh((at + at.T) / 2)
        detail += f"; at this robot {values.min():.6g} <= x^T M x / |x|^2 <= {values.max():.6g}"
    return Check(name, ok, detail if ok else f"an eigenvalue of M is not provably positive: {detail}")


def _full_row_rank(B: sp.Matrix) -> Check:
    """``B(theta) = T(theta) B(0)`` and ``det(B(0) B(0)^T) > 0``: B has full row rank
    for every theta, and the minimum-norm right inverse ``B^T (B B^T)^-1`` exists."""
    name = "B full row rank"
    if not rotates_with_body(B, sides=1):
        return Check(name, False, "B(theta) != T(theta) B(0): its rank would depend on theta")
    body = B.subs(Q[2], 0)
    stand_in, back = _abstract_matrix(body)
    det = (stand_in * stand_in.T).det(method="berkowitz")
    ok = provably_positive(det, back)
    det = det.xreplace(back)
    shown = sp.factor(det) if len(str(det)) < 200 else f"{float(det.evalf(20)):.12g}"
    return Check(name, ok,
                 f"B(theta) = T(theta) B(0) with det(B(0) B(0)^T) = {shown} > 0, so "
                 f"u = B^T (B B^T)^-1 tau inverts it for all {B.cols} motors" if ok else
                 f"det(B(0) B(0)^T) = {shown} is not provably positive: some motion is undriven")


def certify(model: RobotModel, robot: RobotSpec | None = None) -> Certificate:
    """Certify the passivity properties of ``model`` (eq. 1), any wheel layout.

    Takes the derived model (or a deliberately corrupted copy, for tests) and an
    optional robot whose values are quoted in the eigenvalue bounds. Returns a
    :class:`Certificate` with the checks: M symmetric, M positive definite,
    Mdot - 2C skew-symmetric, D symmetric, D positive definite, the energy
    balance, Property 1's eigenvalue bounds, and B of full row rank, each for every
    positive value of the parameters and every theta.
    """
    M, C, D, B = model.M, model.C, model.D, model.B
    dq = sp.Matrix(DQ)
    m_definite = _positive_definite("M", M)
    checks = [_symmetric("M", M), m_definite]

    N = _time_derivative(M) - 2 * C
    skew = _is_zero(N + N.T)
    checks.append(Check(
        "Mdot - 2C skew-symmetric", skew,
        "N + N^T = 0 for N = Mdot - 2C (Property 2)" if skew else
        f"N + N^T = {(N + N.T).applyfunc(canonical).tolist()} != 0 for N = Mdot - 2C"))

    checks += [_symmetric("D", D), _positive_definite("D", D)]

    # Energy balance on the equations of motion, for an arbitrary input tau: with
    # H = 1/2 qd^T M qd, dH/dt = dH/dq qd + qd^T M qdd (M symmetric, checked above),
    # and M qdd = tau - (C + D) qd on the equations of motion.
    tau = sp.Matrix(sp.symbols("tau_x tau_y tau_theta", real=True))
    H = (dq.T * M * dq)[0] / 2
    dH = sum(H.diff(c) * v for c, v in zip(Q, DQ)) + (dq.T * (tau - (C + D) * dq))[0]
    balance = canonical(dH - (dq.T * tau)[0] + (dq.T * D * dq)[0])
    checks.append(Check(
        "energy balance", balance == 0,
        "d/dt(1/2 qd^T M qd) = qd^T tau - qd^T D qd on the equations of motion, so tau -> qd is "
        "output strictly passive" if balance == 0 else f"residual {balance} != 0"))

    checks.append(_eigenvalue_bounds(M, robot, m_definite))
    checks.append(_full_row_rank(B))
    return Certificate(tuple(checks))
