"""Experiment design and the open-loop scenario (issue 21, item 4): the designed voltages
excite every motor, uncorrelated, within u_max and the arena; the open-loop scenario
runs through the plant FMU on either master and gives the log `identify` reads."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from omr_codegen.errors import ConfigError
from omr_codegen.experiment import (ABOVE, AMPLITUDE, BELOW, Experiment, channel_poles, design_experiment, multisine,
                                    parse_arena, simulate_pose)
from omr_codegen.identify import read_log
from omr_codegen.lower import plant_start_values
from omr_codegen.openloop import is_open_loop, load_open_loop, log_csv, run_open_loop
from omr_codegen.scenarios import load_scenario
from omr_codegen.spec import load_controller, load_robot

from test_identify import diagonals, load_robot_path

U_MAX = 24.0
T_S = 0.01


def fmu_dir(fmus) -> str:
    return str(Path(fmus["omr_plant"]).parent)


# --------------------------------------------------------------------------- #
# The design
# --------------------------------------------------------------------------- #


def test_arena_is_parsed_or_refused_in_one_line():
    assert parse_arena("4x4") == (4.0, 4.0) and parse_arena("3.5X6") == (3.5, 6.0)
    for bad in ("4", "4x", "x4", "0x4", "-1x4", "4x4x4", "inf x 4", "1e9x4"):
        with pytest.raises(ConfigError) as err:
            parse_arena(bad)
        assert err.value.field == "--arena" and "\n" not in err.value.line()


def test_the_multisine_channels_share_no_line_have_zero_mean_and_are_uncorrelated():
    n = 6000
    u, lines = multisine(n, T_S, 3, (0.3, 5.0), 0.05)
    assert u.shape == (n, 3) and np.allclose(np.abs(u).max(axis=0), 1.0)
    freqs = [f for ch in lines for f in ch]
    assert len(freqs) == len(set(freqs)) and min(freqs) >= 0.3 - 1e-12 and max(freqs) <= 5.0 + 1e-12
    assert np.all(np.abs(u.mean(axis=0)) < 1e-9)
    corr = np.corrcoef(u.T)
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 1e-9), corr
    # each channel's spectrum is on its own lines only
    spectrum = np.abs(np.fft.rfft(u, axis=0))
    bins = np.fft.rfftfreq(n, T_S)
    for i, ch in enumerate(lines):
        on = np.isin(np.round(bins, 9), np.round(ch, 9))
        assert spectrum[~on, i].max() < 1e-6 * spectrum[on, i].max()


def test_the_band_comes_from_the_channel_poles(model):
    robot = load_robot()
    poles = channel_poles(model, robot)
    assert len(poles) == 3 and np.all(poles > 0)
    # the paper's robot: M(0) and D(0) are diagonal, so the poles are D_ii / M_ii (45.5 and 47.1 1/s)
    M, D = diagonals(model, robot)
    assert np.allclose(poles, np.sort(D / M), rtol=1e-12), (poles, D / M)
    slower = dataclasses.replace(robot, m=robot.m * 4, I_v=robot.I_v * 4)
    assert channel_poles(model, slower)[0] < poles[0]


@pytest.fixture(scope="module")
def designed(model) -> Experiment:
    robot = load_robot()
    return design_experiment(model, robot, U_MAX, T_S, 15.0, (4.0, 4.0))


def test_the_design_stays_within_u_max_and_in_the_arena(model, designed):
    robot = load_robot()
    assert designed.u.shape == (1500, 3)
    assert np.abs(designed.u).max() <= AMPLITUDE * U_MAX + 1e-12 and np.abs(designed.u).max() < U_MAX
    assert np.allclose(np.abs(designed.u).max(axis=0), designed.amplitude)
    # every motor is excited, on its own lines inside the band and nowhere else
    spectrum = np.abs(np.fft.rfft(designed.u, axis=0))
    bins = np.round(np.fft.rfftfreq(len(designed.u), T_S), 9)
    assert len(designed.lines) == 3
    for i, lines in enumerate(designed.lines):
        assert len(lines) >= 2 and designed.band[0] - 1e-9 <= min(lines) and max(lines) <= designed.band[1] + 1e-9
        on = np.isin(bins, np.round(lines, 9))
        assert on.sum() == len(lines) and spectrum[~on, i].max() < 1e-6 * spectrum[on, i].min()
    # the band: the slowest pole's corner over BELOW to the fastest's times ABOVE, capped at half
    # identify's filter bandwidth (a fifth of Nyquist): 1.45 to 5 Hz here
    corners = np.array(designed.poles) / (2 * np.pi)
    assert designed.band == pytest.approx((corners[0] / BELOW, min(corners[-1] * ABOVE, 0.5 * 0.2 * 50 / 1)))
    pose = simulate_pose(model, robot, designed.u, T_S, U_MAX)
    room = 2.0 - designed.footprint
    assert np.abs(pose[:, :2]).max() <= room
    assert np.isclose(pose[:, 0].max(), designed.extent[1]) and np.isclose(pose[:, 1].min(), designed.extent[2])
    # a smaller arena scales the same sequence down, and one too small is refused
    small = design_experiment(model, robot, U_MAX, T_S, 15.0, (2 * designed.footprint + 0.02,) * 2)
    assert small.scalings > 0 and small.amplitude < designed.amplitude
    assert np.allclose(small.u / small.amplitude, designed.u / designed.amplitude)
    with pytest.raises(ConfigError) as err:
        design_experiment(model, robot, U_MAX, T_S, 15.0, (2 * designed.footprint + 0.002,) * 2)
    assert err.value.field == "--arena" and "larger arena" in err.value.line()


def test_the_design_is_byte_identical_and_its_scenario_loads(designed, tmp_path, model):
    again = design_experiment(model, load_robot(), U_MAX, T_S, 15.0, (4.0, 4.0))
    assert again.csv_text() == designed.csv_text() and again.scenario_toml() == designed.scenario_toml()
    (tmp_path / "experiment.csv").write_text(designed.csv_text())
    (tmp_path / "experiment.toml").write_text(designed.scenario_toml())
    assert is_open_loop(tmp_path / "experiment.toml") and not is_open_loop("circle")
    scenario = load_open_loop(tmp_path / "experiment.toml")
    assert scenario.T_s == pytest.approx(T_S) and scenario.duration == 15.0
    assert np.allclose(scenario.u, designed.u, atol=5e-7)
    # the closed-loop loader refuses it, saying what runs it
    with pytest.raises(ConfigError) as err:
        load_scenario(tmp_path / "experiment.toml")
    assert err.value.field == "kind" and "simulate --scenario FILE" in err.value.line()


# --------------------------------------------------------------------------- #
# The open-loop scenario through the plant FMU
# --------------------------------------------------------------------------- #


def test_both_masters_replay_the_same_bits_and_the_log_reads(default_fmus, designed, tmp_path):
    (tmp_path / "experiment.csv").write_text(designed.csv_text())
    text = designed.scenario_toml().replace("duration = 15.0", "duration = 6.0")
    (tmp_path / "short.toml").write_text(text + "\n[sensing.encoders]\ncounts = 1024\n")
    scenario = load_open_loop(tmp_path / "short.toml")
    native = run_open_loop(scenario, default_fmus["omr_plant"], master="native")
    fmpy = run_open_loop(scenario, default_fmus["omr_plant"], master="fmpy")
    assert np.array_equal(native.phi, fmpy.phi) and np.array_equal(native.pose, fmpy.pose)
    quantum = 2 * np.pi / 1024
    assert np.allclose(native.phi / quantum, np.round(native.phi / quantum), atol=1e-6)
    assert np.ptp(native.pose[:, 0]) > 0 and np.ptp(native.pose[:, 2]) > 0
    path = tmp_path / "log.csv"
    path.write_text(log_csv(native))
    log = read_log(path, 3, U_MAX)
    assert log.pose is not None and log.u.shape == (600, 3)


@pytest.mark.parametrize("change, field", [
    (("csv = \"experiment.csv\"", "csv = \"missing.csv\""), "input.csv"),
    (("kind = \"open-loop\"", "kind = \"open-loop\"\nspeed = 1"), "speed"),
    (("tau_coulomb = 0.0", "tau_coulomb = -1.0"), "plant.tau_coulomb"),
    (("duration = 15.0", "duration = 16.0"), "duration"),
    (("[input]", "[sensing.vision]\n[input]"), "[sensing.vision]"),
])
def test_a_bad_open_loop_scenario_is_refused_by_key(designed, tmp_path, change, field):
    (tmp_path / "experiment.csv").write_text(designed.csv_text())
    path = tmp_path / "experiment.toml"
    text = designed.scenario_toml()
    assert change[0] in text
    path.write_text(text.replace(change[0], change[1]))
    with pytest.raises(ConfigError) as err:
        load_open_loop(path)
    assert err.value.field == field and "\n" not in err.value.line()


def test_a_voltage_csv_with_an_uneven_step_is_refused(designed, tmp_path):
    lines = designed.csv_text().splitlines()
    cells = lines[10].split(",")
    cells[0] = "0.0905"
    lines[10] = ",".join(cells)
    (tmp_path / "experiment.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "experiment.toml").write_text(designed.scenario_toml())
    with pytest.raises(ConfigError) as err:
        load_open_loop(tmp_path / "experiment.toml")
    assert err.value.field.startswith("input.csv t at row") and "constant step" in err.value.line()


def test_the_cli_designs_simulates_and_identifies(cli, default_fmus, model, tmp_path):
    """The whole chain at the command line, on the nominal robot: design (15 s), the
    open-loop scenario through the plant FMU, identify its log: M(0) and D(0) within 5 %.
    Each output is refused or kept by the manifest rules; bad input is one line, exit 2."""
    exp = tmp_path / "exp"
    res = cli("identify", "--design-experiment", "--robot", str(load_robot_path()), "--duration", "15",
              "--out", str(exp))
    assert res.code == 0, res.err
    assert (exp / "experiment.csv").is_file() and (exp / "experiment.toml").is_file()
    first = (exp / "experiment.csv").read_bytes()
    assert cli("identify", "--design-experiment", "--robot", str(load_robot_path()), "--duration", "15",
               "--out", str(exp)).code == 0
    assert (exp / "experiment.csv").read_bytes() == first
    again = tmp_path / "again"
    assert cli("identify", "--design-experiment", "--robot", str(load_robot_path()), "--duration", "15",
               "--out", str(again)).code == 0
    for name in ("experiment.csv", "experiment.toml"):
        assert (again / name).read_bytes() == (exp / name).read_bytes()
    u = np.loadtxt(exp / "experiment.csv", delimiter=",", skiprows=1)[:, 1:]
    assert 0 < np.abs(u).max() <= load_controller().u_max and np.all(np.std(u, axis=0) > 1.0)
    logs = tmp_path / "logs"
    res = cli("simulate", "--scenario", str(exp / "experiment.toml"), "--fmus", fmu_dir(default_fmus),
              "--out", str(logs))
    assert res.code == 0, res.err
    log = logs / "experiment_log.csv"
    assert log.read_text().splitlines()[0] == "t,u1,u2,u3,phi1,phi2,phi3,x,y,theta"
    # the plant FMU's robot (not only the design's own simulation) stays inside the default 4 x 4 m arena
    pose = np.loadtxt(log, delimiter=",", skiprows=1)[:, 7:9]
    start = plant_start_values(load_robot())
    footprint = max(np.hypot(start[f"wheel{i}_x"], start[f"wheel{i}_y"]) for i in (1, 2, 3))
    assert np.abs(pose).max() <= 2.0 - footprint and np.ptp(pose[:, 0]) > 0.001
    out = tmp_path / "identified"
    res = cli("identify", "--robot", str(load_robot_path()), "--log", str(log), "--out", str(out))
    assert res.code == 0, res.err
    got_M, got_D = diagonals(model, load_robot(out / "robot.toml"))
    true_M, true_D = diagonals(model, load_robot())
    assert np.all(np.abs(got_M / true_M - 1) < 0.05) and np.all(np.abs(got_D / true_D - 1) < 0.05)
    assert (out / "identified.json").is_file()
    # refusals: one line, exit 2, nothing written
    for argv, needle in (
            (("identify", "--design-experiment", "--robot", str(load_robot_path()), "--duration", "1",
              "--out", str(tmp_path / "a")), "--duration"),
            (("identify", "--design-experiment", "--robot", str(load_robot_path()), "--duration", "15",
              "--arena", "0.3x0.3", "--out", str(tmp_path / "b")), "--arena"),
            (("identify", "--design-experiment", "--robot", str(load_robot_path()), "--duration", "15"), "--out"),
            (("identify", "--design-experiment", "--robot", str(load_robot_path()), "--duration", "15",
              "--log", str(log), "--out", str(tmp_path / "c")), "--log"),
            (("identify", "--robot", str(load_robot_path()), "--arena", "4x4", "--log", str(log)), "--arena"),
            (("simulate", "--scenario", str(exp / "experiment.toml"), "--controller", "pofc"), "--controller"),
    ):
        res = cli(*argv)
        assert res.code == 2 and len(res.err.strip().splitlines()) == 1 and needle in res.err, (argv, res.err)
        assert "Traceback" not in res.err
    assert not any((tmp_path / d).exists() for d in "abc")


def test_simulate_refuses_an_open_loop_voltage_beyond_u_max(cli, designed, tmp_path):
    text = designed.csv_text().splitlines()
    cells = text[5].split(",")
    cells[2] = "30.0"
    text[5] = ",".join(cells)
    (tmp_path / "experiment.csv").write_text("\n".join(text) + "\n")
    (tmp_path / "experiment.toml").write_text(designed.scenario_toml())
    res = cli("simulate", "--scenario", str(tmp_path / "experiment.toml"), "--out", str(tmp_path / "o"))
    assert res.code == 2 and "input.csv u2 at row 6" in res.err and "u_max" in res.err, res.err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_the_designed_experiment_identifies_a_robot_that_is_not_the_nominal(default_fmus, model, tmp_path):
    """Item 4's acceptance: the experiment designed for the nominal robot (60 s, 4 x 4 m),
    replayed through the plant FMU on a robot that differs (m +15 %, b_0 x1.5, R_a
    +25 %) with Coulomb friction, rolling resistance and 1024-count encoders, gives a
    log that identify accepts, and each diagonal entry of M(0) and D(0) it finds is
    within 5 % of the true robot's (the nominal's are 8-21 % off)."""
    from omr_codegen.identify import identify

    nominal = load_robot()
    experiment = design_experiment(model, nominal, U_MAX, T_S, 60.0, (4.0, 4.0))
    (tmp_path / "experiment.csv").write_text(experiment.csv_text())
    text = experiment.scenario_toml().replace("tau_coulomb = 0.0", "tau_coulomb = 0.003")
    text = text.replace("c_roll = 0.0", "c_roll = 0.02") + "\n[sensing.encoders]\ncounts = 1024\n"
    (tmp_path / "experiment.toml").write_text(text)
    changes = {"m": nominal.m * 1.15, "b_0": nominal.b_0 * 1.5, "R_a": nominal.R_a * 1.25}
    true = dataclasses.replace(nominal, **changes)
    run = run_open_loop(load_open_loop(tmp_path / "experiment.toml"), default_fmus["omr_plant"],
                        parameters=plant_start_values(true))
    assert np.abs(run.pose[:, :2]).max() < 2.0 - experiment.footprint  # the true robot stays in the arena too
    path = tmp_path / "log.csv"
    path.write_text(log_csv(run))
    result = identify(read_log(path, 3, load_controller().u_max), nominal, model)
    true_M, true_D = diagonals(model, true)
    nom_M, nom_D = diagonals(model, nominal)
    got_M, got_D = diagonals(model, result.robot)
    assert np.all(np.abs(nom_M / true_M - 1) > 0.05) and np.all(np.abs(nom_D / true_D - 1) > 0.05)
    assert np.all(np.abs(got_M / true_M - 1) < 0.05), (got_M, true_M)
    assert np.all(np.abs(got_D / true_D - 1) < 0.05), (got_D, true_D)
