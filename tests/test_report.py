"""The report: one command, ten runs (RAC at the controller file's gains and at POFC's
bandwidth), tables beside the paper's, figures, CSV.

The page is checked against numbers computed here, independently of omr_codegen's
metrics: the run CSVs are read back with NumPy and integrated with ``np.trapezoid``,
and the windows come straight from the scenario TOML files. The prose is rendered,
without co-simulating, for a robot, a controller and scenarios that differ from the
defaults, so a number typed into the text instead of computed shows up.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

import pytest

from omr_codegen.model import derive

from omr_codegen.metrics import Indices
from omr_codegen.report import RUNS, ReportResult, discussion, findings, make_report, markdown
from omr_codegen.scenarios import load_scenario
from omr_codegen.spec import load_controller, load_robot


def report_fmus(scratch):
    """The report's FMUs: plant, POFC and RAC, the POFC with K_d = 0 and the RAC at POFC's
    bandwidth."""
    import dataclasses

    from omr_codegen.design import bandwidth_matched_rac
    from omr_codegen.pipeline import compile_fmus_for

    robot, controller = load_robot(), load_controller()
    kd0 = controller.with_pofc(K_d=(0.0, 0.0, 0.0))
    matched = dataclasses.replace(controller, rac=bandwidth_matched_rac(controller.pofc.Lambda))
    fmus = compile_fmus_for(robot, controller, scratch / "fmu")
    kd0_fmu = compile_fmus_for(robot, kd0, scratch / "kd0", only=("omr_pofc",))["omr_pofc"]
    rac_fmu = compile_fmus_for(robot, matched, scratch / "rac", only=("omr_rac",))["omr_rac"]
    return fmus, kd0_fmu, rac_fmu


#: Table 2's and 3's row labels of the two RACs, with the paper's controller file.
RAC_ROWS = {"rac": "RAC, K_p = 16, K_d = 40 (sim)",
            "rac_matched": "RAC, bandwidth-matched: K_p = [256, 256, 16], K_d = [32, 32, 8] (sim)"}


# --------------------------------------------------------------------------- #
# Helpers: Markdown tables, numbers in text, indices from a CSV
# --------------------------------------------------------------------------- #


def tables(page: str) -> dict[str, list[list[str]]]:
    """Every Markdown table's body rows (header and rule dropped), by the heading above it."""
    out: dict[str, list[list[str]]] = {}
    heading = None
    for line in page.splitlines():
        if line.startswith("## "):
            heading = line[3:].strip()
        elif line.startswith("|") and heading is not None:
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if all(set(c) <= {"-"} for c in cells):
                continue
            out.setdefault(heading, []).append(cells)
    return {k: rows[1:] for k, rows in out.items()}  # rows[0] is the header


def has_number(text: str, number: str) -> bool:
    """``number`` (e.g. ``"0.02"``, ``"35 kg"``) as a whole number, not inside ``0.025`` or ``135 kg``."""
    return re.search(rf"(?<![\d.]){re.escape(number)}(?![\d])", text) is not None


def scenario_windows(name: str) -> list[tuple[str, float, float]]:
    """The windows of a shipped scenario, read from its TOML file directly."""
    table = tomllib.loads(resources.files("omr_codegen.data").joinpath(f"scenarios/{name}.toml").read_text())
    return [("whole run", 0.0, float(table["duration"]))] + [(k, float(a), float(b))
                                                             for k, (a, b) in table["windows"].items()]


def csv_indices(path: Path, window: tuple[str, float, float]) -> tuple[float, float, float, float]:
    """IAE_xy, IAE_theta, MAE_xy, MAE_theta of a run's CSV over a window, with NumPy."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    _, a, b = window
    sel = (data["t"] >= a - 1e-9) & (data["t"] <= b + 1e-9)
    t = data["t"][sel]
    ex, ey, eth = (np.abs(data[k][sel]) for k in ("e_x", "e_y", "e_theta"))
    return (float(np.trapezoid(ex + ey, t)), float(np.trapezoid(eth, t)), float(max(ex.max(), ey.max())),
            float(eth.max()))


def close_to_printed(cell: str, value: float) -> bool:
    """The report prints 3 decimals (4 below 0.0095): the cell must be ``value`` rounded."""
    decimals = len(cell.split(".")[1])
    return abs(float(cell) - value) <= 0.5 * 10.0**-decimals + 1e-12


# --------------------------------------------------------------------------- #
# The co-simulated report
# --------------------------------------------------------------------------- #


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    lines = []
    out = tmp_path_factory.mktemp("r") / "report"
    result = make_report(derive(), load_robot(), load_controller(), *report_fmus(tmp_path_factory.mktemp("f")), out,
                         progress=lines.append)
    return out, result, lines


@pytest.fixture(scope="module")
def from_csv(report):
    """``{(run key, window name): (IAE_xy, IAE_theta, MAE_xy, MAE_theta)}`` from the CSVs."""
    out, _, _ = report
    return {(spec.key, w[0]): csv_indices(out / f"{spec.key}.csv", w)
            for spec in RUNS for w in scenario_windows(spec.scenario)}


def test_report_writes_every_run_figure_and_the_page(report):
    out, result, lines = report
    for spec in RUNS:
        csv = (out / f"{spec.key}.csv").read_text().splitlines()
        assert csv[0].startswith("t,x_d,y_d,theta_d,x,y,theta") and len(csv) > 1000
    for fig in ("fig4_circle.png", "fig6_lemniscate_rac.png", "fig7_lemniscate_pofc.png", "fig_kd0_circle.png"):
        data = (out / fig).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert sum("real time" in line for line in lines) == len(RUNS), "progress line per run"


def test_every_window_table_matches_the_csvs(report, from_csv):
    """Each row of "Every run, every window" is the CSV's indices over that window."""
    out, _, _ = report
    rows = tables((out / "report.md").read_text())["Every run, every window"]
    labels = {spec.label: spec.key for spec in RUNS}
    seen = set()
    for label, window, *cells in rows:
        name = re.fullmatch(r"(.+) \((\S+)-(\S+) s\)", window).group(1)
        key = labels[label]
        expected = from_csv[(key, name)]
        for cell, value, what in zip(cells, expected, ("IAE_xy", "IAE_theta", "MAE_xy", "MAE_theta")):
            assert close_to_printed(cell, value), f"{label}, {window}, {what}: page {cell}, CSV {value:.6f}"
        seen.add((key, name))
    assert seen == set(from_csv), "one row per run and window"


def test_tables_2_and_3_match_the_csvs(report, from_csv):
    out, _, _ = report
    page_tables = tables((out / "report.md").read_text())
    t2 = {row[0]: row[1:] for row in page_tables["Table 2: circle"]}
    for key, label in (("circle_rac", RAC_ROWS["rac"]), ("circle_rac_matched", RAC_ROWS["rac_matched"]),
                       ("circle_pofc", "POFC (sim)"), ("circle_pofc_kd0", "POFC, K_d = 0 (sim)")):
        whole, steady = from_csv[(key, "whole run")], from_csv[(key, "steady")]
        for cell, value in zip(t2[label], (whole[0], whole[1], steady[2], steady[3]), strict=True):
            assert close_to_printed(cell, value), (label, cell, value)
    (t3_name,) = [k for k in page_tables if k.startswith("Table 3")]
    t3 = {row[0]: row[1:] for row in page_tables[t3_name]}
    for ctrl, label in (*RAC_ROWS.items(), ("pofc", "POFC (sim)")):
        wt = from_csv[(f"lemniscate_WT_{ctrl}", "after_payload")]
        w = from_csv[(f"lemniscate_W_{ctrl}", "after_payload")]
        expected = [v for pair in zip(wt, w) for v in pair]  # WT, W per index
        for cell, value in zip(t3[label], expected, strict=True):
            assert close_to_printed(cell, value), (label, cell, value)


def test_findings_verdicts_follow_the_csvs(report, from_csv):
    """The verdicts and percentages of the page are those of the CSVs' indices."""
    out, _, _ = report
    page = (out / "report.md").read_text()
    cp, cr = from_csv[("circle_pofc", "whole run")], from_csv[("circle_rac", "whole run")]
    sp, sr = from_csv[("circle_pofc", "steady")], from_csv[("circle_rac", "steady")]
    better = sum(a < b for a, b in ((cp[0], cr[0]), (cp[1], cr[1]), (sp[2], sr[2]), (sp[3], sr[3])))
    verdict = {4: "reproduced", 3: "partly reproduced", 2: "partly reproduced"}.get(better, "not reproduced")
    assert f"on the circle: {verdict}.** POFC is better in {better} of the 4 indices" in page

    a = {k: from_csv[(f"lemniscate_{k}", "after_payload")] for k in ("W_rac", "WT_rac", "W_pofc", "WT_pofc")}
    rac_xy, pofc_xy = a["W_rac"][2] / a["WT_rac"][2], a["W_pofc"][2] / a["WT_pofc"][2]
    robust = "reproduced" if rac_xy > pofc_xy else "not reproduced"
    assert re.search(rf"RAC degrades \(t >= \S+ s\): {robust}\.\*\*", page)
    assert f"RAC's MAE_xy is {100 * rac_xy:.0f} %" in page
    assert f"POFC's are {100 * pofc_xy:.0f} %" in page

    k0 = from_csv[("circle_pofc_kd0", "whole run")]
    change = max(abs(k0[0] / cp[0] - 1), abs(k0[1] / cp[1] - 1))
    assert f"IAEs is {100 * change:.0f} %" in page
    assert f"K_d = 0 nearly unchanged: {'reproduced' if change < 0.25 else 'not reproduced'}.**" in page


# --------------------------------------------------------------------------- #
# Prose rendered without co-simulating
# --------------------------------------------------------------------------- #


def synthetic(scenarios, values) -> dict[str, list[Indices]]:
    """Indices for every run and window; ``values(key, window)`` gives the four numbers."""
    return {spec.key: [Indices(n, a, b, *values(spec.key, n)) for n, a, b in scenarios[spec.scenario].all_windows()]
            for spec in RUNS}


def pofc_wins(key: str, window: str) -> tuple[float, float, float, float]:
    """POFC better than RAC everywhere, RAC hurt by the payload, K_d = 0 changing little."""
    if "rac" in key:
        return (0.412, 0.376, 0.143, 0.187) if "_W_" in key else (0.311, 0.286, 0.112, 0.118)
    return (0.133, 0.144, 0.0091, 0.0113) if "kd0" in key else (0.131, 0.142, 0.0092, 0.0114)


@pytest.fixture(scope="module")
def defaults():
    return load_robot(), load_controller(), {n: load_scenario(n) for n in ("circle", "lemniscate")}


@pytest.fixture(scope="module")
def altered(defaults):
    """A heavier robot with other motors, a faster controller, and moved windows and a
    lighter, earlier payload (20 kg at 50 s; the steady window [12, 30] s)."""
    robot, controller, sc = defaults
    robot = dataclasses.replace(robot, m=50.0, n=150.0, I_v=2.0)
    controller = dataclasses.replace(controller, T_s=0.005, u_max=18.0,
                                     pofc=dataclasses.replace(controller.pofc, omega_o=(20.0, 20.0, 5.0),
                                                              K_d=(2.0, 2.0, 2.0)),
                                     rac=dataclasses.replace(controller.rac, K_d=(30.0, 30.0, 30.0)))
    circle, lem = sc["circle"], sc["lemniscate"]
    circle = dataclasses.replace(
        circle, windows=(("steady", 12.0, 30.0),),
        reference=dataclasses.replace(circle.reference, ax=1.0, ay=1.0, t_rotate=8.0, rate=0.5),
        plant={**circle.plant, "tau_coulomb": 0.004, "c_roll": 0.03})
    lem = dataclasses.replace(lem, duration=100.0, windows=(("after_payload", 50.0, 100.0),),
                              payload={"mass": 20.0, "inertia": 0.6, "time": 50.0},
                              plant={**lem.plant, "tau_coulomb": 0.004, "c_roll": 0.06})
    return robot, controller, {"circle": circle, "lemniscate": lem}


def render(robot, controller, scenarios, values=pofc_wins) -> str:
    ix = synthetic(scenarios, values)
    result = ReportResult(Path("."), [], ix, {s.key: 1.0 for s in RUNS},
                          {s.key: scenarios[s.scenario].duration for s in RUNS})
    return markdown(result, scenarios, [], derive(), robot, controller)


def test_prose_numbers_come_from_the_robot_controller_and_scenarios(defaults, altered):
    robot, controller, sc = altered
    page = " ".join(render(robot, controller, sc).split())  # Markdown: a line break is a space
    ix = synthetic(sc, pofc_wins)
    prose = " ".join(" ".join(findings(ix, sc, derive(), robot, controller) + [discussion(ix, sc, derive(), robot, controller)]).split())

    # Expected values, from the paper's formulas for eq. 1 (not from omr_codegen).
    p0 = robot.n**2 * robot.I_0 / robot.r**2
    p1 = robot.n**2 / robot.r**2 * (robot.b_0 + robot.k_t * robot.k_b / robot.R_a)
    p2 = robot.n * robot.k_t / (robot.r * robot.R_a)
    D_xx, M_xx, M_thth = 1.5 * p1 / p2, (1.5 * p0 + robot.m) / p2, (3 * p0 * robot.L_0**2 + robot.I_v) / p2
    speed = 1.0 * 2 * np.pi / 30.0
    new = [f"D_xx = {D_xx:.0f} V s/m", f"p2 M_xx - m = {M_xx * p2 - robot.m:.0f} kg", "m = 50 kg", f"M_xx is {M_xx:.2f}",
           f"M_thth {M_thth:.2f}", f"{speed:.2f} m/s", f"about {D_xx * speed:.0f} V-equivalent", "0.5 rad/s at 8 s",
           "12-30 s", "T_s = 5 ms", "poles at 20 and 5 rad/s", "0.2 and 0.8 s", "u_max = 18 V", "K_d = 30",
           "K_d = 2", "4 mN m", "0.03 on the circle", "0.06 on the lemniscate",
           f"by a factor of {70 / 50:.3g}", f"20 kg more changes M_xx by {100 * 20 / (1.5 * p0 + 50):.0f} %",
           f"{1e6 * 2 * np.pi * robot.r / (150 * 1024):.3g} um", "t >= 50 s"]
    for number in new:
        assert number in prose, number
    for heading in ("steady-state window (12-30 s, chosen: 4 s after the rotation starts)",
                    "## Table 3: lemniscate, t >= 50 s", "added at 50 s. Window: 50-100 s.",
                    "payload 20 kg, 0.6 kg m^2 at 50 s"):
        assert heading in page, heading

    old_page = " ".join(render(*defaults).split())
    old = ["35 kg", "70 kg", "D_xx = 150", "454 kg", "15-30 s", "60-120 s", "t >= 60 s", "16 and 4 rad/s",
           "3 mN m", "0.02", "0.05", "0.17 m/s", "0.35 rad/s", "10 ms", "24 V", "K_d = 40", "K_d = 1", "14 %",
           "1.98 um", "M_xx is 3.30"]
    for number in old:
        assert has_number(old_page, number), f"{number!r} is not in the default report any more: update this test"
        assert not has_number(prose, number), f"{number!r} is typed into the prose"
    for typed in ("15-30 s", "60-120 s", "t >= 60 s", "at 60 s", "70 kg", "35 kg"):
        assert typed not in page, typed


def test_verdicts_flip_when_the_controllers_swap(defaults):
    robot, controller, sc = defaults

    def swap(key: str, window: str):
        other = key.replace("rac", "@").replace("pofc", "rac").replace("@", "pofc")
        return pofc_wins(other if "kd0" not in key else key, window)

    def kd0_differs(key: str, window: str):
        v = pofc_wins(key, window)
        return tuple(2 * x for x in v) if "kd0" in key else v

    ix = synthetic(sc, pofc_wins)
    good = findings(ix, sc, derive(), robot, controller)
    assert "on the circle: reproduced.** POFC is better in 4 of the 4 indices" in good[0]
    assert "RAC degrades (t >= 60 s): reproduced.**" in good[1]
    assert "K_d = 0 nearly unchanged: reproduced.**" in good[2] and "dominates" in good[2]

    bad = findings(synthetic(sc, swap), sc, derive(), robot, controller)
    assert "on the circle: not reproduced.** POFC is better in 0 of the 4 indices." in bad[0]
    assert "RAC degrades (t >= 60 s): not reproduced.**" in bad[1]
    kd = findings(synthetic(sc, kd0_differs), sc, derive(), robot, controller)[2]
    (k1, k0) = (pofc_wins("circle_pofc", "whole run"), kd0_differs("circle_pofc_kd0", "whole run"))
    change = max(k0[0] / k1[0] - 1, k0[1] / k1[1] - 1)
    assert "K_d = 0 nearly unchanged: not reproduced.**" in kd and f"IAEs is {100 * change:.0f} %" in kd


def test_hardware_numbers_in_the_prose_are_computed_from_the_paper_tables(defaults):
    """The hardware ratios quoted beside the simulated ones, recomputed here from
    docs/paper-decisions.md section 9 (RAC: 0.035 / 0.012 and 0.094 / 0.011)."""
    robot, controller, sc = defaults
    text = " ".join(findings(synthetic(sc, pofc_wins), sc, derive(), robot, controller))
    assert f"(hardware: {100 * 0.035 / 0.012:.0f} % and {100 * 0.094 / 0.011:.0f} %)" in text
    assert f"(hardware: {100 * 0.006 / 0.005:.0f} % and {100 * 0.007 / 0.005:.0f} %)" in text
    ratios = [r / p for r, p in zip((0.979, 1.972, 0.511, 0.132), (0.360, 0.202, 0.012, 0.021))]
    assert f"RAC's indices were {min(ratios):.1f} to {max(ratios):.0f} times POFC's" in text


def test_paper_tables_match_the_documented_reading():
    """PAPER_TABLE2/3 are the tables of docs/paper-decisions.md section 9, cell for cell."""
    from omr_codegen.report import PAPER_TABLE2, PAPER_TABLE3

    doc = (Path(__file__).resolve().parents[1] / "docs" / "paper-decisions.md").read_text()
    rows = [line for line in doc.splitlines() if re.match(r"\| (RAC|POFC) \| \d", line)]
    parsed = [(r.split("|")[1].strip().lower(), tuple(float(c) for c in r.split("|")[2:-1])) for r in rows]
    assert parsed == [("rac", PAPER_TABLE2["rac"]), ("pofc", PAPER_TABLE2["pofc"]),
                      ("rac", PAPER_TABLE3["rac"]), ("pofc", PAPER_TABLE3["pofc"])]


def test_the_page_does_not_depend_on_how_fast_the_machine_was(defaults):
    """Hostile review: report.md held wall-clock seconds, so the same inputs gave a
    different page on every run."""
    robot, controller, scenarios = defaults
    ix = synthetic(scenarios, pofc_wins)
    pages = []
    for wall in (0.5, 7.25):
        result = ReportResult(Path("."), [], ix, {s.key: wall for s in RUNS},
                              {s.key: scenarios[s.scenario].duration for s in RUNS})
        pages.append(markdown(result, scenarios, [], derive(), robot, controller))
    assert pages[0] == pages[1]
