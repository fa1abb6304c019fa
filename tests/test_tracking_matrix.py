"""Evidence that the designed POFC tracks every robot it certifies: every built-in robot
and two layouts of the tests' own (a six-wheel hexagon and a five-wheel irregular robot,
both with the paper's body and drive train), co-simulated through the FMUs on the circle
with gains from `gains --design`, on the nominal plant and with the plant's input matrix
scaled by 0.5 and 2 (the plant FMU's drive_gain, which the controller does not know).

A drive train that needs more voltage than it has cannot follow the reference with any
controller: the paper's drive train needs 23.6 V of its 24 V on the circle, so at half its
drive gain it would need 47 V. There the pre-run check (omr_codegen.actuator) must refuse
the circle, and the loop is shown on the slowest circle that drive can follow instead (a
third of the speed and turning rate), never by changing the plant or the threshold.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from omr_codegen.actuator import SaturationError, check_headroom, required_voltages
from omr_codegen.cosim import closed_loop
from omr_codegen.design import design_gains
from omr_codegen.lower import lower
from omr_codegen.metrics import run_indices
from omr_codegen.model import derive
from omr_codegen.pipeline import compile_fmus_for
from omr_codegen.scenarios import load_scenario
from omr_codegen.spec import load_robot

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "src" / "omr_codegen" / "data" / "examples"
DATA = Path(__file__).resolve().parent / "data"
ROBOTS = {"paper": None, "ssl": EXAMPLES / "ssl.toml", "mecanum": EXAMPLES / "mecanum.toml",
          "hexagon": DATA / "hexagon.toml", "five_irregular": DATA / "five_irregular.toml"}

#: The issue's bar for "tracks": over the circle's steady window, true pose, no sensing.
TRACKS = (0.005, 0.01)

DRIVE_GAINS = (1.0, 0.5, 2.0)


def slower(scenario, factor: float):
    """``scenario`` with its path and turning ``factor`` times slower (same shape, same windows)."""
    ref = dataclasses.replace(scenario.reference, wx=scenario.reference.wx / factor,
                              wy=scenario.reference.wy / factor, rate=scenario.reference.rate / factor)
    return dataclasses.replace(scenario, reference=ref, name=f"{scenario.name} at 1/{factor:g} speed")


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ROBOTS))
def test_designed_pofc_tracks_the_circle_on_the_nominal_and_scaled_plants(name, tmp_path):
    robot = load_robot(ROBOTS[name])
    model = derive(robot)
    design = design_gains(model, robot)
    assert design.meets_target, design.misses
    lowered = lower(model, robot, design.controller)
    fmus = compile_fmus_for(robot, design.controller, tmp_path)
    circle = load_scenario("circle")
    results = {}
    for g in DRIVE_GAINS:
        scenario = circle
        headroom = required_voltages(lowered, scenario, plant={"drive_gain": g})
        if not headroom.holds:
            with pytest.raises(SaturationError, match="no controller can follow it"):
                check_headroom(headroom, allow_saturation=False)
            assert g < 1, (name, g, headroom.text())  # only a weaker drive may run out of voltage
            scenario = slower(circle, 3.0)
            assert required_voltages(lowered, scenario, plant={"drive_gain": g}).holds
        params = {**scenario.plant_parameters(), "drive_gain": g}
        run = closed_loop(fmus["omr_plant"], fmus["omr_pofc"], "pofc", scenario.reference, scenario.duration, params)
        steady = next(w for w in run_indices(run.data, scenario.all_windows()) if w.name == "steady")
        results[g] = (scenario.name, steady.MAE_xy, steady.MAE_theta)
    for g, (where, xy, theta) in results.items():
        assert xy < TRACKS[0] and theta < TRACKS[1], (name, g, where, xy, theta)
