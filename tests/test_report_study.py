"""`report --study DIR`: a finished study embedded in the report.

A small real study (4 samples of a 2-s circle, odometry on, so it has the
measured-pose index too) is run once and embedded; the page's numbers are checked
against the study's summary.json read here with ``json`` (not through
omr_codegen), its figures against the study directory's bytes and the report's
manifest. Every refusal is one line naming ``--study`` and the directory, exit 2,
and nothing is written.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
from pathlib import Path

import pytest

from omr_codegen.study import load_study, run_study
from omr_codegen.study import Summary
from test_study import write_study

# Tier: `make test-all` only (each module fixture runs a study; `make test` covers the report in test_report.py).
pytestmark = pytest.mark.slow

SENSING = """
[sensing]
seed = 0
[sensing.encoders]
counts = 1024
"""


def finished_study(directory: Path, extra: str = "", samples: int = 4, top: str = "") -> Path:
    """Run a small study (``top`` before its first table, ``extra`` after its last) in
    this process; returns its output directory."""
    spec_path = write_study(directory, samples=samples, extra=extra)
    spec_path.write_text(top + spec_path.read_text())
    out = directory / "out"
    with open(os.devnull, "w") as quiet:
        run_study(load_study(spec_path), out, workers=0, progress=quiet)
    return out


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    return finished_study(tmp_path_factory.mktemp("study"), SENSING)


#: One gain set, from a table: it replaces the controller file's POFC gains (omega_o
#: [16, 16, 4]), and wheel 2's contact radius is drawn.
FAST = """
[pofc_gains.fast]
omega_o = [20.0, 20.0, 20.0]
[parameters.wheel2_distance]
distribution = "uniform"
low = 0.18
high = 0.2
"""


@pytest.fixture(scope="module")
def fast(tmp_path_factory) -> Path:
    """A study of 2 samples whose only POFC gain set is ``[pofc_gains.fast]``; its study
    file has the same name as ``study``'s (``study.toml``)."""
    return finished_study(tmp_path_factory.mktemp("fast"), FAST, samples=2)


@pytest.fixture(scope="module")
def embedded(study, tmp_path_factory):
    """The report with the study embedded: (report directory, page, summary.json)."""
    from omr_codegen.cli import main

    out = tmp_path_factory.mktemp("report") / "report"
    assert main(["report", "--study", str(study), "--out", str(out)]) == 0
    return out, (out / "report.md").read_text(), json.loads((study / "summary.json").read_text())


def section(page: str) -> str:
    """The "Robustness studies" section of the page."""
    start = page.index("## Robustness studies\n")
    return page[start:page.index("\n## ", start + 1)]


def table_rows(text: str, header_start: str) -> list[list[str]]:
    """The body rows of the Markdown table whose header row starts with ``header_start``."""
    lines = text.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith(header_start))
    rows = []
    for line in lines[i + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


def number(cell: str) -> float:
    """``"0.03198 m"`` -> 0.03198, ``"75.0 %"`` -> 75.0, ``"failed"`` -> inf."""
    return math.inf if cell == "failed" else float(cell.split()[0])


def value(v) -> float:
    return float(v)  # "inf" and "nan" included


def printed(cell: str, v: float) -> bool:
    """The cell is ``v`` at 4 significant digits (the page's precision)."""
    x = value(v)
    return number(cell) == x if math.isinf(x) else abs(number(cell) - x) <= 5e-4 * abs(x) + 1e-15


def printed_share(cell: str, v: float) -> bool:
    return abs(number(cell) - 100 * value(v)) <= 0.05 + 1e-9


# --------------------------------------------------------------------------- #
# Embedded
# --------------------------------------------------------------------------- #


def test_the_section_names_the_study_and_its_digests(embedded, study):
    _, page, summary = embedded
    text = section(page)
    assert f"### {summary['name']}" in text and f"{summary['samples']} samples" in text
    file_sha = hashlib.sha256((study / "study.toml").read_bytes()).hexdigest()
    assert summary["file_sha256"] == file_sha and f"study file sha256 `{file_sha}`" in text
    manifest = json.loads((study / ".omr-manifest.json").read_text())
    assert f"study digest `{manifest['stages']['study']['study_sha256']}`" in text
    assert "encoders (counts 1024" in text and "RAC's velocity: differenced" in text


#: The controller file's (the paper's) POFC gains, as summary.json records them.
PAPER_POFC = {"order": 2, "Lambda": [16.0, 16.0, 4.0], "K_d": [1.0, 1.0, 1.0], "omega_o": [16.0, 16.0, 4.0],
              "input_gain": "paper"}


def test_each_pofc_run_s_gain_set_is_recorded_and_stated(embedded, study, fast, tmp_path):
    """summary.json records the controller file and each POFC run's gain set (its name
    and gains); the section names each run's gain set and how its gains differ from
    this report's controller. A single [pofc_gains.fast] table replaces the controller
    file's POFC gains while the run is still labelled plain `pofc`: the section says so."""
    from omr_codegen.cli import main

    _, page, summary = embedded
    assert summary["version"] == 3
    assert summary["controller"]["pofc"] == PAPER_POFC and summary["controller"]["T_s"] == 0.01
    assert summary["gain_sets"] == [{"run": "pofc", "name": "base", "pofc": PAPER_POFC}]
    text = section(page)
    assert ("- run `pofc`: POFC with its controller file's gains (gain set `base`): order 2, Lambda [16, 16, 4], "
            "K_d [1, 1, 1], omega_o [16, 16, 4]; this report's POFC gains") in text
    assert "- run `rac`: RAC with its controller file's gains: K_p [16, 16, 16], K_d [40, 40, 40]" in text
    assert "and this report's controller file (sha256" in text and "replaced" not in text

    record = json.loads((fast / "summary.json").read_text())
    assert [r["label"] for r in record["runs"]] == ["pofc", "rac"]
    assert record["controller"]["pofc"] == PAPER_POFC
    assert record["gain_sets"] == [{"run": "pofc", "name": "fast", "pofc": {**PAPER_POFC, "omega_o": [20.0] * 3}}]
    # this report's RAC is another than the study's: both its lines say how
    import omr_codegen

    paper = (Path(omr_codegen.__file__).parent / "data" / "controller.toml").read_text()
    assert "K_p = [16.0, 16.0, 16.0]" in paper
    (tmp_path / "controller.toml").write_text(paper.replace("K_p = [16.0, 16.0, 16.0]", "K_p = [12.0, 16.0, 16.0]"))
    out = tmp_path / "report"
    assert main(["report", "--controller-config", str(tmp_path / "controller.toml"), "--study", str(fast),
                 "--out", str(out)]) == 0
    text = section((out / "report.md").read_text())
    assert (f"and another controller file than this report's (sha256 `{record['controller_sha256'][:12]}`: rac.K_p "
            "[16, 16, 16] against the report's [12, 16, 16])") in text
    assert ("- run `rac`: RAC with its controller file's gains: K_p [16, 16, 16], K_d [40, 40, 40]; not this "
            "report's RAC gains: K_p [16, 16, 16] against the report's [12, 16, 16]") in text
    assert ("- run `pofc`: POFC with gain set `fast` (its [pofc_gains.fast] table): order 2, Lambda [16, 16, 4], "
            "K_d [1, 1, 1], omega_o [20, 20, 20]; not this report's POFC gains: omega_o [20, 20, 20] against the "
            "report's [16, 16, 4]") in text
    assert ("- its [pofc_gains] table replaced the controller file's POFC gains (order 2, Lambda [16, 16, 4], "
            "K_d [1, 1, 1], omega_o [16, 16, 4]): no run used them") in text
    assert "and controller gains" not in text

    # and the study's own summary.md says the same against its controller file
    assert ("- run `pofc`: POFC with the controller file's gains (gain set `base`): order 2, Lambda [16, 16, 4], "
            "K_d [1, 1, 1], omega_o [16, 16, 4]; the controller file's POFC gains") in (study / "summary.md").read_text()
    assert ("- run `pofc`: POFC with gain set `fast` (its [pofc_gains.fast] table): order 2, Lambda [16, 16, 4], "
            "K_d [1, 1, 1], omega_o [20, 20, 20]; not the controller file's POFC gains: omega_o [20, 20, 20] against "
            "the file's [16, 16, 4]") in (fast / "summary.md").read_text()


def test_summary_md_names_each_fmu_build_digest_once(study, fast):
    """The plant, RAC and the base gains' POFC share one build digest: it is shown
    once, with the FMUs it builds; another gain set's POFC gets its own."""
    def digests(directory: Path) -> str:
        return next(line for line in (directory / "summary.md").read_text().splitlines() if "FMU build digest" in line)

    line = digests(study)
    (one,) = re.findall(r"`([0-9a-f]{12})`", line)
    assert line.endswith(f"FMU build digest `{one}` (plant, pofc:base, rac)"), line
    line = digests(fast)
    shared, own = re.findall(r"`([0-9a-f]{12})`", line)
    assert shared != own and line.endswith(f"FMU build digests `{shared}` (plant, rac), `{own}` (pofc:fast)"), line


def test_the_ray_of_a_drawn_wheel_distance_is_not_named_after_the_initial_posture(fast):
    """x0 and y0 are the initial posture's parameters: the contact point the ray runs
    through is the true robot's (x_i, y_i)."""
    text = (fast / "summary.md").read_text()
    ray = next(line for line in text.splitlines() if "moves its contact point along the ray" in line)
    assert "x0" not in ray and "y0" not in ray, ray
    assert "through wheel i's contact point (x_i, y_i) on the true robot: (x, y) = (x_i, y_i) d / hypot(x_i, y_i)" in ray


def test_the_headline_numbers_are_summary_json_s_on_the_true_and_the_measured_pose(embedded):
    _, page, summary = embedded
    rows = table_rows(section(page), "| index | pose | run |")
    runs = {r["label"]: r for r in summary["runs"]}
    assert summary["measured_column"] == "MAE_xy_meas@steady"
    expected = {(summary["column"], "true"), (summary["measured_column"], "measured")}
    assert {(r[0], r[1]) for r in rows} == expected and len(rows) == 2 * len(runs)
    for column, pose, label, samples, failed, median, p95, meets, beats in rows:
        run = runs[label]
        assert int(samples) == run["samples"] == summary["samples"]
        assert int(failed.split()[0]) == sum(run["failures"].values())
        if pose == "true":
            stats, paired = (run["median"], run["p95"], run["meeting"]), summary["paired"]
        else:
            stats, paired = summary["measured"][label], summary["measured_paired"]
        assert printed(median, stats[0]) and printed(p95, stats[1]) and printed_share(meets, stats[2])
        if label == "rac":
            assert beats == ""
        else:
            assert printed_share(beats, paired[label])


def test_every_index_at_the_window_is_summary_json_s(embedded):
    _, page, summary = embedded
    text = section(page)
    header = next(line for line in text.splitlines() if line.startswith("| run | IAE_xy@"))
    cols = [c.strip().split(" (")[0] for c in header.strip().strip("|").split("|")][1:]
    assert cols == ["IAE_xy@steady", "IAE_theta@steady", "MAE_xy@steady", "MAE_theta@steady"]
    runs = {r["label"]: r for r in summary["runs"]}
    for row in table_rows(text, "| run | IAE_xy@"):
        for col, cell in zip(cols, row[1:]):
            median, p95 = cell.split(" / ")
            assert printed(median, runs[row[0]]["indices"][col][0]) and printed(p95, runs[row[0]]["indices"][col][1])


def test_the_most_influential_parameter_leads_each_target(embedded):
    """Fewer than 20 samples: no PAWN, so each target's parameters are ranked by |rho|."""
    _, page, summary = embedded
    assert summary["pawn"] == {}
    lines = [line for line in section(page).splitlines() if line.startswith("- ") and ": " in line
             and line[2:].split(":")[0].split(",")[0] in summary["sensitivity"]]
    assert len(lines) == len(summary["sensitivity"])
    for line in lines:
        target = line[2:].split(":")[0].split(",")[0]
        rho = summary["sensitivity"][target]
        first = line.split(": ")[-1].split(",")[0].split()
        assert first[0] == max(rho, key=lambda n: abs(rho[n]))
        assert float(first[1]) == pytest.approx(rho[first[0]], abs=0.005)


def test_the_figures_are_copied_and_owned_by_the_report(embedded, study):
    out, page, summary = embedded
    names = [name for name, _ in summary["figures"]]
    assert {"ecdf.png", "paired.png", "ecdf_meas.png", "paired_meas.png", "sensitivity.png"} <= set(names)
    manifest = json.loads((out / ".omr-manifest.json").read_text())
    for name, caption in summary["figures"]:
        copy = out / "studies" / summary["name"] / name
        assert copy.read_bytes() == (study / name).read_bytes()
        entry = manifest["files"][f"studies/{summary['name']}/{name}"]
        assert entry == {"sha256": hashlib.sha256(copy.read_bytes()).hexdigest(), "stage": "report"}
        assert f"![{caption}](studies/{summary['name']}/{name})" in page
    assert manifest["stages"]["report"]["studies"] == {f"studies/{summary['name']}": summary["study_sha256"]}


def test_two_studies_of_one_name_get_distinct_headings(study, fast, tmp_path):
    """Both study files are study.toml: the headings add each one's short study digest
    (the figures go to studies/study and studies/study-2)."""
    from omr_codegen.cli import main

    out = tmp_path / "report"
    assert main(["report", "--study", str(study), "--study", str(fast), "--out", str(out)]) == 0
    text = section((out / "report.md").read_text())
    digests = [json.loads((d / "summary.json").read_text())["study_sha256"] for d in (study, fast)]
    headings = [line for line in text.splitlines() if line.startswith("### ")]
    assert headings == [f"### study (study digest `{d[:12]}`)" for d in digests]
    assert "](studies/study/ecdf.png)" in text and "](studies/study-2/ecdf.png)" in text


def test_a_report_without_the_study_prunes_its_figures(embedded, tmp_path):
    """The copies are the report's own outputs: a later report without --study removes them."""
    from omr_codegen.cli import main

    out, _, _ = embedded
    again = tmp_path / "report"
    shutil.copytree(out, again)
    assert main(["report", "--out", str(again)]) == 0
    page = (again / "report.md").read_text()
    assert not (again / "studies").exists() and "No study is embedded in this report" in page
    assert "### " not in section(page) and "](studies/" not in section(page)
    owned = json.loads((again / ".omr-manifest.json").read_text())["files"]
    assert not any(name.startswith("studies/") for name in owned)


def test_summary_json_reads_back_as_the_summary_it_was(embedded, study):
    from omr_codegen.study import read_study

    _, _, summary = embedded
    back = read_study(study).summary
    assert back == Summary.from_dict(json.loads(json.dumps(back.as_dict())))
    assert json.loads(json.dumps(back.as_dict(), sort_keys=True)) == {k: summary[k] for k in back.as_dict()}
    odd = {**summary, "runs": [{**summary["runs"][0], "p95": "inf", "median": "nan"}]}
    run = Summary.from_dict(odd).runs[0]
    assert run.p95 == math.inf and math.isnan(run.median)


# --------------------------------------------------------------------------- #
# Refused: one line naming --study and the directory, exit 2, nothing written
# --------------------------------------------------------------------------- #


def edit_json(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


def _drop_format(d: dict) -> None:
    del d["format"], d["version"]


BROKEN = {
    "missing": (lambda d: shutil.rmtree(d), "it does not exist"),
    "a file": (lambda d: (shutil.rmtree(d), d.write_text("x\n")), "it is a file"),
    "no summary.json": (lambda d: (d / "summary.json").unlink(), "it has no summary.json"),
    "not JSON": (lambda d: (d / "summary.json").write_text('{"format": '), "its summary.json is not valid JSON"),
    "not UTF-8": (lambda d: (d / "summary.json").write_bytes(b"\xff\xfe"), "its summary.json is not UTF-8"),
    "not an object": (lambda d: (d / "summary.json").write_text("[1, 2]\n"), "format None version None"),
    "older format": (lambda d: edit_json(d / "summary.json", _drop_format), "format None version None"),
    "another version": (lambda d: edit_json(d / "summary.json", lambda s: s.update(version=4)),
                        "format 'omr-codegen study summary' version 4, not"),
    "version 1": (lambda d: edit_json(d / "summary.json", lambda s: s.update(version=1)),  # no gain sets
                  "version 1, not 'omr-codegen study summary' version 3 (another omr-codegen wrote it: rerun the "
                  "study with this one)"),
    "version 2": (lambda d: edit_json(d / "summary.json", lambda s: s.update(version=2)),  # no saturation
                  "version 2, not 'omr-codegen study summary' version 3"),
    "edited": (lambda d: edit_json(d / "summary.json", lambda s: s["paired"].update(pofc=1.0)),
               "was not written there by `omr-codegen study`, or was edited since"),
    "not the tool's": (lambda d: (d / ".omr-manifest.json").unlink(),
                       "was not written there by `omr-codegen study`, or was edited since"),
    "unfinished": (lambda d: edit_json(d / ".omr-manifest.json",
                                       lambda m: m["stages"]["study"].update(complete=False)),
                   "a study there has not finished since its summary.json was written"),
    "figure edited": (lambda d: (d / "ecdf_meas.png").write_bytes((d / "ecdf_meas.png").read_bytes() + b"\0"),
                      "its figure 'ecdf_meas.png' is missing, or was changed since"),
    "figure missing": (lambda d: (d / "paired.png").unlink(), "its figure 'paired.png' is missing"),
}


def refused(cli, tmp_path: Path, *dirs: str, reason: str, bad: str) -> None:
    out = tmp_path / "report"
    r = cli("report", *[a for d in dirs for a in ("--study", d)], "--out", str(out))
    assert r.code == 2, r.err
    assert r.out == "" and len(r.err.strip().splitlines()) == 1, r.err
    assert r.err.startswith(f"omr-codegen: error: --study = {bad!r}: expected ") and reason in r.err, r.err
    assert not out.exists()


@pytest.mark.parametrize("case", list(BROKEN))
def test_a_directory_that_is_not_a_finished_study_is_refused(cli, study, tmp_path, case):
    broken = tmp_path / "study"
    shutil.copytree(study, broken)
    damage, reason = BROKEN[case]
    damage(broken)
    refused(cli, tmp_path, str(broken), reason=reason, bad=str(broken))


def test_an_empty_name_is_refused_not_the_working_directory(cli, study, tmp_path, monkeypatch):
    monkeypatch.chdir(study)  # a finished study: "" must not mean it
    refused(cli, tmp_path, "", reason="the name is empty", bad="")


def test_the_same_study_twice_is_refused(cli, study, tmp_path):
    refused(cli, tmp_path, str(study), f"{study}/", reason=f"each study once (it is {str(study)!r} again)",
            bad=f"{study}/")


def test_a_copy_of_the_same_study_is_refused_by_its_study_digest(cli, study, tmp_path):
    """A copy elsewhere is the same study (the same study digest): embedding it again
    would repeat its section and its figures under studies/NAME-2."""
    copy = tmp_path / "copy"
    shutil.copytree(study, copy)
    digest = json.loads((study / "summary.json").read_text())["study_sha256"]
    refused(cli, tmp_path, str(study), str(copy), bad=str(copy),
            reason=f"each study once (it is {str(study)!r} again: the same study digest {digest[:12]})")


def test_a_study_of_another_robot_is_refused(cli, study, tmp_path):
    """The study records its nominal robot: one whose controllers were built for a 30-kg
    robot does not belong in the 35-kg robot's report (and is embedded in its own)."""
    r = cli("robot")
    (tmp_path / "light.toml").write_text(r.out.replace("m = 35.0 ", "m = 30.0 ", 1))
    other = finished_study(tmp_path / "light", SENSING, samples=2, top='robot = "../light.toml"\n')
    refused(cli, tmp_path, str(study), str(other), bad=str(other),
            reason="a study of this report's robot (--robot); its controllers were built from another robot: "
                   "m = 30 in the study against 35")


def test_a_sensed_study_ranks_the_parameters_on_the_measured_pose_too(study):
    """With sensing, the sensitivity covers the measured-pose index and its paired log
    ratio beside the true-pose ones, each the Spearman rho of results.parquet's own
    columns (computed here with scipy on the raw rows)."""
    import numpy as np
    import pandas as pd
    from scipy.stats import spearmanr

    summary = json.loads((study / "summary.json").read_text())
    rows = pd.read_parquet(study / "results.parquet")
    col = summary["measured_column"]
    assert col.startswith("MAE_xy_meas@")
    by = {run: rows[rows["run"] == run].sort_values("sample") for run in ("pofc", "rac")}
    targets = {"pofc (measured)": by["pofc"][col].to_numpy(), "rac (measured)": by["rac"][col].to_numpy(),
               "log(pofc/rac) (measured)": np.log(by["pofc"][col].to_numpy()) - np.log(by["rac"][col].to_numpy())}
    params = [c for c in rows.columns if c.startswith("p.")]
    assert params
    for target, y in targets.items():
        assert target in summary["sensitivity"], target
        for p in params:
            want = spearmanr(by["pofc"][p].to_numpy(), y).statistic
            got = summary["sensitivity"][target][p[2:]]
            assert (math.isnan(want) and math.isnan(got)) or got == pytest.approx(want, abs=1e-12), (target, p)

    # and from the measured column, not the true one: a measured index made a function
    # of one parameter alone ranks that parameter +-1 and leaves the true-pose row as it was
    from omr_codegen.study import analyse

    spec = load_study(study.parent / "study.toml")  # the file the study ran (out/ has a copy)
    frame = rows.copy()
    first = params[0]
    frame.loc[frame["run"] == "pofc", col] = frame.loc[frame["run"] == "pofc", first]
    frame.loc[frame["run"] == "rac", col] = 1.0 / frame.loc[frame["run"] == "rac", first]
    again = analyse(spec, frame)
    assert again.sensitivity["pofc (measured)"][first[2:]] == pytest.approx(1.0)
    assert again.sensitivity["rac (measured)"][first[2:]] == pytest.approx(-1.0)
    assert again.sensitivity["log(pofc/rac) (measured)"][first[2:]] == pytest.approx(1.0)
    assert again.sensitivity["pofc"] == pytest.approx(summary["sensitivity"]["pofc"], nan_ok=True)
