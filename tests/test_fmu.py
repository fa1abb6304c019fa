"""The FMUs: FMPy validation, eq. 1 against SciPy, unmodeled effects, FMI behaviour."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from omr_codegen.certificate import certify_inputs
from omr_codegen.cosim import Slave, closed_loop
from omr_codegen.pipeline import build_fmus_for
from omr_codegen.fmu import build_fmus
from omr_codegen.scenarios import load_scenario
from omr_codegen.spec import load_controller, load_robot
from reference import eq1_rhs

DATA = Path(__file__).parent / "data"
OUT = ["x", "y", "theta", "vx", "vy", "omega"]


@pytest.fixture(scope="session")
def fmus(default_fmus):
    return default_fmus


def simulate_plant(path, duration, u, params=None, step=0.01, record=False):
    """Run the plant FMU with constant (or callable) voltages; returns the final outputs
    (or the record of every communication point)."""
    rows = []
    with Slave(path) as s:
        s.initialize(params or {})
        n = int(round(duration / step))
        for k in range(n):
            t = k * step
            s.set(dict(zip(["u1", "u2", "u3"], u(t) if callable(u) else u)))
            if record:
                rows.append([t, *s.get(OUT)])
            s.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=step)
        final = s.get(OUT)
        if record:
            rows.append([n * step, *final])
    return np.array(rows) if record else np.array(final)


@pytest.mark.parametrize("name", ["omr_plant", "omr_pofc", "omr_rac"])
def test_fmpy_validation_reports_no_problems(fmus, name):
    assert validate_fmu(str(fmus[name])) == []


def test_plant_matches_scipy_integration_of_eq1(fmus):
    """Constant voltages, nonzero initial heading: the FMU's RK4 (1 ms) against
    solve_ivp on eq. 1 as printed, to 1e-6 m over 3 s."""
    robot = load_robot().as_dict()
    u = [6.0, -3.0, 1.5]
    x0 = [0.3, -0.2, 0.7]
    sol = solve_ivp(eq1_rhs(robot, u), (0, 3.0), [*x0, 0, 0, 0], rtol=1e-12, atol=1e-13, method="DOP853")
    final = simulate_plant(fmus["omr_plant"], 3.0, u, {"x0": x0[0], "y0": x0[1], "theta0": x0[2]})
    assert np.max(np.abs(final[:3] - sol.y[:3, -1])) < 1e-6
    assert np.max(np.abs(final[3:] - sol.y[3:, -1])) < 1e-6
    assert np.linalg.norm(final[:2] - x0[:2]) > 0.1, "the robot must actually move"


def read_csv(path):
    return np.genfromtxt(path, delimiter=",", names=True)


def test_plant_matches_the_checked_in_reference_result(fmus):
    """Reference-FMUs style: the input and the reference output are checked in."""
    from fmpy.util import validate_result

    inputs = read_csv(DATA / "omr_plant_in.csv")
    ref = read_csv(DATA / "omr_plant_ref.csv")

    def u(t):
        return [float(np.interp(t, inputs["time"], inputs[n])) for n in ("u1", "u2", "u3")]

    rows = simulate_plant(fmus["omr_plant"], float(ref["time"][-1]), u, {"theta0": 0.5}, record=True)
    result = np.array([tuple(r) for r in rows], dtype=[(n, "f8") for n in ("time", *OUT)])
    assert validate_result(result, ref[["time", *OUT]], stop_time=float(ref["time"][-1])) == 0
    assert np.max(np.abs(rows[:, 1:4] - np.stack([ref[n] for n in OUT[:3]], axis=1))) < 1e-6


def test_the_plant_is_todays_plant_on_the_circle(fmus):
    """Accuracy unchanged by the cheaper substep (issue 18): over the circle's 30 s, with its
    Coulomb friction and rolling resistance and with both off, and a payload added
    mid-step, driven open loop (tests/data/make_plant_circle_reference.py), the plant
    FMU's pose and velocity agree with those of the plant of commit 355a38f to 1e-12 at
    every recorded row; the effects themselves move them by far more."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_plant_circle_reference",
                                                  DATA / "make_plant_circle_reference.py")
    make = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make)
    refs = {}
    for effects, name in make.FILES.items():
        ref = refs[effects] = np.loadtxt(DATA / name, delimiter=",", skiprows=1)
        rows = make.run(fmus["omr_plant"], effects)
        assert rows.shape == ref.shape == (61, 7)
        assert np.array_equal(rows[:, 0], ref[:, 0])
        assert np.max(np.abs(rows[:, 1:4] - ref[:, 1:4])) < 1e-12, effects  # x, y (m), theta (rad)
        assert np.max(np.abs(rows[:, 4:] - ref[:, 4:])) < 1e-12, effects  # vx, vy (m/s), omega (rad/s)
        assert np.ptp(ref[:, 1]) > 0.5 and np.ptp(ref[:, 3]) > 1.0  # it went round, and turned
    assert np.max(np.abs(refs[True][:, 1:] - refs[False][:, 1:])) > 1e-3


def speed(final):
    return math.hypot(final[3], final[4])


def test_coulomb_friction_slows_the_robot(fmus):
    u = [8.0, -8.0, 0.0]
    free = simulate_plant(fmus["omr_plant"], 2.0, u)
    rubbed = simulate_plant(fmus["omr_plant"], 2.0, u, {"tau_coulomb": 0.01})
    assert 0 < speed(rubbed) < speed(free)


def test_roller_friction_slows_the_robot_and_grows_with_load(fmus):
    u = [8.0, -8.0, 0.0]
    free = simulate_plant(fmus["omr_plant"], 2.0, u)
    rolling = simulate_plant(fmus["omr_plant"], 2.0, u, {"c_roll": 0.05})
    loaded = simulate_plant(fmus["omr_plant"], 2.0, u, {"c_roll": 0.05, "payload_mass": 70.0})
    assert speed(loaded) < speed(rolling) < speed(free)


def test_payload_makes_the_robot_more_sluggish_after_payload_time_only(fmus):
    """A voltage step at 2 s, the payload added at 1 s: identical before 1 s; after the
    step the loaded robot's speed rises more slowly (more inertia, same damping)."""

    def u(t):
        return [8.0, -8.0, 0.0] if t >= 2.0 else [1.0, -1.0, 0.5]

    base = simulate_plant(fmus["omr_plant"], 2.5, u, record=True)
    heavy = simulate_plant(fmus["omr_plant"], 2.5, u, {"payload_mass": 70.0, "payload_inertia": 3.0,
                                                       "payload_time": 1.0}, record=True)
    t = base[:, 0]
    assert np.array_equal(base[t <= 1.0], heavy[t <= 1.0])
    assert not np.array_equal(base[t > 1.0], heavy[t > 1.0])
    rising = (t > 2.0) & (t <= 2.03)
    assert np.all(np.hypot(heavy[rising, 4], heavy[rising, 5]) < np.hypot(base[rising, 4], base[rising, 5]))


def test_saturation_limits_the_speed(fmus):
    fast = simulate_plant(fmus["omr_plant"], 2.0, [60.0, -60.0, 0.0])
    capped = simulate_plant(fmus["omr_plant"], 2.0, [24.0, -24.0, 0.0])
    assert np.allclose(fast, capped)


def test_state_get_set_round_trips(fmus):
    with Slave(fmus["omr_plant"]) as s:
        s.initialize()
        s.set({"u1": 5.0, "u2": -2.0, "u3": 1.0})
        for k in range(50):
            s.fmu.doStep(k * 0.01, 0.01)
        state = s.fmu.getFMUstate()
        for k in range(50, 100):
            s.fmu.doStep(k * 0.01, 0.01)
        first = s.get(OUT)
        s.fmu.setFMUstate(state)
        for k in range(50, 100):
            s.fmu.doStep(k * 0.01, 0.01)
        assert s.get(OUT) == first
        s.fmu.freeFMUstate(state)


def test_reset_gives_a_fresh_run(fmus):
    with Slave(fmus["omr_plant"]) as s:
        runs = []
        for _ in range(2):
            s.initialize({"theta0": 0.3})
            s.set({"u1": 5.0, "u2": -2.0, "u3": 1.0})
            for k in range(30):
                s.fmu.doStep(k * 0.01, 0.01)
            runs.append(s.get(OUT))
            s.fmu.reset()
        assert runs[0] == runs[1]


def test_two_instances_are_independent(fmus):
    solo = simulate_plant(fmus["omr_plant"], 0.5, [5.0, -2.0, 1.0])
    with Slave(fmus["omr_plant"], "a") as a, Slave(fmus["omr_plant"], "b") as b:
        a.initialize()
        b.initialize({"m": 100.0})
        for k in range(50):
            a.set({"u1": 5.0, "u2": -2.0, "u3": 1.0})
            b.set({"u1": -9.0, "u2": 4.0, "u3": 0.0})
            a.fmu.doStep(k * 0.01, 0.01)
            b.fmu.doStep(k * 0.01, 0.01)
        assert np.array_equal(np.array(a.get(OUT)), solo)


@pytest.mark.parametrize("name, value", [("m", -35.0), ("r", 0.0), ("k_b", float("nan")), ("h_max", 0.01),
                                         ("c_roll", -0.1), ("u_max", float("inf"))])
def test_invalid_parameter_fails_exit_initialization_with_its_name(fmus, name, value):
    with Slave(fmus["omr_plant"]) as s:
        s.fmu.setupExperiment(startTime=0.0)
        s.set({name: value})
        s.fmu.enterInitializationMode()
        with pytest.raises(FMICallException):
            s.fmu.exitInitializationMode()
        assert any(status >= 3 and f"parameter {name} = " in text for status, text in s.messages), s.messages


def test_unknown_value_reference_and_non_finite_input_are_errors(fmus):
    with Slave(fmus["omr_plant"]) as s:
        s.initialize()
        with pytest.raises(FMICallException):
            s.fmu.setReal([9999], [1.0])
        with pytest.raises(FMICallException):
            s.fmu.getReal([9999])
        with pytest.raises(FMICallException):
            s.set({"u1": float("nan")})
        with pytest.raises(FMICallException):
            s.set({"m": 40.0})  # a fixed parameter after initialization
        with pytest.raises(FMICallException):
            s.fmu.doStep(0.0, -0.01)
        assert any("unknown value reference 9999" in text for _, text in s.messages)
        assert any("input u1 = nan" in text for _, text in s.messages)
        s.fmu.doStep(0.0, 0.01)  # still usable after refused calls


def test_controller_output_depends_directly_on_its_inputs(fmus):
    """After the inputs of sample k are set, u_k is available before any doStep."""
    with Slave(fmus["omr_pofc"]) as c:
        c.initialize()
        c.set({"x": 0.1, "y": 0.0, "theta": 0.0, "x_d": 0.0, "y_d": 0.0, "theta_d": 0.0})
        u_a = c.get(["u1", "u2", "u3"])
        c.set({"x": -0.1})
        u_b = c.get(["u1", "u2", "u3"])
        assert u_a != [0.0, 0.0, 0.0] and u_b != u_a


def test_closed_loop_smoke_pofc_drives_the_plant_around_the_circle(fmus):
    run = closed_loop(fmus["omr_plant"], fmus["omr_pofc"], "pofc", load_scenario("circle").reference, 12.0, {"x0": 0.8})
    err = np.hypot(run["e_x"], run["e_y"])
    assert np.all(np.isfinite(err)) and np.max(err) < 0.1
    assert np.max(np.abs(run["e_theta"])) < 0.3
    # It really went round: the reference moved 0.8 * (pi/15) * 12 = 2.0 m of arc.
    assert np.sum(np.hypot(np.diff(run["x"]), np.diff(run["y"]))) > 1.8


def fmus_of_the_paper_robot():
    from omr_codegen.fmu import fmu_specs

    return [Path(f"{s.identifier}.fmu") for s in fmu_specs(load_robot(), load_controller())]


def test_another_robot_gets_its_own_fmus(tmp_path):
    """L_0 = 0.25: the plant's wheel geometry parameters start at that layout (wheel 1
    at 30 degrees, wheel 3 at 270), and its mass at the robot's."""
    from omr_codegen.fmu import fmu_specs

    robot = dataclasses.replace(load_robot(), L_0=0.25, m=20.0)
    built = build_fmus_for(robot, load_controller(), tmp_path / "fmu")
    names = {s.role: f"{s.identifier}.fmu" for s in fmu_specs(robot, load_controller())}
    assert {role: p.name for role, p in built.fmus.items()} == names
    assert sorted(p.name for p in (tmp_path / "fmu").iterdir()) == sorted([".omr-manifest.json", *names.values()])
    assert not set(names.values()) & {p.name for p in fmus_of_the_paper_robot()}
    with Slave(built.fmus["omr_plant"]) as s:
        s.initialize()
        x1, y1, y3, m = s.get(["wheel1_x", "wheel1_y", "wheel3_y", "m"])
    assert (x1, y1) == pytest.approx((0.25 * np.cos(np.pi / 6), 0.25 * np.sin(np.pi / 6)), abs=1e-15)
    assert y3 == pytest.approx(-0.25, abs=1e-15) and m == 20.0


@pytest.mark.skipif(not __import__("shutil").which("cmake"), reason="cmake is not installed (fmpy compile needs it)")
@pytest.mark.parametrize("name", ["omr_plant", "omr_pofc"])
def test_fmpy_rebuilds_the_binary_from_sources(fmus, name, tmp_path):
    """`fmpy compile` (FMPy's CMake build) rebuilds the FMU from sources/ alone."""
    import zipfile

    from fmpy.build import build_platform_binary

    with zipfile.ZipFile(fmus[name]) as zf:
        zf.extractall(tmp_path)
    binary = tmp_path / "binaries" / "linux64" / f"{Path(fmus[name]).stem}.so"  # the file is named by its identifier
    binary.unlink()
    build_platform_binary(str(tmp_path.resolve()))
    assert binary.is_file()
    assert validate_fmu(str(tmp_path)) == []


# --------------------------------------------------------------------------- #
# Parameters the FMU refuses (issue 19, fixes 2 and 6)
# --------------------------------------------------------------------------- #


def _layout(s):
    """The plant's wheel geometry parameters as the FMU starts with them (their declared
    start values), per wheel."""
    start = {v.name: float(v.start) for v in s.md.modelVariables if v.name.startswith("wheel")}
    return [[start[f"wheel{i}_{k}"] for k in ("x", "y", "heading", "roller")] for i in (1, 2, 3)]


@pytest.mark.parametrize("layout, why", [
    ("parallel", "every wheel drives along one direction"),
    ("radial", "every wheel's rolling direction passes through the centre"),
    ("centre", "every wheel's rolling direction passes through the centre"),
])
def test_a_degenerate_wheel_layout_fails_exit_initialization(fmus, layout, why):
    """The robot file refuses a layout that cannot drive the body (spec.check_layout); the
    plant FMU refuses it through its geometry parameters too, at
    fmi2ExitInitializationMode with a log line (it simulated an under-actuated robot):
    all wheels parallel, all rolling directions through the centre, all wheels at it."""
    with Slave(fmus["omr_plant"]) as s:
        s.fmu.setupExperiment(startTime=0.0)
        values = {}
        for i, (x, y, heading, roller) in enumerate(_layout(s), start=1):
            if layout == "parallel":
                values[f"wheel{i}_heading"] = 0.25
            elif layout == "radial":
                values[f"wheel{i}_heading"] = math.atan2(y, x) + (math.pi if i == 2 else 0.0)
            else:
                values.update({f"wheel{i}_x": 0.0, f"wheel{i}_y": 0.0})
        s.set(values)
        s.fmu.enterInitializationMode()
        with pytest.raises(FMICallException):
            s.fmu.exitInitializationMode()
        assert s.messages[-1][0] >= 3 and "wheel Jacobian has rank" in s.messages[-1][1], s.messages
        assert why in s.messages[-1][1]


def test_another_drivable_layout_is_accepted_and_drives(fmus):
    """The same check lets a valid layout through: the paper's wheels turned by 0.3 rad
    about the centre, one of them a 45-degree roller."""
    with Slave(fmus["omr_plant"]) as s:
        c, si = math.cos(0.3), math.sin(0.3)
        values = {}
        for i, (x, y, heading, roller) in enumerate(_layout(s), start=1):
            values.update({f"wheel{i}_x": c * x - si * y, f"wheel{i}_y": si * x + c * y,
                           f"wheel{i}_heading": heading + 0.3, f"wheel{i}_roller": math.pi / 4 if i == 1 else 0.0})
        s.initialize(values)
        s.set({"u1": 5.0, "u2": -3.0, "u3": 1.0})
        s.fmu.doStep(0.0, 0.1)
        assert speed(s.get(OUT)) > 0.0


def test_every_declared_parameter_bound_is_valid_and_the_next_double_beyond_it_is_not(fmus):
    """FMI's min and max are inclusive: each parameter at a declared bound initializes, the
    next double beyond it fails fmi2ExitInitializationMode naming it. Strictly positive
    parameters declare the robot file's own range, 1e-12 to 1e12 (they declared min 0,
    which the FMU refused)."""
    checked = 0
    with Slave(fmus["omr_plant"]) as s:
        for v in s.md.modelVariables:
            if v.causality != "parameter":
                continue
            for bound, outward in ((v.min, -math.inf), (v.max, math.inf)):
                if bound is None:
                    continue
                for value, valid in ((float(bound), True), (math.nextafter(float(bound), outward), False)):
                    s.fmu.reset()
                    s.fmu.setupExperiment(startTime=0.0)
                    s.set({v.name: value})
                    s.fmu.enterInitializationMode()
                    if valid:
                        s.fmu.exitInitializationMode()
                    else:
                        with pytest.raises(FMICallException):
                            s.fmu.exitInitializationMode()
                        assert f"parameter {v.name} = " in s.messages[-1][1], s.messages[-1]
                    checked += 1
        positive = [v for v in s.md.modelVariables if v.name in ("m", "r", "h_max", "u_max", "v_roll")]
        assert all(float(v.min) == 1e-12 for v in positive)
        assert all(float(v.max) == (1e-3 if v.name == "h_max" else 1e12) for v in positive)
    assert checked > 60
