"""Where the plant FMU's substep spends its instructions (issue 18): callgrind counts
every instruction executed inside ``fmi2DoStep`` while the native master replays 10 s
of the circle open loop (``reference.circle_drive``, its Coulomb friction and rolling
resistance on, or off with ``--eq1``) at the 1-ms RK4 substep, and this prints them a
substep, split by function (the substep kernel, libm's sin/cos, the rest).

Run from the repo root (valgrind must be installed; about a minute):

    .venv/bin/python benchmarks/profile_plant.py [--eq1] [PLANT.fmu ...]

Without an FMU it profiles the current code's plant (built in a temporary directory);
given several (e.g. an older commit's plant, built there), each, in the same run.
Instruction counts are not times (a division or a square root costs 10-20 cycles, an
add one), but they do not depend on the machine's load.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DURATION = 10.0
STEP = 0.01
H = 1e-3


def child(fmu: Path, effects: bool) -> None:
    """Under valgrind: replay the circle through ``fmu``."""
    sys.path.insert(0, str(ROOT / "tests"))
    import numpy as np

    from omr_codegen.native_master import NativeSlave, replay
    from omr_codegen.scenarios import load_scenario
    from reference import circle_drive

    params = {**load_scenario("circle").plant_parameters(payload=False), "h_max": H}
    if not effects:
        params.update(tau_coulomb=0.0, c_roll=0.0)
    n = int(round(DURATION / STEP))
    with NativeSlave(fmu) as plant:
        replay(plant, np.array([circle_drive(k * STEP) for k in range(n)]), STEP, ["x"], params)


def profile(fmu: Path, effects: bool, work: Path) -> tuple[int, list[tuple[int, str]]]:
    """(instructions inside fmi2DoStep, [(self instructions, function)]) of one replay."""
    out = work / f"callgrind.{fmu.stem}.{os.getpid()}.out"
    subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", "--toggle-collect=fmi2DoStep",
                    sys.executable, __file__, "--child", str(fmu), "on" if effects else "off"],
                   check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    text = subprocess.run(["callgrind_annotate", "--inclusive=no", "--threshold=100", str(out)], check=True,
                          capture_output=True, text=True).stdout
    total = int(re.search(r"^\s*([\d,]+).*PROGRAM TOTALS", text, re.M).group(1).replace(",", ""))
    by_name: dict[str, int] = {}
    for line in text.splitlines():
        m = re.match(r"^\s*([\d,]+)\s+\([\s\d.]+%\)\s+(\S.*)$", line) or re.match(r"^\s*([\d,]+)\s+(\S.*)$", line)
        if m and "PROGRAM TOTALS" not in line and ":" in m.group(2):
            name = m.group(2).split(":", 1)[1].split(" ")[0]  # libm's sincos comes in several files' rows
            by_name[name] = by_name.get(name, 0) + int(m.group(1).replace(",", ""))
    return total, sorted(((count, name) for name, count in by_name.items()), reverse=True)


def main(argv: list[str]) -> int:
    if argv[:1] == ["--child"]:
        child(Path(argv[1]), argv[2] == "on")
        return 0
    effects = "--eq1" not in argv
    fmus = [Path(a) for a in argv if a != "--eq1"]
    substeps = int(round(DURATION / H))
    with tempfile.TemporaryDirectory() as tmp:
        if not fmus:
            from omr_codegen.pipeline import compile_fmus_for
            from omr_codegen.spec import load_controller, load_robot

            fmus = [compile_fmus_for(load_robot(), load_controller(), Path(tmp), only=("omr_plant",))["omr_plant"]]
        case = "with the circle's Coulomb friction and rolling resistance" if effects else "eq. 1 alone"
        print(f"callgrind, plant FMU, {DURATION:.0f} s of the circle open loop, {case}, "
              f"{substeps:,} RK4 substeps of {H * 1e3:g} ms:")
        for fmu in fmus:
            total, rows = profile(fmu, effects, Path(tmp))
            print(f"  {fmu}: {total / substeps:,.0f} instructions a substep (all of fmi2DoStep)")
            for count, name in rows[:6]:
                print(f"    {count / substeps:8,.0f}  {100 * count / total:5.1f} %  {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
