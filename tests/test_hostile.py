"""What a hostile new user found (issue 20): each exact case, reproduced.

Each test is the case as the issue gives it; the promise it checks is the README's
own: one line naming the field, the right exit status, bounded work, nothing lost.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import sympy as sp

#: The built-in data files (the paper's robot and gains).
DATA = Path(__file__).resolve().parents[1] / "src" / "omr_codegen" / "data"

#: The body and drive train of the paper's robot, for files that add wheel tables.
SHARED = """schema = 2
m = 35.0
I_v = 1.35
r = 0.06
I_0 = 3.15e-5
k_t = 0.0292
k_b = 0.02911370910
n = 186.0
b_0 = 1.5e-4
R_a = 0.61
"""


def wheel_robot(**override: str) -> str:
    """A three-wheel robot in wheel tables (the paper's layout); ``override`` replaces
    one key of the first wheel by the text given (``heading_deg="1e1000"``); ``x`` or
    ``y`` switch that wheel to Cartesian form."""
    wheels = [{"angle_deg": str(a), "distance": "0.192", "heading_deg": str(a + 90)} for a in (30, 150, 270)]
    if {"x", "y"} & override.keys():
        wheels[0] = {"x": "0.166276877526612", "y": "0.096", "heading_deg": "120"}
    wheels[0].update(override)
    return SHARED + "".join("\n[[wheel]]\n" + "".join(f"{k} = {v}\n" for k, v in w.items()) for w in wheels)


def one_error_line(res, status: int = 2) -> str:
    """The single error line of a refused run (exit ``status``, no traceback)."""
    assert res.code == status, (res.code, res.out, res.err)
    lines = res.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("omr-codegen: error: "), res.err
    assert "Traceback" not in res.err
    return lines[0]


# --------------------------------------------------------------------------- #
# 2, 4, 18: numbers in a wheel table
# --------------------------------------------------------------------------- #

#: Every verb that reads a robot file, with the other arguments it needs; each
#: refuses the robot before any work (derivation, build, co-simulation).
ROBOT_VERBS = [("robot",), ("derive",), ("verify",), ("generate",), ("fmu",),
               ("simulate", "--scenario", "circle", "--controller", "pofc"), ("report",), ("all",)]


@pytest.mark.parametrize("key, text, shown", [("heading_deg", "1e1000", "1E+1000"), ("angle_deg", "1e400", "1E+400"),
                                              ("x", "1e309", "1E+309")])
@pytest.mark.parametrize("verb", ROBOT_VERBS, ids=lambda v: v[0])
def test_an_out_of_range_wheel_number_is_one_line_through_every_verb(cli, tmp_path, verb, key, text, shown):
    """Item 2: ``heading_deg = 1e1000`` (and ``angle_deg = 1e400``, ``x = 1e309``) was a
    traceback with exit 1: the error path itself called ``float()`` on the exact value."""
    robot = tmp_path / "robot.toml"
    robot.write_text(wheel_robot(**{key: text}))
    out = ["--out", str(tmp_path / "out")] if verb[0] in ("generate", "fmu", "report", "all") else []
    line = one_error_line(cli(*verb, "--robot", str(robot), *out))
    assert f"wheel[1].{key} = {shown}: expected a finite number from -1e+06 to 1e+06" in line
    assert not (tmp_path / "out").exists()


def test_a_200_byte_robot_file_with_a_billion_digit_exponent_finishes(tmp_path):
    """Item 4: ``heading_deg = 1e-999999999`` made ``exact_number`` build a Fraction over
    10^999999999 and never finish. The exponent is bounded before the exact value is
    built: the file is refused in one line (run in a process of its own, so the old
    code's hang is a timeout here, not a hung test run)."""
    robot = tmp_path / "robot.toml"
    robot.write_text(wheel_robot(heading_deg="1e-999999999"))
    try:
        proc = subprocess.run([sys.executable, "-m", "omr_codegen", "verify", "--robot", str(robot)],
                              capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail("verify did not finish on heading_deg = 1e-999999999")
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"omr-codegen: error: {robot}: wheel[1].heading_deg = 1E-999999999: expected a finite number from -1e+06 "
        "to 1e+06, written with at most 40 decimal places"]


@pytest.mark.parametrize("key, text, shown", [("heading_deg", "1e999999999", "1E+999999999"),
                                              ("distance", "1e-999999999", "1E-999999999"),
                                              ("angle_deg", "-1e-999999999", "-1E-999999999"),
                                              ("roller_deg", "1e-999999999", "1E-999999999")])
def test_any_geometry_key_bounds_its_exponent_before_building_the_exact_value(tmp_path, key, text, shown,
                                                                              monkeypatch):
    """Item 4, any geometry key: the number is refused, shown as written, without ever
    building an exact value of more than a few dozen digits (checked by refusing to)."""
    from decimal import Decimal
    from fractions import Fraction

    from omr_codegen import spec
    from omr_codegen.errors import ConfigError

    def bounded(value=0, *args):
        if isinstance(value, Decimal) and value.is_finite() and not value.is_zero():
            assert abs(value.as_tuple().exponent) <= 100, f"an exact value of {value} was about to be built"
        return Fraction(value, *args)

    monkeypatch.setattr(spec, "Fraction", bounded)
    robot = tmp_path / "robot.toml"
    robot.write_text(wheel_robot(**{key: text}))
    with pytest.raises(ConfigError) as info:
        spec.load_robot(robot)
    assert (info.value.field, repr(info.value.value)) == (f"wheel[1].{key}", shown)


def test_a_subnormal_distance_is_shown_as_written_not_as_zero(cli, tmp_path):
    """Item 18: ``distance = 1e-400`` was reported as ``0.0``."""
    robot = tmp_path / "robot.toml"
    robot.write_text(wheel_robot(distance="1e-400"))
    line = one_error_line(cli("verify", "--robot", str(robot)))
    assert line.endswith("wheel[1].distance = 1E-400: expected a distance > 0 of at least 1e-12 m"), line


# --------------------------------------------------------------------------- #
# 17, 18: what an error line and a certificate say
# --------------------------------------------------------------------------- #


def test_an_unknown_key_holding_a_newline_an_escape_and_a_nul_is_quoted(cli, tmp_path):
    """Item 17: such a key was echoed raw, breaking the one-line error (and an ESC
    sequence restyling the terminal). It is quoted as TOML writes it."""
    from omr_codegen.spec import robot_text

    robot = tmp_path / "robot.toml"
    robot.write_text('"foo\\u001b[31mred\\nx\\u0000" = 1\n' + robot_text())
    line = one_error_line(cli("verify", "--robot", str(robot)))
    assert line == (f'omr-codegen: error: {robot}: "foo\\u001b[31mred\\nx\\u0000" = 1: expected one of the known '
                    "keys (I_0, I_v, L_0, R_a, b_0, k_b, k_t, m, n, r, schema, wheel)")
    assert not any(ord(c) < 32 for c in line)


def test_a_hostile_key_in_a_nested_table_is_quoted_too(cli, tmp_path):
    """Item 17, in a wheel table and in a controller file's [pofc] table."""
    robot = tmp_path / "robot.toml"
    robot.write_text(wheel_robot(**{'"head\\ring"': "1"}))
    assert 'wheel[1]."head\\ring" = 1: expected one of the known keys' in one_error_line(
        cli("verify", "--robot", str(robot)))
    from omr_codegen.spec import read_toml

    _, text, _ = read_toml(None, "controller.toml")
    controller = tmp_path / "controller.toml"
    controller.write_text(text.replace("[pofc]\n", '[pofc]\n"\\u001b[2J" = 0\n'))
    assert 'pofc."\\u001b[2J" = 0: expected one of the known keys' in one_error_line(
        cli("verify", "--controller-config", str(controller)))


def test_a_byte_order_mark_is_not_content(cli, tmp_path):
    """Item 18: a UTF-8 BOM in a robot file was "Invalid statement" at line 1, column 1
    (Windows editors write one). It is dropped, as every UTF-8 reader does."""
    from omr_codegen.spec import robot_text

    robot = tmp_path / "robot.toml"
    robot.write_bytes(b"\xef\xbb\xbf" + robot_text().encode())
    res = cli("robot", "--robot", str(robot))
    assert res.code == 0, res.err
    assert res.out == robot_text()


def test_an_empty_robot_name_is_reported_as_empty_not_as_the_working_directory(cli):
    """Item 18: ``--robot ""`` was reported as ``'.'``."""
    assert one_error_line(cli("verify", "--robot", "")) == (
        "omr-codegen: error: --robot = '': expected a file name (leave --robot out for the built-in one)")
    assert "--scenario = ''" in one_error_line(cli("simulate", "--scenario", "", "--controller", "pofc"))


def test_an_L_0_in_the_documented_range_is_not_called_singular(cli, tmp_path):
    """Item 18: ``L_0 = 1e12`` (ROBOT_RANGE's top) was refused as "B(0) B(0)^T singular":
    the rank test compared det(B B^T) with |B B^T|^3, which the theta row's scale of
    L_0 alone makes fail. The rank of B does not depend on its rows' scales."""
    from omr_codegen.lower import allocation
    from omr_codegen.model import derive
    from omr_codegen.spec import RobotSpec, load_robot

    robot = RobotSpec(**{**load_robot().parameters(), "L_0": 1e12})
    alloc = allocation(derive(robot), robot)
    residual = (alloc.B0 * alloc.P0).evalf(40) - sp.eye(3)
    assert max(abs(v) for v in residual) < 1e-30  # P0 is B0's right inverse


def test_a_layout_that_is_singular_is_still_refused_by_the_allocation():
    """The scale-free rank test still refuses B of rank 2 (every wheel's rolling
    direction through the centre: the theta row vanishes)."""
    from omr_codegen.errors import ModelError
    from omr_codegen.lower import allocation
    from omr_codegen.model import derive
    from omr_codegen.spec import RobotSpec, WheelSpec, load_robot
    from fractions import Fraction as F

    wheels = tuple(WheelSpec(heading_deg=F(a), angle_deg=F(a), distance=F(1, 5)) for a in (0, 120, 240))
    robot = RobotSpec(**load_robot().parameters() | {"L_0": None}, wheels=wheels)
    with pytest.raises(ModelError, match="singular"):
        allocation(derive(robot), robot)


#: Item 18's robot: D's entries (n/r (b_0 R_a/k_t + k_b)) are 5e40, beyond a float.
SINGLE_OVERFLOW = {"n": 1e12, "r": 1e-12, "R_a": 1e3, "b_0": 1e12}


def test_verify_in_single_precision_never_drops_a_check(cli, tmp_path):
    """Item 18: ``verify --precision single`` on a robot whose constants overflow single
    precision printed "14 of 15 checks hold" where double prints 23: the checks after
    the constants were left out. Every check is there; the ones the overflow leaves
    undecided fail, saying so."""
    from omr_codegen.spec import robot_text

    text = robot_text()
    for key, value in SINGLE_OVERFLOW.items():
        text = "\n".join(f"{key} = {value!r}" if line.startswith(f"{key} ") else line for line in text.splitlines())
    robot = tmp_path / "robot.toml"
    robot.write_text(text + "\n")
    gains = str(DATA / "controller.toml")  # the paper's gains, whose RAC constants C+D overflow
    double = cli("verify", "--robot", str(robot), "--controller-config", gains, "--json")
    single = cli("verify", "--robot", str(robot), "--controller-config", gains, "--json", "--precision", "single")
    assert single.code == 1, single.err
    d, s = double.json()["checks"], single.json()["checks"]
    # in double every check holds but the gate: the paper's b_hat = 1 is 1e23 off this M
    assert {c["name"] for c in d if not c["holds"]} == {"closed loop stable for g in [0.6, 1.6]"}
    assert [c["name"] for c in s] == [c["name"] for c in d]
    failing = {c["name"]: c["detail"] for c in s if not c["holds"]}
    assert failing.pop("constants finite").startswith("not finite (or subnormal) in single precision: C+D")
    assert set(failing) == {"discrete observer stable (x)", "discrete observer stable (y)",
                            "discrete observer stable (theta)", "kernels finite at the input limits",
                            "closed loop stable for g in [0.6, 1.6]", "closed-loop model is the emitted POFC"}
    assert all(detail.startswith("undecided: not evaluated") or detail.startswith("not analysed: ")
               for detail in failing.values())


def test_gains_that_overflow_single_precision_leave_no_check_out():
    """The same for the other early exit: an observer gain beyond a float."""
    from omr_codegen.health import numerical_health
    from omr_codegen.lower import lower
    from omr_codegen.model import derive
    from omr_codegen.spec import load_controller, load_robot

    robot, big = load_robot(), load_controller().with_pofc(omega_o=(1e10, 16.0, 4.0))
    model = derive()
    double, single = (numerical_health(lower(model, robot, big, p)) for p in ("double", "single"))
    assert [c.name for c in single.checks] == [c.name for c in double.checks]
    undecided = {c.name for c in single.checks if c.detail.startswith("undecided")}
    assert undecided == {"discrete observer stable (x)", "discrete observer stable (y)",
                         "discrete observer stable (theta)", "kernels finite at the input limits"}
    assert not any(c.holds for c in single.checks if c.name in undecided)


@pytest.mark.parametrize("option, text", [("--order", "٣"), ("--order", "0_3"), ("--order", "𝟑"),
                                          ("--omega", "1_0"), ("--omega", "١٠"), ("--omega", "１０")])
def test_gains_options_are_ascii_decimal_numbers(cli, option, text):
    """Item 18: ``gains --order ٣`` and ``--omega 1_0`` were accepted (Python's int()
    and float() take other scripts' digits and underscores)."""
    args = {"--order": "2", "--omega": "10", option: text}
    line = one_error_line(cli("gains", "--order", args["--order"], "--omega", args["--omega"]))
    assert line.startswith(f"omr-codegen: error: {option} = {text!r}: expected "), line


def test_gains_options_still_take_every_plain_decimal(cli):
    for order, omega in (("2", "10"), ("+3", "2.5"), ("1", "1e3"), ("2", ".5"), ("2", "4.")):
        assert cli("gains", "--order", order, "--omega", omega).code == 0, (order, omega)


def test_a_byte_order_mark_in_a_reference_csv_is_not_content(tmp_path):
    """Item 18: a reference CSV with a BOM was refused as lacking "the header
    t,x,y,theta" while its header read t,x,y,theta. The BOM is dropped; a header that
    differs invisibly is shown as found."""
    from omr_codegen.errors import ConfigError
    from omr_codegen.scenarios import load_scenario

    (tmp_path / "ref.csv").write_bytes(b"\xef\xbb\xbft,x,y,theta\n0,0,0,0\n10,1,0,0\n")
    scenario = tmp_path / "s.toml"
    scenario.write_text('duration = 10.0\n[reference]\ncsv = "ref.csv"\n[initial]\nx0 = 0.0\ny0 = 0.0\ntheta0 = 0.0\n'
                        "[plant]\ntau_coulomb = 0.0\nomega_coulomb = 1.0\nc_roll = 0.0\nv_roll = 0.001\n"
                        "u_deadband = 0.0\n")
    assert load_scenario(scenario).reference.times == (0.0, 10.0)
    (tmp_path / "ref.csv").write_text("t,x,y,theta\u200b\n0,0,0,0\n10,1,0,0\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(scenario)
    assert info.value.expected.endswith("(it is 't,x,y,theta\\u200b')"), info.value.expected


# --------------------------------------------------------------------------- #
# 8, 9: what publishing reads and walks
# --------------------------------------------------------------------------- #

GENERATED = Path(__file__).resolve().parents[1] / "generated"


def compile_into(out: Path, timeout: float = 180) -> subprocess.CompletedProcess:
    """``omr-codegen compile`` of the checked-in tree into ``out``, in a process of its
    own: a writing verb whose work (make) is seconds, so the publication it ends with
    is what a test exercises. A hang is a timeout failure, not a hung test run."""
    try:
        return subprocess.run([sys.executable, "-m", "omr_codegen", "compile", "--generated", str(GENERATED),
                               "--out", str(out)], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"compile --out {out} did not finish in {timeout:g} s (blocked on a FIFO?)")


@pytest.mark.parametrize("name", [".omr-manifest.json", "manifest.json"])
def test_a_fifo_for_a_manifest_does_not_hang_a_writing_verb(tmp_path, name):
    """Item 8: a FIFO named ``.omr-manifest.json`` (the manifest) or ``manifest.json``
    (0.1's, still honoured) in the output directory hung every writing verb: its
    read blocked, waiting for a writer. Now refused in one line, or (for the old name,
    which is only a claim to honour when it is one) passed by."""
    import os

    out = tmp_path / "out"
    out.mkdir()
    os.mkfifo(out / name)
    proc = compile_into(out)
    if name == ".omr-manifest.json":
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.strip().splitlines() == [
            f"omr-codegen: error: --out = '{out / name}': expected the tool's manifest file; it is a directory, a "
            "link, or a FIFO, device or socket"]
    else:
        assert proc.returncode == 0, proc.stderr
        assert (out / "example").is_file()
    assert os.path.exists(out / name) and not (out / name).is_file()  # the user's FIFO is left alone


def test_a_fifo_replacing_a_file_the_tool_wrote_does_not_hang_the_next_run(tmp_path):
    """Item 8: a FIFO in place of a file the tool wrote hung its SHA-256. It is refused
    as a replaced file (the user's now), naming it and --force."""
    import os

    out = tmp_path / "out"
    assert compile_into(out).returncode == 0
    (out / "example.o").unlink()
    os.mkfifo(out / "example.o")
    proc = compile_into(out)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"omr-codegen: error: {out / 'example.o'}: this file was replaced by a FIFO, device or socket; refusing to "
        "overwrite it (pass --force to overwrite it anyway)"]


def test_an_unreadable_link_in_the_output_directory_does_not_abort_a_publish(cli, tmp_path, monkeypatch):
    """Item 9: a symbolic link to an unreadable target, such as ``/proc/1/cwd``, in
    ``--out`` aborted the run with an unrelated "Permission denied": publishing
    walked six levels below --out and stat-ed every entry. (Where /proc/1/cwd is
    readable, a link into a directory this test makes unreadable stands for it.)"""
    import os

    out = tmp_path / "out"
    out.mkdir()
    (out / "cwd").symlink_to("/proc/1/cwd")
    try:
        os.stat(out / "cwd")
        readable = True
    except PermissionError:
        readable = False
    if readable:  # stat of the link itself fails the same way through a monkeypatched stat
        real = os.stat

        def stat(path, *args, **kwargs):
            if str(path) == str(out / "cwd") and kwargs.get("follow_symlinks", True):
                raise PermissionError(13, "Permission denied", str(path))
            return real(path, *args, **kwargs)

        monkeypatch.setattr(os, "stat", stat)
    from omr_codegen.fsutil import publish

    published = publish({"a.txt": "a\n", "sub/b.txt": "b\n"}, out, stage="compile")
    assert published.files == ("a.txt", "sub/b.txt") and (out / "sub" / "b.txt").read_text() == "b\n"
    assert (out / "cwd").is_symlink()


def test_a_publish_lists_only_the_directories_the_outputs_and_the_manifest_name(tmp_path, monkeypatch):
    """Item 9: "walk only what the manifest and the outputs name". A big tree beside
    the outputs (a user's --out of /usr, a hung mount) is never listed: the test
    records every directory listed while publishing."""
    import os

    from omr_codegen import fsutil

    out = tmp_path / "out"
    for i in range(3):
        (out / "user" / f"d{i}" / "deeper" / "still").mkdir(parents=True)
    fsutil.publish({"gen/a.c": "a\n", "b.txt": "b\n"}, out, stage="generate")
    fsutil.publish({"fmu/x.fmu": b"x"}, out, stage="fmu")
    listed: list[Path] = []
    real_iterdir, real_scandir, real_listdir = Path.iterdir, os.scandir, os.listdir
    monkeypatch.setattr(Path, "iterdir", lambda self: listed.append(self) or real_iterdir(self))
    monkeypatch.setattr(os, "scandir", lambda path=".": listed.append(Path(path)) or real_scandir(path))
    monkeypatch.setattr(os, "listdir", lambda path=".": listed.append(Path(path)) or real_listdir(path))
    fsutil.publish({"gen/a.c": "a2\n", "gen/new/c.h": "c\n", "b.txt": "b\n"}, out, stage="generate")
    assert {p for p in listed if tmp_path in p.parents or p == tmp_path} <= {
        out, out / "gen", out / "gen" / "new", out / "fmu"}, sorted(map(str, listed))
    assert not [p for p in listed if "user" in p.parts]


def test_a_run_killed_while_writing_temporaries_leaves_them_where_any_verb_removes_them(tmp_path):
    """Item 9's price, paid: with no walk of the tree, a run killed (kill -9) while
    writing its temporaries must leave them where the next run of *any* verb looks.
    They are all written in the output directory itself, never beside a nested target:
    a real process dies by os._exit after its second temporary of nested files, then
    another verb publishes one file at the top, and no temporary is left anywhere."""
    from omr_codegen.fsutil import TMP_MARK, publish

    out = tmp_path / "out"
    script = ("import os, sys\n"
              "from omr_codegen import fsutil\n"
              "real, calls = fsutil._write_atomic, [0]\n"
              "def dying(*args, **kwargs):\n"
              "    calls[0] += 1\n"
              "    if calls[0] == 3:\n"
              "        os._exit(9)\n"
              "    return real(*args, **kwargs)\n"
              "fsutil._write_atomic = dying\n"
              "fsutil.publish({'controller/deep/a.c': 'a', 'controller/deep/b.c': 'b', 'controller/c.c': 'c'},\n"
              "               sys.argv[1], stage='generate')\n")
    proc = subprocess.run([sys.executable, "-c", script, str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 9, proc.stderr
    assert len([p for p in out.rglob("*") if TMP_MARK in p.name]) == 2  # the dead run's
    publish({"x.fmu": b"x"}, out, stage="fmu")
    assert not [p for p in out.rglob("*") if TMP_MARK in p.name]


# --------------------------------------------------------------------------- #
# 10, 11: the README's build instruction and the example program
# --------------------------------------------------------------------------- #

ROOT = Path(__file__).resolve().parents[1]


def readme_build_commands() -> list[str]:
    """The README's two commands after "Build:": the make and the example run."""
    import re

    text = (ROOT / "README.md").read_text()
    para = text[text.index("Build: `make -C generated/controller"):]
    para = para[:para.index("\n\n")]
    commands = re.findall(r"`([^`]+)`", " ".join(para.split()))
    make = next(c for c in commands if c.startswith("make -C generated/controller"))
    run = next(c for c in commands if c.startswith("build/controller/example "))
    return [make, run]


def snapshot(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.mark.skipif(not (Path("/usr/bin/make").exists() or Path("/bin/make").exists()), reason="make not installed")
def test_the_readme_build_instruction_works_on_a_fresh_clone(tmp_path):
    """Item 10: ``make -C generated/controller O=build/controller`` built inside the
    checked-in tree (O is relative after -C), so ``build/controller/example ...`` then
    found nothing. The README's commands, run as written in a copy of the checked-in
    tree, build into ``build/controller`` and leave ``generated/`` as it was."""
    import shutil

    clone = tmp_path / "clone"
    shutil.copytree(ROOT / "generated", clone / "generated")
    before = snapshot(clone / "generated")
    make, run = readme_build_commands()
    built = subprocess.run(["bash", "-c", make], cwd=clone, capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr
    assert snapshot(clone / "generated") == before, "the build wrote into the checked-in tree"
    ran = subprocess.run(["bash", "-c", run], cwd=clone, capture_output=True, text=True, timeout=120)
    assert ran.returncode == 0, ran.stderr
    assert ran.stdout.splitlines()[0] == "t,u1,u2,u3,w_x,w_y,w_theta,status"
    assert len(ran.stdout.splitlines()) == 1002  # the header, 1001 samples


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full on this machine")
def test_the_example_fails_when_its_output_cannot_be_written(tmp_path):
    """Item 11: ``example ... > /dev/full`` exited 0 while every write failed with
    ENOSPC. It stops, says so on stderr and exits 3 (the README's status)."""
    built = subprocess.run(["make", "-s", "-C", str(GENERATED / "controller"), f"O={tmp_path}"],
                           capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr
    with open("/dev/full", "w") as full:
        ran = subprocess.run([str(tmp_path / "example"), str(GENERATED / "controller" / "example_input.csv")],
                             stdout=full, stderr=subprocess.PIPE, text=True, timeout=120)
    assert ran.returncode == 3, ran.stderr
    assert ran.stderr.splitlines() == [f"{tmp_path / 'example'}: writing the output: No space left on device"]
    ok = subprocess.run([str(tmp_path / "example"), str(GENERATED / "controller" / "example_input.csv")],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and ok.stderr == "", ok.stderr


# --------------------------------------------------------------------------- #
# 13, 14: report and all
# --------------------------------------------------------------------------- #


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if the derivation starts or an FMU is built."""
    import omr_codegen.fmu
    import omr_codegen.model

    def refuse(*args, **kwargs):
        raise AssertionError("work started before the outputs were checked")

    for module, name in ((omr_codegen.model, "derive"), (omr_codegen.fmu, "compile_fmus"),
                         (omr_codegen.fmu, "build_fmus")):
        monkeypatch.setattr(module, name, refuse)


def test_report_refuses_a_users_report_md_before_any_work(cli, tmp_path, no_work):
    """Item 13: ``report`` refused a user's ``report/report.md`` only after all the work
    (31 s for the paper robot, about 10 minutes for a five-wheel one)."""
    out = tmp_path / "report"
    out.mkdir()
    (out / "report.md").write_text("my notes\n")
    line = one_error_line(cli("report", "--out", str(out)))
    assert line == (f"omr-codegen: error: {out / 'report.md'}: this file was not written by omr-codegen; refusing "
                    "to overwrite it (pass --force to overwrite it anyway)")
    assert (out / "report.md").read_text() == "my notes\n"


def _paper_fmu(role: str) -> str:
    """The file name of the paper robot's (and gains') FMU of ``role``."""
    from omr_codegen.fmu import fmu_specs
    from omr_codegen.spec import load_controller, load_robot

    return next(f"{s.identifier}.fmu" for s in fmu_specs(load_robot(), load_controller()) if s.role == role)


@pytest.mark.parametrize("where", ["report/report.md", "report/circle_pofc.csv", f"build/fmu/{_paper_fmu('omr_rac')}",
                                   "build/controller/example"])
def test_all_refuses_a_users_file_among_its_outputs_before_any_stage(cli, tmp_path, no_work, where):
    """Item 13: ``all`` too, for every output whose name is known before rendering."""
    (tmp_path / where).parent.mkdir(parents=True)
    (tmp_path / where).write_text("mine\n")
    line = one_error_line(cli("all", "--out", str(tmp_path)))
    assert line.startswith(f"omr-codegen: error: {tmp_path / where}: this file was not written by omr-codegen")
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file()) == [where]


def test_the_outputs_checked_up_front_are_the_ones_compile_publishes(tmp_path):
    """The names ``all`` checks for ``compile`` are what it builds."""
    from omr_codegen.cli import COMPILE_OUTPUTS

    proc = compile_into(tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith(": " + ", ".join(COMPILE_OUTPUTS)), proc.stdout


@pytest.mark.own_cache  # watches the stage run: a cache hit would skip it
def test_report_proves_the_models_passivity_once_for_both_controllers(cli, tmp_path, monkeypatch):
    """Item 14: ``report`` re-proved the model's passivity for its K_d = 0 run (27 s
    again for a five-wheel robot); the proof does not depend on the gains. It is made
    once; the gain-dependent checks are still made for each controller. (The FMU
    builds and the co-simulations are stubbed: this test is about the certificates.)"""
    from types import SimpleNamespace

    import omr_codegen.certificate
    import omr_codegen.fmu
    import omr_codegen.passivity
    import omr_codegen.report

    proofs, certificates = [], []
    real_certify, real_pipeline = omr_codegen.passivity.certify, omr_codegen.certificate.certify_pipeline

    def certify(*args, **kwargs):
        proofs.append(args)
        return real_certify(*args, **kwargs)

    def certify_pipeline(lowered, *args, **kwargs):
        cert = real_pipeline(lowered, *args, **kwargs)
        certificates.append((lowered.controller.pofc.K_d, cert))
        return cert

    monkeypatch.setattr(omr_codegen.passivity, "certify", certify)  # certify_pipeline looks it up there
    monkeypatch.setattr(omr_codegen.certificate, "certify_pipeline", certify_pipeline)
    fake = {name: tmp_path / f"{name}.fmu" for name in ("omr_plant", "omr_pofc", "omr_rac")}
    monkeypatch.setattr(omr_codegen.fmu, "compile_fmus", lambda *args, **kwargs: dict(fake))
    monkeypatch.setattr(omr_codegen.report, "make_report", lambda *args, **kwargs: SimpleNamespace(
        root=tmp_path / "report", files=["report.md"]))
    res = cli("report", "--out", str(tmp_path / "report"))
    assert res.code == 0, res.err
    assert len(proofs) == 1, f"the passivity proof was made {len(proofs)} times"
    # the report's controller, its K_d = 0 experiment, its bandwidth-matched RAC
    assert [kd for kd, _ in certificates] == [(1.0, 1.0, 1.0), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)]
    full, kd0, _ = (cert for _, cert in certificates)
    # K_d = 0 leaves each channel's loop on the unit circle: only the gate fails, which the report says
    assert [c.name for c in kd0.checks] == [c.name for c in full.checks] and full.holds
    assert [c.name for c in kd0.failures] == ["closed loop stable for g in [0.6, 1.6]"]
    passivity = real_certify(*proofs[0])
    assert kd0.checks[:len(passivity.checks)] == passivity.checks  # the proof itself, in both


# --------------------------------------------------------------------------- #
# 6: spline references
# --------------------------------------------------------------------------- #

SPLINE_SCENARIO = """duration = 10.0
[reference]
{reference}
[initial]
x0 = 0.0
y0 = 0.0
theta0 = 0.0
[plant]
tau_coulomb = 0.0
omega_coulomb = 1.0
c_roll = 0.0
v_roll = 0.001
u_deadband = 0.0
"""


def spline_scenario(tmp_path: Path, rows: str) -> Path:
    (tmp_path / "ref.csv").write_text("t,x,y,theta\n" + rows)
    path = tmp_path / "s.toml"
    path.write_text(SPLINE_SCENARIO.format(reference='csv = "ref.csv"'))
    return path


@pytest.mark.parametrize("controller", ["pofc", "rac"])
def test_a_spline_that_swings_beyond_the_input_limits_is_bad_input(cli, tmp_path, controller, no_work):
    """Item 6: rows 0,0,0,0 / 0.001,1,0,0 / 10,0,0,0 make CubicSpline reach x_d = 2222 m
    at 3e6 m/s^2: POFC exited 0 with MAE_xy 2221 m, RAC 3 with "refused its inputs".
    It is bad input (exit 2, before any build), naming the CSV, what reaches what and why."""
    scenario = spline_scenario(tmp_path, "0,0,0,0\n0.001,1,0,0\n10,0,0,0\n")
    line = one_error_line(cli("simulate", "--scenario", str(scenario), "--controller", controller))
    assert line == (f"omr-codegen: error: {scenario}: reference.csv = '{tmp_path / 'ref.csv'}': expected poses "
                    "whose spline stays within the controllers' input limit of 1e+06: its x_d acceleration reaches "
                    "3e+06 m/s^2 (the poses' times are 0.001 s apart at the closest and 10 s at the farthest: add "
                    "poses between distant ones or space them evenly)")


def test_poses_too_close_for_double_precision_are_bad_input_without_scipy_warnings(cli, tmp_path, no_work):
    """Item 6: rows at 0, 1e-300 and 10 printed SciPy RuntimeWarnings and exited 3
    ("input x_d = -nan"); bad input is exit 2 naming the CSV."""
    import warnings

    scenario = spline_scenario(tmp_path, "0,0,0,0\n1e-300,1,0,0\n10,0,0,0\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        line = one_error_line(cli("simulate", "--scenario", str(scenario), "--controller", "pofc"))
    assert f"reference.csv = '{tmp_path / 'ref.csv'}': expected poses a cubic spline can pass through in double " \
           "precision: its x_d value is not finite (the poses' times are 1e-300 s apart" in line


def test_an_overshoot_within_the_limits_is_warned_about(tmp_path):
    """Item 6: an overshoot the controllers accept (x_d reaches 4.76 m through poses
    from 0 to 1 m) is a warning naming the coordinate and its reach; the spline's
    extremes are exact (a cubic's are at its ends or its derivative's roots), equal
    to those of a fine sampling."""
    import numpy as np

    from omr_codegen.scenarios import load_scenario

    scenario = load_scenario(spline_scenario(tmp_path, "0,0,0,0\n0.5,1,0,0\n10,0,0,0\n"))
    assert len(scenario.warnings) == 1 and "the spline's x_d swings 3.756 m beyond its poses' range (0 to 1 m): " \
        "it reaches -3.109e-15 to 4.756 m" in scenario.warnings[0], scenario.warnings
    low, high, rate, acceleration = scenario.reference.extremes()
    t = np.linspace(0.0, 10.0, 400001)
    q, dq, ddq = scenario.reference(t)
    assert np.allclose(high, q.max(axis=1), atol=1e-6) and np.allclose(low, q.min(axis=1), atol=1e-6)
    assert np.allclose(rate, np.abs(dq).max(axis=1), atol=1e-6)
    assert np.allclose(acceleration, np.abs(ddq).max(axis=1), atol=1e-6)


def test_well_spaced_poses_are_not_warned_about(tmp_path):
    """The guard beside it: test_sensing's six poses and a circle through eight, with
    either end condition, swing by a few per cent only."""
    import math

    from omr_codegen.scenarios import SplineReference, check_spline

    poses = [(0.0, 0.5, 0.0, 0.0), (1.5, 0.3, 0.4, 0.5), (3.0, -0.1, 0.5, 1.2), (4.0, -0.3, 0.1, 2.9),
             (5.5, 0.0, -0.3, -2.9), (7.0, 0.4, -0.2, -2.0)]
    circle = [(t, math.cos(t * math.pi / 4), math.sin(t * math.pi / 4), 0.0) for t in range(9)]
    for rows in (poses, circle):
        for ends in ("clamped", "natural"):
            spline = SplineReference(tuple(r[0] for r in rows), tuple(r[1:] for r in rows), ends)
            assert check_spline(spline, "reference.waypoints", "", "s.toml") == []


# --------------------------------------------------------------------------- #
# 12: simulate --out
# --------------------------------------------------------------------------- #


@pytest.fixture(scope="module")
def paper_fmus(tmp_path_factory):
    """The paper robot's FMUs, built once by `omr-codegen fmu`, for ``--fmus``."""
    out = tmp_path_factory.mktemp("fmus") / "fmu"
    proc = subprocess.run([sys.executable, "-m", "omr_codegen", "fmu", "--out", str(out)],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    return out


def short_circle(path: Path, ax: float = 0.8) -> Path:
    """The shipped circle, 2 s long (no windows), of x amplitude ``ax``, at ``path``."""
    from omr_codegen.spec import read_toml

    _, text, _ = read_toml(None, "scenarios/circle.toml")
    text = text.replace("duration = 30.0", "duration = 2.0").replace("ax = 0.8 ", f"ax = {ax!r} ")
    text = text[:text.index("[windows]")]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_simulate_never_silently_replaces_a_csv_of_other_inputs(cli, tmp_path, paper_fmus, monkeypatch):
    """Item 12: ``simulate --out R`` silently replaced an earlier ``circle_pofc.csv``
    written from another scenario file of the same name, or another robot, and the CSV
    recorded neither. The manifest records each CSV's inputs; a run of other inputs
    into that name is refused before it co-simulates (--force replaces), the same
    inputs rewrite it."""
    import json

    import omr_codegen.cosim
    from omr_codegen.fsutil import MANIFEST

    runs = tmp_path / "R"
    a, b = short_circle(tmp_path / "a" / "circle.toml"), short_circle(tmp_path / "b" / "circle.toml", ax=0.7)
    sim = ["simulate", "--controller", "pofc", "--fmus", str(paper_fmus), "--out", str(runs)]
    assert cli(*sim, "--scenario", str(a)).code == 0
    first = (runs / "circle_pofc.csv").read_bytes()
    record = json.loads((runs / MANIFEST).read_text())["stages"]["simulate"]["runs"]["circle_pofc.csv"]
    assert record["scenario"] == str(a) and record["robot"] == "<built-in robot.toml>" and record["payload"] is False

    real = omr_codegen.cosim.simulate
    monkeypatch.setattr(omr_codegen.cosim, "simulate", lambda *args, **kwargs: pytest.fail("co-simulated"))
    line = one_error_line(cli(*sim, "--scenario", str(b)))
    assert line == (f"omr-codegen: error: {runs / 'circle_pofc.csv'}: this file was written by `omr-codegen "
                    f"simulate` from other inputs: another scenario (it is of {str(a)!r}); refusing to overwrite it "
                    "(pass --force to overwrite it anyway)")
    from omr_codegen.spec import robot_text

    heavier = tmp_path / "heavier.toml"
    heavier.write_text(robot_text().replace("m = 35.0 ", "m = 36.0 "))
    line = one_error_line(cli(*sim, "--scenario", str(a), "--robot", str(heavier)))
    assert "from other inputs: another robot (it is of '<built-in robot.toml>')" in line, line
    assert (runs / "circle_pofc.csv").read_bytes() == first

    monkeypatch.setattr(omr_codegen.cosim, "simulate", real)
    assert cli(*sim, "--scenario", str(a.parent / ".." / "a" / "circle.toml")).code == 0  # the same inputs
    assert (runs / "circle_pofc.csv").read_bytes() == first
    assert cli(*sim, "--scenario", str(b), "--force").code == 0
    assert (runs / "circle_pofc.csv").read_bytes() != first
    record = json.loads((runs / MANIFEST).read_text())["stages"]["simulate"]["runs"]["circle_pofc.csv"]
    assert record["scenario"] == str(b)


def test_simulate_keeps_the_record_of_every_csv_it_added(cli, tmp_path, paper_fmus):
    """The record is per CSV: a run of another controller adds its own and keeps the first's."""
    import json

    from omr_codegen.fsutil import MANIFEST

    runs, a = tmp_path / "R", short_circle(tmp_path / "circle.toml")
    for controller in ("pofc", "rac"):
        assert cli("simulate", "--scenario", str(a), "--controller", controller, "--fmus", str(paper_fmus),
                   "--out", str(runs)).code == 0
    recorded = json.loads((runs / MANIFEST).read_text())["stages"]["simulate"]["runs"]
    assert sorted(recorded) == ["circle_pofc.csv", "circle_rac.csv"]
    assert recorded["circle_rac.csv"]["controller"] == "rac"


# --------------------------------------------------------------------------- #
# 19: an in-range plant that diverges
# --------------------------------------------------------------------------- #


@pytest.fixture
def no_build(monkeypatch, tmp_path_factory):
    """Fail the test if an FMU is built (the derivation may run), with an empty cache of
    the test's own (built FMUs found in the run's shared cache would hide a build)."""
    import omr_codegen.fmu
    from omr_codegen.cache import CACHE_ENV

    monkeypatch.setenv(CACHE_ENV, str(tmp_path_factory.mktemp("omr-cache")))

    def refuse(*args, **kwargs):
        raise AssertionError("an FMU was built before the plant was checked")

    monkeypatch.setattr(omr_codegen.fmu, "compile_fmus", refuse)
    monkeypatch.setattr(omr_codegen.fmu, "build_fmus", refuse)


def robot_with(tmp_path: Path, **values: float) -> Path:
    from omr_codegen.spec import robot_text

    text = robot_text()
    for key, value in values.items():
        text = "\n".join(f"{key} = {value!r}" if line.startswith(f"{key} ") else line for line in text.splitlines())
    path = tmp_path / "robot.toml"
    path.write_text(text + "\n")
    return path


def test_a_plant_no_step_can_integrate_is_refused_before_any_build(cli, tmp_path, no_build):
    """Item 19: ``R_a = 1e-12`` certifies 23 of 23, then ``simulate`` exited 3 with a
    non-finite plant state after building the FMUs, and the README's advice (lower
    h_max) could not be followed. Its fastest mode needs 9e10 RK4 substeps per sample:
    no h_max can, so the robot is refused up front, saying why."""
    robot = robot_with(tmp_path, R_a=1e-12)
    line = one_error_line(cli("simulate", "--robot", str(robot), "--scenario", "circle", "--controller", "pofc"))
    assert line.startswith(f"omr-codegen: error: {robot}: the plant's fastest mode = 2.59e+13 1/s: expected a plant "
                           "the co-simulation can integrate: "), line
    assert "beyond the plant FMU's 1,000,000; no h_max can, so this robot cannot be co-simulated" in line
    assert cli("verify", "--robot", str(robot)).code == 0  # it certifies: the plant, not the robot, is the problem


def test_a_stiff_plant_gets_advice_it_can_follow(cli, tmp_path, paper_fmus):
    """Item 19: where a smaller step works (``R_a = 0.005``: a mode at 5.3e3 1/s, unstable
    at the 1 ms default), ``simulate`` names ``plant.h_max`` and the value to set; the
    scenario key it names exists, and with it the run completes and stays finite.
    (Before: exit 3 from the FMU, and ``h_max`` an unknown scenario key.)"""
    import math

    from omr_codegen.spec import read_toml

    robot = robot_with(tmp_path, R_a=0.005)
    line = one_error_line(cli("simulate", "--robot", str(robot), "--scenario", "circle", "--controller", "pofc"))
    assert line == ("omr-codegen: error: <built-in scenarios/circle.toml>: plant.h_max = 0.001: expected a step of at "
                    "most 0.000526 s for this robot: the plant's fastest mode at rest decays at 5.29e+03 1/s (eq. 1's "
                    "damping, and this scenario's friction slopes at rest), and fixed-step RK4 diverges for steps "
                    "above 2.785 / that = 0.000526 s; set h_max = 0.0002 under [plant] in the scenario (copy the "
                    "shipped scenario into a file to set it) (50 RK4 substeps per T_s = 0.01 s)")
    _, text, _ = read_toml(None, "scenarios/circle.toml")
    scenario = tmp_path / "circle.toml"
    scenario.write_text(text.replace("[plant]\n", "[plant]\nh_max = 0.0002\n").replace("duration = 30.0",
                                                                                       "duration = 3.0")
                        .replace("steady = [15.0, 30.0]", "steady = [1.0, 3.0]"))
    res = cli("simulate", "--robot", str(robot), "--scenario", str(scenario), "--controller", "pofc", "--json")
    assert res.code == 0, res.err
    windows = res.json()["windows"]
    assert all(math.isfinite(v) for w in windows for k, v in w.items() if isinstance(v, float))
    line = one_error_line(cli("report", "--robot", str(robot), "--out", str(tmp_path / "report"),
                              "--fmus", str(paper_fmus)))
    assert "plant.h_max = 0.001: expected a step of at most 0.000526 s" in line
    assert "the report runs the shipped scenarios at the plant FMU's default step, so this robot cannot be " \
           "reported; co-simulate it with `simulate --scenario FILE`" in line


@pytest.mark.parametrize("value", ["0.002", "0.0", "-1e-4", '"small"'])
def test_the_scenario_h_max_is_checked_like_every_key(tmp_path, value):
    from omr_codegen.errors import ConfigError
    from omr_codegen.scenarios import load_scenario
    from omr_codegen.spec import read_toml

    _, text, _ = read_toml(None, "scenarios/circle.toml")
    scenario = tmp_path / "circle.toml"
    scenario.write_text(text.replace("[plant]\n", f"[plant]\nh_max = {value}\n"))
    with pytest.raises(ConfigError) as info:
        load_scenario(scenario)
    assert info.value.field == "plant.h_max"


@pytest.mark.parametrize("robot_file", [None, "examples/mecanum.toml"])
def test_the_plants_decay_rate_is_its_kernels_jacobian_at_rest(robot_file):
    """plant_decay_rate (eq. 1 linearised with the friction slopes, cheap) equals the
    spectral radius of the plant kernel's own Jacobian at rest (CasADi), with no
    friction, the circle's, and friction steep enough to dominate."""
    import casadi as ca
    import numpy as np

    from omr_codegen.fmu.spec import plant_spec
    from omr_codegen.lower import plant_parameters, plant_rhs, plant_start_values, plant_state_size
    from omr_codegen.model import derive
    from omr_codegen.scenarios import plant_decay_rate
    from omr_codegen.spec import load_robot

    robot = load_robot(None if robot_file is None else ROOT / "src" / "omr_codegen" / "data" / robot_file)
    model = derive(robot)
    rhs, n = plant_rhs(model), robot.wheel_count
    starts = {v.name: v.start for v in plant_spec(robot).variables}
    x = ca.SX.sym("x", plant_state_size(n))
    for plant in ({}, {"tau_coulomb": 0.003, "omega_coulomb": 1.0, "c_roll": 0.02, "v_roll": 0.001},
                  {"tau_coulomb": 5.0, "omega_coulomb": 1e-3, "c_roll": 0.5, "v_roll": 1e-5}):
        values = {**starts, **plant_start_values(robot), **plant}
        p = ca.DM([float(values[k]) for k in plant_parameters(n)])
        jacobian = ca.Function("J", [x], [ca.jacobian(rhs(x, ca.DM.zeros(n), p, 0), x)])
        rest = np.zeros(plant_state_size(n))
        rest[:3] = (0.8, -0.2, 0.3)
        expected = np.max(np.abs(np.linalg.eigvals(np.array(jacobian(rest)))))
        assert plant_decay_rate(model, robot, plant) == pytest.approx(expected, rel=1e-9), plant
