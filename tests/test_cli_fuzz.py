"""Hypothesis over every verb's options and every spec file's keys: whatever the input,
the CLI exits 0, 1 or 2 with at most one line on stderr and never a traceback, JSON
output is strict JSON, and a refused run writes nothing.

The verbs that only read (derive, verify, gains) and the validation in front of the
writing verbs run in-process; `generate` runs only for inputs the validation accepts
(a few examples: each takes seconds)."""

from __future__ import annotations

import json
import math
import re
import tomllib
from importlib.resources import files
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

DATA = Path(str(files("omr_codegen") / "data"))
ROBOT = tomllib.loads((DATA / "robot.toml").read_text())
CONTROLLER = tomllib.loads((DATA / "controller.toml").read_text())
CIRCLE = tomllib.loads((DATA / "scenarios" / "circle.toml").read_text())

#: Values a hostile or careless user writes.
NASTY_NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.sampled_from([0, -0.0, 1e-320, 5e-324, 1e308, -1e308, 10**30, 1e-13, 1e13, 2**63]),
)
NASTY_VALUES = st.one_of(NASTY_NUMBERS, st.text(max_size=8), st.booleans(),
                         st.lists(NASTY_NUMBERS, max_size=4), st.dictionaries(st.text(max_size=4), st.integers(),
                                                                             max_size=2))


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def toml_text(table: dict) -> str:
    top = "".join(f"{k} = {toml_value(v)}\n" for k, v in table.items() if not isinstance(v, dict))
    sections = "".join(f"[{k}]\n" + "".join(f"{kk} = {toml_value(vv)}\n" for kk, vv in v.items())
                       for k, v in table.items() if isinstance(v, dict))
    return top + sections


@st.composite
def mutated(draw, base: dict):
    """``base`` with one or two keys (anywhere) dropped, renamed, or given a nasty value."""
    table = json.loads(json.dumps(base))
    for _ in range(draw(st.integers(1, 2))):
        sections = [None] + [k for k, v in table.items() if isinstance(v, dict)]
        section = draw(st.sampled_from(sections))
        target = table if section is None else table[section]
        keys = [k for k in target if not isinstance(target[k], dict)]
        if not keys:
            continue
        key = draw(st.sampled_from(keys))
        action = draw(st.sampled_from(["drop", "rename", "value", "value"]))
        if action == "drop":
            del target[key]
        elif action == "rename":
            target[key + draw(st.sampled_from(["_", "x", "0"]))] = target.pop(key)
        else:
            target[key] = draw(NASTY_VALUES)
    return table


def assert_clean(res, *, codes=(0, 1, 2)):
    assert res.code in codes, (res.code, res.err)
    assert "Traceback" not in res.err and len(res.err.strip().splitlines()) <= 1, res.err
    if res.code == 2:
        assert res.err.startswith("omr-codegen: ") and res.out == "", res.err


FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@FAST
@given(table=mutated(ROBOT), verb=st.sampled_from(["derive", "verify"]), as_json=st.booleans())
def test_any_robot_file(cli, tmp_path, table, verb, as_json):
    path = tmp_path / "robot.toml"
    path.write_text(toml_text(table))
    res = cli(verb, "--robot", str(path), *(["--json"] if as_json else []))
    assert_clean(res)
    if res.code == 2:
        assert str(path) in res.err
    elif as_json:
        json.loads(res.out, parse_constant=lambda c: pytest.fail(f"bare {c} in JSON"))


#: A controller file the certificate refuses (T_s = 1 s is far too slow for the gains).
SLOW_SAMPLING = {**CONTROLLER, "T_s": 1}


@FAST
@given(table=mutated(CONTROLLER), as_json=st.booleans())
@example(table=SLOW_SAMPLING, as_json=False)
@example(table=SLOW_SAMPLING, as_json=True)
def test_any_controller_file(cli, tmp_path, table, as_json):
    path = tmp_path / "controller.toml"
    path.write_text(toml_text(table))
    res = cli("verify", "--controller-config", str(path), *(["--json"] if as_json else []))
    assert_clean(res)
    if res.code == 1:  # the certificate fails: it says so, in either form
        if as_json:
            assert not res.json()["holds"]
        else:
            held = re.search(r"^(\d+) of (\d+) checks hold$", res.out, re.M)
            assert held and int(held[1]) < int(held[2]) and re.search(r"\sNO\s", res.out), res.out
    if res.code != 2 and as_json:
        json.loads(res.out, parse_constant=lambda c: pytest.fail(f"bare {c} in JSON"))


@FAST
@given(order=st.one_of(st.integers(-5, 20).map(str), st.text(max_size=6), st.just("1" + "0" * 400)),
       omega=st.one_of(NASTY_NUMBERS.map(str), st.text(max_size=6)))
def test_any_gains_options(cli, order, omega):
    res = cli("gains", "--order", order, "--omega", omega, "--json")
    assert_clean(res)
    if res.code == 0:
        data = json.loads(res.out, parse_constant=lambda c: pytest.fail(f"bare {c} in JSON"))
        assert 1 <= data["order"] <= 8 and all(math.isfinite(v) for v in data["lambda"])


@FAST
@given(table=mutated(CIRCLE), controller=st.sampled_from(["pofc", "rac"]))
def test_any_scenario_file_is_validated_before_any_build(cli, tmp_path, table, controller, monkeypatch):
    """A bad scenario is refused before an FMU is built (no build runs: the FMU
    builder is replaced by one that fails the test); a good one reaches the build."""
    from omr_codegen import cli as cli_module

    class Reached(Exception):
        pass

    def no_build(*args, **kwargs):
        raise Reached

    monkeypatch.setattr(cli_module, "_fmus_for", no_build)
    path = tmp_path / "scenario.toml"
    path.write_text(toml_text(table))
    try:
        res = cli("simulate", "--scenario", str(path), "--controller", controller)
    except Reached:
        return
    assert_clean(res, codes=(2,))
    assert str(path) in res.err


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(argv=st.lists(st.sampled_from(["generate", "fmu", "compile", "simulate", "report", "all", "--out", "",
                                      "--force", "--fmus", "--robot", "/dev/zero", "--scenario", "circle",
                                      "--controller", "pofc", "--generated", "/", "--json", "--order", "x",
                                      "--allow-uncertified", "--no-payload", "-"]), min_size=1, max_size=6))
def test_any_option_soup_is_refused_cleanly_or_runs(cli, tmp_path, monkeypatch, argv):
    """Random option lists: refused with one line, or (when they happen to form a valid
    command) stopped where the expensive work would start, after every option and
    input was validated. Nothing is written to the working directory by a refused
    command."""
    import subprocess

    from omr_codegen import cli as cli_module
    from omr_codegen import cosim, emit, fmu, report

    class Reached(Exception):
        pass

    def stop(*args, **kwargs):
        raise Reached

    for module, name in ((emit, "generate"), (fmu, "build_fmus"), (fmu, "compile_fmus"), (report, "make_report"),
                         (cosim, "simulate"), (cli_module, "_fmus_for"), (subprocess, "run")):
        monkeypatch.setattr(module, name, stop)
    work = tmp_path / "work"
    work.mkdir(exist_ok=True)
    monkeypatch.chdir(work)
    try:
        res = cli(*argv)
    except Reached:
        return
    assert_clean(res, codes=(0, 2))
    if res.code == 2:
        assert list(work.iterdir()) == []
