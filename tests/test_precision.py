"""Single-precision controllers (issue 12): float throughout, checked in float, tracking
like the double ones over the paper's experiments and over an hour.

Each test has a way to fail for a real defect: the C still promoting to double, the
observer matrices rounded twice, a constant that fits a double but not a float, a
controller that depends on the number of turns, a single run drifting from the double.
"""

from __future__ import annotations

import math
import re
import subprocess
from pathlib import Path

import mpmath
import numpy as np
import pytest

import closed_loop
from cbuild import STRICT, compile_shared, have, load
from omr_codegen import precision as precisions
from omr_codegen.certificate import certify_inputs
from omr_codegen.cli import main
from omr_codegen.emit import make_stamp
from omr_codegen.pipeline import generate_for
from omr_codegen.health import numerical_health
from omr_codegen.lower import discrete_observers, lower, zoh
from omr_codegen.model import derive
from omr_codegen.precision import single_precision_c
from omr_codegen.scenarios import load_scenario
from omr_codegen.spec import load_controller, load_robot

FLOAT_FLAGS = [*STRICT, "-Wdouble-promotion", "-Wfloat-conversion"]
DOUBLE_MATH = re.compile(r"(?<![\w.])(sin|cos|tan|sqrt|fabs|floor|ceil|fmin|fmax|exp|pow)\s*\(")


@pytest.fixture(scope="module")
def trees(tmp_path_factory):
    """The generated tree in each precision: {precision: its controller/ directory}."""
    robot, controller = load_robot(), load_controller()
    out = {}
    for prec in ("double", "single"):
        root = tmp_path_factory.mktemp(prec)
        generate_for(robot, controller, root / "gen", precision=prec)
        out[prec] = root / "gen" / "controller"
    return out


def _compile(compiler: str, source: Path, flags: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([compiler, *flags, "-c", str(source), "-o", "/dev/null"], capture_output=True, text=True)


@pytest.mark.parametrize("compiler", ["gcc", "clang"])
def test_single_c_is_float_throughout(trees, compiler):
    if not have(compiler):
        pytest.skip(f"{compiler} is not installed")
    tree = trees["single"]
    assert "typedef float omr_real;" in (tree / "omr_real.h").read_text()
    for name in ("omr_pofc.c", "omr_rac.c", "example.c"):
        proc = _compile(compiler, tree / name, FLOAT_FLAGS)
        assert proc.returncode == 0, f"{compiler} {name}:\n{proc.stderr}"
    for name in ("omr_pofc.c", "omr_rac.c"):
        text = (tree / name).read_text()
        assert not re.search(r"\bdouble\b", text), f"{name} names double"
        assert not DOUBLE_MATH.findall(text), f"{name} calls double math: {DOUBLE_MATH.findall(text)}"
        code = re.sub(r"/\*.*?\*/|//[^\n]*", "", text.split("---- Input checks")[0], flags=re.S)
        literals = re.findall(r"(?<![\w.])\d+\.\d*(?:e[+-]?\d+)?f?(?![\w.])", code)
        assert literals and all(lit.endswith("f") for lit in literals), "a double literal in the kernel"


@pytest.mark.own_cache  # watches the stage run: a cache hit would skip it
def test_casadi_float_option_alone_promotes(tmp_path, monkeypatch):
    """The fix-ups are needed: with CasADi's casadi_real = float alone, its literals
    and math calls stay double (sin(float) is promoted silently: -Wdouble-promotion
    does not see an argument conversion), which -Wfloat-conversion catches."""
    robot, controller = load_robot(), load_controller()
    monkeypatch.setattr(precisions, "single_precision_c", lambda code, what="": code)
    generate_for(robot, controller, tmp_path / "gen", precision="single")
    proc = _compile("gcc", tmp_path / "gen" / "controller" / "omr_pofc.c", FLOAT_FLAGS)
    assert proc.returncode != 0 and "float-conversion" in proc.stderr, proc.stderr
    assert re.search(r"=\s*(sin|cos|floor)\(", proc.stderr), "the double math calls are among the offenders"


def test_float_literals_round_trip():
    out = single_precision_c("a=1.0000000000000001e-01; b=24.; c=sin(a)*fabs(b); d=6.2812500000000000e+00;")
    assert out == "a=0.1f; b=24.0f; c=sinf(a)*fabsf(b); d=6.28125f;"
    with pytest.raises(Exception, match="single precision"):
        single_precision_c("a=1e-40;")
    with pytest.raises(Exception, match="double"):
        single_precision_c("double a = 1.;")


def test_zoh_matrices_rounded_once_to_float():
    """Every single-precision Phi and Gamma entry is a float, the one nearest its
    50-digit value (not the float nearest the double nearest it)."""
    controller = load_controller()
    single = discrete_observers(controller, "single")
    double = discrete_observers(controller, "double")
    for s, d in zip(single, double):
        for sv, dv in zip([*np.ravel(s.Phi), *s.Gamma_e, *s.Gamma_tau], [*np.ravel(d.Phi), *d.Gamma_e, *d.Gamma_tau]):
            assert float(np.float32(sv)) == sv
            assert abs(sv - dv) <= np.spacing(np.float32(abs(dv))) / 2
    # a value within one double ulp of a float tie: rounding once and twice differ
    with mpmath.workdps(50):
        tie = mpmath.mpf(1) + mpmath.mpf(2) ** -24 + mpmath.mpf(2) ** -60
        assert precisions.round_to(tie, "single") == 1 + 2.0**-23
        assert float(np.float32(float(tie))) == 1.0
    F, G = np.array([[0.0]]), np.array([[1.0]])
    import sympy as sp
    phi, gam = zoh(sp.Matrix(F), sp.Matrix(G), 0.1, precision="single")
    assert gam[0][0] == float(np.float32(0.1)) and phi[0][0] == 1.0


def test_certificate_checks_the_chosen_precision():
    robot, controller = load_robot(), load_controller()
    single = certify_inputs(robot, controller, "single")
    assert single.holds
    constants = next(c for c in single.checks if c.name == "constants finite")
    assert "single precision" in constants.detail
    assert "single precision" in next(c for c in single.checks if c.name.startswith("discrete observer")).detail
    # lambda_0 = omega^4 = 1e40 is a double but overflows a float
    big = controller.with_pofc(omega_o=(1e10, 16.0, 4.0))
    model = derive()
    double_checks = numerical_health(lower(model, robot, big, "double"))
    single_checks = numerical_health(lower(model, robot, big, "single"))
    assert next(c for c in single_checks.checks if c.name == "constants finite").holds is False
    assert next(c for c in double_checks.checks if c.name == "constants finite").holds is True


def test_digest_covers_precision():
    robot, controller = load_robot(), load_controller()
    cert = certify_inputs(robot, controller)
    assert make_stamp(robot, controller, cert, "single").digest != make_stamp(robot, controller, cert).digest


def test_precision_option_is_checked(capsys):
    assert main(["generate", "--precision", "half", "--out", "/nonexistent/never"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--precision" in err[0] and "half" in err[0]


def test_generate_is_deterministic_in_single(trees, tmp_path):
    robot, controller = load_robot(), load_controller()
    generate_for(robot, controller, tmp_path / "again", precision="single")
    for path in sorted(trees["single"].rglob("*")):
        if path.is_file():
            again = tmp_path / "again" / "controller" / path.relative_to(trees["single"])
            assert again.read_bytes() == path.read_bytes(), path.name


# --------------------------------------------------------------------------- #
# Turns: the heading error is wrapped, so whole turns of either angle change nothing
# --------------------------------------------------------------------------- #


def _pofc_lib(tree: Path, out: Path, real):
    import ctypes

    lib = load(compile_shared([tree / "omr_pofc.c"], out, include=[tree]))
    nx = 3 * (load_controller().pofc.order + 2)
    state = (real * (nx + 3))()
    lib.omr_pofc_init(state)
    vec = real * 3

    def step(q, q_d):
        u = vec()
        assert lib.omr_pofc_step(state, vec(*q), vec(*q_d), u) == 0
        return np.array(u[:]), np.array(state[:nx])

    return step


@pytest.mark.parametrize("prec", ["double", "single"])
def test_whole_turns_change_nothing(trees, tmp_path, prec):
    import ctypes

    real = ctypes.c_double if prec == "double" else ctypes.c_float
    plain = _pofc_lib(trees[prec], tmp_path / "a.so", real)
    turned = _pofc_lib(trees[prec], tmp_path / "b.so", real)
    rng = np.random.default_rng(5)
    tol = 1e-9 if prec == "double" else 2e-3  # float: theta + 2 pi n is itself rounded (ulp 6e-5 rad at 100 rad)
    worst = 0.0
    for k in range(300):
        q = rng.uniform(-1, 1, 3) * (0.5, 0.5, 3.0)
        q_d = q + rng.normal(0, 0.02, 3)
        n, m = rng.integers(-15, 16, 2)
        u0, x0 = plain(q, q_d)
        u1, x1 = turned(q + (0, 0, 2 * math.pi * n), q_d + (0, 0, 2 * math.pi * m))
        worst = max(worst, float(np.max(np.abs(u1 - u0))), float(np.max(np.abs(x1 - x0)) / max(1.0, np.max(np.abs(x0)))))
    assert worst <= tol


# --------------------------------------------------------------------------- #
# Closed loops: single against double
# --------------------------------------------------------------------------- #


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    from omr_codegen.pipeline import compile_fmus_for

    robot, controller = load_robot(), load_controller()
    out = {}
    for prec in ("double", "single"):
        out[prec] = compile_fmus_for(robot, controller, tmp_path_factory.mktemp(f"fmu-{prec}"), precision=prec)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["circle", "lemniscate"])
def test_single_fmu_tracks_like_double(fmus, scenario):
    """Co-simulated through the single-precision controller FMU: every index within 1 %
    of the double run's, the pose within 0.1 mm at every sample."""
    from omr_codegen.cosim import simulate
    from omr_codegen.metrics import run_indices

    sc = load_scenario(scenario)
    runs = {prec: simulate(sc, "pofc", fmus[prec]) for prec in ("double", "single")}
    d, s = runs["double"].data, runs["single"].data
    pose = max(float(np.max(np.abs(np.asarray(s[n]) - np.asarray(d[n])))) for n in ("x", "y"))
    assert pose <= 1e-4
    assert float(np.max(np.abs(np.asarray(s["theta"]) - np.asarray(d["theta"])))) <= 1e-4
    for wd, ws in zip(run_indices(d, sc.all_windows()), run_indices(s, sc.all_windows())):
        for key in ("IAE_xy", "IAE_theta", "MAE_xy", "MAE_theta"):
            a, b = getattr(wd, key), getattr(ws, key)
            assert abs(b - a) <= 0.01 * abs(a), f"{scenario} {wd.name} {key}: double {a}, single {b}"


@pytest.mark.slow
def test_one_hour_single_stays_bounded_without_drift(trees, tmp_path):
    """360,000 samples of the circle (the heading turns 200 times): the single run's
    pose within 0.1 mm of the double run's throughout, and neither the observer state
    nor its difference from the double run grows from the first hour's second tenth to
    its last tenth (a drift would)."""
    robot, controller, sc = load_robot(), load_controller(), load_scenario("circle")
    rec = {}
    for prec in ("double", "single"):
        exe = closed_loop.build(trees[prec], tmp_path / prec)
        rec[prec] = closed_loop.run(exe, robot, controller, sc, 3600.0, tmp_path / prec)
    d, s = rec["double"], rec["single"]
    assert len(s.u) == 360_000 and abs(s.x[-1, 2]) > 1200  # turns made
    assert np.all(np.isfinite(s.xhat)) and np.max(np.abs(s.u)) <= controller.u_max
    assert float(np.max(np.abs(s.x[:, :2] - d.x[:, :2]))) <= 1e-4
    tenth = len(s.xhat) // 10
    early, late = slice(tenth, 2 * tenth), slice(9 * tenth, None)
    size = lambda x, w: float(np.max(np.abs(x[w])))  # noqa: E731
    assert size(s.xhat, late) <= 1.05 * size(s.xhat, early)
    assert size(s.xhat - d.xhat, late) <= 2 * size(s.xhat - d.xhat, early)
    assert size(s.x[:, :2] - s.q_d[:, :2], late) <= 1.05 * size(s.x[:, :2] - s.q_d[:, :2], early)
