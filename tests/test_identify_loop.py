"""Issue 21, item 5's last bullet: controllers built from the identified robot track as
well as the same controllers built from the true robot, on the true plant."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omr_codegen.actuator import required_voltages
from omr_codegen.cosim import closed_loop
from omr_codegen.experiment import design_experiment
from omr_codegen.identify import identify, read_log
from omr_codegen.lower import plant_start_values
from omr_codegen.metrics import run_indices
from omr_codegen.openloop import load_open_loop, log_csv, run_open_loop
from omr_codegen.pipeline import compile_fmus_for, lowered_for
from omr_codegen.scenarios import load_scenario
from omr_codegen.spec import load_controller, load_robot

#: The tolerance of issue 21: within 1.2 x the true-built controller's index, or 0.5 mm above
#: it, whichever is larger (for IAE_xy, m s: 0.5 mm held over the whole run).
RATIO, FLOOR = 1.2, 0.5e-3

#: The true robot: off the nominal within the issue's ranges (m +15 %, b_0 x0.5, R_a +25 %).
#: The circle already needs 98 % of u_max on the nominal robot; b_0 x1.5 with R_a +25 % would
#: need 107 %, and every controller then saturates and tracks as badly as any other (the
#: comparison would say nothing about the models), so the damping is the one halved.
TRUE = {"m": 1.15, "b_0": 0.5, "R_a": 1.25}


@pytest.mark.slow
def test_controllers_built_from_the_identified_robot_track_as_the_true_robots_do(default_fmus, model, tmp_path,
                                                                                  capsys):
    """A robot that is not the nominal runs the experiment designed for the nominal (60 s,
    4 x 4 m) through the plant FMU, with Coulomb friction, rolling resistance and
    1024-count encoders; `identify` fits its log. RAC and matched-gain POFC (input_gain =
    "matched") are built from the identified robot and from the true one, and each runs the
    circle on the true plant: the identified-built one's MAE_xy (steady window) and IAE_xy
    (whole run) are within 1.2 x the true-built one's, or 0.5 mm above it (0.5 mm over 30 s
    for IAE), whichever is larger. No run may reach u_max (the comparison is of the models,
    not of the drivers' clipping). The figures are printed (-s shows them)."""
    nominal = load_robot()
    controller = load_controller()
    true = dataclasses.replace(nominal, **{k: getattr(nominal, k) * f for k, f in TRUE.items()})
    experiment = design_experiment(model, nominal, controller.u_max, controller.T_s, 60.0, (4.0, 4.0))
    (tmp_path / "experiment.csv").write_text(experiment.csv_text())
    text = experiment.scenario_toml().replace("tau_coulomb = 0.0", "tau_coulomb = 0.003")
    (tmp_path / "experiment.toml").write_text(text.replace("c_roll = 0.0", "c_roll = 0.02")
                                              + "\n[sensing.encoders]\ncounts = 1024\n")
    run = run_open_loop(load_open_loop(tmp_path / "experiment.toml"), default_fmus["omr_plant"],
                        parameters=plant_start_values(true))
    (tmp_path / "log.csv").write_text(log_csv(run))
    identified = identify(read_log(tmp_path / "log.csv", 3, controller.u_max), nominal, model).robot
    assert identified.digest() not in (nominal.digest(), true.digest())

    matched = controller.with_pofc(input_gain="matched", b_hat=None)
    circle = load_scenario("circle")
    headroom = required_voltages(lowered_for(true, matched), circle)
    assert headroom.holds, headroom.text()
    plant = {**circle.plant_parameters(), **plant_start_values(true)}
    figures, peaks, frictionless = {}, {}, {}
    for who, robot in (("true", true), ("identified", identified)):
        fmus = compile_fmus_for(robot, matched, tmp_path / who, only=("omr_pofc", "omr_rac"))
        for ctl in ("pofc", "rac"):
            record = closed_loop(default_fmus["omr_plant"], fmus[f"omr_{ctl}"], ctl, circle.reference,
                                 circle.duration, plant)
            whole, steady = run_indices(record.data, circle.all_windows())
            figures[who, ctl] = (steady.MAE_xy, whole.IAE_xy)
            peaks[who, ctl] = max(float(np.abs(record[f"u{i}"]).max()) for i in (1, 2, 3))
            # the same circle without the unmodeled friction, where a biased model cannot lean on it
            record = closed_loop(default_fmus["omr_plant"], fmus[f"omr_{ctl}"], ctl, circle.reference,
                                 circle.duration, {**plant, "tau_coulomb": 0.0, "c_roll": 0.0})
            whole, steady = run_indices(record.data, circle.all_windows())
            frictionless[who, ctl] = (steady.MAE_xy, whole.IAE_xy)
    with capsys.disabled():
        print(f"\ncircle on the true robot: reference needs {headroom.text()}")
        for ctl in ("pofc", "rac"):
            (tm, ti), (im, ii) = figures["true", ctl], figures["identified", ctl]
            print(f"{ctl}: MAE_xy steady {im * 1e3:.4f} mm (identified-built) against {tm * 1e3:.4f} mm "
                  f"(true-built); IAE_xy {ii * 1e3:.3f} against {ti * 1e3:.3f} mm s; peak |u| "
                  f"{peaks['identified', ctl]:.2f} and {peaks['true', ctl]:.2f} V")
        for ctl in ("pofc", "rac"):
            (tm, ti), (im, ii) = frictionless["true", ctl], frictionless["identified", ctl]
            print(f"{ctl}, no Coulomb friction or rolling resistance: MAE_xy steady {im * 1e3:.4f} mm against "
                  f"{tm * 1e3:.4f} mm; IAE_xy {ii * 1e3:.3f} against {ti * 1e3:.3f} mm s")
    assert all(p < controller.u_max for p in peaks.values()), peaks
    for runs in (figures, frictionless):
        for ctl in ("pofc", "rac"):
            (got_mae, got_iae), (ref_mae, ref_iae) = runs["identified", ctl], runs["true", ctl]
            assert got_mae <= max(RATIO * ref_mae, ref_mae + FLOOR), (ctl, runs)
            assert got_iae <= max(RATIO * ref_iae, ref_iae + FLOOR * circle.duration), (ctl, runs)
