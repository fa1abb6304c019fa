"""Property-based tests (Hypothesis) of the symbolic layer (issue 6)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from omr_codegen.errors import ConfigError
from omr_codegen.model import DQ, PARAMS, Q
from omr_codegen.observer import observer_gains, observer_matrix, observer_system
from omr_codegen.spec import RobotSpec, load_robot
from reference import eq1_matrices

positive = st.floats(min_value=1e-3, max_value=1e3, allow_nan=False, allow_infinity=False)
robots = st.fixed_dictionaries({name: positive for name in RobotSpec.names()})
states = st.tuples(*[st.floats(-10, 10, allow_nan=False)] * 6)


@pytest.fixture(scope="module")
def numeric(model):
    """The derived matrices as NumPy functions of (theta, dtheta, parameters)."""
    args = [Q[2], DQ[2], *PARAMS.values()]
    return {name: sp.lambdify(args, mat, "numpy") for name, mat in model.matrices().items()}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(p=robots, x=states, tau=st.tuples(*[st.floats(-50, 50, allow_nan=False)] * 3))
def test_derived_model_equals_eq1_and_is_passive_for_random_parameters(numeric, p, x, tau):
    theta, dtheta = x[2], x[5]
    args = [theta, dtheta, *(p[n] for n in RobotSpec.names())]
    got = {name: np.array(fn(*args), dtype=float) for name, fn in numeric.items()}
    want = dict(zip("MCDB", eq1_matrices(p, theta, dtheta)))
    for name in got:
        assert np.allclose(got[name], want[name], rtol=1e-10, atol=1e-12 * np.max(np.abs(want[name]) + 1)), name
    M, C, D = got["M"], got["C"], got["D"]
    assert np.allclose(M, M.T) and np.all(np.linalg.eigvalsh(M) > 0)
    assert np.allclose(D, D.T) and np.all(np.linalg.eigvalsh(D) > 0)
    assert np.allclose(-2 * C, 2 * C.T)  # Mdot = 0 here, so Mdot - 2C = -2C is skew
    qd, tau = np.array(x[3:]), np.array(tau)
    qdd = np.linalg.solve(M, tau - (C + D) @ qd)
    power = qd @ M @ qdd  # d/dt (1/2 qd^T M qd) with M constant
    assert power == pytest.approx(qd @ tau - qd @ D @ qd, rel=1e-9, abs=1e-9 * (1 + abs(qd @ tau)))


@settings(max_examples=25, deadline=None)
@given(order=st.integers(1, 5), omega=st.fractions(min_value=1, max_value=50, max_denominator=8))
def test_gains_are_binomial_and_the_observer_polynomial_is_s_plus_omega(order, omega):
    w = sp.Rational(omega.numerator, omega.denominator)
    gains = observer_gains(order, w)
    assert gains == [math.comb(order + 2, i) * w ** (order + 2 - i) for i in range(order + 2)]
    system = observer_system(order)
    s = sp.Symbol("s")
    poly = observer_matrix(system).subs(dict(zip(system.lam, gains))).charpoly(s).as_expr()
    assert sp.expand(poly - (s + w) ** (order + 2)) == 0


bad_values = st.one_of(
    st.floats(max_value=0.0, allow_nan=False, allow_infinity=False),
    st.just(float("nan")), st.just(float("inf")), st.just(float("-inf")),
    st.text(max_size=5), st.booleans(), st.lists(st.integers(), max_size=2),
)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, str):  # a TOML basic string: escape quotes, backslashes, controls and DEL
        return '"' + "".join(f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F or c in '"\\' else c
                             for c in v) + '"'
    return str(v)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(key=st.sampled_from(RobotSpec.names()), value=bad_values)
def test_robot_files_with_invalid_values_are_refused_by_field_name(tmp_path, key, value):
    values = load_robot().as_dict()
    text = "".join(f"{k} = {v!r}\n" for k, v in values.items() if k != key) + f"{key} = {toml_value(value)}\n"
    path = tmp_path / "robot.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_robot(path)
    assert info.value.field == key
