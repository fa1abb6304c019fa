"""Other FMI tools run and check the FMUs: DNV's libcosim (libcosimpy) co-simulates plant
+ POFC on the circle against this project's master, and FMU Manipulation Toolbox's
``fmutool -check`` passes every FMU. Both are in the test extra; where one is missing
its tests skip and say so."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from omr_codegen.cosim import closed_loop
from omr_codegen.scenarios import load_scenario

POSE = ["x", "y", "theta"]
FMUTOOL = shutil.which("fmutool") or str(Path(sys.executable).parent / "fmutool")

needs_libcosim = pytest.mark.skipif(importlib.util.find_spec("libcosimpy") is None,
                                    reason="libcosimpy is not installed (pip install -e '.[test]')")
needs_fmutool = pytest.mark.skipif(not Path(FMUTOOL).is_file(),
                                   reason="fmutool is not installed (fmu-manipulation-toolbox; pip install -e '.[test]')")


def libcosim_closed_loop(plant: Path, controller: Path, scenario, n: int, T_s: float) -> np.ndarray:
    """Plant + POFC on libcosim's fixed-step algorithm at ``T_s``: the pose connected to
    the controller, its voltages to the plant, the reference fed by an override
    manipulator before each step (and as the initial value). Returns the plant's pose
    after each of ``n`` steps, n x 3."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_step_size(round(T_s * 1e9))  # libcosim counts time in nanoseconds
    p = ex.add_local_slave(CosimLocalSlave(fmu_path=str(plant), instance_name="plant"))
    c = ex.add_local_slave(CosimLocalSlave(fmu_path=str(controller), instance_name="pofc"))

    def refs(index):
        return {(v.name.decode() if isinstance(v.name, bytes) else v.name): v.reference
                for v in ex.slave_variables(index)}

    pv, cv = refs(p), refs(c)
    motors = sorted((name for name in pv if name.startswith("u") and name[1:].isdigit()), key=lambda s: int(s[1:]))
    for name in POSE:
        assert ex.connect_real_variables(p, pv[name], c, cv[name]) == 0  # libcosim's status: 0 is success
    for name in motors:
        assert ex.connect_real_variables(c, cv[name], p, pv[name]) == 0
    for name, value in scenario.plant_parameters(True).items():
        assert ex.real_initial_value(p, pv[name], float(value))
    q_d = scenario.reference(np.arange(n + 1) * T_s)[0]
    reference = [cv[f"{name}_d"] for name in POSE]
    for j, vr in enumerate(reference):
        assert ex.real_initial_value(c, vr, float(q_d[j][0]))
    override, observer = CosimManipulator.create_override(), CosimObserver.create_last_value()
    assert ex.add_manipulator(override)
    assert ex.add_observer(observer)
    rows = []
    for k in range(n):
        assert override.slave_real_values(c, reference, [float(q_d[j][k]) for j in range(3)])
        assert ex.step(1)
        rows.append(observer.last_real_values(p, [pv[name] for name in POSE]))
    return np.array(rows)


@needs_libcosim
def test_libcosim_runs_plant_and_pofc_on_the_circle_as_our_master_with_one_sample_of_delay(default_fmus):
    """libcosim transfers values after every slave has stepped: the plant steps with the
    command the controller gave before it saw the step's pose. Our FMPy master with
    output_delay=1 is that schedule; the two agree to 1e-9 m over the whole circle, and
    without the delay they differ (the comparison can tell the two schedules apart)."""
    scenario = load_scenario("circle")
    T_s, n = 0.01, round(scenario.duration / 0.01)
    ours = closed_loop(default_fmus["omr_plant"], default_fmus["omr_pofc"], "pofc", scenario.reference,
                       scenario.duration, scenario.plant_parameters(True), master="fmpy", output_delay=1)
    assert abs(float(ours["t"][1]) - T_s) < 1e-15, "the POFC FMU samples at 10 ms"
    theirs = libcosim_closed_loop(default_fmus["omr_plant"], default_fmus["omr_pofc"], scenario, n, T_s)
    pose = np.stack([ours[name] for name in POSE], axis=1)[1:]
    assert np.max(np.abs(pose - theirs)) < 1e-9
    assert np.hypot(pose[-1, 0], pose[-1, 1]) > 0.5, "the robot went round the circle"
    undelayed = closed_loop(default_fmus["omr_plant"], default_fmus["omr_pofc"], "pofc", scenario.reference,
                            scenario.duration, scenario.plant_parameters(True), master="fmpy")
    assert np.max(np.abs(np.stack([undelayed[name] for name in POSE], axis=1)[1:] - theirs)) > 1e-6


def test_output_delay_is_refused_on_the_native_master_and_beyond_one_sample(default_fmus):
    from omr_codegen.errors import ConfigError

    scenario = load_scenario("circle")
    for kwargs, field in (({"master": "native", "output_delay": 1}, "output_delay"),
                          ({"master": "fmpy", "output_delay": 2}, "output_delay")):
        with pytest.raises(ConfigError, match=field):
            closed_loop(default_fmus["omr_plant"], default_fmus["omr_pofc"], "pofc", scenario.reference, 0.1,
                        **kwargs)


def test_output_delay_applies_the_previous_samples_command(default_fmus):
    """With output_delay=1 the command applied at sample k (recorded) is what the
    controller gives at t_k with sample k - 1's inputs: at sample 0 the undelayed
    command, after it different, and the plant follows what was applied."""
    scenario = load_scenario("circle")
    args = (default_fmus["omr_plant"], default_fmus["omr_pofc"], "pofc", scenario.reference, 0.5,
            scenario.plant_parameters(True))
    plain, delayed = closed_loop(*args, master="fmpy"), closed_loop(*args, master="fmpy", output_delay=1)
    assert delayed["u1"][0] == plain["u1"][0]
    assert delayed["x"][1] == plain["x"][1], "the first step is driven by the same command"
    assert np.max(np.abs(delayed["u1"][1:] - plain["u1"][1:])) > 1e-6


def fmutool_check(fmu: Path) -> subprocess.CompletedProcess:
    return subprocess.run([FMUTOOL, "-input", str(fmu), "-check"], capture_output=True, text=True)


@needs_fmutool
@pytest.mark.parametrize("role", ["omr_plant", "omr_pofc", "omr_rac"])
def test_fmutool_check_passes_every_fmu(default_fmus, role):
    proc = fmutool_check(default_fmus[role])
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "This FMU seems to be compliant with FMI-2.0" in out, out
    assert "No semantic error" in out, out
    assert "ERROR" not in out and "WARNING" not in out, out


@needs_fmutool
def test_fmutool_check_fails_an_fmu_with_a_broken_model_description(default_fmus, tmp_path):
    """The negative case: the POFC FMU with one output's ``initial`` made invalid."""
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(default_fmus["omr_pofc"]) as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                assert 'initial="calculated"' in text
                data = text.replace('initial="calculated"', 'initial="bogus"', 1).encode()
            dst.writestr(item, data)
    proc = fmutool_check(broken)
    assert proc.returncode != 0
    assert "initial='bogus'" in proc.stdout + proc.stderr
