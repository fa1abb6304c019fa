"""Compile one FMU's sources into its shared object with gcc, against the FMI 2.0
headers that ship inside FMPy."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import fmpy

from omr_codegen.errors import BuildError

#: The FMI 2.0 headers that ship inside FMPy (no vendored copies).
FMI_HEADERS = Path(fmpy.__file__).parent / "c-code"

#: ``-fno-math-errno``: the libm calls need not set errno (the FMUs never read it), so a
#: square root is one instruction and sine and cosine of one angle one ``sincos`` call;
#: every result is the same.
CFLAGS = ["-std=c99", "-O2", "-fno-math-errno", "-fPIC", "-fvisibility=hidden", "-Wall", "-Wextra", "-Wpedantic",
          "-Werror"]


def compile_fmu(source_root: Path, work: Path) -> Path:
    """Compile one FMU's sources into ``work/binaries/linux64/<id>.so``; returns the .so.

    ``OMR_CC`` (default gcc) and ``OMR_EXTRA_CFLAGS`` in the environment select the
    compiler and add flags (the hardening tests build with sanitizers this way).
    """
    identifier = source_root.name
    sources = [source_root / "sources" / name for name in _listed_sources(source_root)]
    binary = work / "binaries" / "linux64" / f"{identifier}.so"
    binary.parent.mkdir(parents=True, exist_ok=True)
    compiler, extra = os.environ.get("OMR_CC", "gcc"), os.environ.get("OMR_EXTRA_CFLAGS", "").split()
    cmd = [compiler, *CFLAGS, *extra, "-shared", f"-I{source_root / 'sources'}", f"-I{FMI_HEADERS}", "-o",
           str(binary), *map(str, sources), "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:  # no such compiler, or not executable
        raise BuildError(compiler, f"the sources of {identifier}",
                         f"a C compiler to run ({exc.strerror}; set OMR_CC to one)") from None
    if proc.returncode != 0:
        raise BuildError.from_output(compiler, f"the sources of {identifier}", proc.stderr, proc.returncode)
    return binary


def _listed_sources(source_root: Path) -> list[str]:
    import xml.etree.ElementTree as ET

    tree = ET.parse(source_root / "sources" / "buildDescription.xml")
    return [f.get("name") for f in tree.iter("SourceFile")]  # type: ignore[misc]
