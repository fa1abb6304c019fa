"""The closed-loop certificate (omr_codegen.closedloop) against an independent
reconstruction of the sampled loop (tests/closed_loop_oracle.py), its gate on the paper's
robot and on the SSL example, and checks that must fail for broken inputs."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from closed_loop_oracle import channel_radius, spectral_radius, window_edge
from omr_codegen import closedloop
from omr_codegen.certificate import certify_pipeline
from omr_codegen.lower import lower
from omr_codegen.model import derive
from omr_codegen.spec import load_controller, load_robot

ROOT = Path(__file__).resolve().parents[1]
SSL = ROOT / "src" / "omr_codegen" / "data" / "examples" / "ssl.toml"


def wheels_of(robot):
    return [(*w.position(), math.radians(float(w.heading_deg)), math.radians(float(w.roller_deg)))
            for w in robot.layout()]


@pytest.fixture(scope="module")
def paper():
    robot = load_robot()
    return lower(derive(robot), robot, load_controller())


@pytest.fixture(scope="module")
def ssl_paper_gains():
    robot = load_robot(SSL)
    return lower(derive(robot), robot, load_controller())


def oracle_args(lowered, g=(1.0, 1.0, 1.0)):
    c = lowered.controller
    return dict(T_s=c.T_s, p=c.pofc.order, Lambda=c.pofc.Lambda, K_d=c.pofc.K_d, omega=c.pofc.omega_o,
                b_hat=c.pofc.b_hat, g=g)


def test_the_ssl_heading_channel_reconstructed_on_its_own_is_unstable_with_the_paper_gains(ssl_paper_gains):
    """The issue's finding, reproduced by the simplest independent model: the SSL heading
    channel alone (M_theta_theta, D_theta_theta, the paper's p = 2, omega_o = Lambda = 4,
    K_d = 1, b_hat = 1) has spectral radius 1.015; the project's MIMO analysis agrees."""
    robot = ssl_paper_gains.robot
    from reference import layout_matrices

    M, _, D, _ = layout_matrices(robot.parameters(), wheels_of(robot), 0.0, 0.0)
    alone = channel_radius(M[2, 2], D[2, 2], 0.01, 2, 4.0, 1.0, 4.0, 1.0)
    assert alone == pytest.approx(1.015, abs=5e-4)
    analysis = closedloop.analyse(ssl_paper_gains)
    assert analysis.window is None
    assert analysis.radius == pytest.approx(alone, abs=2e-3)


@pytest.mark.parametrize("case", ["paper", "ssl"])
def test_the_spectral_radius_equals_the_independent_reconstruction(case, paper, ssl_paper_gains):
    lowered = paper if case == "paper" else ssl_paper_gains
    robot = lowered.robot
    analysis = closedloop.analyse(lowered, turning_rate=0.35)
    expected = max(spectral_radius(robot.parameters(), wheels_of(robot), math.pi * k / 12, rate, **oracle_args(lowered))
                   for k in range(12) for rate in (0.0, 0.35))
    assert analysis.radius == pytest.approx(expected, rel=1e-9)


def test_the_paper_window_equals_the_independent_reconstruction(paper):
    """The paper's gains on the paper's robot: stable for g from about 0.52 to 31 (the
    issue's x-channel edge, 0.52), so the gate [0.6, 1.6] passes."""
    robot = paper.robot
    analysis = closedloop.analyse(paper, turning_rate=0.35)

    def stable(g):
        return max(spectral_radius(robot.parameters(), wheels_of(robot), 0.0, rate, **oracle_args(paper, (g, g, g)))
                   for rate in (0.0, 0.35)) < 1

    low, high = window_edge(stable, 1.0, 0.1), window_edge(stable, 1.0, 100.0)
    assert low == pytest.approx(0.52, abs=0.01)
    assert analysis.window.low == pytest.approx(low, rel=2e-3)
    assert analysis.window.high == pytest.approx(high, rel=2e-3)
    assert analysis.window.contains(*closedloop.GATE)


def test_the_gate_passes_for_the_paper_and_fails_for_ssl_with_the_paper_input_gain(paper, ssl_paper_gains):
    ok = closedloop.closed_loop_checks(paper, closedloop.analyse(paper))
    assert ok.holds, ok.failures
    bad = closedloop.closed_loop_checks(ssl_paper_gains, closedloop.analyse(ssl_paper_gains))
    assert [c.name for c in bad.failures] == ["closed loop stable for g in [0.6, 1.6]"]
    assert "unstable at g = 1 (spectral radius 1.01" in bad.failures[0].detail
    assert "not a proof" in bad.failures[0].detail


def test_an_input_gain_far_outside_the_window_fails_the_gate(paper):
    """b_hat 100 times the paper's puts the loop gain at 0.01 of what the observer
    assumes, below the window's lower edge: the same gains, refused."""
    controller = paper.controller.with_pofc(input_gain=(100.0,) * 3, b_hat=(100.0,) * 3)
    lowered = lower(paper.model, paper.robot, controller)
    cert = closedloop.closed_loop_checks(lowered, closedloop.analyse(lowered))
    assert not cert.checks[0].holds


def test_the_delayed_window_is_narrower_and_the_margins_are_the_channel_windows(paper):
    analysis = closedloop.analyse(paper)
    assert analysis.delayed.high < analysis.window.high
    x, y, theta = analysis.channels
    assert x.gain.low == pytest.approx(y.gain.low) and x.gain.high == pytest.approx(y.gain.high)
    # the common window is the intersection of what every channel tolerates, at most
    assert analysis.window.low >= min(c.gain.low for c in analysis.channels) * (1 - 1e-3)
    assert 0 < x.phase_margin < 90 and x.crossover > 0
    assert analysis.least_damped.damping == min(m.damping for m in analysis.modes)


def test_a_mode_s_damping_and_decay_are_those_of_its_eigenvalue(paper):
    """The least damped mode against the eigenvalues of the independent loop: some
    eigenvalue z has ln(z)/T_s with that decay and damping."""
    robot = paper.robot
    analysis = closedloop.analyse(paper, turning_rate=0.35)
    worst = analysis.least_damped
    from closed_loop_oracle import loop_matrix

    z = np.linalg.eigvals(loop_matrix(robot.parameters(), wheels_of(robot), worst.heading, worst.turning_rate,
                                      **oracle_args(paper)))
    s = np.log(z.astype(complex)) / 0.01
    i = int(np.argmin(np.abs(-s.real - worst.decay) + np.abs(np.abs(s.imag) - worst.frequency)))
    assert -s[i].real == pytest.approx(worst.decay, rel=1e-6)
    assert -s[i].real / abs(s[i]) == pytest.approx(worst.damping, rel=1e-6)


def test_the_closed_loop_model_check_fails_when_the_kernel_is_not_the_analysed_law(paper):
    """Analyse one law, emit another: the Jacobian check says no."""
    other = lower(paper.model, paper.robot, paper.controller.with_pofc(K_d=(2.0, 1.0, 1.0)))
    swapped = lower(paper.model, paper.robot, paper.controller)
    swapped.__dict__["pofc"] = other.pofc  # the paper's gains analysed, K_d = (2, 1, 1)'s kernel emitted
    assert closedloop.kernel_matches(swapped) > 1e-3
    assert closedloop.kernel_matches(paper) <= 1e-12


def test_the_certificate_carries_the_analysis_and_the_stamp_says_it(paper):
    from omr_codegen.emit import make_stamp, provenance

    cert = certify_pipeline(paper)
    assert cert.holds and cert.closed_loop is not None
    assert [c.name for c in cert.checks][-2:] == list(closedloop.CLOSED_LOOP_CHECKS)
    stamp = make_stamp(paper.robot, paper.controller, cert)
    line = next(line for line in provenance("x", stamp) if line.startswith("Closed loop (linearised):"))
    assert cert.closed_loop.window.text() in line


def test_closed_loop_checks_fail_rather_than_vanish_when_the_constants_are_not_finite(paper):
    big = lower(paper.model, paper.robot, paper.controller.with_pofc(omega_o=(1e200, 16.0, 4.0)))
    cert = certify_pipeline(big)
    names = {c.name: c for c in cert.checks}
    for name in closedloop.CLOSED_LOOP_CHECKS:
        assert not names[name].holds and names[name].detail.startswith("not analysed")


@pytest.mark.slow
def test_verify_names_the_gate_for_ssl_with_the_paper_gains(cli, tmp_path):
    from omr_codegen.spec import DEFAULT_CONTROLLER  # noqa: F401  (the built-in file is the paper's)

    paper_file = ROOT / "src" / "omr_codegen" / "data" / "controller.toml"
    r = cli("verify", "--robot", str(SSL), "--controller-config", str(paper_file))
    assert r.code == 1
    import re

    assert re.search(r"^closed loop stable for g in \[0\.6, 1\.6\] +NO ", r.out, re.M)
    r = cli("generate", "--robot", str(SSL), "--controller-config", str(paper_file), "--out", str(tmp_path / "g"))
    assert r.code == 1 and "closed loop stable for g in [0.6, 1.6]" in r.err
    assert not (tmp_path / "g").exists() or not any((tmp_path / "g").iterdir())


def test_verify_json_carries_the_closed_loop_and_text_its_lines(cli):
    r = cli("verify", "--json")
    assert r.code == 0
    loop = r.json()["closed_loop"]
    assert loop["window"]["low"] == pytest.approx(0.52, abs=0.01) and loop["delayed_window"]["high"] > 1.6
    assert {c["channel"] for c in loop["channels"]} == {"x", "y", "theta"}
    assert loop["least_damped"]["damping"] == min(m["damping"] for m in loop["modes"])
    assert r.json()["controller_source"].startswith("the paper's gains")
    text = cli("verify").out
    assert "Closed loop, linearised (12 frozen headings, at rest and turning at 0.35 rad/s" in text
    assert "least damped mode:" in text and "slowest mode:" in text
