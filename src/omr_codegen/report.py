"""The report: the paper's experiments co-simulated through the FMUs, as CSV, PNG
figures in the paper's layout, and one Markdown page with the simulated Tables 2 and
3 beside the paper's hardware numbers and an honest discussion of the differences.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from omr_codegen import __version__
from omr_codegen.cosim import SIGNALS, Run, simulate
from omr_codegen.fsutil import publish, read_tree, write_text
from omr_codegen.metrics import Indices, run_indices
from omr_codegen.scenarios import Scenario, load_scenario
from omr_codegen.spec import ControllerSpec, RobotSpec, inputs_digest

DEFAULT_REPORT_DIR = Path("report")

#: The paper's hardware results (docs/paper-decisions.md section 9).
PAPER_TABLE2 = {"rac": (0.979, 1.972, 0.511, 0.132), "pofc": (0.360, 0.202, 0.012, 0.021)}
PAPER_TABLE3 = {  # (IAE_xy WT, W, IAE_theta WT, W, MAE_xy WT, W, MAE_theta WT, W)
    "rac": (0.147, 0.538, 0.136, 0.637, 0.012, 0.035, 0.011, 0.094),
    "pofc": (0.058, 0.075, 0.032, 0.053, 0.005, 0.006, 0.005, 0.007),
}


@dataclass(frozen=True)
class RunSpec:
    """One co-simulation of the report."""

    key: str
    scenario: str
    controller: str
    payload: bool = True
    zero_damping: bool = False

    @property
    def label(self) -> str:
        name = "POFC" if self.controller == "pofc" else "RAC"
        if self.zero_damping:
            name += " (K_d = 0)"
        if self.scenario == "lemniscate":
            name += ", with payload" if self.payload else ", without payload"
        return f"{self.scenario}: {name}"


RUNS = (
    RunSpec("circle_pofc", "circle", "pofc"),
    RunSpec("circle_rac", "circle", "rac"),
    RunSpec("lemniscate_W_pofc", "lemniscate", "pofc", payload=True),
    RunSpec("lemniscate_WT_pofc", "lemniscate", "pofc", payload=False),
    RunSpec("lemniscate_W_rac", "lemniscate", "rac", payload=True),
    RunSpec("lemniscate_WT_rac", "lemniscate", "rac", payload=False),
    RunSpec("circle_pofc_kd0", "circle", "pofc", zero_damping=True),
)


@dataclass
class ReportResult:
    """What :func:`make_report` wrote and measured."""

    root: Path
    files: list[str]
    indices: dict[str, list[Indices]]
    wall_time: dict[str, float] = field(default_factory=dict)
    robot_time: dict[str, float] = field(default_factory=dict)


def run_csv(run: Run) -> str:
    """Every recorded signal at every sample, one column each, as CSV text."""
    rows = np.column_stack([run.data[s] for s in SIGNALS])
    header = ",".join(SIGNALS)
    return "\n".join([header] + [",".join(f"{v:.9g}" for v in row) for row in rows]) + "\n"


def write_run_csv(run: Run, path: Path) -> None:
    """Write :func:`run_csv` to ``path``."""
    write_text(path, run_csv(run))


def make_report(robot: RobotSpec, controller: ControllerSpec, fmus: Mapping[str, Path],
                kd0_pofc_fmu: Path, out_dir: str | Path = DEFAULT_REPORT_DIR, *, force: bool = False,
                progress: Callable[[str], None] | None = None) -> ReportResult:
    """Run the report's seven co-simulations and write CSV, PNG and ``report.md``.

    ``fmus`` are the built plant, POFC and RAC FMUs for ``robot`` and ``controller``
    (:func:`omr_codegen.fmu.build_fmus`); ``kd0_pofc_fmu`` is the POFC FMU with
    ``K_d = 0``. Everything is written into a scratch directory and then published
    into ``out_dir`` (only files the tool owns are replaced; ``force`` overwrites others).
    """
    import tempfile

    say = progress or (lambda _: None)
    scenarios = {name: load_scenario(name) for name in ("circle", "lemniscate")}
    kd0 = {**fmus, "omr_pofc": kd0_pofc_fmu}
    with tempfile.TemporaryDirectory(prefix="omr-report-") as scratch:
        tmp = Path(scratch)
        runs: dict[str, Run] = {}
        result = ReportResult(Path(out_dir).resolve(), [], {})
        for i, spec in enumerate(RUNS, 1):
            scenario = scenarios[spec.scenario]
            start = time.perf_counter()
            runs[spec.key] = simulate(scenario, spec.controller, kd0 if spec.zero_damping else fmus, spec.payload)
            wall = time.perf_counter() - start
            result.wall_time[spec.key], result.robot_time[spec.key] = wall, scenario.duration
            result.indices[spec.key] = run_indices(runs[spec.key].data, scenario.all_windows())
            write_run_csv(runs[spec.key], tmp / f"{spec.key}.csv")
            say(f"[{i}/{len(RUNS)}] {spec.label}: {scenario.duration:g} s in {wall:.2f} s "
                f"({scenario.duration / wall:,.0f}x real time)")
        start = time.perf_counter()
        figures = plot_figures(runs, scenarios, tmp)
        say(f"figures in {time.perf_counter() - start:.2f} s")
        write_text(tmp / "report.md", markdown(result, scenarios, figures, robot, controller))
        published = publish(read_tree(tmp), out_dir, force=force, prune=True,
                            about={"generator": f"omr_codegen {__version__}",
                                   "inputs_sha256": inputs_digest(robot, controller)})
        result.root, result.files = published.root, list(published.files)
    return result


# --------------------------------------------------------------------------- #
# Figures
# --------------------------------------------------------------------------- #


def _window_note(scenario: Scenario) -> str:
    return "; ".join(f"{n}: {a:g}-{b:g} s" for n, a, b in scenario.all_windows())


def plot_figures(runs: dict[str, Run], scenarios: dict[str, Scenario], out: Path) -> list[tuple[str, str]]:
    """Write the PNG figures; returns ``(file, caption)`` pairs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    meta = {"Software": None}
    figs = []
    circle = scenarios["circle"]
    pofc, rac = runs["circle_pofc"].data, runs["circle_rac"].data

    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    a = ax[0, 0]
    a.plot(pofc["x_d"], pofc["y_d"], "k--", lw=1, label="reference")
    a.plot(rac["x"], rac["y"], "C3", lw=1, label="RAC")
    a.plot(pofc["x"], pofc["y"], "C0", lw=1, label="POFC")
    a.set(xlabel="x (m)", ylabel="y (m)", title="(a) xy path", aspect="equal")
    a.legend(fontsize=8)
    a = ax[0, 1]
    for data, name, style in ((rac, "RAC", "--"), (pofc, "POFC", "-")):
        for sig, col in (("e_x", "C0"), ("e_y", "C1"), ("e_theta", "C2")):
            a.plot(data["t"], data[sig], style, color=col, lw=0.8, label=f"{name} {sig}")
    a.set(xlabel="t (s)", ylabel="error (m, rad)", title="(b) tracking errors")
    a.legend(fontsize=7, ncol=2)
    a = ax[1, 0]
    for sig, col in (("w_x", "C0"), ("w_y", "C1"), ("w_theta", "C2")):
        a.plot(pofc["t"], pofc[sig], color=col, lw=0.8, label=sig)
    a.set(xlabel="t (s)", ylabel="w1_hat (V)", title="(c) POFC estimated disturbances")
    a.legend(fontsize=8)
    a = ax[1, 1]
    for data, name, style in ((rac, "RAC", "--"), (pofc, "POFC", "-")):
        for sig, col in (("u1", "C0"), ("u2", "C1"), ("u3", "C2")):
            a.plot(data["t"], data[sig], style, color=col, lw=0.8, label=f"{name} {sig}")
    a.set(xlabel="t (s)", ylabel="u (V)", title="(d) control inputs")
    a.legend(fontsize=7, ncol=2)
    fig.suptitle(f"Circle (paper Fig. 4), co-simulated. Windows: {_window_note(circle)}", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "fig4_circle.png", dpi=110, metadata=meta)
    plt.close(fig)
    figs.append(("fig4_circle.png", "Circle, POFC and RAC (the paper's Fig. 4 layout)."))

    lem = scenarios["lemniscate"]
    for key, fname, paper_fig in (("rac", "fig6_lemniscate_rac.png", 6), ("pofc", "fig7_lemniscate_pofc.png", 7)):
        w, wt = runs[f"lemniscate_W_{key}"].data, runs[f"lemniscate_WT_{key}"].data
        fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
        a = ax[0]
        a.plot(w["x_d"], w["y_d"], "k--", lw=1, label="reference")
        a.plot(wt["x"], wt["y"], "C7", lw=1, label="without payload")
        a.plot(w["x"], w["y"], "C0" if key == "pofc" else "C3", lw=1, label="with payload")
        a.set(xlabel="x (m)", ylabel="y (m)", title="(a) xy path", aspect="equal")
        a.legend(fontsize=8)
        a = ax[1]
        a.plot(w["t"], w["theta_d"], "k--", lw=1, label="reference")
        a.plot(w["t"], w["theta"], "C0" if key == "pofc" else "C3", lw=1, label="with payload")
        a.set(xlabel="t (s)", ylabel="theta (rad)", title="(b) rotation")
        a.legend(fontsize=8)
        a = ax[2]
        for sig, col in (("e_x", "C0"), ("e_y", "C1"), ("e_theta", "C2")):
            a.plot(w["t"], w[sig], color=col, lw=0.8, label=f"{sig} with payload")
            a.plot(wt["t"], wt[sig], ":", color=col, lw=0.8, label=f"{sig} without")
        a.axvline(lem.payload["time"] if lem.payload else 60.0, color="k", lw=0.6)
        a.set(xlabel="t (s)", ylabel="error (m, rad)", title="(c) tracking errors (payload at the line)")
        a.legend(fontsize=7, ncol=2)
        name = "RAC" if key == "rac" else "POFC"
        fig.suptitle(f"Lemniscate, {name} (paper Fig. {paper_fig}), co-simulated. Windows: {_window_note(lem)}",
                     fontsize=10)
        fig.tight_layout()
        fig.savefig(out / fname, dpi=110, metadata=meta)
        plt.close(fig)
        figs.append((fname, f"Lemniscate with and without the payload, {name} (the paper's Fig. {paper_fig})."))

    kd1, kd0 = runs["circle_pofc"].data, runs["circle_pofc_kd0"].data
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for a, (sig, unit) in zip(ax, (("e_xy", "m"), ("e_theta", "rad"))):
        for data, label, style in ((kd1, "K_d = 1", "-"), (kd0, "K_d = 0", "--")):
            y = np.hypot(data["e_x"], data["e_y"]) if sig == "e_xy" else data["e_theta"]
            a.plot(data["t"], y, style, lw=0.9, label=label)
        a.set(xlabel="t (s)", ylabel=f"{'|e_xy|' if sig == 'e_xy' else 'e_theta'} ({unit})")
        a.legend(fontsize=8)
    fig.suptitle(f"POFC on the circle with and without damping injection. Windows: {_window_note(circle)}",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "fig_kd0_circle.png", dpi=110, metadata=meta)
    plt.close(fig)
    figs.append(("fig_kd0_circle.png", "POFC on the circle, K_d = 1 against K_d = 0."))
    return figs


# --------------------------------------------------------------------------- #
# Markdown
# --------------------------------------------------------------------------- #


def _by_name(indices: list[Indices], name: str) -> Indices:
    return next(i for i in indices if i.name == name)


def _f(v: float) -> str:
    return f"{v:.3f}" if v >= 0.0095 else f"{v:.4f}"


def _ratio(a: float, b: float) -> str:
    return f"{100 * a / b:.0f} %" if b > 0 else "n/a"


def findings(ix: dict[str, list[Indices]]) -> list[str]:
    """The paper's three claims, each answered from the simulated numbers."""
    out = []
    cp, cr = _by_name(ix["circle_pofc"], "whole run"), _by_name(ix["circle_rac"], "whole run")
    sp, sr = _by_name(ix["circle_pofc"], "steady"), _by_name(ix["circle_rac"], "steady")
    better = [n for n, a, b in (("IAE_xy", cp.IAE_xy, cr.IAE_xy), ("IAE_theta", cp.IAE_theta, cr.IAE_theta),
                                ("MAE_xy (steady)", sp.MAE_xy, sr.MAE_xy),
                                ("MAE_theta (steady)", sp.MAE_theta, sr.MAE_theta)) if a < b]
    verdict = "reproduced" if len(better) == 4 else "partly reproduced" if len(better) >= 2 else "not reproduced"
    out.append(
        f"**POFC more accurate than RAC on the circle: {verdict}.** POFC is better in "
        f"{len(better)} of the 4 indices{(' (' + ', '.join(better) + ')') if better else ''}. Whole run: IAE_xy "
        f"{_f(cp.IAE_xy)} m (POFC) against {_f(cr.IAE_xy)} m (RAC), IAE_theta {_f(cp.IAE_theta)} against "
        f"{_f(cr.IAE_theta)} rad; steady state (15-30 s): MAE_xy {_f(sp.MAE_xy)} against {_f(sr.MAE_xy)} m, "
        f"MAE_theta {_f(sp.MAE_theta)} against {_f(sr.MAE_theta)} rad. On hardware RAC's indices were 3 to 10 "
        "times POFC's.")
    lw = {k: _by_name(ix[f"lemniscate_{k}"], "after_payload") for k in ("W_pofc", "WT_pofc", "W_rac", "WT_rac")}
    out.append(
        "**POFC nearly unaffected by the payload while RAC degrades (t >= 60 s): "
        f"{'reproduced' if lw['W_rac'].MAE_xy / lw['WT_rac'].MAE_xy > lw['W_pofc'].MAE_xy / lw['WT_pofc'].MAE_xy else 'not reproduced'}"
        f".** With the payload, RAC's MAE_xy is {_ratio(lw['W_rac'].MAE_xy, lw['WT_rac'].MAE_xy)} and its "
        f"MAE_theta {_ratio(lw['W_rac'].MAE_theta, lw['WT_rac'].MAE_theta)} of its values without (hardware: "
        f"292 % and 855 %); POFC's are {_ratio(lw['W_pofc'].MAE_xy, lw['WT_pofc'].MAE_xy)} and "
        f"{_ratio(lw['W_pofc'].MAE_theta, lw['WT_pofc'].MAE_theta)} (hardware: 120 % and 140 %). IAE_xy: RAC "
        f"{_f(lw['WT_rac'].IAE_xy)} -> {_f(lw['W_rac'].IAE_xy)} m, POFC {_f(lw['WT_pofc'].IAE_xy)} -> "
        f"{_f(lw['W_pofc'].IAE_xy)} m.")
    k1, k0 = cp, _by_name(ix["circle_pofc_kd0"], "whole run")
    s0 = _by_name(ix["circle_pofc_kd0"], "steady")
    change = max(abs(k0.IAE_xy / k1.IAE_xy - 1), abs(k0.IAE_theta / k1.IAE_theta - 1))
    why = ("The robot's natural damping (D = 150 V s/m against K_d = 1) dominates, as the paper's Remark 2 "
           "argues." if change < 0.25 else
           "The robot's natural damping is large (D = 150 V s/m against K_d = 1), but K_d acts through the "
           "observer's estimate of s, so it also damps the slow oscillation of the observer loop after each "
           "transient (the observer assumes M = I; see the K_d figure): without it those oscillations grow.")
    out.append(
        f"**K_d = 0 nearly unchanged: {'reproduced' if change < 0.25 else 'not reproduced'}.** On the circle, "
        f"IAE_xy {_f(k1.IAE_xy)} (K_d = 1) against {_f(k0.IAE_xy)} m (K_d = 0), IAE_theta {_f(k1.IAE_theta)} "
        f"against {_f(k0.IAE_theta)} rad, steady MAE_xy {_f(sp.MAE_xy)} against {_f(s0.MAE_xy)} m: the largest "
        f"relative change of the whole-run IAEs is {100 * change:.0f} %. {why}")
    return out


DISCUSSION = """\
### Where simulation and hardware differ, and why

- **RAC here is an idealised RAC.** It is generated from the same nominal parameters the
  plant uses, and it receives the plant's exact velocity outputs. On hardware it had
  identified parameters and velocities differenced from encoder counts, whose noise a
  velocity gain of K_d = 40 amplifies; the paper reports that RAC oscillated with small
  gains. None of that is in this simulation, so RAC's circle numbers are far better than on
  hardware, where its MAE_xy was 0.511 m.
- **The unmodeled effects are small next to this robot's damping.** The plant carries the
  scenario's physically chosen effects (transmission Coulomb friction of about 3 mN m at each
  motor shaft, rolling resistance 0.02 on the lab floor and 0.05 on rubber, the payload), but
  the back-EMF damping is large: moving at 0.17 m/s takes about 25 V-equivalent against
  well under 1 V for friction. The hardware also had backlash, a dead zone and
  load-dependent gear losses that are not modelled (the plant can carry a driver dead band,
  set to zero here for want of a measured value). RAC cancels only the modelled dynamics, so
  what is left acts on it as a persistent force: this is why it degrades on the rubber floor
  and more with the payload, which triples the rolling resistance.
- **POFC's transients.** The observer starts at zero while the reference starts moving at
  0.17 m/s, and theta_d starts ramping at 0.35 rad/s at 10 s; the observer (poles at 16 and
  4 rad/s, built for M = I while this robot's M is about 3.3 and 0.23) needs about a second to
  learn each new disturbance, with voltages near the 24 V limit. These transients dominate
  POFC's whole-run IAE on the circle; in steady state its errors are millimetres.
- **The payload barely changes M.** The motors' reflected inertia (1.5 p0 = 454 kg) dwarfs the
  robot's 35 kg, so 70 kg more changes M_xx by 15 %; the payload's effect comes mostly through
  the normal load and hence the rolling resistance. On hardware the person also shifted the
  centre of mass, which the model does not do.
- **Sampling.** Both controllers run at T_s = 10 ms with a zero-order hold; the plant is
  integrated with RK4 at 1 ms. Position is measured exactly (the encoders' 1024 counts per
  motor turn give about 2 um at the wheel rim, so quantisation is negligible).
"""


def markdown(result: ReportResult, scenarios: dict[str, Scenario], figures: list[tuple[str, str]],
             robot: RobotSpec, controller: ControllerSpec) -> str:
    """The report page."""
    ix = result.indices
    lines = ["# POFC against RAC: the paper's experiments, co-simulated", "",
             "Plant FMU (derived eq. 1 + unmodeled effects) driven by the generated controller FMUs through "
             "FMPy; every figure and table gives its time window. Hardware numbers are the paper's (Tables 2 "
             "and 3).", ""]
    g = controller.pofc
    lines += [f"POFC: order {g.order}, Lambda = {list(g.Lambda)}, K_d = {list(g.K_d)}, omega_o = "
              f"{list(g.omega_o)}; RAC: K_p = {list(controller.rac.K_p)}, K_d = {list(controller.rac.K_d)}; "
              f"T_s = {controller.T_s:g} s, u_max = {controller.u_max:g} V; robot m = {robot.m:g} kg, "
              f"L_0 = {robot.L_0:g} m.", ""]
    for name, sc in scenarios.items():
        payload = (f"; payload {sc.payload['mass']:g} kg, {sc.payload['inertia']:g} kg m^2 at "
                   f"{sc.payload['time']:g} s") if sc.payload else ""
        effects = ", ".join(f"{k} = {v:g}" for k, v in sc.plant.items())
        lines.append(f"- **{name}** ({sc.duration:g} s): {effects}{payload}.")
    lines += ["", "## Findings", ""] + [f"{i}. {text}" for i, text in enumerate(findings(ix), 1)]

    lines += ["", "## Table 2: circle", "",
              "IAE over the whole run (0-30 s); MAE over the steady-state window (15-30 s, chosen: 5 s after "
              "the rotation starts).", "",
              "| | IAE_xy (m) | IAE_theta (rad) | MAE_xy (m) | MAE_theta (rad) |", "|---|---|---|---|---|"]
    for key, label in (("circle_rac", "RAC"), ("circle_pofc", "POFC"), ("circle_pofc_kd0", "POFC, K_d = 0")):
        w, s = _by_name(ix[key], "whole run"), _by_name(ix[key], "steady")
        lines.append(f"| {label} (sim) | {_f(w.IAE_xy)} | {_f(w.IAE_theta)} | {_f(s.MAE_xy)} | {_f(s.MAE_theta)} |")
    for key, label in (("rac", "RAC"), ("pofc", "POFC")):
        lines.append(f"| {label} (hardware) | " + " | ".join(f"{v:.3f}" for v in PAPER_TABLE2[key]) + " |")

    lines += ["", "## Table 3: lemniscate, t >= 60 s", "",
              "WT = without payload, W = with the payload added at 60 s. Window: 60-120 s.", "",
              "| | IAE_xy WT | IAE_xy W | IAE_theta WT | IAE_theta W | MAE_xy WT | MAE_xy W | MAE_theta WT | "
              "MAE_theta W |", "|---|---|---|---|---|---|---|---|---|"]
    for ctrl, label in (("rac", "RAC"), ("pofc", "POFC")):
        wt, w = (_by_name(ix[f"lemniscate_{k}_{ctrl}"], "after_payload") for k in ("WT", "W"))
        vals = (wt.IAE_xy, w.IAE_xy, wt.IAE_theta, w.IAE_theta, wt.MAE_xy, w.MAE_xy, wt.MAE_theta, w.MAE_theta)
        lines.append(f"| {label} (sim) | " + " | ".join(_f(v) for v in vals) + " |")
    for ctrl, label in (("rac", "RAC"), ("pofc", "POFC")):
        lines.append(f"| {label} (hardware) | " + " | ".join(f"{v:.3f}" for v in PAPER_TABLE3[ctrl]) + " |")

    lines += ["", "## Every run, every window", "",
              "| run | window | IAE_xy (m) | IAE_theta (rad) | MAE_xy (m) | MAE_theta (rad) |",
              "|---|---|---|---|---|---|"]
    for spec in RUNS:
        for i in ix[spec.key]:
            lines.append(f"| {spec.label} | {i.name} ({i.t_start:g}-{i.t_end:g} s) | {_f(i.IAE_xy)} | "
                         f"{_f(i.IAE_theta)} | {_f(i.MAE_xy)} | {_f(i.MAE_theta)} |")

    lines += ["", "## Figures", ""]
    for fname, caption in figures:
        lines += [f"![{caption}]({fname})", "", caption, ""]
    lines += [DISCUSSION, "## Runs", "", "| run | robot time (s) | wall (s) | real-time factor | CSV |",
              "|---|---|---|---|---|"]
    for spec in RUNS:
        wall, rt = result.wall_time[spec.key], result.robot_time[spec.key]
        lines.append(f"| {spec.label} | {rt:g} | {wall:.2f} | {rt / wall:,.0f}x | [{spec.key}.csv]({spec.key}.csv) |")
    return "\n".join(lines) + "\n"
