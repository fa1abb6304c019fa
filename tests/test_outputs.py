"""Nothing lost, one line for every bad path: the tool owns only the files it wrote.

Each test names the defect of the landed 0.1 it guards against (issue 9)."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from importlib.resources import files

from omr_codegen.fsutil import MANIFEST, TMP_MARK, publish

DATA = Path(str(files("omr_codegen") / "data"))


def snapshot(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def one_line(res) -> str:
    lines = res.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.err, res.err
    return lines[0]


def fmu_name(role: str) -> str:
    """The file `omr-codegen fmu` names the paper robot's ``role`` FMU: its modelIdentifier."""
    from omr_codegen.fmu import fmu_specs
    from omr_codegen.spec import load_controller, load_robot

    return next(f"{s.identifier}.fmu" for s in fmu_specs(load_robot(), load_controller()) if s.role == role)


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """FMUs built once by `omr-codegen fmu`, for the simulate tests."""
    out = tmp_path_factory.mktemp("fmus") / "fmu"
    proc = subprocess.run([sys.executable, "-m", "omr_codegen", "fmu", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return out


# ---------------------------------------------------------------- ownership

def test_generate_into_a_clone_keeps_everything_it_did_not_write(cli, tmp_path):
    """0.1: `generate --out .` inside a clone deleted .git and src/."""
    (tmp_path / ".git").mkdir()
    (tmp_path / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "main.c").write_text("int main(void) { return 0; }\n")
    (tmp_path / "README.md").write_text("mine\n")
    before = snapshot(tmp_path)
    res = cli("generate", "--out", str(tmp_path))
    assert res.code == 0, res.err
    after = snapshot(tmp_path)
    assert {k: after[k] for k in before} == before
    assert "controller/omr_pofc.c" in after and MANIFEST in after
    owned = json.loads((tmp_path / MANIFEST).read_text())["files"]
    assert set(owned) == set(after) - set(before) - {MANIFEST}


def test_a_file_the_tool_did_not_write_is_refused_then_forced(cli, tmp_path):
    target = tmp_path / "controller" / "omr_pofc.c"
    target.parent.mkdir()
    target.write_text("/* my hand-written controller */\n")
    res = cli("generate", "--out", str(tmp_path))
    line = one_line(res)
    assert res.code == 2 and str(target) in line and "--force" in line
    assert target.read_text() == "/* my hand-written controller */\n"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["controller", "omr_pofc.c"], "half-written output"
    res = cli("generate", "--out", str(tmp_path), "--force")
    assert res.code == 0, res.err
    assert "omr_pofc_step" in target.read_text()


def test_a_second_simulate_keeps_the_first_runs_csv(cli, tmp_path, fmus):
    """0.1: a second `simulate --out runs` deleted the first run's CSV."""
    runs = tmp_path / "runs"
    for controller in ("pofc", "rac"):
        res = cli("simulate", "--scenario", "circle", "--controller", controller, "--fmus", str(fmus),
                  "--out", str(runs))
        assert res.code == 0, res.err
    assert sorted(p.name for p in runs.iterdir()) == [MANIFEST, "circle_pofc.csv", "circle_rac.csv"]


def test_prune_removes_only_unchanged_files_it_owned(tmp_path):
    publish({"a.txt": "a\n", "b.txt": "b\n", "c.txt": "c\n"}, tmp_path, stage="generate")
    (tmp_path / "c.txt").write_text("edited by the user\n")
    publish({"a.txt": "a2\n"}, tmp_path, stage="generate")
    assert sorted(p.name for p in tmp_path.iterdir()) == [MANIFEST, "a.txt", "c.txt"]
    assert (tmp_path / "c.txt").read_text() == "edited by the user\n"
    # the edited file is the user's now: the tool refuses to overwrite it
    from omr_codegen.fsutil import OwnershipError

    with pytest.raises(OwnershipError):
        publish({"c.txt": "c2\n"}, tmp_path, stage="generate")


@pytest.mark.parametrize("first, second", [(("generate", "--out", "{D}"), ("fmu", "--out", "{D}")),
                                           (("generate", "--out", "{D}"), ("compile", "--generated", "{D}",
                                                                           "--out", "{D}"))])
def test_stages_sharing_a_directory_keep_each_others_files(cli, tmp_path, first, second):
    """Hostile review: `generate --out D; fmu --out D` deleted all 37 generated files, and
    `compile --generated D --out D` the sources it had just compiled."""
    out = tmp_path / "d"
    fill = lambda argv: [a.replace("{D}", str(out)) for a in argv]  # noqa: E731
    assert cli(*fill(first)).code == 0
    before = snapshot(out)
    res = cli(*fill(second))
    assert res.code == 0, res.err
    after = snapshot(out)
    assert {k: after.get(k) for k in before if k != MANIFEST} == {k: v for k, v in before.items() if k != MANIFEST}
    assert cli(*fill(first)).code == 0 and cli(*fill(second)).code == 0  # and again, both ways
    assert set(snapshot(out)) == set(after)


def test_an_edited_generated_file_is_not_overwritten_silently(cli, tmp_path):
    """Hostile review: an edit to a generated file vanished on the next generate."""
    out = tmp_path / "d"
    assert cli("generate", "--out", str(out)).code == 0
    edited = out / "controller" / "omr_pofc.c"
    edited.write_text(edited.read_text() + "/* my fix */\n")
    res = cli("generate", "--out", str(out), "--robot", str(_robot(tmp_path, m=30.0)))
    line = one_line(res)
    assert res.code == 2 and str(edited) in line and "edited" in line and "--force" in line
    assert edited.read_text().endswith("/* my fix */\n")
    assert cli("generate", "--out", str(out), "--robot", str(_robot(tmp_path, m=30.0)), "--force").code == 0
    assert not edited.read_text().endswith("/* my fix */\n")


def test_a_users_file_named_like_the_manifest_is_not_overwritten(tmp_path):
    from omr_codegen.fsutil import OwnershipError

    (tmp_path / MANIFEST).write_text("my notes\n")
    with pytest.raises(OwnershipError):
        publish({"a.txt": "a\n"}, tmp_path, stage="generate")
    assert (tmp_path / MANIFEST).read_text() == "my notes\n" and not (tmp_path / "a.txt").exists()


def test_the_example_program_stays_executable(cli, tmp_path):
    """Hostile review: every published file was mode 644, so build/controller/example
    could not run."""
    tree, build = tmp_path / "gen", tmp_path / "build"
    assert cli("generate", "--out", str(tree)).code == 0
    assert cli("compile", "--generated", str(tree), "--out", str(build)).code == 0
    proc = subprocess.run([str(build / "example"), str(tree / "controller" / "example_input.csv")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_pruning_never_follows_a_symlinked_directory(cli, tmp_path):
    """Hostile review: with D/controller replaced by a symlink, a later run deleted the
    files at the link's target."""
    out, elsewhere = tmp_path / "d", tmp_path / "firmware"
    assert cli("generate", "--out", str(out)).code == 0
    (out / "controller").rename(elsewhere)
    (out / "controller").symlink_to(elsewhere)
    before = snapshot(elsewhere)
    publish({"only.txt": "x\n"}, out, stage="generate")  # generate now produces other files: prunes its own
    assert snapshot(elsewhere) == before


@pytest.mark.parametrize("verb", ["generate", "fmu", "report", "all"])
def test_out_naming_an_existing_file_is_refused(cli, tmp_path, verb):
    """0.1: `--out FILE` renamed the file to a hidden name and put a directory there."""
    path = tmp_path / "taken"
    path.write_text("precious\n")
    res = cli(verb, "--out", str(path))
    line = one_line(res)
    assert res.code == 2 and "--out" in line and str(path) in line
    assert path.read_text() == "precious\n" and sorted(p.name for p in tmp_path.iterdir()) == ["taken"]


@pytest.mark.parametrize("argv", [("generate", "--out", ""), ("fmu", "--out", ""), ("compile", "--out", ""),
                                  ("compile", "--generated", ""), ("simulate", "--scenario", "circle",
                                                                  "--controller", "rac", "--out", "")])
def test_an_empty_out_is_refused_not_the_default(cli, tmp_path, monkeypatch, argv):
    """0.1: `--out ""` silently meant the default."""
    monkeypatch.chdir(tmp_path)
    res = cli(*argv)
    assert res.code == 2 and "''" in one_line(res)
    assert list(tmp_path.iterdir()) == []


def test_simulate_with_a_robot_writes_only_where_it_was_told(cli, tmp_path, monkeypatch):
    """0.1: `simulate --robot X --out D` also overwrote ./build/fmu."""
    from omr_codegen.spec import load_robot

    monkeypatch.chdir(tmp_path)
    robot = tmp_path / "robot.toml"
    robot.write_text("".join(f"{k} = {v!r}\n" for k, v in {**load_robot().as_dict(), "m": 30.0}.items()))
    res = cli("simulate", "--robot", str(robot), "--scenario", "circle", "--controller", "pofc",
              "--out", str(tmp_path / "runs"))
    assert res.code == 0, res.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot.toml", "runs"]


def test_dead_runs_temporaries_are_removed_by_the_next_run(cli, tmp_path):
    """0.1: `kill -9` left `.NAME.tmp-*` trees that no later run removed."""
    out = tmp_path / "out"
    assert cli("generate", "--out", str(out)).code == 0
    leftovers = [out / f".omr_pofc.c{TMP_MARK}99999-1", out / "controller" / f".omr_pofc.c{TMP_MARK}99999-2",
                 out / f".{MANIFEST}{TMP_MARK}99999-3"]
    for p in leftovers:
        p.write_text("partial")
    (out / "controller" / ".my-hidden-file").write_text("mine")
    assert cli("generate", "--out", str(out)).code == 0
    assert not any(p.exists() for p in leftovers)
    assert (out / "controller" / ".my-hidden-file").read_text() == "mine"


@pytest.mark.slow
def test_concurrent_runs_each_succeed_or_refuse_cleanly(tmp_path):
    """0.1: concurrent runs into one --out crashed with tracebacks."""
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "omr_codegen", "generate", "--out", str(out)]
    procs = [subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(4)]
    results = [(p.wait(timeout=600), p.stderr.read()) for p in procs]
    for code, err in results:
        assert code in (0, 2) and "Traceback" not in err, err
        if code == 2:
            assert len(err.strip().splitlines()) == 1 and "another run holds its lock" in err, err
    assert any(code == 0 for code, _ in results)
    assert not [p for p in out.rglob("*") if TMP_MARK in p.name]
    owned = {k: e["sha256"] for k, e in json.loads((out / MANIFEST).read_text())["files"].items()}
    assert {k: v for k, v in snapshot(out).items() if k != MANIFEST} == owned


# ---------------------------------------------------------------- OSError: one line, exit 2

def test_an_unwritable_output_directory_is_one_line(cli, tmp_path):
    """Permission denied for real: a mode-555 directory, or for root (which ignores
    modes) a directory sysfs refuses to create."""
    if os.geteuid() == 0:
        out = Path("/sys/kernel/omr-codegen-test-out")
    else:
        out = tmp_path / "ro"
        out.mkdir()
        out.chmod(0o555)
    try:
        res = cli("generate", "--out", str(out))
        line = one_line(res)
        assert res.code == 2 and str(out) in line and ("denied" in line or "not permitted" in line), line
    finally:
        if out.is_relative_to(tmp_path):
            out.chmod(0o755)


@pytest.mark.parametrize("err", ["ENOSPC", "EROFS", "EACCES", "EIO"])
def test_a_write_error_midway_is_one_line_and_changes_nothing(cli, tmp_path, monkeypatch, err):
    """A full disk or a read-only remount in the middle of writing: one line, exit 2,
    the previous output intact, no temporaries."""
    import errno

    from omr_codegen import fsutil

    out = tmp_path / "out"
    assert cli("generate", "--out", str(out)).code == 0
    before = snapshot(out)
    real, calls = fsutil._write_atomic, [0]

    def failing(target, data, serial, *rest):
        calls[0] += 1
        if calls[0] == 5:
            code = getattr(errno, err)
            raise OSError(code, os.strerror(code), str(target))
        return real(target, data, serial, *rest)

    monkeypatch.setattr(fsutil, "_write_atomic", failing)
    res = cli("generate", "--out", str(out), "--robot", str(_robot(tmp_path, m=30.0)))
    line = one_line(res)
    assert res.code == 2 and os.strerror(getattr(errno, err)) in line and str(out) in line
    assert snapshot(out) == before and not [p for p in out.rglob("*") if TMP_MARK in p.name]


def _robot(tmp_path: Path, **changes: float) -> Path:
    from omr_codegen.spec import load_robot

    path = tmp_path / "robot.toml"
    path.write_text("".join(f"{k} = {v!r}\n" for k, v in {**load_robot().as_dict(), **changes}.items()))
    return path


def test_outputs_under_a_file_are_one_line(cli, tmp_path):
    (tmp_path / "file").write_text("x")
    res = cli("generate", "--out", str(tmp_path / "file" / "sub"))
    assert res.code == 2 and "file" in one_line(res)


def test_a_name_too_long_is_one_line(cli, tmp_path):
    res = cli("generate", "--out", str(tmp_path / ("x" * 300)))
    assert res.code == 2 and "File name too long" in one_line(res)


@pytest.mark.parametrize("path", ["/dev/zero", "/dev/null", "/", "/nonexistent/robot.toml"])
def test_device_and_missing_robot_files_are_one_line(cli, path):
    res = cli("verify", "--robot", path)
    assert res.code == 2 and "--robot" in one_line(res) and path in one_line(res)


def test_a_huge_robot_file_is_refused_without_reading_it(cli, tmp_path):
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:
        fh.truncate(64 << 20)
    res = cli("verify", "--robot", str(big))
    assert res.code == 2 and "MiB" in one_line(res)


@pytest.mark.slow
def test_a_closed_stdout_ends_quietly_with_141():
    proc = subprocess.run(f"{sys.executable} -m omr_codegen derive | head -1", shell=True, capture_output=True,
                          text=True, executable="/bin/bash", timeout=600,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.stderr == ""
    status = subprocess.run(f"set -o pipefail; {sys.executable} -m omr_codegen derive | head -1", shell=True,
                            capture_output=True, executable="/bin/bash", timeout=600)
    assert status.returncode == 141 and status.stderr == b""


# ---------------------------------------------------------------- numeric extremes, bounded work

@pytest.mark.parametrize("value, needle", [("1" + "0" * 400, "digits"), ("1e308", "1e+12"),
                                           ("1e-320", "subnormal"), ("inf", "finite"), ("nan", "finite")])
def test_numeric_extremes_in_a_robot_file(cli, write, value, needle):
    from omr_codegen.spec import load_robot

    text = "".join(f"{k} = {v!r}\n" for k, v in load_robot().as_dict().items() if k != "m") + f"m = {value}\n"
    res = cli("verify", "--robot", str(write("r.toml", text)))
    line = one_line(res)
    assert res.code == 2 and "m = " in line and needle in line


@pytest.mark.parametrize("argv, needle", [
    (("gains", "--order", "100000", "--omega", "1"), "1 to 8"),
    (("gains", "--order", "9", "--omega", "1"), "1 to 8"),
    (("gains", "--order", "1" + "0" * 400, "--omega", "1"), "--order"),
    (("gains", "--order", "3", "--omega", "1e308"), "--omega"),
    (("gains", "--order", "3", "--omega", "1e-320"), "--omega"),
])
def test_unbounded_or_extreme_gains_are_refused(cli, argv, needle):
    """0.1: `gains --order 100000` ran for over ten minutes."""
    res = cli(*argv)
    assert res.code == 2 and needle in one_line(res)


@pytest.mark.parametrize("order", [1, 8])
def test_json_output_is_strict_json(cli, order):
    """0.1 printed bare Infinity for large omega; strict parsing refuses it."""
    res = cli("gains", "--order", str(order), "--omega", "1e30", "--json")
    if res.code == 0:
        json.loads(res.out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    else:
        assert res.code == 2 and "--omega" in one_line(res)
    for argv in (("verify", "--json"), ("derive", "--json")):
        out = cli(*argv).out
        json.loads(out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c} in {argv}"))


@pytest.mark.parametrize("body, needle", [
    ("duration = 1e12\n", "duration"),
    ('windows = "steady"\n', "windows"),
    ("[windows]\nsteady = [1e300, 1e301]\n", "windows"),
])
def test_scenario_work_and_windows_are_checked_up_front(cli, write, fmus, body, needle):
    """0.1: `duration = 1e12` tried to allocate the whole run."""
    text = "\n".join(line for line in (DATA / "scenarios" / "circle.toml").read_text().splitlines()
                     if not line.startswith(("duration", "[windows]", "steady")))
    text = text.replace("[reference]", "duration = 30.0\n[reference]") if "duration" not in body else text
    path = write("s.toml", body + text + "\n") if not body.startswith("[") else write("s.toml", text + "\n" + body)
    res = cli("simulate", "--scenario", str(path), "--controller", "rac", "--fmus", str(fmus), "--out",
              str(path.parent / "o"))
    line = one_line(res)
    assert res.code == 2 and needle in line


# ---------------------------------------------------------------- the certificate gates the output

@pytest.mark.parametrize("key, value, check", [("omega_o", "[1e200, 16.0, 4.0]", "finite"),
                                              ("Lambda", "[1e308, 16.0, 4.0]", "finite"),
                                              ("T_s", "0.2", "sample time")])
def test_generate_refuses_what_the_certificate_rejects(cli, write, tmp_path, key, value, check):
    """0.1: `omega_o = 1e200` baked lambda_0 = inf into the header; `T_s = 1e-9` crashed."""
    text = (DATA / "controller.toml").read_text()
    lines = [f"{key} = {value}" if line.split("=")[0].strip() == key else line for line in text.splitlines()]
    path = write("c.toml", "\n".join(lines) + "\n")
    # fmu only once: each verb certifies again, and huge gains make that slow
    for verb in ("verify", "generate", *(("fmu",) if key == "T_s" else ())):
        res = cli(verb, "--controller-config", str(path), *(() if verb == "verify" else ("--out", str(tmp_path / verb))))
        assert res.code == 1, (verb, res.out, res.err)
        assert check in (res.err + res.out).lower(), (verb, res.err, res.out)
        if verb != "verify":
            assert not (tmp_path / verb).exists(), f"{verb} wrote output for an uncertified controller"
    res = cli("generate", "--controller-config", str(path), "--out", str(tmp_path / "g"), "--allow-uncertified")
    assert res.code == 0, res.err
    header = (tmp_path / "g" / "controller" / "omr_pofc.h").read_text()
    assert "Certificate sha256: " in header and ": FAILS (" in header


# ---------------------------------------------------------------- FMU errors

def test_an_fmu_error_is_one_line_naming_the_fmu_the_time_and_its_log(fmus):
    """0.1: `FMICallException: fmi2DoStep failed with status 3`, a traceback."""
    import dataclasses

    from omr_codegen.cosim import simulate
    from omr_codegen.errors import FmuError
    from omr_codegen.fmu import load_fmus
    from omr_codegen.scenarios import load_scenario
    from omr_codegen.spec import load_controller, load_robot

    scenario = load_scenario("circle")
    bad = dataclasses.replace(scenario, plant={**scenario.plant, "tau_coulomb": -1.0})
    with pytest.raises(FmuError) as info:
        simulate(bad, "pofc", load_fmus(fmus, load_robot(), load_controller()))
    line = info.value.line()
    assert line.startswith(f"{fmu_name('omr_plant')}: fmi2ExitInitializationMode failed") and "t = 0 s" in line, line
    assert line.endswith("parameter tau_coulomb = -1: expected a finite value >= 0"), line
    assert info.value.exit_status == 3 and "\n" not in line


# ---------------------------------------------------------------- build failures: exit 3, not a ConfigError

def test_a_compiler_error_is_a_build_error_naming_it(cli, tmp_path):
    """0.1 reported a compiler failure as a ConfigError (exit 2, 'bad input')."""
    tree = tmp_path / "gen"
    assert cli("generate", "--out", str(tree)).code == 0
    source = tree / "controller" / "omr_rac.c"
    source.write_text(source.read_text() + "\nthis is not C;\n")
    res = cli("compile", "--generated", str(tree), "--out", str(tmp_path / "build"))
    line = one_line(res)
    assert res.code == 3 and "omr_rac.c" in line and "error" in line, line
    assert not (tmp_path / "build").exists()


def test_a_missing_compiler_is_a_build_error(cli, tmp_path, monkeypatch):
    monkeypatch.setenv("OMR_CC", str(tmp_path / "no-such-cc"))
    res = cli("fmu", "--out", str(tmp_path / "fmu"))
    line = one_line(res)
    assert res.code == 3 and "no-such-cc" in line and "OMR_CC" in line, line
    assert not (tmp_path / "fmu").exists()


def test_a_hostile_manifest_cannot_reach_outside_the_directory(tmp_path):
    outside = tmp_path / "victim.txt"
    outside.write_text("keep me\n")
    out = tmp_path / "out"
    publish({"a.txt": "a\n"}, out, stage="generate")
    manifest = json.loads((out / MANIFEST).read_text())
    hostile = {"sha256": [], "stage": "generate"}
    manifest["files"].update({"../victim.txt": hostile, str(outside): hostile, "b/../../victim.txt": hostile})
    (out / MANIFEST).write_text(json.dumps(manifest))
    publish({"a.txt": "a2\n"}, out, stage="generate")  # prunes what it owned and no longer produces
    assert outside.read_text() == "keep me\n"
    assert set(json.loads((out / MANIFEST).read_text())["files"]) == {"a.txt"}


def test_a_live_runs_temporaries_survive_a_nested_run(tmp_path):
    """Hostile review: a run into D/controller deleted the live temporaries of a run
    into D (different locks); only dead processes' temporaries may go."""
    sub = tmp_path / "d" / "controller"
    sub.mkdir(parents=True)
    sleeper = subprocess.Popen(["sleep", "60"])
    dead = subprocess.Popen(["true"])
    dead.wait()
    try:
        live_tmp = sub / f"{TMP_MARK}{sleeper.pid}-1"
        dead_tmp = sub / f"{TMP_MARK}{dead.pid}-1"
        live_tmp.write_text("being written")
        dead_tmp.write_text("left by a dead run")
        publish({"x.txt": "x\n"}, sub, stage="compile")
        assert live_tmp.exists() and not dead_tmp.exists()
    finally:
        sleeper.kill()
        sleeper.wait()


def test_a_disk_full_mid_file_leaves_no_temporary_and_names_the_output(cli, tmp_path, monkeypatch):
    """Hostile review: on a full tmpfs a partial temporary stayed behind, and the error
    said '?: No space left on device'."""
    import errno

    from omr_codegen import fsutil

    out = tmp_path / "out"
    assert cli("generate", "--out", str(out)).code == 0
    before = snapshot(out)
    real_write, calls = os.write, [0]

    def full(fd, data):
        calls[0] += 1
        if calls[0] == 3:
            real_write(fd, bytes(data[: len(data) // 2]))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    monkeypatch.setattr(fsutil.os, "write", full)
    res = cli("generate", "--out", str(out), "--robot", str(_robot(tmp_path, m=30.0)))
    monkeypatch.setattr(fsutil.os, "write", real_write)
    line = one_line(res)
    assert res.code == 2 and "No space left on device" in line and "?" not in line
    assert line.split(": ")[2].startswith(str(out)) and TMP_MARK not in line, line
    assert snapshot(out) == before and not [p for p in out.rglob("*") if TMP_MARK in p.name]


# ---------------------------------------------------------------- hostile review: no tracebacks

def test_an_integer_beyond_pythons_digit_limit_is_one_line(cli, write):
    res = cli("verify", "--robot", str(write("r.toml", "m = " + "1" * 4400 + "\n")))
    assert res.code == 2 and "4300 digits" in one_line(res)


def test_a_gain_whose_products_overflow_fails_the_certificate_not_the_generator(cli, write):
    """Hostile review: K_d = 1e308 raised TypeError inside the lowering."""
    text = (DATA / "controller.toml").read_text().replace("K_d = [1.0, 1.0, 1.0]", "K_d = [1e308, 1.0, 1.0]", 1)
    res = cli("verify", "--controller-config", str(write("c.toml", text)))
    assert res.code == 1 and "Traceback" not in res.err, res.err
    assert "kernels finite at the input limits" in res.out and " NO " in res.out


def test_a_closed_stdout_from_the_start_is_not_a_traceback():
    proc = subprocess.run(f"{sys.executable} -m omr_codegen robot >&-", shell=True, capture_output=True, text=True,
                          executable="/bin/bash", timeout=600)
    assert "Traceback" not in proc.stderr and proc.returncode in (0, 141), proc.stderr


def test_a_scenario_name_that_cannot_make_a_csv_name_is_refused_up_front(cli, tmp_path, fmus):
    path = tmp_path / "x.omr-tmp-y.toml"
    path.write_text((DATA / "scenarios" / "circle.toml").read_text())
    res = cli("simulate", "--scenario", str(path), "--controller", "pofc", "--fmus", str(fmus),
              "--out", str(tmp_path / "runs"))
    assert res.code == 2 and "--scenario" in one_line(res)
    assert not (tmp_path / "runs").exists()


def test_a_dangling_symlink_as_out_is_named(cli, tmp_path):
    (tmp_path / "link").symlink_to(tmp_path / "nowhere")
    res = cli("generate", "--out", str(tmp_path / "link"))
    assert res.code == 2 and "dangling" in one_line(res)


@pytest.mark.parametrize("edit, needle", [
    (lambda t: t.replace("x0 = 0.8 ", "x0 = 1e308 "), "initial.x0"),
    (lambda t: t.replace("ax = 0.8 ", "ax = 1e300 "), "reference.ax"),
    (lambda t: t.replace("steady = [15.0, 30.0]", '"whole run" = [15.0, 30.0]'), "whole run"),
    (lambda t: t.replace("steady = [15.0, 30.0]", '"a\\nb" = [15.0, 30.0]'), "windows."),
])
def test_scenario_values_and_window_names_are_checked_like_robot_files(cli, tmp_path, fmus, edit, needle):
    """Hostile review: ax = 1e300 failed inside the controller FMU (exit 3) instead of
    naming the key; a window named 'whole run' duplicated the built-in row."""
    path = tmp_path / "s.toml"
    text = (DATA / "scenarios" / "circle.toml").read_text()
    assert edit(text) != text
    path.write_text(edit(text))
    res = cli("simulate", "--scenario", str(path), "--controller", "pofc", "--fmus", str(fmus))
    assert res.code == 2 and needle in one_line(res), res.err


def test_fmus_replaced_in_their_directory_are_refused(cli, tmp_path, fmus):
    """Hostile review: `--fmus` checked only the manifest's digest, so an FMU copied in
    from another robot's build, or a damaged one, was used (or crashed FMPy)."""
    import shutil

    swapped = tmp_path / "fmus"
    shutil.copytree(fmus, swapped)
    pofc, rac = fmu_name("omr_pofc"), fmu_name("omr_rac")
    (swapped / pofc).write_bytes((swapped / rac).read_bytes())
    res = cli("simulate", "--scenario", "circle", "--controller", "pofc", "--fmus", str(swapped))
    assert res.code == 2 and pofc in one_line(res) and "SHA-256" in one_line(res)
    (swapped / pofc).write_bytes(b"PK\x03\x04 truncated")
    res = cli("simulate", "--scenario", "circle", "--controller", "pofc", "--fmus", str(swapped))
    assert res.code == 2 and pofc in one_line(res)


def test_scratch_directories_of_dead_runs_are_removed(tmp_path, monkeypatch):
    """Hostile review: `kill -9` left /tmp/omr-generate-* directories that nothing
    removed. A second review: the cleanup must never take a user's directory that
    merely looks alike (it needs the tool's marker, this host, a dead PID)."""
    import tempfile

    from omr_codegen.fsutil import SCRATCH_MARK, scratch_directory

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    dead = subprocess.Popen(["true"])
    dead.wait()
    leftover = tmp_path / f"omr-generate-{dead.pid}-abcd1234"
    (leftover / "controller").mkdir(parents=True)
    (leftover / SCRATCH_MARK).write_text(os.uname().nodename)
    (leftover / "controller" / "omr_pofc.c").write_text("partial")
    lookalikes = [tmp_path / f"omr-generate-{dead.pid}-abcd5678",  # no marker
                  tmp_path / "omr-notes-2024-05-01",  # not a verb
                  tmp_path / f"omr-fmu-{dead.pid}-results"]  # not mkdtemp's suffix
    for d in lookalikes:
        d.mkdir()
        (d / "todo.txt").write_text("precious")
    with scratch_directory("fmu") as scratch:
        assert Path(scratch).parent == tmp_path and f"-{os.getpid()}-" in Path(scratch).name
        assert not leftover.exists()
        assert all((d / "todo.txt").read_text() == "precious" for d in lookalikes)
    assert not Path(scratch).exists()


def test_a_01_tree_keeps_its_hand_edits(cli, tmp_path):
    """Second review: 0.1's manifest.json was honoured without its digests, so an edit
    in a 0.1 tree was overwritten (or pruned) without --force."""
    import hashlib as h

    tree = tmp_path / "generated"
    (tree / "controller").mkdir(parents=True)
    files = {"controller/omr_pofc.c": "/* 0.1's controller */\n", "controller/omr_pofc_kernel.c": "/* 0.1 */\n"}
    for name, text in files.items():
        (tree / name).write_text(text)
    (tree / "manifest.json").write_text(json.dumps({"generator": "omr_codegen 0.1.0", "files": {
        k: h.sha256(v.encode()).hexdigest() for k, v in files.items()}}))
    (tree / "controller" / "omr_pofc_kernel.c").write_text("/* 0.1, and my edit */\n")
    res = cli("generate", "--out", str(tree))
    assert res.code == 0, res.err  # omr_pofc.c was unchanged: replaced; the kernel file: edited, so kept
    assert "omr_pofc_step" in (tree / "controller" / "omr_pofc.c").read_text()
    assert (tree / "controller" / "omr_pofc_kernel.c").read_text() == "/* 0.1, and my edit */\n"
    (tree / "controller" / "omr_pofc.c").write_text("/* edited */\n")
    res = cli("generate", "--out", str(tree))
    assert res.code == 2 and "edited" in one_line(res)


def test_one_verb_does_not_replace_another_verbs_file(tmp_path):
    """Second review: `simulate --out REP` silently replaced report's circle_pofc.csv."""
    from omr_codegen.fsutil import OwnershipError

    publish({"circle_pofc.csv": "report's\n"}, tmp_path, stage="report")
    with pytest.raises(OwnershipError) as info:
        publish({"circle_pofc.csv": "simulate's\n"}, tmp_path, stage="simulate")
    assert "omr-codegen report" in info.value.line() and "--force" in info.value.line()
    assert (tmp_path / "circle_pofc.csv").read_text() == "report's\n"


def test_symlinks_inside_the_output_are_never_written_through(tmp_path):
    """Second review: a generated file replaced by a link was silently replaced, and a
    linked subdirectory was written into (outside --out)."""
    from omr_codegen.errors import ConfigError
    from omr_codegen.fsutil import OwnershipError

    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    publish({"a.c": "a\n", "sub/b.c": "b\n"}, out, stage="generate")
    elsewhere.mkdir()
    (elsewhere / "a.c").write_text("my copy\n")
    (out / "a.c").unlink()
    (out / "a.c").symlink_to(elsewhere / "a.c")
    with pytest.raises(OwnershipError):
        publish({"a.c": "a2\n", "sub/b.c": "b2\n"}, out, stage="generate")
    (out / "a.c").unlink()
    (out / "sub").rename(elsewhere / "sub")
    (out / "sub").symlink_to(elsewhere / "sub")
    with pytest.raises(ConfigError) as info:
        publish({"a.c": "a2\n", "sub/b.c": "b2\n"}, out, stage="generate", force=True)
    assert "symbolic link" in info.value.line()
    assert (elsewhere / "sub" / "b.c").read_text() == "b\n" and (elsewhere / "a.c").read_text() == "my copy\n"


@pytest.mark.parametrize("entry", ['{"sha256": 5, "stage": "simulate"}', "null", '{"sha256": null}', "true",
                                   '{"sha256": ["../x"], "stage": 3}'])
def test_a_damaged_manifest_entry_is_not_a_traceback(tmp_path, entry):
    from omr_codegen.fsutil import OwnershipError

    (tmp_path / "a").write_text("whatever a is now\n")
    (tmp_path / MANIFEST).write_text('{"generator": "omr-codegen 0.1.0", "files": {"a": %s}}' % entry)
    publish({"b.txt": "b\n"}, tmp_path, stage="simulate")
    assert (tmp_path / "b.txt").read_text() == "b\n"
    # an entry without a usable digest proves nothing: the file is kept and not replaced
    assert (tmp_path / "a").read_text() == "whatever a is now\n"
    with pytest.raises(OwnershipError):
        publish({"a": "mine\n"}, tmp_path, stage="simulate")


def test_a_damaged_manifest_is_named_as_such(tmp_path):
    from omr_codegen.fsutil import OwnershipError

    (tmp_path / MANIFEST).write_text('{"generator": "omr-codegen 0.1.0", "fil')
    with pytest.raises(OwnershipError) as info:
        publish({"b.txt": "b\n"}, tmp_path, stage="generate")
    assert "damaged" in info.value.line()


def test_an_interrupted_fmu_run_is_not_taken_by_fmus(tmp_path, monkeypatch, fmus):
    """Second review: after a kill -9 mid-commit the claim manifest already held the new
    build's digest, so --fmus accepted the old FMUs as the new inputs'."""
    import shutil

    from omr_codegen import fsutil
    from omr_codegen.errors import ConfigError
    from omr_codegen.fmu import load_fmus
    from omr_codegen.spec import load_controller, load_robot

    copy = tmp_path / "fmus"
    shutil.copytree(fmus, copy)
    real, calls = os.replace, [0]

    def dying(src, dst):
        calls[0] += 1
        if calls[0] == 3:  # after the claim and one FMU
            raise Died
        return real(src, dst)

    class Died(BaseException):
        pass

    files = {p.name: p.read_bytes() + b"" for p in copy.glob("*.fmu")}
    files[fmu_name("omr_pofc")] = files[fmu_name("omr_pofc")] + b"\0"  # another build's bytes
    monkeypatch.setattr(fsutil.os, "replace", dying)
    with pytest.raises(Died):
        publish(files, copy, stage="fmu", about={"build_sha256": "another build"})
    monkeypatch.setattr(fsutil.os, "replace", real)
    with pytest.raises(ConfigError):
        load_fmus(copy, load_robot(), load_controller())
