"""Controller runs per second of a study (issue 11: one run is one controller on one
sample of the 30-s circle), in this process and on local Dask clusters of 1 and 2
workers, for the same study in the same run, with the scaling efficiency of 2 workers
against 1. Cluster start-up and the workers' first FMU load are left out (a warm-up
study runs first on each cluster); the analysis and publication are left out too.

Targets (issue 11): at least 20 runs per second per core; at least 80 % efficiency at
2 workers.
"""

from __future__ import annotations

import hashlib
import sys
import tempfile
import time
from pathlib import Path

SAMPLES = int(sys.argv[1]) if len(sys.argv) > 1 else 48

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


def main() -> None:
    from omr_codegen.study import Job, _execute, build_study_fmus, design, load_study, local_cluster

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
            _execute(spec, job, values, list(range(2)), blobs, lambda i, r: None, workers, scheduler, "warm" * 4)
            start = time.perf_counter()
            _execute(spec, job, values, list(range(SAMPLES)), blobs, lambda i, r: got.append(i), workers, scheduler,
                     "bench" * 4)
            assert len(got) == SAMPLES
            return time.perf_counter() - start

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


if __name__ == "__main__":
    main()
