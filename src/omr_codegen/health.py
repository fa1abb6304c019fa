"""The numerical health of what will be emitted: the part of the certificate that a
symbolic proof cannot give, because it is about the numbers baked into the C.

Checks, each a :class:`~omr_codegen.passivity.Check`:

- **constants finite**: every constant the controllers bake in (the observer gains
  lambda_i, Lambda, K_d, the ZOH matrices Phi and Gamma, u_max, the geometry, and
  RAC's nominal M, C + D and B^-1 coefficients) is finite and normal in the
  emitted precision (double, or float for ``--precision single``; the ZOH matrices
  are checked as rounded to it).
- **discrete observer stable** (per channel): the eigenvalues of the emitted
  (rounded) Phi lie inside the unit circle and match ``exp(-omega_o T_s)``, the
  image of the continuous poles; and its characteristic polynomial matches
  ``(z - exp(-omega_o T_s))^(p+2)`` coefficient by coefficient. The eigenvalues of
  this defective matrix (one Jordan block) move by about ``(eps |Phi|)^(1/(p+2))``
  under rounding (``eps`` of the emitted precision), so that is their tolerance; the
  polynomial's coefficients are well conditioned and get ``1e-9`` (double) or
  ``64 (p+2) eps`` (single: 3e-5 for p = 2, where rounding once moves them by 2e-8).
- **sample time sane** (per channel): ``omega_o T_s <= 0.35`` and ``Lambda T_s <= 0.35``,
  and for RAC the fastest closed-loop pole times ``T_s <= 0.5``. The controllers are
  designed in continuous time and run with a zero-order hold; the usual rule for
  such designs is a sample rate of about 10 to 40 times the bandwidth
  (``omega T_s`` of 0.15 to 0.6). For POFC the closed loop (:mod:`omr_codegen.closedloop`)
  showed 0.5 too loose: the SSL example's centred loop at ``omega_o T_s = Lambda T_s = 0.5``
  is stable only for plant gains in [0.72, 1.45] (it fails the gate) with a least damping
  of 0.02, at 0.35 in [0.44, 2.4]; the paper's robot is fine at either. The gate decides
  each robot's loop; this bound keeps the discretisation itself sane. The paper's gains
  give 0.16 (observer), 0.16 (Lambda) and 0.40 (RAC).
- **kernels finite at the input limits**: both step functions, evaluated with every
  input at ``+-OMR_INPUT_LIMIT`` (the largest the C accepts), return values finite in
  the emitted precision, so an accepted input can never produce inf or NaN from the
  constants alone.
"""

from __future__ import annotations

import itertools
import math
import sys

import mpmath
import numpy as np
import sympy as sp

from omr_codegen.lower import DiscreteObserver, Lowered, discrete_observers, to_double
from omr_codegen.observer import observer_gains
from omr_codegen.model import RobotModel, numeric_matrices
from omr_codegen.passivity import Certificate, Check
from omr_codegen import precision as precisions
from omr_codegen.precision import Precision
from omr_codegen.spec import INPUT_LIMIT, ControllerSpec, RobotSpec

__all__ = ["INPUT_LIMIT", "SAMPLE_BOUND", "RAC_SAMPLE_BOUND", "numerical_health"]

#: Largest accepted (bandwidth x sample time) of a continuous-time design run under a ZOH:
#: POFC's observer and Lambda (tightened from 0.5 by the closed loop, see the module
#: docstring) and RAC's fastest error pole.
SAMPLE_BOUND = 0.35
RAC_SAMPLE_BOUND = 0.5


def _finite_normal(x: float) -> bool:
    return math.isfinite(x) and (x == 0.0 or abs(x) >= sys.float_info.min)


def _constants(lowered: Lowered, observers: list[DiscreteObserver]) -> dict[str, float]:
    """Every constant the emitted C carries, by a readable name."""
    robot, controller, model = lowered.robot, lowered.controller, lowered.model
    out: dict[str, float] = {"T_s": controller.T_s, "u_max": controller.u_max}
    out.update({f"wheel{i}.{k}": v for i, w in enumerate(robot.layout(), start=1)
                for k, v in zip(("x", "y"), w.position())})
    g = controller.pofc
    for j, obs in enumerate(observers):
        ch = obs.channel
        out[f"Lambda[{ch}]"], out[f"K_d[{ch}]"] = g.Lambda[j], g.K_d[j]
        out.update({f"lambda_{i}[{ch}]": v for i, v in enumerate(obs.gains)})
        out.update({f"Phi[{ch}][{i}][{k}]": v for i, row in enumerate(obs.Phi) for k, v in enumerate(row)})
        out.update({f"Gamma_e[{ch}][{i}]": v for i, v in enumerate(obs.Gamma_e)})
        out.update({f"Gamma_tau[{ch}][{i}]": v for i, v in enumerate(obs.Gamma_tau)})
    alloc = lowered.allocation
    # M and C + D as RAC's kernel takes them (lower.rac_step): the robot's values in
    # floating point, expanded
    num = numeric_matrices(model, robot)
    for name, mat in (("M", num["M"]), ("C+D", num["C"] + num["D"]), ("B0", alloc.B0), ("B^+", alloc.P0)):
        for i in range(mat.rows):
            for k in range(mat.cols):
                numbers = sp.expand(mat[i, k].evalf(30)).atoms(sp.Number)
                for n, value in enumerate(sorted(numbers, key=str)):
                    out[f"{name}[{i}][{k}]#{n}"] = to_double(value)
    for j in range(3):
        out[f"rac.K_p[{j}]"], out[f"rac.K_d[{j}]"] = controller.rac.K_p[j], controller.rac.K_d[j]
    return out


def _constants_check(constants: dict[str, float], precision: Precision = precisions.DOUBLE) -> Check:
    """Every constant finite and normal in ``precision``; the first offenders named."""
    bad = {k: v for k, v in constants.items() if not (_finite_normal(v) and precision.normal(v))}
    if not bad:
        return Check("constants finite", True,
                     f"all {len(constants)} baked-in constants are finite and normal in {precision.name} precision")
    return Check("constants finite", False, f"not finite (or subnormal) in {precision.name} precision: " +
                 ", ".join(f"{k} = {v:g}" for k, v in list(bad.items())[:4]) + (" ..." if len(bad) > 4 else ""))


def _observer_check(obs: DiscreteObserver, omega: float, T_s: float,
                    precision: Precision = precisions.DOUBLE) -> Check:
    n = len(obs.Phi)
    name = f"discrete observer stable ({obs.channel})"
    with mpmath.workdps(60):
        Phi = mpmath.matrix([[mpmath.mpf(v) for v in row] for row in obs.Phi])
        target = mpmath.exp(-mpmath.mpf(omega) * mpmath.mpf(T_s))
        eigs = mpmath.eig(Phi, left=False, right=False)
        radius = max(abs(z) for z in eigs)
        deviation = max(abs(z - target) for z in eigs)
        scale = max(abs(v) for row in obs.Phi for v in row)
        tol = (precision.eps * n * scale) ** (1.0 / n)
        poly_tol = max(1e-9, 64 * n * precision.eps)
        # det(zI - Phi) against (z - target)^n, coefficient by coefficient.
        coeffs = _charpoly(Phi)
        expected = [mpmath.binomial(n, k) * (-target) ** k for k in range(n + 1)]
        poly_err = max(abs(a - b) / max(1, abs(b)) for a, b in zip(coeffs, expected))
    ok = radius < 1 and deviation <= tol and poly_err <= poly_tol
    detail = (f"spectral radius {float(radius):.12g} < 1; eigenvalues within {float(deviation):.2g} of "
              f"exp(-omega_o T_s) = {float(target):.12g} (tolerance {tol:.2g}, a {n}-fold pole); "
              f"characteristic polynomial within {float(poly_err):.2g} of (z - exp(-omega_o T_s))^{n} "
              f"(tolerance {poly_tol:.2g}; {precision.name} precision)")
    return Check(name, ok, detail)


def _charpoly(A: mpmath.matrix) -> list[mpmath.mpf]:
    """Coefficients of det(zI - A), leading 1 first (Faddeev-LeVerrier, exact enough at 60 digits)."""
    n = A.rows
    coeffs = [mpmath.mpf(1)]
    Mk = mpmath.zeros(n, n)
    identity = mpmath.eye(n)
    for k in range(1, n + 1):
        Mk = A * Mk + coeffs[-1] * identity
        AM = A * Mk
        coeffs.append(-sum(AM[i, i] for i in range(n)) / k)
    return coeffs


def _kernels_finite(lowered: Lowered, precision: Precision = precisions.DOUBLE) -> Check:
    """Both kernels at the corners of the accepted input box give outputs finite in ``precision``."""
    pofc, rac = lowered.pofc, lowered.rac
    nx = pofc.size1_in(0)
    worst = 0.0
    bad = ""
    corners = list(itertools.product((-INPUT_LIMIT, INPUT_LIMIT), repeat=3))
    for q in corners:
        for q_d in ((0.0, 0.0, 0.0), tuple(-v for v in q)):
            out = pofc(np.zeros(nx), q, q_d)
            vals = np.concatenate([np.asarray(o, dtype=float).ravel() for o in out])
            if not np.all(np.isfinite(vals) & (np.abs(vals) <= precision.huge)):
                bad = bad or f"omr_pofc_step(q = {q}, q_d = {q_d}) is not finite"
            worst = max(worst, float(np.max(np.abs(vals[np.isfinite(vals)]), initial=0.0)))
            u = np.asarray(rac(q, q, q_d, q_d, q), dtype=float).ravel()
            if not np.all(np.isfinite(u) & (np.abs(u) <= precision.huge)):
                bad = bad or f"omr_rac_step(q = dq = ddq_d = {q}, q_d = dq_d = {q_d}) is not finite"
    if bad:
        return Check("kernels finite at the input limits", False, bad)
    return Check("kernels finite at the input limits", True,
                 f"POFC and RAC finite for every input at +-{INPUT_LIMIT:g} (largest POFC value {worst:.3g})")


def numerical_health(lowered: Lowered) -> Certificate:
    """The numerical-health checks of what :func:`omr_codegen.emit.generate` will bake in.

    Takes the lowered functions (with their nominal robot, controller spec and
    model); returns a :class:`Certificate`, always of the same checks. Never raises
    for extreme (finite) values: a constant that overflows is a failing check, not an
    exception, and the checks it leaves undecidable (the observer's stability, the
    kernels at the input limits) are failing ones saying so, never left out.
    """
    controller = lowered.controller
    g = controller.pofc
    prec = precisions.get(lowered.precision)
    channels = ("x", "y", "theta")
    # The continuous gains first: when one already overflows a double, the exact
    # discretisation (50-digit matrix exponentials of enormous matrices, seconds each)
    # is pointless; the constants check fails on the gains alone.
    gains = {f"lambda_{i}[{ch}]": to_double(v) for j, ch in enumerate(channels)
             for i, v in enumerate(observer_gains(g.order, g.omega_o[j]))}
    if not all(_finite_normal(v) and prec.normal(v) for v in gains.values()):
        constants = _constants_check(gains, prec)
        observers = None
    else:
        observers = list(lowered.observers)
        constants = _constants_check(_constants(lowered, observers), prec)
    T_s = controller.T_s
    if constants.holds:
        stability = [_observer_check(obs, g.omega_o[j], T_s, prec) for j, obs in enumerate(observers)]
    else:  # not evaluated, but never left out: a skipped check is a failed one
        why = f"undecided: not evaluated, as a constant is not finite in {prec.name} precision (see constants finite)"
        stability = [Check(f"discrete observer stable ({ch})", False, why) for ch in channels]
    checks = [constants, *stability]
    for j, ch in enumerate(channels):
        ok = g.omega_o[j] * T_s <= SAMPLE_BOUND and g.Lambda[j] * T_s <= SAMPLE_BOUND
        checks.append(Check(
            f"sample time sane ({ch})", ok,
            f"omega_o T_s = {g.omega_o[j] * T_s:.3g}, Lambda T_s = {g.Lambda[j] * T_s:.3g}: "
            f"{'both' if ok else 'not both'} <= {SAMPLE_BOUND:g} (sample rate >= about 18x the bandwidth)"))
    kp, kd = controller.rac.K_p, controller.rac.K_d
    fastest = max(max(abs(r) for r in np.roots([1.0, kd[j], kp[j]])) for j in range(3))
    checks.append(Check("sample time sane (RAC)", fastest * T_s <= RAC_SAMPLE_BOUND,
                        f"fastest RAC error pole {fastest:.4g} rad/s, times T_s = {fastest * T_s:.3g} "
                        f"{'<=' if fastest * T_s <= RAC_SAMPLE_BOUND else '>'} {RAC_SAMPLE_BOUND:g}"))
    checks.append(_kernels_finite(lowered, prec) if constants.holds else
                  Check("kernels finite at the input limits", False, why))
    return Certificate(tuple(checks))
