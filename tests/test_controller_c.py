"""The generated controller C: compiled with the strict flags, loaded with ctypes,
and compared with an independent NumPy implementation (tests/reference.py)."""

from __future__ import annotations

import ctypes
import dataclasses
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cbuild import STRICT, compile_shared, have
from omr_codegen.certificate import certify_inputs
from omr_codegen.pipeline import generate_for
from omr_codegen.pipeline import lowered_for
from omr_codegen.spec import load_controller, load_robot
from reference import PofcReference, rac_reference

ROOT = Path(__file__).resolve().parents[1]
GENERATED = ROOT / "generated" / "controller"
D3 = ctypes.c_double * 3


class Lib:
    """ctypes view of omr_pofc / omr_rac compiled from a controller directory."""

    def __init__(self, src: Path, out: Path, nx: int):
        self.path = compile_shared([src / "omr_pofc.c", src / "omr_rac.c"], out / "libomr_ctrl.so")
        self.lib = ctypes.CDLL(str(self.path))
        self.nx = nx

        class Pofc(ctypes.Structure):
            _fields_ = [("xhat", ctypes.c_double * nx), ("u", ctypes.c_double * 3)]

        class Rac(ctypes.Structure):
            _fields_ = [("u", ctypes.c_double * 3)]

        self.Pofc, self.Rac = Pofc, Rac
        self.lib.omr_pofc_step.restype = ctypes.c_int
        self.lib.omr_rac_step.restype = ctypes.c_int

    def pofc(self):
        c = self.Pofc()
        self.lib.omr_pofc_init(ctypes.byref(c))
        return c

    def pofc_step(self, c, q, q_d):
        u = D3()
        status = self.lib.omr_pofc_step(ctypes.byref(c), D3(*q), D3(*q_d), u)
        return status, np.array(u)

    def disturbance(self, c):
        w = D3()
        self.lib.omr_pofc_disturbance(ctypes.byref(c), w)
        return np.array(w)

    def rac_step(self, c, *vectors):
        u = D3()
        status = self.lib.omr_rac_step(ctypes.byref(c), *[D3(*v) for v in vectors], u)
        return status, np.array(u)


@pytest.fixture(scope="module")
def default_lib(tmp_path_factory):
    controller = load_controller()
    return Lib(GENERATED, tmp_path_factory.mktemp("ctrl"), 3 * (controller.pofc.order + 2))


# A second configuration exercises another order, zero damping injection and a low
# voltage limit (more saturated steps).
ALT = dataclasses.replace(load_controller(), u_max=6.0).with_pofc(order=3, K_d=(0.0, 0.5, 2.0),
                                                                    omega_o=(10.0, 12.0, 5.0), Lambda=(8.0, 9.0, 3.0))


@pytest.fixture(scope="module")
def alt_lib(tmp_path_factory):
    out = tmp_path_factory.mktemp("alt")
    # Under sanitizers CasADi's code generator cannot run (it dlopens a plugin with
    # RTLD_DEEPBIND); the hardening test then generates this tree first and passes it.
    tree = os.environ.get("OMR_ALT_GENERATED")
    if not tree:
        tree = out / "gen"
        # ALT is an experiment, not a certified design (K_d = 0 leaves its x channel
        # on the unit circle); the C must equal the reference all the same.
        generate_for(load_robot(), ALT, tree, allow_uncertified=True)
    return Lib(Path(tree) / "controller", out, 3 * (ALT.pofc.order + 2))


def random_sequence(rng: np.random.Generator, n: int = 1000):
    """Measured and reference poses: a noisy tracking run with occasional large jumps."""
    t = np.arange(n) * 0.01
    q_d = np.stack([0.8 * np.cos(t / 5), 0.8 * np.sin(t / 5), 0.3 * t], axis=1)
    q = q_d + 0.02 * rng.standard_normal((n, 3))
    jumps = rng.random(n) < 0.05
    q[jumps] += rng.uniform(-2, 2, (jumps.sum(), 3))
    return q, q_d


def relative_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1.0))


@pytest.mark.parametrize("which", ["default", "alt"])
def test_pofc_c_equals_numpy_reference(which, default_lib, alt_lib, request):
    lib, controller = (default_lib, load_controller()) if which == "default" else (alt_lib, ALT)
    robot = load_robot()
    g = controller.pofc
    ref = PofcReference(robot.L_0, g.Lambda, g.K_d, g.omega_o, g.order, controller.T_s, controller.u_max)
    c = lib.pofc()
    q, q_d = random_sequence(np.random.default_rng(7))
    us_c, us_ref, xs_c, xs_ref, ws_c, ws_ref = [], [], [], [], [], []
    for k in range(len(q)):
        ws_c.append(lib.disturbance(c))
        status, u = lib.pofc_step(c, q[k], q_d[k])
        assert status == 0
        u_ref, w_ref = ref.step(q[k], q_d[k])
        us_c.append(u), us_ref.append(u_ref), ws_ref.append(w_ref)
        xs_c.append(np.array(c.xhat)), xs_ref.append(ref.state_quantity_major())
    us_c, us_ref = np.array(us_c), np.array(us_ref)
    saturated = np.mean(np.abs(us_ref) >= controller.u_max)
    assert saturated > 0.02, "the sequence must include saturated steps"
    assert relative_error(us_c, us_ref) < 1e-12
    assert relative_error(np.array(xs_c), np.array(xs_ref)) < 1e-12
    assert relative_error(np.array(ws_c), np.array(ws_ref)) < 1e-12


def test_pofc_c_equals_the_casadi_function(default_lib):
    fn = lowered_for(load_robot(), load_controller()).pofc
    c = default_lib.pofc()
    x = np.zeros(default_lib.nx)
    q, q_d = random_sequence(np.random.default_rng(3), 200)
    for k in range(len(q)):
        u_ca, x, _ = (np.array(v).ravel() for v in fn(x, q[k], q_d[k]))
        _, u_c = default_lib.pofc_step(c, q[k], q_d[k])
        assert np.max(np.abs(u_c - u_ca)) <= 1e-12 * max(1.0, np.max(np.abs(u_ca)))


def test_rac_c_equals_numpy_reference(default_lib):
    robot, controller = load_robot(), load_controller()
    rng = np.random.default_rng(11)
    c = default_lib.Rac()
    saturated = 0
    for _ in range(1000):
        vecs = [rng.uniform(-1, 1, 3) * s for s in (1.0, 0.5, 1.0, 0.5, 0.3)]
        vecs[0][2] = rng.uniform(-10, 10)
        status, u = default_lib.rac_step(c, *vecs)
        u_ref = rac_reference(robot.as_dict(), controller.rac.K_p, controller.rac.K_d, controller.u_max, *vecs)
        assert status == 0
        assert np.max(np.abs(u - u_ref)) <= 1e-12 * max(1.0, np.max(np.abs(u_ref)))
        saturated += np.any(np.abs(u_ref) >= controller.u_max)
    assert saturated > 20


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("slot", [0, 2, 4])
def test_non_finite_input_is_refused_and_state_untouched(default_lib, bad, slot):
    c = default_lib.pofc()
    default_lib.pofc_step(c, [0.1, 0.0, 0.2], [0.0, 0.0, 0.0])
    before = bytes(c)
    q, q_d = [0.1, 0.0, 0.2], [0.0, 0.0, 0.0]
    (q if slot < 3 else q_d)[slot % 3] = bad
    status, u = default_lib.pofc_step(c, q, q_d)
    assert status == 2
    assert np.all(np.isfinite(u)) and np.all(u == 0.0)
    assert bytes(c) == before

    r = default_lib.Rac()
    vecs = [[0.0, 0.0, 0.0] for _ in range(5)]
    vecs[slot][1] = bad
    status, u = default_lib.rac_step(r, *vecs)
    assert status == 2 and np.all(u == 0.0)


def test_null_pointers_are_refused(default_lib):
    u = D3(7.0, 7.0, 7.0)
    assert default_lib.lib.omr_pofc_step(None, D3(), D3(), u) == 1
    assert list(u) == [0.0, 0.0, 0.0]
    assert default_lib.lib.omr_rac_step(None, D3(), D3(), D3(), D3(), D3(), u) == 1


def test_two_instances_are_independent(default_lib):
    q, q_d = random_sequence(np.random.default_rng(5), 100)
    solo = default_lib.pofc()
    solo_u = [default_lib.pofc_step(solo, q[k], q_d[k])[1] for k in range(100)]
    a, b = default_lib.pofc(), default_lib.pofc()
    for k in range(100):
        _, ua = default_lib.pofc_step(a, q[k], q_d[k])
        default_lib.pofc_step(b, q_d[k], q[k])  # different inputs, interleaved
        assert np.array_equal(ua, solo_u[k])


def test_init_resets(default_lib):
    c = default_lib.pofc()
    fresh = bytes(c)
    for k in range(10):
        default_lib.pofc_step(c, [0.1 * k, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert bytes(c) != fresh
    default_lib.lib.omr_pofc_init(ctypes.byref(c))
    assert bytes(c) == fresh


def _objects(tmp_path: Path) -> list[Path]:
    objs = []
    for name in ("omr_pofc", "omr_rac"):
        obj = tmp_path / f"{name}.o"
        subprocess.run(["gcc", *STRICT, "-c", str(GENERATED / f"{name}.c"), "-o", str(obj)], check=True)
        objs.append(obj)
    return objs


def test_no_heap_no_mutable_globals(tmp_path):
    allowed = {"sin", "cos", "sincos", "fmin", "fmax", "memcpy", "memset", "sqrt", "fabs"}
    for obj in _objects(tmp_path):
        rows = [line.split() for line in subprocess.run(["nm", str(obj)], capture_output=True, text=True,
                                                        check=True).stdout.splitlines()]
        undefined = {r[1] for r in rows if len(r) == 2 and r[0] == "U"}
        assert undefined <= allowed, f"{obj.name} calls {undefined - allowed}"
        writable = [r for r in rows if len(r) == 3 and r[1] in "dDbB"]
        assert not writable, f"{obj.name} has mutable globals {writable}"
    for path in GENERATED.glob("*.c"):
        text = path.read_text()
        for word in ("malloc(", "calloc(", "realloc(", "free("):
            assert word not in text, f"{path.name} uses {word}"


@pytest.mark.skipif(not have("clang"), reason="clang is not installed on this machine")
def test_clang_build_computes_what_the_gcc_build_computes(tmp_path, monkeypatch, default_lib):
    """Built with clang (strict flags, warnings are errors), the controllers give the
    gcc build's voltages over a closed-loop-like sequence of positions."""
    monkeypatch.setenv("OMR_CC", "clang")
    lib = Lib(GENERATED, tmp_path, default_lib.nx)
    rng = np.random.default_rng(3)
    a, b = lib.pofc(), default_lib.pofc()
    for k in range(200):
        q, q_d = rng.normal(0, 0.3, 3), [0.8 * np.cos(k / 50), 0.8 * np.sin(k / 50), 0.0]
        (sa, ua), (sb, ub) = lib.pofc_step(a, q, q_d), default_lib.pofc_step(b, q, q_d)
        assert sa == sb == 0 and np.allclose(ua, ub, rtol=1e-12, atol=1e-12), (k, ua, ub)
    assert np.any(ua != 0)
    (sa, _), (sb, _) = lib.pofc_step(a, [np.nan, 0.0, 0.0], q_d), default_lib.pofc_step(b, [np.nan, 0.0, 0.0], q_d)
    assert sa == sb != 0, "both builds refuse a non-finite position"
    vectors = [rng.normal(0, 0.3, 3) for _ in range(5)]
    (sa, ua), (sb, ub) = lib.rac_step(lib.Rac(), *vectors), default_lib.rac_step(default_lib.Rac(), *vectors)
    assert sa == sb == 0 and np.allclose(ua, ub, rtol=1e-12, atol=1e-12) and np.any(ua != 0)


def test_generated_makefile_builds_library_and_example(tmp_path):
    subprocess.run(["make", "-s", "-C", str(GENERATED), f"O={tmp_path}"], check=True, capture_output=True)
    assert (tmp_path / "libomr_controller.a").is_file()
    run = subprocess.run([str(tmp_path / "example"), str(GENERATED / "example_input.csv")],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    rows = run.stdout.strip().splitlines()
    assert rows[0].startswith("t,u1") and len(rows) > 100
    u = np.array([[float(v) for v in row.split(",")[1:4]] for row in rows[1:]])
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 24.0)


@pytest.mark.skipif("-fsanitize" not in os.environ.get("OMR_EXTRA_CFLAGS", ""),
                    reason="runs in the sanitizer pass of tests/test_hardening.py only")
def test_the_sanitizer_pass_really_loads_instrumented_code(default_lib):
    symbols = subprocess.run(["nm", "-D", str(default_lib.path)], capture_output=True, text=True).stdout
    assert "__asan_" in symbols and "__ubsan_" in symbols


# --------------------------------------------------------------------------- #
# C that drops into any firmware project (issue 9)
# --------------------------------------------------------------------------- #

COMPILERS = ["gcc", pytest.param("clang", marks=pytest.mark.skipif(not have("clang"), reason="clang not installed"))]
DROPIN = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


def _strip_comments(text: str) -> str:
    return re.sub(r"/\*.*?\*/", " ", text, flags=re.S)


def _declared_api() -> set[str]:
    """The functions the public headers declare."""
    names = set()
    for header in GENERATED.glob("*.h"):
        names |= set(re.findall(r"^\w[\w ]*\*?\s*\b(omr_\w+)\s*\(", _strip_comments(header.read_text()), re.M))
    return names


def _compile_each(compiler: str, out: Path) -> list[Path]:
    """Every .c of the controller folder compiled on its own into an object in ``out``."""
    objs = []
    for src in sorted(GENERATED.glob("*.c")):
        obj = out / f"{src.stem}.o"
        proc = subprocess.run([compiler, *DROPIN, "-c", str(src), "-o", str(obj)], capture_output=True, text=True)
        assert proc.returncode == 0, f"{compiler} {src.name} on its own:\n{proc.stderr}"
        objs.append(obj)
    return objs


@pytest.mark.parametrize("compiler", COMPILERS)
def test_every_c_file_compiles_alone_and_all_link_into_one_binary(compiler, tmp_path):
    """A firmware build that compiles every .c of the folder gets no warning and no
    duplicate symbol; the binary (the example's main) runs the recorded trajectory."""
    objs = _compile_each(compiler, tmp_path)
    assert {o.stem for o in objs} == {"example", "omr_pofc", "omr_rac"}
    exe = tmp_path / "all"
    proc = subprocess.run([compiler, "-o", str(exe), *map(str, objs), "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    run = subprocess.run([str(exe), str(GENERATED / "example_input.csv")], capture_output=True, text=True)
    assert run.returncode == 0 and len(run.stdout.splitlines()) > 100, run.stderr


def test_objects_export_only_the_public_api(tmp_path):
    api = _declared_api()
    assert api == {"omr_pofc_init", "omr_pofc_step", "omr_pofc_disturbance", "omr_rac_init", "omr_rac_step"}
    for obj in _compile_each("gcc", tmp_path):
        rows = subprocess.run(["nm", "--defined-only", "-g", str(obj)], capture_output=True, text=True,
                              check=True).stdout.split("\n")
        exported = {row.split()[-1] for row in rows if row.strip()}
        expected = {"main"} if obj.stem == "example" else {n for n in api if n.startswith(obj.stem + "_")}
        assert exported == expected, f"{obj.name} exports {sorted(exported - expected)}"


CXX_CALLER = r"""
#include "omr_pofc.h"
#include "omr_rac.h"
#include <cstdio>

int main() {
    omr_pofc pofc;
    omr_rac rac;
    const omr_real q[3] = {0.1, 0.0, 0.2}, zero[3] = {0.0, 0.0, 0.0};
    omr_real u[3], w[3];
    omr_pofc_init(&pofc);
    omr_rac_init(&rac);
    int status = omr_pofc_step(&pofc, q, zero, u);
    omr_pofc_disturbance(&pofc, w);
    status += omr_rac_step(&rac, q, zero, zero, zero, zero, u);
    std::printf("%d\n", status);
    return status;
}
"""


@pytest.mark.skipif(not have("g++"), reason="g++ not installed")
def test_headers_serve_a_cplusplus_caller(tmp_path):
    """The headers' extern "C" guards let C++ call the C objects (no mangled names)."""
    objs = [o for o in _compile_each("gcc", tmp_path) if o.stem != "example"]
    (tmp_path / "caller.cpp").write_text(CXX_CALLER)
    exe = tmp_path / "caller"
    proc = subprocess.run(["g++", "-std=c++11", "-Wall", "-Wextra", "-Werror", f"-I{GENERATED}", "-o", str(exe),
                           str(tmp_path / "caller.cpp"), *map(str, objs), "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True)
    assert run.returncode == 0 and run.stdout.strip() == "0"


def test_one_real_type_declared_once():
    """``omr_real`` is typedef'd once; no other ``double`` in the headers or the API C,
    so switching the precision is a one-line change."""
    headers = {p.name: _strip_comments(p.read_text()) for p in GENERATED.glob("*.h")}
    typedefs = [name for name, text in headers.items() for _ in re.finditer(r"typedef\s+double\s+omr_real\s*;", text)]
    assert typedefs == ["omr_real.h"]
    for path in [*GENERATED.glob("*.h"), GENERATED / "omr_pofc.c", GENERATED / "omr_rac.c"]:
        text = _strip_comments(path.read_text()).replace("typedef double omr_real;", "")
        assert not re.search(r"\bdouble\b", text), f"{path.name} spells double"
        assert "casadi_real" not in text and "casadi_int" not in text, path.name


# --------------------------------------------------------------------------- #
# The example's CSV reader
# --------------------------------------------------------------------------- #

HEADER = "t,x,y,theta,x_d,y_d,theta_d"
SAMPLE = "0.01,0.1,0.0,0.2,0.0,0.0,0.0"


@pytest.fixture(scope="module")
def example(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("example")
    subprocess.run(["make", "-s", "-C", str(GENERATED), f"O={out}", f"{out}/example"], check=True,
                   capture_output=True)
    return out / "example"


def _run_example(example: Path, tmp_path: Path, text: str) -> subprocess.CompletedProcess:
    path = tmp_path / "in.csv"
    path.write_bytes(text.encode())
    return subprocess.run([str(example), str(path)], capture_output=True, text=True)


ACCEPTED = {
    "comments anywhere": (f"# recorded\n{HEADER}\n# a note\n{SAMPLE}\n#\n{SAMPLE}\n", 2),
    "trailing blank lines": (f"{HEADER}\n{SAMPLE}\n{SAMPLE}\n\n  \n\n", 2),
    "no final line end": (f"{HEADER}\n{SAMPLE}\n{SAMPLE}", 2),
    "CRLF line ends": (f"{HEADER}\r\n{SAMPLE}\r\n{SAMPLE}\r\n", 2),
    "spaces around numbers": (f"{HEADER}\n 0.01 , 0.1,0.0 ,0.2,0.0,\t0.0,0.0 \n", 1),
    "a line of the longest accepted length": (f"{HEADER}\n{SAMPLE.ljust(510)}\n", 1),
}


@pytest.mark.parametrize("case", ACCEPTED)
def test_example_reads(example, tmp_path, case):
    text, samples = ACCEPTED[case]
    run = _run_example(example, tmp_path, text)
    assert run.returncode == 0, run.stderr
    rows = run.stdout.splitlines()
    assert rows[0].startswith("t,u1") and len(rows) == 1 + samples and run.stderr == ""


REFUSED = {
    # A long line that a fixed buffer would split into two valid samples.
    "long line": (f"{HEADER}\n{SAMPLE}\n{SAMPLE.ljust(511)}0.02,0,0,0,0,0,0\n", 3, "line longer than 510 characters"),
    "one character too long": (f"{HEADER}\n{SAMPLE.ljust(511)}\n", 2, "line longer than 510 characters"),
    "long comment": (f"#{'x' * 600}\n{HEADER}\n{SAMPLE}\n", 1, "line longer than 510 characters"),
    "extra column": (f"{HEADER}\n{SAMPLE}\n{SAMPLE},1.0\n", 3, "expected 7 columns (t,x,y,theta,x_d,y_d,theta_d), found 8"),
    "missing column": (f"{HEADER}\n{SAMPLE.rsplit(',', 1)[0]}\n", 2, "expected 7 columns"),
    "junk after a number": (f"{HEADER}\n{SAMPLE}\n0garbage,0,0,0,0,0,0\n", 3, 'column 1 (t) is not a number: "0garbage"'),
    "junk in the last column": (f"{HEADER}\n{SAMPLE}x\n", 2, "column 7 (theta_d) is not a number"),
    "empty column": (f"{HEADER}\n0.01,,0,0,0,0,0\n", 2, 'column 2 (x) is not a number: ""'),
    "no header": (f"# only data\n{SAMPLE}\n", 2, f"expected the header {HEADER}"),
    # Hostile review: strtod took hex, and fgets cut a line at a NUL byte (dropping the rest).
    "hex": (f"{HEADER}\n{SAMPLE}\n0.02,0,0,0x10,0,0,0\n", 3, 'column 4 (theta) is not a number: "0x10"'),
    "inf": (f"{HEADER}\ninf,0,0,0,0,0,0\n", 2, 'column 1 (t) is not a number: "inf"'),
    "NUL byte": (f"{HEADER}\n{SAMPLE}\0{SAMPLE}\n{SAMPLE}\n", 2, "line holds a NUL byte"),
}


@pytest.mark.parametrize("case", REFUSED)
def test_example_refuses_with_the_line_number(example, tmp_path, case):
    text, line, message = REFUSED[case]
    run = _run_example(example, tmp_path, text)
    assert run.returncode == 2
    assert f"in.csv:{line}: {message}" in run.stderr, run.stderr
    assert len(run.stdout.splitlines()) == 1 + text.split("\n")[:line - 1].count(SAMPLE)


def test_example_refuses_an_empty_file(example, tmp_path):
    run = _run_example(example, tmp_path, "")
    assert run.returncode == 2 and "no header line" in run.stderr
