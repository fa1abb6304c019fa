"""Controller runs per second of a study (issue 18: one run is one controller on one
sample of the 30-s circle), on the native master in this process and on local Dask
clusters of 1 and 2 workers, with the scaling efficiency of 2 workers against 1, beside
the baseline of the same study in this process on FMPy's master, in the same run. Each
figure is the median of REPEAT runs of the study (of PAIRS on the clusters: a 1-worker
study and then a 2-worker one, each on a new cluster, PAIRS times, the efficiency the
median of the pairs' own). Cluster start-up and the workers' first FMU load are left
out (a warm-up study runs first on each cluster); the analysis and publication are left
out too.

It also says where a run's time goes: one POFC run of a sample on each master, and on
the native master its plant FMU alone (the run's voltages replayed in C); the rest is
the controller FMU, the master and the run's Python (the reference, the record).

Beside each wall-clock figure, the CPU seconds the study took (this process's and the
workers'), as runs per CPU-second: on a shared machine the wall clock also counts what
other processes take, the CPU time only what the study does (the scheduler's process is
not counted).

Beside the 2-worker efficiency, the machine's own at the same work without Dask: half the
study's samples run in one process alone and then in two at once, PAIRS times (the ratio
is what two busy cores cost each other here: the 2-worker study's ceiling).

Targets (issue 18): at least 50 runs per second per core; at least 85 % efficiency at
2 workers (both in wall time, on an idle machine).
"""

from __future__ import annotations

import hashlib
import statistics
import sys
import tempfile
import time
from pathlib import Path

SAMPLES = int(sys.argv[1]) if len(sys.argv) > 1 else 128
REPEAT = 3
PAIRS = 5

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
    """Seconds per POFC run: the whole run on each master, the plant FMU's part of the
    native run (its voltages replayed in C) and the rest."""
    import numpy as np

    from omr_codegen.cosim import Slave, closed_loop
    from omr_codegen.native_master import NativeSlave, replay
    from omr_codegen.study import sample_parameters

    params = sample_parameters(spec, values[0])
    sc = spec.scenario
    pofc = next(p for r, p in paths.items() if r.startswith("pofc:"))
    out = {}
    for name, kind in (("whole run, native", NativeSlave), ("whole run, FMPy", Slave)):
        with kind(paths["plant"]) as plant, kind(pofc) as ctrl:
            closed_loop(plant, ctrl, "pofc", sc.reference, sc.duration, params)  # warm
            start = time.perf_counter()
            for _ in range(repeat):
                run = closed_loop(plant, ctrl, "pofc", sc.reference, sc.duration, params)
            out[name] = (time.perf_counter() - start) / repeat
    d = run.data
    u = np.ascontiguousarray(np.stack([d[f"u{i}"] for i in (1, 2, 3)], axis=1)[:-1])
    T_s = float(d["t"][1] - d["t"][0])
    with NativeSlave(paths["plant"]) as plant:
        replay(plant, u, T_s, ["x", "y", "theta"], params)
        start = time.perf_counter()
        for _ in range(repeat):
            replay(plant, u, T_s, ["x", "y", "theta"], params, reset=True)
        out["plant FMU (native)"] = (time.perf_counter() - start) / repeat
    out["the rest (native)"] = out["whole run, native"] - out["plant FMU (native)"]
    return out


def _samples_in_this_process(job, items, blobs) -> float:
    """Wall seconds of ``run_samples`` over ``items`` here (a process of
    :func:`machine_scaling`'s pool; the process keeps its FMU instances between calls)."""
    from omr_codegen.study.worker import run_samples

    start = time.perf_counter()
    run_samples(job, items, blobs)
    return time.perf_counter() - start


def machine_scaling(job, items, blobs, pairs: int) -> list[float]:
    """The machine's own efficiency at the study's work, without Dask: the same samples
    run in one process alone and then in two processes at once (each all of them), a
    pair ``pairs`` times; each pair's ratio of the lone time to the mean of the two
    (1.0: two processes cost each other nothing)."""
    import multiprocessing

    ratios = []
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.starmap(_samples_in_this_process, [(job, items[:1], blobs)] * 2)  # both load the FMUs, untimed
        for _ in range(pairs):
            alone = pool.apply(_samples_in_this_process, (job, items, blobs))
            both = pool.starmap(_samples_in_this_process, [(job, items, blobs)] * 2)
            ratios.append(alone / statistics.mean(both))
    return sorted(ratios)


def worker_cpu(scheduler: str | None) -> float:
    """The CPU seconds the cluster's workers have spent so far (0 without a cluster)."""
    if scheduler is None:
        return 0.0
    from distributed import Client

    with Client(scheduler, timeout=30) as client:
        return sum(client.run(time.process_time).values())


def main() -> None:
    from omr_codegen import native_master
    from omr_codegen.cosim import Slave
    from omr_codegen.study import Job, build_study_fmus, design, execute, load_study, local_cluster, sample_parameters
    from omr_codegen.study import worker as study_worker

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
        results: dict[str, list[float]] = {}

        cpu: dict[str, list[float]] = {}

        def timed(workers: int | None, scheduler: str | None, name: str) -> float:
            """Wall seconds of the study; its CPU seconds (this process's and the
            workers') go to cpu[name]."""
            got = []
            execute(spec, job, values, list(range(2)), blobs, lambda i, r: None, workers, scheduler, "warm" * 4)
            spent = worker_cpu(scheduler)
            start, own = time.perf_counter(), time.process_time()
            execute(spec, job, values, list(range(SAMPLES)), blobs, lambda i, r: got.append(i), workers, scheduler,
                     "bench" * 4)
            wall = time.perf_counter() - start
            cpu.setdefault(name, []).append(time.process_time() - own + worker_cpu(scheduler) - spent)
            assert len(got) == SAMPLES
            return wall

        parts = where_the_time_goes(paths, spec, values)
        results["in-process"] = [timed(0, None, "in-process") for _ in range(REPEAT)]
        # the baseline: the same study in this process on FMPy's master (the instances a
        # study keeps are FMPy's Slaves for it; closed_loop then runs FMPy's loop)
        def close_instances() -> None:
            for slave in study_worker._INSTANCES.values():
                slave.close()
            study_worker._INSTANCES.clear()

        close_instances()
        native_slave, native_master.NativeSlave = native_master.NativeSlave, Slave
        try:
            results["in-process, FMPy master (baseline)"] = [timed(0, None, "in-process, FMPy master (baseline)")
                                                            for _ in range(REPEAT)]
        finally:
            native_master.NativeSlave = native_slave
            close_instances()
        # 1 and 2 workers in turn, a new cluster each time (the study's own): this
        # machine's speed drifts by tens of per cent within a minute (its host is
        # shared), so each 2-worker study is compared with the 1-worker one just before it
        for _ in range(PAIRS):
            for n in (1, 2):
                with local_cluster(n) as cluster:
                    name = f"{n} worker{'s' if n > 1 else ''}"
                    results.setdefault(name, []).append(timed(None, cluster.scheduler_address, name))
        hardware = machine_scaling(job, [(i, sample_parameters(spec, values[i])) for i in range(SAMPLES // 2)],
                                   blobs, PAIRS)
    median = {name: statistics.median(walls) for name, walls in results.items()}
    cpu_median = {name: statistics.median(seconds) for name, seconds in cpu.items()}
    print(f"{SAMPLES} samples x {len(spec.runs)} controllers = {runs} runs of the 30-s circle "
          f"(median of {REPEAT} studies, {PAIRS} on clusters; native master unless said; "
          "CPU: this process's and the workers')")
    for name, wall in median.items():
        cores = 2 if name.startswith("2") else 1
        print(f"  {name:<36} {wall:6.2f} s  {runs / wall:6.1f} runs/s  ({runs / wall / cores:5.1f} per core)"
              f"   CPU {cpu_median[name]:6.2f} s: {runs / cpu_median[name]:5.1f} runs per CPU-second")
    per_core = runs / median["1 worker"]
    pairs = sorted(one / (2 * two) for one, two in zip(results["1 worker"], results["2 workers"]))
    eff = statistics.median(pairs)
    eff_cpu = cpu_median["1 worker"] / cpu_median["2 workers"]
    print(f"  runs per second per core, 1 worker: {per_core:.1f} wall, {runs / cpu_median['1 worker']:.1f} per "
          f"CPU-second (target >= 50: {'met' if per_core >= 50 else 'NOT met'} in wall time)")
    print(f"  scaling efficiency of 2 workers against 1: {100 * eff:.0f} % wall (median of {PAIRS} pairs, each a "
          f"1-worker study and the 2-worker one after it; {100 * pairs[0]:.0f}-{100 * pairs[-1]:.0f} %), "
          f"{100 * eff_cpu:.0f} % in CPU per run (target >= 85 %: {'met' if eff >= 0.85 else 'NOT met'} in wall time)")
    print(f"  the machine's own efficiency at the same runs, two processes at once against one alone, without "
          f"Dask: {100 * statistics.median(hardware):.0f} % (median of {PAIRS} pairs; "
          f"{100 * hardware[0]:.0f}-{100 * hardware[-1]:.0f} %): the ceiling of the 2-worker efficiency on this "
          "machine now")
    print(f"  the native master against FMPy's, in-process: "
          f"{median['in-process, FMPy master (baseline)'] / median['in-process']:.2f}x the runs per second")
    print("where a POFC run's time goes (in-process, mean of 5):")
    for name, seconds in parts.items():
        print(f"  {name:<20} {1e3 * seconds:6.1f} ms  ({100 * seconds / parts['whole run, native']:3.0f} % of the "
              "native run)")


if __name__ == "__main__":
    main()
