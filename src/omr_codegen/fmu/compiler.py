"""Compile one FMU's sources into its binary for each FMI platform, against the FMI 2.0
headers that ship inside FMPy: ``linux64`` with gcc, ``win64`` with mingw-w64
(``x86_64-w64-mingw32-gcc``, Debian's gcc-mingw-w64-x86-64)."""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import fmpy

from omr_codegen.errors import BuildError

#: The FMI 2.0 headers that ship inside FMPy (no vendored copies).
FMI_HEADERS = Path(fmpy.__file__).parent / "c-code"

#: The flags of every platform. ``-fno-math-errno``: the libm calls need not set errno
#: (the FMUs never read it), so a square root is one instruction and sine and cosine of
#: one angle one ``sincos`` call; every result is the same.
CFLAGS = ["-std=c99", "-O2", "-fno-math-errno", "-Wall", "-Wextra", "-Wpedantic", "-Werror"]


@dataclass(frozen=True)
class Platform:
    """How an FMU's binary for one FMI platform is built: the compiler (``compiler_env``
    in the environment, else ``compiler``), its extra flags, the binary's extension."""

    name: str
    compiler_env: str
    compiler: str
    extension: str
    flags: tuple[str, ...]
    libraries: tuple[str, ...] = ()

    def command(self) -> str:
        """The compiler this platform is built with."""
        return os.environ.get(self.compiler_env, self.compiler)

    def available(self) -> bool:
        """Is its compiler installed?"""
        return shutil.which(self.command()) is not None


#: The FMI platforms an FMU carries binaries for. The win64 DLL is linked without a
#: time stamp, at the default image base (not one hashed from the output path) and
#: stripped, so that it is byte-identical however often and wherever it is built; it
#: imports KERNEL32 and msvcrt only.
PLATFORMS = {
    "linux64": Platform("linux64", "OMR_CC", "gcc", ".so", ("-fPIC", "-fvisibility=hidden"), ("-lm",)),
    "win64": Platform("win64", "OMR_MINGW_CC", "x86_64-w64-mingw32-gcc", ".dll",
                      ("-s", "-Wl,--no-insert-timestamp", "-Wl,--disable-auto-image-base")),
}


#: FMI 3.0's names of the platforms (its ``binaries/<platform tuple>/`` folders).
FMI3_PLATFORM_TUPLES = {"linux64": "x86_64-linux", "win64": "x86_64-windows"}


def host_platform() -> str:
    """The FMI platform of this Python (FMPy's name for it: ``linux64``, ``win64``, ...)."""
    return fmpy.platform


def available_platforms() -> tuple[str, ...]:
    """The platforms whose compilers are installed: linux64 always (its compiler's absence
    is reported when it is run), win64 where mingw-w64 is."""
    return ("linux64", *(name for name, p in PLATFORMS.items() if name != "linux64" and p.available()))


def compiler_version(platform: str) -> str:
    """The first line of ``--version`` of ``platform``'s compiler ("" if it cannot run):
    recorded beside the FMUs it built."""
    try:
        proc = subprocess.run([PLATFORMS[platform].command(), "--version"], capture_output=True, text=True)
    except OSError:
        return ""
    return proc.stdout.splitlines()[0] if proc.returncode == 0 and proc.stdout else ""


def compile_fmu(source_root: Path, work: Path, platform: str = "linux64") -> Path:
    """Compile one FMU's sources into ``work/binaries/<platform>/<id><extension>``;
    returns the binary.

    ``OMR_CC`` (default gcc) or ``OMR_MINGW_CC`` (default x86_64-w64-mingw32-gcc) and
    ``OMR_EXTRA_CFLAGS`` (linux64 only: the hardening tests build with sanitizers this
    way) in the environment select the compiler and add flags. Raises
    :class:`BuildError` if the compiler is missing or fails.
    """
    spec = PLATFORMS[platform]
    identifier = source_root.name
    sources = [source_root / "sources" / name for name in _listed_sources(source_root)]
    binary = work / "binaries" / platform / f"{identifier}{spec.extension}"
    binary.parent.mkdir(parents=True, exist_ok=True)
    compiler = spec.command()
    extra = os.environ.get("OMR_EXTRA_CFLAGS", "").split() if platform == "linux64" else []
    cmd = [compiler, *CFLAGS, *spec.flags, *extra, "-shared", f"-I{source_root / 'sources'}", f"-I{FMI_HEADERS}",
           "-o", str(binary), *map(str, sources), *spec.libraries]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:  # no such compiler, or not executable
        raise BuildError(compiler, f"the sources of {identifier}",
                         f"a C compiler to run ({exc.strerror}; set {spec.compiler_env} to one)") from None
    if proc.returncode != 0:
        raise BuildError.from_output(compiler, f"the sources of {identifier}", proc.stderr, proc.returncode)
    return binary


def _listed_sources(source_root: Path) -> list[str]:
    import xml.etree.ElementTree as ET

    tree = ET.parse(source_root / "sources" / "buildDescription.xml")
    return [f.get("name") for f in tree.iter("SourceFile")]  # type: ignore[misc]
