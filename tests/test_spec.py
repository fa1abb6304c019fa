"""Robot and controller files: strict validation with one clear message."""

from __future__ import annotations

import math

import pytest

from omr_codegen.errors import ConfigError
from omr_codegen.spec import RobotSpec, load_controller, load_robot, robot_text

PAPER = dict(m=35.0, I_v=1.35, r=0.06, L_0=0.192, I_0=3.15e-5, k_t=0.0292, n=186.0, b_0=1.5e-4, R_a=0.61)


def robot_toml(**overrides) -> str:
    values = {**load_robot().as_dict(), **overrides}
    return "".join(f"{k} = {v}\n" for k, v in values.items() if v is not None)


def test_builtin_robot_is_the_papers_prototype():
    robot = load_robot()
    for key, value in PAPER.items():
        assert getattr(robot, key) == value
    # The unit trap: 328 rpm/V is a speed constant; k_b is its SI inverse.
    assert robot.k_b == pytest.approx(1 / (328 * 2 * math.pi / 60), rel=1e-9)


def test_printed_robot_round_trips(write):
    text = robot_text()
    assert load_robot(write("r.toml", text)) == load_robot()
    for name in RobotSpec.names():
        assert f"\n{name} = " in "\n" + text


@pytest.mark.parametrize("key, value, expected", [
    ("m", "-35.0", "> 0"), ("I_v", "0.0", "> 0"), ("r", "nan", "finite"), ("L_0", "inf", "finite"),
    ("k_t", '"0.03"', "a number"), ("n", "true", "a number"),
])
def test_bad_values_are_named(write, key, value, expected):
    text = robot_toml(**{key: None}) + f"{key} = {value}\n"
    with pytest.raises(ConfigError) as info:
        load_robot(write("bad.toml", text))
    line = info.value.line()
    assert key in line and expected in line and "bad.toml" in line


def test_missing_key_is_named(write):
    with pytest.raises(ConfigError, match=r"R_a = '<missing>'"):
        load_robot(write("bad.toml", robot_toml(R_a=None)))


def test_misspelled_key_is_refused_not_defaulted(write):
    text = robot_toml(L_0=None) + "L0 = 0.192\n"
    with pytest.raises(ConfigError) as info:
        load_robot(write("bad.toml", text))
    assert info.value.field == "L0" and "known keys" in info.value.line()


def test_malformed_toml_reports_the_line(write):
    with pytest.raises(ConfigError, match=r"line 2"):
        load_robot(write("bad.toml", "m = 35.0\nI_v = = 1\n"))


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="an existing TOML file"):
        load_robot(tmp_path / "nope.toml")


def test_builtin_controller_is_the_papers():
    c = load_controller()
    assert c.T_s == 0.01 and c.u_max == 24.0
    assert c.pofc.order == 2 and c.pofc.Lambda == (16.0, 16.0, 4.0)
    assert c.pofc.K_d == (1.0, 1.0, 1.0) and c.pofc.omega_o == (16.0, 16.0, 4.0)
    assert c.rac.K_p == (16.0, 16.0, 16.0) and c.rac.K_d == (40.0, 40.0, 40.0)


CONTROLLER = """T_s = 0.01
u_max = 24.0
[pofc]
order = 2
Lambda = [16.0, 16.0, 4.0]
K_d = [0.0, 0.0, 0.0]
omega_o = [16.0, 16.0, 4.0]
[rac]
K_p = [16.0, 16.0, 16.0]
K_d = [40.0, 40.0, 40.0]
"""


def test_controller_allows_zero_damping_injection(write):
    assert load_controller(write("c.toml", CONTROLLER)).pofc.K_d == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("old, new, field", [
    ("order = 2", "order = 0", "pofc.order"),
    ("order = 2", "order = 2.5", "pofc.order"),
    ("Lambda = [16.0, 16.0, 4.0]", "Lambda = [16.0, -1.0, 4.0]", "pofc.Lambda[1]"),
    ("omega_o = [16.0, 16.0, 4.0]", "omega_o = [16.0, 16.0]", "pofc.omega_o"),
    ("K_d = [0.0, 0.0, 0.0]", "K_d = [0.0, nan, 0.0]", "pofc.K_d[1]"),
    ("T_s = 0.01", "T_s = 0.0", "T_s"),
    ("u_max = 24.0", "u_maxx = 24.0", "u_maxx"),
    ("[rac]", "[racc]", "racc"),
])
def test_controller_errors_are_named(write, old, new, field):
    with pytest.raises(ConfigError) as info:
        load_controller(write("c.toml", CONTROLLER.replace(old, new)))
    assert info.value.field == field or info.value.field.strip("[]") == field


def test_digest_changes_with_values():
    robot = load_robot()
    import dataclasses

    assert robot.digest() == load_robot().digest()
    assert dataclasses.replace(robot, m=36.0).digest() != robot.digest()
