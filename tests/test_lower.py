"""Lowering: the exact ZOH observer against the continuous one, and the kernels'
structure (only L_0 of the robot enters POFC)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from omr_codegen.lower import discrete_observers, zoh
from omr_codegen.pipeline import lowered_for
from omr_codegen.spec import load_controller, load_robot
from reference import observer_matrices, zoh as zoh_scipy


def test_zoh_matches_scipy_expm():
    controller = load_controller()
    for j, obs in enumerate(discrete_observers(controller)):
        F, G, lam = observer_matrices(2, controller.pofc.omega_o[j], controller.pofc.Lambda[j])
        Phi, Gam = zoh_scipy(F, G, controller.T_s)
        assert np.allclose(obs.Phi, Phi, rtol=1e-13, atol=1e-13)
        assert np.allclose(obs.Gamma_e, Gam[:, 0], rtol=1e-12, atol=1e-12)
        assert np.allclose(obs.Gamma_tau, Gam[:, 1], rtol=1e-13, atol=1e-13)
        assert list(obs.gains) == lam


def discrete_vs_continuous(T_s: float) -> float:
    """Max error of the discrete observer against the continuous one over 2 s."""
    controller = dataclasses.replace(load_controller(), T_s=T_s)
    obs = discrete_observers(controller)[0]
    F, G, _ = observer_matrices(2, controller.pofc.omega_o[0], controller.pofc.Lambda[0])
    e = lambda t: 0.1 * np.sin(3 * t) + 0.05 * t  # noqa: E731
    tau = lambda t: np.cos(2 * t)  # noqa: E731
    n = int(round(2.0 / T_s))
    sol = solve_ivp(lambda t, x: F @ x + G @ [e(t), tau(t)], (0, n * T_s), np.zeros(4),
                    t_eval=np.arange(n + 1) * T_s, rtol=1e-11, atol=1e-12, method="DOP853")
    x = np.zeros(4)
    err = 0.0
    Phi, Ge, Gt = np.array(obs.Phi), np.array(obs.Gamma_e), np.array(obs.Gamma_tau)
    for k in range(n):
        x = Phi @ x + Ge * e(k * T_s) + Gt * tau(k * T_s)
        err = max(err, float(np.max(np.abs(x - sol.y[:, k + 1]) / (np.max(np.abs(sol.y), axis=1) + 1e-12))))
    return err


def test_discrete_observer_converges_to_the_continuous_one_as_Ts_shrinks():
    errors = [discrete_vs_continuous(ts) for ts in (0.01, 0.005, 0.0025)]
    assert errors[0] > errors[1] > errors[2]
    # A zero-order hold of smooth inputs is first-order accurate: halving T_s halves the error.
    assert 1.6 < errors[0] / errors[1] < 2.4 and 1.6 < errors[1] / errors[2] < 2.4
    assert errors[-1] < 0.05


def test_pofc_uses_only_L0():
    """Changing every robot parameter but L_0 leaves the POFC kernel unchanged."""
    robot, controller = load_robot(), load_controller()
    other = dataclasses.replace(robot, m=105.0, I_v=3.0, r=0.05, I_0=1e-4, k_t=0.05, k_b=0.05, n=100.0,
                                b_0=1e-3, R_a=1.0)
    x = np.linspace(-1, 1, 12)
    def pofc_step(r, c):
        return lowered_for(r, c).pofc

    a = pofc_step(robot, controller)(x, [0.1, 0.2, 0.3], [0.0, 0.1, 0.0])
    b = pofc_step(other, controller)(x, [0.1, 0.2, 0.3], [0.0, 0.1, 0.0])
    assert all(np.array_equal(np.array(u), np.array(v)) for u, v in zip(a, b))
    c = pofc_step(dataclasses.replace(robot, L_0=0.3), controller)(x, [0.1, 0.2, 0.3], [0.0, 0.1, 0.0])
    assert not np.array_equal(np.array(a[0]), np.array(c[0]))


def test_zoh_of_a_known_system():
    """x' = -a x + v: Phi = exp(-a T), Gamma = (1 - exp(-a T)) / a."""
    import sympy as sp

    Phi, Gam = zoh(sp.Matrix([[-2]]), sp.Matrix([[1]]), 0.1)
    assert Phi[0][0] == pytest.approx(np.exp(-0.2), rel=1e-15)
    assert Gam[0][0] == pytest.approx((1 - np.exp(-0.2)) / 2, rel=1e-15)


def _plant_points(n: int, seed: int = 7):
    """Random plant states, voltages (some beyond u_max and inside the dead band),
    parameters (every effect on), payload flags and substeps."""
    from omr_codegen.lower import plant_parameters, plant_start_values

    rng = np.random.default_rng(seed)
    names = plant_parameters(3)
    base = {**plant_start_values(load_robot()), "tau_coulomb": 0.004, "omega_coulomb": 1.0, "c_roll": 0.02,
            "v_roll": 1e-3, "payload_mass": 2.0, "payload_inertia": 0.05, "u_max": 12.0, "u_deadband": 0.3,
            "drive_gain": 1.0}
    for i in range(n):
        p = np.array([base.get(name, 0.1) for name in names]) * rng.uniform(0.8, 1.2, len(names))
        x = rng.normal(size=9) * [1, 1, 3, 1, 1, 2, 50, 50, 50]
        yield x, rng.uniform(-15, 15, 3), p, float(i % 2), rng.uniform(1e-4, 2e-3)


def _relative(got, want) -> float:
    got, want = np.asarray(got), np.asarray(want)
    return float(np.max(np.abs(got - want) / (1 + np.abs(want))))


def test_the_split_plant_step_is_the_rk4_step(model):
    """The plant FMU runs RK4 as a parameter-only part (once per run), a part of the held
    voltages (once per FMU step) and the rest per substep (lower.plant_kernels);
    together they must be the RK4 step, at random points."""
    from omr_codegen.lower import plant_kernels, plant_rk4

    rk4 = plant_rk4(model)
    split = plant_kernels(rk4)
    assert [f.n_in() for f in (split.constants, split.inputs, split.step)] == [3, 2, 2]  # (p, on, h), (u, c), (x, d)
    assert split.step.n_instructions() < rk4.n_instructions()  # something was hoisted out of the substep
    worst = 0.0
    for x, u, p, flag, h in _plant_points(200):
        got = split.step(x, split.inputs(u, split.constants(p, flag, h)))
        worst = max(worst, _relative(got, rk4(x, u, p, flag, h)))
    assert worst < 1e-13


def test_the_small_turn_step_is_the_trig_step_and_says_where_it_is_not(model):
    """The substep the plant FMU takes first turns each RK4 stage's heading from the
    step's sine and cosine by a series (plant_rk4(turn="small")): at random points (every
    turn small) it is the step with the C library's sine and cosine in every stage to
    rounding, split as it is unsplit, and says it holds; spinning at 2000 rad/s over a
    1-ms substep (turns of 1 to 2 rad) it says it does not, and its numbers are off there
    (so the FMU must take the other step)."""
    from omr_codegen.lower import SMALL_TURN, plant_kernels, plant_rk4

    trig, small = plant_rk4(model), plant_rk4(model, turn="small")
    split = plant_kernels(trig, small)
    worst = 0.0
    for x, u, p, flag, h in _plant_points(200, seed=11):
        d = split.inputs(u, split.constants(p, flag, h))
        sc = [np.sin(x[2]), np.cos(x[2])]
        got, holds = split.step_small(x, d, sc)
        unsplit, unsplit_holds = small(x, u, p, flag, h, sc)
        assert float(holds) == float(unsplit_holds) == 1.0
        assert _relative(got, unsplit) < 1e-13
        worst = max(worst, _relative(got, split.step(x, d)))
    assert worst < 1e-13
    x, u, p, flag, _ = next(_plant_points(1, seed=12))
    x[5] = 2000.0
    h = 1e-3
    assert h / 2 * x[5] > SMALL_TURN
    d = split.inputs(u, split.constants(p, flag, h))
    got, holds = split.step_small(x, d, [np.sin(x[2]), np.cos(x[2])])
    assert float(holds) == 0.0
    assert _relative(got, split.step(x, d)) > 1e-9
    import casadi as ca

    def count(f, op):
        return sum(f.instruction_id(k) == op for k in range(f.n_instructions()))

    for op in (ca.OP_SIN, ca.OP_COS):  # the step's sine and cosine given, instead of four of each
        assert count(split.step_small, op) == 0 and count(split.step, op) == 4
    with pytest.raises(ValueError, match="turn"):
        plant_rk4(model, turn="cordic")


def test_the_factored_plant_is_the_direct_one(model):
    """The factored right-hand side (M(0)^-1 multiplied into every parametric matrix)
    is the direct one (M(0) a = rhs solved) to rounding, and its substep does far less
    work once the parametric part is hoisted."""
    from omr_codegen.lower import plant_kernels, plant_rk4

    factored, direct = plant_rk4(model), plant_rk4(model, form="direct")
    worst = max(_relative(factored(*point), direct(*point)) for point in _plant_points(200, seed=8))
    assert worst < 1e-13
    assert plant_kernels(factored).step.n_instructions() < 0.7 * plant_kernels(direct).step.n_instructions()
    with pytest.raises(ValueError, match="form"):
        plant_rk4(model, form="implicit")


def test_the_eq1_substep_is_the_substep_with_the_effects_off(model):
    """``step_eq1`` (taken by the FMU when tau_coulomb = c_roll = 0) gives the very
    numbers of ``step`` there, without a square root; with either effect on it is
    another function (it left those terms out)."""
    from omr_codegen.lower import plant_kernels, plant_parameters, plant_rk4

    split = plant_kernels(plant_rk4(model), plant_rk4(model, turn="small"))
    names = plant_parameters(3)
    off = [names.index("tau_coulomb"), names.index("c_roll")]
    for x, u, p, flag, h in _plant_points(100, seed=9):
        p_off = p.copy()
        p_off[off] = 0.0
        d = split.inputs(u, split.constants(p_off, flag, h))
        assert np.array_equal(split.step_eq1(x, d).full(), split.step(x, d).full())
        sc = [np.sin(x[2]), np.cos(x[2])]
        assert np.array_equal(split.step_eq1_small(x, d, sc)[0].full(), split.step_small(x, d, sc)[0].full())
        d_on = split.inputs(u, split.constants(p, flag, h))
        assert _relative(split.step_eq1(x, d_on), split.step(x, d_on)) > 1e-12
    import casadi as ca

    for step, eq1 in ((split.step, split.step_eq1), (split.step_small, split.step_eq1_small)):
        eq1_ops = {eq1.instruction_id(k) for k in range(eq1.n_instructions())}
        step_ops = {step.instruction_id(k) for k in range(step.n_instructions())}
        assert ca.OP_SQRT in step_ops and ca.OP_SQRT not in eq1_ops


def test_the_factored_plant_tracks_todays_plant_on_the_circle(model):
    """Accuracy unchanged: RAC (exact velocities) drives the circle's 30 s with its
    Coulomb friction and rolling resistance, once on the FMU's kernels (factored, split)
    and once on the direct plant the FMU ran before (M(0) a = rhs solved in every
    stage): the poses and velocities agree to 1e-12 at every sample."""
    from omr_codegen.lower import plant_kernels, plant_parameters, plant_rk4, plant_start_values
    from omr_codegen.scenarios import load_scenario

    robot, controller = load_robot(), load_controller()
    scenario = load_scenario("circle")
    rac = lowered_for(robot, controller).rac
    values = {**plant_start_values(robot), "tau_coulomb": 0.0, "omega_coulomb": 1.0, "c_roll": 0.0, "v_roll": 1e-3,
              "payload_mass": 0.0, "payload_inertia": 0.0, "u_max": controller.u_max, "u_deadband": 0.0, "drive_gain": 1.0,
              **scenario.plant}
    assert values["tau_coulomb"] > 0 and values["c_roll"] > 0  # the effects' kernel, not eq. 1's
    p = [values[name] for name in plant_parameters(3)]
    n, substeps = int(round(scenario.duration / controller.T_s)), 10
    h = controller.T_s / substeps
    t = np.arange(n) * controller.T_s
    q_d, dq_d, ddq_d = scenario.reference(t)
    split, direct = plant_kernels(plant_rk4(model)), plant_rk4(model, form="direct")
    c = split.constants(p, 0.0, h)
    x0 = np.array([scenario.initial["x0"], scenario.initial["y0"], scenario.initial["theta0"], 0, 0, 0, 0, 0, 0])
    runs = []
    for fast in (True, False):
        x, record = x0.copy(), []
        for k in range(n):
            record.append(x[:6].copy())
            u = rac(x[:3], x[3:6], q_d[:, k], dq_d[:, k], ddq_d[:, k])
            d = split.inputs(u, c)
            for _ in range(substeps):
                x = (split.step(x, d) if fast else direct(x, u, p, 0.0, h)).full().ravel()
        runs.append(np.array(record))
    fast, slow = runs
    print(f"largest difference: {np.max(np.abs(fast - slow)):.2e}")
    assert np.max(np.abs(fast[:, :3] - slow[:, :3])) < 1e-12
    assert np.max(np.abs(fast[:, 3:] - slow[:, 3:])) < 1e-12
    assert np.ptp(fast[:, 0]) > 1.5 and np.ptp(fast[:, 1]) > 1.5  # it did go round (0.8 m radius)
