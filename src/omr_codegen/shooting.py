"""Output error by multiple shooting on the plant kernel: the refinement stage of
:func:`omr_codegen.identify.identify` (issue 21).

The model fitted is the model simulated: the predictions come from the plant FMU's own
CasADi kernels (:func:`omr_codegen.lower.plant_kernels` of :func:`~omr_codegen.lower.plant_rk4`),
integrated with the FMU's substep rule (RK4 substeps of at most
:data:`omr_codegen.scenarios.H_MAX`, the voltages held over a sample), the robot's
parameters fed through the kernel's ``p`` input (:func:`~omr_codegen.lower.plant_parameters`),
and the derivatives exact (CasADi's forward mode through every substep).

- **Shooting segments.** The fitted part of the log is cut into segments of
  :data:`SEGMENT_SECONDS` (0.5 s: 50 samples at 100 Hz). Each starts from its own
  initial state, a nuisance unknown set first from the measurement (the body twist
  from centred differences of the angles, the angles themselves, the pose when the log
  has one) and then fitted with the rest: a measured start put in as if exact would carry
  the encoders' difference noise into every prediction of its segment (an errors-in-
  variables bias). Over 0.5 s nothing drifts (the robot's D/M is 10-47 1/s), so a poor
  start cannot run away, and a 60-s log is ~100 short, well-conditioned problems that
  share the robot. The kernel's pose is started at zero when the log has none (eq. 1
  turns with the body: the motor angles do not depend on where the robot is).
- **Residuals.** The motor angles (rad) at every sample, each segment's start included,
  and the external pose when the log has ``x, y, theta`` (x and y in m, theta in rad; it
  fixes the metre scale and so r/n, which the angles give only through the Coriolis
  term). Each channel group (angles; x and y; theta) is weighted by the inverse of its
  residuals' spread, estimated from the fit itself (one refit when it moved).
- **Solver.** Levenberg-Marquardt on the Gauss-Newton normal equations, the segments'
  initial states eliminated block by block (a Schur complement: a 60-s log has ~600
  local unknowns and at most 7 shared ones, so each step is a 7x7 solve and ~100 tiny
  ones), the Jacobians exact: each RK4 substep carries the state's derivatives with
  respect to the segment's start and the combinations (CasADi's forward mode on the SX
  kernel), compiled to C once (:func:`_compiled_sensitivities`, a product of the cache;
  about 15 times faster than CasADi's virtual machine, which :class:`Kernel` keeps as the
  alternative with ``compiled=False``).
- **Covariance.** The residuals are not white: a motor's quantisation error is
  correlated in time while it turns slowly, and anything the model misses (voltage
  ripple, an encoder's eccentricity) is correlated within a segment. The covariance of
  the shared unknowns is therefore the cluster-robust sandwich ``H^-1 S H^-1``, ``H``
  the Gauss-Newton matrix of the shared unknowns with the initial states profiled out
  and ``S`` the sum over segments of each segment's score outer product (segments are
  nearly independent: each carries its own start), with the small-sample factor
  ``G/(G-1) N/(N-P)``. The plain ``H^-1`` (the Fisher information's inverse, the
  residuals' spread in the weights) is returned beside it: the practical
  identifiability of each unknown in the log at hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import casadi as ca
import numpy as np

from omr_codegen.errors import ConfigError

__all__ = ["GLOBALS", "SEGMENT_SECONDS", "Kernel", "build_kernel", "substeps_for", "ShootingFit", "fit", "bootstrap",
           "simulate_angles"]

#: The shared unknowns of the fit, in order: eq. 1's combinations (identify.COMBINATIONS),
#: the Coulomb torque per unit of the scale ``tau_coulomb/p2`` (V m) and the rolling
#: resistance per unit of it, ``c_roll m/p2`` (the normal load is ``m g / N``; what the
#: motion shows is the force, so ``c_roll`` alone is known only as far as m/p2 is).
GLOBALS = ("m/p2", "I_v/p2", "p0/p2", "p1/p2", "r/n", "tau_coulomb/p2", "c_roll*m/p2")

#: The length of a shooting segment, s.
SEGMENT_SECONDS = 0.5

#: At most this many Levenberg-Marquardt steps (a fit from the equation-error start
#: takes 3-6).
MAX_ITERATIONS = 40

#: A channel group's weight is re-estimated, and the fit repeated, when its residuals'
#: spread moved by more than this factor.
REWEIGHT = 1.2


#: How the sensitivity kernels are compiled (:func:`_compiled_sensitivities`): -O1 is the
#: cheapest build (about 10 s for the two kernels) that runs them at native speed; the
#: flags change no result beyond rounding (no fast-math).
SENSITIVITY_CFLAGS = ["-O1", "-fPIC", "-shared"]


@dataclass(frozen=True)
class Kernel:
    """The plant kernel the fit integrates, for one robot layout and sample step.

    ``sample(x[6+N], u[N], c[NC]) -> x_next``: one log sample of ``substeps`` RK4
    substeps (:attr:`~omr_codegen.lower.PlantKernels.step`, the voltages' part
    :attr:`~omr_codegen.lower.PlantKernels.inputs` once); ``constants(p, payload_on, h)``
    the kernel's parametric part; ``parameters(theta[7]) -> p[NP]`` the plant's parameter
    vector at the combinations ``theta`` (:data:`GLOBALS`), the invisible parameters at
    ``held``'s values (any values give the same motion: only the combinations enter);
    ``count`` the motors, ``T_s`` the sample step, ``h`` the substep (s); ``kernels``
    the plant's :class:`~omr_codegen.lower.PlantKernels`; ``compiled`` whether the
    Jacobians come from the sensitivity kernels compiled to C (:func:`_compiled_sensitivities`)
    or from CasADi's virtual machine (the same numbers to rounding, about 15 times slower).
    """

    sample: ca.Function
    constants: ca.Function
    parameters: ca.Function
    count: int
    T_s: float
    substeps: int
    h: float
    held: dict[str, float]
    kernels: Any = None
    compiled: bool = False


def substeps_for(T_s: float) -> int:
    """The plant FMU's substep count for a communication step ``T_s``: RK4 substeps of at
    most :data:`omr_codegen.scenarios.H_MAX` (``ceil(T_s / h_max)``, as ``model_plant.c``)."""
    from omr_codegen.scenarios import H_MAX

    return max(1, int(math.ceil(T_s / H_MAX - 1e-9)))


def build_kernel(model, nominal, T_s: float, smoothing: Mapping[str, float], kernels=None,
                 compiled: bool = False) -> Kernel:
    """The fit's :class:`Kernel` for ``nominal``'s layout (derived as ``model``) at the
    sample step ``T_s`` (s), the Coulomb and rolling smoothing constants ``smoothing``
    (``omega_coulomb``, ``v_roll``) held. ``kernels`` are the plant's
    :class:`~omr_codegen.lower.PlantKernels` when the caller has them (built here from
    :func:`~omr_codegen.lower.plant_rk4` otherwise). The parameters that no log of u and
    phi can see (``k_t, R_a, k_b, n``, ``drive_gain``) are put in at the nominal's values.
    With ``compiled`` the fit's Jacobians come from the sensitivity kernels compiled to C
    (:func:`_compiled_sensitivities`, built once and kept in the cache)."""
    from omr_codegen.lower import plant_kernels, plant_parameters, plant_rk4, plant_start_values, plant_state_size

    count = nominal.wheel_count
    kernels = plant_kernels(plant_rk4(model)) if kernels is None else kernels
    substeps = substeps_for(T_s)
    h = T_s / substeps
    nx = plant_state_size(count)
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", count)
    c = ca.SX.sym("c", kernels.constants.size1_out(0))
    d = kernels.inputs(u, c)
    x_next = x
    for _ in range(substeps):
        x_next = kernels.step(x_next, d)
    sample = ca.Function("omr_identify_sample", [x, u, c], [x_next], ["x", "u", "c"], ["x_next"])

    base = plant_start_values(nominal)
    base.update(tau_coulomb=0.0, omega_coulomb=float(smoothing["omega_coulomb"]), c_roll=0.0,
                v_roll=float(smoothing["v_roll"]), payload_mass=0.0, payload_inertia=0.0,
                u_max=1e9, u_deadband=0.0, drive_gain=1.0)
    held = {k: float(base[k]) for k in ("k_t", "R_a", "k_b", "n")}
    theta = ca.SX.sym("theta", len(GLOBALS))
    th = dict(zip(GLOBALS, ca.vertsplit(theta)))
    s = th["r/n"]
    n, k_t, R_a, k_b = held["n"], held["k_t"], held["R_a"], held["k_b"]
    p2 = k_t / (s * R_a)  # n k_t / (r R_a) with r = s n
    values: dict[str, Any] = dict(base)
    values.update(m=th["m/p2"] * p2, I_v=th["I_v/p2"] * p2, I_0=th["p0/p2"] * p2 * s**2,
                  b_0=th["p1/p2"] * p2 * s**2 - k_t * k_b / R_a, r=s * n,
                  tau_coulomb=th["tau_coulomb/p2"] * p2, c_roll=th["c_roll*m/p2"] / th["m/p2"])
    p = ca.vertcat(*[values[k] for k in plant_parameters(count)])
    parameters = ca.Function("omr_identify_parameters", [theta], [p], ["theta"], ["p"])
    return Kernel(sample=sample, constants=kernels.constants, parameters=parameters, count=count, T_s=T_s,
                  substeps=substeps, h=h, held=held, kernels=kernels, compiled=compiled)


def _sensitivity_kernels(kernels, directions: int) -> tuple[ca.Function, ca.Function]:
    """The plant kernels with forward sensitivities in ``directions`` directions (SX,
    CasADi's forward mode): ``omr_identify_step_sens(x, S, d, Dv) -> (x_next, S_next)``, one
    RK4 substep (:attr:`~omr_codegen.lower.PlantKernels.step`) with ``S = dx/dv`` carried
    along (``Dv = dd/dv``), and ``omr_identify_inputs_sens(u, c, Cv) -> (d, Dv)``, the
    voltages' part (:attr:`~omr_codegen.lower.PlantKernels.inputs`) with ``Cv = dc/dv``."""
    nx, nd = kernels.step.size1_in(0), kernels.step.size1_in(1)
    nc, count = kernels.constants.size1_out(0), kernels.inputs.size1_in(0)
    x, S = ca.SX.sym("x", nx), ca.SX.sym("S", nx, directions)
    d, Dv = ca.SX.sym("d", nd), ca.SX.sym("Dv", nd, directions)
    x_next = kernels.step(x, d)
    step = ca.Function(f"omr_identify_step_sens{directions}", [x, S, d, Dv],
                       [x_next, ca.jtimes(x_next, ca.vertcat(x, d), ca.vertcat(S, Dv))],
                       ["x", "S", "d", "Dv"], ["x_next", "S_next"])
    u, c, Cv = ca.SX.sym("u", count), ca.SX.sym("c", nc), ca.SX.sym("Cv", nc, directions)
    d_u = kernels.inputs(u, c)
    inputs = ca.Function(f"omr_identify_inputs_sens{directions}", [u, c, Cv], [d_u, ca.jtimes(d_u, c, Cv)],
                         ["u", "c", "Cv"], ["d", "Dv"])
    return step, inputs


_COMPILED: dict[str, tuple[ca.Function, ca.Function]] = {}


def _compiled_sensitivities(kernels, directions: int) -> tuple[ca.Function, ca.Function]:
    """:func:`_sensitivity_kernels` compiled to C (``OMR_CC``, default gcc, with
    :data:`SENSITIVITY_CFLAGS`) and loaded: a product of the cache, its key the generated
    C's digest and the compiler, so a second run (and a second process) loads it. Kept per
    process by that digest. Raises :class:`BuildError` when the compiler fails."""
    import hashlib
    import os
    import shutil
    import subprocess
    from pathlib import Path

    from omr_codegen import cache
    from omr_codegen.errors import BuildError
    from omr_codegen.fsutil import make_scratch

    step, inputs = _sensitivity_kernels(kernels, directions)
    work = make_scratch("sensitivity")
    try:
        gen = ca.CodeGenerator("omr_identify_sens.c", {"with_header": False})
        gen.add(step)
        gen.add(inputs)
        source = gen.dump()
        digest = hashlib.sha256(source.encode()).hexdigest()
        if digest in _COMPILED:
            return _COMPILED[digest]
        (work / "omr_identify_sens.c").write_text(source)
        compiler = os.environ.get("OMR_CC", "gcc")

        def build() -> None:
            proc = subprocess.run([compiler, *SENSITIVITY_CFLAGS, "omr_identify_sens.c", "-o",
                                   "libomr_identify_sens.so", "-lm"], cwd=work, capture_output=True, text=True)
            if proc.returncode != 0:
                raise BuildError.from_output(compiler, "omr_identify_sens.c", proc.stderr or proc.stdout,
                                             proc.returncode)

        try:
            cache.files("identify-sensitivity", {"source": digest, "compiler": cache.compiler_identity(compiler),
                                                 "cflags": SENSITIVITY_CFLAGS},
                        work, build, ["libomr_identify_sens.so"])
        except OSError as exc:
            raise BuildError(compiler, "omr_identify_sens.c", exc.strerror or str(exc)) from None
        library = str(work / "libomr_identify_sens.so")
        loaded = (ca.external(step.name(), library), ca.external(inputs.name(), library))
        _COMPILED[digest] = loaded
        return loaded
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _start_state(kernel: Kernel, z: ca.MX, pose: bool) -> ca.MX:
    """The kernel state at a segment's start from its AD'd local unknowns ``z``: the
    pose and world-frame velocity (``pose``) or the velocity alone with the pose at zero;
    the motor angles start at zero (their offsets are added outside the kernel)."""
    zeros = ca.MX.zeros(kernel.count)
    return ca.vertcat(z, zeros) if pose else ca.vertcat(ca.MX.zeros(3), z, zeros)


def _outputs(kernel: Kernel, pose: bool) -> list[int]:
    """The state rows a segment predicts: the motor angles, then x, y, theta."""
    return list(range(6, 6 + kernel.count)) + ([0, 1, 2] if pose else [])


def _segment_function(kernel: Kernel, length: int, pose: bool, jacobian: bool) -> ca.Function:
    """``(z, U[N, length-1], theta) -> Y[ny, length]`` (and ``J = dvec(Y)/d(z, theta)``):
    one shooting segment's predictions from the start ``z`` (:func:`_start_state`) under the
    held voltages ``U`` at the combinations ``theta``."""
    nz = 6 if pose else 3
    z, th = ca.MX.sym("z", nz), ca.MX.sym("theta", len(GLOBALS))
    U = ca.MX.sym("U", kernel.count, length - 1)
    c = kernel.constants(kernel.parameters(th), 0, kernel.h)
    x0 = _start_state(kernel, z, pose)
    if jacobian and kernel.compiled:
        return _sensitivity_segment(kernel, length, pose, z, th, U, c, x0)
    X = kernel.sample.mapaccum("omr_identify_segment", length - 1)(x0, U, ca.repmat(c, 1, length - 1))
    Y = ca.horzcat(x0, X)[_outputs(kernel, pose), :]
    if not jacobian:
        return ca.Function("omr_identify_predict", [z, U, th], [Y])
    J = ca.jacobian(ca.vec(Y), ca.vertcat(z, th))
    return ca.Function("omr_identify_predict_jac", [z, U, th], [Y, J])


def _sensitivity_segment(kernel: Kernel, length: int, pose: bool, z: ca.MX, th: ca.MX, U: ca.MX, c: ca.MX,
                         x0: ca.MX) -> ca.Function:
    """:func:`_segment_function`'s ``(z, U, theta) -> (Y, J)`` from the compiled
    sensitivity kernels (:func:`_compiled_sensitivities`): the state's derivatives with
    respect to ``(z, theta)`` carried forward through every substep beside the state."""
    nz, nt = z.numel(), th.numel()
    nv = nz + nt
    step, inputs = _compiled_sensitivities(kernel.kernels, nv)
    nx, nc = x0.numel(), c.numel()
    # one log sample: the voltages' part once, then the substeps, state and sensitivities together
    xs, Ss = ca.MX.sym("x", nx), ca.MX.sym("S", nx, nv)
    us, cs, Cvs = ca.MX.sym("u", kernel.count), ca.MX.sym("c", nc), ca.MX.sym("Cv", nc, nv)
    d, Dv = inputs(us, cs, Cvs)
    x_next, S_next = xs, Ss
    for _ in range(kernel.substeps):
        x_next, S_next = step(x_next, S_next, d, Dv)
    sample = ca.Function("omr_identify_sample_sens", [ca.vertcat(xs, ca.vec(Ss)), us, cs, Cvs],
                         [ca.vertcat(x_next, ca.vec(S_next))])
    Cv = ca.horzcat(ca.MX.zeros(nc, nz), ca.jacobian(c, th))
    S0 = ca.jacobian(x0, z)
    start = ca.vertcat(x0, ca.vec(ca.horzcat(S0, ca.MX.zeros(nx, nt))))
    X = sample.mapaccum("omr_identify_segment_sens", length - 1)(start, U, ca.repmat(c, 1, length - 1),
                                                                  ca.repmat(Cv, 1, length - 1))
    X = ca.horzcat(start, X)
    rows = _outputs(kernel, pose)
    Y = X[rows, :]
    J = ca.vertcat(*[ca.reshape(X[nx:, k], nx, nv)[rows, :] for k in range(length)])
    return ca.Function("omr_identify_predict_sens", [z, U, th], [Y, J])


def simulate_angles(kernel: Kernel, theta: np.ndarray, u: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """The motor angles (n x N, rad, starting at 0) the kernel gives at the combinations
    ``theta`` under the held voltages ``u`` (n x N) from the world-frame velocity
    ``velocity`` (3,) at the pose zero: the identified model simulated, for the hold-out."""
    n = len(u)
    f = _segment_function(kernel, n, False, False)
    Y = f(ca.DM(velocity), ca.DM(u[:-1].T), ca.DM(theta))
    return Y.full().T


@dataclass(frozen=True)
class ShootingFit:
    """What :func:`fit` found.

    ``theta`` the 7 shared unknowns (:data:`GLOBALS`; the held ones as given);
    ``fitted`` which of them were reported estimated and ``tie`` (7 x P) how they moved
    (:func:`fit`); ``covariance`` (7 x 7, zero rows for held) the cluster-robust sandwich;
    ``fisher_covariance`` (7 x 7) the inverse Fisher information of the free unknowns
    (the residuals' spread in the weights), both carried to ``theta`` through ``tie``;
    ``information`` (7 x 7) the Fisher information of all seven, initial states profiled
    out (what the log tells about each, held or not); ``information_angles`` the same
    from the angles' residuals alone (without the pose); ``sigma`` each channel group's
    residual spread (rad, m, rad); ``segments``, ``length`` the segment count and
    samples per segment; ``iterations``; ``cost`` the final weighted sum of squares;
    ``residuals`` (segments, length, ny) the weighted residuals at the solution;
    ``starts`` (segments, 3 or 6) and ``offsets`` (segments, N) the segments' fitted
    initial states (world-frame velocity, after the pose when there is one) and angles."""

    theta: np.ndarray
    fitted: tuple[bool, ...]
    tie: np.ndarray
    covariance: np.ndarray
    fisher_covariance: np.ndarray
    information: np.ndarray
    information_angles: np.ndarray
    sigma: dict[str, float]
    segments: int
    length: int
    iterations: int
    cost: float
    residuals: np.ndarray
    starts: np.ndarray
    offsets: np.ndarray


class _Problem:
    """The stacked segments of one fit: measured outputs, voltages, weights and the
    CasADi functions evaluated over all segments at once."""

    def __init__(self, kernel: Kernel, t0: int, phi: np.ndarray, u: np.ndarray, pose: np.ndarray | None,
                 segments: int, length: int):
        self.kernel, self.length, self.segments = kernel, length, segments
        self.pose = pose is not None
        self.nz = 6 if self.pose else 3
        N = kernel.count
        self.ny = N + (3 if self.pose else 0)
        idx = t0 + np.arange(segments)[:, None] * length + np.arange(length)[None, :]  # (K, L)
        meas = [phi[idx]]  # (K, L, N)
        if self.pose:
            meas.append(pose[idx])
        self.measured = np.concatenate(meas, axis=2)  # (K, L, ny)
        # the voltages of samples 0 .. L-2 of each segment, segments side by side
        U = u[idx[:, :-1]]  # (K, L-1, N)
        self.U = ca.DM(U.reshape(segments * (length - 1), N).T)
        self.groups = ["phi"] * N + (["xy", "xy", "theta"] if self.pose else [])
        self.predict = _segment_function(kernel, length, self.pose, False).map(segments)
        self.predict_jac = _segment_function(kernel, length, self.pose, True).map(segments)
        self.root = np.ones(segments)  # each segment's weight, square-rooted (a bootstrap's multiplicity)

    def regularise(self, A: np.ndarray) -> np.ndarray:
        """``A`` (K, n, n), the local blocks, with the identity put in for a segment of
        weight zero (its unknowns then stay where they are)."""
        return A + (self.root == 0)[:, None, None] * np.eye(A.shape[1])

    def evaluate(self, z: np.ndarray, offsets: np.ndarray, theta: np.ndarray, w: np.ndarray,
                 jacobian: bool) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Weighted residuals (K, L, ny) at the starts ``z`` (K, nz), the angle offsets
        (K, N) and ``theta``; with ``jacobian`` also the weighted Jacobians of the
        predictions with respect to the local unknowns (K, L*ny, nz + N) and ``theta``
        (K, L*ny, 7)."""
        K, L, ny, N, nz = self.segments, self.length, self.ny, self.kernel.count, self.nz
        args = (ca.DM(z.T), self.U, ca.DM(theta))
        if jacobian:
            Y, J = self.predict_jac(*args)
        else:
            Y, J = self.predict(*args), None
        Y = Y.full().reshape(ny, K, L).transpose(1, 2, 0).copy()  # (K, L, ny)
        Y[:, :, :N] += offsets[:, None, :]
        if not np.all(np.isfinite(Y)):
            return np.full((K, L, ny), np.inf), None, None
        e = (self.measured - Y) * w * self.root[:, None, None]
        if J is None:
            return e, None, None
        J = J.full().reshape(L * ny, K, nz + len(GLOBALS)).transpose(1, 0, 2)  # rows: sample-major
        wr = np.tile(w, L)[None, :, None] * self.root[:, None, None]
        Jz, Jt = J[:, :, :nz] * wr, J[:, :, nz:] * wr
        Joff = np.zeros((K, L * ny, N))
        eye = np.zeros((L, ny, N))
        eye[:, np.arange(N), np.arange(N)] = 1.0
        Joff[:] = (eye * w[None, :, None]).reshape(L * ny, N)
        Joff *= self.root[:, None, None]
        return e, np.concatenate([Jz, Joff], axis=2), Jt


def _profiled(Jl: np.ndarray, Jg: np.ndarray, e: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray | None]:
    """The shared unknowns' Gauss-Newton matrix with each segment's local unknowns
    eliminated (``sum_k Jg^T (I - Jl (Jl^T Jl)^-1 Jl^T) Jg``) and, with ``e``, each
    segment's score ``Jg^T P e`` (K, P)."""
    A = np.einsum("kri,krj->kij", Jl, Jl)
    B = np.einsum("kri,krj->kij", Jl, Jg)
    AiB = np.linalg.pinv(A, hermitian=True) @ B  # pinv: a local unknown the rows do not see (the angles alone)
    Jt = Jg - np.einsum("kri,kij->krj", Jl, AiB)
    H = np.einsum("kri,krj->ij", Jt, Jt)
    scores = None if e is None else np.einsum("kri,kr->ki", Jt, e.reshape(e.shape[0], -1))
    return H, scores


def _inverse(H: np.ndarray) -> np.ndarray:
    """``H^-1`` of a symmetric positive-definite matrix, through its diagonal scaling."""
    d = np.sqrt(np.diag(H))
    d[d == 0] = 1.0
    return np.linalg.inv(H / np.outer(d, d)) / np.outer(d, d)


def fit(kernel: Kernel, phi: np.ndarray, u: np.ndarray, pose: np.ndarray | None, theta0: np.ndarray,
        tie: np.ndarray, fitted: tuple[bool, ...], start: int, stop: int, speeds: np.ndarray,
        where: str = "") -> ShootingFit:
    """Fit the combinations (:data:`GLOBALS`, from ``theta0``) to the log's samples
    ``start .. stop`` by output error over shooting segments of :data:`SEGMENT_SECONDS`.

    ``tie`` (7 x P) says what moves: ``theta = theta0 + tie (f - f0)`` over P free
    unknowns ``f``; a column is a unit vector for a combination fitted alone, and may move
    two together (the paper's layout holds the split of M(0), p0/p2 = rho m/p2); a row of
    zeros is a combination held. ``fitted`` names the combinations reported as estimated.

    ``phi`` (n, N) rad, ``u`` (n, N) V held from each row to the next, ``pose`` (n, 3)
    (m, m, rad) or None, ``speeds`` (n, 3) the world-frame velocity each segment starts
    from before it is fitted (the body twist from the encoders, turned by the measured
    heading when there is a pose). Returns a :class:`ShootingFit`. Raises
    :class:`ConfigError` when the log is too short for two segments or the fit does not
    converge (a log that does not determine the unknowns)."""
    T_s, N = kernel.T_s, kernel.count
    length = max(3, int(round(SEGMENT_SECONDS / T_s)))
    segments = (stop - start) // length
    if segments < 2:
        raise ConfigError("log", f"{stop - start} samples fitted", f"at least {2 * length} (two shooting segments "
                          f"of {SEGMENT_SECONDS:g} s)", where)
    prob = _Problem(kernel, start, phi, u, pose, segments, length)
    starts = start + np.arange(segments) * length
    z = speeds[starts] if pose is None else np.hstack([pose[starts], speeds[starts]])
    offsets = phi[starts].astype(float).copy()
    theta = np.array(theta0, dtype=float)
    tie = np.asarray(tie, dtype=float)
    free = tie.shape[1]
    # initial weights: each group's residual spread at the start (what the model misses
    # there, the voltages' noise included, is far above an encoder's quantisation: weighting
    # the angles by the quantisation alone made a fit with a pose take ~30 steps), and at
    # least a 1024-count encoder's quantisation, a micrometre, a microradian
    floor = {"phi": 2 * math.pi / 1024 / math.sqrt(12), "xy": 1e-6, "theta": 1e-6}
    e0, _, _ = prob.evaluate(z, offsets, theta, np.ones(len(prob.groups)), False)
    sigma = {}
    for g in floor:
        cols = [i for i, name in enumerate(prob.groups) if name == g]
        spread = float(np.sqrt(np.mean(e0[:, :, cols] ** 2))) if cols else 0.0
        sigma[g] = max(spread, floor[g]) if math.isfinite(spread) else floor[g]
    total = 0
    for _ in range(3):
        w = np.array([1 / sigma[g] for g in prob.groups])
        z, offsets, theta, cost, steps = _levenberg_marquardt(prob, z, offsets, theta, tie, w, where)
        total += steps
        e, _, _ = prob.evaluate(z, offsets, theta, w, False)
        dof = prob.measured.size - segments * (prob.nz + N) - free
        new = {}
        for g in set(prob.groups):
            cols = [i for i, name in enumerate(prob.groups) if name == g]
            raw = e[:, :, cols] * sigma[g]
            new[g] = float(math.sqrt((raw**2).sum() / (raw.size * dof / prob.measured.size)))
        moved = max(max(new[g] / sigma[g], sigma[g] / new[g]) for g in new)
        sigma.update(new)
        if moved < REWEIGHT or len(new) == 1:  # one group: its weight does not move the estimate
            break
    w = np.array([1 / sigma[g] for g in prob.groups])
    e, Jl, Jg = prob.evaluate(z, offsets, theta, w, True)
    # the Fisher information of all seven (the local unknowns profiled out), and from the angles alone
    info, _ = _profiled(Jl, Jg)
    rows = np.tile(np.array([g == "phi" for g in prob.groups]), length)
    info_phi, _ = _profiled(Jl[:, rows], Jg[:, rows])
    H, scores = _profiled(Jl, Jg @ tie, e)
    H_inv = _inverse(H)
    P = segments * (prob.nz + N) + free
    correction = segments / (segments - 1) * prob.measured.size / (prob.measured.size - P)
    sandwich = H_inv @ (scores.T @ scores) @ H_inv * correction
    cov, fisher = tie @ sandwich @ tie.T, tie @ H_inv @ tie.T
    return ShootingFit(theta=theta, fitted=tuple(bool(b) for b in fitted), tie=tie, covariance=cov,
                       fisher_covariance=fisher,
                       information=info, information_angles=info_phi, sigma=sigma, segments=segments,
                       length=length, iterations=total, cost=float((e**2).sum()), residuals=e, starts=z,
                       offsets=offsets)


def bootstrap(kernel: Kernel, phi: np.ndarray, u: np.ndarray, pose: np.ndarray | None, full: ShootingFit,
              start: int, draws: int, seed: int) -> np.ndarray:
    """A cluster bootstrap of ``full`` (a :func:`fit` of the same log, ``phi``, ``u``,
    ``pose``, from sample ``start``): ``draws`` refits, each on the segments resampled with
    replacement (their multiplicities a multinomial draw, seeded by ``seed``), from
    ``full``'s solution with its channel weights. Returns the (draws, 7) estimates (the
    held ones constant): their spread is what the cluster-robust covariance estimates."""
    prob = _Problem(kernel, start, phi, u, pose, full.segments, full.length)
    w = np.array([1 / full.sigma[g] for g in prob.groups])
    rng = np.random.default_rng(seed)
    out = np.empty((draws, len(GLOBALS)))
    K = full.segments
    for b in range(draws):
        prob.root = np.sqrt(rng.multinomial(K, np.full(K, 1 / K)).astype(float))
        out[b] = _levenberg_marquardt(prob, full.starts, full.offsets, full.theta, full.tie, w, "bootstrap")[2]
    return out


def _levenberg_marquardt(prob: _Problem, z: np.ndarray, offsets: np.ndarray, theta: np.ndarray, tie: np.ndarray,
                         w: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, int]:
    """Minimise the weighted squared residuals over the segments' local unknowns and
    ``theta``'s free directions ``tie`` (Levenberg-Marquardt, Marquardt's diagonal scaling, the local
    unknowns eliminated per segment). Returns ``(z, offsets, theta, cost, steps)``.
    Raises :class:`ConfigError` when it does not converge."""
    nz, N = prob.nz, prob.kernel.count
    lam = 1e-3
    e, Jl, Jg = prob.evaluate(z, offsets, theta, w, True)
    cost = float((e**2).sum())
    if not math.isfinite(cost):
        raise ConfigError("log", "a start the plant kernel cannot integrate", "a log the equation-error start "
                          "fits (the shooting refinement diverged at its first point)", where)
    for step in range(1, MAX_ITERATIONS + 1):
        Jg_f = Jg @ tie
        ek = e.reshape(e.shape[0], -1)
        A = np.einsum("kri,krj->kij", Jl, Jl)
        B = np.einsum("kri,krj->kij", Jl, Jg_f)
        C = np.einsum("kri,krj->ij", Jg_f, Jg_f)
        gl = np.einsum("kri,kr->ki", Jl, ek)
        gg = np.einsum("kri,kr->i", Jg_f, ek)
        dA = np.einsum("kii->ki", A)
        dC = np.diag(C).copy()
        improved = False
        while lam < 1e12:
            Ad = prob.regularise(A + lam * np.einsum("ki,ij->kij", dA, np.eye(A.shape[1])))
            Ainv_B = np.linalg.solve(Ad, B)
            Ainv_g = np.linalg.solve(Ad, gl[:, :, None])[:, :, 0]
            S = C + lam * np.diag(dC) - np.einsum("kij,kil->jl", B, Ainv_B)
            r = gg - np.einsum("kij,ki->j", B, Ainv_g)
            try:
                dg = np.linalg.solve(S, r)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            dl = Ainv_g - np.einsum("kij,j->ki", Ainv_B, dg)
            theta_new = theta.copy()
            theta_new += tie @ dg
            z_new, off_new = z + dl[:, :nz], offsets + dl[:, nz:]
            e_new, _, _ = prob.evaluate(z_new, off_new, theta_new, w, False)
            cost_new = float((e_new**2).sum())
            if cost_new < cost:
                improved = True
                break
            lam *= 4
        if not improved:  # no step lowers the cost: a minimum
            return z, offsets, theta, cost, step
        converged = cost - cost_new <= 1e-10 * cost
        # the step against the unknowns' own uncertainty (the Fisher information's)
        try:
            sd = np.sqrt(np.abs(np.diag(np.linalg.inv(S - lam * np.diag(dC)))))
            small = bool(np.all(np.abs(dg) <= 1e-3 * sd))
        except np.linalg.LinAlgError:
            small = False
        z, offsets, theta, cost = z_new, off_new, theta_new, cost_new
        lam = max(lam / 3, 1e-9)
        if converged or small:
            return z, offsets, theta, cost, step
        e, Jl, Jg = prob.evaluate(z, offsets, theta, w, True)
    raise ConfigError("log", f"no convergence in {MAX_ITERATIONS} steps", "a log that determines the fitted "
                      "combinations (the output-error refinement did not settle)", where)
