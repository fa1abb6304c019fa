"""Controller runs per second of a study (issue 11: one run is one controller on one
sample of the 30-s circle), in this process and on local Dask clusters of 1 and 2
workers, for the same study in the same run, with the scaling efficiency of 2 workers
against 1. Cluster start-up and the workers' first FMU load are left out (a warm-up
study runs first on each cluster); the analysis and publication are left out too.

It also says where a run's time goes: one POFC run of a sample, then its plant FMU
alone (the run's voltages set and stepped, sample by sample) and its controller FMU
alone (the run's inputs set, outputs read, stepped), through the same bare C calls the
master uses; the rest is the master's own Python.

Targets (issue 11): at least 20 runs per second per core; at least 80 % efficiency at
2 workers.
"""

from __future__ import annotations

import hashlib
import sys
import tempfile
import time
from pathlib import Path

SAMPLES = int(sys.argv[1]) if len(sys.argv) > 1 else 128

STUDY = f"""
samples = {SAMPLES}
seed = 3
scenario = "circle"
controllers = ["pofc", "rac"]
rac_velocity = "differenced"
[parameters.m]
distribution = "uniform"
low = 0.8
high = 1.2
relative = true
[parameters.c_roll]
distribution = "uniform"
low = 0.01
high = 0.04
"""


def where_the_time_goes(paths, spec, values, repeat: int = 5) -> dict[str, float]:
    """Seconds per POFC run: the whole run, its plant FMU's part and its controller FMU's part."""
    import numpy as np

    from omr_codegen.cosim import Slave, _Calls, _rows, closed_loop
    from omr_codegen.fmu.spec import DISTURBANCE, POFC_INPUTS, REFERENCE
    from omr_codegen.study import sample_parameters

    params = sample_parameters(spec, values[0])
    with Slave(paths["plant"]) as plant, Slave(next(p for r, p in paths.items() if r.startswith("pofc:"))) as ctrl:
        sc = spec.scenario
        closed_loop(plant, ctrl, "pofc", sc.reference, sc.duration, params)  # warm
        start = time.perf_counter()
        for _ in range(repeat):
            run = closed_loop(plant, ctrl, "pofc", sc.reference, sc.duration, params)
        whole = (time.perf_counter() - start) / repeat
        d, motors = run.data, [f"u{i}" for i in range(1, 4)]
        T_s = float(d["t"][1] - d["t"][0])
        n = len(d) - 1
        u = np.ascontiguousarray(np.stack([d[m] for m in motors], axis=1))
        c_in = np.ascontiguousarray(np.stack([d[c] for c in ("x", "y", "theta", *REFERENCE)], axis=1))
        c_out = np.zeros((n + 1, len(motors + DISTURBANCE)))

        def plant_alone() -> None:
            plant.fmu.reset()
            plant.initialize(params)
            calls = _Calls(plant)
            vr, nvr = calls.refs(motors)
            at, row = _rows(u)
            for k in range(n):
                calls.set(calls.component, vr, nvr, at + k * row)
                calls.do_step(calls.component, k * T_s, T_s, 1)

        def controller_alone() -> None:
            ctrl.fmu.reset()
            ctrl.initialize()
            calls = _Calls(ctrl)
            i_vr, i_n = calls.refs(POFC_INPUTS)
            o_vr, o_n = calls.refs(motors + DISTURBANCE)
            i_at, i_row = _rows(c_in)
            o_at, o_row = _rows(c_out)
            for k in range(n):
                calls.set(calls.component, i_vr, i_n, i_at + k * i_row)
                calls.get(calls.component, o_vr, o_n, o_at + k * o_row)
                calls.do_step(calls.component, k * T_s, T_s, 1)

        parts = {}
        for name, fn in (("plant FMU", plant_alone), ("controller FMU", controller_alone)):
            fn()
            start = time.perf_counter()
            for _ in range(repeat):
                fn()
            parts[name] = (time.perf_counter() - start) / repeat
    return {"whole run": whole, **parts, "master (the rest)": whole - sum(parts.values())}


def main() -> None:
    from omr_codegen.study import Job, build_study_fmus, design, execute, load_study, local_cluster

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(STUDY)
        spec = load_study(path)
        paths, _ = build_study_fmus(spec, Path(tmp) / "fmus")
        blobs = {hashlib.sha256(p.read_bytes()).hexdigest(): p.read_bytes() for p in paths.values()}
        sha = {r: hashlib.sha256(p.read_bytes()).hexdigest() for r, p in paths.items()}
        job = Job(spec.scenario.reference, spec.scenario.duration, tuple(spec.windows), spec.controller.u_max,
                  spec.rac_velocity, sha["plant"],
                  tuple((label, c, g, sha["rac"] if c == "rac" else sha[f"pofc:{g}"]) for label, c, g in spec.runs))
        values = design(spec)
        runs = SAMPLES * len(spec.runs)
        results = {}

        def timed(workers: int | None, scheduler: str | None) -> float:
            got = []
            execute(spec, job, values, list(range(2)), blobs, lambda i, r: None, workers, scheduler, "warm" * 4)
            start = time.perf_counter()
            execute(spec, job, values, list(range(SAMPLES)), blobs, lambda i, r: got.append(i), workers, scheduler,
                     "bench" * 4)
            assert len(got) == SAMPLES
            return time.perf_counter() - start

        parts = where_the_time_goes(paths, spec, values)
        results["in-process"] = timed(0, None)
        for n in (1, 2):
            with local_cluster(n) as cluster:  # the study's own
                results[f"{n} worker{'s' if n > 1 else ''}"] = timed(None, cluster.scheduler_address)
    print(f"{SAMPLES} samples x {len(spec.runs)} controllers = {runs} runs of the 30-s circle")
    for name, wall in results.items():
        cores = 2 if name.startswith("2") else 1
        print(f"  {name:<11} {wall:6.2f} s  {runs / wall:6.1f} runs/s  ({runs / wall / cores:5.1f} per core)")
    eff = results["1 worker"] / (2 * results["2 workers"])
    print(f"  scaling efficiency of 2 workers against 1: {100 * eff:.0f} %")
    print("where a POFC run's time goes (in-process, mean of 5):")
    for name, seconds in parts.items():
        print(f"  {name:<18} {1e3 * seconds:6.1f} ms  ({100 * seconds / parts['whole run']:3.0f} %)")


if __name__ == "__main__":
    main()
