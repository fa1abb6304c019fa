"""Write omr_plant_in.csv and omr_plant_ref.csv: eq. 1 (as printed in the paper)
integrated by SciPy for a piecewise-constant voltage input. Run from the repo root:

    .venv/bin/python tests/data/make_plant_reference.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))

from omr_codegen.spec import load_robot  # noqa: E402
from reference import eq1_rhs  # noqa: E402

STEP = 0.01
DURATION = 2.0


def voltages(t: float) -> list[float]:
    """Piecewise constant over each 10 ms sample: a slow sweep on each motor."""
    k = np.floor(t / STEP + 1e-9) * STEP
    return [10 * np.sin(1.5 * k), -6 * np.cos(2.0 * k), 3.0 + 2 * np.sin(3.0 * k)]


def main() -> None:
    robot = load_robot().as_dict()
    times = np.arange(int(round(DURATION / STEP)) + 1) * STEP
    state = np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    rows = [[0.0, *state]]
    for t in times[:-1]:
        sol = solve_ivp(eq1_rhs(robot, voltages(t)), (t, t + STEP), state, rtol=1e-12, atol=1e-14, method="DOP853")
        state = sol.y[:, -1]
        rows.append([t + STEP, *state])
    header = "time,x,y,theta,vx,vy,omega"
    np.savetxt(HERE / "omr_plant_ref.csv", np.array(rows), delimiter=",", header=header, comments="", fmt="%.12e")
    inputs = [[t, *voltages(t)] for t in times]
    # The input is held over each sample: give the master the value at every sample point,
    # and repeat it just before the next so interpolation reproduces the hold.
    held = []
    for i, row in enumerate(inputs):
        held.append(row)
        if i + 1 < len(inputs):
            held.append([inputs[i + 1][0] - 1e-9, *row[1:]])
    np.savetxt(HERE / "omr_plant_in.csv", np.array(held), delimiter=",", header="time,u1,u2,u3", comments="",
               fmt="%.12e")


if __name__ == "__main__":
    main()
