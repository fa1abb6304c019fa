"""Print the figures the hardening tests wrote to build/hardening/*.json."""

from __future__ import annotations

import json
import sys
from pathlib import Path

root = Path(__file__).resolve().parents[1] / "build" / "hardening"
if not root.is_dir():
    sys.exit("no figures: run the hardening tests first")
for path in sorted(root.glob("*.json")):
    data = json.loads(path.read_text())
    print(f"{path.stem:<28} " + ", ".join(f"{k}={v}" for k, v in data.items() if not isinstance(v, list)))
