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


def test_the_split_plant_step_is_the_rk4_step(model):
    """The plant FMU runs RK4 as a parameter-only part, once per FMU step, and the rest
    per substep (lower.plant_kernels); together they must be the RK4 step, at states,
    voltages (some beyond u_max and inside the dead band), parameters, payload flags
    and substeps drawn at random."""
    from omr_codegen.lower import plant_kernels, plant_parameters, plant_rk4, plant_start_values

    rk4 = plant_rk4(model)
    split = plant_kernels(rk4)
    assert split.constants.n_in() == 3 and split.step.n_in() == 3  # (p, payload_on, h) and (x, u, c)
    assert split.step.n_instructions() < rk4.n_instructions()  # something was hoisted out of the substep
    rng = np.random.default_rng(7)
    names = plant_parameters(3)
    base = {**plant_start_values(load_robot()), "tau_coulomb": 0.004, "omega_coulomb": 1.0, "c_roll": 0.02,
            "v_roll": 1e-3, "payload_mass": 2.0, "payload_inertia": 0.05, "u_max": 12.0, "u_deadband": 0.3}
    worst = 0.0
    for i in range(200):
        p = np.array([base.get(n, 0.1) for n in names]) * rng.uniform(0.8, 1.2, len(names))
        x = rng.normal(size=9) * [1, 1, 3, 1, 1, 2, 50, 50, 50]
        u = rng.uniform(-15, 15, 3)
        flag, h = float(i % 2), rng.uniform(1e-4, 2e-3)
        want = rk4(x, u, p, flag, h).full()
        got = split.step(x, u, split.constants(p, flag, h)).full()
        worst = max(worst, float(np.max(np.abs(got - want) / (1 + np.abs(want)))))
    assert worst < 1e-13
