"""The full report's wall time and each run's real-time factor (issue 5: target, the
whole report, 10 runs, in under 10 s), beside a pure NumPy/SciPy simulation of the same
closed loop (the NumPy POFC of tests/reference.py on eq. 1 integrated by solve_ivp,
sample by sample), measured in the same run.

Then the cache (issue 18): `report` and one `simulate` run, each in a fresh process, from
an empty cache (cold) and from a warm one, as ratios to the bare import time of sympy +
casadi + fmpy + numpy + matplotlib.pyplot measured in the same run, in wall-clock and
in CPU time (targets: report within 2.5x, simulate within 1.5x). The caches are temporary directories
(OMR_CODEGEN_CACHE), never the user's own.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from omr_codegen.model import derive  # noqa: E402
from omr_codegen.report import RUNS, make_report  # noqa: E402
from omr_codegen.scenarios import load_scenario  # noqa: E402
from omr_codegen.spec import load_controller, load_robot  # noqa: E402
from reference import PofcReference, eq1_rhs  # noqa: E402


def numpy_closed_loop(duration: float) -> float:
    """Wall time of the circle with the NumPy POFC and a SciPy plant (eq. 1)."""
    robot, controller = load_robot(), load_controller()
    g = controller.pofc
    ctrl = PofcReference(robot.L_0, g.Lambda, g.K_d, g.omega_o, g.order, controller.T_s, controller.u_max)
    ref = load_scenario("circle").reference
    state = np.array([0.8, 0.0, 0.0, 0.0, 0.0, 0.0])
    n = int(round(duration / controller.T_s))
    params = robot.as_dict()
    start = time.perf_counter()
    for k in range(n):
        t = k * controller.T_s
        q_d, _, _ = ref(t)
        u, _ = ctrl.step(state[:3], q_d)
        sol = solve_ivp(eq1_rhs(params, u), (t, t + controller.T_s), state, rtol=1e-8, atol=1e-10)
        state = sol.y[:, -1]
    return time.perf_counter() - start


def timed(argv: list[str], cache_dir: Path | None) -> tuple[float, float]:
    """Wall and CPU time (user + system, the process and its children) of ``argv`` in a
    fresh process, with OMR_CODEGEN_CACHE=``cache_dir``."""
    import resource

    env = {**os.environ, "OMR_CODEGEN_CACHE": str(cache_dir)} if cache_dir else dict(os.environ)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(argv, check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _median(runs: list[tuple[float, float]]) -> tuple[float, float]:
    return statistics.median(w for w, _ in runs), statistics.median(c for _, c in runs)


def cache_figures(tmp: Path, repeats: int = 3) -> float:
    """Print the cold- and warm-cache times of `report` and `simulate` (fresh processes)
    beside the bare imports, wall-clock and CPU time (the ratios in CPU time do not count
    the other processes' share of a loaded machine); returns the report's cold-cache
    wall time."""
    imports = _median([timed([sys.executable, "-c", "import sympy, casadi, fmpy, numpy, matplotlib.pyplot"], None)
                       for _ in range(repeats)])
    cli = [sys.executable, "-m", "omr_codegen"]
    simulate = [*cli, "simulate", "--scenario", "circle", "--controller", "pofc"]
    sim_cold = timed(simulate, tmp / "cache-simulate")
    sim_warm = _median([timed(simulate, tmp / "cache-simulate") for _ in range(repeats)])
    rep_cold = timed([*cli, "report", "--out", str(tmp / "cold")], tmp / "cache-report")
    rep_warm = _median([timed([*cli, "report", "--out", str(tmp / f"warm{i}")], tmp / "cache-report")
                        for i in range(repeats)])

    def figure(t: tuple[float, float], digits: int = 2) -> str:
        return (f"{t[0]:.2f} s = {t[0] / imports[0]:.{digits}f}x the imports (CPU {t[1]:.2f} s = "
                f"{t[1] / imports[1]:.{digits}f}x)")

    print(f"bare imports (sympy, casadi, fmpy, numpy, matplotlib.pyplot), fresh process: {imports[0]:.2f} s "
          f"(CPU {imports[1]:.2f} s; median of {repeats})")
    print(f"report, fresh process, warm cache: {figure(rep_warm)} (target <= 2.5x); cold cache: {figure(rep_cold, 1)}")
    print(f"simulate (circle, POFC, one run), fresh process, warm cache: {figure(sim_warm)} (target <= 1.5x); "
          f"cold cache: {figure(sim_cold, 1)}")
    return rep_cold[0]


def main() -> int:
    from omr_codegen import cache

    with tempfile.TemporaryDirectory() as tmp:
        cold = cache_figures(Path(tmp))
        start = time.perf_counter()
        sys.path.insert(0, str(ROOT / "tests"))
        from test_report import report_fmus

        with cache.use(False):  # the runs themselves are measured here, never taken from a cache
            result = make_report(derive(), load_robot(), load_controller(), *report_fmus(Path(tmp)),
                                 Path(tmp) / "warm")
        warm = time.perf_counter() - start
    robot_time = sum(result.robot_time.values())
    print(f"whole report, cold process, empty cache (imports, derivation, FMU builds, 10 runs, figures): {cold:.2f} s "
          f"(target < 10 s) for {robot_time:g} s of robot time")
    print(f"whole report, in a warm process (cache bypassed): {warm:.2f} s")
    for spec in RUNS:
        w, r = result.wall_time[spec.key], result.robot_time[spec.key]
        print(f"  {spec.label:<45} {r:5.0f} s robot time in {w:5.2f} s: {r / w:6,.0f}x real time")
    baseline_duration = 10.0
    base = numpy_closed_loop(baseline_duration)
    fmu_rtf = result.robot_time["circle_pofc"] / result.wall_time["circle_pofc"]
    print(f"NumPy/SciPy closed loop (circle, POFC, {baseline_duration:g} s): {baseline_duration / base:,.0f}x real time "
          f"-> the FMU loop is {fmu_rtf / (baseline_duration / base):,.0f}x faster; the report's "
          f"{robot_time:g} s would take about {robot_time / (baseline_duration / base):,.0f} s that way")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
