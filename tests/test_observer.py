"""Observer gains and the reconstructed eq. 9's error polynomial."""

from __future__ import annotations

import math

import pytest
import sympy as sp

from omr_codegen.errors import ConfigError
from omr_codegen.observer import error_dynamics, observer_gains, observer_system, verify_observer

w = sp.Symbol("omega", positive=True)


def test_order_2_gains_match_the_paper_closed_forms():
    """Section 3: lambda_0 = w^4, lambda_1 = 4 w^3, lambda_2 = 6 w^2, lambda_3 = 4 w."""
    assert observer_gains(2, w) == [w**4, 4 * w**3, 6 * w**2, 4 * w]
    assert [float(g) for g in observer_gains(2, 16.0)] == [65536.0, 16384.0, 1536.0, 64.0]


@pytest.mark.parametrize("order", [1, 2, 3, 4, 6])
def test_gains_are_binomial(order):
    gains = observer_gains(order, w)
    assert len(gains) == order + 2
    for i, g in enumerate(gains):
        assert sp.simplify(g - math.comb(order + 2, i) * w ** (order + 2 - i)) == 0


@pytest.mark.parametrize("order", [1, 2, 3, 5])
def test_reconstructed_observer_has_polynomial_s_plus_omega(order):
    cert = verify_observer(order, w)
    assert cert.holds, cert.failures


@pytest.mark.parametrize("order", [1, 2, 3])
def test_printed_eq9_is_not_a_valid_observer(order):
    cert = verify_observer(order, w, form="printed")
    names = {c.name: c.holds for c in cert.checks}
    assert names["observer error dynamics autonomous"] is False
    assert names[f"observer polynomial = (s + omega)^{order + 2}"] is False


def test_printed_form_decouples_the_disturbance_chain():
    """With the printed line, (e1, e2) form a second-order observer: s^p (s^2 + ...)."""
    system = observer_system(2, "printed")
    gains = dict(zip(system.lam, observer_gains(2, w)))
    from omr_codegen.observer import observer_matrix

    s = sp.Symbol("s")
    poly = sp.factor(observer_matrix(system).subs(gains).charpoly(s).as_expr())
    assert sp.simplify(poly - s**2 * (s**2 + 4 * w * s + 6 * w**2)) == 0


def test_error_dynamics_matrix_is_a_companion_of_eq10():
    system = observer_system(2)
    F, residual = error_dynamics(system)
    s = sp.Symbol("s")
    lam = system.lam
    eta = s**4 + lam[3] * s**3 + lam[2] * s**2 + lam[1] * s + lam[0]
    assert all(r == 0 for r in residual)
    assert sp.expand(F.charpoly(s).as_expr() - eta) == 0


def test_the_verifier_accepts_the_placed_gains_given_explicitly():
    cert = verify_observer(2, 16.0, gains=observer_gains(2, 16.0))
    assert cert.holds, cert.failures


@pytest.mark.parametrize("index", range(4))
@pytest.mark.parametrize("delta", [1, -1e-6])
def test_the_verifier_rejects_a_gain_vector_with_one_gain_perturbed(index, delta):
    """verify_observer must say no when any one lambda_i is off, however slightly: the
    polynomial check fails and names the expected (s + omega)^4."""
    gains = observer_gains(2, 16.0)
    gains[index] += delta
    cert = verify_observer(2, 16.0, gains=gains, channel="x")
    assert not cert.holds
    (failure,) = cert.failures
    assert failure.name == "observer polynomial = (s + omega)^4 (x)"
    assert "expected (s + 16)**4" in failure.detail


def test_the_verifier_rejects_gains_placed_for_another_omega():
    cert = verify_observer(2, 16.0, gains=observer_gains(2, 4.0))
    assert [c.name for c in cert.failures] == ["observer polynomial = (s + omega)^4"]


def test_a_gain_vector_of_the_wrong_length_is_refused():
    with pytest.raises(ConfigError):
        verify_observer(2, 16.0, gains=observer_gains(2, 16.0)[:3])


@pytest.mark.parametrize("order, omega", [(0, 1.0), (-1, 1.0), (2, 0.0), (2, -3.0), (2, float("nan")), (2, float("inf"))])
def test_bad_order_or_omega_is_refused(order, omega):
    with pytest.raises(ConfigError):
        observer_gains(order, omega)
