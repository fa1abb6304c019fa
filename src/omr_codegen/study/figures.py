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
    rac = failed_as_inf(frame[frame["run"] == "rac"].sort_values("sample"), column)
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


