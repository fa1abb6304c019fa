"""ns per omr_pofc_step at -O2 over 1e6 steps, against the NumPy reference step and
the CasADi Function called from Python, measured in the same run (issue 3); the step
with a non-unit input gain against the paper's b_hat = 1 (issue 17: <= 1.1x).

Targets: <= 70 ns per step, >= 1000x the NumPy step. Also prints .text sizes. This
machine is shared, so each figure is the median of REPEATS runs, with the best beside it.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from omr_codegen import design  # noqa: E402
from omr_codegen.model import derive  # noqa: E402
from omr_codegen.pipeline import generate_for, lowered_for  # noqa: E402
from omr_codegen.spec import load_controller, load_robot  # noqa: E402
from reference import PofcReference  # noqa: E402

GENERATED = ROOT / "generated" / "controller"
EXAMPLES = ROOT / "src" / "omr_codegen" / "data" / "examples"
STEPS = 1_000_000
REPEATS = 7

DRIVER = r"""
#include <stdio.h>
#include <math.h>
#include <time.h>
#include "omr_pofc.h"
#include "omr_rac.h"

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

int main(void) {
    omr_pofc c;
    omr_rac r;
    omr_real q[3], q_d[3], u[OMR_POFC_NU], z[3] = {0.0, 0.0, 0.0};
    double acc = 0.0, t0, t1, t2;
    long k, n = %(steps)d;
    omr_pofc_init(&c);
    omr_rac_init(&r);
    t0 = now();
    for (k = 0; k < n; ++k) {
        double t = 0.01 * (double)(k %% 3000);
        q_d[0] = 0.8 * cos(0.2 * t); q_d[1] = 0.8 * sin(0.2 * t); q_d[2] = 0.35 * t;
        q[0] = q_d[0] + 1e-3; q[1] = q_d[1] - 1e-3; q[2] = q_d[2] + 2e-3;
        omr_pofc_step(&c, q, q_d, u);
        acc += u[0];
    }
    t1 = now();
    for (k = 0; k < n; ++k) {
        double t = 0.01 * (double)(k %% 3000);
        q_d[0] = 0.8 * cos(0.2 * t); q_d[1] = 0.8 * sin(0.2 * t); q_d[2] = 0.35 * t;
        q[0] = q_d[0] + 1e-3; q[1] = q_d[1] - 1e-3; q[2] = q_d[2] + 2e-3;
        acc += q[0] + q[1] + q[2];
    }
    t2 = now();
    for (k = 0; k < n; ++k) {
        q[2] = 1e-6 * (double)k;
        omr_rac_step(&r, q, z, z, z, z, u);
        acc += u[0];
    }
    printf("%%.6f %%.6f %%.6f %%g\n", t1 - t0, t2 - t1, now() - t2, acc);
    return 0;
}
"""


def step_times(source: Path, tmp: Path) -> list[list[float]]:
    """REPEATS runs of the driver against the controller C in ``source``: seconds of the
    POFC loop, the input-only loop, and the RAC loop."""
    exe = tmp / "bench"
    (tmp / "bench.c").write_text(DRIVER % {"steps": STEPS})
    subprocess.run(["gcc", "-std=c99", "-O2", "-D_POSIX_C_SOURCE=199309L", f"-I{source}",
                    "-o", str(exe), str(tmp / "bench.c"), str(source / "omr_pofc.c"),
                    str(source / "omr_rac.c"), "-lm"], check=True)
    return [[float(v) for v in subprocess.run([str(exe)], capture_output=True, text=True,
                                              check=True).stdout.split()[:3]] for _ in range(REPEATS)]


def main() -> int:
    robot, controller = load_robot(), load_controller()
    matched = design.resolve_controller(derive(robot), robot, controller.with_pofc(input_gain="matched", b_hat=None))
    with tempfile.TemporaryDirectory() as tmp:
        four = Path(tmp) / "ssl"
        generate_for(load_robot(EXAMPLES / "ssl.toml"), None, four)  # the SSL robot's designed gains
        gain = Path(tmp) / "matched"
        generate_for(robot, matched, gain)  # the paper robot with a non-unit input gain
        # interleave the builds' repeats so machine load hits them alike
        runs, runs4, runs_b = [], [], []
        for d in ("a", "b", "c"):
            (Path(tmp) / d).mkdir()
        for _ in range(2):
            runs += step_times(GENERATED, Path(tmp) / "a")
            runs4 += step_times(four / "controller", Path(tmp) / "b")
            runs_b += step_times(gain / "controller", Path(tmp) / "c")
        for name in ("omr_pofc", "omr_rac"):
            subprocess.run(["gcc", "-std=c99", "-O2", "-c", str(GENERATED / f"{name}.c"), "-o",
                            str(Path(tmp) / f"{name}.o")], check=True)
        sizes = subprocess.run(["size", str(Path(tmp) / "omr_pofc.o"), str(Path(tmp) / "omr_rac.o")],
                               capture_output=True, text=True, check=True).stdout
    pofc_runs = sorted((loop - inputs) / STEPS * 1e9 for loop, inputs, _ in runs)
    pofc4_runs = sorted((loop - inputs) / STEPS * 1e9 for loop, inputs, _ in runs4)
    c4_ns = statistics.median(pofc4_runs)
    b_runs = sorted((loop - inputs) / STEPS * 1e9 for loop, inputs, _ in runs_b)
    cb_ns = statistics.median(b_runs)
    rac_runs = sorted(rac / STEPS * 1e9 for _, _, rac in runs)
    c_ns, rac_ns = statistics.median(pofc_runs), statistics.median(rac_runs)

    g = controller.pofc
    ref = PofcReference(robot.L_0, g.Lambda, g.K_d, g.omega_o, g.order, controller.T_s, controller.u_max)
    n_py = 10_000
    q, q_d = np.array([0.801, -0.001, 0.002]), np.array([0.8, 0.0, 0.0])
    fn = lowered_for(robot, controller).pofc
    x = np.zeros(3 * (g.order + 2))

    def per_call(call) -> float:
        start = time.perf_counter()
        for _ in range(n_py):
            call()
        return (time.perf_counter() - start) / n_py * 1e9

    numpy_ns = statistics.median(per_call(lambda: ref.step(q, q_d)) for _ in range(3))
    casadi_ns = statistics.median(per_call(lambda: fn(x, q, q_d)) for _ in range(3))

    print(f"omr_pofc_step (C, -O2, {STEPS:.0e} steps): {c_ns:8.1f} ns/step   (target <= 70 ns; "
          f"median of {2 * REPEATS}, best {pofc_runs[0]:.1f})")
    print(f"omr_pofc_step, 4 wheels (ssl example)  : {c4_ns:8.1f} ns/step   -> {c4_ns / c_ns:.2f}x the 3-wheel step "
          f"(target <= 1.3x; best {pofc4_runs[0]:.1f})")
    print(f"omr_pofc_step, b_hat {list(matched.pofc.b_hat)}: {cb_ns:8.1f} ns/step   -> {cb_ns / c_ns:.2f}x the b_hat = 1 "
          f"step (target <= 1.1x; best {b_runs[0]:.1f})")
    print(f"omr_rac_step  (C, -O2, {STEPS:.0e} steps): {rac_ns:8.1f} ns/step   (best {rac_runs[0]:.1f})")
    print(f"NumPy reference step                : {numpy_ns:8.0f} ns/step   -> C is {numpy_ns / c_ns:,.0f}x faster "
          "(target >= 1000x)")
    print(f"CasADi Function from Python         : {casadi_ns:8.0f} ns/step   -> C is {casadi_ns / c_ns:,.0f}x faster")
    print("object sizes (size, -O2):")
    print(sizes.rstrip())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
