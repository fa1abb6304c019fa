"""Wall and CPU time of identifying the paper robot from a 60-s log at 100 Hz (issue 21,
item 7: target < 30 s on this machine with a warm cache of the derived model).

The log is the plant FMU's (native master, open loop): a multisine within u_max from a
robot with m +15 %, b_0 x1.5 and R_a +25 %, 1024-count encoders, 50 mV of white noise on
the voltages the motors get, Coulomb friction and rolling resistance on, as in
tests/test_identify.py. The FMU build and the log are not timed. Timed, in this process,
REPEAT times each, medians printed:

- the baseline: the cold derivation of eq. 1 alone (``derive`` with its cache cleared),
  what every verb pays first;
- ``identify`` stopped at its equation-error start (``refine=False``: the first slice's
  fit), the derivation warm;
- ``identify`` as the CLI runs it (the start, then output error by multiple shooting on
  the plant kernel, its intervals and Fisher information, the hold-out simulated with the
  kernel), the derivation warm and the compiled sensitivity kernels in the cache: the
  figure the target is about;
- once, the same on an empty cache (the first run on a machine compiles the sensitivity
  kernels with gcc: wall time, the compiler's CPU is another process's);
- the same with the derivation cold (derive + identify).

read_log is inside each identify row. The size of the problem (samples, residuals,
unknowns, RK4 substeps per evaluation) is printed beside them; CPU seconds beside each
wall figure (on a shared machine the wall clock also counts what other processes take).
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPEAT = 3
TARGET_S = 30.0

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def timed(fn) -> tuple[float, float]:
    """(wall, CPU) seconds of one call of ``fn``."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    from omr_codegen import shooting
    from omr_codegen.cache import CACHE_ENV
    from omr_codegen.identify import identify, read_log
    from omr_codegen.model import derive
    from omr_codegen.pipeline import compile_fmus_for
    from omr_codegen.spec import load_robot
    from test_identify import U_MAX, fmu_log, write_log

    nominal = load_robot()
    with tempfile.TemporaryDirectory() as tmp:
        plant = compile_fmus_for(nominal, None, Path(tmp), only=("omr_plant",))["omr_plant"]
        changes = {"m": nominal.m * 1.15, "b_0": nominal.b_0 * 1.5, "R_a": nominal.R_a * 1.25}
        log = fmu_log(plant, nominal, changes, seconds=60.0, voltage_noise=0.05)
        path = Path(tmp) / "log.csv"
        write_log(path, log.t, log.u, log.phi)

        def cold_derive():
            derive.cache_clear()
            return derive(nominal)

        def start_only():
            return identify(read_log(path, 3, U_MAX), nominal, derive(nominal), refine=False)

        def warm_identify():
            return identify(read_log(path, 3, U_MAX), nominal, derive(nominal))

        def cold_identify():
            derive.cache_clear()
            return identify(read_log(path, 3, U_MAX), nominal)

        # the first run, on an empty cache: it compiles the sensitivity kernels (once per
        # layout and machine; later runs, in this process or another, load them)
        os.environ[CACHE_ENV] = str(Path(tmp) / "cache")
        shooting._COMPILED.clear()
        derive(nominal)
        rows = {"identify, first run (compiles)": timed(warm_identify)}
        for name, fn in (("baseline: derive eq. 1, cold", cold_derive),
                         ("identify, equation error only", start_only),
                         ("identify, warm (model, kernels)", warm_identify),
                         ("derive + identify, cold", cold_identify)):
            derive(nominal)  # warm, and the imports paid, before any timing
            runs = [timed(fn) for _ in range(REPEAT)]
            rows[name] = (statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs))
        result = warm_identify()
    n, f = result.samples, result.fit
    evaluations = f["segments"] * (f["segment_seconds"] * 100 - 1) * f["substeps_per_sample"]
    print(f"problem: {n['total']} samples at 100 Hz ({n['total'] / 100:.0f} s), {n['fit']} fitted in "
          f"{f['segments']} shooting segments of {f['segment_seconds']:g} s, {n['holdout']} held out and simulated; "
          f"{f['residuals']} residuals, {f['unknowns']['shared']} shared + {f['unknowns']['local']} local unknowns; "
          f"{evaluations:.0f} RK4 substeps (h = {f['substep'] * 1e3:g} ms) per evaluation, "
          f"{f['iterations']} Levenberg-Marquardt steps")
    print(f"{'what':34s} {'wall (s)':>9s} {'CPU (s)':>8s}")
    for name, (wall, cpu) in rows.items():
        print(f"{name:34s} {wall:9.2f} {cpu:8.2f}")
    warm = rows["identify, warm (model, kernels)"][0]
    base = rows["baseline: derive eq. 1, cold"][0]
    print(f"identify (warm) / derive (cold): {warm / base:.2f}; target: identify < {TARGET_S:g} s warm: "
          f"{'met' if warm < TARGET_S else 'MISSED'}")
    print(f"hold-out motor-speed fit: {result.holdout['speed_fit_percent']:.1f} %")
    from omr_codegen.identify import _practical_lines

    for line in _practical_lines(result.practical):  # the log's practical identifiability, for docs/identify.md
        print(line)


if __name__ == "__main__":
    main()
