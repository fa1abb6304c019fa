"""The report: one command, seven runs, tables beside the paper's, figures, CSV."""

from __future__ import annotations

import pytest

from omr_codegen.report import RUNS, make_report
from omr_codegen.spec import load_controller, load_robot


def report_fmus(scratch):
    """The report's FMUs: plant, POFC and RAC, and the POFC with K_d = 0."""
    from omr_codegen.certificate import certify_inputs
    from omr_codegen.emit import make_stamp
    from omr_codegen.fmu import compile_fmus

    robot, controller = load_robot(), load_controller()
    kd0 = controller.with_pofc(K_d=(0.0, 0.0, 0.0))
    fmus = compile_fmus(robot, controller, make_stamp(robot, controller, certify_inputs(robot, controller)),
                        scratch / "fmu")
    kd0_fmu = compile_fmus(robot, kd0, make_stamp(robot, kd0, certify_inputs(robot, kd0)), scratch / "kd0",
                           only=("omr_pofc",))["omr_pofc"]
    return fmus, kd0_fmu


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    lines = []
    out = tmp_path_factory.mktemp("r") / "report"
    result = make_report(load_robot(), load_controller(), *report_fmus(tmp_path_factory.mktemp("f")), out,
                         progress=lines.append)
    return out, result, lines


def test_report_writes_every_run_figure_and_the_page(report):
    out, result, lines = report
    for spec in RUNS:
        csv = (out / f"{spec.key}.csv").read_text().splitlines()
        assert csv[0].startswith("t,x_d,y_d,theta_d,x,y,theta") and len(csv) > 1000
    for fig in ("fig4_circle.png", "fig6_lemniscate_rac.png", "fig7_lemniscate_pofc.png", "fig_kd0_circle.png"):
        data = (out / fig).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert sum("real time" in line for line in lines) == len(RUNS), "progress line per run"


def test_report_tables_stand_beside_the_papers_numbers(report):
    out, result, _ = report
    page = (out / "report.md").read_text()
    for needle in ("## Table 2: circle", "## Table 3: lemniscate, t >= 60 s", "| RAC (hardware) | 0.979",
                   "| POFC (hardware) | 0.058", "15-30 s", "60-120 s", "## Findings",
                   "Where simulation and hardware differ"):
        assert needle in page, needle
    for spec in RUNS:
        assert spec.label in page


def test_findings_follow_the_numbers(report):
    """Each claim's verdict is computed from the simulated indices, not written in."""
    from omr_codegen.report import findings

    _, result, _ = report
    lines = findings(result.indices)
    assert len(lines) == 3
    w = {k: next(i for i in result.indices[f"lemniscate_{k}"] if i.name == "after_payload")
         for k in ("W_rac", "WT_rac", "W_pofc", "WT_pofc")}
    robust = w["W_rac"].MAE_xy / w["WT_rac"].MAE_xy > w["W_pofc"].MAE_xy / w["WT_pofc"].MAE_xy
    assert ("payload while RAC degrades (t >= 60 s): reproduced" in lines[1]) == robust
