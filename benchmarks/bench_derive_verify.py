"""Cold wall time of `derive` + `verify` (issue 2: target < 10 s on 2 cores).

Each run is a fresh interpreter (cold: no cache, imports included). The baseline,
measured in the same run, is a fresh interpreter that only imports SymPy: the
floor any SymPy-based derivation pays. Prints the medians and their ratio.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

REPEATS = 3
TARGET_S = 10.0


def wall(argv: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> int:
    py = sys.executable
    pipeline = [py, "-c", "from omr_codegen.cli import main; import sys; "
                "sys.exit(main(['derive']) or main(['verify']))"]
    baseline = [py, "-c", "import sympy"]
    runs = [wall(pipeline) for _ in range(REPEATS)]
    base = [wall(baseline) for _ in range(REPEATS)]
    t, b = statistics.median(runs), statistics.median(base)
    print(f"derive + verify, cold : {t:6.2f} s (median of {REPEATS}; target < {TARGET_S:.0f} s)")
    print(f"baseline import sympy : {b:6.2f} s")
    print(f"ratio                 : {t / b:6.1f} x the SymPy import floor")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
