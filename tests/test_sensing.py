"""Hardware-like sensing and user references: encoder odometry, vision, spline
references, and that all of it is off by default (runs byte-identical)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import sympy as sp

from omr_codegen.cosim import Slave, closed_loop, simulate
from omr_codegen.errors import ConfigError
from omr_codegen.fmu.spec import shaft_names
from omr_codegen.lower import plant_start_values
from omr_codegen.metrics import measured_indices, run_indices
from omr_codegen.model import DQ, Q, derive_layout, robot_layout, substitutions
from omr_codegen.report import run_csv
from omr_codegen.scenarios import load_scenario
from omr_codegen.sensing import PERFECT, Encoders, PoseSensor, Sensing, Vision, nominal_wheel_map
from omr_codegen.spec import load_controller, load_robot
from reference import rac_reference

EXAMPLES = ("paper", "ssl", "mecanum")


@pytest.fixture(scope="module")
def fmus(default_fmus):
    return default_fmus


def robot_of(name: str):
    from importlib import resources

    from omr_codegen.spec import EXAMPLE_ROBOTS

    return load_robot(resources.files("omr_codegen.data").joinpath(EXAMPLE_ROBOTS[name]))


def sympy_wheel_map(robot) -> "callable":
    """The motor-shaft speeds of ``robot`` from the SymPy model (the independent side):
    ``W(theta)`` as a function of theta, N x 3 (world-frame qdot in)."""
    model = derive_layout(robot_layout(robot))
    W = model.wheel_map.subs(substitutions(robot))
    f = sp.lambdify(Q[2], W, "numpy")
    return lambda theta: np.array(f(theta), dtype=float)


def trajectory(n: int, T_s: float, start=(0.8, 0.0, 0.0)):
    """A smooth test path sampled at ``T_s``: the pose and world-frame velocity."""
    t = np.arange(n + 1) * T_s
    x = start[0] + 0.3 * np.sin(0.7 * t)
    y = start[1] + 0.2 * (1 - np.cos(0.5 * t))
    th = start[2] + 0.4 * np.sin(0.3 * t)
    dx, dy, dth = 0.21 * np.cos(0.7 * t), 0.1 * np.sin(0.5 * t), 0.12 * np.cos(0.3 * t)
    return t, np.stack([x, y, th], axis=1), np.stack([dx, dy, dth], axis=1)


def shaft_angles(robot, t, dq, pose):
    """The true shaft angles along a path, integrating the SymPy wheel map (fine
    trapezoid on a 20x finer grid, then taken at the samples)."""
    W = sympy_wheel_map(robot)
    fine = np.linspace(t[0], t[-1], 20 * (len(t) - 1) + 1)
    th = np.interp(fine, t, pose[:, 2])
    v = np.stack([np.interp(fine, t, dq[:, i]) for i in range(3)], axis=1)
    rate = np.stack([W(a) @ b for a, b in zip(th, v)])
    phi = np.concatenate([np.zeros((1, rate.shape[1])),
                          np.cumsum((rate[1:] + rate[:-1]) / 2 * np.diff(fine)[:, None], axis=0)])
    return phi[::20]


def run_sensor(sensing, robot, T_s=0.01, n=400, poses=None, phis=None):
    start = plant_start_values(robot)
    sensor = PoseSensor(sensing, nominal_wheel_map(start, robot.wheel_count), T_s, n)
    return np.array([sensor.measure(k, poses[k], None if phis is None else phis[k]) for k in range(n + 1)])


# --------------------------------------------------------------------------- #
# The plant's shaft angles
# --------------------------------------------------------------------------- #


def test_the_plant_fmu_outputs_shaft_angles_that_integrate_the_wheel_map(fmus):
    """phi_i from the FMU against the SymPy wheel map integrated along the FMU's own
    recorded pose and velocity (1 ms samples)."""
    robot = load_robot()
    W = sympy_wheel_map(robot)
    with Slave(fmus["omr_plant"]) as plant:
        plant.initialize({"x0": 0.2, "theta0": 0.3})
        plant.set({"u1": 3.0, "u2": -1.0, "u3": 2.0})
        names = ["x", "y", "theta", "vx", "vy", "omega", *shaft_names(3)]
        rec = [plant.get(names)]
        for k in range(1000):
            plant.fmu.doStep(k * 1e-3, 1e-3)
            rec.append(plant.get(names))
    rec = np.array(rec)
    rate = np.stack([W(r[2]) @ r[3:6] for r in rec])
    phi = np.concatenate([np.zeros((1, 3)), np.cumsum((rate[1:] + rate[:-1]) / 2 * 1e-3, axis=0)])
    assert np.max(np.abs(phi[-1])) > 10.0  # the shafts turned
    assert np.allclose(rec[:, 6:], phi, rtol=0, atol=1e-4 * np.max(np.abs(phi)))


# --------------------------------------------------------------------------- #
# Encoder odometry
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("name", [n if n == "paper" else pytest.param(n, marks=pytest.mark.slow) for n in EXAMPLES])
def test_odometry_matches_an_independent_computation(name):
    """The sensor's odometry against the test's own: counts from the SymPy wheel map's
    shaft angles, increments through numpy's least squares on the SymPy body-frame map
    W(0), integrated with the mid-point odometric heading."""
    robot = robot_of(name)
    T_s, n, C = 0.01, 400, 1024
    t, pose, dq = trajectory(n, T_s)
    phi = shaft_angles(robot, t, dq, pose)
    got = run_sensor(Sensing(encoders=Encoders(counts=C)), robot, T_s, n, pose, phi)
    W0 = sympy_wheel_map(robot)(0.0)
    counts = np.floor(phi * C / (2 * np.pi))
    want = [pose[0].copy()]
    for k in range(1, n + 1):
        body, *_ = np.linalg.lstsq(W0, (counts[k] - counts[k - 1]) * 2 * np.pi / C, rcond=None)
        x, y, th = want[-1]
        h = th + body[2] / 2
        want.append(np.array([x + np.cos(h) * body[0] - np.sin(h) * body[1],
                              y + np.sin(h) * body[0] + np.cos(h) * body[1], th + body[2]]))
    assert np.allclose(got, np.array(want), rtol=0, atol=1e-12)


def test_the_nominal_wheel_map_is_the_sympy_models():
    for name in EXAMPLES:
        robot = robot_of(name)
        assert np.allclose(nominal_wheel_map(plant_start_values(robot), robot.wheel_count),
                           sympy_wheel_map(robot)(0.0), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("name", ("paper", "ssl"))
def test_quantisation_quantises_within_one_count(name):
    """Each wheel's odometric rim travel is within one count's rim distance of the
    truth and not exact; the pose, on a pure translation (no heading to integrate),
    within one count of every encoder through the nominal inverse (its row-sum norm)."""
    robot = robot_of(name)
    T_s, n, C = 0.01, 300, 1024
    rim = 2 * np.pi * robot.r / (robot.n * C)  # m of rim travel per count
    t = np.arange(n + 1) * T_s
    pose = np.stack([0.8 + 0.05 * t, 0.03 * t, 0 * t], axis=1)
    dq = np.tile([0.05, 0.03, 0.0], (n + 1, 1))
    phi = shaft_angles(robot, t, dq, pose)
    sensing = Sensing(encoders=Encoders(counts=C))
    sensor = PoseSensor(sensing, nominal_wheel_map(plant_start_values(robot), robot.wheel_count), T_s, n)
    counts = np.array([sensor.counts(row) for row in phi])  # sample by sample, as the loop calls it
    travel_err = (phi - counts * 2 * np.pi / C) * robot.r / robot.n
    assert np.all(travel_err >= 0) and np.all(travel_err < rim)
    assert np.max(travel_err) > 0.1 * rim
    got = run_sensor(sensing, robot, T_s, n, pose, phi)
    err = np.max(np.abs(got[:, :2] - pose[:, :2]), axis=0)
    bound = np.max(np.sum(np.abs(np.linalg.pinv(sympy_wheel_map(robot)(0.0))), axis=1)) * 2 * np.pi / C
    assert np.all(err <= bound * (1 + 1e-9)) and np.max(err) > 0
    assert np.max(np.abs(got[:, 2])) <= bound * (1 + 1e-9)


def test_odometry_converges_to_the_truth_with_fine_counts():
    """With 2^30 counts a turn the odometry follows the true path to its integration
    error (no reimplementation involved)."""
    robot = load_robot()
    t, pose, dq = trajectory(400, 0.01)
    got = run_sensor(Sensing(encoders=Encoders(counts=2**30)), robot, 0.01, 400, pose,
                     shaft_angles(robot, t, dq, pose))
    assert np.max(np.abs(got - pose)) < 1e-5


def test_delay_shifts_the_odometry_by_exactly_k_samples():
    robot = load_robot()
    t, pose, dq = trajectory(200, 0.01)
    phi = shaft_angles(robot, t, dq, pose)
    now = run_sensor(Sensing(encoders=Encoders()), robot, 0.01, 200, pose, phi)
    for d in (1, 3, 7):
        late = run_sensor(Sensing(encoders=Encoders(delay=d)), robot, 0.01, 200, pose, phi)
        assert np.array_equal(late[d:], now[:-d])
        assert np.array_equal(late[:d], np.tile(now[0], (d, 1)))


def test_noise_is_reproducible_per_seed():
    robot = load_robot()
    t, pose, dq = trajectory(200, 0.01)
    phi = shaft_angles(robot, t, dq, pose)
    enc = Encoders(noise=0.7)
    a = run_sensor(Sensing(encoders=enc, seed=5), robot, 0.01, 200, pose, phi)
    b = run_sensor(Sensing(encoders=enc, seed=5), robot, 0.01, 200, pose, phi)
    c = run_sensor(Sensing(encoders=enc, seed=6), robot, 0.01, 200, pose, phi)
    quiet = run_sensor(Sensing(encoders=Encoders(), seed=5), robot, 0.01, 200, pose, phi)
    assert np.array_equal(a, b) and not np.array_equal(a, c) and not np.array_equal(a, quiet)
    vis = Vision(noise_xy=0.002, noise_theta=0.01)
    v1, v2, v3 = (run_sensor(Sensing(vision=vis, seed=s), robot, 0.01, 200, pose) for s in (1, 1, 2))
    assert np.array_equal(v1, v2) and not np.array_equal(v1, v3)


# --------------------------------------------------------------------------- #
# Vision
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("rate, latency", [(60.0, 0.030), (25.0, 0.0), (200.0, 0.013)])
def test_vision_holds_each_frame_from_its_arrival_until_the_next(rate, latency):
    """On a path linear in time (so the pose at any capture time is known exactly),
    the measured pose at t_k is the pose captured at the newest j / rate with
    j / rate + latency <= t_k, the start pose before the first arrival."""
    robot = load_robot()
    T_s, n = 0.01, 300
    t = np.arange(n + 1) * T_s
    at = lambda s: np.array([0.8 + 0.1 * s, -0.2 * s, 0.5 * s])  # noqa: E731
    pose = np.stack([at(s) for s in t])
    got = run_sensor(Sensing(vision=Vision(rate=rate, latency=latency)), robot, T_s, n, pose)
    for k in range(n + 1):
        arrived = [j for j in range(int(rate * 10) + 2) if j / rate + latency <= t[k] + 1e-12]
        want = at(arrived[-1] / rate) if arrived else pose[0]
        assert np.allclose(got[k], want, atol=1e-12), k
    changes = np.flatnonzero(np.any(np.diff(got, axis=0) != 0, axis=1)) + 1
    arrivals = {math.ceil(round((j / rate + latency) / T_s, 9)) for j in range(1, int(rate * 3) + 1)}
    assert set(changes) <= arrivals and len(changes) > 0


@pytest.mark.parametrize("rate, latency", [(60.0, 0.030), (100.0, 0.0), (1e6, 0.030), (250.0, 0.013)])
def test_vision_draws_noise_for_the_frames_a_sample_sees_and_no_others(rate, latency):
    """Issue 20, item 7: `[sensing.vision] rate = 1e6` turned a 120-s run from about
    1 s into 302 s: the noise of every frame was drawn (and kept), seen or not. Now
    each frame a sample sees draws one frame's noise, in order, and nothing else does,
    so the work is one frame a sample at most, whatever the rate. Checked against an
    independent reconstruction: the newest frame j at t_k (j / rate + latency <= t_k),
    its capture on a path linear in time, plus the m-th triple of the vision stream
    for the m-th frame seen; and the stream has drawn exactly those triples. A camera
    no faster than the loop (60 and 100 Hz at 10 ms) sees every frame, so its noise is
    frame for frame what it always was (frame j's noise is the j-th triple)."""
    robot = load_robot()
    T_s, n, seed = 0.01, 300, 4
    vis = Vision(rate=rate, latency=latency, noise_xy=0.002, noise_theta=0.01)
    t = np.arange(n + 1) * T_s
    at = lambda s: np.array([0.8 + 0.1 * s, -0.2 * s, 0.5 * s])  # noqa: E731
    pose = np.stack([at(s) for s in t])
    sensor = PoseSensor(Sensing(vision=vis, seed=seed), nominal_wheel_map(plant_start_values(robot), 3), T_s, n)
    got = np.array([sensor.measure(k, pose[k], None) for k in range(n + 1)])
    stream = np.random.default_rng(np.random.SeedSequence([seed]).spawn(2)[1])
    seen: list[int] = []
    for k in range(n + 1):
        j = math.floor((t[k] - latency) * rate + 1e-9 * T_s * rate)
        if j < 0:
            assert np.array_equal(got[k], pose[0]), k
            continue
        if not seen or seen[-1] != j:
            seen.append(j)
            z = stream.standard_normal(3)
            noise = np.array([0.002 * z[0], 0.002 * z[1], 0.01 * z[2]])
        assert np.allclose(got[k], at(j / rate) + noise, rtol=0, atol=1e-12), k
    assert len(seen) <= n + 1 and seen == sorted(set(seen))
    assert sensor._vis_rng.bit_generator.state == stream.bit_generator.state  # nothing else was drawn
    if rate * T_s <= 1:
        assert seen == list(range(len(seen)))  # every frame seen: the m-th seen is frame m
    else:
        assert len(seen) < seen[-1] + 1  # frames captured but never seen, and never drawn


# --------------------------------------------------------------------------- #
# Through the FMUs
# --------------------------------------------------------------------------- #


def _circle(**sensing):
    return dataclasses.replace(load_scenario("circle"), duration=3.0, sensing=Sensing(**sensing))


def test_defaults_leave_a_circle_run_byte_identical(fmus, tmp_path):
    """The circle run's CSV: the shipped scenario (sensing off), closed_loop with no
    sensing argument, with PERFECT, and a scenario file with a [sensing] table that
    enables no source are one text."""
    sc = load_scenario("circle")
    plain = closed_loop(fmus["omr_plant"], fmus["omr_pofc"], "pofc", sc.reference, sc.duration,
                        sc.plant_parameters())
    texts = {run_csv(plain), run_csv(simulate(sc, "pofc", fmus)),
             run_csv(closed_loop(fmus["omr_plant"], fmus["omr_pofc"], "pofc", sc.reference, sc.duration,
                                 sc.plant_parameters(), sensing=PERFECT))}
    from importlib import resources

    text = resources.files("omr_codegen.data").joinpath("scenarios/circle.toml").read_text()
    (tmp_path / "circle.toml").write_text(text + "\n[sensing]\nseed = 4\n")
    texts.add(run_csv(simulate(load_scenario(tmp_path / "circle.toml"), "pofc", fmus)))
    assert len(texts) == 1
    assert "x_meas" not in next(iter(texts)).splitlines()[0]


@pytest.mark.parametrize("sensing", [dict(encoders=Encoders()), dict(vision=Vision())])
def test_the_controllers_see_the_measured_pose(fmus, sensing):
    """With sensing the record holds the measured pose beside the true one; POFC's
    run differs from the true-pose run, its true indices are on the true pose, its
    measured ones on the measured pose; repeated runs are identical."""
    sc = _circle(**sensing)
    run = simulate(sc, "pofc", fmus)
    again = simulate(sc, "pofc", fmus)
    ideal = simulate(dataclasses.replace(sc, sensing=PERFECT), "pofc", fmus)
    d = run.data
    assert run.sensed and np.array_equal(d, again.data)
    assert not np.array_equal(d["u1"], ideal.data["u1"])
    gap = np.max(np.abs(d["x_meas"] - d["x"]))
    assert 0 < gap < 0.05
    windows = sc.all_windows()[:1]
    true, meas = run_indices(d, windows)[0], measured_indices(d, windows)[0]
    assert true.MAE_xy == max(np.max(np.abs(d["x"] - d["x_d"])), np.max(np.abs(d["y"] - d["y_d"])))
    assert meas.MAE_xy == max(np.max(np.abs(d["x_meas"] - d["x_d"])), np.max(np.abs(d["y_meas"] - d["y_d"])))
    assert true.MAE_xy != meas.MAE_xy


def test_rac_differenced_differences_the_measured_pose(fmus):
    """RAC with differenced velocity and vision: u_k is the independent RAC law fed
    the measured pose and its backward difference, not the true pose."""
    sc = _circle(vision=Vision(rate=30.0, latency=0.05))
    run = simulate(sc, "rac", fmus, rac_velocity="differenced")
    robot, controller = load_robot().as_dict(), load_controller()
    d, T_s = run.data, controller.T_s
    q = np.stack([d["x_meas"], d["y_meas"], d["theta_meas"]])
    v = np.zeros_like(q)
    v[:, 1:] = np.diff(q, axis=1) / T_s
    q_d, dq_d, ddq_d = sc.reference(d["t"])
    for k in (0, 1, 5, 6, 100, len(d) - 1):
        u = rac_reference(robot, controller.rac.K_p, controller.rac.K_d, controller.u_max, q[:, k], v[:, k],
                          q_d[:, k], dq_d[:, k], ddq_d[:, k])
        assert np.allclose(u, [d["u1"][k], d["u2"][k], d["u3"][k]], atol=1e-9), k
    assert np.any(v[:, 1:] == 0) and not np.array_equal(q[0], d["x"])


# --------------------------------------------------------------------------- #
# Any reference
# --------------------------------------------------------------------------- #

BASE = """duration = {duration}
[reference]
{reference}
[initial]
x0 = 0.5
y0 = 0.0
theta0 = 0.0
[plant]
tau_coulomb = 0.0
omega_coulomb = 1.0
c_roll = 0.0
v_roll = 0.001
u_deadband = 0.0
{extra}"""

POSES = [(0.0, 0.5, 0.0, 0.0), (1.5, 0.3, 0.4, 0.5), (3.0, -0.1, 0.5, 1.2), (4.0, -0.3, 0.1, 2.9),
         (5.5, 0.0, -0.3, -2.9), (7.0, 0.4, -0.2, -2.0)]


def scenario_file(tmp_path, reference: str, duration: float = 7.0, extra: str = ""):
    path = tmp_path / "mine.toml"
    path.write_text(BASE.format(duration=duration, reference=reference, extra=extra))
    return path


@pytest.mark.parametrize("how", ("csv", "waypoints"))
@pytest.mark.parametrize("ends", ("clamped", "natural"))
def test_spline_references_pass_through_the_poses_with_continuous_derivatives(tmp_path, how, ends):
    if how == "csv":
        rows = "\n".join(",".join(repr(v) for v in p) for p in POSES)
        (tmp_path / "path.csv").write_text(f"# my path\nt,x,y,theta\n{rows}\n")
        ref = f'csv = "path.csv"\nends = "{ends}"'
    else:
        ref = f"waypoints = {[list(p) for p in POSES]}\nends = \"{ends}\""
    sc = load_scenario(scenario_file(tmp_path, ref))
    t = np.array([p[0] for p in POSES])
    q, dq, ddq = sc.reference(t)
    want = np.array([p[1:] for p in POSES]).T
    want[2] = np.unwrap(want[2])  # -2.9 after 2.9 turns on, through pi
    assert np.allclose(q, want, atol=1e-12)
    assert q[2, 4] > np.pi  # unwrapped, not a jump of -5.8 rad
    eps = 1e-6
    inner = t[1:-1]
    before, after = sc.reference(inner - eps), sc.reference(inner + eps)
    for order in (0, 1, 2):  # pose, velocity and acceleration continuous at every inner pose
        assert np.allclose(before[order], after[order], atol=1e-4), order
    fine = np.linspace(0, 7, 7001)
    qf, dqf, ddqf = sc.reference(fine)
    assert np.allclose(np.gradient(qf, fine, axis=1)[:, 1:-1], dqf[:, 1:-1], atol=1e-4)
    assert np.allclose(np.gradient(dqf, fine, axis=1)[:, 1:-1], ddqf[:, 1:-1], atol=1e-2)
    start_v = dq[:, 0]
    if ends == "clamped":
        assert np.allclose(start_v, 0, atol=1e-12) and np.allclose(dq[:, -1], 0, atol=1e-12)
    else:
        assert np.allclose(ddq[:, 0], 0, atol=1e-9) and not np.allclose(start_v, 0)
    q_after, dq_after, _ = sc.reference(np.array([8.0]))
    assert np.allclose(q_after[:, 0], q[:, -1]) and np.all(dq_after == 0)


def test_a_spline_reference_co_simulates(fmus, tmp_path):
    """A gentle user path (well inside the motors' voltage) is tracked to a few mm."""
    gentle = [[0.0, 0.5, 0.0, 0.0], [1.5, 0.45, 0.05, 0.1], [3.0, 0.4, 0.08, 0.2]]
    sc = load_scenario(scenario_file(tmp_path, f"waypoints = {gentle}", duration=3.0))
    run = simulate(sc, "pofc", fmus)
    assert np.array_equal(run["x_d"], sc.reference(run["t"])[0][0])
    assert max(np.max(np.abs(run[u])) for u in ("u1", "u2", "u3")) < load_controller().u_max
    # POFC's transient from rest, as on the circle's first seconds: within 3 cm, and shrinking.
    e = np.hypot(run["e_x"], run["e_y"])
    assert np.max(e) < 0.03 and e[-1] < 0.9 * np.max(e)


# --------------------------------------------------------------------------- #
# Bad options: one line naming the key
# --------------------------------------------------------------------------- #

GOOD_REF = "waypoints = [[0.0, 0.5, 0.0, 0.0], [2.0, 0.6, 0.1, 0.2]]"
CIRCLE_REF = "ax = 0.8\nx_period = 30.0\nay = 0.8\ny_period = 30.0\nt_rotate = 10.0\nrate = 0.35"


@pytest.mark.parametrize("reference, extra, key", [
    (CIRCLE_REF, "[sensing.encoders]\ncounts = 0", "sensing.encoders.counts"),
    (CIRCLE_REF, "[sensing.encoders]\ncounts = 10.5", "sensing.encoders.counts"),
    (CIRCLE_REF, "[sensing.encoders]\ndelay = -1", "sensing.encoders.delay"),
    (CIRCLE_REF, "[sensing.encoders]\nnoise = -0.1", "sensing.encoders.noise"),
    (CIRCLE_REF, "[sensing.encoders]\ncount = 1024", "sensing.encoders.count"),
    (CIRCLE_REF, "[sensing.vision]\nrate = 0.0", "sensing.vision.rate"),
    (CIRCLE_REF, "[sensing.vision]\nlatency = -0.01", "sensing.vision.latency"),
    (CIRCLE_REF, "[sensing.vision]\nnoise_xy = nan", "sensing.vision.noise_xy"),
    (CIRCLE_REF, "[sensing]\nseed = -3", "sensing.seed"),
    (CIRCLE_REF, "[sensing]\nlidar = 1", "sensing.lidar"),
    (CIRCLE_REF, "[sensing.encoders]\n[sensing.vision]", "[sensing]"),
    (GOOD_REF + '\nends = "periodic"', "", "reference.ends"),
    (GOOD_REF + "\nax = 0.8", "", "reference.ax"),
    ("waypoints = [[0.0, 0.5, 0.0, 0.0]]", "", "reference.waypoints"),
    ("waypoints = [[0.0, 0.5, 0.0, 0.0], [0.0, 0.6, 0.1, 0.2]]", "", "reference.waypoints[1]"),
    ("waypoints = [[0.0, 0.5, 0.0, 0.0], [1.0, 0.6, 0.1]]", "", "reference.waypoints[1]"),
    ('csv = "missing.csv"', "", "reference.csv"),
    ('csv = "bad.csv"', "", "reference.csv line 3"),
    ('csv = "noheader.csv"', "", "reference.csv"),
    ('csv = "bad.csv"\n' + GOOD_REF, "", "reference"),
])
def test_bad_options_are_one_line_naming_the_key(tmp_path, cli, reference, extra, key):
    (tmp_path / "bad.csv").write_text("t,x,y,theta\n0,0.5,0,0\n1,0.6,zero,0\n")
    (tmp_path / "noheader.csv").write_text("0,0.5,0,0\n1,0.6,0,0\n")
    path = scenario_file(tmp_path, reference, 2.0, extra)
    with pytest.raises(ConfigError) as exc:
        load_scenario(path)
    line = exc.value.line()
    assert "\n" not in line and line.startswith(f"{path}: {key} = "), line
    result = cli("simulate", "--scenario", str(path), "--controller", "pofc")
    assert result.code == 2 and result.err.strip().splitlines() == [f"omr-codegen: error: {line}"]


# --------------------------------------------------------------------------- #
# Studies sample sensing options
# --------------------------------------------------------------------------- #

STUDY = """samples = 4
seed = 3
scenario = "sensed.toml"
controllers = ["pofc", "rac"]
rac_velocity = "differenced"
[parameters.sensing.encoders.noise]
distribution = "uniform"
low = 0.0
high = 2.0
[parameters.sensing.encoders.delay]
distribution = "uniform"
low = 0.0
high = 3.0
"""


def test_a_study_samples_sensing_options_and_records_measured_indices(tmp_path, fmus):
    import hashlib

    from omr_codegen.study import Job, design, load_study, run_sample, sample_parameters

    (tmp_path / "sensed.toml").write_text(BASE.format(duration=1.0, reference=CIRCLE_REF.replace("10.0", "0.2"),
                                                      extra="[sensing.encoders]\ncounts = 512\n[windows]\n"
                                                            "late = [0.5, 1.0]"))
    (tmp_path / "study.toml").write_text(STUDY)
    spec = load_study(tmp_path / "study.toml")
    assert "MAE_xy_meas@late" in spec.index_columns()
    blobs = {hashlib.sha256(fmus[k].read_bytes()).hexdigest(): fmus[k].read_bytes() for k in fmus}
    sha = {k: hashlib.sha256(fmus[k].read_bytes()).hexdigest() for k in fmus}
    job = Job(spec.scenario.reference, spec.scenario.duration, tuple(spec.windows), spec.controller.u_max,
              spec.rac_velocity, sha["omr_plant"], (("pofc", "pofc", "base", sha["omr_pofc"]),
                                                    ("rac", "rac", "", sha["omr_rac"])), spec.scenario.sensing)
    values = design(spec)
    for i in (0, 1):
        params = sample_parameters(spec, values[i])
        rows = run_sample(job, i, params, blobs)
        sensing = spec.scenario.sensing.with_values({k: v for k, v in params.items() if k.startswith("sensing.")})
        assert sensing.encoders.delay == round(values[i][1]) and sensing.encoders.noise == values[i][0]
        plant = {k: v for k, v in params.items() if not k.startswith("sensing.")}
        run = closed_loop(fmus["omr_plant"], fmus["omr_pofc"], "pofc", spec.scenario.reference,
                          spec.scenario.duration, plant, sensing=sensing, sensing_stream=(i,))
        late = measured_indices(run.data, spec.windows)[1]
        assert rows[0]["MAE_xy_meas@late"] == late.MAE_xy and rows[0]["status"] == "ok"
        assert rows[0]["MAE_xy@late"] == run_indices(run.data, spec.windows)[1].MAE_xy
    assert run_sample(job, 2, sample_parameters(spec, values[2]), blobs) == \
        run_sample(job, 2, sample_parameters(spec, values[2]), blobs)


@pytest.mark.parametrize("table, key", [
    ("[parameters.sensing.encoders.bogus]\ndistribution = \"uniform\"\nlow = 0\nhigh = 1",
     "parameters.sensing.encoders.bogus"),
    ("[parameters.sensing.vision.rate]\ndistribution = \"uniform\"\nlow = 10\nhigh = 60",
     "parameters.sensing.vision.rate"),
    ("[parameters.sensing.encoders.noise]\ndistribution = \"uniform\"\nlow = -1\nhigh = 1",
     "parameters.sensing.encoders.noise"),
])
def test_bad_sensing_parameters_of_a_study_are_refused_by_key(tmp_path, table, key):
    from omr_codegen.study import load_study

    (tmp_path / "sensed.toml").write_text(BASE.format(duration=1.0, reference=CIRCLE_REF,
                                                      extra="[sensing.encoders]\ncounts = 512"))
    (tmp_path / "study.toml").write_text(STUDY.split("[parameters")[0] + table)
    with pytest.raises(ConfigError) as exc:
        load_study(tmp_path / "study.toml")
    assert exc.value.field.startswith(key) and "\n" not in exc.value.line()


def test_a_study_files_own_sensing_replaces_the_scenarios(tmp_path):
    """The shipped paper studies run on the shipped scenarios with odometry: a study's
    [sensing] table replaces the scenario's (and is refused by key when bad)."""
    from omr_codegen.study import load_study

    for name in ("paper_circle", "paper_lemniscate"):
        spec = load_study(name)
        assert spec.scenario.sensing.encoders is not None and spec.scenario.sensing.encoders.counts == 1024, name
        assert f"MAE_xy_meas@{spec.accuracy.window}" in spec.index_columns(), name
    (tmp_path / "sensed.toml").write_text(BASE.format(duration=1.0, reference=CIRCLE_REF, extra=""))
    (tmp_path / "study.toml").write_text(STUDY.split("[parameters")[0] + "[sensing.encoders]\ncounts = 0\n")
    with pytest.raises(ConfigError) as exc:
        load_study(tmp_path / "study.toml")
    assert exc.value.field == "sensing.encoders.counts"
