"""Write omr_plant_circle_ref.csv and omr_plant_circle_eq1_ref.csv: the built-in robot's
plant FMU over the circle scenario's 30 s, with its Coulomb friction and rolling
resistance (the first file) and with both off (eq. 1 alone, the second), and a payload
added mid-step, driven open loop by ``reference.circle_drive`` held over 10-ms steps;
its pose and velocity every 0.5 s, to the last bit (``repr``).

The checked-in files were made by the plant of commit 355a38f, before the substep was
made cheaper (issue 18): test_fmu.py holds every later plant to them within 1e-12, so
rewriting them is a decision, not a routine. Run from the repo root:

    .venv/bin/python tests/data/make_plant_circle_reference.py [PLANT.fmu]

(without an FMU, the current code's plant is built in a temporary directory).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))

from omr_codegen.native_master import NativeSlave, replay  # noqa: E402
from omr_codegen.scenarios import load_scenario  # noqa: E402
from reference import circle_drive  # noqa: E402

STEP = 0.01
EVERY = 50  # steps between recorded rows (0.5 s)
OUT = ["x", "y", "theta", "vx", "vy", "omega"]
#: A payload added between two communication points (the plant splits that step).
PAYLOAD = {"payload_mass": 5.0, "payload_inertia": 0.05, "payload_time": 12.345}


#: The reference file of each case: the circle's effects on (True) or off (False).
FILES = {True: "omr_plant_circle_ref.csv", False: "omr_plant_circle_eq1_ref.csv"}


def parameters(effects: bool = True) -> dict[str, float]:
    """The plant's parameters of the run: the circle's initial posture and effects (or
    ``effects`` False: the effects' scales 0), the payload."""
    off = {} if effects else {"tau_coulomb": 0.0, "c_roll": 0.0}
    return {**load_scenario("circle").plant_parameters(payload=False), **PAYLOAD, **off}


def voltages() -> np.ndarray:
    """The held voltages of every step, n x 3."""
    n = int(round(load_scenario("circle").duration / STEP))
    return np.array([circle_drive(k * STEP) for k in range(n)])


def run(fmu: Path, effects: bool = True) -> np.ndarray:
    """The recorded rows (time and OUT) of ``fmu`` on this run, with the effects or without."""
    with NativeSlave(fmu) as plant:
        y = replay(plant, voltages(), STEP, OUT, parameters(effects))
    times = np.arange(len(y)) * STEP
    return np.column_stack([times, y])[::EVERY]


def write(fmu: Path) -> None:
    for effects, name in FILES.items():
        rows = run(fmu, effects)
        lines = [",".join(["time", *OUT])] + [",".join(repr(float(v)) for v in row) for row in rows]
        (HERE / name).write_text("\n".join(lines) + "\n")


def main() -> None:
    if len(sys.argv) > 1:
        write(Path(sys.argv[1]))
        return
    from omr_codegen.pipeline import compile_fmus_for
    from omr_codegen.spec import load_controller, load_robot

    with tempfile.TemporaryDirectory() as tmp:
        write(compile_fmus_for(load_robot(), load_controller(), Path(tmp), only=("omr_plant",))["omr_plant"])


if __name__ == "__main__":
    main()
