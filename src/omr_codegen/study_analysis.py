"""A study's analysis: the distribution of each index per run (controller and gain
set), the fraction meeting the stated accuracy, POFC against RAC paired per sample,
which parameters drive each index, figures and a Markdown summary.

Failures (an FMU error, a non-finite index, a controller saturated throughout the
last window) are counted and never dropped: in every statistic a failed run counts
as worse than any finished one (an infinite index), so a median or a 95th percentile
that lands on a failure reads "failed". Quantiles are sample values (the inverted
empirical CDF), never interpolated.

Sensitivity is computed from the samples themselves (given data): Spearman's rank
correlation between each sampled parameter and the index (failures rank worst), and,
where every run finished and there are at least 20 samples, SALib's PAWN index
(median Kolmogorov-Smirnov distance between conditional and unconditional output
distributions, 10 slices). Sobol indices would need their own Saltelli design.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from omr_codegen import __version__
from omr_codegen.spec import ControllerSpec

__all__ = ["Summary", "analyse", "publish_study", "markdown", "console_lines", "FinishedStudy", "read_study",
           "SUMMARY_FORMAT", "SUMMARY_VERSION", "INDEX_UNITS", "value_text", "gains_by_name", "gains_text",
           "sensing_text", "number_text"]

#: Fewest finished samples for which PAWN is computed.
PAWN_MIN_SAMPLES = 20

#: What ``summary.json`` says it is (its ``format`` and ``version``): :func:`read_study`
#: reads this version only. Version 1 added the header (the study's name, samples,
#: scenario, robot, controller and figures) to the statistics; version 2 the controller
#: file itself (``controller``) and each POFC run's gain set (``gain_sets``: the run's
#: label, the set's name, its POFC gains), without which a run labelled ``pofc`` cannot
#: say whether it used the controller file's gains or a ``[pofc_gains.NAME]`` table's.
SUMMARY_FORMAT = "omr-codegen study summary"
SUMMARY_VERSION = 2


@dataclass
class RunStats:
    """One run's (controller's and gain set's) statistics of the headline index."""

    label: str
    samples: int
    failures: dict[str, int]
    median: float
    p95: float
    worst: float
    worst_sample: int
    worst_parameters: dict[str, float]
    worst_status: str
    meeting: float
    indices: dict[str, tuple[float, float]]  # column -> (median, p95)


@dataclass
class Summary:
    """What :func:`analyse` found."""

    column: str
    below: float
    runs: list[RunStats]
    paired: dict[str, float]  # pofc label -> fraction of samples where it beats RAC
    sensitivity: dict[str, dict[str, float]]  # target -> parameter -> Spearman rho
    pawn: dict[str, dict[str, float]] = field(default_factory=dict)
    omitted: dict[str, int] = field(default_factory=dict)
    #: With sensing: the same index on the measured pose (what the robot's own odometry or
    #: camera reports, as the paper's tables did): its column, per run (median, p95,
    #: fraction meeting the accuracy) and, paired, how often POFC beats RAC on it.
    measured_column: str = ""
    measured: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    measured_paired: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        def clean(v: Any) -> Any:
            if isinstance(v, float):
                return v if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            return v

        from dataclasses import asdict

        return clean(asdict(self))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Summary":
        """The inverse of :meth:`as_dict` (``"inf"``, ``"-inf"``, ``"nan"`` back to
        floats). Raises ``KeyError``, ``TypeError`` or ``ValueError`` for a record that
        is not one."""
        def pairs(v: Any) -> tuple[float, ...]:
            if not isinstance(v, list):
                raise TypeError(f"a list, not {v!r}")
            return tuple(_real(x) for x in v)

        runs = [RunStats(label=_text(r["label"]), samples=_whole(r["samples"]),
                         failures={_text(k): _whole(v) for k, v in _mapping(r["failures"]).items()},
                         median=_real(r["median"]), p95=_real(r["p95"]), worst=_real(r["worst"]),
                         worst_sample=_whole(r["worst_sample"]),
                         worst_parameters={_text(k): _real(v) for k, v in _mapping(r["worst_parameters"]).items()},
                         worst_status=_text(r["worst_status"]), meeting=_real(r["meeting"]),
                         indices={_text(k): pairs(v) for k, v in _mapping(r["indices"]).items()})  # type: ignore[misc]
                for r in d["runs"]]
        reals = lambda m: {_text(k): _real(v) for k, v in _mapping(m).items()}  # noqa: E731
        return cls(column=_text(d["column"]), below=_real(d["below"]), runs=runs, paired=reals(d["paired"]),
                   sensitivity={_text(k): reals(v) for k, v in _mapping(d["sensitivity"]).items()},
                   pawn={_text(k): reals(v) for k, v in _mapping(d["pawn"]).items()},
                   omitted={_text(k): _whole(v) for k, v in _mapping(d["omitted"]).items()},
                   measured_column=_text(d["measured_column"]),
                   measured={_text(k): pairs(v) for k, v in _mapping(d["measured"]).items()},  # type: ignore[misc]
                   measured_paired=reals(d["measured_paired"]))


def _real(v: Any) -> float:
    if isinstance(v, str) and v in ("inf", "-inf", "nan"):
        return float(v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError(f"a number, not {v!r}")
    return float(v)


def _whole(v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError(f"an integer, not {v!r}")
    return v


def _text(v: Any) -> str:
    if not isinstance(v, str):
        raise TypeError(f"a string, not {v!r}")
    return v


def _mapping(v: Any) -> Mapping[str, Any]:
    if not isinstance(v, dict):
        raise TypeError(f"a table, not {v!r}")
    return v


def _values(frame, column: str) -> np.ndarray:
    """The column with failed runs as +inf (worse than any finished run)."""
    v = frame[column].to_numpy(dtype=float, copy=True)
    v[(frame["status"] != "ok").to_numpy() | ~np.isfinite(v)] = math.inf
    return v


def _quantile(v: np.ndarray, q: float) -> float:
    return float(np.quantile(v, q, method="inverted_cdf")) if len(v) else math.nan


def analyse(spec: Any, frame) -> Summary:
    """The statistics of ``frame`` (every result row of ``spec``'s study, a pandas
    DataFrame) for the study's accuracy index and window."""
    from scipy.stats import spearmanr

    col, below = spec.accuracy.column, spec.accuracy.below
    params = [f"p.{d.name}" for d in spec.distributions]
    window = spec.accuracy.window
    index_cols = [f"{i}@{window}" for i in ("IAE_xy", "IAE_theta", "MAE_xy", "MAE_theta")]
    runs, by_label = [], {}
    for label, _, _ in spec.runs:
        f = frame[frame["run"] == label].sort_values("sample").reset_index(drop=True)
        by_label[label] = f
        v = _values(f, col)
        failures = {str(k): int(n) for k, n in f["status"].value_counts().items() if k != "ok"}
        worst_i = int(np.argmax(v)) if len(v) else 0
        worst_row = f.iloc[worst_i] if len(v) else None
        runs.append(RunStats(
            label=label, samples=len(f), failures=dict(sorted(failures.items())),
            median=_quantile(v, 0.5), p95=_quantile(v, 0.95), worst=float(v[worst_i]) if len(v) else math.nan,
            worst_sample=int(worst_row["sample"]) if worst_row is not None else -1,
            worst_parameters={p[2:]: float(worst_row[p]) for p in params} if worst_row is not None else {},
            worst_status=str(worst_row["status"]) if worst_row is not None else "",
            meeting=float(np.mean(v < below)) if len(v) else math.nan,
            indices={c: (_quantile(_values(f, c), 0.5), _quantile(_values(f, c), 0.95)) for c in index_cols}))
    # the sensitivity's targets: each run's index, and each POFC run's paired log ratio
    # against RAC; with sensing the same on the measured pose, marked " (measured)"
    targets: dict[str, np.ndarray] = {}
    true = {label: _values(by_label[label], col) for label, _, _ in spec.runs}
    paired = _paired_wins(spec, true, targets, "")
    index, _, _ = col.partition("@")
    meas_col = f"{index}_meas@{window}"
    measured, measured_paired = {}, {}
    if meas_col in frame.columns:
        meas = {label: _values(by_label[label], meas_col) for label, _, _ in spec.runs}
        measured = {label: (_quantile(v, 0.5), _quantile(v, 0.95), float(np.mean(v < below)) if len(v) else math.nan)
                    for label, v in meas.items()}
        measured_paired = _paired_wins(spec, meas, targets, " (measured)")
    sensitivity: dict[str, dict[str, float]] = {}
    pawn: dict[str, dict[str, float]] = {}
    omitted: dict[str, int] = {}
    if params:
        any_label = spec.runs[0][0]
        X = by_label[any_label][params].to_numpy(dtype=float)
        for target, y in targets.items():
            keep = ~np.isnan(y)
            omitted[target] = int(np.sum(~keep))
            rho = {}
            for j, p in enumerate(params):
                xs, ys = X[keep, j], y[keep]
                if len(ys) < 3 or np.all(ys == ys[0]) or np.all(xs == xs[0]):
                    rho[p[2:]] = math.nan
                else:
                    rho[p[2:]] = float(spearmanr(xs, ys).statistic)
            sensitivity[target] = rho
            if np.all(np.isfinite(y)) and len(y) >= PAWN_MIN_SAMPLES and not np.all(y == y[0]):
                pawn[target] = _pawn(spec, X, y)
    return Summary(col, below, runs, paired, sensitivity, pawn, omitted,
                   meas_col if measured else "", measured, measured_paired)


def _paired_wins(spec: Any, values: Mapping[str, np.ndarray], targets: dict[str, np.ndarray],
                suffix: str) -> dict[str, float]:
    """Per POFC run with as many samples as RAC: the fraction of samples in which its
    index (``values``, by run label) is below RAC's on the same sample. Adds to
    ``targets`` each run's index and each such POFC run's log ratio against RAC, their
    names followed by ``suffix``."""
    paired: dict[str, float] = {}
    for label, _, _ in spec.runs:
        targets[label + suffix] = values[label]
    rac = values.get("rac")
    if rac is None:
        return paired
    for label, ctl, _ in spec.runs:
        if ctl == "pofc" and len(rac) == len(values[label]):
            paired[label] = float(np.mean(values[label] < rac)) if len(rac) else math.nan
            with np.errstate(divide="ignore", invalid="ignore"):
                targets[f"log({label}/rac){suffix}"] = np.log(values[label]) - np.log(rac)
    return paired


def _pawn(spec: Any, X: np.ndarray, y: np.ndarray) -> dict[str, float]:
    from SALib.analyze import pawn

    bounds = []
    for j, d in enumerate(spec.distributions):
        lo, hi = float(np.min(X[:, j])), float(np.max(X[:, j]))
        bounds.append([lo, hi if hi > lo else lo + 1.0])
    problem = {"num_vars": len(spec.distributions), "names": [d.name for d in spec.distributions], "bounds": bounds}
    res = pawn.analyze(problem, X, y, S=10, seed=spec.seed % (2**32))
    return {name: float(v) for name, v in zip(problem["names"], res["median"])}


# --------------------------------------------------------------------------- #
# Figures
# --------------------------------------------------------------------------- #


def _ecdf(plt: Any, spec: Any, frame, column: str, below: float, pose: str, path: Path) -> None:
    """The ECDF of ``column`` per run (failures never reach 1), with the accuracy line."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k, (label, _, _) in enumerate(spec.runs):
        v = np.sort(_values(frame[frame["run"] == label], column))
        n = len(v)
        finite = v[np.isfinite(v)]
        if n:
            ax.step(finite, np.arange(1, len(finite) + 1) / n, where="post", color=f"C{k}",
                    label=f"{label} ({n - len(finite)} failed)" if n > len(finite) else label)
    ax.axvline(below, color="k", ls=":", lw=1, label=f"accuracy: {column} < {below:g}")
    positive = frame[column][(frame[column] > 0) & np.isfinite(frame[column])]
    if len(positive):
        ax.set_xscale("log")
    ax.set(xlabel=column, ylabel="fraction of samples", ylim=(0, 1.02),
           title=f"ECDF of {column}{pose} over {spec.samples} samples" + ("\n" if pose else " ")
           + "(failures never reach 1)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


def _paired(plt: Any, spec: Any, frame, column: str, wins: Mapping[str, float], pofc: Sequence[str], pose: str,
            path: Path) -> None:
    """``column`` of each POFC run against RAC's on the same sample (finished pairs)."""
    fig, ax = plt.subplots(figsize=(5.5, 5))
    rac = _values(frame[frame["run"] == "rac"].sort_values("sample"), column)
    lims = []
    for k, label in enumerate(pofc):
        p = _values(frame[frame["run"] == label].sort_values("sample"), column)
        ok = np.isfinite(p) & np.isfinite(rac)
        ax.scatter(rac[ok], p[ok], s=10, color=f"C{k}", label=f"{label}: beats RAC in "
                   f"{100 * wins.get(label, math.nan):.0f} %")
        lims += [*rac[ok], *p[ok]]
    if lims:
        lo, hi = min(lims), max(lims)
        ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="equal")
        if lo > 0:
            ax.set(xscale="log", yscale="log")
    title = f"Paired per sample{pose}\n(below the line: POFC better)" if pose else \
        "Paired per sample (below the line: POFC better)"
    ax.set(xlabel=f"RAC {column}", ylabel=f"POFC {column}", title=title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


def figures(spec: Any, frame, summary: Summary, out: Path) -> list[tuple[str, str]]:
    """Write the ECDF, the paired scatter and the sensitivity bars into ``out``;
    returns ``(file, caption)`` pairs. With sensing (``summary.measured_column``) the
    ECDF and the paired scatter are drawn for the measured-pose index too
    (``ecdf_meas.png``, ``paired_meas.png``), beside the true-pose ones."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    meta = {"Software": None}
    col, below = summary.column, summary.below
    mcol = summary.measured_column
    made = []
    poses = [(col, summary.paired, "", " (true pose)" if mcol else "")]
    if mcol:
        poses.append((mcol, summary.measured_paired, "_meas", " (measured pose)"))
    for column, _, suffix, pose in poses:
        _ecdf(plt, spec, frame, column, below, pose, out / f"ecdf{suffix}.png")
        made.append((f"ecdf{suffix}.png", f"Empirical CDF of {column}{pose} per controller and gain set."))

    pofc = [label for label, ctl, _ in spec.runs if ctl == "pofc"]
    if "rac" in [r[0] for r in spec.runs] and pofc:
        for column, wins, suffix, pose in poses:
            _paired(plt, spec, frame, column, wins, pofc, pose, out / f"paired{suffix}.png")
            made.append((f"paired{suffix}.png", f"{column} of POFC against RAC on the same sample{pose}."))

    if summary.sensitivity:
        names = [d.name for d in spec.distributions]
        targets = list(summary.sensitivity)
        fig, ax = plt.subplots(figsize=(7, 0.5 + 0.35 * len(names) * max(1, len(targets)) ** 0.5 + 1))
        height = 0.8 / len(targets)
        for k, target in enumerate(targets):
            rho = [summary.sensitivity[target].get(n, math.nan) for n in names]
            ax.barh(np.arange(len(names)) + k * height, np.nan_to_num(rho), height=height, color=f"C{k}",
                    label=target)
        ax.set_yticks(np.arange(len(names)) + 0.4 - height / 2, names)
        ax.axvline(0, color="k", lw=0.8)
        ax.set(xlabel=f"Spearman rank correlation with {col}", xlim=(-1, 1), title="Which parameters drive it")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "sensitivity.png", dpi=110, metadata=meta)
        plt.close(fig)
        made.append(("sensitivity.png", "Spearman rank correlation of each sampled parameter with the index "
                     "(and with the paired log ratio POFC/RAC)."))
    return made


# --------------------------------------------------------------------------- #
# Markdown
# --------------------------------------------------------------------------- #


def sensing_text(sensing: Mapping[str, Any]) -> str:
    """A sensing's plain data (``Sensing.as_dict``): ``{}`` -> ``"none (...)"``, else
    each pose source with its options."""
    parts = [f"{source} (" + ", ".join(f"{k} {v:g}" for k, v in options.items()) + ")"
             for source, options in sensing.items() if isinstance(options, dict)]
    return ", ".join(parts) if parts else "none (the controllers see the true pose)"


def number_text(v: float, unit: str = "") -> str:
    """A statistic as the summary and the report print it: 4 significant digits and
    its unit; a failure (inf) as "failed", a missing one (nan) as "n/a"."""
    if isinstance(v, float) and math.isinf(v):
        return "failed"
    if isinstance(v, float) and math.isnan(v):
        return "n/a"
    return f"{v:.4g}{(' ' + unit) if unit else ''}"


#: Each index's unit (SI), in the order of the indices.
INDEX_UNITS = {"IAE_xy": "m s", "IAE_theta": "rad s", "MAE_xy": "m", "MAE_theta": "rad"}


def _unit(column: str) -> str:
    """The unit of ``INDEX@WINDOW`` or ``INDEX_meas@WINDOW``."""
    index = column.split("@")[0]
    return INDEX_UNITS[index.removesuffix("_meas")]


def value_text(v: Any) -> str:
    """A gain as the page prints it: ``[20.0, 20.0, 20.0]`` -> ``"[20, 20, 20]"``,
    ``0.01`` -> ``"0.01"``, a rule ``centred`` -> ``'"centred"'``."""
    if isinstance(v, str):  # a rule, e.g. input_gain = "centred"
        return f'"{v}"'
    return "[" + ", ".join(f"{x:g}" for x in v) + "]" if isinstance(v, (list, tuple)) else f"{v:g}"


def gains_by_name(gains: Any) -> dict[str, Any]:
    """A controller's gains (``PofcGains``, ``RacGains``) by name, in their order."""
    return {f.name: getattr(gains, f.name) for f in dataclasses.fields(gains)}


def gains_text(gains: Any) -> str:
    """``"order 2, Lambda [16, 16, 4], K_d [1, 1, 1], omega_o [16, 16, 4]"``."""
    return ", ".join(f"{k} {value_text(v)}" for k, v in gains_by_name(gains).items())


def _gain_set_text(spec: Any, label: str, name: str) -> str:
    """The summary page's line on a POFC run's gain set: its gains, and how they differ
    from the controller file's (a ``[pofc_gains]`` table replaces those)."""
    own, c = spec.controller.pofc, dict(spec.gain_sets)[name].pofc
    origin = (f"the controller file's gains (gain set `{name}`)" if name == "base" and c == own else
              f"gain set `{name}` (its [pofc_gains.{name}] table)")
    versus = "the controller file's POFC gains" if c == own else "not the controller file's POFC gains: " + ", ".join(
        f"{k} {value_text(v)} against the file's {value_text(getattr(own, k))}"
        for k, v in gains_by_name(c).items() if v != getattr(own, k))
    return f"- run `{label}`: POFC with {origin}: {gains_text(c)}; {versus}"


def _build_digests_text(fmu_digests: Mapping[str, str]) -> str:
    """Each FMU build digest once, with the FMUs (roles) it builds: ``FMU build digest
    `6150fb1eb69e` (plant, pofc:base, rac)`` (the plant, RAC and the base gains' POFC
    share the robot's and the controller file's digest)."""
    roles: dict[str, list[str]] = {}
    for role, digest in sorted(fmu_digests.items()):
        roles.setdefault(digest, []).append(role)
    return f"FMU build digest{'s' if len(roles) > 1 else ''} " + ", ".join(
        f"`{digest[:12]}` ({', '.join(names)})" for digest, names in roles.items())


def markdown(spec: Any, summary: Summary, figs: Sequence[tuple[str, str]], digest: str,
             fmu_digests: Mapping[str, str]) -> str:
    """The study's summary page (deterministic: no dates, no timings)."""
    col, unit = summary.column, _unit(summary.column)
    lines = [f"# Study: {Path(spec.where).name}", "",
             f"- study file sha256: `{spec.file_sha256}`",
             f"- results digest (the resolved study, the referenced files and the FMU builds): `{digest}`",
             f"- generated by omr-codegen {__version__}; {_build_digests_text(fmu_digests)}",
             f"- {spec.samples} samples, {'scrambled Sobol' if spec.sampler == 'sobol' else 'Latin hypercube'} "
             f"(scipy.stats.qmc), seed {spec.seed}",
             f"- scenario {spec.scenario.name} ({spec.scenario.duration:g} s, payload "
             f"{'on' if spec.payload and spec.scenario.payload else 'off'}); windows: "
             + "; ".join(f"{n} {a:g}-{b:g} s" for n, a, b in spec.windows),
             f"- sensing: {sensing_text(spec.scenario.sensing.as_dict())}",
             f"- controllers: {', '.join(r[0] for r in spec.runs)}; RAC velocity: {spec.rac_velocity}",
             *(_gain_set_text(spec, label, name) for label, ctl, name in spec.runs if ctl == "pofc"),
             f"- stated accuracy: {col} < {summary.below:g} {unit}", ""]
    from omr_codegen.lower import plant_start_values

    nominal = plant_start_values(spec.robot)  # the nominal robot as the plant FMU's parameters
    changed = [(n, nominal[n], spec.plant_base[n]) for n in nominal if spec.plant_base[n] != nominal[n]]
    lines += ["## The plant against the nominal robot", "",
              "The controllers are built from the nominal robot (POFC uses only its wheel geometry); the plant's "
              "true parameters are the base values below, with the sampled ones drawn around them.", ""]
    if changed:
        lines += ["| parameter | nominal | plant base |", "|---|---|---|"]
        lines += [f"| {n} | {a:g} | {b:g} |" for n, a, b in changed]
    else:
        lines.append("The plant's base robot is the nominal robot.")
    lines.append("")
    if spec.distributions:
        drawn = {d.name: d for d in spec.distributions}
        lines += ["| sampled parameter | distribution | base value |", "|---|---|---|"]
        lines += [f"| {d.name} | {d.describe()} | {d.base:g} |" for d in spec.distributions]
        lines += [f"| {t.name} | {t.describe(drawn[t.target])} | {t.base:g} |" for t in spec.ties]
        from omr_codegen.study import wheel_of_distance

        wheels = [w for w in map(wheel_of_distance, spec.recorded) if w is not None]
        if wheels:
            lines += ["", "Wheel i's drawn distance d moves its contact point along the ray from the centre through "
                      "wheel i's contact point (x_i, y_i) on the true robot: (x, y) = (x_i, y_i) d / hypot(x_i, y_i); "
                      + "; ".join(
                          f"wheel {w}: ({spec.plant_base[f'wheel{w}_x']:.6g}, {spec.plant_base[f'wheel{w}_y']:.6g}) m"
                          for w in wheels) + "."]
    else:
        lines.append("No parameter is sampled: every sample is the same plant.")
    lines += ["", f"## {col}", "",
              "Failed runs count as worse than any finished one: a quantile on a failure reads \"failed\".", "",
              f"| run | samples | failed | median | 95th percentile | worst (sample) | meets {col} < {summary.below:g} |",
              "|---|---|---|---|---|---|---|"]
    for r in summary.runs:
        failed = sum(r.failures.values())
        detail = ", ".join(f"{k} {v}" for k, v in r.failures.items())
        lines.append(f"| {r.label} | {r.samples} | {failed}{f' ({detail})' if detail else ''} | {number_text(r.median, unit)} | "
                     f"{number_text(r.p95, unit)} | {number_text(r.worst, unit)} (#{r.worst_sample}) | {100 * r.meeting:.1f} % |")
    lines.append("")
    for r in summary.runs:
        if r.worst_parameters:
            lines.append(f"- worst {r.label} (sample {r.worst_sample}, {r.worst_status}): "
                         + ", ".join(f"{k} = {v:.4g}" for k, v in r.worst_parameters.items()))
    if summary.paired:
        lines += ["", "## POFC against RAC, paired per sample", ""]
        lines += [f"- {label} beats RAC on {col} in {100 * v:.1f} % of the samples (a tie or both failed is not a "
                  "win)" for label, v in summary.paired.items()]
    if summary.measured:
        mcol = summary.measured_column
        lines += ["", f"## {mcol}: the same index on the measured pose", "",
                  "What the robot's own sensing reports (the paper's tables were computed on its odometry); "
                  "the tables above are on the true pose.", "",
                  f"| run | median | 95th percentile | meets {mcol} < {summary.below:g} |", "|---|---|---|---|"]
        lines += [f"| {label} | {number_text(m, unit)} | {number_text(q, unit)} | {100 * f:.1f} % |"
                  for label, (m, q, f) in summary.measured.items()]
        lines += [""] + [f"- {label} beats RAC on {mcol} in {100 * v:.1f} % of the samples"
                         for label, v in summary.measured_paired.items()]
    lines += ["", "## Every index, median / 95th percentile", ""]
    cols = list(summary.runs[0].indices) if summary.runs else []
    lines += ["| run | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for r in summary.runs:
        lines.append(f"| {r.label} | " + " | ".join(f"{number_text(r.indices[c][0])} / {number_text(r.indices[c][1])}"
                                                   for c in cols) + " |")
    if summary.sensitivity:
        names = [d.name for d in spec.distributions]
        lines += ["", "## Which parameters drive it", "",
                  "Spearman rank correlation of each sampled parameter with the index on the true pose "
                  "(a target marked \"(measured)\": on the measured pose), from the samples "
                  "themselves (failures rank worst)"
                  + ("; PAWN median KS in parentheses where every run finished" if summary.pawn else "") + ".", "",
                  "| target | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for target, rho in summary.sensitivity.items():
            cells = []
            for n in names:
                r = rho.get(n, math.nan)
                cell = "n/a" if math.isnan(r) else f"{r:+.2f}"
                if target in summary.pawn:
                    cell += f" ({summary.pawn[target][n]:.2f})"
                cells.append(cell)
            note = f" ({summary.omitted[target]} pairs omitted: both failed)" if summary.omitted.get(target) else ""
            lines.append(f"| {target}{note} | " + " | ".join(cells) + " |")
    if figs:
        lines += ["", "## Figures", ""]
        lines += [f"![{cap}]({name})\n\n{cap}\n" for name, cap in figs]
    return "\n".join(lines).rstrip() + "\n"


def console_lines(summary: Summary) -> list[str]:
    """What ``omr-codegen study`` prints of ``summary`` when it ends: per run the
    headline index's median, 95th percentile and worst (a failure reads "failed", as
    in :func:`markdown`), the fraction meeting the accuracy and the failures; then the
    paired fractions."""
    lines = []
    for r in summary.runs:
        failed = sum(r.failures.values())
        lines.append(f"  {r.label:<14} {summary.column}: median {number_text(r.median)}, p95 {number_text(r.p95)}, "
                     f"worst {number_text(r.worst)}; {100 * r.meeting:.1f} % < {summary.below:g}; {failed} failed")
    lines += [f"  {label} beats RAC in {100 * v:.1f} % of the samples" for label, v in summary.paired.items()]
    return lines


# --------------------------------------------------------------------------- #
# Publishing
# --------------------------------------------------------------------------- #


def results_table(store: Any, rows: list[dict], spec: Any):
    """Every result row as one Arrow table, sorted by sample and then run (in the
    study's order of runs): the same bytes whatever the workers or the order."""
    import pyarrow as pa

    order = {label: k for k, (label, _, _) in enumerate(spec.runs)}
    rows = sorted(rows, key=lambda r: (r["sample"], order.get(r["run"], len(order))))
    return pa.Table.from_pylist(rows, schema=store.schema())


def publish_study(spec: Any, store: Any, rows: list[dict], root: Path, digest: str, fmu_digests: Mapping[str, str],
                  *, force: bool = False):
    """Write ``results.parquet``, the figures, ``summary.md``, ``summary.json`` and a
    copy of the study file, and publish them with every part of this study (stage
    ``study``, pruning what an earlier study there wrote). Returns ``(Published,
    Summary)``."""
    import io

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
        files.update({f"parts/{p.name}": p for p in mine})
        published = publish(files, root, stage="study", force=force, prune=True,
                            about={"generator": f"omr-codegen {__version__}", "study_sha256": digest,
                                   "file_sha256": spec.file_sha256, "complete": True})
    return published, summary


def summary_record(spec: Any, summary: Summary, figs: Sequence[tuple[str, str]], digest: str) -> dict[str, Any]:
    """``summary.json``: its format and version, what the study was (its name, samples,
    scenario, RAC's velocity source, the nominal robot and the controller file the FMUs
    were built from, each POFC run's gain set, the figures with their captions), the
    study file's and the results' digests, and :meth:`Summary.as_dict`."""
    sc = spec.scenario
    gains = dict(spec.gain_sets)
    return {"format": SUMMARY_FORMAT, "version": SUMMARY_VERSION, "name": Path(spec.where).stem,
            "samples": spec.samples, "study_sha256": digest, "file_sha256": spec.file_sha256,
            "scenario": {"name": sc.name, "duration": sc.duration, "payload": bool(spec.payload and sc.payload),
                         "sensing": sc.sensing.as_dict(), "windows": [list(w) for w in spec.windows]},
            "rac_velocity": spec.rac_velocity, "robot": spec.robot.as_dict(), "robot_sha256": spec.robot.digest(),
            "controller": spec.controller.as_dict(), "controller_sha256": spec.controller.digest(),
            "gain_sets": [{"run": label, "name": name, "pofc": dataclasses.asdict(gains[name].pofc)}
                          for label, ctl, name in spec.runs if ctl == "pofc"],
            "figures": [list(f) for f in figs], **summary.as_dict()}


# --------------------------------------------------------------------------- #
# Reading a finished study (what `omr-codegen report --study DIR` embeds)
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class FinishedStudy:
    """A finished study's output directory, as :func:`read_study` found it.

    ``robot`` is the nominal robot the study's controllers were built from
    (:meth:`RobotSpec.as_dict`) and ``robot_sha256`` its digest; ``controller`` the
    study's controller file (RAC's gains, and POFC's where no ``[pofc_gains]`` table
    replaced them) and ``controller_sha256`` its digest; ``gain_sets`` ``(run label, gain
    set name, controller)`` of each POFC run, the controller file with that set's POFC
    gains; ``scenario`` the scenario's name, duration (s),
    payload (on or off), sensing (``Sensing.as_dict``, empty when off) and windows
    ``[name, t_start, t_end]``; ``figures`` ``(file, caption, bytes)``, each checked
    against the directory's manifest.
    """

    root: Path
    name: str
    samples: int
    study_sha256: str
    file_sha256: str
    scenario: dict[str, Any]
    rac_velocity: str
    robot: dict[str, Any]
    robot_sha256: str
    controller: ControllerSpec
    controller_sha256: str
    gain_sets: tuple[tuple[str, str, ControllerSpec], ...]
    summary: Summary
    figures: tuple[tuple[str, str, bytes], ...]


#: A figure's name as :func:`figures` makes them (no directories, nothing hidden).
_FIGURE = re.compile(r"[a-z][a-z0-9_]*\.png")


def read_study(directory: str | Path, option: str = "--study") -> FinishedStudy:
    """Read the finished study in ``directory`` (the ``--out`` of ``omr-codegen study``)
    from its ``summary.json``, never from ``summary.md``.

    Refused with one :class:`ConfigError` naming ``option`` and the directory: not a
    directory; no ``summary.json``; one that is not JSON, or of another format or
    version (:data:`SUMMARY_FORMAT`, :data:`SUMMARY_VERSION`); one, or a figure it names,
    that ``omr-codegen study`` did not write there or that was changed since (the
    directory's manifest says); a study there that has not finished since (its parts
    newer than the summary: interrupted, or running).
    """
    import hashlib

    from omr_codegen.errors import ConfigError
    from omr_codegen.fsutil import owned_files, stage_record

    root = Path(directory)
    finished = "a finished study directory (the --out of a completed `omr-codegen study`)"

    def refuse(why: str) -> ConfigError:
        return ConfigError(option, str(directory), f"{finished}; {why}")

    if str(directory) == "":  # Path("") is the working directory: never meant
        raise refuse("the name is empty")
    if not root.is_dir():
        raise refuse("it is a file" if root.exists() else "it does not exist")
    path = root / "summary.json"
    if not path.is_file():
        raise refuse("it has no summary.json")
    data = path.read_bytes()
    try:
        record = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise refuse("its summary.json is not UTF-8 text") from None
    except ValueError as exc:
        where = f" (line {exc.lineno}, column {exc.colno}: {exc.msg})" if isinstance(exc, json.JSONDecodeError) else ""
        raise refuse(f"its summary.json is not valid JSON{where}") from None
    got = (record.get("format"), record.get("version")) if isinstance(record, dict) else (None, None)
    if got != (SUMMARY_FORMAT, SUMMARY_VERSION):
        raise refuse(f"its summary.json is format {got[0]!r} version {got[1]!r}, not {SUMMARY_FORMAT!r} version "
                     f"{SUMMARY_VERSION} (another omr-codegen wrote it: rerun the study with this one)")
    owned = owned_files(root)

    def ours(name: str, payload: bytes) -> bool:
        entry = owned.get(name)
        return entry is not None and entry.stage == "study" and entry.matches(hashlib.sha256(payload).hexdigest())

    if not ours("summary.json", data):
        raise refuse("its summary.json was not written there by `omr-codegen study`, or was edited since")
    stage = stage_record(root, "study") or {}
    if stage.get("complete") is not True or stage.get("study_sha256") != record.get("study_sha256"):
        raise refuse("a study there has not finished since its summary.json was written (interrupted or still "
                     "running: `omr-codegen study FILE --out DIR --resume` completes it)")
    try:
        figures = [(_text(name), _text(caption)) for name, caption in record["figures"]]
        scenario = dict(_mapping(record["scenario"]))
        controller = ControllerSpec.from_table(_mapping(record["controller"]))
        if controller.digest() != record["controller_sha256"]:
            raise ValueError("its controller is not the one controller_sha256 names")
        gain_sets = tuple((_text(g["run"]), _text(g["name"]),
                           ControllerSpec.from_table({**record["controller"], "pofc": _mapping(g["pofc"])}))
                          for g in record["gain_sets"])
        summary = Summary.from_dict(record)
        if sorted(g[0] for g in gain_sets) != sorted(r.label for r in summary.runs if r.label != "rac"):
            raise ValueError("its gain_sets are not one for each POFC run")
        study = FinishedStudy(
            root=root.resolve(), name=_text(record["name"]), samples=_whole(record["samples"]),
            study_sha256=_text(record["study_sha256"]), file_sha256=_text(record["file_sha256"]), scenario=scenario,
            rac_velocity=_text(record["rac_velocity"]), robot=dict(_mapping(record["robot"])),
            robot_sha256=_text(record["robot_sha256"]), controller=controller,
            controller_sha256=_text(record["controller_sha256"]), gain_sets=gain_sets, summary=summary, figures=())
        _text(scenario["name"]), _real(scenario["duration"]), _mapping(scenario["sensing"])
        windows = [(_text(n), _real(a), _real(b)) for n, a, b in scenario["windows"]]
    except ConfigError as exc:
        raise refuse(f"its summary.json is damaged (controller: {exc.line()})") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise refuse(f"its summary.json is damaged ({exc.__class__.__name__}: {exc})") from None
    scenario["windows"] = windows
    read = []
    for name, caption in figures:
        payload = (root / name).read_bytes() if _FIGURE.fullmatch(name) and (root / name).is_file() else b""
        if not payload or not ours(name, payload):
            raise refuse(f"its figure {name!r} is missing, or was changed since `omr-codegen study` wrote it")
        read.append((name, caption, payload))
    return dataclasses.replace(study, figures=tuple(read))
