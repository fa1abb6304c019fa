"""Nothing lost: an interrupted run leaves every output file old or new, never
partial, and no temporary file behind once a later run has taken the lock.

The in-process tests interrupt :func:`omr_codegen.fsutil.publish` at every step
deterministically (no race with a timer); the subprocess tests send real signals
to a real ``generate`` at several moments and check the same invariant whatever
the moment turned out to be.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from omr_codegen import fsutil
from omr_codegen.fsutil import MANIFEST, TMP_MARK, publish


def snapshot(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def temporaries(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if TMP_MARK in p.name]


OLD = {"a.c": "old a\n", "sub/b.h": "old b\n", "gone.txt": "only in the old set\n"}
NEW = {"a.c": "new a\n", "sub/b.h": "new b\n", "sub/c.h": "only in the new set\n"}


def digests(files: dict[str, str]) -> dict[str, str]:
    return {k: hashlib.sha256(v.encode()).hexdigest() for k, v in files.items()}


class Died(BaseException):
    """Stands for the process dying (kill -9, power loss): nothing after it runs."""


def test_interrupt_before_the_commit_changes_nothing(tmp_path, monkeypatch):
    """Ctrl-C while the temporaries are being written: the old tree, no temporaries."""
    out = tmp_path / "out"
    publish(OLD, out, stage="generate")
    (out / "mine.txt").write_text("the user's\n")
    before = snapshot(out)
    real = fsutil._write_atomic
    for n in range(1, len(NEW) + 3):  # every temporary, then both manifest temporaries
        calls = [0]

        def interrupted(*args, **kwargs):
            calls[0] += 1
            if calls[0] == n:
                raise KeyboardInterrupt
            return real(*args, **kwargs)

        monkeypatch.setattr(fsutil, "_write_atomic", interrupted)
        with pytest.raises(KeyboardInterrupt):
            publish(NEW, out, stage="generate")
        assert snapshot(out) == before, f"interrupted at write {n}"
        assert temporaries(out) == []
    monkeypatch.setattr(fsutil, "_write_atomic", real)
    publish(NEW, out, stage="generate")
    assert snapshot(out) == {**{k: v for k, v in before.items() if k not in ("gone.txt", MANIFEST)},
                             **digests(NEW), MANIFEST: snapshot(out)[MANIFEST]}


def test_death_inside_the_commit_leaves_each_file_old_or_new_and_claimed(tmp_path, monkeypatch):
    """Dying after any number of renames: every file is old or new, the manifest on
    disk claims every file the tool may have written, and the next run completes
    and removes the dead run's temporaries."""
    real_replace = os.replace
    renames = len(NEW) + 2  # claim manifest, the files, final manifest
    for k in range(renames + 1):
        out = tmp_path / f"out{k}"
        publish(OLD, out, stage="generate")
        (out / "mine.txt").write_text("the user's\n")
        calls = [0]

        def dying(src, dst, *args, **kwargs):
            if calls[0] == k:
                raise Died
            calls[0] += 1
            return real_replace(src, dst, *args, **kwargs)

        monkeypatch.setattr(fsutil.os, "replace", dying)
        with pytest.raises(Died):
            publish(NEW, out, stage="generate")
            raise Died  # k == renames: the run finished; nothing more to check here
        monkeypatch.setattr(fsutil.os, "replace", real_replace)
        now = snapshot(out)
        old, new = digests(OLD), digests(NEW)
        for name in set(OLD) | set(NEW):
            if name in now:
                assert now[name] in (old.get(name), new.get(name)), f"{name} is partial after {k} renames"
        assert now["mine.txt"] == hashlib.sha256(b"the user's\n").hexdigest()
        claimed = json.loads((out / MANIFEST).read_text())["files"]
        assert {n for n in now if n in set(OLD) | set(NEW)} <= set(claimed), f"unclaimed files after {k} renames"
        publish(NEW, out, stage="generate")  # the next run: takes the lock, removes the leftovers, completes
        assert temporaries(out) == []
        assert {n: h for n, h in snapshot(out).items() if n != MANIFEST} == {
            **new, "mine.txt": hashlib.sha256(b"the user's\n").hexdigest()}


def test_a_held_lock_refuses_a_second_writer(tmp_path):
    import fcntl

    from omr_codegen.fsutil import BusyError

    out = tmp_path / "out"
    publish(OLD, out, stage="generate")
    fd = os.open(out, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        before = snapshot(out)
        with pytest.raises(BusyError) as info:
            publish(NEW, out, stage="generate", option="--out")
        assert "--out" in info.value.line() and "lock" in info.value.line()
        assert snapshot(out) == before
    finally:
        os.close(fd)
    publish(NEW, out, stage="generate")


# --------------------------------------------------------------------- real processes

def robot_file(tmp_path: Path, L_0: float) -> Path:
    from omr_codegen.spec import load_robot

    robot = dataclasses.replace(load_robot(), L_0=L_0)
    path = tmp_path / f"robot_{L_0}.toml"
    path.write_text("".join(f"{k} = {v!r}\n" for k, v in robot.as_dict().items()))
    return path


@pytest.fixture(scope="module")
def two_trees(tmp_path_factory):
    """``generate`` for two robots: the per-file digests of each complete tree."""
    tmp = tmp_path_factory.mktemp("trees")
    trees = {}
    start = time.monotonic()
    for L_0 in (0.175, 0.2):
        out = tmp / f"out_{L_0}"
        subprocess.run([sys.executable, "-m", "omr_codegen", "generate", "--robot", str(robot_file(tmp, L_0)),
                        "--out", str(out)], check=True, capture_output=True, timeout=600)
        trees[L_0] = {k: v for k, v in snapshot(out).items() if k != MANIFEST}
    assert trees[0.175].keys() & trees[0.2].keys() and trees[0.175] != trees[0.2]  # the FMU directories differ
    return tmp, trees, (time.monotonic() - start) / 2


@pytest.mark.slow
@pytest.mark.parametrize("sig, fraction", [(signal.SIGTERM, 0.9), (signal.SIGKILL, 0.97)],
                         ids=["SIGTERM", "SIGKILL"])
def test_a_signal_at_any_moment_leaves_each_file_old_or_new(two_trees, tmp_path, sig, fraction):
    """A real signal to a real run, late in it (about where it publishes; the exact
    moment varies with the machine's load, and the invariant must hold for any)."""
    tmp, trees, full = two_trees
    out = tmp_path / "out"
    base = [sys.executable, "-m", "omr_codegen", "generate", "--out", str(out), "--robot"]
    subprocess.run([*base, str(robot_file(tmp, 0.175))], check=True, capture_output=True, timeout=600)
    (out / "notes.txt").write_text("the user's notes\n")
    argv = [*base, str(robot_file(tmp, 0.2))]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(full * fraction)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=600)
    if sig != signal.SIGKILL:
        # 130: interrupted inside main; 0: finished first; -SIGTERM: the signal came
        # before main installed its handler or after it finished (interpreter start
        # or exit), where dying is right: nothing is being written then.
        assert proc.returncode in (0, 130, -signal.SIGTERM), err
        assert "Traceback" not in err
        if proc.returncode == 130:
            assert err.strip().splitlines() == ["omr-codegen: interrupted (no output file was left partial)"], err
        assert temporaries(out) == [], f"{sig.name} at {fraction:.0%} left temporaries"
    now = snapshot(out)
    for name in trees[0.175].keys() | trees[0.2].keys():  # old or new: a file only one tree has may be absent
        states = (trees[0.175].get(name), trees[0.2].get(name))
        assert now.get(name) in states, f"{name} partial or lost ({sig.name}, {fraction:.0%})"
    assert (out / "notes.txt").read_text() == "the user's notes\n"
    # Whatever happened, the next run completes and leaves no temporary behind.
    subprocess.run([*base, str(robot_file(tmp, 0.175))], check=True, capture_output=True, timeout=600)
    assert temporaries(out) == []
    assert {k: v for k, v in snapshot(out).items() if k not in (MANIFEST, "notes.txt")} == trees[0.175]
