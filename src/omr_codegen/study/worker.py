"""One sample, on a worker: co-simulate each of its runs through the FMUs and measure.

A :class:`Job` is what every task of a study shares (small and picklable: the FMUs
travel as bytes, by their SHA-256). :func:`run_sample` runs one sample's runs in
turn and returns one row per run; :func:`run_samples` runs a chunk of samples (one
Dask task). Each process keeps one instance of each FMU per thread, reset
(``fmi2Reset``) between runs, never pickled. A sample's rows depend only on the job
and the sample, never on the process, the thread or the order. Depends on
:mod:`.spec` only.
"""

from __future__ import annotations

import atexit
import hashlib
import math
import shutil
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from omr_codegen.errors import FmuError
from omr_codegen.fmu.spec import is_motor
from omr_codegen.fsutil import make_scratch
from omr_codegen.scenarios import Reference
from omr_codegen.sensing import PERFECT, Sensing
from omr_codegen.study.spec import INDICES, index_columns

__all__ = ["Job", "run_sample", "run_samples", "fmu_blobs"]


@dataclass(frozen=True)
class Job:
    """What every task of a study shares: small and picklable (FMUs travel as bytes,
    by their SHA-256, in ``blobs``)."""

    reference: Reference
    duration: float
    windows: tuple[tuple[str, float, float], ...]
    u_max: float
    rac_velocity: str
    plant: str
    runs: tuple[tuple[str, str, str, str], ...]  # (label, controller, gain set, FMU sha256)
    sensing: Sensing = PERFECT  # the scenario's; a sample's sensing.* values go into it


#: This process's FMU instances, by (FMU sha256, thread): reused across samples.
_INSTANCES: dict[tuple[str, int], Any] = {}
_FILES: dict[str, Path] = {}
_LOCK = threading.Lock()
_DIR: list[str] = []


def _close_instances() -> None:
    for slave in list(_INSTANCES.values()):
        try:
            slave.close()
        except Exception:  # noqa: BLE001 - at exit, best effort
            pass
    _INSTANCES.clear()
    for d in _DIR:
        shutil.rmtree(d, ignore_errors=True)


atexit.register(_close_instances)


def _instance(sha: str, blobs: Mapping[str, bytes]) -> Any:
    from omr_codegen.native_master import NativeSlave  # the native master: FMPy's bits, faster

    key = (sha, threading.get_ident())
    slave = _INSTANCES.get(key)
    if slave is None:
        with _LOCK:
            if sha not in _FILES:
                data = blobs[sha]
                if hashlib.sha256(data).hexdigest() != sha:
                    raise RuntimeError(f"FMU bytes do not match their digest {sha[:12]}")
                if not _DIR:
                    _DIR.append(str(make_scratch("study-fmus")))  # a later run removes it if we are killed
                path = Path(_DIR[0]) / f"{sha}.fmu"
                path.write_bytes(data)
                _FILES[sha] = path
        slave = _INSTANCES[key] = NativeSlave(_FILES[sha])
    return slave


def _drop_instance(sha: str) -> None:
    slave = _INSTANCES.pop((sha, threading.get_ident()), None)
    if slave is not None:
        try:
            slave.close()
        except Exception:  # noqa: BLE001 - an instance in error state
            pass


def run_sample(job: Job, sample: int, params: Mapping[str, float], blobs: Mapping[str, bytes]) -> list[dict]:
    """Co-simulate every run of one sample; returns one row per run (``RESULT_KEYS``
    and the indices, ``INDEX@WINDOW``). An FMU error, a non-finite index or a
    controller saturated throughout the last window is recorded as the row's
    ``status``, never raised."""
    from omr_codegen.cosim import closed_loop
    from omr_codegen.metrics import measured_indices, run_indices

    rows = []
    sensed = job.sensing.enabled
    columns = index_columns(job.windows, sensed)
    sensing = job.sensing.with_values({k: v for k, v in params.items() if k.startswith("sensing.")})
    params = {k: v for k, v in params.items() if not k.startswith("sensing.")}
    for label, controller, gain_set, sha in job.runs:
        row: dict[str, Any] = {"sample": sample, "run": label, "controller": controller, "gain_set": gain_set,
                               "status": "ok", "message": "", "saturation": math.nan}
        try:
            plant, ctrl = _instance(job.plant, blobs), _instance(sha, blobs)
            run = closed_loop(plant, ctrl, controller, job.reference, job.duration, params,
                              rac_velocity=job.rac_velocity, sensing=sensing, sensing_stream=(sample,))
        except FmuError as exc:
            _drop_instance(job.plant)
            _drop_instance(sha)
            row.update(status="fmu_error", message=exc.line())
            row.update({c: math.nan for c in columns})
            rows.append(row)
            continue
        d = run.data
        with np.errstate(invalid="ignore", over="ignore"):
            for ind in run_indices(d, list(job.windows)):
                for i in INDICES:
                    row[f"{i}@{ind.name}"] = float(getattr(ind, i))
            if sensed:
                for ind in measured_indices(d, list(job.windows)):
                    for i in INDICES:
                        row[f"{i}_meas@{ind.name}"] = float(getattr(ind, i))
            motors = [name for name in d.dtype.names if is_motor(name)]
            u = np.abs(np.stack([d[name] for name in motors]))
            saturated = np.max(u, axis=0) >= job.u_max * (1 - 1e-9)
        row["saturation"] = float(np.mean(saturated))
        _, a, b = job.windows[-1]
        last = (d["t"] >= a - 1e-9) & (d["t"] <= b + 1e-9)
        finite = all(math.isfinite(row[f"{i}@{w}"]) for w, _, _ in job.windows for i in INDICES)
        if not finite or not all(np.all(np.isfinite(d[s])) for s in ("x", "y", "theta", *motors)):
            row.update(status="nonfinite", message="a signal or an index is not finite")
        elif np.all(saturated[last]):
            row.update(status="saturated", message=f"|u| at u_max = {job.u_max:g} V throughout "
                       f"{job.windows[-1][0]} ({a:g}-{b:g} s)")
        rows.append(row)
    return rows


def fmu_blobs(blobs: Mapping[str, bytes]) -> Mapping[str, bytes]:
    """The FMU bytes as a Dask task's result: every worker fetches it once, and Dask can
    recompute it (from the task itself) if the workers holding it die."""
    return blobs


def run_samples(job: Job, samples: Sequence[tuple[int, Mapping[str, float]]],
                blobs: Mapping[str, bytes]) -> list[tuple[int, list[dict]]]:
    """:func:`run_sample` for each ``(sample, parameters)`` of a chunk, in order."""
    return [(i, run_sample(job, i, params, blobs)) for i, params in samples]

