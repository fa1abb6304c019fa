"""Cold wall time of `derive` + `verify` (issues 2, 10 and 18: target < 10 s on 2 cores),
for the paper's robot, the two built-in four-wheel robots, and three layouts whose
angles have no radical form: the paper's layout rotated by 3.7 degrees, a five-wheel
robot with every wheel heading 40 degrees off its position angle, and an irregular
three-wheel robot at 33.7, 160 and 281.3 degrees (one with 12.5-degree rollers).

Each run is a fresh interpreter with an empty cache of its own (``OMR_CODEGEN_CACHE``
pointed at a new temporary directory: cold, imports included; without it the second
and third repeats would read the user's cache and measure a hit). The baseline,
measured in the same run, is a fresh interpreter that only imports SymPy: the
floor any SymPy-based derivation pays. Prints the medians, their ratio to that
floor, and the CPU time of the run (user + system of the child: on a shared
machine the wall time also counts other people's work).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPEATS = 3
TARGET_S = 10.0

DATA = Path(__file__).resolve().parents[1] / "src" / "omr_codegen" / "data"
EXAMPLES = DATA / "examples"


def wall(argv: list[str]) -> tuple[float, float]:
    """(wall seconds, child CPU seconds) of one run of ``argv``, with an empty cache."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "OMR_CODEGEN_CACHE": cache}
        before = os.times()
        start = time.perf_counter()
        subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, env=env)
        elapsed = time.perf_counter() - start
        after = os.times()
    return elapsed, (after.children_user - before.children_user) + (after.children_system - before.children_system)


def _paper_parameters() -> str:
    """The paper robot's parameter lines (robot.toml less L_0 and comments)."""
    lines = [line.split("#")[0].rstrip() for line in (DATA / "robot.toml").read_text().splitlines()]
    return "\n".join(line for line in lines if line.strip() and not line.startswith("L_0")) + "\n"


def _wheel(angle: float, distance: float, heading: float, roller: float = 0.0) -> str:
    return (f"\n[[wheel]]\nangle_deg = {angle:g}\ndistance = {distance:g}\nheading_deg = {heading % 360:g}\n"
            f"roller_deg = {roller:g}\n")


def layouts(directory: Path) -> dict[str, Path]:
    """The robot files without a radical form, written into ``directory``."""
    head = _paper_parameters()
    files = {
        "paper rotated 3.7 deg": "".join(_wheel(round(a + 3.7, 1), 0.192, round(a + 93.7, 1)) for a in (30, 150, 270)),
        "five wheels, 40 deg heading": "".join(_wheel(a, 0.2, a + 40) for a in (0, 72, 144, 216, 288)),
        "three at 33.7/160/281.3 deg": _wheel(33.7, 0.1, 123.7) + _wheel(160, 0.13, 250, 12.5) + _wheel(281.3, 0.095, 11.3),
    }
    out = {}
    for i, (name, wheels) in enumerate(files.items()):
        path = directory / f"robot{i}.toml"
        path.write_text(head + wheels)
        out[name] = path
    return out


def main() -> int:
    py = sys.executable
    runs = [wall([py, "-c", "import sympy"]) for _ in range(REPEATS)]
    base, base_cpu = statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)
    with tempfile.TemporaryDirectory() as tmp:
        robots = {"paper (3 wheels)": [], "ssl (4 omni, asymmetric)": ["--robot", str(EXAMPLES / "ssl.toml")],
                  "mecanum (4 mecanum)": ["--robot", str(EXAMPLES / "mecanum.toml")]}
        robots.update({name: ["--robot", str(path)] for name, path in layouts(Path(tmp)).items()})
        for name, robot in robots.items():
            pipeline = [py, "-c", "from omr_codegen.cli import main; import sys; "
                        f"sys.exit(main(['derive', *{robot!r}]) or main(['verify', *{robot!r}]))"]
            runs = [wall(pipeline) for _ in range(REPEATS)]
            t, cpu = statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)
            print(f"derive + verify, cold, {name:<28}: {t:6.2f} s (median of {REPEATS}; target < {TARGET_S:.0f} s; "
                  f"{t / base:.1f}x the SymPy import floor; CPU {cpu:.2f} s, {cpu / base_cpu:.1f}x the floor's)")
    print(f"baseline import sympy{'':<30}: {base:6.2f} s (CPU {base_cpu:.2f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
