"""The FMI runtime under any FMI 2.0 master (tracker issue 9).

A master may accumulate time (``t += h``, the standard's next communication point
``tc + h``), start at a large time, use communication steps that are not multiples of
the controllers' sample time, read outputs in Initialization Mode, rely on the declared
output dependencies, ask for absurd steps, and link several FMUs into one binary.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import random
import subprocess
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from omr_codegen.cosim import Slave
from omr_codegen.fmu import CFLAGS, FMI_HEADERS, MAX_STEPS_PER_CALL, function_prefix

C_DIR = Path(__file__).parent / "c"
ERROR = 3


@pytest.fixture(scope="module")
def fmus(default_fmus):
    return default_fmus


def controller_inputs(slave: Slave) -> list[str]:
    return [v.name for v in slave.md.modelVariables if v.causality == "input"]


def input_signal(names: list[str], t: float) -> list[float]:
    """Smooth, small inputs (no saturation) that are a function of time only."""
    return [0.05 * math.sin(0.7 * t + i) + 0.01 * i for i, _ in enumerate(names)]


def run_controller(path: Path, start: float, h: float, n: int, accumulate: bool) -> np.ndarray:
    """Drive a controller FMU for n communication steps of h from ``start``; the inputs
    of step k are those at the nominal time k h. ``accumulate`` chooses the master's
    clock: ``t += h`` (drifts) or ``t = start + k h`` (one rounding per point). Returns
    u at every communication point."""
    with Slave(path) as s:
        names = controller_inputs(s)
        s.initialize(start_time=start)
        fmu, comp = s.fmu, s.fmu.component
        vr_in = s.vrs(names)
        vr_u = s.vrs(["u1", "u2", "u3"])
        values = (ctypes.c_double * len(names))()
        u = (ctypes.c_double * 3)()
        out = np.zeros((n, 3))
        t = start
        for k in range(n):
            if not accumulate:
                t = start + k * h
            values[:] = input_signal(names, k * h)
            fmu.fmi2SetReal(comp, vr_in, len(names), values)
            fmu.fmi2GetReal(comp, vr_u, 3, u)
            out[k] = list(u)
            fmu.fmi2DoStep(comp, t, h, 1)
            if accumulate:
                t += h
    return out


@pytest.mark.parametrize("name", ["omr_pofc", "omr_rac"])
@pytest.mark.parametrize("start, h, duration", [
    (0.0, 0.01, 120.0),     # t += 0.01 drifts past an absolute tolerance after ~90 s
    (1e5, 0.01, 5.0),       # at 1e5 s one rounding of t is 1.5e-11 s
    (0.0, 0.003, 30.0),     # communication steps that are not multiples of T_s
    (1e5, 0.0137, 20.0),
])
def test_an_accumulating_master_gets_the_exact_masters_commands(fmus, name, start, h, duration):
    n = int(round(duration / h))
    exact = run_controller(fmus[name], start, h, n, accumulate=False)
    drifting = run_controller(fmus[name], start, h, n, accumulate=True)
    assert np.max(np.abs(exact)) > 0.05, "the commands must not be trivially zero"
    worst = int(np.argmax(np.max(np.abs(drifting - exact), axis=1)))
    assert np.max(np.abs(drifting - exact)) < 1e-9, (
        f"step {worst} (t = {start + worst * h:.6f} s): u = {drifting[worst]}, exact master {exact[worst]}")


@pytest.mark.parametrize("name", ["omr_pofc", "omr_rac"])
def test_commands_are_held_between_samples_and_change_at_each_sample(fmus, name):
    """h = 0.003 s against T_s = 0.01 s: u changes only at communication points that are
    the first at or after a sample instant, exactly as often as there are samples."""
    h, n = 0.003, 1000
    u = run_controller(fmus[name], 1e5, h, n, accumulate=True)
    changes = np.flatnonzero(np.any(np.diff(u, axis=0) != 0.0, axis=1)) + 1
    first_after_sample = [k for k in range(1, n) if math.floor(k * h / 0.01 + 1e-9) > math.floor((k - 1) * h / 0.01 + 1e-9)]
    assert list(changes) == first_after_sample


# --------------------------------------------------------------------------- #
# Outputs in Initialization Mode
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("name", ["omr_pofc", "omr_rac"])
@pytest.mark.parametrize("start", [0.0, 1e5])
def test_outputs_are_computed_in_initialization_mode(fmus, name, start):
    """u depends on the inputs as an initial unknown: after the inputs are set in
    Initialization Mode, u is the command of sample 0, the same after leaving it."""
    with Slave(fmus[name]) as s:
        names = controller_inputs(s)
        s.fmu.setupExperiment(startTime=start)
        s.fmu.enterInitializationMode()
        s.set(dict(zip(names, input_signal(names, 0.3))))
        in_init = s.get(["u1", "u2", "u3"])
        s.fmu.exitInitializationMode()
        after_exit = s.get(["u1", "u2", "u3"])
        s.fmu.doStep(start, 0.01)
        assert max(map(abs, in_init)) > 0.05, in_init
        assert in_init == after_exit


def test_plant_outputs_in_initialization_mode_are_the_initial_pose(fmus):
    with Slave(fmus["omr_plant"]) as s:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        s.set({"x0": 0.4, "theta0": -0.2, "u1": 3.0})
        assert s.get(["x", "y", "theta", "vx", "vy", "omega"]) == [0.4, 0.0, -0.2, 0.0, 0.0, 0.0]


# --------------------------------------------------------------------------- #
# Declared dependencies
# --------------------------------------------------------------------------- #


def _observed(s: Slave, knowns: list[str], outputs: list[str]) -> dict[str, set[str]]:
    """Which outputs change, right now (no step in between), when each known changes."""
    found: dict[str, set[str]] = {o: set() for o in outputs}
    base = s.get(outputs)
    for name in knowns:
        (value,) = s.get([name])
        s.set({name: value + 1e-6})
        moved = s.get(outputs)
        s.set({name: value})
        assert s.get(outputs) == base, f"restoring {name} must restore the outputs"
        for o, a, b in zip(outputs, base, moved):
            if a != b:
                found[o].add(name)
    return found


def _declared(unknowns) -> dict[str, set[str]]:
    return {u.variable.name: {d.name for d in u.dependencies} for u in unknowns}


@pytest.mark.parametrize("name", ["omr_plant", "omr_pofc", "omr_rac"])
def test_declared_output_dependencies_are_the_real_ones(fmus, name):
    """Through the FMU: an output declared independent of an input does not change when
    that input changes within a step, and every declared dependency is real (at a
    sample instant, at a generic, unsaturated point). Checked after several steps,
    at a sample instant and between samples."""
    rng = random.Random(3)
    with Slave(fmus[name]) as s:
        declared = _declared(s.md.outputs)
        assert all(u.dependencies is not None for u in s.md.outputs), "declare every output's dependencies"
        inputs = controller_inputs(s)
        outputs = list(declared)
        s.initialize()
        t = 0.0
        for k in range(20):
            s.set({n: rng.uniform(-0.05, 0.05) for n in inputs})
            s.fmu.doStep(t, 0.01)
            t += 0.01
        at_sample = _observed(s, inputs, outputs)
        for o in outputs:
            assert at_sample[o] == declared[o], f"{o}: depends on {sorted(at_sample[o])}, declared {sorted(declared[o])}"
        if name != "omr_plant":
            s.fmu.doStep(t, 0.004)  # between samples: the held command depends on nothing
            between = _observed(s, inputs, outputs)
            assert all(between[o] <= declared[o] for o in outputs)


@pytest.mark.parametrize("name", ["omr_plant", "omr_pofc", "omr_rac"])
def test_declared_initial_dependencies_are_the_real_ones(fmus, name):
    """The same for the initial unknowns in Initialization Mode, where the knowns are
    the inputs and the parameters."""
    with Slave(fmus[name]) as s:
        declared = _declared(s.md.initialUnknowns)
        assert all(u.dependencies is not None for u in s.md.initialUnknowns)
        knowns = [v.name for v in s.md.modelVariables if v.causality in ("input", "parameter")]
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        s.set({n: 1e-3 * (i + 1) * (-1) ** i for i, n in enumerate(controller_inputs(s))})
        found = _observed(s, knowns, list(declared))
        for o in declared:
            assert found[o] == declared[o], f"{o}: depends on {sorted(found[o])}, declared {sorted(declared[o])}"


# --------------------------------------------------------------------------- #
# Absurd steps
# --------------------------------------------------------------------------- #


def _refused(s: Slave, t: float, h: float, words: str) -> None:
    before = len(s.messages)
    t0 = time.perf_counter()
    with pytest.raises(FMICallException):
        s.fmu.doStep(t, h)
    assert time.perf_counter() - t0 < 2.0, "a refused step must not run first"
    assert any(st >= ERROR and words in text for st, text in s.messages[before:]), s.messages[before:]


@pytest.mark.parametrize("h", [1e19, 1e300, float("nan"), -0.01, 0.0, float("inf")])
@pytest.mark.parametrize("name", ["omr_plant", "omr_pofc", "omr_rac"])
def test_an_absurd_step_is_refused_with_a_log_line_and_leaves_the_instance_usable(fmus, name, h):
    with Slave(fmus[name]) as s:
        s.initialize()
        s.fmu.doStep(0.0, 0.01)
        state = s.get([v.name for v in s.md.modelVariables])
        _refused(s, 0.01, h, "communicationStepSize")
        assert s.get([v.name for v in s.md.modelVariables]) == state
        s.fmu.doStep(0.01, 0.01)  # the refused call had no effect
        assert all(math.isfinite(v) for v in s.get([v.name for v in s.md.modelVariables]))


def test_a_tiny_h_max_is_refused_beyond_the_substep_cap(fmus):
    """h_max = 1e-12 s is a valid parameter, but 0.01 s would need 1e10 RK4 substeps:
    refused, with the cap in the message; a step within the cap integrates."""
    with Slave(fmus["omr_plant"]) as s:
        s.initialize({"h_max": 1e-12})
        _refused(s, 0.0, 0.01, f"{MAX_STEPS_PER_CALL}")
        s.set({"u1": 5.0})
        s.fmu.doStep(0.0, 1e-12 * MAX_STEPS_PER_CALL / 2)
        assert s.get(["vx"])[0] != 0.0


def test_a_step_near_the_cap_integrates_like_many_small_steps(fmus):
    """Half the cap in one doStep (h_max = 1e-7 s, 0.05 s) ends where ten steps of
    0.005 s end."""
    h_max = 1e-7
    h = h_max * MAX_STEPS_PER_CALL / 2
    finals = []
    for n in (1, 10):
        with Slave(fmus["omr_plant"]) as s:
            s.initialize({"h_max": h_max})
            s.set({"u1": 5.0, "u2": -2.0, "u3": 1.0})
            for k in range(n):
                s.fmu.doStep(k * h / n, h / n)
            finals.append(np.array(s.get(["x", "y", "theta", "vx", "vy", "omega"])))
    assert np.all(np.isfinite(finals[0])) and np.max(np.abs(finals[0][3:])) > 1e-3
    assert np.allclose(finals[0], finals[1], rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- #
# Linking
# --------------------------------------------------------------------------- #


def identifier(fmu: Path) -> str:
    """An FMU's modelIdentifier: its file is named after it."""
    return Path(fmu).stem


def _extract(fmu: Path, into: Path) -> Path:
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(into)
    return into


def _defined_globals(path: Path, dynamic: bool = False) -> list[str]:
    args = ["nm", "--defined-only", "-g"] + (["-D"] if dynamic else []) + [str(path)]
    out = subprocess.run(args, capture_output=True, text=True, check=True).stdout
    return [line.split()[-1] for line in out.splitlines() if line.strip() and not line.endswith(":")]


@pytest.mark.parametrize("name", ["omr_plant", "omr_pofc", "omr_rac"])
def test_the_shared_object_exports_fmi2_functions_only(fmus, name, tmp_path):
    root = _extract(fmus[name], tmp_path)
    exported = _defined_globals(root / "binaries" / "linux64" / f"{identifier(fmus[name])}.so", dynamic=True)
    assert exported and all(s.startswith("fmi2") for s in exported), [s for s in exported if not s.startswith("fmi2")]


@pytest.fixture(params=["fmpy", "standard"])
def fmi_headers(request, tmp_path_factory) -> Path:
    """FMPy's copy of the FMI 2.0 headers ignores FMI2_FUNCTION_PREFIX (it defines
    fmi2FullName(name) as name); the standard's applies it. The sources must link
    with either."""
    if request.param == "fmpy":
        return FMI_HEADERS
    d = tmp_path_factory.mktemp("fmi2-standard")
    for header in ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"):
        text = (FMI_HEADERS / header).read_text()
        if header == "fmi2Functions.h":
            assert "#define fmi2FullName(name) name" in text
            text = text.replace("#define fmi2FullName(name) name", (
                "#if defined(FMI2_FUNCTION_PREFIX)\n#define fmi2Paste(a,b) a ## b\n"
                "#define fmi2PasteB(a,b) fmi2Paste(a,b)\n"
                "#define fmi2FullName(name) fmi2PasteB(FMI2_FUNCTION_PREFIX, name)\n"
                "#else\n#define fmi2FullName(name) name\n#endif"))
            text = text.replace("#if !defined(FMI2_Export)", "#if !defined(FMI2_Export) && !defined(FMI2_FUNCTION_PREFIX)")
        (d / header).write_text(text)
    return d


def _compile_objects(root: Path, identifier: str, headers: Path, work: Path) -> list[Path]:
    import xml.etree.ElementTree as ET

    sources = [f.get("name") for f in ET.parse(root / "sources" / "buildDescription.xml").iter("SourceFile")]
    objects = []
    for name in sources:
        obj = work / f"{identifier}_{Path(name).stem}.o"
        subprocess.run(["gcc", *CFLAGS, "-c",
                        f"-DFMI2_FUNCTION_PREFIX={function_prefix(identifier)}", f"-I{root / 'sources'}",
                        f"-I{headers}", "-o", str(obj), str(root / "sources" / name)],
                       check=True, capture_output=True, text=True)
        objects.append(obj)
    return objects


def test_the_three_fmus_link_into_one_binary_and_run(fmus, fmi_headers, tmp_path):
    """Static linking, as FMI 2.0 intends it: each FMU's sources compiled with
    FMI2_FUNCTION_PREFIX = "<modelIdentifier>_" define only symbols with that prefix
    and link together (all three) with a C main that runs the plant and POFC in a
    closed loop through the prefixed functions; its result equals the same loop
    through FMPy and the shared objects."""
    objects = []
    for name in ("omr_plant", "omr_pofc", "omr_rac"):
        ident = identifier(fmus[name])
        root = _extract(fmus[name], tmp_path / name)
        objs = _compile_objects(root, ident, fmi_headers, tmp_path)
        for obj in objs:
            foreign = [s for s in _defined_globals(obj) if not s.startswith(function_prefix(ident))]
            assert not foreign, f"{obj.name} defines symbols without the prefix {function_prefix(ident)}: {foreign}"
        objects += objs
    exe = tmp_path / "two_fmus"
    guids = {n: Slave(fmus[n]) for n in ("omr_plant", "omr_pofc")}
    try:
        defines = [f"-DPLANT_GUID=\"{guids['omr_plant'].md.guid}\"", f"-DPOFC_GUID=\"{guids['omr_pofc'].md.guid}\""]
        vr = {**{f"PLANT_{k}": guids["omr_plant"].vr[k] for k in ("x", "y", "theta", "u1", "u2", "u3")},
              **{f"POFC_{k}": guids["omr_pofc"].vr[k] for k in ("x", "y", "theta", "x_d", "y_d", "theta_d",
                                                                  "u1", "u2", "u3")}}
    finally:
        for s in guids.values():
            s.close()
    defines += [f"-DVR_{k}={v}" for k, v in vr.items()]
    defines += [f"-DPLANT_PREFIX={function_prefix(identifier(fmus['omr_plant']))}",
                f"-DPOFC_PREFIX={function_prefix(identifier(fmus['omr_pofc']))}"]
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", f"-I{fmi_headers}", *defines, "-o", str(exe),
                    str(C_DIR / "two_fmus.c"), *map(str, objects), "-lm"], check=True, capture_output=True,
                   text=True)
    proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    linked = np.array([float(v) for v in proc.stdout.split()])
    assert linked.shape == (3,) and 0.3 < linked[0] < 0.7, linked  # on its way to x = 0.5 m

    with Slave(fmus["omr_plant"]) as plant, Slave(fmus["omr_pofc"]) as ctrl:
        plant.initialize()
        ctrl.initialize()
        for k in range(200):
            t = k * 0.01
            pose = plant.get(["x", "y", "theta"])
            ctrl.set(dict(zip(["x", "y", "theta", "x_d", "y_d", "theta_d"], [*pose, 0.5, 0.0, 0.0])))
            plant.set(dict(zip(["u1", "u2", "u3"], ctrl.get(["u1", "u2", "u3"]))))
            plant.fmu.doStep(t, 0.01)
            ctrl.fmu.doStep(t, 0.01)
        assert np.max(np.abs(np.array(plant.get(["x", "y", "theta"])) - linked)) < 1e-9


# --------------------------------------------------------------------------- #
# Start and stop times (issue 19, fixes 1 and 3)
# --------------------------------------------------------------------------- #

T_S = 0.01  # the paper controller's sample time
POFC_IN = ["x", "y", "theta", "x_d", "y_d", "theta_d"]


@pytest.mark.parametrize("name", ["omr_pofc", "omr_rac"])
@pytest.mark.parametrize("h", [T_S, 0.003, 0.0137])
def test_a_start_at_1e9_samples_exactly_as_a_start_at_0(fmus, name, h):
    """A master at t = t0 + k h from t0 = 1e9 s gets the commands of the same run from 0,
    bit for bit: samples are counted from the start time (sample k at the offset k T_s)
    and times compared within 4 ulps of t (4.8e-7 s at 1e9) or 1e-6 T_s. The old
    tolerance, 1e-9 |t|, was 1 s at 1e9: every communication point was a sample."""
    n = int(round(5.0 / h))
    late = run_controller(fmus[name], 1e9, h, n, accumulate=False)
    early = run_controller(fmus[name], 0.0, h, n, accumulate=False)
    assert np.max(np.abs(early)) > 0.05 and np.any(np.diff(early[:50], axis=0) != 0.0)
    worst = int(np.argmax(np.max(np.abs(late - early), axis=1)))
    assert np.array_equal(late, early), f"step {worst}: u = {late[worst]} at 1e9, {early[worst]} at 0"


def test_a_closed_loop_started_at_1e9_is_the_one_started_at_0(fmus):
    """Plant + POFC with the robot 5 cm off the reference (issue 19 measured the command
    3.9 V off from t0 = 1e7 s): from t0 = 1e9 s the poses and commands of 3 s equal those
    from 0 bit for bit."""
    runs = []
    for t0 in (0.0, 1e9):
        with Slave(fmus["omr_plant"]) as plant, Slave(fmus["omr_pofc"]) as ctrl:
            plant.initialize({"x0": 0.05}, start_time=t0)
            ctrl.initialize(start_time=t0)
            rows = []
            for k in range(300):
                t = t0 + k * T_S
                pose = plant.get(["x", "y", "theta"])
                ctrl.set(dict(zip(POFC_IN, [*pose, 0.0, 0.0, 0.0])))
                u = ctrl.get(["u1", "u2", "u3"])
                plant.set(dict(zip(["u1", "u2", "u3"], u)))
                plant.fmu.doStep(t, T_S)
                ctrl.fmu.doStep(t, T_S)
                rows.append(pose + u)
            runs.append(np.array(rows))
    assert np.max(np.abs(runs[0][:, 3:])) > 1.0 and np.max(np.abs(runs[0][:, 0] - 0.05)) > 0.01
    assert np.array_equal(runs[0], runs[1])


def time_limit(T_s: float) -> float:
    """The first magnitude where 4 ulps of a double exceed 1e-4 T_s (a power of two)."""
    return 2.0 ** (math.floor(math.log2(1e-4 * T_s / 4)) + 53)


@pytest.mark.parametrize("name", ["omr_pofc", "omr_rac"])
def test_start_and_stop_times_a_double_cannot_resolve_are_refused(fmus, name):
    """At T_s = 10 ms a double resolves time to 1e-4 T_s (4 ulps) below 2^31 s: a start or
    stop time there is accepted, one at 2^31 refused at fmi2SetupExperiment, and without a
    stop time a step that would end there is refused."""
    limit = time_limit(T_S)
    assert limit == 2.0**31 and 4 * math.ulp(math.nextafter(limit, 0)) <= 1e-4 * T_S < 4 * math.ulp(limit)
    with Slave(fmus[name]) as s:
        for start, stop, field in ((limit, None, "startTime"), (-limit, None, "startTime"), (0.0, limit, "stopTime")):
            with pytest.raises(FMICallException):
                s.fmu.setupExperiment(startTime=start, stopTime=stop)
            assert s.messages[-1][0] >= ERROR and f"{field} = " in s.messages[-1][1], s.messages[-1]
        start = limit - 0.015
        s.fmu.setupExperiment(startTime=start)
        s.fmu.enterInitializationMode()
        s.fmu.exitInitializationMode()
        s.fmu.doStep(start, 0.01)
        _refused(s, start + 0.01, 0.01, "ends beyond")
    with Slave(fmus[name]) as s:
        s.fmu.setupExperiment(startTime=0.0, stopTime=math.nextafter(limit, 0))


def test_the_plant_has_no_sample_grid_and_takes_any_start_time(fmus):
    with Slave(fmus["omr_plant"]) as s:
        s.initialize({"x0": 0.1}, start_time=1e12)
        s.set({"u1": 5.0})
        s.fmu.doStep(1e12, 0.01)
        assert s.get(["x"])[0] != 0.1


@pytest.mark.parametrize("name", ["omr_plant", "omr_pofc", "omr_rac"])
def test_a_step_past_a_defined_stop_time_is_refused_and_has_no_effect(fmus, name):
    """FMI 2.0: stepping beyond a defined stopTime is fmi2Error (it was fmi2OK). An
    accumulating master ends an ulp past it (0.1 added three times): the same instant."""
    with Slave(fmus[name]) as s:
        s.fmu.setupExperiment(startTime=0.0, stopTime=0.3)
        s.fmu.enterInitializationMode()
        s.fmu.exitInitializationMode()
        t = 0.0
        for _ in range(3):
            s.fmu.doStep(t, 0.1)
            t += 0.1
        assert t > 0.3
        names = [v.name for v in s.md.modelVariables]
        state = s.get(names)
        _refused(s, t, 0.01, "stopTime")
        _refused(s, t, 1e-6, "stopTime")
        assert s.get(names) == state


# --------------------------------------------------------------------------- #
# The error state, input limits, terminate (issue 19, fixes 4 and 6)
# --------------------------------------------------------------------------- #


def test_values_can_be_read_in_the_error_state(fmus):
    """FMI 2.0 allows fmi2GetReal in the error state, for debugging: after a step fails
    (viscous friction too stiff for the fixed-step RK4, which diverges), the values of
    before the failed step are read with fmi2OK; stepping stays refused."""
    with Slave(fmus["omr_plant"]) as s:
        s.initialize({"b_0": 1e6})
        s.set({"u1": 5.0, "u2": -5.0})
        t, before = 0.0, None
        with pytest.raises(FMICallException):
            for _ in range(100):
                before = s.get(["x", "y", "theta", "vx", "vy", "omega"])
                s.fmu.doStep(t, 0.01)
                t += 0.01
        assert "non-finite" in s.last_error()
        assert s.get(["x", "y", "theta", "vx", "vy", "omega"]) == before
        with pytest.raises(FMICallException):
            s.fmu.doStep(t, 0.01)


@pytest.mark.parametrize("name", ["omr_pofc", "omr_rac"])
def test_an_input_beyond_the_controllers_limit_is_refused_when_set(fmus, name):
    """The generated C refuses inputs beyond +-OMR_INPUT_LIMIT (1e6); the FMU declares
    that range on every input and refuses a value beyond it at fmi2SetReal (it read
    u = 0 with fmi2OK, and the next step failed). The limit itself is a valid input."""
    with Slave(fmus[name]) as s:
        for v in s.md.modelVariables:
            if v.causality == "input":
                assert (float(v.min), float(v.max)) == (-1e6, 1e6), v.name
        s.initialize()
        s.set({"x": 0.1})
        before = s.get(["u1", "u2", "u3"])
        for value in (2e6, -1e6 * (1 + 1e-15)):
            with pytest.raises(FMICallException):
                s.set({"x": value})
            assert s.messages[-1][0] >= ERROR and "input x = " in s.messages[-1][1], s.messages[-1]
        assert "expected a finite value from -1e+06 to 1e+06" in s.messages[-1][1]
        assert s.get(["u1", "u2", "u3"]) == before
        s.set({"x": 1e6})
        s.fmu.doStep(0.0, 0.01)


@pytest.mark.parametrize("name", ["omr_plant", "omr_pofc", "omr_rac"])
def test_terminate_is_refused_in_initialization_mode(fmus, name):
    with Slave(fmus[name]) as s:
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        with pytest.raises(FMICallException):
            s.fmu.terminate()
        assert "fmi2Terminate: not allowed" in s.messages[-1][1]
        s.fmu.exitInitializationMode()
        s.fmu.terminate()


def test_log_messages_carry_the_whole_instance_name(fmus):
    """A 300-character instance name reaches the logger whole (it was cut at 127, so a
    master that routes messages by name, as Slave does, lost them)."""
    name = "robot-" + "x" * 300
    with Slave(fmus["omr_pofc"], name) as s:
        assert s.instance_name == name
        s.initialize()
        with pytest.raises(FMICallException):
            s.set({"x": float("nan")})
        assert any("input x = nan" in text for _, text in s.messages), s.messages


# --------------------------------------------------------------------------- #
# FMU states (issue 19, fix 5)
# --------------------------------------------------------------------------- #


def test_a_freed_or_foreign_fmu_state_is_refused_without_being_touched(fmus):
    """An instance accepts only the live states it took: a state freed already (a second
    free through a copy of the pointer) or one of another instance is fmi2Error with a
    log line, checked against the instance's own list before the pointer is used."""
    from fmpy.fmi2 import fmi2FMUstate

    with Slave(fmus["omr_plant"], "a") as a, Slave(fmus["omr_plant"], "b") as b:
        a.initialize()
        b.initialize()
        state = a.fmu.getFMUstate()
        stale = fmi2FMUstate(state.value)
        a.fmu.freeFMUstate(state)
        for call in (a.fmu.freeFMUstate, a.fmu.setFMUstate):
            with pytest.raises(FMICallException):
                call(stale)
            assert "not a live state of this instance" in a.messages[-1][1]
        theirs = b.fmu.getFMUstate()
        with pytest.raises(FMICallException):
            a.fmu.setFMUstate(theirs)
        with pytest.raises(FMICallException):
            a.fmu.freeFMUstate(theirs)
        b.fmu.setFMUstate(theirs)
        b.fmu.freeFMUstate(theirs)
        kept = a.fmu.getFMUstate()  # left live: fmi2FreeInstance frees it
        assert kept.value


# --------------------------------------------------------------------------- #
# Model identifiers (issue 19, fix 6)
# --------------------------------------------------------------------------- #


def test_identifiers_tell_robots_controllers_and_precisions_apart():
    """Every FMU's modelIdentifier is a C identifier naming its kind, a controller's
    precision (f64, f32) and a digest of what it is built from: two robots, two gain sets
    or two precisions never share one; the plant (double either way, no gains) is the same
    FMU for every controller file and precision of one robot."""
    import re

    from omr_codegen.fmu import fmu_specs
    from omr_codegen.spec import load_controller, load_robot

    robot, controller = load_robot(), load_controller()
    ids = {}
    for key, r, c, p in (("base", robot, controller, "double"), ("single", robot, controller, "single"),
                         ("robot", dataclasses.replace(robot, m=20.0), controller, "double"),
                         ("gains", robot, controller.with_pofc(K_d=(0.0, 0.0, 0.0)), "double")):
        ids[key] = {s.role: s.identifier for s in fmu_specs(r, c, p)}
    assert all(re.fullmatch(r"omr_(plant|pofc_f64|pofc_f32|rac_f64|rac_f32)_[0-9a-f]{8}", i)
               for d in ids.values() for i in d.values()), ids
    assert ids["base"]["omr_pofc"].startswith("omr_pofc_f64_") and ids["single"]["omr_pofc"].startswith("omr_pofc_f32_")
    assert ids["base"]["omr_plant"] == ids["single"]["omr_plant"] == ids["gains"]["omr_plant"]
    assert ids["robot"]["omr_plant"] != ids["base"]["omr_plant"]
    for role in ("omr_pofc", "omr_rac"):
        assert len({d[role] for d in ids.values()}) == 4, role


@pytest.fixture(scope="module")
def other_robot_fmus(tmp_path_factory):
    """The FMUs of a second robot (L_0 = 0.25 m, m = 20 kg)."""
    from omr_codegen.pipeline import build_fmus_for
    from omr_codegen.spec import load_controller, load_robot

    robot = dataclasses.replace(load_robot(), L_0=0.25, m=20.0)
    return build_fmus_for(robot, load_controller(), tmp_path_factory.mktemp("other-fmu")).fmus


def test_two_robots_plants_link_into_one_binary_and_run(fmus, other_robot_fmus, tmp_path):
    """Two robots' plants, each compiled from its sources with its own prefix, link into
    one program (they shared the identifier omr_plant: 50 duplicate symbols) and each
    runs with its own parameters."""
    a, b = fmus["omr_plant"], other_robot_fmus["omr_plant"]
    assert identifier(a) != identifier(b)
    objects = []
    for i, fmu in enumerate((a, b)):
        (tmp_path / f"objects{i}").mkdir()
        root = _extract(fmu, tmp_path / f"fmu{i}")
        objects += _compile_objects(root, identifier(fmu), FMI_HEADERS, tmp_path / f"objects{i}")
    with Slave(a) as sa, Slave(b) as sb:
        assert sa.vr == sb.vr
        vr, guids = sa.vr, (sa.md.guid, sb.md.guid)
    defines = [f"-DA_PREFIX={function_prefix(identifier(a))}", f"-DB_PREFIX={function_prefix(identifier(b))}",
               f"-DA_GUID=\"{guids[0]}\"", f"-DB_GUID=\"{guids[1]}\"",
               *(f"-DVR_{k}={vr[k]}" for k in ("m", "x", "u1", "u2", "u3"))]
    exe = tmp_path / "two_plants"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", f"-I{FMI_HEADERS}", *defines, "-o", str(exe),
                    str(C_DIR / "two_plants.c"), *map(str, objects), "-lm"], check=True, capture_output=True, text=True)
    proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (m_a, x_a), (m_b, x_b) = (map(float, line.split()) for line in proc.stdout.split("\n")[:2])
    from omr_codegen.spec import load_robot

    assert (m_a, m_b) == (load_robot().m, 20.0)
    assert x_a != x_b and x_a != 0.0


@pytest.mark.skipif(not __import__("shutil").which("valgrind"), reason="valgrind is not installed")
def test_fmu_state_misuse_is_refused_under_valgrind(fmus, tmp_path):
    """tests/c/fmu_states.c frees a state twice (through a copy of the pointer), sets and
    refills a freed one, uses another instance's, and frees an instance with a state
    still live. Each misuse returns fmi2Error with a log line; memcheck sees no invalid
    read, no double free and no leak (the old guard was a magic number inside the freed
    block, whose clearing gcc -O2 removes: a real double free)."""
    root = _extract(fmus["omr_plant"], tmp_path / "plant")
    with Slave(fmus["omr_plant"]) as s:
        guid = s.md.guid
    exe = tmp_path / "fmu_states"
    subprocess.run(["gcc", "-std=c99", "-O1", "-g", "-Wall", "-Wextra", "-Werror", f"-I{FMI_HEADERS}", "-o", str(exe),
                    str(C_DIR / "fmu_states.c"), "-ldl"], check=True, capture_output=True, text=True)
    so = root / "binaries" / "linux64" / f"{identifier(fmus['omr_plant'])}.so"
    proc = subprocess.run(["valgrind", "--leak-check=full", "--errors-for-leak-kinds=definite,indirect",
                           "--error-exitcode=3", str(exe), str(so), guid], capture_output=True, text=True, timeout=600)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert "misuses refused: 5, log lines: 5" in out
    assert "ERROR SUMMARY: 0 errors" in out
