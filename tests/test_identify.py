"""identify (issue 21): the structural statement, the refusals of a bad log, and the
fit against a log the plant FMU made from a robot that is not the nominal one."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import sympy as sp

from omr_codegen.errors import ConfigError
from omr_codegen.identify import (COMBINATIONS, MIN_SAMPLES, identify, parse_fixes, read_log,
                                  structural_identifiability)
from omr_codegen.model import Q, derive, substitutions
from omr_codegen.spec import RobotSpec, load_robot

U_MAX = 24.0
T_S = 0.01


def multisine(n: int, count: int, amplitude: float, seed: int = 1, band=(0.1, 4.0)) -> np.ndarray:
    """Voltages (n x count) at T_S: each motor a sum of sines at its own frequencies of a
    0.1-Hz grid over ``band`` (interleaved, so the channels are uncorrelated), random
    phases, scaled to peak at ``amplitude``."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * T_S
    grid = np.arange(band[0], band[1], 0.1)
    u = np.zeros((n, count))
    for i in range(count):
        freqs = grid[i::count]
        phases = rng.uniform(0, 2 * np.pi, len(freqs))
        u[:, i] = np.sin(2 * np.pi * freqs[None, :] * t[:, None] + phases).sum(axis=1)
        u[:, i] *= amplitude / np.abs(u[:, i]).max()
    return u


def write_log(path, t, u, phi, pose=None, header=None) -> None:
    count = u.shape[1]
    names = header or ["t", *(f"u{i}" for i in range(1, count + 1)), *(f"phi{i}" for i in range(1, count + 1))]
    cols = [t[:, None], u, phi] + ([pose] if pose is not None else [])
    if pose is not None and header is None:
        names += ["x", "y", "theta"]
    data = np.hstack(cols)
    lines = [",".join(names)] + [",".join(repr(float(v)) for v in row) for row in data]
    path.write_text("\n".join(lines) + "\n")


def synthetic(n: int = 1000, count: int = 3):
    """A log that read_log accepts (not physically consistent: for the refusals)."""
    t = np.arange(n) * T_S
    u = multisine(n, count, 0.5 * U_MAX)
    phi = np.cumsum(u, axis=0) * T_S * 10
    return t, u, phi


# --------------------------------------------------------------------------- #
# Structural identifiability
# --------------------------------------------------------------------------- #


def test_the_paper_layout_determines_four_combinations_and_names_what_it_cannot(model):
    robot = load_robot()
    ident = structural_identifiability(model, robot)
    assert ident.rank == 4
    assert ident.rank_rn_known == 4
    assert not ident.rn_identifiable
    assert ident.identifiable() == list(COMBINATIONS[:4])
    names = [name for name, _ in ident.invisible]
    assert names[:4] == ["k_t against R_a", "b_0 against k_b", "r against n",
                         "a common scale of (m, I_v, I_0, b_0) against k_t/R_a"]
    assert len(names) == 9 - ident.rank
    # the body-frame equations hold only the combinations
    physical = {sp.Symbol(k, positive=True) for k in ("m", "I_v", "I_0", "b_0", "k_t", "k_b", "R_a", "n", "r")}
    assert not set().union(*(e.free_symbols for e in ident.equations)) & physical


def test_without_the_coriolis_term_the_split_of_m_and_p0_is_lost(model):
    """The naive derivation (C = 0, docs/paper-decisions.md section 1) keeps the frame's
    own centrifugal term, which carries M(0) whole: m and p0 no longer separate."""
    robot = load_robot()
    broken = dataclasses.replace(model, C=sp.zeros(3, 3))
    ident = structural_identifiability(broken, robot)
    assert ident.rank_rn_known == 3
    assert "m/p2" not in ident.identifiable()


@pytest.mark.slow
def test_a_layout_whose_J_T_J_is_anisotropic_determines_r_over_n_too():
    """The Small Size robot's four wheels: J(0)^T J(0) has unequal x and y entries, so the
    accelerations split M(0) between m and p0 and the Coriolis term gives r/n: rank 5."""
    from importlib import resources

    robot = load_robot(resources.files("omr_codegen.data").joinpath("examples/ssl.toml"))
    ident = structural_identifiability(derive(robot), robot)
    assert ident.rank == 5 and ident.rn_identifiable
    assert ident.identifiable() == list(COMBINATIONS)
    assert len(ident.invisible) == 4


# --------------------------------------------------------------------------- #
# The log's refusals
# --------------------------------------------------------------------------- #


def test_a_good_synthetic_log_reads(tmp_path):
    t, u, phi = synthetic()
    path = tmp_path / "log.csv"
    write_log(path, t, u, phi)
    log = read_log(path, 3, U_MAX)
    assert log.u.shape == (1000, 3) and log.pose is None
    assert math.isclose(log.T_s, T_S)
    assert len(log.sha256) == 64


@pytest.mark.parametrize("case, field, expected", [
    ("missing", "column phi3", "the columns"),
    ("unknown", "column speed", "one of"),
    ("pose_part", "column theta", "x, y and theta together"),
    ("non_monotone", "t at row", "times must increase"),
    ("uneven", "t at row", "a constant sample step"),
    ("nan", "u2 at row", "a finite number"),
    ("text", "phi1 at row", "a finite number"),
    ("short", "log", "too short"),
    ("saturated", "u1 at row", "saturated"),
    ("unexcited", "u3", "never excited"),
    ("still", "phi2", "never turns"),
])
def test_a_log_that_cannot_determine_the_model_is_refused_in_one_line(tmp_path, case, field, expected):
    t, u, phi = synthetic()
    path = tmp_path / "log.csv"
    header = None
    if case == "missing":
        header = ["t", "u1", "u2", "u3", "phi1", "phi2", "speed"]
        write_log(path, t, u, phi, header=header)
        field = "column phi3"
    elif case == "unknown":
        write_log(path, t, u, phi, pose=np.zeros((len(t), 1)),
                  header=["t", "u1", "u2", "u3", "phi1", "phi2", "phi3", "speed"])
    elif case == "pose_part":
        write_log(path, t, u, phi, pose=np.zeros((len(t), 2)),
                  header=["t", "u1", "u2", "u3", "phi1", "phi2", "phi3", "x", "y"])
    else:
        if case == "non_monotone":
            t[500] = t[498]
        elif case == "uneven":
            t[500:] += 0.5 * T_S
        elif case == "nan":
            u[10, 1] = np.nan
        elif case == "short":
            t, u, phi = t[:MIN_SAMPLES - 1], u[:MIN_SAMPLES - 1], phi[:MIN_SAMPLES - 1]
        elif case == "saturated":
            u[700, 0] = U_MAX * 1.01
        elif case == "unexcited":
            u[:, 2] = 1.0
        elif case == "still":
            phi[:, 1] = 0.25
        write_log(path, t, u, phi)
        if case == "text":
            lines = path.read_text().splitlines()
            cells = lines[5].split(",")
            cells[4] = "oops"
            lines[5] = ",".join(cells)
            path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError) as err:
        read_log(path, 3, U_MAX)
    line = err.value.line()
    assert "\n" not in line
    assert line.startswith(str(path)) and field in line and expected in line


def test_the_cli_refuses_a_bad_log_with_exit_2_and_writes_nothing(cli, tmp_path):
    t, u, phi = synthetic()
    u[3, 0] = math.inf
    path = tmp_path / "log.csv"
    write_log(path, t, u, phi)
    out = tmp_path / "out"
    res = cli("identify", "--robot", str(load_robot_path()), "--log", str(path), "--out", str(out))
    assert res.code == 2
    assert res.err.count("\n") == 1 and "u1 at row 5" in res.err and "Traceback" not in res.err
    assert not out.exists()


def test_fixes_are_checked():
    assert parse_fixes(["m=36.5", "R_a=0.7"]) == {"m": 36.5, "R_a": 0.7}
    for bad, field in (("m", "--fix"), ("L_0=0.2", "--fix"), ("m=-1", "--fix m"), ("m=nan", "--fix m")):
        with pytest.raises(ConfigError) as err:
            parse_fixes([bad])
        assert err.value.field == field


def load_robot_path():
    from importlib import resources

    return resources.files("omr_codegen.data").joinpath("robot.toml")


# --------------------------------------------------------------------------- #
# Validation against the plant FMU
# --------------------------------------------------------------------------- #


#: The plant's Coulomb torque (N m) and rolling coefficient in the validation logs (the
#: shipped circle scenario's values).
TAU_COULOMB, C_ROLL = 0.003, 0.02


def fmu_log(plant_fmu, robot, true_changes: dict, seconds: float = 60.0, counts: int = 1024, seed: int = 1,
            voltage_noise: float = 0.0, pose_noise: tuple[float, float] | None = None):
    """A log (:class:`~omr_codegen.identify.Log`, in memory) the plant FMU makes (native
    master, open loop) from ``robot`` changed by ``true_changes``: a multisine within u_max
    (``seed``), encoders of ``counts`` per motor turn, Coulomb friction and rolling
    resistance on (:data:`TAU_COULOMB`, :data:`C_ROLL`). ``voltage_noise`` (V) is white
    noise on the voltages the motors get (the log keeps the commanded ones: driver ripple);
    ``pose_noise`` (m, rad) adds an external pose (x, y, theta), as an overhead camera
    gives it, with white noise of those spreads."""
    from omr_codegen.identify import Log
    from omr_codegen.lower import plant_start_values
    from omr_codegen.native_master import NativeSlave, replay

    n = int(round(seconds / T_S))
    count = robot.wheel_count
    u = multisine(n, count, 0.8 * U_MAX, seed=seed)
    rng = np.random.default_rng(10_000 + seed)
    applied = u + voltage_noise * rng.standard_normal(u.shape)
    params = plant_start_values(robot)
    params.update(true_changes)
    params.update(tau_coulomb=TAU_COULOMB, omega_coulomb=1.0, c_roll=C_ROLL, v_roll=1e-3)
    names = [f"phi{i}" for i in range(1, count + 1)] + (["x", "y", "theta"] if pose_noise else [])
    with NativeSlave(plant_fmu) as plant:
        y = replay(plant, applied, T_S, names, params)[:-1]
    phi = np.floor(y[:, :count] / (2 * np.pi) * counts) * (2 * np.pi / counts)
    pose = None
    if pose_noise:
        pose = y[:, count:] + rng.standard_normal((n, 3)) * np.array([pose_noise[0], pose_noise[0], pose_noise[1]])
    return Log(t=np.arange(n) * T_S, u=u, phi=phi, pose=pose, sha256="0" * 64, where="memory")


def plant_log(plant_fmu, robot, true_changes: dict, seconds: float = 60.0, counts: int = 1024, seed: int = 1):
    """:func:`fmu_log` without noise beyond the encoders' quantisation, as ``(t, u, phi)``."""
    log = fmu_log(plant_fmu, robot, true_changes, seconds, counts, seed)
    return log.t, log.u, log.phi


def diagonals(model, robot):
    s = substitutions(robot)
    M, D = model.M.subs(Q[2], 0).subs(s), model.D.subs(Q[2], 0).subs(s)
    return np.array([float(M[i, i]) for i in range(3)]), np.array([float(D[i, i]) for i in range(3)])


@pytest.mark.slow
def test_identify_recovers_M0_and_D0_of_a_robot_that_is_not_the_nominal(default_fmus, model, cli, tmp_path):
    """m +15 %, b_0 x1.5, R_a +25 %; 1024-count encoders, Coulomb friction and rolling
    resistance on: each diagonal entry of M(0) and D(0) of the robot file `identify`
    writes is within 5 % of the true robot's (the nominal's are 8-21 % off)."""
    nominal = load_robot()
    changes = {"m": nominal.m * 1.15, "b_0": nominal.b_0 * 1.5, "R_a": nominal.R_a * 1.25}
    true = dataclasses.replace(nominal, **changes)
    t, u, phi = plant_log(default_fmus["omr_plant"], nominal, changes)
    path = tmp_path / "log.csv"
    write_log(path, t, u, phi)
    out = tmp_path / "identified"
    res = cli("identify", "--robot", str(load_robot_path()), "--log", str(path), "--out", str(out))
    assert res.code == 0, res.err
    identified = load_robot(out / "robot.toml")
    assert (identified.k_b, identified.I_0, identified.n) == (nominal.k_b, nominal.I_0, nominal.n)  # held exactly
    text = (out / "robot.toml").read_text()
    import hashlib

    assert hashlib.sha256(path.read_bytes()).hexdigest() in text
    assert "95 % interval" in text and "held: nominal" in text and "not separable: k_t against R_a" in text
    true_M, true_D = diagonals(model, true)
    nom_M, nom_D = diagonals(model, nominal)
    got_M, got_D = diagonals(model, identified)
    # the nominal is off by more than the tolerance in every entry: the test can fail
    assert np.all(np.abs(nom_M / true_M - 1) > 0.05) and np.all(np.abs(nom_D / true_D - 1) > 0.05)
    assert np.all(np.abs(got_M / true_M - 1) < 0.05), (got_M, true_M)
    assert np.all(np.abs(got_D / true_D - 1) < 0.05), (got_D, true_D)
    # the same log twice: byte-identical output; the JSON carries the hold-out scores
    again = cli("identify", "--robot", str(load_robot_path()), "--log", str(path), "--json")
    record = again.json()
    assert record["robot_toml"] == text
    assert record["holdout"]["speed_fit_percent"] > 95
    # the practical identifiability of r/n (the Coriolis term, the split held) is in the JSON and the file
    assert record["practical_identifiability"]["combinations"]["r/n"]["rse_fisher_percent_if_fitted"] > 0
    assert "r/n held: fitted from this log its relative standard error would be" in text
    # a weighed mass sets the scale: m is the fixed value, M(0) and D(0) stay the same up to
    # the held split of M(0): its ratio p0/m is taken at the weighed m, which moves the
    # Coriolis term's held share and M(0) by about 1e-5
    weighed = cli("identify", "--robot", str(load_robot_path()), "--log", str(path), "--fix", f"m={true.m}")
    assert weighed.code == 0, weighed.err
    (tmp_path / "weighed.toml").write_text(weighed.out)
    fixed = load_robot(tmp_path / "weighed.toml")
    assert fixed.m == pytest.approx(true.m, rel=1e-6)
    fixed_M, fixed_D = diagonals(model, fixed)
    assert np.allclose(fixed_M, got_M, rtol=1e-4) and np.allclose(fixed_D, got_D, rtol=1e-4)


def test_identify_in_process_on_a_short_fmu_log(default_fmus, model):
    """The fast tier's end-to-end check of the refinement: a 7-s log of the nominal robot
    itself gives back M(0) and D(0) within 5 %, holds what it must and says why, and
    carries the practical identifiability and the physical covariance the studies draw
    from."""
    nominal = load_robot()
    log = fmu_log(default_fmus["omr_plant"], nominal, {}, seconds=7.0)
    result = identify(log, nominal, model, compiled=False)  # no compiler run in the fast tier
    got_M, got_D = diagonals(model, result.robot)
    true_M, true_D = diagonals(model, nominal)
    assert np.all(np.abs(got_M / true_M - 1) < 0.05) and np.all(np.abs(got_D / true_D - 1) < 0.05)
    assert result.split_held and set(result.held) >= {"r", "n", "m", "k_t", "I_0"}
    assert result.intervals["R_a"] is not None and result.intervals["m"] is None
    assert result.fitted == (True, True, False, True, False, True, True)  # p0/p2 and r/n held
    # the physical covariance: 9 x 9 in shared_names order, zero for the held, its diagonal the intervals'
    names = RobotSpec.shared_names()
    cov = result.covariance_physical
    assert cov.shape == (9, 9) and np.allclose(cov, cov.T)
    for i, k in enumerate(names):
        if k in result.held:
            assert not cov[i].any() and not cov[:, i].any()
        else:
            assert cov[i, i] > 0 and math.isclose(1.959963984540054 * math.sqrt(cov[i, i]), result.intervals[k])
    practical = result.practical
    assert practical["combinations"]["m/p2"]["rse_fisher_percent"] < 1
    # r/n: structurally tied to the split of M(0); with the split held, the Coriolis term's figure is reported
    rn = practical["combinations"]["r/n"]
    assert "not separable from the split of M(0)" in rn["why"] and rn["rse_fisher_percent_if_fitted"] > 0
    text = result.robot_toml()
    assert "practical identifiability (the Fisher information of this log" in text
    assert "output error by multiple shooting on the plant kernel" in text


def test_the_equation_error_start_alone_writes_a_robot_file_every_verb_accepts(default_fmus, model, tmp_path):
    """The fast tier's check of the first stage and of the robot file: the equation-error
    fit alone (``refine=False``) on a 7-s log of a robot off the nominal gets M(0) and D(0)
    within 5 % (the nominal is 8-21 % off), says what it was, and its robot file loads
    with the held parameters exactly the nominal's."""
    nominal = load_robot()
    changes = {"m": nominal.m * 1.15, "b_0": nominal.b_0 * 1.5, "R_a": nominal.R_a * 1.25}
    true = dataclasses.replace(nominal, **changes)
    log = fmu_log(default_fmus["omr_plant"], nominal, changes, seconds=7.0, seed=6)
    result = identify(log, nominal, model, refine=False)
    assert result.fit is None and result.practical is None and not result.fitted[4]
    assert result.as_dict()["method"].startswith("equation error")
    path = tmp_path / "robot.toml"
    path.write_text(result.robot_toml())
    identified = load_robot(path)
    assert (identified.k_b, identified.I_0, identified.n, identified.m) == (nominal.k_b, nominal.I_0, nominal.n,
                                                                           nominal.m)
    got_M, got_D = diagonals(model, identified)
    true_M, true_D = diagonals(model, true)
    nom_M, nom_D = diagonals(model, nominal)
    assert np.all(np.abs(nom_M / true_M - 1) > 0.05) and np.all(np.abs(nom_D / true_D - 1) > 0.05)
    assert np.all(np.abs(got_M / true_M - 1) < 0.05) and np.all(np.abs(got_D / true_D - 1) < 0.05)
    text = path.read_text()
    assert "# fit: equation error on filtered derivatives" in text and "95 % interval" in text


def test_the_fit_predicts_with_the_plant_fmus_own_kernel(default_fmus, model):
    """The model identified is the model simulated: the refinement's prediction at a robot's
    combinations (the invisible parameters at the nominal's values) is the plant FMU's
    motor angles for that robot, to rounding, friction on."""
    from omr_codegen import shooting
    from omr_codegen.identify import HELD_SMOOTHING, UNKNOWNS, true_determined
    from omr_codegen.lower import plant_start_values
    from omr_codegen.native_master import NativeSlave, replay

    nominal = load_robot()
    changes = {"m": nominal.m * 1.15, "b_0": nominal.b_0 * 1.5, "R_a": nominal.R_a * 1.25, "k_t": nominal.k_t * 0.9,
               "r": nominal.r * 1.02}
    true = dataclasses.replace(nominal, **changes)
    n = 300
    u = multisine(n, 3, 0.8 * U_MAX, seed=3)
    params = plant_start_values(true) | {"tau_coulomb": TAU_COULOMB, "omega_coulomb": 1.0, "c_roll": C_ROLL,
                                         "v_roll": 1e-3}
    with NativeSlave(default_fmus["omr_plant"]) as plant:
        y = replay(plant, u, T_S, ["phi1", "phi2", "phi3"], params)
    kernel = shooting.build_kernel(model, nominal, T_S, HELD_SMOOTHING)
    assert kernel.substeps == 10  # the FMU's h_max = 1 ms at 100 Hz
    truth = true_determined(model, true, TAU_COULOMB, C_ROLL)
    theta = np.array([truth[k] for k in UNKNOWNS])
    simulated = shooting.simulate_angles(kernel, theta, u, np.zeros(3))
    turned = np.abs(y[:n]).max()
    assert turned > 100  # rad: the motors turn
    assert np.max(np.abs(simulated - y[:n])) < 1e-9 * turned


@pytest.mark.slow
@pytest.mark.parametrize("pose", [False, True])
def test_the_compiled_sensitivities_are_casadis_own_jacobian(model, pose):
    """The refinement's Jacobians from the sensitivity kernels compiled to C (the default:
    a gcc run, hence slow) are CasADi's own Jacobian of the same segment (its virtual
    machine), to rounding, with and without the external pose's start states."""
    import casadi as ca

    from omr_codegen import shooting
    from omr_codegen.identify import HELD_SMOOTHING, UNKNOWNS, true_determined
    from omr_codegen.lower import plant_kernels, plant_rk4

    nominal = load_robot()
    kernels = plant_kernels(plant_rk4(model))
    truth = true_determined(model, dataclasses.replace(nominal, m=nominal.m * 1.1), TAU_COULOMB, C_ROLL)
    theta = ca.DM([truth[k] for k in UNKNOWNS])
    rng = np.random.default_rng(3)
    length, segments = 50, 3
    U = ca.DM(rng.uniform(-15, 15, (3, segments * (length - 1))))
    Z = ca.DM(rng.normal(0, 0.3, (6 if pose else 3, segments)))
    out = []
    for compiled in (False, True):
        kernel = shooting.build_kernel(model, nominal, T_S, HELD_SMOOTHING, kernels, compiled=compiled)
        f = shooting._segment_function(kernel, length, pose, True).map(segments)
        out.append([v.full() for v in f(Z, U, theta)])
    (Y_vm, J_vm), (Y_c, J_c) = out
    assert J_vm.shape == J_c.shape and np.abs(J_vm).max() > 1
    assert np.allclose(Y_c, Y_vm, rtol=1e-12, atol=1e-12 * np.abs(Y_vm).max())
    assert np.allclose(J_c, J_vm, rtol=1e-10, atol=1e-10 * np.abs(J_vm).max())


@pytest.mark.slow
def test_the_external_pose_fixes_r_over_n(default_fmus, model):
    """A wheel radius 3 % off the nominal's: r/n is not separable from the split of M(0)
    in the paper's layout, and an overhead camera's pose (1 mm, 2 mrad of white noise) fixes
    it: the nominal's r/n lies outside its interval, the wheel radius comes within 1 %, and
    n is held (r takes it). (This seed's true r/n lies 1.33 half-widths off, outside its
    95 % interval; seeds 5 and 6 give -0.10 and +0.53: one case cannot measure coverage, so
    this test does not ask it.)"""
    from omr_codegen.identify import true_determined

    nominal = load_robot()
    changes = {"r": nominal.r * 1.03, "m": nominal.m * 1.1, "b_0": nominal.b_0 * 0.7}
    true = dataclasses.replace(nominal, **changes)
    log = fmu_log(default_fmus["omr_plant"], nominal, changes, seconds=30.0, seed=4, voltage_noise=0.05,
                  pose_noise=(1e-3, 2e-3))
    result = identify(log, nominal, model)
    assert result.fitted[4] and "n" in result.held and "r" not in result.held
    truth = true_determined(model, true, TAU_COULOMB, C_ROLL)
    value, width = result.determined()["r/n"]
    print(f"r/n: fitted {value:.6g} +- {width:.3g}, true {truth['r/n']:.6g} ({value / truth['r/n'] - 1:+.3%}), "
          f"nominal {nominal.r / nominal.n:.6g}")
    assert abs(value - nominal.r / nominal.n) > width  # the nominal's r/n is refused: the test can fail
    assert width / value < 0.005
    assert abs(result.values["r"] / true.r - 1) < 0.01  # 3 % off before
    rn = result.practical["r_over_n_pose"]
    # the paper's layout: from the angles alone r/n rests on the Coriolis term with the split of M(0) held
    assert rn["angles_only_conditional"] and rn["narrowing"] > 1
    print(f"r/n: +- {width:.3g} with the pose (cluster-robust), Fisher {rn['half_width_95_fisher']:.3g}; "
          f"angles alone (split held) Fisher {rn['half_width_95_angles_only']:.3g}: {rn['narrowing']:.3g}-fold")
    text = result.robot_toml()
    assert "r/n with the external pose" in text and "the split of M(0) held" in text
    got_M, got_D = diagonals(model, result.robot)
    true_M, true_D = diagonals(model, true)
    assert np.all(np.abs(got_M / true_M - 1) < 0.05) and np.all(np.abs(got_D / true_D - 1) < 0.05)


@pytest.mark.slow
def test_a_bootstrap_of_the_segments_agrees_with_the_gauss_newton_intervals(default_fmus, model):
    """One case, a cluster bootstrap (the shooting segments resampled with replacement,
    every replicate refitted): for each fitted combination the bootstrap's standard
    deviation and the cluster-robust Gauss-Newton standard error agree within a factor of
    1.5 (with 40 replicates the bootstrap's own spread is uncertain by about 11 %)."""
    from omr_codegen.identify import UNKNOWNS, bootstrap

    nominal = load_robot()
    changes = {"m": nominal.m * 1.15, "b_0": nominal.b_0 * 1.5, "R_a": nominal.R_a * 1.25}
    log = fmu_log(default_fmus["omr_plant"], nominal, changes, seconds=30.0, seed=2, voltage_noise=0.05)
    result = identify(log, nominal, model)
    draws = bootstrap(log, result, 40, seed=7)
    tie = result.refinement.tie
    for j, name in enumerate(UNKNOWNS):
        if not result.fitted[j]:  # held: constant, or (p0/p2, the split of M(0)) tied to what moves
            moved = draws[:, j] - result.theta[j]
            assert np.allclose(moved, (draws - result.theta)[:, result.fitted] @ tie[j, tie.any(axis=0)]
                               if tie[j].any() else 0.0, atol=1e-12 * abs(result.theta[j]))
            continue
        spread = draws[:, j].std(ddof=1)
        gauss_newton = math.sqrt(result.covariance[j, j])
        print(f"{name}: bootstrap sd {spread:.4g}, Gauss-Newton se {gauss_newton:.4g}, ratio {spread / gauss_newton:.3f}")
        assert 1 / 1.5 < spread / gauss_newton < 1.5, (name, spread, gauss_newton)


#: The coverage check's seeds and log length (s): 50 robots, each its own multisine.
COVERAGE_SEEDS, COVERAGE_SECONDS = range(50), 30.0


@pytest.mark.slow
def test_the_intervals_cover_the_true_combinations_over_50_seeds(default_fmus, model):
    """Issue 21's validation: 50 robots that differ from the nominal (m, I_v, I_0 each
    +-20 %, b_0 x0.5-2, R_a +25 %, drawn per seed), 1024-count encoders, voltage noise
    (50 mV, white: the log keeps the commanded voltages), Coulomb friction and rolling
    resistance on. Each true identifiable combination lies inside its 95 % interval in at
    least 90 % of the seeds, and each diagonal entry of M(0) and D(0) is within 5 % in
    every one. The coverage figures are printed."""
    from collections import Counter

    from omr_codegen.identify import true_determined
    from omr_codegen.lower import plant_kernels, plant_rk4

    nominal = load_robot()
    kernels = plant_kernels(plant_rk4(model))
    inside, seen, worst = Counter(), Counter(), 0.0
    for seed in COVERAGE_SEEDS:
        rng = np.random.default_rng(seed)
        changes = {k: getattr(nominal, k) * rng.uniform(0.8, 1.2) for k in ("m", "I_v", "I_0")}
        changes.update(b_0=nominal.b_0 * 2 ** rng.uniform(-1, 1), R_a=nominal.R_a * 1.25)
        true = dataclasses.replace(nominal, **changes)
        log = fmu_log(default_fmus["omr_plant"], nominal, changes, seconds=COVERAGE_SECONDS, seed=100 + seed,
                      voltage_noise=0.05)
        result = identify(log, nominal, model, kernels=kernels)
        truth = true_determined(model, true, TAU_COULOMB, C_ROLL)
        for name, (value, width) in result.determined().items():
            seen[name] += 1
            inside[name] += abs(value - truth[name]) <= width
        got_M, got_D = diagonals(model, result.robot)
        true_M, true_D = diagonals(model, true)
        worst = max(worst, *np.abs(got_M / true_M - 1), *np.abs(got_D / true_D - 1))
        assert np.all(np.abs(got_M / true_M - 1) < 0.05) and np.all(np.abs(got_D / true_D - 1) < 0.05), seed
    rates = {name: inside[name] / seen[name] for name in seen}
    print("coverage of the 95 % intervals:", {k: f"{v:.0%}" for k, v in rates.items()},
          f"worst M(0)/D(0) diagonal error {worst:.2%}")
    assert set(seen) == {"M0[0]", "M0[2]", "p1/p2", "tau_coulomb/p2", "c_roll*m/p2"}
    assert all(seen[name] == len(COVERAGE_SEEDS) for name in seen)
    assert all(rate >= 0.9 for rate in rates.values()), rates


@pytest.mark.slow
def test_on_the_ssl_robot_the_external_pose_narrows_r_over_n(tmp_path):
    """The Small Size robot's layout determines r/n from the angles alone (through the
    Coriolis term, structurally); the external pose narrows its interval many-fold. Both
    fits cover the true r/n; the widths and their ratio are printed (docs/identify.md
    quotes them)."""
    from importlib import resources

    from omr_codegen.identify import true_determined
    from omr_codegen.pipeline import compile_fmus_for

    ssl = load_robot(resources.files("omr_codegen.data").joinpath("examples/ssl.toml"))
    model = derive(ssl)
    plant = compile_fmus_for(ssl, None, tmp_path, only=("omr_plant",))["omr_plant"]
    changes = {"r": ssl.r * 1.02, "m": ssl.m * 1.1, "b_0": ssl.b_0 * 1.5}
    true = dataclasses.replace(ssl, **changes)
    log = fmu_log(plant, ssl, changes, seconds=30.0, seed=5, voltage_noise=0.05, pose_noise=(1e-3, 2e-3))
    with_pose = identify(log, ssl, model)
    angles = identify(dataclasses.replace(log, pose=None), ssl, model)
    truth = true_determined(model, true, TAU_COULOMB, C_ROLL)["r/n"]
    (v_p, w_p), (v_a, w_a) = with_pose.determined()["r/n"], angles.determined()["r/n"]
    print(f"r/n: true {truth:.6g}; angles alone {v_a:.6g} +- {w_a:.3g} ({100 * w_a / v_a:.3g} %), with the pose "
          f"{v_p:.6g} +- {w_p:.3g} ({100 * w_p / v_p:.3g} %): {w_a / w_p:.3g}-fold narrower; Fisher from the same "
          f"fit's angles alone: {with_pose.practical['r_over_n_pose']['half_width_95_angles_only']:.3g}")
    assert angles.fitted[4] and with_pose.fitted[4]
    assert abs(v_p - truth) <= w_p and abs(v_a - truth) <= w_a
    assert w_a / w_p > 5
