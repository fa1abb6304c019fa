"""A closed loop in C: the generated POFC (either precision) on the plant kernel.

The co-simulation through FMPy runs the paper's 30 s and 90 s experiments; an hour of
samples (360,000) needs the loop in one C program. This one compiles the generated
``omr_pofc.c`` with the plant's RK4 kernels (:func:`omr_codegen.lower.plant_kernels`, the
same kernels the plant FMU runs, 10 substeps of 1 ms per sample; always the kernel with
the unmodeled effects, which with them off gives the same numbers as the FMU's eq. 1 kernel) and records, per
sample, exactly what the controller saw and returned, so the ARM build can replay it.
"""

from __future__ import annotations

import math
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from omr_codegen.emit import kernel_header
from omr_codegen.lower import plant_kernels, plant_parameters, plant_rk4, plant_start_values, plant_state_size
from omr_codegen.model import derive
from omr_codegen.scenarios import Scenario
from omr_codegen.spec import ControllerSpec, RobotSpec

PROGRAM = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "omr_plant_constants.h"
#include "omr_plant_inputs.h"
#include "omr_plant_kernel.h"
#include "omr_pofc.h"

static double wrap(double a) {
    double r = remainder(a, 2.0 * M_PI);
    return r <= -M_PI ? r + 2.0 * M_PI : r;
}

int main(int argc, char **argv) {
    FILE *in = fopen(argv[1], "rb"), *out = fopen(argv[2], "wb"), *obs = fopen(argv[3], "wb");
    long n, k, stride;
    int s, substeps, wrap_inputs;
    double p[%(np)d], x[%(nx)d], h, flag = 0.0;
    double *q_d;
    double c[omr_plant_constants_LEN_c], held[omr_plant_inputs_LEN_d];
    omr_pofc ctl;
    if (!in || !out || !obs || fread(&n, sizeof n, 1, in) != 1 || fread(&stride, sizeof stride, 1, in) != 1 ||
        fread(&substeps, sizeof substeps, 1, in) != 1 || fread(&wrap_inputs, sizeof wrap_inputs, 1, in) != 1 ||
        fread(&h, sizeof h, 1, in) != 1 || fread(p, sizeof p, 1, in) != 1 || fread(x, sizeof x, 1, in) != 1) {
        return 2;
    }
    q_d = malloc(sizeof(double) * 3 * (size_t)n);
    if (!q_d || fread(q_d, sizeof(double), 3 * (size_t)n, in) != 3 * (size_t)n) {
        return 2;
    }
    {
        const double *arg[omr_plant_constants_SZ_ARG];
        double *res[omr_plant_constants_SZ_RES], w[omr_plant_constants_SZ_W + 1];
        int iw[omr_plant_constants_SZ_IW + 1];
        arg[0] = p; arg[1] = &flag; arg[2] = &h;
        res[0] = c;
        omr_plant_constants(arg, res, iw, w, 0);
    }
    omr_pofc_init(&ctl);
    for (k = 0; k < n; ++k) {
        omr_real q[3], qd[3], u[3];
        double ud[3], rec[15];
        int i, status;
        for (i = 0; i < 3; ++i) {
            int angle = wrap_inputs && i == 2;
            q[i] = (omr_real)(angle ? wrap(x[i]) : x[i]);
            qd[i] = (omr_real)(angle ? wrap(q_d[3 * k + i]) : q_d[3 * k + i]);
        }
        if (k %% stride == 0) {
            double xh[OMR_POFC_NX];
            for (i = 0; i < OMR_POFC_NX; ++i) {
                xh[i] = (double)ctl.xhat[i];
            }
            fwrite(xh, sizeof xh, 1, obs);
        }
        status = omr_pofc_step(&ctl, q, qd, u);
        if (status != OMR_OK) {
            return 3;
        }
        for (i = 0; i < 3; ++i) {
            rec[i] = (double)q[i];
            rec[3 + i] = (double)qd[i];
            rec[6 + i] = ud[i] = (double)u[i];
        }
        for (i = 0; i < 6; ++i) {
            rec[9 + i] = x[i];
        }
        fwrite(rec, sizeof rec, 1, out);
        {
            const double *arg[omr_plant_inputs_SZ_ARG];
            double *res[omr_plant_inputs_SZ_RES], w[omr_plant_inputs_SZ_W + 1];
            int iw[omr_plant_inputs_SZ_IW + 1];
            arg[0] = ud; arg[1] = c;
            res[0] = held;
            omr_plant_inputs(arg, res, iw, w, 0);
        }
        for (s = 0; s < substeps; ++s) {
            const double *arg[omr_plant_kernel_SZ_ARG];
            double *res[omr_plant_kernel_SZ_RES], x_next[%(nx)d], w[omr_plant_kernel_SZ_W + 1];
            int iw[omr_plant_kernel_SZ_IW + 1];
            arg[0] = x; arg[1] = held;
            res[0] = x_next;
            omr_plant_kernel(arg, res, iw, w, 0);
            for (i = 0; i < %(nx)d; ++i) {
                x[i] = x_next[i];
            }
        }
    }
    fclose(out);
    fclose(obs);
    return 0;
}
"""


@dataclass(frozen=True)
class Record:
    """One closed-loop run, per sample ``k``: the pose and reference the controller was
    given (``q``, ``q_d``, as its ``omr_real``), its command ``u``, the plant state ``x``
    (pose and world-frame velocity, double) and the reference's derivatives; the
    observer state every ``stride`` samples (``xhat``) and the sample time."""

    q: np.ndarray
    q_d: np.ndarray
    u: np.ndarray
    x: np.ndarray
    dq_d: np.ndarray
    ddq_d: np.ndarray
    xhat: np.ndarray
    stride: int
    T_s: float


def plant_vector(robot: RobotSpec, controller: ControllerSpec, scenario: Scenario) -> list[float]:
    """The plant kernel's parameters (:func:`~omr_codegen.lower.plant_parameters`) for a scenario without payload."""
    values = {**plant_start_values(robot), "tau_coulomb": 0.0, "omega_coulomb": 1.0, "c_roll": 0.0, "v_roll": 1e-3,
              "payload_mass": 0.0, "payload_inertia": 0.0, "u_max": controller.u_max, "u_deadband": 0.0,
              "drive_gain": 1.0, **scenario.plant}
    return [float(values[name]) for name in plant_parameters(robot.wheel_count)]


def build(controller_dir: Path, work: Path) -> Path:
    """Compile the closed-loop program against the generated controller in ``controller_dir``."""
    work.mkdir(parents=True, exist_ok=True)
    kernels = plant_kernels(plant_rk4(derive()))
    for kernel in (kernels.constants, kernels.inputs, kernels.step):
        (work / f"{kernel.name()}.h").write_text(kernel_header(kernel, "closed-loop test"))
    (work / "closed_loop.c").write_text(PROGRAM % {"np": len(plant_parameters(3)), "nx": plant_state_size(3)})  # the paper robot
    exe = work / "closed_loop"
    cmd = ["gcc", "-std=c99", "-D_DEFAULT_SOURCE", "-O2", "-Wall", "-Wextra", "-Wno-unused-parameter", "-Werror", f"-I{work}",
           f"-I{controller_dir}", str(work / "closed_loop.c"), str(controller_dir / "omr_pofc.c"), "-o", str(exe),
           "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    return exe


def run(exe: Path, robot: RobotSpec, controller: ControllerSpec, scenario: Scenario, duration: float,
        work: Path, wrap_inputs: bool = True, stride: int = 100) -> Record:
    """Run ``exe`` (from :func:`build`) for ``duration`` seconds of ``scenario``; the
    angles given to the controller are wrapped to (-pi, pi] first if ``wrap_inputs``
    (as firmware keeping its heading in range would)."""
    n = int(round(duration / controller.T_s))
    h_max = 1e-3
    substeps = int(math.ceil(controller.T_s / h_max - 1e-9))
    t = np.arange(n) * controller.T_s
    q_d, dq_d, ddq_d = scenario.reference(t)
    x0 = [scenario.initial["x0"], scenario.initial["y0"], scenario.initial["theta0"]]
    x0 += [0.0] * (plant_state_size(3) - 3)  # at rest, shaft angles 0
    blob = (np.array([n, stride], dtype=np.int64).tobytes() + np.array([substeps, int(wrap_inputs)],
                                                                      dtype=np.int32).tobytes()
            + np.array([controller.T_s / substeps, *plant_vector(robot, controller, scenario), *x0]).tobytes()
            + np.ascontiguousarray(q_d.T, dtype=np.float64).tobytes())
    (work / "in.bin").write_bytes(blob)
    proc = subprocess.run([str(exe), str(work / "in.bin"), str(work / "out.bin"), str(work / "obs.bin")],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise AssertionError(f"closed loop failed with status {proc.returncode}: {proc.stderr}")
    rec = np.fromfile(work / "out.bin", dtype=np.float64).reshape(n, 15)
    xhat = np.fromfile(work / "obs.bin", dtype=np.float64).reshape(-1, (controller.pofc.order + 2) * 3)
    return Record(rec[:, 0:3], rec[:, 3:6], rec[:, 6:9], rec[:, 9:15], dq_d.T, ddq_d.T, xhat, stride,
                  controller.T_s)
