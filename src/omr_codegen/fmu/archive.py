"""Zip an FMU deterministically: fixed order, fixed dates and modes."""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Mapping


def zip_fmu(source_root: Path, binaries: "Mapping[str, Path] | Path", target: Path) -> None:
    """Zip modelDescription.xml, sources/ and the binaries (``{platform: binary}``, each
    stored as ``binaries/<platform>/<name>``, platforms in sorted order; a single path
    is the linux64 binary), deterministically."""
    if isinstance(binaries, Path):
        binaries = {"linux64": binaries}
    entries = [("modelDescription.xml", source_root / "modelDescription.xml")]
    entries += [(f"sources/{p.name}", p) for p in sorted((source_root / "sources").iterdir())]
    entries += [(f"binaries/{platform}/{binaries[platform].name}", binaries[platform]) for platform in sorted(binaries)]
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as zf:
        for arcname, path in entries:
            info = zipfile.ZipInfo(arcname, date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, path.read_bytes())
