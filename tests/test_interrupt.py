"""Nothing lost (issue 6): SIGINT or SIGTERM in the middle of `generate`, `fmu` or
`report` leaves the previous output intact and no partial files in its place."""

from __future__ import annotations

import hashlib
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def snapshot(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def staging(parent: Path, name: str) -> list[Path]:
    return [p for p in parent.iterdir() if p.name.startswith(f".{name}.")]


@pytest.mark.parametrize("verb", ["generate", "fmu", "report"])
def test_interrupt_mid_write_leaves_previous_output(tmp_path, verb):
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "omr_codegen", verb, "--out", str(out)]
    subprocess.run(argv, cwd=tmp_path, check=True, capture_output=True, timeout=600)
    before = snapshot(out)
    assert before
    for sig in (signal.SIGINT, signal.SIGTERM):
        proc = subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 120
        while not staging(tmp_path, "out") and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        assert proc.poll() is None, f"{verb} finished before it could be interrupted"
        time.sleep(0.05)  # let it write into the staging tree
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 130, err
        assert "interrupted" in err and "Traceback" not in err
        assert snapshot(out) == before, f"{verb}: {sig.name} changed the previous output"
        assert staging(tmp_path, "out") == [], f"{verb}: {sig.name} left partial files"
