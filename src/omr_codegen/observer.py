"""The modified GPI observer (eq. 9): gains and the observer error system.

Per channel (x, y, theta) the observer of order ``p`` has the states
``e1_hat, e2_hat, w1_hat, ..., wp_hat``. The paper's printed eq. 9 lost the input
of the second line; docs/paper-decisions.md section 4 restores it::

    d/dt e1_hat = e2_hat - Lambda e1_hat + (lambda_{p+1} - Lambda) e_tilde
    d/dt e2_hat = b tau + w1_hat + lambda_p e_tilde        (tau, w1_hat restored)
    d/dt w1_hat = w2_hat + lambda_{p-1} e_tilde
    ...
    d/dt wp_hat = lambda_0 e_tilde,         e_tilde = e - e1_hat

``e2_hat`` estimates ``s = edot + Lambda e`` and ``b`` is the input gain the observer assumes
(the paper's eq. 8 takes M = I, so b = 1; docs/paper-decisions.md section 10). The restored
form is the one whose
error dynamics are autonomous with characteristic polynomial
``s^(p+2) + lambda_{p+1} s^(p+1) + ... + lambda_0`` (eq. 10); :func:`verify_observer`
proves it, and shows that the printed form is not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence

import sympy as sp

from omr_codegen.errors import ConfigError
from omr_codegen.passivity import Certificate, Check

Form = Literal["reconstructed", "printed"]

S = sp.Symbol("s")


def _exact(value: sp.Expr | float) -> sp.Expr:
    """A finite float as the exact rational it stores; anything else sympified."""
    if isinstance(value, float) and math.isfinite(value):
        return sp.Rational(value)
    return sp.sympify(value)


def observer_gains(order: int, omega: sp.Expr | float) -> list[sp.Expr]:
    """Gains ``[lambda_0, ..., lambda_{p+1}]`` placing all poles at ``-omega`` (eq. 11).

    ``lambda_i = binom(p+2, i) omega^(p+2-i)``, from expanding ``(s + omega)^(p+2)``.
    ``omega`` may be a number or a SymPy expression. Raises :class:`ConfigError`
    for ``order < 1`` or a non-positive or non-finite numeric ``omega``.
    """
    if isinstance(order, bool) or not isinstance(order, int) or order < 1:
        raise ConfigError("order", order, "an integer observer order >= 1")
    w = _exact(omega)
    if w.is_number and not (w.is_finite and w.is_positive):
        raise ConfigError("omega", omega, "a finite number > 0 (rad/s)")
    poly = sp.Poly(sp.expand((S + w) ** (order + 2)), S)
    coeffs = poly.all_coeffs()[::-1]  # lambda_0 first; the leading 1 is dropped
    return [sp.expand(c) for c in coeffs[:-1]]


@dataclass(frozen=True)
class ObserverSystem:
    """One channel of the observer and of the plant as the observer models it.

    ``states`` are the estimates, ``rhs`` their derivatives (eq. 9), ``plant`` the
    true states ``(e, s, w1..wp)`` and ``plant_rhs`` their derivatives under the
    observer's model (``sdot = b tau + w1``: the input gain ``b``, M = I for the paper's
    b = 1, everything else in the disturbance; ``delta^(p)`` is the exogenous input and
    is omitted). ``e``, ``tau``, ``b``, ``Lambda`` and ``lam`` are the symbols used.
    """

    order: int
    states: tuple[sp.Symbol, ...]
    rhs: tuple[sp.Expr, ...]
    plant: tuple[sp.Symbol, ...]
    plant_rhs: tuple[sp.Expr, ...]
    e: sp.Symbol
    tau: sp.Symbol
    Lambda: sp.Symbol
    lam: tuple[sp.Symbol, ...]
    b: sp.Symbol


def observer_system(order: int, form: Form = "reconstructed") -> ObserverSystem:
    """Build one channel of the observer of order ``order`` symbolically."""
    if isinstance(order, bool) or not isinstance(order, int) or order < 1:
        raise ConfigError("order", order, "an integer observer order >= 1")
    p = order
    e, tau, Lam = sp.symbols("e tau Lambda", real=True)
    b = sp.Symbol("b_hat", positive=True)
    lam = sp.symbols(f"lambda_0:{p + 2}", positive=True)
    e1, e2 = sp.symbols("e1_hat e2_hat", real=True)
    w = tuple(sp.Symbol(f"w{k}_hat", real=True) for k in range(1, p + 1))
    e_t = e - e1
    rhs = [e2 - Lam * e1 + (lam[p + 1] - Lam) * e_t]
    rhs.append(b * tau + w[0] + lam[p] * e_t if form == "reconstructed" else lam[p] * e_t)
    for k in range(p):
        nxt = w[k + 1] if k + 1 < p else 0
        rhs.append(nxt + lam[p - 1 - k] * e_t)

    true_e, true_s = sp.symbols("e_true s_true", real=True)
    true_w = tuple(sp.Symbol(f"w{k}_true", real=True) for k in range(1, p + 1))
    plant_rhs = [true_s - Lam * true_e, b * tau + true_w[0]]
    plant_rhs += [true_w[k + 1] if k + 1 < p else sp.Integer(0) for k in range(p)]
    rhs_on_plant = [r.subs(e, true_e) for r in rhs]
    return ObserverSystem(
        order=p, states=(e1, e2, *w), rhs=tuple(rhs_on_plant), plant=(true_e, true_s, *true_w),
        plant_rhs=tuple(plant_rhs), e=true_e, tau=tau, Lambda=Lam, lam=tuple(lam), b=b,
    )


def error_dynamics(system: ObserverSystem) -> tuple[sp.Matrix, sp.Matrix]:
    """The estimation error ``x_tilde = x - x_hat``: returns ``(F, residual)``.

    ``d/dt x_tilde = F x_tilde + residual``; the error dynamics are autonomous
    exactly when ``residual`` is zero (no dependence on the estimates or tau).
    """
    err = sp.symbols(f"err0:{len(system.states)}", real=True)
    on_error = {x: xh + xt for x, xh, xt in zip(system.plant, system.states, err)}
    d_err = sp.Matrix([sp.expand((fp - fo).subs(on_error)) for fp, fo in zip(system.plant_rhs, system.rhs)])
    F = d_err.jacobian(sp.Matrix(err))
    residual = (d_err - F * sp.Matrix(err)).applyfunc(sp.expand)
    return F, residual


def observer_matrix(system: ObserverSystem) -> sp.Matrix:
    """The observer's own state matrix ``d(rhs)/d(states)`` (measurement and tau held)."""
    return sp.Matrix(system.rhs).jacobian(sp.Matrix(system.states))


def verify_observer(order: int, omega: sp.Expr | float, form: Form = "reconstructed",
                    channel: str = "", gains: Sequence[sp.Expr | float] | None = None) -> Certificate:
    """Prove that the observer's error polynomial is ``(s + omega)^(p+2)``.

    Two checks: the error dynamics are autonomous (independent of the estimates and
    of tau), and the characteristic polynomial of the observer matrix, with the
    gains ``[lambda_0, ..., lambda_{p+1}]`` (by default those of
    :func:`observer_gains`), equals ``(s + omega)^(p+2)``. Raises
    :class:`ConfigError` if ``gains`` does not hold ``order + 2`` values.
    """
    system = observer_system(order, form)
    if gains is None:
        gains = observer_gains(order, omega)
    elif len(gains) != order + 2:
        raise ConfigError("gains", list(gains), f"{order + 2} observer gains lambda_0 .. lambda_{order + 1}")
    gains = dict(zip(system.lam, (_exact(g) for g in gains)))
    label = f" ({channel})" if channel else ""
    F, residual = error_dynamics(system)
    autonomous = all(r == 0 for r in residual)
    checks = [Check(
        f"observer error dynamics autonomous{label}", autonomous,
        "d/dt x_tilde = F x_tilde, independent of the estimates and of tau" if autonomous else
        f"d/dt x_tilde has the forcing {[r for r in residual if r != 0]}")]
    w = _exact(omega)
    target = sp.expand((S + w) ** (order + 2))
    charpoly = sp.expand(observer_matrix(system).subs(gains).charpoly(S).as_expr())
    error_poly = sp.expand(F.subs(gains).charpoly(S).as_expr())
    ok = sp.expand(charpoly - target) == 0 and sp.expand(error_poly - target) == 0
    checks.append(Check(
        f"observer polynomial = (s + omega)^{order + 2}{label}", ok,
        f"det(sI - A_obs) = {sp.factor(charpoly)} with omega = {omega}" if ok else
        f"det(sI - A_obs) = {sp.factor(charpoly)}, expected {sp.factor(target)}"))
    return Certificate(tuple(checks))
