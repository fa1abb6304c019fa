"""A study's analysis: the statistics of its result rows.

Per run (controller and gain set): the distribution of each index, the fraction
meeting the stated accuracy, the worst sample; POFC against RAC paired per sample;
which parameters drive each index. Failures (an FMU error, a non-finite index, a
controller saturated throughout the last window) are counted and never dropped: in
every statistic a failed run counts as worse than any finished one (an infinite
index), so a median or a 95th percentile that lands on a failure reads "failed".
Quantiles are sample values (the inverted empirical CDF), never interpolated.

Saturation: per run, how many runs had a motor clipped at ``|u| = u_max`` at some
sample, and for what fraction of the run (the ``saturation`` column of the results).

Sensitivity is computed from the samples themselves (given data), failures ranking
worst throughout. The lead is SALib's PAWN index (median Kolmogorov-Smirnov distance
between the conditional and unconditional distributions of the index, 10 slices;
computed on ranks, with at least 20 samples): it sees an effect of any shape, and
beside it stands its no-influence level at this many samples (the median PAWN of
columns of random numbers). Beside
it, Spearman's rank correlation of the index with each parameter's value (a
monotone effect) and with its distance from the nominal value, ``|x - x_0|``, what the
controllers assume (an effect growing away from it either way: V-shaped, which the
signed rho misses). Sobol indices would need their own Saltelli design.
:mod:`.figures` draws these statistics, :mod:`.summary` writes them. Takes a study
spec duck-typed (``runs``, ``distributions``, ``accuracy``, ``seed``, ``nominal``):
imports nothing else of the package.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import numpy as np

__all__ = ["RunStats", "Summary", "analyse", "failed_as_inf", "PAWN_MIN_SAMPLES", "PAWN_DUMMIES", "as_real",
           "as_whole", "as_text", "as_mapping"]

#: Fewest samples for which PAWN is computed.
PAWN_MIN_SAMPLES = 20

#: Columns of random numbers whose median PAWN index is a target's no-influence level.
PAWN_DUMMIES = 10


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
    #: Saturation: how many runs had any motor at |u| = u_max (clipped) at some sample
    #: (an FMU error records none); among those, the fraction of the run's samples so
    #: clipped as (median, 95th percentile, longest), all 0 when none did, and the
    #: longest's sample (-1: none); the worst run's own fraction (NaN: not recorded).
    saturated: int = 0
    saturation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    saturation_sample: int = -1
    worst_saturation: float = math.nan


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
    #: Spearman's rho with each parameter's distance from its nominal value,
    #: ``|x - nominal[p]|`` (target -> parameter -> rho): an effect that grows away from
    #: what the controllers assume, in either direction (V-shaped), which the signed
    #: rho of ``sensitivity`` misses.
    sensitivity_abs: dict[str, dict[str, float]] = field(default_factory=dict)
    nominal: dict[str, float] = field(default_factory=dict)
    #: Per target with PAWN: the PAWN index of a parameter without influence at this
    #: many samples (the median over :data:`PAWN_DUMMIES` columns of random numbers): the
    #: level below which a parameter's PAWN says nothing.
    pawn_floor: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        def clean(v: Any) -> Any:
            if isinstance(v, float):
                return v if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            return v

        return clean(asdict(self))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Summary":
        """The inverse of :meth:`as_dict` (``"inf"``, ``"-inf"``, ``"nan"`` back to
        floats). Raises ``KeyError``, ``TypeError`` or ``ValueError`` for a record that
        is not one."""
        def pairs(v: Any) -> tuple[float, ...]:
            if not isinstance(v, list):
                raise TypeError(f"a list, not {v!r}")
            return tuple(as_real(x) for x in v)

        runs = [RunStats(label=as_text(r["label"]), samples=as_whole(r["samples"]),
                         failures={as_text(k): as_whole(v) for k, v in as_mapping(r["failures"]).items()},
                         median=as_real(r["median"]), p95=as_real(r["p95"]), worst=as_real(r["worst"]),
                         worst_sample=as_whole(r["worst_sample"]),
                         worst_parameters={as_text(k): as_real(v)
                                           for k, v in as_mapping(r["worst_parameters"]).items()},
                         worst_status=as_text(r["worst_status"]), meeting=as_real(r["meeting"]),
                         indices={as_text(k): pairs(v)  # type: ignore[misc]
                                  for k, v in as_mapping(r["indices"]).items()},
                         saturated=as_whole(r["saturated"]),
                         saturation=pairs(r["saturation"]),  # type: ignore[arg-type]
                         saturation_sample=as_whole(r["saturation_sample"]),
                         worst_saturation=as_real(r["worst_saturation"]))
                for r in d["runs"]]
        reals = lambda m: {as_text(k): as_real(v) for k, v in as_mapping(m).items()}  # noqa: E731
        return cls(column=as_text(d["column"]), below=as_real(d["below"]), runs=runs, paired=reals(d["paired"]),
                   sensitivity={as_text(k): reals(v) for k, v in as_mapping(d["sensitivity"]).items()},
                   pawn={as_text(k): reals(v) for k, v in as_mapping(d["pawn"]).items()},
                   omitted={as_text(k): as_whole(v) for k, v in as_mapping(d["omitted"]).items()},
                   measured_column=as_text(d["measured_column"]),
                   measured={as_text(k): pairs(v) for k, v in as_mapping(d["measured"]).items()},  # type: ignore[misc]
                   measured_paired=reals(d["measured_paired"]),
                   sensitivity_abs={as_text(k): reals(v) for k, v in as_mapping(d["sensitivity_abs"]).items()},
                   nominal=reals(d["nominal"]), pawn_floor=reals(d["pawn_floor"]))


def as_real(v: Any) -> float:
    """``v`` as a float (a number, or "inf", "-inf", "nan" as JSON keeps them); raises
    ``TypeError`` for anything else."""
    if isinstance(v, str) and v in ("inf", "-inf", "nan"):
        return float(v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError(f"a number, not {v!r}")
    return float(v)


def as_whole(v: Any) -> int:
    """``v`` if an integer (not a bool), else ``TypeError``."""
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError(f"an integer, not {v!r}")
    return v


def as_text(v: Any) -> str:
    """``v`` if a string, else ``TypeError``."""
    if not isinstance(v, str):
        raise TypeError(f"a string, not {v!r}")
    return v


def as_mapping(v: Any) -> Mapping[str, Any]:
    """``v`` if a table (a dict), else ``TypeError``."""
    if not isinstance(v, dict):
        raise TypeError(f"a table, not {v!r}")
    return v


def failed_as_inf(frame, column: str) -> np.ndarray:
    """The column with failed runs as +inf (worse than any finished run)."""
    v = frame[column].to_numpy(dtype=float, copy=True)
    v[(frame["status"] != "ok").to_numpy() | ~np.isfinite(v)] = math.inf
    return v


def _quantile(v: np.ndarray, q: float) -> float:
    return float(np.quantile(v, q, method="inverted_cdf")) if len(v) else math.nan


def analyse(spec: Any, frame) -> Summary:
    """The statistics of ``frame`` (every result row of ``spec``'s study, a pandas
    DataFrame) for the study's accuracy index and window; ``spec.nominal`` gives each
    sampled parameter's nominal value (what the controllers assume)."""
    from scipy.stats import spearmanr

    col, below = spec.accuracy.column, spec.accuracy.below
    params = [f"p.{d.name}" for d in spec.distributions]
    window = spec.accuracy.window
    index_cols = [f"{i}@{window}" for i in ("IAE_xy", "IAE_theta", "MAE_xy", "MAE_theta")]
    runs, by_label = [], {}
    for label, _, _ in spec.runs:
        f = frame[frame["run"] == label].sort_values("sample").reset_index(drop=True)
        by_label[label] = f
        v = failed_as_inf(f, col)
        failures = {str(k): int(n) for k, n in f["status"].value_counts().items() if k != "ok"}
        worst_i = int(np.argmax(v)) if len(v) else 0
        worst_row = f.iloc[worst_i] if len(v) else None
        clipped = f["saturation"].to_numpy(dtype=float)
        hit = np.flatnonzero(clipped > 0)  # NaN (no record) is not > 0
        longest = int(hit[np.argmax(clipped[hit])]) if len(hit) else -1
        runs.append(RunStats(
            label=label, samples=len(f), failures=dict(sorted(failures.items())),
            median=_quantile(v, 0.5), p95=_quantile(v, 0.95), worst=float(v[worst_i]) if len(v) else math.nan,
            worst_sample=int(worst_row["sample"]) if worst_row is not None else -1,
            worst_parameters={p[2:]: float(worst_row[p]) for p in params} if worst_row is not None else {},
            worst_status=str(worst_row["status"]) if worst_row is not None else "",
            meeting=float(np.mean(v < below)) if len(v) else math.nan,
            indices={c: (_quantile(failed_as_inf(f, c), 0.5), _quantile(failed_as_inf(f, c), 0.95))
                     for c in index_cols},
            saturated=len(hit),
            saturation=(_quantile(clipped[hit], 0.5), _quantile(clipped[hit], 0.95), float(clipped[longest]))
            if len(hit) else (0.0, 0.0, 0.0),
            saturation_sample=int(f["sample"].iloc[longest]) if len(hit) else -1,
            worst_saturation=float(clipped[worst_i]) if len(v) else math.nan))
    # the sensitivity's targets: each run's index, and each POFC run's paired log ratio
    # against RAC; with sensing the same on the measured pose, marked " (measured)"
    targets: dict[str, np.ndarray] = {}
    true = {label: failed_as_inf(by_label[label], col) for label, _, _ in spec.runs}
    paired = _paired_wins(spec, true, targets, "")
    index, _, _ = col.partition("@")
    meas_col = f"{index}_meas@{window}"
    measured, measured_paired = {}, {}
    if meas_col in frame.columns:
        meas = {label: failed_as_inf(by_label[label], meas_col) for label, _, _ in spec.runs}
        measured = {label: (_quantile(v, 0.5), _quantile(v, 0.95), float(np.mean(v < below)) if len(v) else math.nan)
                    for label, v in meas.items()}
        measured_paired = _paired_wins(spec, meas, targets, " (measured)")
    sensitivity: dict[str, dict[str, float]] = {}
    sensitivity_abs: dict[str, dict[str, float]] = {}
    pawn: dict[str, dict[str, float]] = {}
    pawn_floor: dict[str, float] = {}
    omitted: dict[str, int] = {}
    nominal = {d.name: float(spec.nominal[d.name]) for d in spec.distributions}
    if params:
        any_label = spec.runs[0][0]
        X = by_label[any_label][params].to_numpy(dtype=float)
        distance = np.abs(X - np.array([nominal[p[2:]] for p in params]))
        for target, y in targets.items():
            keep = ~np.isnan(y)  # a paired log ratio where both failed
            omitted[target] = int(np.sum(~keep))
            sensitivity[target] = _spearman(spearmanr, X[keep], y[keep], params)
            sensitivity_abs[target] = _spearman(spearmanr, distance[keep], y[keep], params)
            ys = y[keep]
            if len(ys) >= PAWN_MIN_SAMPLES and not np.all(ys == ys[0]):
                pawn[target] = _pawn(spec, X[keep], ys)
                pawn_floor[target] = _pawn_floor(spec, ys)
    return Summary(col, below, runs, paired, sensitivity, pawn, omitted,
                   meas_col if measured else "", measured, measured_paired, sensitivity_abs, nominal, pawn_floor)


def _spearman(spearmanr: Any, X: np.ndarray, y: np.ndarray, params: list[str]) -> dict[str, float]:
    """Spearman's rho of each column of ``X`` (the parameter ``params[j]``, ``p.NAME``)
    with ``y`` (failures as +inf rank worst), by name; NaN where fewer than 3 samples
    or either side is constant."""
    rho = {}
    for j, p in enumerate(params):
        xs = X[:, j]
        if len(y) < 3 or np.all(y == y[0]) or np.all(xs == xs[0]):
            rho[p[2:]] = math.nan
        else:
            rho[p[2:]] = float(spearmanr(xs, y).statistic)
    return rho


def _paired_wins(spec: Any, values: Mapping[str, np.ndarray], targets: dict[str, np.ndarray],
                suffix: str) -> dict[str, float]:
    """Per POFC run with as many samples as RAC (the first RAC gain set's run,
    ``spec.reference_rac``): the fraction of samples in which its index (``values``, by
    run label) is below RAC's on the same sample. Adds to ``targets`` each run's index
    and each such POFC run's log ratio against RAC, their names followed by ``suffix``."""
    paired: dict[str, float] = {}
    for label, _, _ in spec.runs:
        targets[label + suffix] = values[label]
    rac = values.get(spec.reference_rac) if spec.reference_rac else None
    if rac is None:
        return paired
    for label, ctl, _ in spec.runs:
        if ctl == "pofc" and len(rac) == len(values[label]):
            paired[label] = float(np.mean(values[label] < rac)) if len(rac) else math.nan
            with np.errstate(divide="ignore", invalid="ignore"):
                targets[f"log({label}/{spec.reference_rac}){suffix}"] = np.log(values[label]) - np.log(rac)
    return paired


def _pawn_floor(spec: Any, y: np.ndarray) -> float:
    """The PAWN index a parameter without influence gets for ``y`` at this many
    samples: the median over :data:`PAWN_DUMMIES` columns of uniform random numbers
    (seeded by the study's seed), analysed exactly as the parameters are."""
    from SALib.analyze import pawn
    from scipy.stats import rankdata

    dummies = np.random.default_rng(spec.seed).random((len(y), PAWN_DUMMIES))
    problem = {"num_vars": PAWN_DUMMIES, "names": [f"dummy{j}" for j in range(PAWN_DUMMIES)],
               "bounds": [[0.0, 1.0]] * PAWN_DUMMIES}
    res = pawn.analyze(problem, dummies, rankdata(y), S=10, seed=spec.seed % (2**32))
    return float(np.median(res["median"]))


def _pawn(spec: Any, X: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """SALib's PAWN index (median KS distance over 10 slices) of each parameter for
    ``y``, computed on ``y``'s ranks: the Kolmogorov-Smirnov distance depends on the
    order alone, so it is the same as on the values where every run finished, and a
    failure (+inf, or -inf in a log ratio) takes its place in that order."""
    from SALib.analyze import pawn
    from scipy.stats import rankdata

    y = rankdata(y)

    bounds = []
    for j, d in enumerate(spec.distributions):
        lo, hi = float(np.min(X[:, j])), float(np.max(X[:, j]))
        bounds.append([lo, hi if hi > lo else lo + 1.0])
    problem = {"num_vars": len(spec.distributions), "names": [d.name for d in spec.distributions], "bounds": bounds}
    res = pawn.analyze(problem, X, y, S=10, seed=spec.seed % (2**32))
    return {name: float(v) for name, v in zip(problem["names"], res["median"])}


