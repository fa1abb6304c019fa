"""The derivation for any wheel layout against an independent closed form.

The oracle is built here from the rolling-constraint Jacobian alone: with the body
pose q and the motor angles phi, the constraints give ``phidot = J(theta) qdot`` with
``J_i = (n/r) t_i^T [R(theta)^T, (-y_i, x_i)^T]`` (``t_i = d_i + tan(roller_i) d_i_perp``,
body frame), and Lagrange-d'Alembert reduces to

    M = (diag(m, m, I_v) + I_0 J^T J) / p2,   C = I_0 J^T Jdot / p2,
    D = (b_0 + k_t k_b / R_a) J^T J / p2,     B = (k_t / R_a) J^T / p2,

with ``p2 = n k_t / (r R_a)``. derive_layout never forms J this way: it writes the
kinetic energy of all 3 + N coordinates, the constraints in the world frame, and
projects on their null space with Christoffel symbols.
"""

from __future__ import annotations

import pytest
import sympy as sp

from omr_codegen.model import DQ, PARAMS, Q, Wheel, derive, derive_layout, paper_layout, polar_wheel

deg = lambda d: sp.Rational(d) * sp.pi / 180  # noqa: E731


def closed_form(wheels: tuple[Wheel, ...]) -> dict[str, sp.Matrix]:
    P = PARAMS
    th, dth = Q[2], DQ[2]
    R_T = sp.Matrix([[sp.cos(th), sp.sin(th)], [-sp.sin(th), sp.cos(th)]])
    rows = []
    for w in wheels:
        t = sp.Matrix([sp.cos(w.heading), sp.sin(w.heading)]) + sp.tan(w.roller) * sp.Matrix(
            [-sp.sin(w.heading), sp.cos(w.heading)])
        rows.append((P["n"] / P["r"]) * sp.Matrix.hstack(t.T * R_T, t.T * sp.Matrix([-w.y, w.x])))
    J = sp.Matrix.vstack(*rows)
    Jdot = J.diff(th) * dth
    p2 = P["n"] * P["k_t"] / (P["r"] * P["R_a"])
    return {
        "M": (sp.diag(P["m"], P["m"], P["I_v"]) + P["I_0"] * J.T * J) / p2,
        "C": P["I_0"] * J.T * Jdot / p2,
        "D": (P["b_0"] + P["k_t"] * P["k_b"] / P["R_a"]) * J.T * J / p2,
        "B": (P["k_t"] / P["R_a"]) * J.T / p2,
    }


#: Contact points in polar form with exact round angles, as a user's file gives them.
LAYOUTS = {
    "paper, polar, L_0 = 0.192": tuple(polar_wheel(deg(a), sp.Rational("0.192"), deg(a + 90)) for a in (30, 150, 270)),
    # RoboCup SSL class: front pair 30 degrees off the lateral axis, back pair 45.
    "ssl four-wheel omni": tuple(polar_wheel(deg(a), sp.Rational("0.081"), deg(a + 90)) for a in (60, 135, 225, 300)),
    # Mecanum rectangle, X configuration (rollers +-45 degrees), every wheel heading forward.
    "mecanum": (Wheel(sp.Rational("0.2"), sp.Rational("0.15"), 0, deg(-45)),
                Wheel(sp.Rational("-0.2"), sp.Rational("0.15"), 0, deg(45)),
                Wheel(sp.Rational("-0.2"), sp.Rational("-0.15"), 0, deg(-45)),
                Wheel(sp.Rational("0.2"), sp.Rational("-0.15"), 0, deg(45))),
    # Written only here: five wheels, irregular, two with rollers at 30 degrees.
    "five irregular": (Wheel(sp.Rational("0.1"), 0, deg(90)), polar_wheel(deg(105), sp.Rational("0.12"), deg(195)),
                       polar_wheel(deg(165), sp.Rational("0.09"), deg(255), deg(30)),
                       Wheel(sp.Rational("-0.05"), sp.Rational("-0.1"), deg(0), deg(-30)),
                       polar_wheel(deg(300), sp.Rational("0.11"), deg(45))),
}


def _zero(mat: sp.Matrix) -> bool:
    return all(sp.simplify(sp.expand_trig(e)) == 0 for e in mat)


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in ("ssl four-wheel omni", "five irregular")
                                  else n for n in LAYOUTS])
def test_the_derivation_equals_the_closed_form(name):
    wheels = LAYOUTS[name]
    model = derive_layout(wheels)
    expected = closed_form(wheels)
    assert model.B.shape == (3, len(wheels))
    for key, mat in model.matrices().items():
        assert _zero(mat - expected[key]), f"{name}: {key} differs from the closed form"


def test_the_paper_layout_in_polar_form_is_eq_1_at_that_L_0(model):
    polar = derive_layout(LAYOUTS["paper, polar, L_0 = 0.192"])
    at = {PARAMS["L_0"]: sp.Rational("0.192")}
    for key, mat in model.matrices().items():
        assert _zero(mat.subs(at) - polar.matrices()[key]), key
    assert derive_layout(paper_layout()) is derive()


def test_an_asymmetric_layout_has_M_depending_on_theta_and_still_Mdot_minus_2C_skew():
    model = derive_layout(LAYOUTS["ssl four-wheel omni"])
    assert any(e.has(Q[2]) for e in model.M), "an asymmetric layout's M should depend on theta"
    rates = list(DQ) + [sp.Symbol("ddx"), sp.Symbol("ddy"), sp.Symbol("ddtheta")]
    Mdot = model.M.applyfunc(lambda e: sum(e.diff(c) * r for c, r in zip(list(Q) + list(DQ), rates)))
    assert not _zero(Mdot)
    N = Mdot - 2 * model.C
    assert _zero(N + N.T)
    # and a model with C dropped is caught by the same check
    assert not _zero(Mdot + Mdot.T)


def test_symmetric_layouts_have_constant_M():
    for name in ("paper, polar, L_0 = 0.192", "mecanum"):
        assert not any(e.has(Q[2]) for e in derive_layout(LAYOUTS[name]).M), name


@pytest.mark.slow
def test_any_angles_derive_and_match_the_closed_form_numerically():
    """Angles like 33.7 degrees have no radical form: the derivation still goes through
    (its identities run on generic geometry symbols) and matches the closed form to 40
    digits at random parameter values, poses and velocities."""
    import random

    wheels = (polar_wheel(deg("33.7"), sp.Rational("0.1"), deg("123.7")),
              polar_wheel(deg("160"), sp.Rational("0.13"), deg("250"), deg("12.5")),
              polar_wheel(deg("281.3"), sp.Rational("0.095"), deg("11.3")))
    assert_equal_at_random_points(derive_layout(wheels).matrices(), closed_form(wheels), random.Random(7))


def assert_equal_at_random_points(got: dict[str, sp.Matrix], expected: dict[str, sp.Matrix], rng) -> None:
    """Each matrix of ``got`` equals ``expected``'s to 40 digits at three random points
    (parameters, theta, rates), in 50-digit arithmetic."""
    for _ in range(3):
        point = {s: sp.Rational(rng.randint(1, 1000), 100) for s in PARAMS.values()}
        point.update({Q[2]: sp.Rational(rng.randint(-628, 628), 100)})
        point.update({v: sp.Rational(rng.randint(-100, 100), 10) for v in DQ})
        for key, mat in got.items():
            diff = (mat - expected[key]).xreplace(point).evalf(50)
            assert max(abs(e) for e in diff) < sp.Float("1e-40"), key
