"""Hardening (issue 6): sanitizers, fuzzing, leak checks, static analysis.

Budgets come from the environment so CI runs short ones and `make fuzz` long ones:
OMR_FUZZ_SECONDS (libFuzzer time, default 10), OMR_FUZZ_RUNS (the random driver's
executions without clang, default 200000), OMR_FMI_SEQUENCES (random FMI call sequences
per FMU, default 150). Each test writes its figures to build/hardening/<name>.json.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from cbuild import have
from omr_codegen.certificate import certify_inputs
from omr_codegen.fmu import FMI_HEADERS, build_fmus, fmu_specs
from omr_codegen.pipeline import build_fmus_for
from omr_codegen.spec import load_controller, load_robot

ROOT = Path(__file__).resolve().parents[1]
GENERATED = ROOT / "generated"
CONTROLLER = GENERATED / "controller"
FIGURES = ROOT / "build" / "hardening"
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g"]
COMPILERS = ["gcc", pytest.param("clang", marks=pytest.mark.skipif(not have("clang"), reason="clang not installed"))]


def record(name: str, figures: dict) -> None:
    FIGURES.mkdir(parents=True, exist_ok=True)
    (FIGURES / f"{name}.json").write_text(json.dumps(figures, indent=2) + "\n")


def budget(name: str, default: int) -> int:
    return int(os.environ.get(name, default))


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return build_fmus_for(load_robot(), load_controller(), tmp_path_factory.mktemp("fmu") / "fmu").fmus


def c_sources() -> list[Path]:
    """Every generated translation unit (kernels are included by these)."""
    files = [CONTROLLER / "omr_pofc.c", CONTROLLER / "omr_rac.c", CONTROLLER / "example.c"]
    for spec_dir in sorted((GENERATED / "fmu").iterdir()):
        files += [p for p in sorted((spec_dir / "sources").glob("*.c")) if "kernel" not in p.name]
    return files


# --------------------------------------------------------------------------- #
# Sanitizers over the existing equivalence and co-simulation tests
# --------------------------------------------------------------------------- #


def asan_runtime(compiler: str) -> list[str]:
    if compiler == "gcc":
        return [subprocess.check_output(["gcc", f"-print-file-name={lib}"], text=True).strip()
                for lib in ("libasan.so", "libubsan.so")]
    return [subprocess.check_output(["clang", "-print-file-name=libclang_rt.asan-x86_64.so"], text=True).strip()]


@pytest.mark.slow
@pytest.mark.parametrize("compiler", COMPILERS)
def test_equivalence_and_cosimulation_under_sanitizers(compiler, tmp_path):
    """The controller C and the FMU C built with ASan + UBSan (no recovery) pass the
    equivalence, FMU and co-simulation tests."""
    from omr_codegen.pipeline import generate_for
    from test_controller_c import ALT

    # CasADi's code generator cannot run under a sanitizer runtime (it dlopens a plugin
    # with RTLD_DEEPBIND), so every tree the tests need is generated here first.
    generate_for(load_robot(), ALT, tmp_path / "alt", allow_uncertified=True)
    build_fmus_for(load_robot(), load_controller(), tmp_path / "fmu")
    flags = SANITIZE + (["-shared-libasan"] if compiler == "clang" else [])
    env = {**os.environ, "OMR_CC": compiler, "OMR_EXTRA_CFLAGS": " ".join(flags),
           "OMR_ALT_GENERATED": str(tmp_path / "alt"), "OMR_TEST_FMUS": str(tmp_path / "fmu"),
           "LD_PRELOAD": " ".join(asan_runtime(compiler)),
           "ASAN_OPTIONS": "detect_leaks=0:abort_on_error=1", "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1"}
    tests = ["tests/test_controller_c.py", "tests/test_cosim.py", "tests/test_fmu.py"]
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider", *tests,
                           "-k", "not fmpy_rebuilds and not no_heap and not another_robot"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=1200)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[:6000]
    assert "runtime error" not in out and "AddressSanitizer" not in out
    assert "PASSED tests/test_controller_c.py::test_the_sanitizer_pass_really_loads_instrumented_code" in out
    passed = int(re.search(r"(\d+) passed", out).group(1))
    assert passed >= 40
    record(f"sanitizers_{compiler}", {"compiler": compiler, "flags": flags, "tests_passed": passed})


# --------------------------------------------------------------------------- #
# Fuzzing the controller
# --------------------------------------------------------------------------- #

FUZZ_SOURCES = [ROOT / "tests" / "fuzz" / "fuzz_controller.c", CONTROLLER / "omr_pofc.c", CONTROLLER / "omr_rac.c"]


@pytest.mark.slow
@pytest.mark.skipif(not have("clang"), reason="clang not installed: the random driver below runs instead")
def test_libfuzzer_controller(tmp_path):
    exe = tmp_path / "fuzz"
    subprocess.run(["clang", "-std=c99", "-g", "-O1", "-fsanitize=fuzzer,address,undefined",
                    "-fno-sanitize-recover=all", f"-I{CONTROLLER}", "-o", str(exe), *map(str, FUZZ_SOURCES), "-lm"],
                   check=True, capture_output=True)
    seconds = budget("OMR_FUZZ_SECONDS", 10)
    proc = subprocess.run([str(exe), f"-max_total_time={seconds}", "-print_final_stats=1", "-rss_limit_mb=2048",
                           f"-artifact_prefix={tmp_path}/"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=seconds + 120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    execs = int(re.search(r"stat::number_of_executed_units:\s+(\d+)", out).group(1))
    cov = int(re.findall(r"cov: (\d+)", out)[-1])
    assert execs > 1000 and cov > 50
    record("fuzz_controller_libfuzzer", {"seconds": seconds, "executions": execs, "coverage_edges": cov,
                                         "features": int(re.findall(r"ft: (\d+)", out)[-1])})


@pytest.mark.slow
def test_random_driver_controller(tmp_path):
    """The bounded random driver (gcc, sanitizers): the same properties without clang."""
    exe = tmp_path / "drive"
    subprocess.run(["gcc", "-std=c99", "-O1", "-DOMR_FUZZ_STANDALONE", *SANITIZE, f"-I{CONTROLLER}", "-o", str(exe),
                    *map(str, FUZZ_SOURCES), "-lm"], check=True, capture_output=True)
    runs = budget("OMR_FUZZ_RUNS", 200_000)
    proc = subprocess.run([str(exe), str(runs), "7"], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"executions: {runs}" in proc.stdout
    record("fuzz_controller_random", {"executions": runs, "compiler": "gcc", "sanitizers": SANITIZE[0]})


# --------------------------------------------------------------------------- #
# Fuzzing the FMUs' API
# --------------------------------------------------------------------------- #


@pytest.mark.slow
def test_random_fmi_call_sequences(fmus, tmp_path):
    build_dir = Path(fmus["omr_plant"]).parent
    sequences = budget("OMR_FMI_SEQUENCES", 150)
    proc = subprocess.run([sys.executable, str(ROOT / "tests" / "fmi_fuzz.py"), str(build_dir), "--sequences",
                           str(sequences), "--cycles", "100", "--seed", "11"], capture_output=True, text=True,
                          timeout=1800, cwd=ROOT)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["sequences"] == 3 * sequences and summary["refused"] > 0 and summary["replays"] > sequences
    record("fuzz_fmi_api", summary)


# --------------------------------------------------------------------------- #
# Leaks
# --------------------------------------------------------------------------- #


@pytest.mark.slow
@pytest.mark.skipif(not have("valgrind"), reason="valgrind not installed")
def test_no_leaks_over_cosimulation_and_1000_instantiate_free_cycles(fmus, tmp_path):
    specs = {s.role: s for s in fmu_specs(load_robot(), load_controller())}
    plant, pofc = specs["omr_plant"], specs["omr_pofc"]
    # The driver's value references, checked against the spec they come from.
    assert [plant.vr(n) for n in ("u1", "u2", "u3", "x", "y", "theta")] == [0, 1, 2, 3, 4, 5]
    assert [pofc.vr(n) for n in ("x", "y", "theta", "x_d", "y_d", "theta_d", "u1", "u2", "u3")] == list(range(9))
    args = []
    for name in ("omr_plant", "omr_pofc"):
        with zipfile.ZipFile(fmus[name]) as zf:
            zf.extractall(tmp_path / name)
            guid = re.search(r'guid="([^"]+)"', zf.read("modelDescription.xml").decode()).group(1)
        args += [str(tmp_path / name / "binaries" / "linux64" / f"{specs[name].identifier}.so"), guid]
    exe = tmp_path / "leakcheck"
    subprocess.run(["gcc", "-std=c99", "-D_GNU_SOURCE", "-O1", "-g", "-Wall", "-Wextra", "-Werror", f"-I{FMI_HEADERS}",
                    "-o", str(exe), str(ROOT / "tests" / "c" / "fmu_leakcheck.c"), "-ldl", "-lm"], check=True)
    proc = subprocess.run(["valgrind", "--leak-check=full", "--errors-for-leak-kinds=definite,indirect",
                           "--error-exitcode=3", str(exe), *args, "1000", "1000", str(plant.vr("x0"))],
                          capture_output=True, text=True, timeout=900)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    figures = valgrind_figures(out)
    record("valgrind", figures)
    assert figures["cosimulation_samples"] == 1000 and figures["instantiate_free_cycles"] == 1000, figures
    assert figures["memcheck_errors"] == 0, out[-3000:]
    assert figures["definitely_lost"] == 0 and figures["indirectly_lost"] == 0, out[-3000:]


def valgrind_figures(out: str) -> dict[str, int]:
    """What the leak driver and memcheck reported, parsed from their output. With no leak
    at all memcheck prints "All heap blocks were freed" instead of a leak summary."""
    def count(pattern: str) -> int:
        match = re.search(pattern, out)
        assert match, f"no {pattern!r} in the valgrind output:\n{out[-3000:]}"
        return int(match.group(1).replace(",", ""))

    freed = "All heap blocks were freed" in out
    driver = re.search(r"samples: (\d+), cycles: (\d+)", out)
    assert driver, out[-3000:]
    return {"cosimulation_samples": int(driver.group(1)), "instantiate_free_cycles": int(driver.group(2)),
            "memcheck_errors": count(r"ERROR SUMMARY: ([\d,]+) errors"),
            "definitely_lost": 0 if freed else count(r"definitely lost: ([\d,]+) bytes"),
            "indirectly_lost": 0 if freed else count(r"indirectly lost: ([\d,]+) bytes")}


def test_valgrind_figures_are_parsed_not_assumed():
    leaky = ("samples: 1000, cycles: 999\n==1== LEAK SUMMARY:\n==1==    definitely lost: 1,024 bytes in 2 blocks\n"
             "==1==    indirectly lost: 48 bytes in 1 blocks\n==1== ERROR SUMMARY: 3 errors from 3 contexts\n")
    assert valgrind_figures(leaky) == {"cosimulation_samples": 1000, "instantiate_free_cycles": 999,
                                       "memcheck_errors": 3, "definitely_lost": 1024, "indirectly_lost": 48}
    clean = "samples: 5, cycles: 7\n==1== All heap blocks were freed -- no leaks are possible\n" \
            "==1== ERROR SUMMARY: 0 errors from 0 contexts\n"
    assert valgrind_figures(clean)["definitely_lost"] == 0


# --------------------------------------------------------------------------- #
# Static analysis and strict warnings
# --------------------------------------------------------------------------- #


#: One finding per line on stderr, in a form this file parses (and nothing else matches).
CPPCHECK_TEMPLATE = "omr-finding|{file}|{line}|{severity}|{id}|{message}"
CPPCHECK_ARGS = ["--enable=warning,style,performance,portability", "--std=c99", "--inline-suppr", "--quiet",
                 "--force",  # every #ifdef configuration (FMI2_FUNCTION_PREFIX set or not; see impossible_configurations)
                 "--suppress=missingIncludeSystem", f"--template={CPPCHECK_TEMPLATE}"]


#: The FMU model kinds; an FMU's config.h defines OMR_MODEL_<KIND> for its own kind only.
MODEL_KINDS = ("plant", "pofc", "rac")


#: Compiler macros that guard nothing but ``#pragma`` lines in the generated C
#: (checked by :func:`pragma_only_blocks`): a configuration with one of them defined
#: differs from the default one in no line cppcheck analyses.
PRAGMA_ONLY = ("__GNUC__", "__clang__")


def pragma_only_blocks(text: str, macro: str) -> bool:
    """Does every ``#if defined(macro)`` block of ``text`` hold ``#pragma`` lines only?"""
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.strip() == f"#if defined({macro})":
            body = []
            for inner in lines[i + 1:]:
                if inner.strip() == "#endif":
                    break
                body.append(inner.strip())
            if not body or not all(b.startswith("#pragma") for b in body):
                return False
    return True


def impossible_configurations(source: Path) -> list[str]:
    """``-U`` flags for the configurations cppcheck's ``--force`` need not analyse in
    ``source``: the compiler macros that guard only pragmas (:data:`PRAGMA_ONLY`), and
    for an FMU's translation unit the other FMU kinds' OMR_MODEL_<KIND> (its config.h
    defines its own kind's). Each configuration re-analyses the whole file, the plant's
    CasADi kernels included: seven configurations for the plant, of which two remain."""
    flags = [f"-U{macro}" for macro in PRAGMA_ONLY]
    kind = source.parent.parent.name.split("_")[1] if source.parent.name == "sources" else None  # omr_<kind>_...
    if kind in MODEL_KINDS:
        flags += [f"-UOMR_MODEL_{other.upper()}" for other in MODEL_KINDS if other != kind]
    return flags


def cppcheck_findings(sources: list[Path], include: list[Path]) -> list[dict[str, str]]:
    """Run cppcheck on each of ``sources`` (one process per file, as many at once as
    there are cores); returns each finding parsed from its output."""
    from concurrent.futures import ThreadPoolExecutor

    def check(source: Path) -> subprocess.CompletedProcess:
        return subprocess.run(["cppcheck", *CPPCHECK_ARGS, *impossible_configurations(source),
                               *(f"-I{d}" for d in include), str(source)], capture_output=True, text=True,
                              timeout=900)

    def headers(source: Path) -> int:  # the plant's, beside its CasADi kernels, take longest: first
        return sum(h.stat().st_size for h in source.parent.glob("*.h"))

    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        procs = list(pool.map(check, sorted(sources, key=headers, reverse=True)))
    found = []
    for proc in procs:
        assert proc.returncode == 0, f"cppcheck itself failed:\n{proc.stdout}{proc.stderr}"
        for line in (proc.stdout + proc.stderr).splitlines():
            if line.startswith("omr-finding|"):
                _, file, lineno, severity, ident, message = line.split("|", 5)
                found.append({"file": file, "line": lineno, "severity": severity, "id": ident, "message": message})
    return found


def test_a_compiler_guard_around_code_is_not_taken_for_a_pragma_only_one():
    """cppcheck skips the __GNUC__ / __clang__ configurations only while those guard pragmas alone."""
    assert pragma_only_blocks('#if defined(__GNUC__)\n#pragma GCC diagnostic pop\n#endif\n', "__GNUC__")
    assert not pragma_only_blocks('#if defined(__GNUC__)\n#pragma GCC x\nint f(void);\n#endif\n', "__GNUC__")
    assert not pragma_only_blocks('#if defined(__clang__)\n#endif\n', "__clang__")


@pytest.mark.skipif(not have("cppcheck"), reason="cppcheck not installed")
def test_cppcheck_counts_the_findings_of_a_defective_file(tmp_path):
    """The parser is not blind: a file with two known defects yields (at least) both."""
    bad = tmp_path / "bad.c"
    bad.write_text("int f(int k) {\n    int a[4];\n    int u;\n    a[4] = k;\n    return a[0] + u;\n}\n")
    ids = {f["id"] for f in cppcheck_findings([bad], [])}
    assert {"arrayIndexOutOfBounds", "uninitvar"} <= ids, ids


@pytest.mark.slow
@pytest.mark.skipif(not have("cppcheck"), reason="cppcheck not installed")
def test_cppcheck_is_clean():
    sources = c_sources()
    for path in (*sources, *(p for d in {s.parent for s in sources} for p in d.glob("*.h"))):
        for macro in PRAGMA_ONLY:
            assert pragma_only_blocks(path.read_text(), macro), f"{path}: #if defined({macro}) guards more than pragmas"
    found = cppcheck_findings(sources, [CONTROLLER, FMI_HEADERS])
    suppressions = sum(p.read_text().count("cppcheck-suppress") for p in sources)
    version = subprocess.check_output(["cppcheck", "--version"], text=True).strip()
    record("cppcheck", {"version": version, "files": len(sources), "findings": len(found),
                        "suppressions": suppressions, "list": found})
    assert not found, "\n".join(f"{f['file']}:{f['line']}: {f['severity']} {f['id']}: {f['message']}"
                                 for f in found)
    assert suppressions == 0, "inline cppcheck suppressions in the generated C"


@pytest.mark.slow
@pytest.mark.parametrize("compiler", COMPILERS)
def test_generated_c_is_warning_free_with_conversion_shadow_double_promotion(compiler):
    flags = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Wdouble-promotion",
             "-Werror", "-fsyntax-only"]
    for path in c_sources():
        proc = subprocess.run([compiler, *flags, f"-I{path.parent}", f"-I{FMI_HEADERS}", str(path)],
                              capture_output=True, text=True)
        assert proc.returncode == 0, f"{compiler} {path.relative_to(ROOT)}:\n{proc.stderr}"
    record(f"warnings_{compiler}", {"files": len(c_sources()), "flags": flags[2:-1]})
