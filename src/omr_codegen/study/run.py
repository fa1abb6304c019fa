"""Running a study: build the FMUs once, run the pending samples, stream, publish.

:func:`run_study` composes the other rooms: it builds each FMU once
(:func:`build_study_fmus`, cached by its build digest), names the results by
:func:`study_digest`, opens the store (:mod:`.store`) and decides what ``--resume``
keeps, draws the design (:mod:`.design`), runs the pending samples
(:mod:`.executor`), streams their rows to part files as they finish with a
:class:`Progress` line, and at the end publishes the consolidated results with the
analysis (:func:`publish_study`: :mod:`.analysis`, :mod:`.figures`,
:mod:`.summary`). Nothing is recompiled per sample: the robot's physical
parameters, the unmodeled effects and the payload are run-time parameters of the
plant FMU, and the controllers are built from the nominal robot only.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from omr_codegen import __version__
from omr_codegen.errors import ConfigError
from omr_codegen.spec import ControllerSpec
from omr_codegen.study.analysis import analyse
from omr_codegen.study.design import design
from omr_codegen.study.executor import check_workers, execute, scheduler_problem
from omr_codegen.study.figures import figures
from omr_codegen.study.spec import StudySpec
from omr_codegen.study.store import DEFAULT_STUDY_DIR, PARTS, ResultStore, check_outputs, damaged_parts, \
    study_directory
from omr_codegen.study.summary import markdown, summary_record
from omr_codegen.study.worker import Job

__all__ = ["run_study", "StudyResult", "Progress", "build_study_fmus", "study_digest", "publish_study",
           "results_table"]


class Progress:
    """A progress line on ``stream``: samples done, rate and ETA (rewritten in place on a
    terminal, else a line every ``every`` seconds and at the end)."""

    def __init__(self, total: int, done: int, stream: Any = None, every: float = 10.0):
        self.total, self.start_done, self.done = total, done, done
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = self.last = time.monotonic()
        self.every = every
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def line(self) -> str:
        elapsed = time.monotonic() - self.t0
        new = self.done - self.start_done
        rate = new / elapsed if elapsed > 0 and new else 0.0
        left = self.total - self.done
        eta = f"{int(left / rate) // 60}:{int(left / rate) % 60:02d}" if rate > 0 else "?"
        return (f"study: {self.done}/{self.total} samples ({100 * self.done / max(self.total, 1):.0f} %), "
                f"{rate:.1f} samples/s, ETA {eta}")

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        if self.tty:
            print(f"\r{self.line()}   ", end="", file=self.stream, flush=True)
        elif now - self.last >= self.every or self.done == self.total:
            print(self.line(), file=self.stream, flush=True)
            self.last = now

    def close(self) -> None:
        if self.tty:
            print(file=self.stream, flush=True)


@dataclass
class StudyResult:
    """What :func:`run_study` did and wrote."""

    root: Path
    digest: str
    files: list[str]
    ran: int
    resumed: int
    wall_time: float
    summary: Any = None


def build_study_fmus(spec: StudySpec, work: Path, allow_uncertified: bool = False) -> tuple[dict[str, Path], dict]:
    """Build the plant, each RAC and each POFC gain set's FMU once (a gain set whose
    build digest repeats is built once) in ``work``. Returns ``(FMU path by role, build
    digests by role)``; roles are ``plant``, ``pofc:NAME`` and ``rac`` (``rac:NAME`` for
    each of several RAC gain sets: :meth:`StudySpec.role`)."""
    from omr_codegen.certificate import certify_pipeline
    from omr_codegen.emit import make_stamp, require_certificate
    from omr_codegen.fmu import compile_fmus
    from omr_codegen.lower import lower
    from omr_codegen.model import derive
    from omr_codegen.passivity import certify

    model = derive(spec.robot)
    by_digest: dict[str, Path] = {}
    paths: dict[str, Path] = {}
    digests: dict[str, str] = {}
    wanted: list[tuple[str, ControllerSpec, tuple[str, ...]]] = [("base", spec.controller, ("omr_plant",))]
    if "rac" in spec.controllers:
        wanted += [(name, c, ("omr_rac",)) for name, c in spec.rac_sets]
    if "pofc" in spec.controllers:
        wanted += [(name, c, ("omr_pofc",)) for name, c in spec.gain_sets]
    passivity = certify(model, spec.robot)  # gain-independent: one proof for every gain set
    made: dict[str, tuple] = {}  # by the controller's digest: each lowered and certified once
    for name, controller, only in wanted:
        if controller.digest() not in made:
            lowered = lower(model, spec.robot, controller)
            cert = certify_pipeline(lowered, passivity)
            if not cert.holds:
                require_certificate(cert, allow_uncertified)
            made[controller.digest()] = lowered, make_stamp(spec.robot, controller, cert)
        lowered, stamp = made[controller.digest()]
        for ident in only:
            role = "plant" if ident == "omr_plant" else spec.role(ident.removeprefix("omr_"), name)
            key = f"{ident}:{stamp.digest}"
            if key not in by_digest:
                built = compile_fmus(lowered, stamp, work / f"{ident}-{stamp.digest[:16]}",
                                     only=(ident,))
                by_digest[key] = built[ident]
            paths[role], digests[role] = by_digest[key], stamp.digest
    return paths, digests


def study_digest(spec: StudySpec, fmu_digests: Mapping[str, str]) -> str:
    """The identity of a study's results: the resolved study and the FMUs' build digests."""
    blob = json.dumps({"study": spec.resolved(), "fmus": dict(sorted(fmu_digests.items()))}, sort_keys=True,
                      allow_nan=False)
    return hashlib.sha256(blob.encode()).hexdigest()


def run_study(spec: StudySpec, out_dir: str | Path = DEFAULT_STUDY_DIR, *, workers: int | None = None,
              scheduler: str | None = None, resume: bool = False, force: bool = False,
              allow_uncertified: bool = False, progress: Any = None, batch: int | None = None,
              flush_seconds: float = 5.0, fmus: tuple[dict[str, Path], dict] | None = None) -> StudyResult:
    """Run ``spec`` and publish its results into ``out_dir``.

    ``workers = 0`` runs in this process (no Dask); otherwise a ``LocalCluster`` of
    ``workers`` processes (default one per core), or the cluster at ``scheduler``.
    ``resume`` keeps the finished samples of this same study and runs the rest;
    without it, finished samples of this study there are refused (so none is run
    twice by mistake); ``resume`` with ``force`` also deletes the parts of this study
    that are not the tool's intact output (damaged, edited, unowned) and reruns their
    samples. ``batch`` samples (default: about 1 % of the study, at least 8)
    or ``flush_seconds`` make a part file. ``fmus`` are prebuilt FMUs
    (:func:`build_study_fmus`' result). Raises :class:`ConfigError`, before anything
    is built or written, for more local workers than the machine or the study can use
    (:func:`~omr_codegen.study.executor.check_workers`) or a ``scheduler`` that is not
    a Dask scheduler (:func:`~omr_codegen.study.executor.scheduler_problem`); later
    for a bad output directory or a refused resume.
    """
    from omr_codegen.fsutil import output_dir, scratch_directory

    if scheduler is None:
        check_workers(workers, spec.samples)
    elif (problem := scheduler_problem(scheduler)) is not None:  # before the FMUs are built: within its timeout
        raise ConfigError("--scheduler", scheduler, problem)
    root = output_dir(out_dir, DEFAULT_STUDY_DIR)
    t0 = time.perf_counter()
    with scratch_directory("study") as scratch:
        paths, digests = fmus or build_study_fmus(spec, Path(scratch), allow_uncertified)
        digest = study_digest(spec, digests)
        param_columns = [f"p.{name}" for name in spec.recorded]
        store = ResultStore(root, digest, spec.index_columns(), param_columns, force)
        with study_directory(root):
            check_outputs(root, force)
            mine, others = store.existing()
            intact, damaged = store.survey(mine)
            if damaged and not (resume and force):  # first: --resume --force also covers the rest
                raise ConfigError("--out", str(root), damaged_parts(damaged))
            if others and not force:
                raise ConfigError("--out", str(root), f"a directory without results of another study ({len(others)} "
                                  f"part files of another study or version are in {PARTS}/; use another --out, or "
                                  "--force to replace them)")
            if intact and not resume:
                raise ConfigError("--out", str(root), f"a directory without finished samples of this study "
                                  f"({len(intact)} part files are there; pass --resume to complete it)")
            for part, _ in damaged:  # not the tool's intact output: --resume --force discards them
                try:
                    part.unlink()
                except OSError as exc:
                    raise ConfigError("--out", str(part), f"a part file the tool can delete ({exc.strerror})") \
                        from None
            previous = store.load(intact)
            done_rows = previous.to_pylist()
            labels = [r[0] for r in spec.runs]
            have: dict[int, set[str]] = {}
            for r in done_rows:
                have.setdefault(r["sample"], set()).add(r["run"])
            complete = {s for s, runs in have.items() if runs >= set(labels)}
            unique = {(r["sample"], r["run"]): r for r in done_rows if r["sample"] in complete}
            keep = list(unique.values())
            values = design(spec)
            pending = [i for i in range(spec.samples) if i not in complete]
            blobs = {hashlib.sha256(p.read_bytes()).hexdigest(): p.read_bytes() for p in paths.values()}
            sha = {role: hashlib.sha256(p.read_bytes()).hexdigest() for role, p in paths.items()}
            job = Job(spec.scenario.reference, spec.scenario.duration, tuple(spec.windows), spec.controller.u_max,
                      spec.rac_velocity, sha["plant"],
                      tuple((label, ctl, gs, sha[spec.role(ctl, gs)]) for label, ctl, gs in spec.runs),
                      spec.scenario.sensing)
            bar = Progress(spec.samples, len(complete), progress)
            size = batch or max(8, math.ceil(spec.samples / 100))
            buffer: list[dict] = []
            last = [time.monotonic()]

            def record(sample: int, rows: list[dict]) -> None:
                for row in rows:
                    row.update({c: float(v) for c, v in zip(param_columns, values[sample])})
                buffer.extend(rows)
                bar.update()
                if len(buffer) >= size * len(labels) or time.monotonic() - last[0] >= flush_seconds:
                    flush()

            def flush() -> None:
                # The rows leave the buffer before the write: an interrupt that lands as
                # the part's publication ends must not publish them a second time (an
                # interrupt before its commit loses them; --resume reruns those).
                rows = buffer[:]
                buffer.clear()
                last[0] = time.monotonic()
                if rows:
                    store.write(rows)
                    keep.extend(rows)

            try:
                if pending:
                    execute(spec, job, values, pending, blobs, record, workers, scheduler, digest)
                flush()
            except BaseException:
                try:
                    flush()  # every finished sample is kept
                finally:
                    bar.close()
                raise
            bar.close()
            published, summary = publish_study(spec, store, keep, root, digest, digests, force=force)
    return StudyResult(root.resolve(), digest, list(published.files), len(pending), len(complete),
                       time.perf_counter() - t0, summary)


def results_table(store: ResultStore, rows: list[dict], spec: StudySpec):
    """Every result row as one Arrow table, sorted by sample and then run (in the
    study's order of runs): the same bytes whatever the workers or the order."""
    import pyarrow as pa

    order = {label: k for k, (label, _, _) in enumerate(spec.runs)}
    rows = sorted(rows, key=lambda r: (r["sample"], order.get(r["run"], len(order))))
    return pa.Table.from_pylist(rows, schema=store.schema())


def publish_study(spec: StudySpec, store: ResultStore, rows: list[dict], root: Path, digest: str,
                  fmu_digests: Mapping[str, str], *, force: bool = False):
    """Write ``results.parquet``, the figures, ``summary.md``, ``summary.json`` and a
    copy of the study file, and publish them with every part of this study (stage
    ``study``, pruning what an earlier study there wrote). Returns ``(Published,
    Summary)``."""
    import pyarrow.parquet as pq

    from omr_codegen.fsutil import publish, scratch_directory

    table = results_table(store, rows, spec)
    frame = table.to_pandas()
    summary = analyse(spec, frame)
    mine, _ = store.existing()
    with scratch_directory("study") as scratch:
        tmp = Path(scratch)
        figs = figures(spec, frame, summary, tmp)
        buf = io.BytesIO()
        pq.write_table(table, buf)
        files: dict[str, Any] = {"results.parquet": buf.getvalue(), "study.toml": spec.text,
                                 "summary.md": markdown(spec, summary, figs, digest, fmu_digests),
                                 "summary.json": json.dumps(summary_record(spec, summary, figs, digest), indent=2,
                                                            sort_keys=True) + "\n"}
        files.update({name: tmp / name for name, _ in figs})
        files.update({f"{PARTS}/{p.name}": p for p in mine})
        published = publish(files, root, stage="study", force=force, prune=True,
                            about={"generator": f"omr-codegen {__version__}", "study_sha256": digest,
                                   "file_sha256": spec.file_sha256, "complete": True})
    return published, summary


