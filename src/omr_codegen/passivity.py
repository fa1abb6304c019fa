"""The passivity certificate of eq. 1, proven symbolically.

Every check holds for *all* positive parameter values, not only the prototype's:
positivity is decided by SymPy's assumptions on the positive parameter symbols,
and an expression whose sign cannot be proven counts as a failure (a check never
passes by default). Each check reports ``holds`` and a short ``detail``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import sympy as sp

from omr_codegen.model import DDQ, DQ, Q, RobotModel, substitutions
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
    """A list of checks; it holds when every check holds."""

    checks: tuple[Check, ...] = field(default_factory=tuple)

    @property
    def holds(self) -> bool:
        return all(c.holds for c in self.checks)

    @property
    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.holds]

    def __add__(self, other: "Certificate") -> "Certificate":
        return Certificate(self.checks + other.checks)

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
    return all(sp.simplify(sp.expand_trig(e)) == 0 for e in mat)


def provably_positive(expr: sp.Expr) -> bool:
    """True only when SymPy proves ``expr > 0`` under the symbols' assumptions."""
    return sp.factor(sp.simplify(expr)).is_positive is True


def _symmetric(name: str, mat: sp.Matrix) -> Check:
    ok = _is_zero(mat - mat.T)
    return Check(f"{name} symmetric", ok, f"{name} - {name}^T = 0" if ok else f"{name} - {name}^T != 0")


def _positive_definite(name: str, mat: sp.Matrix) -> Check:
    """Sylvester's criterion: every leading principal minor provably positive."""
    for k in range(1, mat.rows + 1):
        minor = sp.factor(sp.simplify(mat[:k, :k].det()))
        if not provably_positive(minor):
            return Check(f"{name} positive definite", False,
                         f"leading minor {k} = {minor} is not positive for all positive parameters")
    return Check(f"{name} positive definite", True,
                 f"all {mat.rows} leading principal minors are positive for all positive parameters")


def _time_derivative(mat: sp.Matrix) -> sp.Matrix:
    """d/dt of a matrix of (q, qdot), along trajectories."""
    coords = list(Q) + list(DQ)
    rates = list(DQ) + list(DDQ)
    return mat.applyfunc(lambda e: sum(e.diff(c) * r for c, r in zip(coords, rates)))


def certify(model: RobotModel, robot: RobotSpec | None = None) -> Certificate:
    """Certify the passivity properties of ``model`` (eq. 1).

    Takes the derived model (or a deliberately corrupted copy, for tests) and an
    optional robot whose values are quoted in the eigenvalue bounds. Returns a
    :class:`Certificate` with the checks: M symmetric, M positive definite,
    Mdot - 2C skew-symmetric, D symmetric, D positive definite, the energy
    balance, Property 1's eigenvalue bounds, and B invertible.
    """
    M, C, D, B = model.M, model.C, model.D, model.B
    dq = sp.Matrix(DQ)
    checks = [_symmetric("M", M), _positive_definite("M", M)]

    N = _time_derivative(M) - 2 * C
    skew = _is_zero(N + N.T)
    checks.append(Check(
        "Mdot - 2C skew-symmetric", skew,
        "N + N^T = 0 for N = Mdot - 2C (Property 2)" if skew else
        f"N + N^T = {sp.simplify(N + N.T).tolist()} != 0 for N = Mdot - 2C"))

    checks += [_symmetric("D", D), _positive_definite("D", D)]

    # Energy balance on the equations of motion, for an arbitrary input tau.
    tau = sp.Matrix(sp.symbols("tau_x tau_y tau_theta", real=True))
    H = (dq.T * M * dq)[0] / 2
    qdd = M.LUsolve(tau - (C + D) * dq)
    dH = sum(H.diff(c) * v for c, v in zip(Q, DQ)) + sum(H.diff(v) * a for v, a in zip(DQ, qdd))
    balance = sp.simplify(dH - (dq.T * tau)[0] + (dq.T * D * dq)[0])
    checks.append(Check(
        "energy balance", balance == 0,
        "d/dt(1/2 qd^T M qd) = qd^T tau - qd^T D qd on the equations of motion, so tau -> qd is "
        "output strictly passive" if balance == 0 else f"residual {balance} != 0"))

    # Property 1: the eigenvalue bounds of M as expressions.
    eigs = [sp.simplify(e) for e in M.eigenvals(multiple=True)]
    eig_ok = all(provably_positive(e) for e in eigs)
    lam_min, lam_max = sp.Min(*eigs), sp.Max(*eigs)
    detail = f"lambda_min(M) = {lam_min}, lambda_max(M) = {lam_max}"
    if robot is not None:
        values = [float(e.subs(substitutions(robot))) for e in eigs]
        detail += f"; at this robot {min(values):.6g} <= x^T M x / |x|^2 <= {max(values):.6g}"
    checks.append(Check("Property 1 eigenvalue bounds", eig_ok, detail if eig_ok else
                        f"an eigenvalue of M is not positive for all positive parameters: {eigs}"))

    # B is invertible with the closed-form inverse B^T (B B^T)^-1.
    BBt = sp.simplify(B * B.T)
    det = sp.factor(sp.simplify(sp.expand_trig(B.det())))
    diagonal = _is_zero(BBt - sp.diag(*BBt.diagonal()))
    inv_ok = diagonal and provably_positive(det**2)
    checks.append(Check(
        "B invertible", inv_ok,
        f"det B = {det}, B B^T = diag{tuple(BBt.diagonal())}, so B^-1 = B^T (B B^T)^-1" if inv_ok else
        f"det B = {det}, B B^T = {BBt.tolist()}"))
    return Certificate(tuple(checks))
