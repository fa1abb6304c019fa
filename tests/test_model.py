"""The derived model equals the paper's eq. 1 (the oracle lives here, not in src)."""

from __future__ import annotations

import sympy as sp

from omr_codegen.model import DQ, PARAMS, Q, U, derive

P = PARAMS
theta, dtheta = Q[2], DQ[2]


def paper_eq1():
    """Eq. 1 exactly as printed in the paper (section 2), with p0, p1, p2."""
    m, I_v, r, L_0, I_0 = P["m"], P["I_v"], P["r"], P["L_0"], P["I_0"]
    k_t, k_b, n, b_0, R_a = P["k_t"], P["k_b"], P["n"], P["b_0"], P["R_a"]
    p0 = n**2 * I_0 / r**2
    p1 = n**2 / r**2 * (b_0 + k_t * k_b / R_a)
    p2 = n * k_t / (r * R_a)
    h = sp.Rational(3, 2)
    M = sp.diag(h * p0 + m, h * p0 + m, 3 * p0 * L_0**2 + I_v) / p2
    C = sp.Matrix([[0, h * p0 * dtheta, 0], [-h * p0 * dtheta, 0, 0], [0, 0, 0]]) / p2
    D = sp.diag(h * p1, h * p1, 3 * p1 * L_0**2) / p2
    c, s, r3 = sp.cos(theta), sp.sin(theta), sp.sqrt(3)
    B = sp.Rational(1, 2) * sp.Matrix([
        [-c - r3 * s, -c + r3 * s, 2 * c],
        [-s + r3 * c, -s - r3 * c, 2 * s],
        [2 * L_0, 2 * L_0, 2 * L_0],
    ])
    return {"M": M, "C": C, "D": D, "B": B}, (p0, p1, p2)


def is_zero(mat):
    return all(sp.simplify(sp.expand_trig(e)) == 0 for e in mat)


def test_derived_matrices_equal_eq1_symbolically(model):
    oracle, _ = paper_eq1()
    for name, mat in model.matrices().items():
        assert is_zero(mat - oracle[name]), f"{name} differs from eq. 1"


def test_groupings_p0_p1_p2(model):
    _, (p0, p1, p2) = paper_eq1()
    assert sp.simplify(model.p0 - p0) == 0
    assert sp.simplify(model.p1 - p1) == 0
    assert sp.simplify(model.p2 - p2) == 0


def test_remark_1_damping_form(model):
    """Remark 1: D = n R_a/(r k_t) (b_0 + k_t k_b/R_a) diag(3/2, 3/2, 3 L_0^2)."""
    n, r, R_a, k_t, k_b, b_0, L_0 = (P[k] for k in ("n", "r", "R_a", "k_t", "k_b", "b_0", "L_0"))
    expected = n * R_a / (r * k_t) * (b_0 + k_t * k_b / R_a) * sp.diag(sp.Rational(3, 2), sp.Rational(3, 2), 3 * L_0**2)
    assert is_zero(model.D - expected)


def test_B_Bt_is_diagonal_and_B_is_singular_only_at_L0_zero(model):
    L_0 = P["L_0"]
    assert is_zero(model.B * model.B.T - sp.diag(sp.Rational(3, 2), sp.Rational(3, 2), 3 * L_0**2))
    det = sp.simplify(sp.expand_trig(model.B.det()))
    assert sp.solve(det, L_0) == [] and det.subs(L_0, 0) == 0


def test_wheel_map_is_the_rolling_constraint(model):
    """Motor speeds = (n/r) B^T qdot: each wheel turns with its drive direction."""
    n, r = P["n"], P["r"]
    assert is_zero(model.wheel_map - n / r * model.B.T)


def test_naive_substitution_into_the_lagrangian_loses_C(model):
    """The derivation trap: substitute phidot = (n/r) d^T qdot into T, apply Lagrange
    to (x, y, theta) alone, and the velocity terms vanish; the true C does not."""
    t = sp.Symbol("t")
    funcs = [sp.Function(str(s))(t) for s in Q]
    to_t = {**dict(zip(Q, funcs)), **{d: f.diff(t) for d, f in zip(DQ, funcs)}}
    phidot = model.wheel_map * sp.Matrix(DQ)
    T_naive = model.kinetic_energy.subs(dict(zip(model.phi_dots, phidot))).subs(to_t)
    lagrange = sp.Matrix([T_naive.diff(f.diff(t)).diff(t) - T_naive.diff(f) for f in funcs])
    velocity_terms = lagrange.subs({f.diff(t, 2): 0 for f in funcs}).applyfunc(lambda e: sp.simplify(sp.expand_trig(e)))
    assert velocity_terms == sp.zeros(3, 1), "the naive reduction should give C = 0"
    assert not is_zero(model.C * sp.Matrix(DQ)), "the nonholonomic derivation must keep C"


def test_eom_residual_is_linear_in_inputs(model):
    res = model.eom_residual()
    assert res.jacobian(sp.Matrix(U)) == -model.B


DERIVED_FIELDS = ("M", "C", "D", "B", "p0", "p1", "p2", "wheel_map", "contact_jacobians", "kinetic_energy",
                  "phi_dots")

#: Run in a fresh interpreter: derive and print every field of the model, serialised.
FRESH_DERIVE = f"""
import json, sympy
from omr_codegen.model import derive
m = derive()
print(json.dumps({{f: sympy.srepr(getattr(m, f)) for f in {DERIVED_FIELDS!r}}}))
"""


def serialised(model) -> dict[str, str]:
    """Every field of a derived model as SymPy's exact, reconstructible ``srepr`` text."""
    return {f: sp.srepr(getattr(model, f)) for f in DERIVED_FIELDS}


def test_derive_is_pure(model, tmp_path):
    """derive() depends on nothing but its code: deriving again with the cache cleared, and
    in a fresh interpreter started in another directory (one holding a robot.toml with other
    values, and a different hash seed), gives the same expressions, term for term."""
    import json
    import os
    import subprocess
    import sys

    expected = serialised(model)
    derive.cache_clear()
    again = derive()
    assert again is not model, "the cache was not cleared: this would compare an object with itself"
    assert serialised(again) == expected

    (tmp_path / "robot.toml").write_text("m = 105.0\nL_0 = 0.3\n")
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    proc = subprocess.run([sys.executable, "-c", FRESH_DERIVE], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    fresh = json.loads(proc.stdout)
    for field in DERIVED_FIELDS:
        assert fresh[field] == expected[field], f"{field} differs when derived in a fresh process"


def test_the_flint_canonical_form_is_the_reference_one():
    """canonical() expands in python-flint's polynomials; on random products and powers of
    sums over parameters (negative powers too), sin/cos of theta and of a constant angle
    with no radical form, it gives SymPy's expand-based form term for term, and it
    reduces sin^2 + cos^2 - 1 to 0."""
    import random

    from omr_codegen.model import PARAMS, Q, _canonical_sympy, canonical

    rng = random.Random(11)
    m, n, r = PARAMS["m"], PARAMS["n"], PARAMS["r"]
    a = sp.Rational(337, 1800) * sp.pi
    atoms = [m, n, 1 / n, r ** -2, sp.sin(Q[2]), sp.cos(Q[2]), sp.sin(a), sp.cos(a), sp.sqrt(3), Q[0]]
    for _ in range(25):
        factors = []
        for _ in range(rng.randint(1, 3)):
            s = sum(sp.Rational(rng.randint(-5, 5), rng.randint(1, 4)) * sp.Mul(*rng.sample(atoms, rng.randint(1, 3)))
                    for _ in range(rng.randint(1, 4)))
            factors.append(s ** rng.randint(1, 3))
        expr = sp.Mul(*factors)
        assert canonical(expr) == _canonical_sympy(expr), expr
    assert canonical(sp.sin(Q[2]) ** 2 + sp.cos(Q[2]) ** 2 - 1) == 0
    assert canonical((sp.sin(a) ** 2 + sp.cos(a) ** 2) * m / n - m / n) == 0
    assert canonical(sp.sin(Q[2]) ** 2 - sp.cos(Q[2]) ** 2) != 0
