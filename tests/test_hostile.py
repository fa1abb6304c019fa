"""What a hostile new user found (issue 20): each exact case, reproduced.

Each test is the case as the issue gives it; the promise it checks is the README's
own: one line naming the field, the right exit status, bounded work, nothing lost.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

#: The body and drive train of the paper's robot, for files that add wheel tables.
SHARED = """schema = 2
m = 35.0
I_v = 1.35
r = 0.06
I_0 = 3.15e-5
k_t = 0.0292
k_b = 0.02911370910
n = 186.0
b_0 = 1.5e-4
R_a = 0.61
"""


def wheel_robot(**override: str) -> str:
    """A three-wheel robot in wheel tables (the paper's layout); ``override`` replaces
    one key of the first wheel by the text given (``heading_deg="1e1000"``); ``x`` or
    ``y`` switch that wheel to Cartesian form."""
    wheels = [{"angle_deg": str(a), "distance": "0.192", "heading_deg": str(a + 90)} for a in (30, 150, 270)]
    if {"x", "y"} & override.keys():
        wheels[0] = {"x": "0.166276877526612", "y": "0.096", "heading_deg": "120"}
    wheels[0].update(override)
    return SHARED + "".join("\n[[wheel]]\n" + "".join(f"{k} = {v}\n" for k, v in w.items()) for w in wheels)


def one_error_line(res, status: int = 2) -> str:
    """The single error line of a refused run (exit ``status``, no traceback)."""
    assert res.code == status, (res.code, res.out, res.err)
    lines = res.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("omr-codegen: error: "), res.err
    assert "Traceback" not in res.err
    return lines[0]


# --------------------------------------------------------------------------- #
# 2, 4, 18: numbers in a wheel table
# --------------------------------------------------------------------------- #

#: Every verb that reads a robot file, with the other arguments it needs; each
#: refuses the robot before any work (derivation, build, co-simulation).
ROBOT_VERBS = [("robot",), ("derive",), ("verify",), ("generate",), ("fmu",),
               ("simulate", "--scenario", "circle", "--controller", "pofc"), ("report",), ("all",)]


@pytest.mark.parametrize("key, text, shown", [("heading_deg", "1e1000", "1E+1000"), ("angle_deg", "1e400", "1E+400"),
                                              ("x", "1e309", "1E+309")])
@pytest.mark.parametrize("verb", ROBOT_VERBS, ids=lambda v: v[0])
def test_an_out_of_range_wheel_number_is_one_line_through_every_verb(cli, tmp_path, verb, key, text, shown):
    """Item 2: ``heading_deg = 1e1000`` (and ``angle_deg = 1e400``, ``x = 1e309``) was a
    traceback with exit 1: the error path itself called ``float()`` on the exact value."""
    robot = tmp_path / "robot.toml"
    robot.write_text(wheel_robot(**{key: text}))
    out = ["--out", str(tmp_path / "out")] if verb[0] in ("generate", "fmu", "report", "all") else []
    line = one_error_line(cli(*verb, "--robot", str(robot), *out))
    assert f"wheel[1].{key} = {shown}: expected a finite number from -1e+06 to 1e+06" in line
    assert not (tmp_path / "out").exists()


def test_a_200_byte_robot_file_with_a_billion_digit_exponent_finishes(tmp_path):
    """Item 4: ``heading_deg = 1e-999999999`` made ``exact_number`` build a Fraction over
    10^999999999 and never finish. The exponent is bounded before the exact value is
    built: the file is refused in one line (run in a process of its own, so the old
    code's hang is a timeout here, not a hung test run)."""
    robot = tmp_path / "robot.toml"
    robot.write_text(wheel_robot(heading_deg="1e-999999999"))
    try:
        proc = subprocess.run([sys.executable, "-m", "omr_codegen", "verify", "--robot", str(robot)],
                              capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail("verify did not finish on heading_deg = 1e-999999999")
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"omr-codegen: error: {robot}: wheel[1].heading_deg = 1E-999999999: expected a finite number from -1e+06 "
        "to 1e+06, written with at most 40 decimal places"]


@pytest.mark.parametrize("key, text, shown", [("heading_deg", "1e999999999", "1E+999999999"),
                                              ("distance", "1e-999999999", "1E-999999999"),
                                              ("angle_deg", "-1e-999999999", "-1E-999999999"),
                                              ("roller_deg", "1e-999999999", "1E-999999999")])
def test_any_geometry_key_bounds_its_exponent_before_building_the_exact_value(tmp_path, key, text, shown,
                                                                              monkeypatch):
    """Item 4, any geometry key: the number is refused, shown as written, without ever
    building an exact value of more than a few dozen digits (checked by refusing to)."""
    from decimal import Decimal
    from fractions import Fraction

    from omr_codegen import spec
    from omr_codegen.errors import ConfigError

    def bounded(value=0, *args):
        if isinstance(value, Decimal) and value.is_finite() and not value.is_zero():
            assert abs(value.as_tuple().exponent) <= 100, f"an exact value of {value} was about to be built"
        return Fraction(value, *args)

    monkeypatch.setattr(spec, "Fraction", bounded)
    robot = tmp_path / "robot.toml"
    robot.write_text(wheel_robot(**{key: text}))
    with pytest.raises(ConfigError) as info:
        spec.load_robot(robot)
    assert (info.value.field, repr(info.value.value)) == (f"wheel[1].{key}", shown)


def test_a_subnormal_distance_is_shown_as_written_not_as_zero(cli, tmp_path):
    """Item 18: ``distance = 1e-400`` was reported as ``0.0``."""
    robot = tmp_path / "robot.toml"
    robot.write_text(wheel_robot(distance="1e-400"))
    line = one_error_line(cli("verify", "--robot", str(robot)))
    assert line.endswith("wheel[1].distance = 1E-400: expected a distance > 0 of at least 1e-12 m"), line
