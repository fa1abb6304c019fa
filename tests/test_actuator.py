"""The voltage a reference needs (omr_codegen.actuator) against an independent computation
from eq. 1 as printed, and the check that refuses, before any run, a reference the motors
cannot drive."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from omr_codegen.actuator import SaturationError, check_headroom, required_voltages
from omr_codegen.lower import lower
from omr_codegen.model import derive
from omr_codegen.scenarios import load_scenario
from omr_codegen.spec import load_controller, load_robot
from reference import eq1_matrices

ROOT = Path(__file__).resolve().parents[1]
CIRCLE = ROOT / "src" / "omr_codegen" / "data" / "scenarios" / "circle.toml"
NO_FRICTION = {"tau_coulomb": 0.0, "c_roll": 0.0}


@pytest.fixture(scope="module")
def lowered():
    robot = load_robot()
    return lower(derive(robot), robot, load_controller())


def test_the_circle_s_voltage_is_eq1_solved_for_u(lowered):
    """Without friction, u = B^+ (M qdd_d + (C + D) qd_d) from eq. 1 as printed, at every
    sample: the largest |u_i| and when."""
    sc = load_scenario("circle")
    got = required_voltages(lowered, sc, plant=NO_FRICTION)
    t = np.arange(int(round(sc.duration / 0.01)) + 1) * 0.01
    q, dq, ddq = (np.asarray(a) for a in sc.reference(t))
    params = load_robot().parameters()
    peak = (0.0, 0.0)
    for k in range(len(t)):
        M, C, D, B = eq1_matrices(params, q[2, k], dq[2, k])
        u = np.linalg.pinv(B) @ (M @ ddq[:, k] + (C + D) @ dq[:, k])
        if np.abs(u).max() > peak[0]:
            peak = (float(np.abs(u).max()), float(t[k]))
    assert got.peak == pytest.approx(peak[0], rel=1e-9)
    assert got.time == pytest.approx(peak[1])
    assert got.holds and 22 < got.peak < 24  # the paper's circle needs most of its 24 V


def test_friction_the_payload_and_the_drive_add_what_they_should(lowered):
    sc = load_scenario("circle")
    bare = required_voltages(lowered, sc, plant=NO_FRICTION)
    assert required_voltages(lowered, sc).peak > bare.peak  # Coulomb and rolling resistance cost volts
    half = required_voltages(lowered, sc, plant={**NO_FRICTION, "drive_gain": 0.5})
    assert half.peak == pytest.approx(2 * bare.peak, rel=1e-12) and not half.holds
    band = required_voltages(lowered, sc, plant={**NO_FRICTION, "u_deadband": 0.5})
    assert band.peak == pytest.approx(bare.peak + 0.5, rel=1e-12)
    lem = load_scenario("lemniscate")
    with_payload, without = required_voltages(lowered, lem), required_voltages(lowered, lem, payload=False)
    assert with_payload.peak > without.peak


def test_a_reference_beyond_u_max_is_refused_with_its_voltage_or_run_with_a_warning(lowered, cli, write):
    fast = write("fast.toml", CIRCLE.read_text().replace("x_period = 30.0", "x_period = 10.0")
                 .replace("y_period = 30.0", "y_period = 10.0"))
    headroom = required_voltages(lowered, load_scenario(fast))
    assert not headroom.holds
    with pytest.raises(SaturationError) as err:
        check_headroom(headroom, allow_saturation=False)
    assert "fast needs" in err.value.line() and "--allow-saturation" in err.value.line()
    assert check_headroom(headroom, allow_saturation=True).startswith(headroom.text())
    r = cli("simulate", "--scenario", str(fast), "--controller", "pofc")
    assert r.code == 2 and r.err.count("\n") == 1
    assert f"{headroom.peak:.3g} V of u_max = 24 V" in r.err and "motor" in r.err
    assert r.err.startswith(f"omr-codegen: error: {fast}: "), r.err  # the file it is about
    r = cli("simulate", "--scenario", str(fast), "--controller", "rac", "--allow-saturation", "--json")
    assert r.code == 0 and "warning" in r.err and r.json()["headroom"]["peak"] == pytest.approx(headroom.peak)
