"""The content-addressed cache (omr_codegen.cache): a hit gives the very bytes a miss
gave, for every verb that uses it; damaged entries are rebuilt with one warning line;
two processes filling one key; the LRU bound; what the key covers; cache info/clear.
Each test has its own empty cache directory (the own_cache mark: conftest)."""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
from pathlib import Path

import pytest

from omr_codegen import cache

pytestmark = pytest.mark.own_cache


def tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (the manifest too) by relative name."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def entries(kind: str | None = None) -> list[Path]:
    found = sorted((cache.cache_root() / cache.LAYOUT / "entries").glob("*/*"))
    return [e for e in found if kind is None or json.loads((e / "entry.json").read_text())["kind"] == kind]


def forbid_building(monkeypatch) -> None:
    """Make every expensive stage fail: a run that still succeeds took its products
    from the cache."""
    import omr_codegen.fmu.cache as fmu_cache
    import omr_codegen.model as model
    import omr_codegen.native_master as native_master
    import omr_codegen.passivity as passivity
    from omr_codegen import certificate

    def refuse(*_args, **_kwargs):
        raise AssertionError("built on a cache hit")

    monkeypatch.setattr(model, "derive", refuse)
    monkeypatch.setattr(passivity, "certify", refuse)
    monkeypatch.setattr(certificate, "certify_pipeline", refuse)
    monkeypatch.setattr(fmu_cache, "_compile_fmus", refuse)
    monkeypatch.setattr(native_master, "compile_master", refuse)


VERBS = {
    "generate": lambda out: ("generate", "--out", str(out)),
    "fmu": lambda out: ("fmu", "--out", str(out)),
    "simulate": lambda out: ("simulate", "--scenario", "circle", "--controller", "rac", "--out", str(out), "--json"),
    "verify": lambda out: ("verify", "--json"),
    "derive": lambda out: ("derive", "--json"),
}


def run_verbs(cli, root: Path, *extra: str) -> dict[str, tuple[str, dict[str, bytes]]]:
    """Each of :data:`VERBS` into ``root/VERB``: its stdout (``root`` replaced) and files."""
    outputs = {}
    for verb, argv in VERBS.items():
        result = cli(*argv(root / verb), *extra)
        assert result.code == 0, (verb, result.err)
        outputs[verb] = (result.out.replace(str(root), "OUT"), tree(root / verb) if (root / verb).exists() else {})
    return outputs


def test_a_hit_gives_the_bytes_of_a_miss_for_generate_fmu_simulate_verify_derive(cli, tmp_path, monkeypatch):
    from omr_codegen import native_master

    monkeypatch.setattr(native_master, "_LIBRARY", [])  # this process compiles (or finds) its own master
    miss = run_verbs(cli, tmp_path / "miss")
    kinds = {json.loads((e / "entry.json").read_text())["kind"] for e in entries()}
    assert {"model", "passivity", "certificate", "fmus", "generated-controller", "generated-fmu", "headroom",
            "plant-step", "native-master"} <= kinds
    monkeypatch.setattr(native_master, "_LIBRARY", [])
    forbid_building(monkeypatch)
    hit = run_verbs(cli, tmp_path / "hit")
    for verb in VERBS:
        assert hit[verb] == miss[verb], verb
    assert miss["generate"][1] and miss["fmu"][1] and miss["simulate"][1]


#: The modules a `simulate` from a warm cache goes through (the CLI, the cache, the
#: records, the FMUs' cache, the masters, and the classes its cached products unpickle
#: into: the controller spec, the certificate and its closed-loop analysis, the headroom).
WARM_SIMULATE_MODULES = ("omr_codegen.cli", "omr_codegen.cache", "omr_codegen.cosim", "omr_codegen.report",
                         "omr_codegen.metrics", "omr_codegen.scenarios", "omr_codegen.fsutil", "omr_codegen.emit",
                         "omr_codegen.fmu", "omr_codegen.fmu.cache", "omr_codegen.native_master",
                         "omr_codegen.pipeline", "omr_codegen.certificate", "omr_codegen.closedloop",
                         "omr_codegen.actuator", "omr_codegen.spec")


def test_the_modules_of_a_warm_simulate_import_no_sympy():
    """The cheap half of the test below, for the developers' tier: importing every module
    a warm `simulate` uses, and parsing its command line, imports no SymPy (a module that
    imports it at its top, or a product unpickled into a class of one, would)."""
    import subprocess
    import sys

    code = (f"import sys, importlib\nfor m in {WARM_SIMULATE_MODULES!r}:\n    importlib.import_module(m)\n"
            "from omr_codegen.cli import build_parser\n"
            "build_parser().parse_args(['simulate', '--scenario', 'circle', '--controller', 'pofc'])\n"
            "print(sorted(n for n in sys.modules if n.split('.')[0] == 'sympy')[:5])")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.splitlines()[0] == "[]", done.stdout


@pytest.mark.slow
def test_a_warm_simulate_imports_no_sympy_and_writes_the_bytes_of_a_cold_one(cli, tmp_path, monkeypatch):
    """From a warm cache `simulate` derives nothing, so it needs no SymPy at all: a fresh
    process (``python -X importtime`` lists every module it imports) never imports it,
    and writes the very bytes, and prints the very lines, of the cold run that filled
    the cache."""
    import subprocess
    import sys

    from omr_codegen import native_master

    monkeypatch.setattr(native_master, "_LIBRARY", [])  # the cold run puts the native master in the cache too
    argv = ("simulate", "--scenario", "circle", "--controller", "pofc", "--json")
    cold = cli(*argv, "--out", str(tmp_path / "cold"))
    assert cold.code == 0, cold.err
    warm = subprocess.run([sys.executable, "-X", "importtime", "-m", "omr_codegen", *argv, "--out",
                           str(tmp_path / "warm")], capture_output=True, text=True, timeout=600)
    assert warm.returncode == 0, warm.stderr[-2000:]
    imported = {line.rsplit("|", 1)[1].strip() for line in warm.stderr.splitlines()
                if line.startswith("import time:") and "|" in line}
    assert {"omr_codegen.cli", "omr_codegen.cosim", "fmpy"} <= imported  # the listing is the run's
    assert not any(name.split(".")[0] == "sympy" for name in imported), \
        sorted(name for name in imported if name.startswith("omr_codegen"))
    assert warm.stdout == cold.out
    assert tree(tmp_path / "warm") == tree(tmp_path / "cold") and tree(tmp_path / "cold")


@pytest.mark.slow
def test_no_cache_gives_the_same_bytes_and_leaves_the_cache_alone(cli, tmp_path):
    miss = run_verbs(cli, tmp_path / "miss")
    before = tree(cache.cache_root())
    bypassed = run_verbs(cli, tmp_path / "bypassed", "--no-cache")
    assert tree(cache.cache_root()) == before
    assert bypassed == miss
    # a model from the cache (another controller file of the same robot finds only it):
    # what is lowered from the unpickled model is byte for byte what a fresh derivation gives
    for entry in entries():
        if json.loads((entry / "entry.json").read_text())["kind"] not in ("model", "passivity"):
            shutil.rmtree(entry)
    partial = run_verbs(cli, tmp_path / "partial")
    assert partial == miss


@pytest.mark.slow
def test_a_hit_gives_the_bytes_of_a_miss_for_report(cli, tmp_path, monkeypatch):
    """The report from a warm cache runs nothing and writes every byte the first did."""
    first = cli("report", "--out", str(tmp_path / "miss"))
    assert first.code == 0, first.err
    assert "from the cache" not in first.err
    with monkeypatch.context() as patch:
        forbid_building(patch)
        import omr_codegen.report as report

        patch.setattr(report, "simulate", lambda *a, **k: (_ for _ in ()).throw(AssertionError("ran on a hit")))
        second = cli("report", "--out", str(tmp_path / "hit"))
    assert second.code == 0, second.err
    assert "10 runs and their figures from the cache" in second.err
    assert tree(tmp_path / "hit") == tree(tmp_path / "miss")
    assert second.out.replace(str(tmp_path / "hit"), str(tmp_path / "miss")) == first.out


def test_a_damaged_entry_is_rebuilt_with_one_warning(cli, tmp_path):
    args = ("derive", "--json")
    first = cli(*args)
    assert first.code == 0 and first.err == ""
    (model,) = entries("model")
    (model / "value.pickle").write_bytes(b"\0" + (model / "value.pickle").read_bytes()[1:])
    second = cli(*args)
    assert second.code == 0
    assert second.out == first.out
    lines = second.err.splitlines()
    assert len(lines) == 1 and "warning" in lines[0] and "damaged" in lines[0] and "rebuilt" in lines[0], lines
    third = cli(*args)  # the rebuilt entry is whole again
    assert third.code == 0 and third.err == "" and third.out == first.out


@pytest.mark.parametrize("damage", ["truncate", "remove file", "entry.json"])
def test_every_kind_of_damage_is_found(tmp_path, damage):
    warnings: list[str] = []
    calls: list[int] = []

    def build():
        calls.append(1)
        return {"answer": 42}

    with cache.use(True, warnings.append):
        assert cache.memo("probe", {"n": 1}, build) == {"answer": 42}
        (entry,) = entries("probe")
        if damage == "truncate":
            (entry / "value.pickle").write_bytes((entry / "value.pickle").read_bytes()[:-1])
        elif damage == "remove file":
            (entry / "value.pickle").unlink()
        else:
            (entry / "entry.json").write_text("{not json")
        assert cache.memo("probe", {"n": 1}, build) == {"answer": 42}
        assert cache.memo("probe", {"n": 1}, build) == {"answer": 42}
    assert len(calls) == 2 and len(warnings) == 1 and "damaged" in warnings[0]


def _fill(root: str, barrier, queue) -> None:
    os.environ[cache.CACHE_ENV] = root
    barrier.wait()
    value = cache.memo("race", {"k": 1}, lambda: list(range(100_000)))
    queue.put(sum(value))


def test_two_processes_filling_one_key():
    ctx = multiprocessing.get_context("spawn")
    barrier, queue = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_fill, args=(str(cache.cache_root()), barrier, queue)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    assert [queue.get(timeout=5), queue.get(timeout=5)] == [sum(range(100_000))] * 2
    (entry,) = entries("race")
    assert cache.memo("race", {"k": 1}, lambda: pytest.fail("rebuilt a good entry")) == list(range(100_000))
    assert list((cache.cache_root() / cache.LAYOUT / "tmp").iterdir()) == []  # no temporary left behind


def test_least_recently_used_entries_go_first(monkeypatch):
    blob = b"x" * 4000
    monkeypatch.setenv(cache.LIMIT_ENV, "10K")
    for name in ("a", "b"):
        cache.memo("lru", {"name": name}, lambda: blob)
    a_key = cache.entry_key("lru", {"name": "a"})
    b_key = cache.entry_key("lru", {"name": "b"})
    for e in entries("lru"):  # b used long ago, a later (set, not slept for: the order is certain)
        os.utime(e / "entry.json", (1000, 1000) if e.name == b_key else (2000, 2000))
    os.utime(entries("lru")[0] / "entry.json", (1000, 1000))  # whichever sorts first...
    cache.memo("lru", {"name": "a"}, lambda: pytest.fail("a was evicted too early"))  # ...a hit makes a recent
    for e in entries("lru"):
        if e.name == b_key:
            os.utime(e / "entry.json", (1000, 1000))
    cache.memo("lru", {"name": "c"}, lambda: blob)  # over 10 KiB: the least recently used (b) goes
    names = {e.name for e in entries("lru")}
    assert b_key not in names and a_key in names and cache.entry_key("lru", {"name": "c"}) in names
    assert cache.info().total <= 10 * 1024


def test_the_key_covers_the_specs_the_source_and_the_versions(tmp_path, monkeypatch):
    from omr_codegen.emit import TEMPLATES

    base = cache.entry_key("k", {"robot": {"L_0": "0.2"}})
    assert cache.entry_key("k", {"robot": {"L_0": "0.21"}}) != base
    assert cache.entry_key("other", {"robot": {"L_0": "0.2"}}) != base
    real = cache._versions()
    monkeypatch.setattr(cache, "_versions", lambda: {**real, "sympy": "0.0"})
    assert cache.entry_key("k", {"robot": {"L_0": "0.2"}}) != base
    monkeypatch.undo()
    # the source digest walks the files (a template moved outside the package counts too)
    copy = tmp_path / "templates"
    shutil.copytree(TEMPLATES, copy)
    monkeypatch.setenv("OMR_CODEGEN_TEMPLATES", str(copy))
    walked = cache.source_digest.__wrapped__()
    first = next(p for p in sorted(copy.rglob("*")) if p.is_file())
    first.write_bytes(first.read_bytes() + b"\n")
    assert cache.source_digest.__wrapped__() != walked


def test_cache_info_and_clear(cli):
    assert cli("derive", "--json").code == 0
    info = cli("cache", "info", "--json")
    assert info.code == 0
    found = info.json()
    assert found["directory"] == os.environ[cache.CACHE_ENV]
    assert found["entries"] == 1 and found["kinds"]["model"]["entries"] == 1 and found["bytes"] > 0
    assert found["limit_bytes"] == cache.DEFAULT_LIMIT
    text = cli("cache", "info")
    assert text.code == 0 and "model" in text.out and "1.0 GiB" in text.out
    cleared = cli("cache", "clear")
    assert cleared.code == 0 and "removed 1 entry" in cleared.out
    assert cli("cache", "info", "--json").json()["entries"] == 0


def test_bad_cache_settings_are_one_line(cli, monkeypatch):
    monkeypatch.setenv(cache.LIMIT_ENV, "lots")
    result = cli("cache", "info")
    assert result.code == 2 and len(result.err.splitlines()) == 1
    assert cache.LIMIT_ENV in result.err and "lots" in result.err and "Traceback" not in result.err
    monkeypatch.delenv(cache.LIMIT_ENV)
    monkeypatch.setenv(cache.CACHE_ENV, " ")
    result = cli("derive", "--json")
    assert result.code == 2 and len(result.err.splitlines()) == 1 and cache.CACHE_ENV in result.err


def test_processes_started_under_no_cache_bypass_it_too():
    import subprocess
    import sys

    probe = [sys.executable, "-c", "from omr_codegen import cache; print(cache.enabled())"]
    with cache.use(False):
        assert not cache.enabled()
        assert subprocess.run(probe, capture_output=True, text=True, check=True).stdout.strip() == "False"
    assert cache.enabled() and cache.BYPASS_ENV not in os.environ
    assert subprocess.run(probe, capture_output=True, text=True, check=True).stdout.strip() == "True"
