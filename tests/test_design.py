"""Gains designed from the model (omr_codegen.design, `gains --design`): the matched input
gain against its closed form, the centred one against its window, the design's target on
the built-in robots, and the controller file it prints."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from omr_codegen import design
from omr_codegen.model import derive
from omr_codegen.spec import ControllerSpec, load_controller, load_robot

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "src" / "omr_codegen" / "data" / "examples"
ROBOTS = {"paper": None, "ssl": EXAMPLES / "ssl.toml", "mecanum": EXAMPLES / "mecanum.toml"}


@pytest.fixture(scope="module", params=[pytest.param(name, marks=() if name == "paper" else pytest.mark.slow)
                                        for name in ROBOTS])
def designed(request):
    robot = load_robot(ROBOTS[request.param])
    model = derive(robot)
    return request.param, robot, model, design.design_gains(model, robot)


def test_the_matched_input_gain_is_the_closed_form_at_the_observer_bandwidth():
    """b = omega / |D + i omega M| with M and D the invariant diagonal of the closed form
    M = (diag(m, m, I_v) + I_0 J^T J)/p2, D = (b_0 + k_t k_b/R_a) J^T J/p2 (tests/reference.py)."""
    import math as m

    from reference import layout_matrices

    robot = load_robot(ROBOTS["ssl"])
    wheels = [(*w.position(), m.radians(float(w.heading_deg)), m.radians(float(w.roller_deg))) for w in robot.layout()]
    M, _, D, _ = layout_matrices(robot.parameters(), wheels, 0.0, 0.0)
    omega = (16.0, 16.0, 9.0)
    expected = [w / abs(complex(d, w * mm)) for w, d, mm in
                zip(omega, ((D[0, 0] + D[1, 1]) / 2, (D[0, 0] + D[1, 1]) / 2, D[2, 2]),
                    ((M[0, 0] + M[1, 1]) / 2, (M[0, 0] + M[1, 1]) / 2, M[2, 2]))]
    got = design.matched_input_gain(derive(robot), robot, omega)
    assert got == pytest.approx(expected, rel=5e-4)  # rounded to four digits
    assert got[2] > 50 * got[0] > 0  # the heading channel's M_theta_theta is 0.004


def test_the_design_meets_its_target_and_centres_every_channel(designed):
    name, robot, model, d = designed
    assert d.meets_target, d.misses
    a = d.analysis
    assert a.window.contains(1 / 3, 3)
    assert a.least_damped.damping >= 0.3 and a.slowest.decay >= 1.0
    for channel in a.channels:
        assert abs(math.log(channel.gain.centre)) < math.log(1.25), (channel.channel, channel.gain)
    g = d.controller.pofc
    assert g.order in (1, 2) and all(0 < w <= 16.0 for w in g.omega_o)
    assert d.controller.rac.K_p == tuple(l * l for l in g.Lambda)
    assert d.controller.rac.K_d == tuple(2 * l for l in g.Lambda)
    assert set(d.reasons) >= {"pofc.order", "pofc.Lambda", "pofc.K_d", "pofc.omega_o", "pofc.input_gain", "rac"}


def test_the_printed_file_loads_back_to_the_design_and_verifies(designed, write, cli):
    name, robot, model, d = designed
    text = design.controller_toml(d, "robot.toml", robot.digest(), "<built-in controller.toml>")
    path = write("designed.toml", text)
    assert load_controller(path).digest() == d.controller.digest()
    args = ["verify", "--controller-config", str(path)] + (["--robot", str(ROBOTS[name])] if ROBOTS[name] else [])
    r = cli(*args)
    assert r.code == 0, r.out[-2000:]
    assert f"the controller file {path}" in r.out


def test_resolving_matched_and_centred_needs_the_model_and_lowering_refuses_without(designed):
    from omr_codegen.lower import lower

    name, robot, model, d = designed
    base = d.controller.with_pofc(input_gain="matched", b_hat=None)
    with pytest.raises(ValueError, match="not resolved"):
        lower(model, robot, base).observers
    matched = design.resolve_controller(model, robot, base)
    assert matched.pofc.b_hat == design.matched_input_gain(model, robot, base.pofc.omega_o)
    centred = design.resolve_controller(model, robot, base.with_pofc(input_gain="centred"))
    assert centred.pofc.b_hat == pytest.approx(d.controller.pofc.b_hat, rel=1e-3)


def test_a_controller_file_s_input_gain_is_checked_by_name(write, cli):
    base = (ROOT / "src" / "omr_codegen" / "data" / "controller.toml").read_text()
    for bad, why in (('"centered"', "'centered'"), ("[1.0, 2.0]", "[1.0, 2.0]"), ("[1.0, -2.0, 3.0]", "-2.0"),
                     ("[1.0, 2.0, 1e13]", "10000000000000.0")):
        omega = "omega_o = [16.0, 16.0, 4.0]"
        path = write("c.toml", base.replace(omega, f"{omega}\ninput_gain = {bad}", 1))
        r = cli("verify", "--controller-config", str(path))
        assert r.code == 2, (bad, r.err)
        assert "pofc.input_gain" in r.err and why in r.err and '"paper", "matched", "centred"' in r.err
        assert r.err.count("\n") == 1


def test_gains_design_prints_writes_and_refuses_what_is_not_its_own(cli, tmp_path):
    r = cli("gains", "--design")
    assert r.code == 0, r.err
    assert "input_gain = [" in r.out and "[rac]" in r.out
    ControllerSpec.from_table(__import__("tomllib").loads(r.out))
    out = tmp_path / "d"
    r = cli("gains", "--design", "--out", str(out))
    assert r.code == 0 and (out / "controller.toml").read_text().startswith("# Gains designed by omr-codegen")
    (out / "controller.toml").write_text("mine\n")
    r = cli("gains", "--design", "--out", str(out))
    assert r.code == 2 and "controller.toml" in r.err and (out / "controller.toml").read_text() == "mine\n"
    r = cli("gains", "--design", "--json")
    assert r.code == 0 and r.json()["meets_target"] is True and r.json()["closed_loop"]["window"]["low"] < 1 / 3


@pytest.mark.parametrize("argv, what", [
    (["gains", "--design", "--order", "2"], "--order"),
    (["gains", "--order", "2"], "--omega"),
    (["gains", "--order", "2", "--omega", "16", "--robot", "r.toml"], "--robot"),
])
def test_gains_options_that_do_not_go_together_are_one_line(cli, argv, what):
    r = cli(*argv)
    assert r.code == 2 and what in r.err and r.err.count("\n") == 1


@pytest.mark.slow
def test_a_robot_without_a_controller_file_gets_designed_gains_and_verify_says_so(cli):
    r = cli("verify", "--robot", str(ROBOTS["mecanum"]))
    assert r.code == 0, r.out[-1500:]
    assert r.out.startswith("controller: gains designed for this robot")
    r = cli("verify")
    assert r.code == 0 and r.out.startswith("controller: the paper's gains")
