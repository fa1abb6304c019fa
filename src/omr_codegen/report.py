"""The report: the paper's experiments co-simulated through the FMUs, as CSV, PNG
figures in the paper's layout, and one Markdown page with the simulated Tables 2 and
3 beside the paper's hardware numbers and an honest discussion of the differences;
with finished robustness studies (``report --study DIR``), their summaries and figures
(:func:`load_studies`, :func:`study_section`).
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np

from omr_codegen import __version__
from omr_codegen.cosim import Run, signals, simulate
from omr_codegen.errors import ConfigError
from omr_codegen.fsutil import publish, read_tree, scratch_directory, write_text
from omr_codegen.metrics import Indices, run_indices
from omr_codegen.scenarios import Scenario, load_scenario
from omr_codegen.spec import ControllerSpec, RobotSpec, inputs_digest, is_paper_robot
from omr_codegen.study.summary import INDEX_UNITS, FinishedStudy, gains_by_name, gains_text, number_text, \
    read_study, sensing_text, value_text

if TYPE_CHECKING:  # the model is imported where the report reads it: a run record needs no SymPy
    from omr_codegen.model import RobotModel

DEFAULT_REPORT_DIR = Path("report")

#: The paper's hardware results (docs/paper-decisions.md section 9).
PAPER_TABLE2 = {"rac": (0.979, 1.972, 0.511, 0.132), "pofc": (0.360, 0.202, 0.012, 0.021)}
PAPER_TABLE3 = {  # (IAE_xy WT, W, IAE_theta WT, W, MAE_xy WT, W, MAE_theta WT, W)
    "rac": (0.147, 0.538, 0.136, 0.637, 0.012, 0.035, 0.011, 0.094),
    "pofc": (0.058, 0.075, 0.032, 0.053, 0.005, 0.006, 0.005, 0.007),
}
#: The prototype's encoders, counts per motor turn (section 4).
PAPER_ENCODER_COUNTS = 1024


@dataclass(frozen=True)
class RunSpec:
    """One co-simulation of the report."""

    key: str
    scenario: str
    controller: str
    payload: bool = True
    zero_damping: bool = False
    matched_rac: bool = False

    @property
    def label(self) -> str:
        name = "POFC" if self.controller == "pofc" else "RAC"
        if self.zero_damping:
            name += " (K_d = 0)"
        if self.controller == "rac":
            name += " (bandwidth-matched)" if self.matched_rac else " (the controller file's gains)"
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
    RunSpec("circle_rac_matched", "circle", "rac", matched_rac=True),
    RunSpec("lemniscate_W_rac_matched", "lemniscate", "rac", payload=True, matched_rac=True),
    RunSpec("lemniscate_WT_rac_matched", "lemniscate", "rac", payload=False, matched_rac=True),
)

#: The shipped scenarios the report runs.
REPORT_SCENARIOS = ("circle", "lemniscate")


def report_scenarios() -> list[Scenario]:
    """The scenarios :func:`make_report` runs (for the checks made before it starts)."""
    return [load_scenario(name) for name in REPORT_SCENARIOS]


#: The report's figures (:func:`plot_figures`), by file name.
FIGURES = ("fig4_circle.png", "fig6_lemniscate_rac.png", "fig7_lemniscate_pofc.png", "fig_kd0_circle.png")


def report_outputs(studies: Sequence[FinishedStudy] = ()) -> list[str]:
    """The files :func:`make_report` publishes, sorted: a CSV per run of :data:`RUNS`,
    the :data:`FIGURES`, ``report.md`` and each embedded study's figures under its
    :func:`study_folders` folder. Known before any run, so a verb checks them first
    (:func:`omr_codegen.fsutil.check_outputs`)."""
    names = [f"{spec.key}.csv" for spec in RUNS] + [*FIGURES, "report.md"]
    for study, folder in zip(studies, study_folders(studies)):
        names += [f"{folder}/{name}" for name, _, _ in study.figures]
    return sorted(names)


@dataclass
class ReportResult:
    """What :func:`make_report` wrote and measured."""

    root: Path
    files: list[str]
    indices: dict[str, list[Indices]]
    wall_time: dict[str, float] = field(default_factory=dict)
    robot_time: dict[str, float] = field(default_factory=dict)
    #: True when the runs and figures came from the cache (``wall_time`` is then that of
    #: the runs that filled it).
    cached: bool = False


def run_record(scenario: Scenario, controller_name: str, payload: bool, robot: RobotSpec, robot_where: str,
               controller: ControllerSpec, controller_where: str, precision: str) -> dict[str, Any]:
    """What ``simulate`` records in its manifest about one CSV it writes: the inputs
    that shaped it, each named (where it was read) and by digest, so a later run of
    other inputs into the same name is refused, not silently taken for this one."""
    return {"scenario": scenario.where, "scenario_sha256": scenario.digest(), "robot": robot_where,
            "robot_sha256": robot.digest(), "controller_config": controller_where,
            "controller_sha256": controller.digest(), "controller": controller_name, "payload": bool(payload),
            "precision": precision}


#: The fields of a :func:`run_record` that decide whether two runs are the same, and
#: how the refusal names a difference.
_RUN_FIELDS = (("scenario_sha256", "scenario", "another scenario"), ("robot_sha256", "robot", "another robot"),
               ("controller_sha256", "controller_config", "another controller file"),
               ("controller", "controller", "another controller"), ("payload", "payload", "the payload switched"),
               ("precision", "precision", "another precision"))


def check_run_record(path: Path, previous: Mapping[str, Any] | None, record: Mapping[str, Any]) -> None:
    """Refuse (:class:`~omr_codegen.fsutil.OwnershipError`, which ``--force`` overrides)
    to replace the CSV ``path`` that ``simulate`` wrote from other inputs than
    ``record``: ``previous`` is the simulate stage's manifest record (None if none).
    A CSV it holds no record of (written by an older version) is refused too: what
    it was a run of is not known. A CSV not written by simulate is left to
    :func:`~omr_codegen.fsutil.publish`'s own checks."""
    from omr_codegen.fsutil import OwnershipError, owned_files

    owner = owned_files(path.parent).get(path.name)
    if not (path.exists() or path.is_symlink()) or owner is None or owner.stage != "simulate":
        return
    runs = (previous or {}).get("runs")
    old = runs.get(path.name) if isinstance(runs, dict) else None
    if not isinstance(old, dict):
        raise OwnershipError(path, reason="was written by `omr-codegen simulate` without a record of its inputs "
                             "(an older version wrote it), so it may be a run of others")
    differ = [f"{what} (it is of {old.get(shown)!r})" if shown != "payload" else what
              for key, shown, what in _RUN_FIELDS if old.get(key) != record[key]]
    if differ:
        raise OwnershipError(path, reason=f"was written by `omr-codegen simulate` from other inputs: "
                             f"{', '.join(differ)}")


def run_csv(run: Run) -> str:
    """Every recorded signal at every sample, one column each, as CSV text."""
    columns = list(run.data.dtype.names)
    rows = np.column_stack([run.data[s] for s in columns])
    header = ",".join(columns)
    return "\n".join([header] + [",".join(f"{v:.9g}" for v in row) for row in rows]) + "\n"


def write_run_csv(run: Run, path: Path) -> None:
    """Write :func:`run_csv` to ``path``."""
    write_text(path, run_csv(run))


def make_report(model: RobotModel, robot: RobotSpec, controller: ControllerSpec, fmus: Mapping[str, Path],
                kd0_pofc_fmu: Path, matched_rac_fmu: Path, out_dir: str | Path = DEFAULT_REPORT_DIR, *,
                force: bool = False, progress: Callable[[str], None] | None = None,
                studies: Sequence[FinishedStudy] = (), kd0_loop: Any = None) -> ReportResult:
    """Run the report's co-simulations (:data:`RUNS`) and write CSV, PNG and ``report.md``.

    ``model`` is the model derived for ``robot`` (its numbers enter the prose); ``fmus`` are the built plant, POFC and RAC FMUs for ``robot`` and ``controller``
    (:func:`omr_codegen.fmu.build_fmus`); ``kd0_pofc_fmu`` is the POFC FMU with
    ``K_d = 0`` and ``matched_rac_fmu`` the RAC FMU at POFC's bandwidth
    (:func:`omr_codegen.design.bandwidth_matched_rac`), so RAC is compared at its
    paper gains and at fair ones; ``kd0_loop`` is the K_d = 0 POFC's closed-loop analysis
    (:class:`~omr_codegen.closedloop.ClosedLoopAnalysis`), which its finding quotes. ``studies`` (:func:`load_studies`) are embedded as the section
    "Robustness studies", their figures copied under ``studies/NAME/``. Everything is
    written into a scratch directory and then published into ``out_dir`` (only files
    the tool owns are replaced; ``force`` overwrites others).
    """

    say = progress or (lambda _: None)
    scenarios = {sc.name: sc for sc in report_scenarios()}
    kd0 = {**fmus, "omr_pofc": kd0_pofc_fmu}
    matched = {**fmus, "omr_rac": matched_rac_fmu}
    with scratch_directory("report") as scratch:
        tmp = Path(scratch)
        result = ReportResult(Path(out_dir).resolve(), [], {})
        made, result.cached = _runs_and_figures(fmus, kd0, matched, scenarios, say, tmp)
        result.indices.update(made["indices"])
        result.wall_time.update(made["wall_time"])
        result.robot_time.update(made["robot_time"])
        figures = made["figures"]
        folders = study_folders(studies)
        for study, folder in zip(studies, folders):
            for name, _, data in study.figures:
                (tmp / folder).mkdir(parents=True, exist_ok=True)
                (tmp / folder / name).write_bytes(data)
        write_text(tmp / "report.md", markdown(result, scenarios, figures, model, robot, controller, studies,
                                               kd0_loop))
        about: dict[str, Any] = {"generator": f"omr_codegen {__version__}",
                                 "inputs_sha256": inputs_digest(robot, controller)}
        if studies:
            about["studies"] = {folder: study.study_sha256 for study, folder in zip(studies, folders)}
        files = read_tree(tmp)
        if sorted(files) != report_outputs(studies):  # the list checked up front is the one published
            raise RuntimeError(f"report_outputs() is out of date: the report wrote {sorted(files)}")
        published = publish(files, out_dir, stage="report", force=force, prune=True, about=about)
        result.root, result.files = published.root, list(published.files)
    return result


def _runs_and_figures(fmus: Mapping[str, Path], kd0: Mapping[str, Path], matched: Mapping[str, Path],
                      scenarios: Mapping[str, Scenario], say: Callable[[str], None],
                      tmp: Path) -> tuple[dict[str, Any], bool]:
    """The report's co-simulations (:data:`RUNS`) on these FMUs, their CSVs and figures
    written into the empty directory ``tmp``, and their indices: ``({"files": {name:
    bytes}, "indices", "wall_time", "robot_time", "figures"}, from_cache)``. A product of the cache (:mod:`omr_codegen.cache`), keyed by the
    SHA-256 of every FMU file, the scenarios' digests and the native master's compiler:
    the same FMUs and scenarios give the same bytes, so a hit runs nothing (its
    ``wall_time`` is that of the runs that made the entry)."""
    import hashlib
    import os

    from omr_codegen import cache

    def digests(which: Mapping[str, Path]) -> dict[str, str]:
        return {role: hashlib.sha256(Path(path).read_bytes()).hexdigest() for role, path in sorted(which.items())}

    def make() -> dict[str, Any]:
        runs: dict[str, Run] = {}
        out: dict[str, Any] = {"indices": {}, "wall_time": {}, "robot_time": {}}
        for i, spec in enumerate(RUNS, 1):
            scenario = scenarios[spec.scenario]
            start = time.perf_counter()
            which = kd0 if spec.zero_damping else matched if spec.matched_rac else fmus
            runs[spec.key] = simulate(scenario, spec.controller, which, spec.payload)
            wall = time.perf_counter() - start
            out["wall_time"][spec.key], out["robot_time"][spec.key] = wall, scenario.duration
            out["indices"][spec.key] = run_indices(runs[spec.key].data, scenario.all_windows())
            write_run_csv(runs[spec.key], tmp / f"{spec.key}.csv")
            say(f"[{i}/{len(RUNS)}] {spec.label}: {scenario.duration:g} s in {wall:.2f} s "
                f"({scenario.duration / wall:,.0f}x real time)")
        start = time.perf_counter()
        out["figures"] = plot_figures(runs, scenarios, tmp)
        say(f"figures in {time.perf_counter() - start:.2f} s")
        out["files"] = {name: path.read_bytes() for name, path in sorted(read_tree(tmp).items())}
        made.append(True)
        return out

    made: list[bool] = []
    parts = {"fmus": digests(fmus), "kd0": digests(kd0), "matched": digests(matched),
             "scenarios": {name: sc.digest() for name, sc in sorted(scenarios.items())},
             "runs": [spec.key for spec in RUNS],
             "master": cache.compiler_identity(os.environ.get("OMR_CC", "gcc"))}
    found = cache.memo("report-runs", parts, make)
    if not made:
        for name, data in found["files"].items():
            (tmp / name).write_bytes(data)
        say(f"{len(RUNS)} runs and their figures from the cache (the same FMUs and scenarios)")
    return found, not made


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
        if lem.payload:
            a.axvline(lem.payload["time"], color="k", lw=0.6)
        a.set(xlabel="t (s)", ylabel="error (m, rad)",
              title="(c) tracking errors" + (" (payload at the line)" if lem.payload else ""))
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


#: A K_d = 0 run counts as "nearly unchanged" when no whole-run IAE moves by more than this.
NEARLY_UNCHANGED = 0.25

#: The window names the scenario files define (``[windows]``) and the report reads.
STEADY, AFTER_PAYLOAD, WHOLE_RUN = "steady", "after_payload", "whole run"


def _window(scenario: Scenario, name: str) -> tuple[float, float]:
    """``(t_start, t_end)`` of a scenario's named window (the whole run included)."""
    for n, a, b in scenario.all_windows():
        if n == name:
            return a, b
    raise ConfigError(f"windows.{name}", "<missing>", "the window [t_start, t_end] the report reads", scenario.where)


def _span(scenario: Scenario, name: str) -> str:
    a, b = _window(scenario, name)
    return f"{a:g}-{b:g} s"


def _gain(values: tuple[float, ...]) -> str:
    """One number when every channel has it, else the list."""
    return f"{values[0]:g}" if len(set(values)) == 1 else "[" + ", ".join(f"{v:g}" for v in values) + "]"


def _slowest_pole(rac: Any) -> float:
    """The slowest error pole of RAC's ``edd + K_d edot + K_p e = 0`` over the channels, 1/s."""
    return min(min(abs(r.real) for r in np.roots([1.0, rac.K_d[j], rac.K_p[j]])) for j in range(3))


def _hardware_ratios() -> tuple[float, float]:
    """The least and the largest of RAC's indices over POFC's on the circle (Table 2)."""
    circle = [r / p for r, p in zip(PAPER_TABLE2["rac"], PAPER_TABLE2["pofc"])]
    return min(circle), max(circle)


@dataclass(frozen=True)
class Facts:
    """The numbers the report's prose quotes, each computed from the robot, the
    controller, the scenarios, the derived model or the plant FMU's spec.

    SI units unless the name says otherwise; ``M_*``, ``D_*`` are eq. 1's entries in
    V s^2/m (V s^2/rad for theta) and V s/m; ``*_volts`` are generalized forces
    divided by ``p2`` (the rim force per volt), as eq. 1's ``tau``.
    """

    m: float
    reflected_mass: float
    M_xx: float
    M_thth: float
    D_xx: float
    circle_speed: float
    circle_rate: float
    circle_t_rotate: float
    damping_volts: float
    friction_volts: float
    friction_scenario: str
    tau_coulomb: dict[str, float]
    c_roll: dict[str, float]
    u_deadband: dict[str, float]
    payload_mass: float
    payload_time: float
    load_factor: float
    payload_M_xx_change: float
    observer_times: dict[float, float]
    h_max: float
    rim_resolution: float


def facts(model: RobotModel, robot: RobotSpec, controller: ControllerSpec, scenarios: dict[str, Scenario]) -> Facts:
    """Compute :class:`Facts` from ``model`` (derived for ``robot``) and the specs."""
    from omr_codegen.fmu import plant_spec
    from omr_codegen.lower import GRAVITY
    from omr_codegen.model import Q, numeric_matrices, substitutions

    num = {k: v.subs(Q[2], 0) for k, v in numeric_matrices(model, robot).items()}
    subs = substitutions(robot)
    p2 = float(model.p2.subs(subs))
    M_xx, M_thth, D_xx = float(num["M"][0, 0]), float(num["M"][2, 2]), float(num["D"][0, 0])
    circle, lem = scenarios["circle"], scenarios["lemniscate"]
    _, dq0, _ = circle.reference(0.0)
    speed = float(np.hypot(dq0[0], dq0[1]))

    def friction(sc: Scenario) -> float:
        """An upper bound: every wheel's Coulomb torque and the whole load's rolling
        resistance opposing the motion, in volts of eq. 1's tau."""
        mass = robot.m + (sc.payload["mass"] if sc.payload else 0.0)
        coulomb = robot.wheel_count * sc.plant["tau_coulomb"] * robot.n / robot.r
        return (coulomb + sc.plant["c_roll"] * mass * GRAVITY) / p2

    worst = max(scenarios, key=lambda k: friction(scenarios[k]))
    payload = lem.payload or {"mass": 0.0, "time": lem.duration}
    order = controller.pofc.order
    h_max = next(v.start for v in plant_spec(robot).variables if v.name == "h_max")
    return Facts(
        m=robot.m, reflected_mass=M_xx * p2 - robot.m, M_xx=M_xx, M_thth=M_thth, D_xx=D_xx,
        circle_speed=speed, circle_rate=circle.reference.rate, circle_t_rotate=circle.reference.t_rotate,
        damping_volts=D_xx * speed, friction_volts=friction(scenarios[worst]), friction_scenario=worst,
        tau_coulomb={k: s.plant["tau_coulomb"] for k, s in scenarios.items()},
        c_roll={k: s.plant["c_roll"] for k, s in scenarios.items()},
        u_deadband={k: s.plant["u_deadband"] for k, s in scenarios.items()},
        payload_mass=payload["mass"], payload_time=payload["time"],
        load_factor=(robot.m + payload["mass"]) / robot.m,
        payload_M_xx_change=payload["mass"] / (M_xx * p2),
        observer_times={w: (order + 2) / w for w in sorted(set(controller.pofc.omega_o), reverse=True)},
        h_max=float(h_max), rim_resolution=2 * np.pi * robot.r / (robot.n * PAPER_ENCODER_COUNTS),
    )


def findings(ix: dict[str, list[Indices]], scenarios: dict[str, Scenario], model: RobotModel, robot: RobotSpec,
             controller: ControllerSpec, kd0_loop: Any = None) -> list[str]:
    """The paper's three claims, each answered from the simulated indices ``ix``.

    Every number in the text comes from ``ix``, the scenarios (windows, payload), the
    robot and controller specs, the derived model or the paper's tables.
    """
    fx = facts(model, robot, controller, scenarios)
    paper = is_paper_robot(robot)
    circle, lem = scenarios["circle"], scenarios["lemniscate"]
    out = []
    cp, cr = _by_name(ix["circle_pofc"], WHOLE_RUN), _by_name(ix["circle_rac"], WHOLE_RUN)
    sp, sr = _by_name(ix["circle_pofc"], STEADY), _by_name(ix["circle_rac"], STEADY)
    compared = (("IAE_xy", cp.IAE_xy, cr.IAE_xy), ("IAE_theta", cp.IAE_theta, cr.IAE_theta),
                (f"MAE_xy ({STEADY})", sp.MAE_xy, sr.MAE_xy), (f"MAE_theta ({STEADY})", sp.MAE_theta, sr.MAE_theta))
    better = [n for n, a, b in compared if a < b]
    verdict = ("reproduced" if len(better) == len(compared) else
               "partly reproduced" if 2 * len(better) >= len(compared) else "not reproduced")
    lo, hi = _hardware_ratios()
    out.append(
        f"**POFC more accurate than RAC on the circle: {verdict}.** POFC is better in "
        f"{len(better)} of the {len(compared)} indices{(' (' + ', '.join(better) + ')') if better else ''}. "
        f"Whole run ({_span(circle, WHOLE_RUN)}): IAE_xy {_f(cp.IAE_xy)} m (POFC) against {_f(cr.IAE_xy)} m (RAC), "
        f"IAE_theta {_f(cp.IAE_theta)} against {_f(cr.IAE_theta)} rad; steady state ({_span(circle, STEADY)}): "
        f"MAE_xy {_f(sp.MAE_xy)} against {_f(sr.MAE_xy)} m, MAE_theta {_f(sp.MAE_theta)} against "
        f"{_f(sr.MAE_theta)} rad." + (f" On hardware RAC's indices were {lo:.1f} to {hi:.0f} times POFC's."
                                      if paper else ""))
    after = _window(lem, AFTER_PAYLOAD)[0]
    lw = {k: _by_name(ix[f"lemniscate_{k}"], AFTER_PAYLOAD) for k in ("W_pofc", "WT_pofc", "W_rac", "WT_rac")}
    robust = lw["W_rac"].MAE_xy / lw["WT_rac"].MAE_xy > lw["W_pofc"].MAE_xy / lw["WT_pofc"].MAE_xy
    hw_rac, hw_pofc = PAPER_TABLE3["rac"], PAPER_TABLE3["pofc"]
    out.append(
        f"**POFC nearly unaffected by the payload while RAC degrades (t >= {after:g} s): "
        f"{'reproduced' if robust else 'not reproduced'}.** With the payload, RAC's MAE_xy is "
        f"{_ratio(lw['W_rac'].MAE_xy, lw['WT_rac'].MAE_xy)} and its MAE_theta "
        f"{_ratio(lw['W_rac'].MAE_theta, lw['WT_rac'].MAE_theta)} of its values without"
        + (f" (hardware: {_ratio(hw_rac[5], hw_rac[4])} and {_ratio(hw_rac[7], hw_rac[6])})" if paper else "")
        + f"; POFC's are {_ratio(lw['W_pofc'].MAE_xy, lw['WT_pofc'].MAE_xy)} "
        f"and {_ratio(lw['W_pofc'].MAE_theta, lw['WT_pofc'].MAE_theta)}"
        + (f" (hardware: {_ratio(hw_pofc[5], hw_pofc[4])} and {_ratio(hw_pofc[7], hw_pofc[6])})" if paper else "")
        + ". IAE_xy: RAC "
        f"{_f(lw['WT_rac'].IAE_xy)} -> {_f(lw['W_rac'].IAE_xy)} m, POFC {_f(lw['WT_pofc'].IAE_xy)} -> "
        f"{_f(lw['W_pofc'].IAE_xy)} m.")
    k1, k0 = cp, _by_name(ix["circle_pofc_kd0"], WHOLE_RUN)
    s0 = _by_name(ix["circle_pofc_kd0"], STEADY)
    change = max(abs(k0.IAE_xy / k1.IAE_xy - 1), abs(k0.IAE_theta / k1.IAE_theta - 1))
    kd = _gain(controller.pofc.K_d)
    damping = f"D_xx = {fx.D_xx:.0f} V s/m against K_d = {kd}"
    remark = ", as the paper's Remark 2 argues" if paper else ""
    why = (f"The robot's natural damping ({damping}) dominates{remark}."
           if change < NEARLY_UNCHANGED else
           f"The robot's natural damping is {damping}, but K_d acts through the observer's estimate of s, so it "
           "also damps the slow oscillation of the observer loop after each transient (the observer assumes "
           "M = I; see the K_d figure): without it those oscillations grow.")
    out.append(
        f"**K_d = 0 nearly unchanged: {'reproduced' if change < NEARLY_UNCHANGED else 'not reproduced'}.** On the "
        f"circle, IAE_xy {_f(k1.IAE_xy)} (K_d = {kd}) against {_f(k0.IAE_xy)} m (K_d = 0), IAE_theta "
        f"{_f(k1.IAE_theta)} against {_f(k0.IAE_theta)} rad, steady MAE_xy {_f(sp.MAE_xy)} against "
        f"{_f(s0.MAE_xy)} m: the largest relative change of the whole-run IAEs is {100 * change:.0f} % "
        f"(\"nearly unchanged\" means at most {100 * NEARLY_UNCHANGED:.0f} %). {why}" + _kd0_loop_text(kd0_loop))
    return out


def _kd0_loop_text(analysis: Any) -> str:
    """What the K_d = 0 POFC's linearised loop says (it runs as the paper's experiment;
    the certificate's gate is not asked of it)."""
    if analysis is None:
        return ""
    if analysis.window is not None and analysis.window.contains(0.6, 1.6):
        return f" Its linearised loop is stable for plant gains in {analysis.window.text()}."
    return (f" Its linearised loop is not asymptotically stable (spectral radius {analysis.radius:.6f} at g = 1: "
            "with K_d = 0 nothing damps the sliding variable but what the observer leaves), so the tool would "
            "not emit this controller; it runs here only as the paper's experiment.")


def _per_scenario(values: dict[str, float], unit: str = "") -> str:
    """``"3 mN m in every scenario"``, or each scenario's value by name."""
    if len(set(values.values())) == 1:
        return f"{next(iter(values.values())):g}{unit} in every scenario"
    return ", ".join(f"{v:g}{unit} on the {k}" for k, v in values.items())


def discussion(ix: dict[str, list[Indices]], scenarios: dict[str, Scenario], model: RobotModel, robot: RobotSpec,
               controller: ControllerSpec) -> str:
    """Where simulation and hardware differ, with every number computed (see :func:`findings`)."""
    fx = facts(model, robot, controller, scenarios)
    circle = scenarios["circle"]
    rac_steady, pofc_steady = _by_name(ix["circle_rac"], STEADY), _by_name(ix["circle_pofc"], STEADY)
    pofc_whole = _by_name(ix["circle_pofc"], WHOLE_RUN)
    before_steady = 1 - pofc_steady.IAE_xy / pofc_whole.IAE_xy if pofc_whole.IAE_xy > 0 else 0.0
    deadband = ("set to zero here for want of a measured value" if not any(fx.u_deadband.values()) else
                "set to " + _per_scenario(fx.u_deadband, " V"))
    omegas = " and ".join(f"{w:g}" for w in fx.observer_times)
    times = " and ".join(f"{t:.2g}" for t in fx.observer_times.values())
    p = controller.pofc.order
    payload_kg = f"{fx.payload_mass:g} kg"
    return f"""\
### Where simulation and hardware differ, and why

- **RAC here is an idealised RAC.** It is generated from the same nominal parameters the
  plant uses, and it receives the plant's exact velocity outputs. On hardware it had
  identified parameters and velocities differenced from encoder counts, whose noise a
  velocity gain of K_d = {_gain(controller.rac.K_d)} amplifies; the paper reports that RAC oscillated with small
  gains. None of that is in this simulation: RAC's steady MAE_xy on the circle is {_f(rac_steady.MAE_xy)} m here,
  against {PAPER_TABLE2['rac'][2]:.3f} m on hardware.
- **The unmodeled effects against this robot's damping.** The plant carries the
  scenario's physically chosen effects (transmission Coulomb friction at each motor shaft:
  {_per_scenario({k: 1e3 * v for k, v in fx.tau_coulomb.items()}, ' mN m')}; rolling resistance c_roll:
  {_per_scenario(fx.c_roll)}; the payload), while the back-EMF damping is
  D_xx = {fx.D_xx:.0f} V s/m: moving at the circle's {fx.circle_speed:.2f} m/s takes about {fx.damping_volts:.0f} V-equivalent
  (D_xx v) against at most {fx.friction_volts:.2f} V for friction (the {fx.friction_scenario}, where it is largest). The
  hardware also had backlash, a dead zone and load-dependent gear losses that are not
  modelled (the plant can carry a driver dead band, {deadband}). RAC cancels only the modelled
  dynamics, so what is left acts on it as a persistent force; the payload multiplies the
  normal load, and so the rolling resistance, by a factor of {fx.load_factor:.3g}.
- **POFC's transients.** The observer starts at zero while the reference starts moving at
  {fx.circle_speed:.2f} m/s, and theta_d starts ramping at {fx.circle_rate:.3g} rad/s at {fx.circle_t_rotate:g} s. The observer (poles at
  {omegas} rad/s, built for M = I while this robot's M_xx is {fx.M_xx:.2f} and M_thth {fx.M_thth:.2f}) has the time
  scales (p + 2)/omega_o = {times} s (p = {p}) for learning each new disturbance, while the voltages
  are clipped at u_max = {controller.u_max:g} V. {100 * before_steady:.0f} % of POFC's whole-run IAE_xy on the circle
  accrues outside the steady window ({_span(circle, STEADY)}), where its MAE_xy is {1e3 * pofc_steady.MAE_xy:.3g} mm.
- **The payload {'barely changes' if fx.payload_M_xx_change < NEARLY_UNCHANGED else 'changes'} M.** The motors' reflected inertia is p2 M_xx - m = {fx.reflected_mass:.0f} kg against the
  robot's m = {fx.m:g} kg, so {payload_kg} more changes M_xx by {100 * fx.payload_M_xx_change:.0f} %; the payload also
  acts through the normal load and hence the rolling resistance. On hardware the person
  also shifted the centre of mass, which the model does not do.
- **Sampling.** Both controllers run at T_s = {1e3 * controller.T_s:g} ms with a zero-order hold; the plant is
  integrated with RK4 at steps of at most {1e3 * fx.h_max:g} ms. Position is measured exactly (the
  encoders' {PAPER_ENCODER_COUNTS} counts per motor turn give {1e6 * fx.rim_resolution:.3g} um at the wheel rim, against
  POFC's steady MAE_xy of {1e3 * pofc_steady.MAE_xy:.3g} mm).
"""


def _robot_line(robot: RobotSpec) -> str:
    """The robot's mass and layout, one clause."""
    if robot.wheels is None:
        return f"robot m = {robot.m:g} kg, L_0 = {robot.L_0:g} m"
    kinds = {"omni" if w.roller_deg == 0 else "mecanum" for w in robot.wheels}
    return f"robot m = {robot.m:g} kg, {robot.wheel_count} {'/'.join(sorted(kinds))} wheels"


def markdown(result: ReportResult, scenarios: dict[str, Scenario], figures: list[tuple[str, str]],
             model: RobotModel, robot: RobotSpec, controller: ControllerSpec,
             studies: Sequence[FinishedStudy] = (), kd0_loop: Any = None) -> str:
    """The report page. For a robot other than the paper's (:func:`~omr_codegen.spec.is_paper_robot`),
    the paper's hardware rows and its hardware discussion are left out; ``studies``
    make the section "Robustness studies" (:func:`study_section`)."""
    ix = result.indices
    paper = is_paper_robot(robot)
    source = ("Hardware numbers are the paper's (Tables 2 and 3)." if paper else
              "This robot is not the paper's prototype, so the paper's hardware numbers and its discussion of "
              "them are left out; the experiments are the same.")
    lines = ["# POFC against RAC: the paper's experiments, co-simulated", "",
             "Plant FMU (derived eq. 1 + unmodeled effects) driven by the generated controller FMUs through "
             f"FMPy; every figure and table gives its time window. {source}", ""]
    from omr_codegen.design import bandwidth_matched_rac

    g = controller.pofc
    matched = bandwidth_matched_rac(g.Lambda)
    rac_file = f"K_p = {_gain(controller.rac.K_p)}, K_d = {_gain(controller.rac.K_d)}"
    rac_matched = f"bandwidth-matched: K_p = {_gain(matched.K_p)}, K_d = {_gain(matched.K_d)}"
    lines += [f"POFC: order {g.order}, Lambda = {list(g.Lambda)}, K_d = {list(g.K_d)}, omega_o = "
              f"{list(g.omega_o)}, input gain b_hat = {list(g.b_hat)} ({g.rule()}); RAC, twice: with the "
              f"controller file's gains ({rac_file}: its slowest error pole at {_slowest_pole(controller.rac):.2g} "
              f"1/s) and at POFC's bandwidth ({rac_matched}: a double pole at Lambda, "
              "`omr_codegen.design.bandwidth_matched_rac`), so that RAC is also compared at fair gains; "
              f"T_s = {controller.T_s:g} s, u_max = {controller.u_max:g} V; {_robot_line(robot)}.", ""]
    for name, sc in scenarios.items():
        payload = (f"; payload {sc.payload['mass']:g} kg, {sc.payload['inertia']:g} kg m^2 at "
                   f"{sc.payload['time']:g} s") if sc.payload else ""
        effects = ", ".join(f"{k} = {v:g}" for k, v in sc.plant.items())
        lines.append(f"- **{name}** ({sc.duration:g} s): {effects}{payload}.")
    lines += ["", "## Findings", ""] + [f"{i}. {text}" for i, text in
                                        enumerate(findings(ix, scenarios, model, robot, controller, kd0_loop), 1)]

    circle, lem = scenarios["circle"], scenarios["lemniscate"]
    lead = _window(circle, STEADY)[0] - circle.reference.t_rotate
    chosen = (f"{lead:g} s after the rotation starts" if lead >= 0 else
              f"{-lead:g} s before the rotation starts")
    lines += ["", "## Table 2: circle", "",
              f"IAE over the whole run ({_span(circle, WHOLE_RUN)}); MAE over the steady-state window "
              f"({_span(circle, STEADY)}, chosen: {chosen}).", "",
              "| | IAE_xy (m) | IAE_theta (rad) | MAE_xy (m) | MAE_theta (rad) |", "|---|---|---|---|---|"]
    rac_rows = (("rac", f"RAC, {rac_file}"), ("rac_matched", f"RAC, {rac_matched}"))
    for key, label in (*((f"circle_{k}", lab) for k, lab in rac_rows), ("circle_pofc", "POFC"),
                       ("circle_pofc_kd0", "POFC, K_d = 0")):
        w, s = _by_name(ix[key], WHOLE_RUN), _by_name(ix[key], STEADY)
        lines.append(f"| {label} (sim) | {_f(w.IAE_xy)} | {_f(w.IAE_theta)} | {_f(s.MAE_xy)} | {_f(s.MAE_theta)} |")
    for key, label in (("rac", "RAC"), ("pofc", "POFC")) if paper else ():
        lines.append(f"| {label} (hardware) | " + " | ".join(f"{v:.3f}" for v in PAPER_TABLE2[key]) + " |")

    payload_at = f"{lem.payload['time']:g} s" if lem.payload else "no time (the scenario has no payload)"
    lines += ["", f"## Table 3: lemniscate, t >= {_window(lem, AFTER_PAYLOAD)[0]:g} s", "",
              f"WT = without payload, W = with the payload added at {payload_at}. Window: "
              f"{_span(lem, AFTER_PAYLOAD)}.", "",
              "| | IAE_xy WT | IAE_xy W | IAE_theta WT | IAE_theta W | MAE_xy WT | MAE_xy W | MAE_theta WT | "
              "MAE_theta W |", "|---|---|---|---|---|---|---|---|---|"]
    for ctrl, label in (*rac_rows, ("pofc", "POFC")):
        wt, w = (_by_name(ix[f"lemniscate_{k}_{ctrl}"], AFTER_PAYLOAD) for k in ("WT", "W"))
        vals = (wt.IAE_xy, w.IAE_xy, wt.IAE_theta, w.IAE_theta, wt.MAE_xy, w.MAE_xy, wt.MAE_theta, w.MAE_theta)
        lines.append(f"| {label} (sim) | " + " | ".join(_f(v) for v in vals) + " |")
    for ctrl, label in (("rac", "RAC"), ("pofc", "POFC")) if paper else ():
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
    # Wall-clock times are not in the page (same inputs, byte-identical report): the
    # CLI prints them as it goes, and benchmarks/bench_report.py measures them.
    lines += [discussion(ix, scenarios, model, robot, controller) if paper else ""]
    if studies:
        lines += study_section(studies, controller)
    else:
        lines += ["## Robustness studies", "",
                  "No study is embedded in this report: the experiments above are one robot, the nominal one. "
                  "`omr-codegen report --study DIR` embeds a finished study (`omr-codegen study`); "
                  "`make studies` runs the paper-question studies (1024 robots each, with odometry) and embeds both. "
                  "The summaries of their last run are in the repository's docs/studies/.", ""]
    lines += ["## Runs", "",
              "| run | robot time (s) | CSV |",
              "|---|---|---|"]
    for spec in RUNS:
        rt = result.robot_time[spec.key]
        lines.append(f"| {spec.label} | {rt:g} | [{spec.key}.csv]({spec.key}.csv) |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- #
# Robustness studies (`report --study DIR`)
# --------------------------------------------------------------------------- #


def load_studies(directories: Sequence[str | Path], robot: RobotSpec, option: str = "--study") -> list[FinishedStudy]:
    """The finished studies in ``directories`` (:func:`read_study`), to embed in the
    report of ``robot``, in the order given.

    Raises :class:`ConfigError` naming ``option`` and the directory for one that is not
    a finished study, one named twice or a copy of one named before (the same study
    digest: the same results), or a study whose controllers were built from another
    robot than ``robot`` (the nominal robot every ``summary.json`` records: a study of
    another robot answers another robot's question).
    """
    studies: list[FinishedStudy] = []
    seen: dict[str, tuple[Path, str]] = {}  # study digest -> (its directory, as named)
    own = json.loads(json.dumps(robot.as_dict()))  # as summary.json holds it
    for directory in directories:
        study = read_study(directory, option)
        if study.study_sha256 in seen:
            root, named = seen[study.study_sha256]
            how = "" if root == study.root else f": the same study digest {study.study_sha256[:12]}"
            raise ConfigError(option, str(directory), f"each study once (it is {named!r} again{how})")
        seen[study.study_sha256] = (study.root, str(directory))
        if study.robot_sha256 != robot.digest():
            differ = [k for k in sorted(set(own) | set(study.robot)) if own.get(k) != study.robot.get(k)]
            shown = ", ".join(_robot_difference(k, study.robot.get(k), own.get(k)) for k in differ[:3])
            more = f" and {len(differ) - 3} more" if len(differ) > 3 else ""
            raise ConfigError(option, str(directory), "a study of this report's robot (--robot); its controllers were "
                              f"built from another robot: {shown or 'the values differ'}{more}")
        studies.append(study)
    return studies


def _robot_difference(key: str, study: Any, report: Any) -> str:
    if study is None or report is None:
        return f"{key} {'only in the study' if report is None else 'only in the report'}"
    if isinstance(study, (int, float)) and isinstance(report, (int, float)):
        return f"{key} = {study:g} in the study against {report:g}"
    return f"{key} differs"


def study_folders(studies: Sequence[FinishedStudy]) -> list[str]:
    """Where each study's figures go in the report: ``studies/NAME`` (``NAME-2``, ...
    when two studies have the same name), in the order of ``studies``."""
    out: list[str] = []
    for study in studies:
        name = re.sub(r"[^A-Za-z0-9_-]", "_", study.name).strip("_") or "study"
        folder, k = f"studies/{name}", 2
        while folder in out:
            folder, k = f"studies/{name}-{k}", k + 1
        out.append(folder)
    return out


def _share(value: float) -> str:
    return "n/a" if value != value else f"{100 * value:.1f} %"


#: How many parameters the report names per target, most influential first.
TOP_PARAMETERS = 3


def _influential(study: FinishedStudy) -> list[str]:
    """Per target, the parameters that move it most: by PAWN where the study computed it
    (every run finished, enough samples), else by |Spearman rho|."""
    s = study.summary
    lines = []
    for target, rho in s.sensitivity.items():
        pawn = s.pawn.get(target, {})
        ranked = sorted((n for n, r in rho.items() if r == r), key=lambda n: -(pawn[n] if n in pawn else abs(rho[n])))
        if not ranked:
            continue
        cells = [f"{n} {rho[n]:+.2f}" + (f" (PAWN {pawn[n]:.2f})" if n in pawn else "")
                 for n in ranked[:TOP_PARAMETERS]]
        what = ", which decides whether POFC beats RAC" if target.startswith("log(") else ""
        lines.append(f"- {target}{what}: " + ", ".join(cells))
    return lines


def _against(study: Mapping[str, Any], report: Mapping[str, Any]) -> str:
    """Each value of ``study`` that is not ``report``'s, and the report's."""
    return ", ".join(f"{k} {value_text(v)} against the report's {value_text(report[k])}"
                     for k, v in study.items() if v != report[k])


def _controller_file_text(study: FinishedStudy, controller: ControllerSpec) -> str:
    """Whether the study's controller file (sample time, voltage limit, RAC's gains and
    the POFC gains no ``[pofc_gains]`` table replaced) is this report's, and if not, how
    it differs."""
    if study.controller_sha256 == controller.digest():
        return f"this report's controller file (sha256 `{study.controller_sha256[:12]}`)"

    def flat(c: ControllerSpec) -> dict[str, Any]:
        return {"T_s": c.T_s, "u_max": c.u_max, **{f"pofc.{k}": v for k, v in gains_by_name(c.pofc).items()},
                **{f"rac.{k}": v for k, v in gains_by_name(c.rac).items()}}

    return (f"another controller file than this report's (sha256 `{study.controller_sha256[:12]}`: "
            f"{_against(flat(study.controller), flat(controller))})")


def _gain_set_lines(study: FinishedStudy, controller: ControllerSpec) -> list[str]:
    """Per POFC run, its gain set (the controller file's, or a ``[pofc_gains.NAME]``
    table's), the gains and how they differ from this report's; that the tables
    replaced the controller file's POFC gains when no run used those; RAC's gains."""
    own = study.controller
    lines = []
    for run, name, c in study.gain_sets:
        origin = (f"its controller file's gains (gain set `{name}`)" if name == "base" and c.pofc == own.pofc else
                  f"gain set `{name}` (its [pofc_gains.{name}] table)")
        versus = ("this report's POFC gains" if c.pofc == controller.pofc else
                  f"not this report's POFC gains: {_against(gains_by_name(c.pofc), gains_by_name(controller.pofc))}")
        lines.append(f"- run `{run}`: POFC with {origin}: {gains_text(c.pofc)}; {versus}")
    if study.gain_sets and all(c.pofc != own.pofc for _, _, c in study.gain_sets):
        tables = "table" if len(study.gain_sets) == 1 else "tables"
        lines.append(f"- its [pofc_gains] {tables} replaced the controller file's POFC gains ({gains_text(own.pofc)}): "
                     "no run used them")
    if any(r.label == "rac" for r in study.summary.runs):
        versus = ("this report's RAC gains" if own.rac == controller.rac else
                  f"not this report's RAC gains: {_against(gains_by_name(own.rac), gains_by_name(controller.rac))}")
        lines.append(f"- run `rac`: RAC with its controller file's gains: {gains_text(own.rac)}; {versus}")
    return lines


def study_section(studies: Sequence[FinishedStudy], controller: ControllerSpec) -> list[str]:
    """The report's "Robustness studies" section: per study, what it was, the headline
    statistics of the accuracy index (and, with sensing, of the same index on the
    measured pose), every index at the accuracy window, the most influential
    parameters and the figures (under :func:`study_folders`). Every number is the
    study's ``summary.json``'s. Each heading is the study's name, with its short study
    digest when two studies have the same name."""
    lines = ["## Robustness studies", "",
             "Each study was run with `omr-codegen study` and embedded with `omr-codegen report --study DIR`; "
             "every number below is its summary.json's. Failed runs count as worse than any finished one (a "
             "quantile on a failure reads \"failed\"); \"beats RAC\" is the fraction of the samples in which that "
             "POFC run's index is below RAC's on the same sample (a tie, or both failed, is not a win).", ""]
    names = [study.name for study in studies]
    for study, folder in zip(studies, study_folders(studies)):
        s, sc = study.summary, study.scenario
        # two study files of one name: each heading says which (their digests differ, see load_studies)
        heading = study.name + (f" (study digest `{study.study_sha256[:12]}`)" if names.count(study.name) > 1 else "")
        index, _, window = s.column.partition("@")
        unit = INDEX_UNITS.get(index, "")
        span = next((f"{a:g}-{b:g} s" for n, a, b in sc["windows"] if n == window), "?")
        lines += [f"### {heading}", "",
                  f"- study file sha256 `{study.file_sha256}`; study digest `{study.study_sha256}` (the resolved "
                  "study, the files it names and the FMU builds)",
                  f"- {study.samples} samples; scenario {sc['name']} ({sc['duration']:g} s, payload "
                  f"{'on' if sc['payload'] else 'off'}); windows: "
                  + ", ".join(f"{n} {a:g}-{b:g} s" for n, a, b in sc["windows"]),
                  f"- sensing: {sensing_text(sc['sensing'])}; RAC's velocity: {study.rac_velocity}",
                  f"- the controllers were built from this report's robot (sha256 `{study.robot_sha256[:12]}`) and "
                  f"{_controller_file_text(study, controller)}",
                  *_gain_set_lines(study, controller),
                  f"- stated accuracy: {s.column} < {s.below:g} {unit} ({window}: {span})", ""]
        rows = [(s.column, "true", {r.label: (r.median, r.p95, r.meeting) for r in s.runs}, s.paired)]
        if s.measured_column:
            rows.append((s.measured_column, "measured", s.measured, s.measured_paired))
        lines += [f"| index | pose | run | samples | failed | median | 95th percentile | meets < {s.below:g} {unit} | "
                  "beats RAC |", "|---|---|---|---|---|---|---|---|---|"]
        for column, pose, stats, paired in rows:
            for r in s.runs:
                median, p95, meeting = stats.get(r.label, (float("nan"),) * 3)
                failed = sum(r.failures.values())
                detail = ", ".join(f"{k} {v}" for k, v in r.failures.items())
                wins = _share(paired[r.label]) if r.label in paired else ""
                lines.append(f"| {column} | {pose} | {r.label} | {r.samples} | {failed}"
                             f"{f' ({detail})' if detail else ''} | {number_text(median, unit)} | "
                             f"{number_text(p95, unit)} | {_share(meeting)} | {wins} |")
        order = {name: k for k, name in enumerate(INDEX_UNITS)}
        cols = sorted(s.runs[0].indices, key=lambda c: (order.get(c.split("@")[0], len(order)), c)) if s.runs else []
        if cols:
            lines += ["", f"Every index over {window} ({span}) on the true pose, median / 95th percentile:", "",
                      "| run | " + " | ".join(f"{c} ({INDEX_UNITS.get(c.split('@')[0], '')})" for c in cols) + " |",
                      "|---|" + "---|" * len(cols)]
            lines += [f"| {r.label} | " + " | ".join(f"{number_text(r.indices[c][0])} / {number_text(r.indices[c][1])}"
                                                     for c in cols) + " |" for r in s.runs]
        influential = _influential(study)
        lines += [""]
        if influential:
            lines += [f"The most influential parameters on {s.column}, from the samples themselves: Spearman's "
                      "rank correlation (failures rank worst; with the paired log ratio log(POFC/RAC), a positive "
                      "one means larger values favour RAC), ranked by PAWN's median KS distance where the study "
                      "computed it, else by the correlation's size:", ""] + influential
        else:
            lines.append("No parameter's influence could be computed (none sampled, or too few samples).")
        lines.append("")
        for name, caption, _ in study.figures:
            lines += [f"![{caption}]({folder}/{name})", "", caption, ""]
    return lines
