"""Compile generated C into shared libraries for ctypes, with the strict flags."""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
from pathlib import Path

STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror"]


def compile_shared(sources: list[Path], out: Path, compiler: str | None = None, flags: list[str] | None = None,
                   include: list[Path] | None = None) -> Path:
    """Compile ``sources`` into the shared library ``out``; raises on any warning.

    ``OMR_CC`` and ``OMR_EXTRA_CFLAGS`` in the environment pick the default compiler
    and add flags (sanitizer builds)."""
    compiler = compiler or os.environ.get("OMR_CC", "gcc")
    extra = os.environ.get("OMR_EXTRA_CFLAGS", "").split()
    cmd = [compiler, *(flags or STRICT), *extra, "-shared", "-fPIC", "-o", str(out), *map(str, sources), "-lm"]
    for inc in include or []:
        cmd.insert(1, f"-I{inc}")
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    return out


def have(tool: str) -> bool:
    return shutil.which(tool) is not None


def load(path: Path) -> ctypes.CDLL:
    return ctypes.CDLL(str(path))
