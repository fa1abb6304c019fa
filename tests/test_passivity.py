"""The certificate: each check holds on the derived model and fails on a broken one."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
import sympy as sp

from omr_codegen.model import DQ, PARAMS, derive_layout, polar_wheel
from omr_codegen.passivity import PRECISIONS, certify, interval_sign, provably_positive
from omr_codegen.spec import load_robot
from reference import eq1_matrices

NAMES = {
    "M symmetric", "M positive definite", "Mdot - 2C skew-symmetric", "D symmetric",
    "D positive definite", "energy balance", "Property 1 eigenvalue bounds", "B full row rank",
}


def by_name(cert):
    return {c.name: c for c in cert.checks}


def test_every_check_holds_on_the_derived_model(model):
    cert = certify(model, load_robot())
    assert set(by_name(cert)) == NAMES
    assert cert.holds, [c for c in cert.checks if not c.holds]


def test_a_model_read_back_from_the_cache_gets_the_same_certificate(model):
    """The cache stores the derived model pickled; a later process certifies the copy it
    reads back. That copy's generic model is an equal object, not this process's: the
    certificate must be the same, byte for byte (it once proved the identities directly on
    the copy, and said so in other words: a cache hit changed the certificate's digest)."""
    import pickle

    robot = load_robot()
    copy = pickle.loads(pickle.dumps(model))
    assert copy.generic is not model.generic and copy == model
    fresh, read_back = certify(model, robot), certify(copy, robot)
    assert "proven on the generic geometry" in fresh.checks[0].detail
    assert read_back.as_dict() == fresh.as_dict() and read_back.digest() == fresh.digest()


@pytest.mark.parametrize("changes", [{}, {"m": 105.0, "I_v": 3.0}, {"L_0": 0.3, "I_0": 1e-4}])
def test_eigenvalue_bounds_quote_the_robot(model, changes):
    """The bounds quoted "at this robot" are the extreme eigenvalues of eq. 1's M for that
    robot, computed here with NumPy from the paper's formulas (tests/reference.py)."""
    robot = dataclasses.replace(load_robot(), **changes)
    detail = by_name(certify(model, robot))["Property 1 eigenvalue bounds"].detail
    lo, hi = (float(v) for v in re.search(r"at this robot (\S+) <= x\^T M x / \|x\|\^2 <= (\S+)", detail).groups())
    eig = np.linalg.eigvalsh(eq1_matrices(robot.as_dict(), 0.3, 0.0)[0])
    assert lo == pytest.approx(eig.min(), rel=1e-5) and hi == pytest.approx(eig.max(), rel=1e-5), (detail, eig)


def test_corrupted_C_with_a_symmetric_part_fails_the_skew_check(model):
    dtheta = DQ[2]
    broken = dataclasses.replace(model, C=model.C + sp.Matrix([[0, dtheta, 0], [dtheta, 0, 0], [0, 0, 0]]))
    checks = by_name(certify(broken))
    assert not checks["Mdot - 2C skew-symmetric"].holds
    assert not checks["energy balance"].holds
    assert checks["M positive definite"].holds


def test_D_with_a_negative_entry_fails_definiteness(model):
    D = model.D.copy()
    D[2, 2] = -D[2, 2]
    checks = by_name(certify(dataclasses.replace(model, D=D)))
    assert not checks["D positive definite"].holds
    assert "leading minor 3" in checks["D positive definite"].detail


def test_asymmetric_M_fails_symmetry(model):
    M = model.M.copy()
    M[0, 1] = PARAMS["m"]
    checks = by_name(certify(dataclasses.replace(model, M=M)))
    assert not checks["M symmetric"].holds


def test_indefinite_M_fails_definiteness_and_eigenvalues(model):
    M = model.M.copy()
    M[1, 1] = PARAMS["m"] - PARAMS["I_v"]  # sign unknown for positive parameters
    checks = by_name(certify(dataclasses.replace(model, M=M)))
    assert not checks["M positive definite"].holds
    assert not checks["Property 1 eigenvalue bounds"].holds


def test_singular_B_fails(model):
    B = model.B.copy()
    B[:, 2] = B[:, 1]
    assert not by_name(certify(dataclasses.replace(model, B=B)))["B full row rank"].holds


def test_positivity_is_never_assumed():
    m, I_v = PARAMS["m"], PARAMS["I_v"]
    assert provably_positive(m + I_v)
    assert not provably_positive(m - I_v)
    assert not provably_positive(-m)


def test_interval_signs_raise_the_precision_and_never_guess():
    """A sign is read off an Arb ball only when the ball excludes zero, raising the
    precision until it does; a number whose ball never does is undecided (None), not
    given a sign."""
    tiny = sp.Integer(10) ** -200  # needs about 665 bits to separate from zero
    hidden_zero = sp.sin(sp.pi / 7) ** 2 + sp.cos(sp.pi / 7) ** 2 - 1  # SymPy keeps it unevaluated
    assert interval_sign(tiny + hidden_zero) == (1, 1024)
    assert interval_sign(hidden_zero - tiny) == (-1, 1024)
    assert interval_sign(hidden_zero) == (None, PRECISIONS[-1])
    assert interval_sign(sp.cos(sp.Rational(337, 1800) * sp.pi) - sp.Rational(8319, 10000))[0] == 1
    assert interval_sign(sp.cos(sp.Rational(337, 1800) * sp.pi) - sp.Rational(8320, 10000))[0] == -1


def test_an_undecided_coefficient_is_a_failure_and_an_exact_zero_is_not():
    m, I_v = PARAMS["m"], PARAMS["I_v"]
    hidden_zero = sp.sin(sp.pi / 7) ** 2 + sp.cos(sp.pi / 7) ** 2 - 1  # canonical form proves it 0
    assert provably_positive(m * hidden_zero + I_v)
    # cos(2pi/7) + cos(4pi/7) + cos(6pi/7) = -1/2: true, but neither the intervals nor
    # the canonical form (one angle at a time) can show it, so it stays undecided.
    heptagon = sp.cos(2 * sp.pi / 7) + sp.cos(4 * sp.pi / 7) + sp.cos(6 * sp.pi / 7) + sp.Rational(1, 2)
    assert not provably_positive(m * heptagon + I_v)


def test_a_layout_without_radical_forms_is_certified_by_intervals_and_a_broken_one_fails():
    """The paper's layout turned by 3.7 degrees: its trigonometric constants have no
    radical form. The identities are proven on the generic geometry, the signs by
    interval arithmetic (the detail says so, with the precision); the same model with
    a symmetric part in C or a negative damping entry fails."""
    deg = lambda d: sp.Rational(d) * sp.pi / 180  # noqa: E731
    wheels = tuple(polar_wheel(deg(a + sp.Rational("3.7")), sp.Rational("0.192"), deg(a + sp.Rational("93.7")))
                   for a in (30, 150, 270))
    model = derive_layout(wheels)
    checks = by_name(certify(model))
    assert all(c.holds for c in checks.values()), [c for c in checks.values() if not c.holds]
    for name in ("M positive definite", "D positive definite", "B full row rank"):
        assert re.search(r"interval arithmetic .* at up to \d+ bits: a proof", checks[name].detail), checks[name]
    assert "generic geometry" in checks["Mdot - 2C skew-symmetric"].detail
    dtheta = DQ[2]
    broken = by_name(certify(dataclasses.replace(model, C=model.C + sp.Matrix([[0, dtheta, 0], [dtheta, 0, 0],
                                                                                 [0, 0, 0]]))))
    assert not broken["Mdot - 2C skew-symmetric"].holds and not broken["energy balance"].holds
    D = model.D.copy()
    D[2, 2] = -D[2, 2]
    assert not by_name(certify(dataclasses.replace(model, D=D)))["D positive definite"].holds
