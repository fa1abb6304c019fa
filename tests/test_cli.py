"""The CLI contract: JSON shapes, exit codes, one-line errors."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
import sympy as sp

from omr_codegen.model import PARAMS


def test_derive_json_is_parseable_by_sympy(cli, model):
    res = cli("derive", "--json")
    assert res.code == 0, res.err
    data = res.json()
    names = {s: sp.Symbol(s, real=True) for s in ("x", "y", "theta", "dx", "dy", "dtheta")}
    names.update({k: v for k, v in PARAMS.items()})
    for key in ("M", "C", "D", "B"):
        parsed = sp.Matrix([[sp.sympify(e, locals=names) for e in row] for row in data[key]])
        diff = (parsed - model.matrices()[key]).applyfunc(lambda e: sp.simplify(sp.expand_trig(e)))
        assert diff == sp.zeros(3, 3), key
    assert data["robot"]["m"] == 35.0


def test_derive_human_output_quotes_eq1_at_this_robot(cli):
    """The numeric matrices printed "At this robot" are eq. 1 as printed in the paper,
    evaluated here (tests/reference.py) at theta = 0, dtheta = 1."""
    import numpy as np

    from omr_codegen.spec import load_robot
    from reference import eq1_matrices

    res = cli("derive")
    assert res.code == 0, res.err
    parts = re.split(r"^([MCDB]) = ", res.out.split("At this robot:")[1], flags=re.M)[1:]
    printed = {name: " ".join(text.split()) for name, text in zip(parts[::2], parts[1::2])}
    assert set(printed) == set("MCDB"), res.out
    theta, dtheta = sp.Symbol("theta", real=True), sp.Symbol("dtheta", real=True)
    want = dict(zip("MCDB", eq1_matrices(load_robot().as_dict(), 0.0, 1.0)))
    for name, text in printed.items():
        got = np.array(sp.sympify(text, locals={"theta": theta, "dtheta": dtheta}).subs({theta: 0, dtheta: 1}),
                       dtype=float)
        assert np.allclose(got, want[name], rtol=1e-5, atol=1e-9), (name, got, want[name])


def test_verify_json(cli):
    res = cli("verify", "--json")
    assert res.code == 0, res.out
    data = res.json()
    assert data["holds"] is True
    names = {c["name"] for c in data["checks"]}
    assert {"Mdot - 2C skew-symmetric", "M positive definite", "energy balance"} <= names
    assert all(set(c) == {"name", "holds", "detail"} for c in data["checks"])


def verify_rows(out: str) -> dict[str, str]:
    """``{check name: "yes" | "NO"}`` from the table ``verify`` prints (aligned columns)."""
    lines = out.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("check ") and " holds " in line)
    col = lines[header].index(" holds ") + 1
    rows = {}
    for line in lines[header + 1:]:
        if not line.strip():
            break
        rows[line[:col].strip()] = line[col:].split()[0]
    return rows


def test_verify_table_counts_the_checks(cli, write):
    """The table has one row per check of the certificate, and the summary line and the
    exit status count them: all hold for the paper's inputs; for a sample time the
    health check rejects, the failing rows are counted and the exit status is 1."""
    names = [c["name"] for c in cli("verify", "--json").json()["checks"]]
    res = cli("verify")
    assert res.code == 0
    rows = verify_rows(res.out)
    assert set(rows) == set(names) and set(rows.values()) == {"yes"}, rows
    assert f"{len(names)} of {len(names)} checks hold" in res.out

    from omr_codegen.spec import read_toml

    text = read_toml(None, "controller.toml")[1]
    lines = [("T_s = 0.2" if line.split("=")[0].strip() == "T_s" else line) for line in text.splitlines()]
    res = cli("verify", "--controller-config", str(write("c.toml", "\n".join(lines) + "\n")))
    rows = verify_rows(res.out)
    failing = sum(v == "NO" for v in rows.values())
    assert res.code == 1 and failing >= 1 and set(rows.values()) == {"yes", "NO"}, res.out
    assert f"{len(rows) - failing} of {len(rows)} checks hold" in res.out


def test_gains_json(cli):
    res = cli("gains", "--order", "3", "--omega", "2", "--json")
    assert res.code == 0
    data = res.json()
    assert data["order"] == 3 and data["omega"] == 2.0
    assert data["lambda"] == [32.0, 80.0, 80.0, 40.0, 10.0]
    assert data["holds"] is True


@pytest.mark.parametrize("argv, needle", [
    (("gains", "--order", "0", "--omega", "1"), "--order = '0'"),
    (("gains", "--order", "2", "--omega", "-1"), "--omega = '-1'"),
    (("gains", "--order", "2", "--omega", "nan"), "--omega = 'nan'"),
    (("gains", "--order", "two", "--omega", "1"), "--order = 'two'"),
    (("gains", "--omega", "1"), "--order"),
    (("derive", "--robto", "x"), "unrecognized arguments"),
    (("derive", "--robot", "/nonexistent.toml"), "an existing TOML file"),
    (("frobnicate",), "invalid choice"),
])
def test_bad_input_is_one_line_and_exit_2(cli, argv, needle):
    res = cli(*argv)
    assert res.code == 2
    assert res.out == ""
    lines = res.err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.err


def test_bad_robot_file_through_cli(cli, write):
    path = write("r.toml", "m = -1\n")
    res = cli("verify", "--robot", str(path))
    assert res.code == 2 and "m = -1:" in res.err and "Traceback" not in res.err


def test_robot_prints_the_builtin_spec(cli):
    res = cli("robot")
    assert res.code == 0 and "k_b =" in res.out and "328 rpm/V" in res.out


def test_module_entry_point_runs_without_traceback():
    proc = subprocess.run([sys.executable, "-m", "omr_codegen", "gains", "--order", "1", "--omega", "0"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "--omega" in proc.stderr


def test_simulate_json(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = cli("simulate", "--scenario", "circle", "--controller", "rac", "--json", "--out", str(tmp_path / "o"))
    assert res.code == 0, res.err
    data = res.json()
    assert data["scenario"] == "circle" and data["controller"] == "rac"
    assert [w["name"] for w in data["windows"]] == ["whole run", "steady"]
    assert set(data["windows"][0]) == {"name", "t_start", "t_end", "IAE_xy", "IAE_theta", "MAE_xy", "MAE_theta"}
    assert (tmp_path / "o" / "circle_rac.csv").is_file()


@pytest.mark.parametrize("argv, needle", [
    (("simulate", "--scenario", "square", "--controller", "pofc"), "--scenario = 'square'"),
    (("simulate", "--scenario", "circle", "--controller", "pid"), "--controller = 'pid'"),
    (("simulate", "--scenario", "circle"), "--controller"),
])
def test_simulate_bad_input(cli, argv, needle):
    res = cli(*argv)
    assert res.code == 2 and len(res.err.strip().splitlines()) == 1 and needle in res.err, res.err


def test_all_runs_every_stage_from_a_clean_directory(tmp_path):
    """The README's first command's job, end to end, in an empty working directory."""
    proc = subprocess.run([sys.executable, "-m", "omr_codegen", "all"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    *stage_lines, last = proc.stdout.splitlines()
    assert [line.split()[0] for line in stage_lines] == ["derive", "verify", "generate", "compile", "fmu", "report"]
    assert all(" ok " in line for line in stage_lines)
    assert last.startswith(f"outputs under {tmp_path}")
    from omr_codegen.fmu import model_identifier
    from omr_codegen.spec import load_robot

    plant = f"build/fmu/{model_identifier('plant', load_robot())}.fmu"
    for path in ("generated/.omr-manifest.json", "build/controller/libomr_controller.a", plant, "report/report.md"):
        assert (tmp_path / path).is_file(), path
