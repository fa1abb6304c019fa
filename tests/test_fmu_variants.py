"""FMI 3.0 Co-Simulation FMUs of all three and a Model Exchange plant in both FMI
versions (``omr-codegen fmu --fmi 2|3 --kind cs|me``), from the same specs and kernels:
FMPy and fmutool validate them, FMPy simulates them, the FMI 3.0 closed loop is the FMI
2.0 one bit for bit, and the Model Exchange plant under CVode follows the RK4 plant."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from omr_codegen.cosim import closed_loop
from omr_codegen.errors import ConfigError
from omr_codegen.fmu import fmu_specs, load_fmus, model_identifier
from omr_codegen.pipeline import build_fmus_for
from omr_codegen.scenarios import load_scenario
from omr_codegen.spec import load_controller, load_robot

from test_interop import fmutool_check, needs_fmutool

POSE = ["x", "y", "theta"]


@pytest.fixture(scope="module")
def variants(tmp_path_factory):
    """``{(fmi, kind, role): path}``: the FMI 3.0 Co-Simulation FMUs and both Model
    Exchange plants of the paper robot, each build in its own directory."""
    robot, controller = load_robot(), load_controller()
    out = {}
    for fmi, kind in (("3", "cs"), ("2", "me"), ("3", "me")):
        built = build_fmus_for(robot, controller, tmp_path_factory.mktemp(f"fmi{fmi}{kind}"), fmi=fmi, interface=kind)
        out.update({(fmi, kind, role): path for role, path in built.fmus.items()})
    return out


ALL = [("3", "cs", "omr_plant"), ("3", "cs", "omr_pofc"), ("3", "cs", "omr_rac"), ("2", "me", "omr_plant"),
       ("3", "me", "omr_plant")]


@pytest.mark.parametrize("variant", ALL, ids=lambda v: "-".join(v))
def test_fmpy_validates_every_variant(variants, variant):
    path = variants[variant]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    assert md.fmiVersion == f"{variant[0]}.0"
    assert (md.modelExchange is not None, md.coSimulation is not None) == (variant[1] == "me", variant[1] == "cs")


@needs_fmutool
@pytest.mark.parametrize("variant", ALL, ids=lambda v: "-".join(v))
def test_fmutool_check_passes_every_variant(variants, variant):
    proc = fmutool_check(variants[variant])
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert f"compliant with FMI-{variant[0]}.0" in out, out
    assert "ERROR" not in out and "WARNING" not in out, out


def test_identifiers_name_the_variant_and_leave_the_default_alone():
    robot, controller = load_robot(), load_controller()
    default = [s.identifier for s in fmu_specs(robot, controller)]
    assert default == [model_identifier("plant", robot), model_identifier("pofc", robot, controller),
                       model_identifier("rac", robot, controller)]
    fmi3 = [s.identifier for s in fmu_specs(robot, controller, fmi="3")]
    me = [s.identifier for s in fmu_specs(robot, controller, fmi="2", interface="me")] + \
         [s.identifier for s in fmu_specs(robot, controller, fmi="3", interface="me")]
    assert [i.split("_")[-2] for i in fmi3] == ["fmi3"] * 3 and [i.split("_")[-2] for i in me] == ["fmi2me", "fmi3me"]
    assert len(set(default + fmi3 + me)) == 8
    with pytest.raises(ConfigError, match="--fmi"):
        fmu_specs(robot, controller, fmi="4")
    with pytest.raises(ConfigError, match="--kind"):
        fmu_specs(robot, controller, interface="se")


def fmi3_closed_loop(plant: Path, controller: Path, reference, n: int, T_s: float, params) -> np.ndarray:
    """Plant + POFC as FMI 3.0 Co-Simulation FMUs through FMPy's FMI 3.0 API, on the
    schedule of :func:`omr_codegen.cosim.closed_loop` (pose -> controller, its command
    for sample k -> plant over [t_k, t_k + T_s], then both step). Returns the pose at
    every sample, (n + 1) x 3."""
    import shutil
    import tempfile

    from fmpy import extract

    slaves = []
    try:
        for path in (plant, controller):
            where = extract(str(path), tempfile.mkdtemp(prefix="omr-test-fmi3-"))
            md = read_model_description(where)
            fmu = FMU3Slave(guid=md.guid, unzipDirectory=where, modelIdentifier=md.coSimulation.modelIdentifier,
                            instanceName=md.coSimulation.modelIdentifier)
            fmu.instantiate()
            slaves.append((fmu, {v.name: v.valueReference for v in md.modelVariables}, where))
        (p, pv, _), (c, cv, _) = slaves
        p.enterInitializationMode(startTime=0.0)
        p.setFloat64([pv[k] for k in params], [float(v) for v in params.values()])
        p.exitInitializationMode()
        c.enterInitializationMode(startTime=0.0)
        c.exitInitializationMode()
        q_d = reference(np.arange(n + 1) * T_s)[0]
        motors = [f"u{i}" for i in range(1, 4)]
        poses = []
        for k in range(n + 1):
            q = p.getFloat64([pv[s] for s in POSE])
            poses.append(q)
            c.setFloat64([cv[s] for s in POSE + [f"{s}_d" for s in POSE]], list(q) + [float(a[k]) for a in q_d])
            u = c.getFloat64([cv[s] for s in motors])
            if k == n:
                break
            p.setFloat64([pv[s] for s in motors], u)
            p.doStep(currentCommunicationPoint=k * T_s, communicationStepSize=T_s)
            c.doStep(currentCommunicationPoint=k * T_s, communicationStepSize=T_s)
        return np.array(poses)
    finally:
        for fmu, _, where in slaves:
            fmu.terminate()
            fmu.freeInstance()
            shutil.rmtree(where, ignore_errors=True)


def test_fmi3_closed_loop_on_the_circle_is_the_fmi2_one_bit_for_bit(variants, default_fmus):
    """The same kernels and model files behind the FMI 3.0 glue: the controllers sample
    inside fmi3DoStep as inside fmi2DoStep, so the two closed loops are identical."""
    scenario = load_scenario("circle")
    T_s, duration = 0.01, 10.0
    n = round(duration / T_s)
    params = scenario.plant_parameters(True)
    ours = closed_loop(default_fmus["omr_plant"], default_fmus["omr_pofc"], "pofc", scenario.reference, duration,
                       params, master="fmpy")
    fmi3 = fmi3_closed_loop(variants["3", "cs", "omr_plant"], variants["3", "cs", "omr_pofc"], scenario.reference, n,
                            T_s, params)
    fmi2 = np.stack([ours[s] for s in POSE], axis=1)
    assert np.array_equal(fmi3, fmi2)
    assert np.max(np.abs(fmi2[-1] - fmi2[0])) > 0.1, "the robot moved"


def test_fmpy_simulates_the_fmi3_controllers_alone(variants, default_fmus):
    """FMPy's own FMI 3.0 Co-Simulation loop: a held reference step, POFC and RAC give
    the FMI 2.0 FMUs' commands at every output point."""
    for role in ("omr_pofc", "omr_rac"):
        args = dict(stop_time=0.5, output_interval=0.01, start_values={"x_d": 0.1, "theta_d": 0.05},
                    output=["u1", "u2", "u3"])
        three, two = simulate_fmu(str(variants["3", "cs", role]), **args), simulate_fmu(str(default_fmus[role]), **args)
        assert len(three) == len(two) == 51
        for name in ("u1", "u2", "u3"):
            assert np.array_equal(three[name], two[name])
        assert np.max(np.abs(three["u1"])) > 0.1


def _piecewise_constant(u: np.ndarray, T_s: float) -> np.ndarray:
    """The voltages ``u`` (n x 3), each held over [k T_s, (k + 1) T_s), as FMPy's input
    signal: every inner sample time twice, the value before and after (input events)."""
    n = len(u)
    signal = np.zeros(2 * n, dtype=[("time", "f8")] + [(f"u{j + 1}", "f8") for j in range(u.shape[1])])
    signal["time"] = np.repeat(np.arange(n + 1) * T_s, 2)[1:-1]
    for j in range(u.shape[1]):
        signal[f"u{j + 1}"] = np.repeat(u[:, j], 2)
    return signal


@pytest.mark.parametrize("fmi", ["2", "3"])
def test_model_exchange_plant_under_cvode_replays_the_closed_loop_within_1e_6_m(variants, default_fmus, fmi):
    """The voltages of a CS closed-loop circle run (a payload added at t = 10.005 s,
    between two samples), replayed as piecewise-constant inputs into the Model Exchange
    plant with the payload time as its time event, under CVode at rtol 1e-10: the pose
    stays within 1e-6 m (and rad) of the RK4 plant's at every sample. Without the payload
    it does not: the event is what keeps them together."""
    scenario = load_scenario("circle")
    T_s, duration = 0.01, 20.0
    n = round(duration / T_s)
    params = dict(scenario.plant_parameters(True), payload_mass=5.0, payload_inertia=0.05, payload_time=10.005)
    run = closed_loop(default_fmus["omr_plant"], default_fmus["omr_pofc"], "pofc", scenario.reference, duration,
                      params, master="fmpy")
    signal = _piecewise_constant(np.stack([run[f"u{j}"] for j in (1, 2, 3)], axis=1)[:n], T_s)
    cs = np.stack([run[s] for s in POSE], axis=1)

    def replay(start_values):
        result = simulate_fmu(str(variants[fmi, "me", "omr_plant"]), stop_time=duration, solver="CVode",
                              relative_tolerance=1e-10, output_interval=T_s, input=signal, start_values=start_values,
                              output=POSE)
        k = np.round(result["time"] / T_s)
        at_sample = np.abs(result["time"] - k * T_s) < 1e-9  # the payload event adds a row at 10.005
        return k[at_sample].astype(int), np.stack([result[s] for s in POSE], axis=1)[at_sample]

    k, me = replay(params)
    assert set(k) == set(range(n + 1))
    assert np.max(np.abs(me - cs[k])) < 1e-6
    k, no_payload = replay(dict(params, payload_mass=0.0, payload_inertia=0.0))
    assert np.max(np.abs(no_payload - cs[k])) > 1e-5


def test_model_exchange_plant_refuses_co_simulation(variants):
    """The FMI 2.0 Model Exchange plant instantiates as Model Exchange, not as Co-Simulation."""
    import shutil

    from fmpy import extract
    from fmpy.fmi2 import FMU2Model, FMU2Slave

    path = variants["2", "me", "omr_plant"]
    md = read_model_description(str(path))
    where = extract(str(path))
    try:
        model = FMU2Model(guid=md.guid, unzipDirectory=where, modelIdentifier=md.modelExchange.modelIdentifier)
        model.instantiate()
        model.freeInstance()
        slave = FMU2Slave(guid=md.guid, unzipDirectory=where, modelIdentifier=md.modelExchange.modelIdentifier)
        with pytest.raises(Exception, match="Failed to instantiate"):
            slave.instantiate()
    finally:
        shutil.rmtree(where, ignore_errors=True)


def test_masters_refuse_a_directory_of_fmi3_fmus(variants):
    directory = variants["3", "cs", "omr_plant"].parent
    with pytest.raises(ConfigError, match="FMI 2.0 Co-Simulation"):
        load_fmus(directory, load_robot(), load_controller())


@pytest.mark.parametrize("argv, field", [(["--fmi", "4"], "--fmi"), (["--kind", "se"], "--kind")])
def test_cli_refuses_an_unknown_fmi_version_or_kind_in_one_line(tmp_path, argv, field):
    proc = subprocess.run([sys.executable, "-m", "omr_codegen", "fmu", "--out", str(tmp_path / "x"), *argv],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and field in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "x").exists()


def _fmi3_instance(path: Path, kind: str):
    """An FMI 3.0 instance of ``path`` through FMPy (``kind`` "cs" or "me"), its value
    references by name and its extracted directory."""
    from fmpy import extract
    from fmpy.fmi3 import FMU3Model

    md = read_model_description(str(path))
    where = extract(str(path))
    identifier = (md.coSimulation or md.modelExchange).modelIdentifier
    cls = FMU3Slave if kind == "cs" else FMU3Model
    return cls(guid=md.guid, unzipDirectory=where, modelIdentifier=identifier), \
        {v.name: v.valueReference for v in md.modelVariables}, where


def test_fmi3_plant_state_get_set_round_trips(variants):
    """fmi3GetFMUState / fmi3SetFMUState: stepping on from a restored state repeats the
    same trajectory bit for bit; a state taken by another instance is refused."""
    import shutil

    fmu, vr, where = _fmi3_instance(variants["3", "cs", "omr_plant"], "cs")
    other, _, where2 = _fmi3_instance(variants["3", "cs", "omr_plant"], "cs")
    try:
        fmu.instantiate()
        other.instantiate()
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        fmu.setFloat64([vr["u1"], vr["u2"], vr["u3"]], [6.0, -3.0, 1.5])

        def steps(k0):
            for k in range(k0, k0 + 50):
                fmu.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
            return fmu.getFloat64([vr[s] for s in POSE + ["vx", "vy", "omega"]])

        steps(0)
        state = fmu.getFMUState()
        first = steps(50)
        fmu.setFMUState(state)
        assert steps(50) == first
        assert abs(first[0]) > 1e-3
        with pytest.raises(Exception):
            other.setFMUState(state)
        fmu.freeFMUState(state)
    finally:
        for instance, directory in ((fmu, where), (other, where2)):
            instance.freeInstance()
            shutil.rmtree(directory, ignore_errors=True)


def test_fmi3_model_exchange_plant_refuses_co_simulation_and_the_cs_plant_model_exchange(variants):
    import shutil

    for path, good, bad in ((variants["3", "me", "omr_plant"], "me", "cs"),
                            (variants["3", "cs", "omr_plant"], "cs", "me")):
        fmu, _, where = _fmi3_instance(path, good)
        wrong, _, where2 = _fmi3_instance(path, bad)
        try:
            fmu.instantiate()
            fmu.freeInstance()
            with pytest.raises(Exception, match="Failed to instantiate"):
                wrong.instantiate()
        finally:
            shutil.rmtree(where, ignore_errors=True)
            shutil.rmtree(where2, ignore_errors=True)
