"""Real-time factor of the plant FMU on the paper's robot (issue 18: target >= 3,000x
real time), 60 s of robot time in the master's 10-ms steps at its 1 ms internal RK4
step, beside a SciPy integration of the same model (eq. 1) with the same held inputs,
measured in the same run.

The plant runs open loop on a sweep of voltages, as eq. 1 alone (the plant's defaults)
and with the circle scenario's Coulomb friction and rolling resistance, through two call
paths: the native master's C calls (native_master.replay: what a co-simulation costs
now) and FMPy's ctypes calls from Python, one fmi2SetReal and one fmi2DoStep a step (the
FMPy master's path). Each figure is the median of REPEAT runs, as wall-clock and as
CPU-time real-time factors: this 2-core machine is shared, and the CPU time is the one
that does not count the other processes' share.

Given plant FMUs of the same robot on the command line (e.g. an older commit's, built
there), it times each through the native master's C calls in the same run too, beside
the current one:

    .venv/bin/python benchmarks/bench_plant_rtf.py [OTHER_PLANT.fmu ...]
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from omr_codegen.cosim import Slave, _Port  # noqa: E402
from omr_codegen.native_master import NativeSlave, replay  # noqa: E402
from omr_codegen.pipeline import build_fmus_for  # noqa: E402
from omr_codegen.scenarios import load_scenario  # noqa: E402
from omr_codegen.spec import load_controller, load_robot  # noqa: E402
from reference import eq1_rhs  # noqa: E402

DURATION = 60.0
STEP = 0.01
REPEAT = 7
TARGET = 3000.0


def voltages(t: float) -> list[float]:
    return [10 * np.sin(0.5 * t), -6 * np.cos(0.7 * t), 3.0]


def timed(fn) -> tuple[float, float]:
    """(wall, CPU) seconds of one call of ``fn``."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def factors(fn) -> tuple[float, float]:
    """Median wall-clock and CPU-time real-time factors of REPEAT calls (after one to warm up)."""
    fn()  # warm
    runs = [timed(fn) for _ in range(REPEAT)]
    return (DURATION / statistics.median(w for w, _ in runs), DURATION / statistics.median(c for _, c in runs))


def main(others: list[Path]) -> int:
    built = build_fmus_for(load_robot(), load_controller(), ROOT / "build" / "fmu")
    n = int(round(DURATION / STEP))
    inputs = np.array([voltages(k * STEP) for k in range(n)])
    circle = load_scenario("circle").plant
    effects = {"tau_coulomb": circle["tau_coulomb"], "omega_coulomb": circle["omega_coulomb"],
               "c_roll": circle["c_roll"], "v_roll": circle["v_roll"]}
    cases = {"eq. 1 (the plant's defaults)": {"h_max": 1e-3},
             "with the circle's Coulomb friction and rolling resistance": {"h_max": 1e-3, **effects}}
    results, finals = {}, {}
    for case, params in cases.items():
        with NativeSlave(built.fmus["omr_plant"]) as plant:
            state = {"y": None}

            def native() -> None:
                state["y"] = replay(plant, inputs, STEP, ["x", "y", "theta"], params, reset=state["y"] is not None)

            results[case, "native"] = factors(native)
            finals[case, "native"] = state["y"][-1]
        for other in others:
            with NativeSlave(other) as plant:
                ran = []

                def older() -> None:
                    replay(plant, inputs, STEP, ["x"], params, reset=bool(ran))
                    ran.append(True)

                results[case, other] = factors(older)
        with Slave(built.fmus["omr_plant"]) as plant:
            port = _Port(plant, ["u1", "u2", "u3"])  # the FMPy master's call path
            do_step, component = plant.fmu.fmi2DoStep, plant.fmu.component

            def fmpy() -> None:
                plant.fmu.reset()
                plant.initialize(params)
                for k in range(n):
                    port.set(inputs[k])
                    do_step(component, k * STEP, STEP, 1)

            results[case, "fmpy"] = factors(fmpy)
            finals[case, "fmpy"] = np.array(plant.get(["x", "y", "theta"]))

    robot = load_robot().as_dict()

    def scipy_eq1() -> None:
        state = np.zeros(6)
        for k in range(n):
            t = k * STEP
            state = solve_ivp(eq1_rhs(robot, inputs[k]), (t, t + STEP), state, rtol=1e-8, atol=1e-10).y[:, -1]
        finals["scipy"] = state

    scipy_wall, scipy_cpu = timed(scipy_eq1)

    print(f"plant FMU, paper robot, RK4 at h = 1 ms, {DURATION:.0f} s in {STEP * 1e3:.0f}-ms steps "
          f"(median of {REPEAT}; real-time factor wall / CPU):")
    for case in cases:
        nw, nc = results[case, "native"]
        fw, fc = results[case, "fmpy"]
        print(f"  {case}:")
        print(f"    native master's C calls:  {nw:7,.0f}x / {nc:7,.0f}x  (target >= {TARGET:,.0f}x: "
              f"{'met' if nc >= TARGET else 'NOT met'} in CPU time)")
        print(f"    FMPy's ctypes calls:      {fw:7,.0f}x / {fc:7,.0f}x")
        for other in others:
            ow, oc = results[case, other]
            print(f"    {other} (native):  {ow:7,.0f}x / {oc:7,.0f}x  (the current plant: {nc / oc:.2f}x it in CPU time)")
        assert np.array_equal(finals[case, "native"], finals[case, "fmpy"])  # the same bits either way
    print(f"SciPy solve_ivp (RK45, rtol 1e-8) of eq. 1, same inputs: {DURATION / scipy_wall:,.0f}x / "
          f"{DURATION / scipy_cpu:,.0f}x")
    eq1 = next(iter(cases))
    print(f"ratio: the FMU (eq. 1, native, CPU) is {results[eq1, 'native'][1] / (DURATION / scipy_cpu):,.0f}x SciPy; "
          f"final pose differs from SciPy's by {np.max(np.abs(finals[eq1, 'native'] - finals['scipy'][:3])):.2e} m/rad")
    return 0


if __name__ == "__main__":
    raise SystemExit(main([Path(a) for a in sys.argv[1:]]))
