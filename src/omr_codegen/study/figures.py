"""A study's figures: the ECDF of the headline index per run, POFC against RAC paired
per sample, and the sensitivity bars, each on the true pose and (with sensing) on the
measured pose. PNGs without a date or a software stamp, so the same results draw the
same bytes. Depends on :mod:`.analysis`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from omr_codegen.study.analysis import Summary, failed_as_inf

__all__ = ["figures"]


def _ecdf(plt: Any, spec: Any, frame, column: str, below: float, pose: str, path: Path) -> None:
    """The ECDF of ``column`` per run (failures never reach 1), with the accuracy line."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k, (label, _, _) in enumerate(spec.runs):
        v = np.sort(failed_as_inf(frame[frame["run"] == label], column))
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
    rac = failed_as_inf(frame[frame["run"] == spec.reference_rac].sort_values("sample"), column)
    lims = []
    for k, label in enumerate(pofc):
        p = failed_as_inf(frame[frame["run"] == label].sort_values("sample"), column)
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
    ax.set(xlabel=f"{spec.reference_rac} {column}", ylabel=f"POFC {column}", title=title)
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
    if spec.reference_rac and pofc:
        for column, wins, suffix, pose in poses:
            _paired(plt, spec, frame, column, wins, pofc, pose, out / f"paired{suffix}.png")
            made.append((f"paired{suffix}.png", f"{column} of POFC against RAC on the same sample{pose}."))

    if summary.sensitivity:
        _sensitivity(plt, spec, summary, out / "sensitivity.png")
        made.append(("sensitivity.png", "Which parameters drive each target (the index per run, and the paired log "
                     "ratio POFC/RAC): PAWN" + (" (where computed)" if summary.pawn else " (not computed: too few "
                     "samples)") + ", and Spearman's rank correlation with each parameter's value and with its "
                     "distance from the nominal value."))
    return made


def _sensitivity(plt: Any, spec: Any, summary: Summary, path: Path) -> None:
    """Three panels side by side, one bar per parameter and target: PAWN (0 to 1, any
    shape of effect; a dotted line per target at its no-influence level), Spearman's
    rho with the value (-1 to 1, monotone) and with the distance from the nominal value
    (V-shaped). A panel's missing values (PAWN under 20 samples, a constant parameter)
    are drawn as no bar."""
    names = [d.name for d in spec.distributions]
    targets = list(summary.sensitivity)
    panels = [("PAWN (median KS distance)", summary.pawn, (0, 1)),
              ("Spearman rho with the value", summary.sensitivity, (-1, 1)),
              ("Spearman rho with |x - x_0|", summary.sensitivity_abs, (-1, 1))]
    fig, axes = plt.subplots(1, 3, sharey=True,
                             figsize=(12, 0.5 + 0.35 * len(names) * max(1, len(targets)) ** 0.5 + 1))
    height = 0.8 / len(targets)
    for ax, (title, table, xlim) in zip(axes, panels):
        for k, target in enumerate(targets):
            values = [table.get(target, {}).get(n, math.nan) for n in names]
            ax.barh(np.arange(len(names)) + k * height, np.nan_to_num(values), height=height, color=f"C{k}",
                    label=target)
        ax.axvline(0, color="k", lw=0.8)
        ax.set(xlabel=title, xlim=xlim)
    for k, target in enumerate(targets):  # PAWN's no-influence level at this many samples
        if target in summary.pawn_floor:
            axes[0].axvline(summary.pawn_floor[target], color=f"C{k}", ls=":", lw=1)
    axes[0].set_yticks(np.arange(len(names)) + 0.4 - height / 2, names)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Which parameters drive it ({summary.column})")
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
