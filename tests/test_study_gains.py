"""Studies that compare gain sets (issue 17, item 5): RAC gain sets beside POFC's, the
gains designed for a robot without a controller file, and the shipped example-robot
studies that compare POFC (designed), RAC (designed) and RAC (paper's gains)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from omr_codegen.study import build_study_fmus, load_study, run_study
from test_study import write_study

TWO_RACS = """
[rac_gains.slow]           # the paper's RAC gains (the controller file's): nothing replaced
[rac_gains.matched]        # RAC at POFC's bandwidth
K_p = [256.0, 256.0, 16.0]
K_d = [32.0, 32.0, 8.0]
"""


def test_each_rac_gain_set_is_a_run_of_its_own_fmu(tmp_path):
    """Two [rac_gains] tables: two RAC runs a sample, labelled by set, each with an FMU
    built from its gains (so their indices differ), POFC paired with the first."""
    spec = load_study(write_study(tmp_path, samples=4, extra=TWO_RACS))
    assert spec.runs == [("pofc", "pofc", "base"), ("rac:slow", "rac", "slow"), ("rac:matched", "rac", "matched")]
    assert spec.reference_rac == "rac:slow"
    assert spec.rac_controller("matched").rac.K_p == (256.0, 256.0, 16.0)
    assert spec.rac_controller("slow").rac == spec.controller.rac
    paths, digests = build_study_fmus(spec, tmp_path / "fmus")
    assert {"rac:slow", "rac:matched"} <= set(paths) and paths["rac:slow"] != paths["rac:matched"]
    assert digests["rac:slow"] != digests["rac:matched"]
    result = run_study(spec, tmp_path / "out", workers=0, fmus=(paths, digests), progress=open("/dev/null", "w"))
    import pyarrow.parquet as pq

    rows = pq.read_table(result.root / "results.parquet").to_pylist()
    by_run = {}
    for r in rows:
        by_run.setdefault(r["run"], []).append(r["MAE_xy@steady"])
    assert sorted(by_run) == ["pofc", "rac:matched", "rac:slow"] and all(len(v) == 4 for v in by_run.values())
    assert all(r["status"] == "ok" for r in rows)
    # the matched RAC tracks the short circle better than the paper's slow one on every sample
    assert np.all(np.array(by_run["rac:matched"]) < np.array(by_run["rac:slow"]))
    summary = (result.root / "summary.md").read_text()
    assert "- run `rac:matched`: RAC with gain set `matched` (its [rac_gains.matched] table): K_p [256, 256, 16]" \
        in summary
    assert "compare with run `rac:slow` (the first RAC gain set)" in summary
    record = json.loads((result.root / "summary.json").read_text())
    assert [g["run"] for g in record["rac_gain_sets"]] == ["rac:slow", "rac:matched"]
    assert record["rac_gain_sets"][1]["rac"] == {"K_p": [256.0, 256.0, 16.0], "K_d": [32.0, 32.0, 8.0]}


def test_rac_gains_without_rac_are_refused(tmp_path, cli):
    path = write_study(tmp_path, extra=TWO_RACS)
    path.write_text(path.read_text().replace('controllers = ["pofc", "rac"]', 'controllers = ["pofc"]', 1))
    r = cli("study", str(path), "--out", str(tmp_path / "out"), "--workers", "0")
    lines = r.err.strip().splitlines()
    assert r.code == 2 and len(lines) == 1 and 'no [rac_gains] table when controllers has no "rac"' in lines[0], r.err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
@pytest.mark.parametrize("name,example", [("ssl_circle", "ssl"), ("mecanum_circle", "mecanum")])
def test_the_example_robot_studies_compare_designed_pofc_with_both_racs(name, example):
    """The shipped studies of the example robots: no controller file, so POFC and RAC
    have the gains designed for the robot (exactly `gains --design`'s), beside RAC with
    the paper's gains; encoders and a mismatched robot, as the paper studies."""
    from omr_codegen.design import design_gains
    from omr_codegen.model import derive
    from omr_codegen.spec import load_robot

    spec = load_study(name)
    robot = load_robot(Path(spec.where).parents[1] / "examples" / f"{example}.toml")
    assert spec.robot == robot
    designed = design_gains(derive(robot), robot).controller
    assert spec.controller.pofc.input_gain == designed.pofc.b_hat and spec.controller.rac == designed.rac
    assert {k: v for k, v in vars(spec.controller.pofc).items() if k not in ("input_gain",)} == \
        {k: v for k, v in vars(designed.pofc).items() if k not in ("input_gain",)}
    assert spec.controller_source.startswith("gains designed for the nominal robot")
    assert [label for label, _, _ in spec.runs] == ["pofc", "rac:designed", "rac:paper"]
    assert spec.rac_controller("paper").rac.K_p == (16.0, 16.0, 16.0) and spec.rac_controller("designed").rac == \
        designed.rac
    assert spec.scenario.sensing.encoders is not None and len(spec.distributions) >= 10
