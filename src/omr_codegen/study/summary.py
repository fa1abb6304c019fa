"""A study's summary: its Markdown page, its console lines, its JSON record, and reading
a finished study back (what ``omr-codegen report --study DIR`` embeds).

:func:`markdown` writes ``summary.md`` (deterministic: no dates, no timings);
:func:`console_lines` what ``omr-codegen study`` prints at its end;
:func:`summary_record` ``summary.json`` (:data:`SUMMARY_FORMAT`,
:data:`SUMMARY_VERSION`); :func:`read_study` reads a finished study's directory from
its ``summary.json`` into a :class:`FinishedStudy`, checked against the directory's
manifest. The number and gain texts are shared with :mod:`omr_codegen.report`.
Depends on :mod:`.spec` and :mod:`.analysis`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from omr_codegen import __version__
from omr_codegen.spec import ControllerSpec
from omr_codegen.study.analysis import PAWN_MIN_SAMPLES, Summary, as_mapping, as_real, as_text, as_whole
from omr_codegen.study.spec import wheel_of_distance

__all__ = ["SUMMARY_FORMAT", "SUMMARY_VERSION", "INDEX_UNITS", "sensing_text", "number_text", "value_text",
           "gains_by_name", "gains_text", "markdown", "console_lines", "summary_record", "FinishedStudy",
           "read_study"]

#: What ``summary.json`` says it is (its ``format`` and ``version``): :func:`read_study`
#: reads this version only. Version 1 added the header (the study's name, samples,
#: scenario, robot, controller and figures) to the statistics; version 2 the controller
#: file itself (``controller``) and each POFC run's gain set (``gain_sets``: the run's
#: label, the set's name, its POFC gains), without which a run labelled ``pofc`` cannot
#: say whether it used the controller file's gains or a ``[pofc_gains.NAME]`` table's;
#: version 3 each run's saturation (``saturated``, ``saturation``, ``saturation_sample``,
#: ``worst_saturation``), Spearman's rho with each parameter's distance from its nominal
#: value (``sensitivity_abs``) and those values (``nominal``), PAWN's no-influence level
#: per target (``pawn_floor``), and PAWN computed on the index's ranks, so also where
#: runs failed (before: only where every run finished).
SUMMARY_FORMAT = "omr-codegen study summary"
SUMMARY_VERSION = 3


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
    """``"order 2, Lambda [16, 16, 4], K_d [1, 1, 1], omega_o [16, 16, 4]"``: POFC's input
    gain only where it is not the paper's (``input_gain [b_x, b_y, b_theta]``)."""
    shown = {k: v for k, v in gains_by_name(gains).items()
             if k != "b_hat" and not (k == "input_gain" and v == "paper")}
    return ", ".join(f"{k} {value_text(v)}" for k, v in shown.items())


def _gain_set_text(spec: Any, label: str, name: str) -> str:
    """The summary page's line on a POFC run's gain set: its gains, and how they differ
    from the controller file's (a ``[pofc_gains]`` table replaces those)."""
    own, c = spec.controller.pofc, dict(spec.gain_sets)[name].pofc
    # without a controller file a robot that is not the paper's has designed gains
    designed = spec.controller_source.startswith("gains designed")
    whose, theirs = ("the designed", "the design's") if designed else ("the controller file's", "the file's")
    origin = (f"{whose} gains (gain set `{name}`)" if name == "base" and c == own else
              f"gain set `{name}` (its [pofc_gains.{name}] table)")
    versus = f"{whose} POFC gains" if c == own else f"not {whose} POFC gains: " + ", ".join(
        f"{k} {value_text(v)} against {theirs} {value_text(getattr(own, k))}"
        for k, v in gains_by_name(c).items() if v != getattr(own, k))
    return f"- run `{label}`: POFC with {origin}: {gains_text(c)}; {versus}"


def _rac_set_text(spec: Any, label: str, name: str) -> str:
    """The summary page's line on a RAC run's gains (the controller's, or its
    ``[rac_gains.NAME]`` table's), with their slowest error pole."""
    import numpy as np

    c = spec.rac_controller(name).rac
    slowest = min(min(abs(r) for r in np.roots([1.0, kd, kp])) for kp, kd in zip(c.K_p, c.K_d))
    name = name or spec.rac_sets[0][0]
    origin = (f"gain set `{name}` (its [rac_gains.{name}] table)" if spec.rac_gain_sets else
              f"the gains of {spec.controller_source}")
    return f"- run `{label}`: RAC with {origin}: {gains_text(c)} (slowest error pole {slowest:.3g} 1/s)"


def _build_digests_text(fmu_digests: Mapping[str, str]) -> str:
    """Each FMU build digest once, with the FMUs (roles) it builds: ``FMU build digest
    `6150fb1eb69e` (plant, pofc:base, rac)`` (the plant, RAC and the base gains' POFC
    share the robot's and the controller file's digest)."""
    roles: dict[str, list[str]] = {}
    for role, digest in sorted(fmu_digests.items()):
        roles.setdefault(digest, []).append(role)
    return f"FMU build digest{'s' if len(roles) > 1 else ''} " + ", ".join(
        f"`{digest[:12]}` ({', '.join(names)})" for digest, names in roles.items())


def identified_lines(spec: Any) -> list[str]:
    """The summary's paragraph on ``[uncertainty] identified`` (none without it): which
    parameters are drawn jointly from the identified covariance, their means and
    standard deviations, and which samples' draws were not physical and were redrawn."""
    found = getattr(spec, "identified", None)
    if found is None:
        return []
    import numpy as np

    from omr_codegen.study.design import designed

    sd = np.sqrt(np.diag(found.covariance))
    corr = found.covariance / np.outer(sd, sd)
    off = np.abs(corr[np.triu_indices(len(sd), 1)]) if len(sd) > 1 else np.zeros(0)
    lines = ["", f"Drawn jointly from the identified covariance (`{Path(found.where).name}`, sha256 {found.sha256[:12]}): a "
             "multivariate normal around the estimates, which are the plant's base values; the parameters "
             "`identify` held stay at their base values. These draws are correlated, so the sensitivity analysis, "
             "which assumes independent inputs, does not rank them.", "",
             "| identified parameter | estimate | standard deviation |", "|---|---|---|"]
    lines += [f"| {n} | {m:.6g} | {s:.3g} |" for n, m, s in zip(found.names, found.mean, sd)]
    if off.size:
        lines += ["", f"Largest correlation between two of them, in magnitude: {off.max():.3f}."]
    redrawn = designed(spec)[1]
    if redrawn:
        lines += ["", f"{len(redrawn)} of the {spec.samples} draws were not physical and were drawn again "
                  "(seeded by the study's seed and the sample): " + "; ".join(
                      f"sample {i}: {', '.join(bad)}" for i, bad in redrawn[:20]) + ("; ..." if len(redrawn) > 20
                                                                                 else "") + "."]
    else:
        lines += ["", "Every draw was physical: none was drawn again."]
    return lines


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
             f"- gains from {spec.controller_source}",
             *(_gain_set_text(spec, label, name) for label, ctl, name in spec.runs if ctl == "pofc"),
             *(_rac_set_text(spec, label, name) for label, ctl, name in spec.runs if ctl == "rac"),
             *([f"- \"beats RAC\" and the paired log ratios compare with run `{spec.reference_rac}` (the first RAC "
                "gain set)"] if len(spec.rac_sets) > 1 and "rac" in spec.controllers else []),
             f"- stated accuracy: {col} < {summary.below:g} {unit}", ""]
    from omr_codegen.spec import plant_start_values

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
        wheels = [w for w in map(wheel_of_distance, spec.recorded) if w is not None]
        if wheels:
            lines += ["", "Wheel i's drawn distance d moves its contact point along the ray from the centre through "
                      "wheel i's contact point (x_i, y_i) on the true robot: (x, y) = (x_i, y_i) d / hypot(x_i, y_i); "
                      + "; ".join(
                          f"wheel {w}: ({spec.plant_base[f'wheel{w}_x']:.6g}, {spec.plant_base[f'wheel{w}_y']:.6g}) m"
                          for w in wheels) + "."]
    elif getattr(spec, "identified", None) is None:
        lines.append("No parameter is sampled: every sample is the same plant.")
    lines += identified_lines(spec)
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
            clipped = f", at u_max {100 * r.worst_saturation:.1f} % of the run" if r.worst_saturation > 0 else ""
            lines.append(f"- worst {r.label} (sample {r.worst_sample}, {r.worst_status}{clipped}): "
                         + ", ".join(f"{k} = {v:.4g}" for k, v in r.worst_parameters.items()))
    lines += _saturation_lines(spec, summary)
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
    lines += _sensitivity_lines(spec, summary)
    if figs:
        lines += ["", "## Figures", ""]
        lines += [f"![{cap}]({name})\n\n{cap}\n" for name, cap in figs]
    return "\n".join(lines).rstrip() + "\n"


def _saturation_lines(spec: Any, summary: Summary) -> list[str]:
    """The summary's "Saturation" section: per run, how many runs had a motor clipped
    at u_max at some sample, and for how long (median, 95th percentile and longest,
    as a fraction of the run and in seconds)."""
    duration = spec.scenario.duration
    lines = ["", "## Saturation", "",
             f"A run saturates while a motor's |u| is at u_max = {spec.controller.u_max:g} V (the controller clips it "
             "there); time at u_max is the fraction of the run's samples so clipped, over the whole run "
             f"({duration:g} s). A run saturated throughout the last window is a failure above (status saturated); "
             "an FMU error records no saturation.", "",
             "| run | runs that saturate | time at u_max: median / 95th percentile / longest (sample) |",
             "|---|---|---|"]
    for r in summary.runs:
        share = f"{r.saturated} of {r.samples}" + (f" ({100 * r.saturated / r.samples:.1f} %)" if r.saturated else "")
        med, p95, top = r.saturation
        how = (f"{100 * med:.1f} % / {100 * p95:.1f} % / {100 * top:.1f} % = {top * duration:.3g} s "
               f"(#{r.saturation_sample})" if r.saturated else "-")
        lines.append(f"| {r.label} | {share} | {how} |")
    return lines


def _ranked(summary: Summary, target: str) -> list[str]:
    """The parameters of ``target``, most influential first: by PAWN where the study
    computed it for that target, else by the larger |Spearman rho| of the two."""
    rho, near = summary.sensitivity[target], summary.sensitivity_abs.get(target, {})
    pawn = summary.pawn.get(target)

    def weight(n: str) -> float:
        if pawn is not None:
            return pawn.get(n, math.nan)
        return max(abs(rho.get(n, math.nan)), abs(near.get(n, math.nan)))

    return sorted((n for n in rho if not math.isnan(weight(n))), key=lambda n: -weight(n))


def _sensitivity_lines(spec: Any, summary: Summary) -> list[str]:
    """The summary's "Which parameters drive it" section: PAWN first (it sees an
    effect of any shape), then Spearman's rho with each parameter's value and with its
    distance from the nominal value; the three most influential parameters per
    target, then the table of every one."""
    if not summary.sensitivity:
        return []

    def rhos(target: str, n: str) -> str:
        a, b = summary.sensitivity[target].get(n, math.nan), summary.sensitivity_abs.get(target, {}).get(n, math.nan)
        return " / ".join("n/a" if math.isnan(v) else f"{v:+.2f}" for v in (a, b))

    names = [d.name for d in spec.distributions]
    lines = ["", "## Which parameters drive it", "",
             "Per target (each run's index on the true pose; marked \"(measured)\": on the measured pose; "
             "log(pofc/rac): the paired log ratio, which decides whether POFC beats RAC), from the samples "
             "themselves, failures ranking worst. PAWN leads: SALib's median Kolmogorov-Smirnov distance between "
             "the target's distribution with the parameter in one of 10 slices and its whole distribution (0: no "
             f"influence; it sees an effect of any shape; from {PAWN_MIN_SAMPLES} samples on), with its level for a "
             "parameter of no influence at this many samples (the median PAWN of columns of random numbers): below "
             "it, PAWN says nothing. Beside it, Spearman's "
             "rank correlation with the parameter's value (a monotone effect) / with its distance from the nominal "
             "value x_0, |x - x_0| (an effect that grows away from what the controllers assume in either "
             "direction, V-shaped, which the first misses).", ""]
    for target in summary.sensitivity:
        top = _ranked(summary, target)[:3]
        if top:
            pawn = summary.pawn.get(target, {})
            floor = f" (PAWN of no influence: {summary.pawn_floor[target]:.2f})" if target in summary.pawn_floor else ""
            lines.append(f"- {target}{floor}: " + ", ".join(
                (f"{n} (PAWN {pawn[n]:.2f}; rho {rhos(target, n)})" if n in pawn else f"{n} (rho {rhos(target, n)})")
                for n in top))
    lines += ["", "PAWN (Spearman rho with the value / with |x - x_0|):", "",
              "| target | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for target in summary.sensitivity:
        pawn = summary.pawn.get(target)
        cells = [("n/a" if pawn is None or math.isnan(pawn.get(n, math.nan)) else f"{pawn[n]:.2f}")
                 + f" ({rhos(target, n)})" for n in names]
        note = f" ({summary.omitted[target]} pairs omitted: both failed)" if summary.omitted.get(target) else ""
        lines.append(f"| {target}{note} | " + " | ".join(cells) + " |")
    lines.append("| x_0 (nominal) | " + " | ".join(f"{summary.nominal[n]:.4g}" if n in summary.nominal else "n/a"
                                                for n in names) + " |")
    return lines


def console_lines(summary: Summary) -> list[str]:
    """What ``omr-codegen study`` prints of ``summary`` when it ends: per run the
    headline index's median, 95th percentile and worst (a failure reads "failed", as
    in :func:`markdown`), the fraction meeting the accuracy, the failures and the runs
    that saturate; then the paired fractions."""
    lines = []
    for r in summary.runs:
        failed = sum(r.failures.values())
        lines.append(f"  {r.label:<14} {summary.column}: median {number_text(r.median)}, p95 {number_text(r.p95)}, "
                     f"worst {number_text(r.worst)}; {100 * r.meeting:.1f} % < {summary.below:g}; {failed} failed; "
                     f"{r.saturated} saturate")
    lines += [f"  {label} beats RAC in {100 * v:.1f} % of the samples" for label, v in summary.paired.items()]
    return lines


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
            "gain_sets": [{"run": label, "name": name, "pofc": gains[name].as_dict()["pofc"]}
                          for label, ctl, name in spec.runs if ctl == "pofc"],
            "rac_gain_sets": [{"run": label, "name": name or spec.rac_sets[0][0],
                               "rac": spec.rac_controller(name).as_dict()["rac"]}
                              for label, ctl, name in spec.runs if ctl == "rac"],
            "figures": [list(f) for f in figs], **summary.as_dict()}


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
        figures = [(as_text(name), as_text(caption)) for name, caption in record["figures"]]
        scenario = dict(as_mapping(record["scenario"]))
        controller = ControllerSpec.from_table(as_mapping(record["controller"]))
        if controller.digest() != record["controller_sha256"]:
            raise ValueError("its controller is not the one controller_sha256 names")
        gain_sets = tuple((as_text(g["run"]), as_text(g["name"]),
                           ControllerSpec.from_table({**record["controller"], "pofc": as_mapping(g["pofc"])}))
                          for g in record["gain_sets"])
        summary = Summary.from_dict(record)
        rac_labels = {r["run"] for r in record.get("rac_gain_sets", [])} or {"rac"}
        if sorted(g[0] for g in gain_sets) != sorted(r.label for r in summary.runs if r.label not in rac_labels):
            raise ValueError("its gain_sets are not one for each POFC run")
        study = FinishedStudy(
            root=root.resolve(), name=as_text(record["name"]), samples=as_whole(record["samples"]),
            study_sha256=as_text(record["study_sha256"]), file_sha256=as_text(record["file_sha256"]), scenario=scenario,
            rac_velocity=as_text(record["rac_velocity"]), robot=dict(as_mapping(record["robot"])),
            robot_sha256=as_text(record["robot_sha256"]), controller=controller,
            controller_sha256=as_text(record["controller_sha256"]), gain_sets=gain_sets, summary=summary, figures=())
        as_text(scenario["name"]), as_real(scenario["duration"]), as_mapping(scenario["sensing"])
        windows = [(as_text(n), as_real(a), as_real(b)) for n, a, b in scenario["windows"]]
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
