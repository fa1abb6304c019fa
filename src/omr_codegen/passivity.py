"""The passivity certificate of eq. 1, proven symbolically.

Every check holds for *all* positive parameter values, not only the prototype's:
a polynomial in the positive parameters is positive when its coefficients are >= 0
and one > 0, each coefficient's sign proven by interval arithmetic (Arb balls,
:func:`interval_sign`); SymPy's assumptions are the fallback for expressions of the
parameters alone. An expression whose sign cannot be proven counts as a failure (a
check never passes by default). The identities are exact algebra (canonical forms),
proven on the generic geometry when the model is derive_layout's. Each check reports
``holds`` and a short ``detail``.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from omr_codegen.certificate import Certificate, Check  # noqa: F401 (defined there, used here and re-exported)
from omr_codegen.model import DDQ, DQ, Q, RobotModel, canonical, is_zero_matrix, substitutions
from omr_codegen.spec import RobotSpec


def _is_zero(mat: sp.Matrix) -> bool:
    return is_zero_matrix(mat)


#: Working precisions (bits) at which a sign is decided by interval arithmetic, tried
#: in turn until the enclosure excludes zero (2048 bits are about 616 digits).
PRECISIONS = (64, 128, 256, 512, 1024, 2048)


class _Unsupported(Exception):
    """An expression the interval evaluator has no rigorous enclosure for."""


def enclose(number: sp.Expr, bits: int) -> "flint.arb":
    """A rigorous enclosure of the exact real constant ``number`` at ``bits`` of working
    precision: an Arb ball (python-flint) that contains its value.

    Handles rationals, binary floats (exact), pi, E, sums, products, integer powers,
    rational powers of a positive base, and sin, cos, tan (of rational multiples of pi
    through Arb's exact ``*_pi_fmpq`` functions). Raises ``_Unsupported`` for anything
    else; a ball never lies (Arb's error bounds are rigorous), so a sign read off a
    ball that excludes zero is a proof.
    """
    import flint

    old = flint.ctx.prec
    flint.ctx.prec = bits
    try:
        return _enclose(sp.sympify(number))
    finally:
        flint.ctx.prec = old


def _enclose(e: sp.Expr) -> "flint.arb":
    from flint import arb, fmpq, fmpz

    if e.is_Rational:
        return arb(fmpq(int(e.p), int(e.q)))
    if e.is_Float:
        sign, man, exp, _ = e._mpf_
        if not man and exp:  # inf or nan
            raise _Unsupported(e)
        return (-1 if sign else 1) * arb(fmpz(int(man))) * arb(2) ** int(exp)
    if e is sp.pi:
        return arb.pi()
    if e is sp.E:
        return arb(1).exp()
    if e.is_Add:
        out = arb(0)
        for a in e.args:
            out += _enclose(a)
        return out
    if e.is_Mul:
        out = arb(1)
        for a in e.args:
            out *= _enclose(a)
        return out
    if e.is_Pow:
        base, exp = e.args
        if exp.is_Integer:
            return _enclose(base) ** int(exp)
        if exp.is_Rational:
            b = _enclose(base)
            if not b > 0:
                raise _Unsupported(e)
            return b ** arb(fmpq(int(exp.p), int(exp.q)))
        raise _Unsupported(e)
    if isinstance(e, (sp.sin, sp.cos, sp.tan)):
        (arg,) = e.args
        turns = arg / sp.pi
        if turns.is_Rational:
            q = fmpq(int(turns.p), int(turns.q))
            s, c = arb.sin_pi_fmpq(q), arb.cos_pi_fmpq(q)
        else:
            x = _enclose(arg)
            s, c = x.sin(), x.cos()
        return s if isinstance(e, sp.sin) else c if isinstance(e, sp.cos) else s / c
    raise _Unsupported(e)


def interval_sign(number: sp.Expr) -> tuple[int | None, int]:
    """The sign of an exact real constant by interval arithmetic: ``(sign, bits)``.

    The precision is raised through :data:`PRECISIONS` until the enclosure
    (:func:`enclose`) excludes zero; then ``sign`` is -1 or 1, proven, and ``bits`` the
    precision that proved it. A number SymPy knows to be zero gives 0. When no
    enclosure excludes zero (the number may be zero, or an unsupported form), ``sign``
    is None, undecided: never a guess.
    """
    if number.is_zero:
        return 0, 0
    for bits in PRECISIONS:
        try:
            ball = enclose(number, bits)
        except (_Unsupported, ZeroDivisionError, ValueError):
            return None, bits
        if ball > 0:
            return 1, bits
        if ball < 0:
            return -1, bits
    return None, PRECISIONS[-1]


def _sign(number: sp.Expr) -> int | None:
    """The sign of an exact real number: -1, 0, 1, or None when undecided (intervals
    first, then an exact zero test)."""
    sign, _ = interval_sign(number)
    if sign is None and canonical(number) == 0:
        return 0
    return sign


@dataclass(frozen=True)
class Positivity:
    """Whether an expression was proven positive for all positive values of its
    symbols, and how: ``holds``, and ``why`` (the method, and the precision of the
    interval proofs; or what was undecided)."""

    holds: bool
    why: str

    def __bool__(self) -> bool:
        return self.holds


class _Laurent:
    """Entries of a matrix as polynomials over Q in the positive parameters and in
    stand-ins for the numeric constants (trigonometric values of the geometry,
    radicals): python-flint's ``fmpq_mpoly``, so that products and determinants are
    exact and fast. Negative powers of a parameter (the model divides by p2) are
    cleared by scaling each row by a monomial, which changes no sign."""

    def __init__(self, mat: sp.Matrix):
        from flint import fmpq, fmpq_mpoly_ctx

        entries = [sp.expand(e) for e in mat]
        symbols = sorted(set().union(*(e.free_symbols for e in entries)), key=str)
        if not all(s.is_positive for s in symbols):
            raise _Unsupported("a symbol not known to be positive")
        self.params = symbols
        atoms: dict[sp.Expr, int] = {}
        terms: list[list[tuple[dict[int, int], dict[int, int], sp.Rational]]] = []
        index = {s: i for i, s in enumerate(symbols)}
        for e in entries:
            parsed = []
            for term in sp.Add.make_args(e):
                if term == 0:
                    continue
                coeff, rest = term.as_coeff_Mul()
                pexp: dict[int, int] = {}
                aexp: dict[int, int] = {}
                for factor in sp.Mul.make_args(rest):
                    base, power = factor.as_base_exp()
                    if base in index and power.is_Integer:
                        pexp[index[base]] = pexp.get(index[base], 0) + int(power)
                    elif not factor.free_symbols:
                        atom, k = (base, int(power)) if power.is_Integer and power > 0 else (factor, 1)
                        slot = atoms.setdefault(atom, len(atoms))
                        aexp[slot] = aexp.get(slot, 0) + k
                    else:
                        raise _Unsupported(factor)
                parsed.append((pexp, aexp, sp.Rational(coeff)))
            terms.append(parsed)
        self.atoms = list(atoms)
        rows, cols = mat.shape
        # Row scaling: row i times prod_p p^shift_i[p], every exponent then >= 0.
        self.shifts = []
        for i in range(rows):
            shift = [0] * len(symbols)
            for parsed in terms[i * cols:(i + 1) * cols]:
                for pexp, _, _ in parsed:
                    for j, k in pexp.items():
                        shift[j] = max(shift[j], -k)
            self.shifts.append(shift)
        names = [f"p{i}" for i in range(len(symbols))] + [f"a{i}" for i in range(len(self.atoms))]
        self.ctx = fmpq_mpoly_ctx.get(tuple(names) or ("one",), "lex")
        width = len(names) or 1
        self.rows = []
        for i in range(rows):
            row = []
            for parsed in terms[i * cols:(i + 1) * cols]:
                data: dict[tuple[int, ...], object] = {}
                for pexp, aexp, coeff in parsed:
                    exps = [0] * width
                    for j in range(len(symbols)):
                        exps[j] = pexp.get(j, 0) + self.shifts[i][j]
                    for j, k in aexp.items():
                        exps[len(symbols) + j] = k
                    key = tuple(exps)
                    data[key] = data.get(key, 0) + fmpq(int(coeff.p), int(coeff.q))
                row.append(self.ctx.from_dict({k: v for k, v in data.items() if v != 0}))
            self.rows.append(row)

    def leading_minor(self, k: int):
        """The k-th leading principal minor of the (row-scaled) matrix."""
        return _det([row[:k] for row in self.rows[:k]], self.ctx)

    def gram_det(self):
        """det(A A^T) of the (row-scaled) matrix A."""
        n, m = len(self.rows), len(self.rows[0])
        zero = self.ctx.from_dict({})
        gram = [[sum((self.rows[i][j] * self.rows[k][j] for j in range(m)), zero) for k in range(n)]
                for i in range(n)]
        return _det(gram, self.ctx)

    def positivity(self, poly) -> Positivity:
        """Whether ``poly`` (over this matrix's parameters and stand-ins) is positive for
        all positive parameters: every coefficient of its expansion in them (a
        polynomial in the constants, evaluated by interval arithmetic) >= 0, one > 0."""
        from flint import arb, fmpq

        import flint

        n = len(self.params)
        groups: dict[tuple[int, ...], list[tuple[tuple[int, ...], object]]] = {}
        for exps, coeff in poly.to_dict().items():
            groups.setdefault(tuple(exps[:n]), []).append((tuple(exps[n:]), coeff))
        if not groups:
            return Positivity(False, "it is identically zero")
        used, positive = 0, False
        for monomial, group in groups.items():
            sign = None
            for bits in PRECISIONS:
                old = flint.ctx.prec
                flint.ctx.prec = bits
                try:
                    values = [enclose(a, bits) for a in self.atoms]
                    total = arb(0)
                    for aexp, coeff in group:
                        term = arb(fmpq(coeff))
                        for v, k in zip(values, aexp):
                            if k:
                                term *= v ** k
                        total += term
                except (_Unsupported, ZeroDivisionError, ValueError):
                    break
                finally:
                    flint.ctx.prec = old
                if total > 0 or total < 0:
                    sign, used = (1 if total > 0 else -1), max(used, bits)
                    break
            if sign is None:
                exact = self._group_expr(group)
                if canonical(exact) == 0:
                    continue
                return Positivity(False, f"the sign of its coefficient of {self._monomial(monomial)} is undecided "
                                         f"(no interval enclosure up to {PRECISIONS[-1]} bits excludes zero)")
            if sign < 0:
                return Positivity(False, f"its coefficient of {self._monomial(monomial)} is negative")
            positive = True
        if not positive:
            return Positivity(False, "no coefficient is positive")
        return Positivity(True, f"its coefficients in the parameters are all >= 0 and one > 0, "
                                f"their signs proven by interval arithmetic (Arb balls that exclude zero at up to "
                                f"{used} bits: a proof)")

    def _group_expr(self, group) -> sp.Expr:
        return sp.Add(*(sp.Rational(str(c)) * sp.Mul(*(a ** k for a, k in zip(self.atoms, aexp)))
                        for aexp, c in group))

    def _monomial(self, exps: tuple[int, ...]) -> str:
        return str(sp.Mul(*(s ** k for s, k in zip(self.params, exps)))) if any(exps) else "1"

    def expr(self, poly, rows: int, power: int = 1) -> sp.Expr:
        """``poly`` (a minor of the first ``rows`` rows, or with ``power=2`` of their
        Gram matrix) as a SymPy expression of the original matrix: stand-ins put back,
        the row scaling undone."""
        n = len(self.params)
        out = []
        for exps, c in poly.to_dict().items():
            out.append(sp.Rational(str(c)) * sp.Mul(*(s ** k for s, k in zip(self.params, exps[:n])))
                       * sp.Mul(*(a ** k for a, k in zip(self.atoms, exps[n:]))))
        scale = sp.Mul(*(s ** (power * sum(self.shifts[i][j] for i in range(rows))) for j, s in enumerate(self.params)))
        return sp.Add(*out) / scale


def _det(rows: list[list[object]], ctx) -> object:
    """Determinant by Laplace expansion along the first row (the matrices here are at
    most 3x3)."""
    n = len(rows)
    if n == 1:
        return rows[0][0]
    if n == 2:
        return rows[0][0] * rows[1][1] - rows[0][1] * rows[1][0]
    out = ctx.from_dict({})
    for j in range(n):
        if rows[0][j].is_zero():
            continue
        sub = [row[:j] + row[j + 1:] for row in rows[1:]]
        term = rows[0][j] * _det(sub, ctx)
        out = out + term if j % 2 == 0 else out - term
    return out


def provably_positive(expr: sp.Expr, back: dict[sp.Symbol, sp.Expr] | None = None) -> bool:
    """True only when ``expr > 0`` is proven for all values of its (positive) symbols.

    The expansion is a sum of monomials in the symbols with exact numeric
    coefficients (wheel geometry). With every symbol positive, it is positive when
    every coefficient is >= 0 and one is > 0; each coefficient's sign is proven by
    interval arithmetic (Arb balls, :data:`PRECISIONS`). Otherwise SymPy's
    assumptions decide, on the canonical and the factored form. Undecided is False. ``back``
    maps stand-in symbols in ``expr`` to the constants they stand for
    (:func:`~omr_codegen.model.abstract_constants`).
    """
    expr = sp.sympify(expr)
    if back:
        expr = expr.xreplace(back)
    return bool(_positivity(expr))


def _positivity(expr: sp.Expr) -> Positivity:
    """:func:`provably_positive` with the reason."""
    try:
        poly = _Laurent(sp.Matrix([[expr]]))
        found = poly.positivity(poly.leading_minor(1))
    except _Unsupported:
        found = Positivity(False, "it is not a polynomial in positive parameters")
    if found:
        return found
    e = canonical(expr)
    if e.is_positive is True or sp.factor(e).is_positive is True:
        return Positivity(True, "SymPy's assumptions prove it positive for all positive parameters")
    return found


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


def _positive_definite(name: str, mat: sp.Matrix, turns: bool | None = None) -> Check:
    """Sylvester's criterion on ``mat(0)`` after proving ``mat(theta) = T mat(0) T^T``
    (for a constant matrix that is trivial): every leading principal minor provably
    positive (:class:`_Laurent`). ``turns`` is that identity when already proven
    (on the generic geometry), None to prove it here."""
    if not (rotates_with_body(mat) if turns is None else turns):
        return Check(f"{name} positive definite", False,
                     f"{name}(theta) != T(theta) {name}(0) T(theta)^T: its definiteness would depend on theta")
    body = mat.subs(Q[2], 0)
    reasons = set()
    try:
        poly = _Laurent(body)
    except _Unsupported:
        poly = None
    for k in range(1, mat.rows + 1):
        found = poly.positivity(poly.leading_minor(k)) if poly is not None else Positivity(False, "")
        if not found:
            minor = poly.expr(poly.leading_minor(k), k) if poly is not None else body[:k, :k].det(method="berkowitz")
            fallback = _positivity(minor) if poly is None or ("negative" in found.why and not poly.atoms) else found
            if not fallback:
                why = f" ({fallback.why})" if fallback.why else ""
                return Check(f"{name} positive definite", False,
                             f"leading minor {k} = {minor} is not provably positive for all positive parameters{why}")
            found = fallback
        reasons.add(found.why)
    moving = "" if body == mat else f"; {name}(theta) = T(theta) {name}(0) T(theta)^T, so for every theta"
    return Check(f"{name} positive definite", True,
                 f"all {mat.rows} leading principal minors are positive for all positive parameters ("
                 f"each minor: {'; '.join(sorted(reasons))}){moving}")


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


def _full_row_rank(B: sp.Matrix, turns: bool | None = None) -> Check:
    """``B(theta) = T(theta) B(0)`` and ``det(B(0) B(0)^T) > 0``: B has full row rank
    for every theta, and the minimum-norm right inverse ``B^T (B B^T)^-1`` exists.
    ``turns`` is the first identity when already proven, None to prove it here."""
    name = "B full row rank"
    if not (rotates_with_body(B, sides=1) if turns is None else turns):
        return Check(name, False, "B(theta) != T(theta) B(0): its rank would depend on theta")
    body = B.subs(Q[2], 0)
    try:
        poly = _Laurent(body)
        gram = poly.gram_det()
        found = poly.positivity(gram)
        det = poly.expr(gram, body.rows, power=2)
    except _Unsupported:
        poly = None
        det = sp.expand((body * body.T).det(method="berkowitz"))
        found = _positivity(det)
    if not found and "negative" in found.why and poly is not None and not poly.atoms:
        found = _positivity(det)
    shown = sp.factor(det) if len(str(det)) < 200 else f"{float(det.evalf(20)):.12g}"
    return Check(name, bool(found),
                 f"B(theta) = T(theta) B(0) with det(B(0) B(0)^T) = {shown} > 0 ({found.why}), so "
                 f"u = B^T (B B^T)^-1 tau inverts it for all {B.cols} motors" if found else
                 f"det(B(0) B(0)^T) = {shown} is not provably positive ({found.why}): some motion is undriven")


#: The identities of each generic model already proven, by the model's id (with the
#: model, so that the id stays its own).
_GENERIC_PROOFS: dict[int, tuple[RobotModel, dict[str, object]]] = {}


def _generic_of(model: RobotModel) -> RobotModel | None:
    """``model.generic`` when ``model``'s M, C, D and B are exactly what
    :func:`~omr_codegen.model.derive_layout` makes of it for ``model.wheels`` (the
    generic matrices with the geometry put in, in canonical form); None otherwise (a
    model built or changed by hand, whose identities are then proven directly). A model
    read back from the cache (unpickled: its generic model an equal copy, not this
    process's) is recognised by value, and this process's generic model is returned, so
    the certificate is the same, byte for byte, whichever way the model came."""
    from omr_codegen.model import derive_layout

    if model.generic is None or not model.wheels:
        return None
    made = derive_layout(model.wheels)
    if made.generic is not model.generic and made.generic != model.generic:
        return None
    if all(getattr(model, k) is getattr(made, k) or getattr(model, k) == getattr(made, k) for k in "MCDB"):
        return made.generic
    return None


def _identities(model: RobotModel) -> dict[str, object]:
    """The exact identities of the certificate on ``model``: symmetry of M and D, each
    of M, D and B turning with the body, the skew symmetry of Mdot - 2C and the energy
    balance (its residual under ``"energy residual"``)."""
    M, C, D, B = model.M, model.C, model.D, model.B
    dq = sp.Matrix(DQ)
    N = _time_derivative(M) - 2 * C
    # Energy balance on the equations of motion, for an arbitrary input tau: with
    # H = 1/2 qd^T M qd, dH/dt = dH/dq qd + qd^T M qdd (M symmetric, checked too),
    # and M qdd = tau - (C + D) qd on the equations of motion.
    tau = sp.Matrix(sp.symbols("tau_x tau_y tau_theta", real=True))
    H = (dq.T * M * dq)[0] / 2
    dH = sum(H.diff(c) * v for c, v in zip(Q, DQ)) + (dq.T * (tau - (C + D) * dq))[0]
    balance = canonical(dH - (dq.T * tau)[0] + (dq.T * D * dq)[0])
    return {
        "M symmetric": _is_zero(M - M.T), "D symmetric": _is_zero(D - D.T),
        "M turns": rotates_with_body(M), "D turns": rotates_with_body(D), "B turns": rotates_with_body(B, sides=1),
        "skew": _is_zero(N + N.T), "energy": balance == 0, "energy residual": balance,
        "skew residual": N + N.T,
    }


def _generic_identities(generic: RobotModel) -> dict[str, object]:
    """:func:`_identities` of a generic model, proven once per process."""
    if id(generic) not in _GENERIC_PROOFS or _GENERIC_PROOFS[id(generic)][0] is not generic:
        _GENERIC_PROOFS[id(generic)] = (generic, _identities(generic))
    return _GENERIC_PROOFS[id(generic)][1]


def certify(model: RobotModel, robot: RobotSpec | None = None) -> Certificate:
    """Certify the passivity properties of ``model`` (eq. 1), any wheel layout.

    Takes the derived model (or a deliberately corrupted copy, for tests) and an
    optional robot whose values are quoted in the eigenvalue bounds. Returns a
    :class:`Certificate` with the checks: M symmetric, M positive definite,
    Mdot - 2C skew-symmetric, D symmetric, D positive definite, the energy
    balance, Property 1's eigenvalue bounds, and B of full row rank, each for every
    positive value of the parameters and every theta.
    """
    M, D, B = model.M, model.D, model.B
    generic = _generic_of(model)
    facts = _generic_identities(generic) if generic is not None else _identities(model)
    where = (f" (proven on the generic geometry X_i, Y_i, A_i, B_i of {generic.B.cols} wheels, so for every "
             f"layout of them, this one included)") if generic is not None else ""
    m_definite = _positive_definite("M", M, facts["M turns"])
    checks = [Check("M symmetric", facts["M symmetric"],
                    f"M - M^T = 0{where}" if facts["M symmetric"] else "M - M^T != 0"), m_definite]
    skew = facts["skew"]
    checks.append(Check(
        "Mdot - 2C skew-symmetric", skew,
        f"N + N^T = 0 for N = Mdot - 2C (Property 2){where}" if skew else
        f"N + N^T = {facts['skew residual'].applyfunc(canonical).tolist()} != 0 for N = Mdot - 2C"))
    checks += [Check("D symmetric", facts["D symmetric"],
                     f"D - D^T = 0{where}" if facts["D symmetric"] else "D - D^T != 0"),
               _positive_definite("D", D, facts["D turns"])]
    balance = facts["energy residual"]
    checks.append(Check(
        "energy balance", facts["energy"],
        "d/dt(1/2 qd^T M qd) = qd^T tau - qd^T D qd on the equations of motion, so tau -> qd is "
        f"output strictly passive{where}" if facts["energy"] else f"residual {balance} != 0"))
    checks.append(_eigenvalue_bounds(M, robot, m_definite))
    checks.append(_full_row_rank(B, facts["B turns"]))
    return Certificate(tuple(checks))
