"""The cost of a controller step on a Cortex-M, measured in one run (issue 12).

For POFC and RAC, double and single precision, on the Cortex-M4F (single-precision
FPU) and the Cortex-M0+ (no FPU): instructions per step (worst and median over a
recorded closed-loop input sequence, executed in the Unicorn emulator), the
controller object's .text/.data/.bss (arm-none-eabi-size; .text includes read-only
data, not the newlib functions it calls), and the deepest stack of any step (painted
and scanned in the emulator: libm included). Beside each, the plain CasADi export of
the same law (no input checks, no API), compiled with the same flags into the same
image.

The input sequence is the circle's closed loop (POFC on the plant kernel, in C),
extended to an hour (360,000 samples; the heading turns 200 times). The single POFC
and RAC rows on the M4F, whose targets the issue sets, take the whole hour; the other
rows take its first --steps samples (default 3000, the paper's 30 s: the soft-float
rows run about 100 times slower in the emulator). RAC replays the same sequence with
the plant's velocities. Instruction counts are a lower bound on cycles: the emulator
has no wait states, no pipeline, no FPU or divide latencies.

    .venv/bin/python benchmarks/bench_arm.py [--steps N] [--hour-steps N]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import closed_loop  # noqa: E402
from omr_codegen import design, target  # noqa: E402
from omr_codegen.certificate import certify_inputs  # noqa: E402
from omr_codegen.pipeline import generate_for  # noqa: E402
from omr_codegen.model import derive  # noqa: E402
from omr_codegen.lower import pofc_step, rac_step  # noqa: E402
from omr_codegen.scenarios import load_scenario  # noqa: E402
from omr_codegen.spec import load_controller, load_robot  # noqa: E402

CPUS = ("cortex-m4f", "cortex-m0plus")
TARGET_INSTRUCTIONS, TARGET_TEXT, TARGET_STACK, TARGET_RATIO = 1000, 3 * 1024, 512, 1.5


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="samples for the rows other than M4F single")
    parser.add_argument("--hour-steps", type=int, default=360_000, help="samples for the M4F single rows")
    args = parser.parse_args()
    missing = target.toolchain_missing()
    if missing:
        print(f"bench_arm: {missing}", file=sys.stderr)
        return 2
    robot, controller, scenario = load_robot(), load_controller(), load_scenario("circle")
    nx = 3 * (controller.pofc.order + 2)
    rows = [("controller", "precision", "core", "steps", "instr worst", "instr median", ".text", ".data", ".bss",
             "stack (B)", "worst / bare")]
    checks: list[str] = []
    with tempfile.TemporaryDirectory(prefix="omr-bench-arm-") as tmp:
        work = Path(tmp)
        for prec in ("double", "single"):
            gen = work / prec
            generate_for(robot, controller, gen, precision=prec)
            tree = gen / "controller"
            exe = closed_loop.build(tree, work / f"loop-{prec}")
            rec = closed_loop.run(exe, robot, controller, scenario, args.hour_steps * controller.T_s,
                                  work / f"loop-{prec}")
            for cpu in CPUS:
                n = args.hour_steps if (prec, cpu) == ("single", "cortex-m4f") else min(args.steps, args.hour_steps)
                bases = (target.baseline_object(pofc_step(derive(robot), robot, controller, name="casadi_pofc", precision=prec),
                                                prec, cpu, work / f"base-{prec}-{cpu}"),
                         target.baseline_object(rac_step(derive(robot), robot, controller, name="casadi_rac"), prec, cpu,
                                                work / f"base-{prec}-{cpu}"))
                build = target.cross_build(tree, work / f"arm-{prec}", cpu, bases)
                base_sizes = target.object_sizes(list(bases))
                emu = target.Emulator(build.elf, cpu)
                q, q_d, dq, dq_d, ddq_d = rec.q[:n], rec.q_d[:n], rec.x[:n, 3:], rec.dq_d[:n], rec.ddq_d[:n]
                runs = [
                    ("POFC", "omr_pofc.o", target.measure_pofc(emu, q, q_d, prec, nx),
                     "casadi_pofc.o", target.measure_kernel(emu, "casadi_pofc", [None, q, q_d], 3, prec,
                                                            state=(0, 1, nx))),
                    ("RAC", "omr_rac.o", target.measure_rac(emu, q, dq, q_d, dq_d, ddq_d, prec),
                     "casadi_rac.o", target.measure_kernel(emu, "casadi_rac", [q, dq, q_d, dq_d, ddq_d], 1, prec)),
                ]
                for name, obj, api, base_obj, bare in runs:
                    ratio = api.instructions.max() / bare.instructions.max()
                    for label, m, sizes, r in ((name, api, build.sizes[obj], f"{ratio:.2f}"),
                                               (f"{name} bare CasADi", bare, base_sizes[base_obj], "")):
                        rows.append((label, prec, cpu, f"{n}", f"{m.instructions.max()}",
                                     f"{np.median(m.instructions):.0f}", *(f"{v}" for v in sizes), f"{m.stack}", r))
                    if (name, prec, cpu) == ("POFC", "single", "cortex-m4f"):
                        checks += [
                            _check("instructions per step, worst", api.instructions.max(), TARGET_INSTRUCTIONS),
                            _check(".text of omr_pofc.o (bytes)", build.sizes[obj][0], TARGET_TEXT),
                            _check("stack of omr_pofc_step (bytes)", api.stack, TARGET_STACK),
                            _check("worst step / worst bare CasADi step", round(ratio, 3), TARGET_RATIO),
                        ]
                        worst = int(api.instructions.max())
        # The same POFC with a non-unit input gain (the paper robot's matched b_hat): only the
        # observer's input column and the law's scale change, so its cost must stay within 1.1x.
        matched = design.resolve_controller(derive(robot), robot, controller.with_pofc(input_gain="matched",
                                                                                        b_hat=None))
        gen = work / "matched"
        generate_for(robot, matched, gen, precision="single")
        exe = closed_loop.build(gen / "controller", work / "loop-matched")
        rec = closed_loop.run(exe, robot, matched, scenario, args.hour_steps * controller.T_s, work / "loop-matched")
        build = target.cross_build(gen / "controller", work / "arm-matched", "cortex-m4f", ())
        emu = target.Emulator(build.elf, "cortex-m4f")
        api = target.measure_pofc(emu, rec.q[:args.hour_steps], rec.q_d[:args.hour_steps], "single", nx)
        rows.append((f"POFC, b_hat {list(matched.pofc.b_hat)}", "single", "cortex-m4f", f"{args.hour_steps}",
                     f"{api.instructions.max()}", f"{np.median(api.instructions):.0f}",
                     *(f"{v}" for v in build.sizes["omr_pofc.o"]), f"{api.stack}", ""))
        checks.append(_check("worst step with a non-unit input gain / with b_hat = 1",
                             round(api.instructions.max() / worst, 3), 1.1))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(c.rjust(w) if i >= 3 else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip())
    print()
    print(f"Targets, single-precision POFC on the Cortex-M4F, worst over {args.hour_steps} samples:")
    for line in checks:
        print(f"  {line}")
    print()
    print("Per 10 ms sample (instructions are a lower bound on cycles):")
    print(f"  168 MHz Cortex-M4F: {worst} instructions >= {worst / 168e6 * 1e6:.2f} us, "
          f"at least {100 * worst / 168e6 / controller.T_s:.3f} % of the period")
    for cpu_row in rows[1:]:
        if cpu_row[:3] == ("POFC", "single", "cortex-m0plus"):
            m0 = int(cpu_row[4])
            print(f"  40 MIPS dsPIC-class core (no FPU; the M0+ soft-float count as a proxy): {m0} instructions "
                  f"= {m0 / 40e6 * 1e6:.0f} us, {100 * m0 / 40e6 / controller.T_s:.1f} % of the period")
    return 0


def _check(what: str, value: float, limit: float) -> str:
    return f"{what}: {value} (target <= {limit}): {'met' if value <= limit else 'NOT met'}"


if __name__ == "__main__":
    sys.exit(main())
