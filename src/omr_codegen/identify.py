"""Identify the robot from its own log: eq. 1's parameters from logged motor voltages
and encoder angles, with what the log can and cannot determine (issue 21).

Three steps, one function each:

1. :func:`read_log` reads and checks the log (CSV: ``t``, ``u1..uN``, ``phi1..phiN``,
   optional ``x, y, theta``); a log that cannot determine the model is refused in one
   line (:class:`~omr_codegen.errors.ConfigError`).
2. :func:`structural_identifiability` works out, with SymPy on the derived model, which
   combinations of the nine parameters eq. 1 depends on when only ``u`` and ``phi`` are
   seen and the wheel geometry is known: written in the body frame on the measured
   motor speeds, eq. 1 holds the parameters only through ``m/p2``, ``I_v/p2``,
   ``p0/p2``, ``p1/p2`` and ``r/n``; the rank of its coefficients in the nine
   parameters is 4 for the paper's layout (the Coriolis term gives only
   ``(r/n)^2 m/p2``, so r/n trades against the split of M(0) between body and rotors)
   and 5 for the Small Size robot's, and four named directions are proven invisible.
3. :func:`identify` fits those combinations in two stages.

   - **The start: equation error on filtered derivatives.** The motor angles and the
     voltages pass through the same state-variable filter ``F(s) = w_f^3 / (s + w_f)^3``
     (exact discretisation: first-order hold for the sampled angles, zero-order hold for
     the held voltages), the body-frame twist comes from the filtered wheel speeds
     through the nominal kinematics, and eq. 1 (plus the plant's Coulomb friction and
     rolling resistance) is linear in the unknowns: one weighted linear least-squares
     solve, convex, no initial guess. Its estimates are biased by the filter (0.3-0.5 %
     on M(0) and D(0)) and r/n is held in it, so it is only the start.
   - **The refinement: output error by multiple shooting on the plant kernel**
     (:mod:`omr_codegen.shooting`): the motor angles (and the external pose, when the log
     has ``x, y, theta``) predicted by the plant FMU's own CasADi kernels with the FMU's
     RK4 substeps, over segments of 0.5 s that each start from their own fitted initial
     state (so a 60-s log does not drift), by Levenberg-Marquardt with CasADi's exact
     Jacobians. Fitted: m/p2, I_v/p2, p1/p2, ``tau_coulomb/p2`` and ``c_roll`` always;
     p0/p2 unless the layout's ``J^T J`` leaves only the Coriolis term (well under 1 % of
     D) to split M(0) between the body and the rotors (the paper's layout: then M(0)
     itself is what the fit determines, p0/p2 held and its would-be error reported); r/n
     where the structure determines it (the Small Size robot's layout) or the log has an
     external pose (which fixes the metre scale). The smoothing constants of the two
     friction laws are held (:data:`HELD_SMOOTHING`): they only shape the sign near zero
     speed, and fitted they trade against the friction levels.
   - **Intervals** are the refinement's Gauss-Newton covariance, made cluster-robust over
     the segments (encoder quantisation is correlated while a motor turns slowly, and what
     the model misses is correlated within a segment); **practical identifiability** is
     its Fisher information per combination (relative standard errors, the condition
     number), in the JSON and the robot file's comments; :func:`bootstrap` resamples the
     segments to check the intervals.

   The combinations are then mapped back to a physical parameter set with the
   unidentifiable ones at their nominal values (or the ``--fix`` values), and the
   9 x 9 covariance of the physical parameters comes by the delta method
   (:attr:`Identification.covariance_physical`, what a study draws from).

Not done here (issue 21): experiment design and the open-loop scenario kind, study
draws from the covariance, the closed-loop comparison (other modules).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import sympy as sp

from omr_codegen.errors import ConfigError, ModelError
from omr_codegen.lower import GRAVITY
from omr_codegen.shooting import GLOBALS
from omr_codegen.spec import RobotSpec

__all__ = ["Log", "read_log", "Identifiability", "structural_identifiability", "Identification", "identify",
           "bootstrap", "true_determined", "parse_fixes", "COMBINATIONS", "UNKNOWNS", "HELD_SMOOTHING", "HOLDOUT",
           "MIN_SAMPLES"]

#: The plant's smoothing constants, held (not fitted): ``omega_coulomb`` (rad/s at the
#: motor shaft) and ``v_roll`` (m/s), the shipped scenarios' values.
HELD_SMOOTHING = {"omega_coulomb": 1.0, "v_roll": 1e-3}

#: The fraction of the log held out at its end, scored but never fitted.
HOLDOUT = 0.2

#: Fewest samples a log may have (5 s at 100 Hz): the fit has six unknowns, the filter
#: settles over 20 / w_f, and the hold-out takes a fifth.
MIN_SAMPLES = 500

#: Largest log read, bytes (an hour at 100 Hz of eight wheels is about 60 MiB).
MAX_LOG_BYTES = 256 << 20

#: The state-variable filter's bandwidth as a fraction of the Nyquist frequency.
FILTER_FRACTION = 0.2

#: A voltage channel counts as excited when its standard deviation is at least this
#: fraction of u_max.
MIN_EXCITATION = 0.01

#: The identifiable combinations of eq. 1, by name (:func:`structural_identifiability`).
COMBINATIONS = ("m/p2", "I_v/p2", "p0/p2", "p1/p2", "r/n")

#: The unknowns of the fit (:data:`omr_codegen.shooting.GLOBALS`): the five combinations,
#: then the Coulomb torque per unit of the scale ``tau_coulomb/p2`` (V m) and the rolling
#: resistance ``c_roll m/p2`` (V s^2/m). The equation-error start's linear regression
#: has all but r/n (held there).
UNKNOWNS = GLOBALS

#: The 95 % two-sided normal quantile.
Z95 = 1.959963984540054


# --------------------------------------------------------------------------- #
# The log
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class Log:
    """A checked log: ``t`` (n,), s, uniformly sampled; ``u`` (n, N) V, each held from its
    row to the next; ``phi`` (n, N) rad at the motor shafts; ``pose`` (n, 3) or None;
    ``sha256`` the file's digest; ``where`` its path."""

    t: np.ndarray
    u: np.ndarray
    phi: np.ndarray
    pose: np.ndarray | None
    sha256: str
    where: str

    @property
    def T_s(self) -> float:
        """The sample step, s."""
        return float((self.t[-1] - self.t[0]) / (len(self.t) - 1))


def _columns(count: int) -> list[str]:
    return ["t", *(f"u{i}" for i in range(1, count + 1)), *(f"phi{i}" for i in range(1, count + 1))]


def read_log(path: str | Path, wheel_count: int, u_max: float) -> Log:
    """Read and check the log at ``path`` for a robot of ``wheel_count`` motors whose
    drivers clip at ``u_max`` (V).

    Returns a :class:`Log`. Raises :class:`ConfigError` (one line: the column or row,
    its value, what was expected) for a file that cannot be read, a missing or unknown
    column, a value that is not a finite number, times that do not increase by a
    constant step, fewer than :data:`MIN_SAMPLES` rows, a voltage beyond ``u_max`` (the
    driver clips there, so the voltage applied is not the one logged), or a motor whose
    voltage never varies (its channel is not excited).
    """
    p = Path(path)
    where = str(p)
    try:
        if not p.is_file():
            raise ConfigError("--log", where, "an existing regular file (the CSV log)")
        data = p.read_bytes() if p.stat().st_size <= MAX_LOG_BYTES else None
    except OSError as exc:
        raise ConfigError("--log", where, f"a readable file ({exc.strerror or exc.__class__.__name__})") from None
    if data is None:
        raise ConfigError("--log", where, f"a log of at most {MAX_LOG_BYTES >> 20} MiB")
    try:
        text = data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError:
        raise ConfigError("--log", where, "a UTF-8 CSV file") from None
    rows = list(csv.reader(io.StringIO(text)))
    while rows and not any(cell.strip() for cell in rows[-1]):
        rows.pop()
    if not rows:
        raise ConfigError("header", "<empty file>", f"a CSV header with {', '.join(_columns(wheel_count))}", where)
    header = [cell.strip() for cell in rows[0]]
    needed = _columns(wheel_count)
    pose_cols = ["x", "y", "theta"]
    for name in needed:
        if name not in header:
            raise ConfigError(f"column {name}", "<missing>", f"the columns {', '.join(needed)} (and optionally "
                              "x, y, theta)", where)
    for name in header:
        if name not in needed and name not in pose_cols:
            raise ConfigError(f"column {name}", "<unknown>", f"one of {', '.join(needed + pose_cols)}", where)
        if header.count(name) > 1:
            raise ConfigError(f"column {name}", "<repeated>", "each column once", where)
    given_pose = [c for c in pose_cols if c in header]
    if given_pose and len(given_pose) != 3:
        missing = next(c for c in pose_cols if c not in header)
        raise ConfigError(f"column {missing}", "<missing>", "x, y and theta together (an external pose) or none",
                          where)
    values = np.empty((len(rows) - 1, len(header)))
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ConfigError(f"row {i}", f"{len(row)} fields", f"{len(header)} fields, one per column", where)
        for j, cell in enumerate(row):
            try:
                value = float(cell)
            except ValueError:
                value = math.nan
            if not math.isfinite(value):
                raise ConfigError(f"{header[j]} at row {i}", cell.strip()[:40], "a finite number", where)
            values[i - 2, j] = value
    col = {name: values[:, header.index(name)] for name in header}
    n = len(values)
    if n < MIN_SAMPLES:
        raise ConfigError("log", f"{n} samples", f"at least {MIN_SAMPLES} samples (the fit holds out "
                          f"{HOLDOUT:.0%} and its filter settles first): the log is too short", where)
    t = col["t"]
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        k = int(bad[0])
        raise ConfigError(f"t at row {k + 3}", float(t[k + 1]), f"a time after the previous row's {t[k]:g} s "
                          "(times must increase)", where)
    T_s = (t[-1] - t[0]) / (n - 1)
    off = np.flatnonzero(np.abs(steps - T_s) > 0.01 * T_s)
    if off.size:
        k = int(off[0])
        raise ConfigError(f"t at row {k + 3}", float(t[k + 1]), f"a constant sample step ({T_s:g} s on average, "
                          "within 1 %)", where)
    u = np.stack([col[f"u{i}"] for i in range(1, wheel_count + 1)], axis=1)
    phi = np.stack([col[f"phi{i}"] for i in range(1, wheel_count + 1)], axis=1)
    beyond = np.argwhere(np.abs(u) > u_max * (1 + 1e-9))
    if beyond.size:
        k, i = (int(v) for v in beyond[0])
        raise ConfigError(f"u{i + 1} at row {k + 2}", float(u[k, i]), f"|u| <= u_max = {u_max:g} V (the driver "
                          "clips there, so the voltage applied is not the one logged: the log is saturated)", where)
    for i in range(wheel_count):
        if np.std(u[:, i]) < MIN_EXCITATION * u_max:
            raise ConfigError(f"u{i + 1}", f"std {np.std(u[:, i]):.3g} V", f"a voltage that varies by at least "
                              f"{MIN_EXCITATION * u_max:g} V (std): motor {i + 1} is never excited", where)
        if np.ptp(phi[:, i]) == 0.0:
            raise ConfigError(f"phi{i + 1}", f"{phi[0, i]:g} throughout", f"an angle that moves: motor {i + 1} "
                              "never turns", where)
    pose = np.stack([col[c] for c in pose_cols], axis=1) if given_pose else None
    return Log(t=t, u=u, phi=phi, pose=pose, sha256=hashlib.sha256(data).hexdigest(), where=where)


# --------------------------------------------------------------------------- #
# Structural identifiability
# --------------------------------------------------------------------------- #

#: The symbols of the combinations (:data:`COMBINATIONS`).
THETA = sp.symbols("theta_m theta_I theta_0 theta_1", real=True)
S_RN = sp.Symbol("s_rn", positive=True)

#: The four directions (in the logarithms of the parameters; b_0 against k_b in the
#: parameters themselves, as a sum) that leave every combination unchanged.
INVISIBLE = (
    ("k_t against R_a", "scaling k_t and R_a together leaves p2 and k_t k_b/R_a unchanged"),
    ("b_0 against k_b", "only b_0 + k_t k_b/R_a enters (the damping p1)"),
    ("r against n", "scaling r and n together leaves r/n, p0, p1 and p2 unchanged"),
    ("a common scale of (m, I_v, I_0, b_0) against k_t/R_a",
     "eq. 1 divided by p2: scaling the masses, the friction and the force per volt together"),
)


#: What a fifth null direction is, when the layout leaves one (the paper's does).
RN_DIRECTION = ("r/n against the split of M(0) between m and the rotors (p0)",
                "the accelerations give (r/n) M(0) and the Coriolis term only (r/n)^2 m/p2")


@dataclass(frozen=True)
class Identifiability:
    """What a log of ``u`` and ``phi`` determines (geometry known).

    ``combinations`` maps each of :data:`COMBINATIONS` to its expression in the
    parameters; ``rank`` is the rank of the Jacobian of eq. 1's coefficients (in the
    measured signals) with respect to the nine parameters at the nominal robot, and
    ``rank_rn_known`` the rank with ``r`` and ``n`` known; ``rn_identifiable`` whether
    the gradient of ``log(r/n)`` lies in that Jacobian's row space; ``invisible`` names the
    directions that leave every coefficient unchanged (9 - ``rank`` of them), each
    proven to lie in that Jacobian's null space; ``equations`` is eq. 1 in the body
    frame written on the twist the encoders give per unit r/n (``nu_k``, ``dnu_k``) with
    only the combinations as parameters (``theta_m, theta_I, theta_0, theta_1, s_rn``).
    """

    combinations: dict[str, sp.Expr]
    rank: int
    rank_rn_known: int
    rn_identifiable: bool
    invisible: tuple[tuple[str, str], ...]
    equations: sp.Matrix

    def identifiable(self) -> list[str]:
        """The names of the combinations the log determines when ``r/n`` is known
        (and ``r/n`` itself when it determines that too)."""
        four = list(COMBINATIONS[:4]) if self.rank_rn_known == 4 else []
        return four + (["r/n"] if self.rn_identifiable else [])

    def lines(self) -> list[str]:
        """The statement, one line each, for the robot file's comments and the CLI."""
        head = (f"structural identifiability (SymPy, eq. 1 on the encoders, geometry known): rank {self.rank} of "
                f"{len(RobotSpec.shared_names())} parameters; ")
        four = ", ".join(n for n in self.identifiable() if n != "r/n") or "none of m/p2, I_v/p2, p0/p2, p1/p2"
        out = [head + (f"determined: {four} and r/n (through the Coriolis term)" if self.rn_identifiable
                       else f"with r/n known, determined: {four}")]
        if not self.rn_identifiable:
            out.append("r/n: not identifiable from u and phi (held at its nominal value)")
        for name, why in self.invisible:
            out.append(f"not separable: {name} ({why})")
        return out

    def as_dict(self) -> dict[str, Any]:
        return {"combinations": {k: sp.sstr(v) for k, v in self.combinations.items()},
                "identifiable_with_rn_known": self.identifiable(), "rn_identifiable": self.rn_identifiable,
                "rank": self.rank, "rank_rn_known": self.rank_rn_known,
                "not_separable": [{"what": n, "why": w} for n, w in self.invisible]}


def _body_frame(model) -> tuple[sp.Matrix, sp.Matrix, sp.Matrix, sp.Matrix]:
    """``M(0)``, ``(C + D)(0)`` on the body-frame twist, ``B(0)`` and the body-frame
    wheel map ``W(0)`` of ``model``."""
    from omr_codegen.lower import NU
    from omr_codegen.model import DQ, Q

    at_0 = {Q[2]: 0}
    body = dict(zip(DQ, NU))
    return (model.M.subs(at_0), (model.C + model.D).subs(at_0).xreplace(body), model.B.subs(at_0),
            model.wheel_map.subs(at_0))


def _in_combinations(expr: sp.Expr) -> sp.Expr:
    """``expr`` (in the physical parameters) with m, I_v, I_0, b_0 and r written through
    the combinations (:data:`THETA`, :data:`S_RN`)."""
    from omr_codegen.model import PARAMS as P

    p2 = P["n"] * P["k_t"] / (P["r"] * P["R_a"])
    s = S_RN
    subs = {P["m"]: THETA[0] * p2, P["I_v"]: THETA[1] * p2, P["I_0"]: THETA[2] * p2 * s**2,
            P["b_0"]: THETA[3] * p2 * s**2 - P["k_t"] * P["k_b"] / P["R_a"]}
    return sp.expand(expr.xreplace(subs).xreplace({P["r"]: s * P["n"]}))


def structural_identifiability(model, robot: RobotSpec) -> Identifiability:
    """Work out which combinations of the nine parameters eq. 1 of ``model`` (derived
    for ``robot``'s layout) depends on, seen through ``u`` and the motor angles.

    Eq. 1 in the body frame is ``M(0) (nudot + omega S nu) + (C + D)(0) nu = B(0) u``,
    and the encoders give ``nu = (r/n) J(0)^+ dphi`` (``W(0) = (n/r) J(0)``): written on
    the known signals ``nu_k = J(0)^+ dphi``, its rate and ``u``, its coefficients are proven (SymPy, exactly) to hold
    the parameters only through ``m/p2, I_v/p2, p0/p2, p1/p2`` and ``r/n``; the rank of
    their Jacobian with respect to the nine parameters, at ``robot``'s values, is how
    many the log determines; and each direction of :data:`INVISIBLE` is proven to leave
    every coefficient unchanged. Raises :class:`ModelError` if a proof fails (a model
    this module does not understand).
    """
    from omr_codegen.model import PARAMS as P

    from omr_codegen.lower import NU

    M0, CD0, B0, W0 = _body_frame(model)
    count = B0.cols
    # The encoders give nu = (r/n) K dphi with K = J(0)^+ known (the geometry): the
    # signals are the known twist per unit r/n, nu_k = K dphi, and its rate.
    nu_k = sp.Matrix(sp.symbols("nu_kx nu_ky nu_ktheta", real=True))
    dnu_k = sp.Matrix(sp.symbols("dnu_kx dnu_ky dnu_ktheta", real=True))
    u = sp.Matrix(sp.symbols(f"u1:{count + 1}", real=True))
    geometry = {P["L_0"]: sp.Rational(str(robot.L_0))} if robot.L_0 is not None else {}
    nu = S_RN * nu_k
    nudot = S_RN * dnu_k
    S = sp.Matrix([[0, -1, 0], [1, 0, 0], [0, 0, 0]])
    CDnu = CD0.xreplace(geometry).xreplace(dict(zip(NU, nu))) * nu
    residual = M0.xreplace(geometry) * (nudot + nu[2] * S * nu) + CDnu - B0.xreplace(geometry) * u
    equations = residual.applyfunc(_in_combinations)
    signals = (*nu_k, *dnu_k, *u)
    physical = {P[name] for name in RobotSpec.shared_names()}
    coefficients: list[sp.Expr] = []
    for row in equations:
        poly = sp.Poly(row, *signals)
        for c in poly.coeffs():
            c = sp.nsimplify(sp.simplify(c)) if c.free_symbols & physical else c
            if c.free_symbols & physical:
                raise ModelError("eq. 1 on the encoders", sp.sstr(c), "a function of m/p2, I_v/p2, p0/p2, p1/p2 "
                                 "and r/n alone")
            coefficients.append(c)
    unknowns = (*THETA, S_RN)
    values = {P[k]: sp.Rational(str(v)) for k, v in robot.parameters().items() if k != "L_0"}
    p2 = model.p2
    combos = {"m/p2": P["m"] / p2, "I_v/p2": P["I_v"] / p2, "p0/p2": model.p0 / p2, "p1/p2": model.p1 / p2,
              "r/n": P["r"] / P["n"]}
    names = RobotSpec.shared_names()
    combo_jac = sp.Matrix([[sp.diff(e, P[k]) * P[k] for k in names] for e in combos.values()])
    at_robot = {**{t: combos[n].xreplace(values) for t, n in zip(THETA, COMBINATIONS)},
                S_RN: combos["r/n"].xreplace(values)}
    coeff_jac = sp.Matrix([[sp.diff(c, x) for x in unknowns] for c in coefficients]).xreplace(at_robot)
    full = coeff_jac * combo_jac.xreplace(values)
    rank = full.rank()
    known = [i for i, k in enumerate(names) if k not in ("r", "n")]
    rank_rn_known = full.extract(list(range(full.rows)), known).rank()
    rn_row = sp.Matrix([[1 if k == "r" else -1 if k == "n" else 0 for k in names]])
    rn_identifiable = sp.Matrix.vstack(full, rn_row).rank() == rank
    # each invisible direction, in the logarithms of the parameters
    idx = {k: i for i, k in enumerate(names)}
    kt, kb, Ra, b0 = (values[P[k]] for k in ("k_t", "k_b", "R_a", "b_0"))
    directions = []
    for spec in ({"k_t": 1, "R_a": 1}, {"b_0": 1, "k_b": -b0 * Ra / (kt * kb)}, {"r": 1, "n": 1},
                 {"m": 1, "I_v": 1, "I_0": 1, "b_0": 1, "k_t": 1}):
        v = sp.zeros(len(names), 1)
        for k, w in spec.items():
            v[idx[k]] = w
        if not (full * v).is_zero_matrix:
            raise ModelError("invisible direction", spec, "a direction that leaves every coefficient unchanged")
        directions.append(v)
    if sp.Matrix.hstack(*directions).rank() != len(directions):
        raise ModelError("invisible directions", "dependent", "four independent directions")
    invisible = INVISIBLE
    extra = len(names) - rank - len(directions)
    if extra == 1 and rank_rn_known == 4 and not rn_identifiable:
        invisible = (*INVISIBLE, RN_DIRECTION)
    elif extra:
        invisible = (*INVISIBLE, (f"{extra} further direction(s)", "the layout ties more of the coefficients"))
    return Identifiability(combinations=combos, rank=int(rank), rank_rn_known=int(rank_rn_known),
                           rn_identifiable=bool(rn_identifiable),
                           invisible=invisible, equations=equations)


# --------------------------------------------------------------------------- #
# The fit
# --------------------------------------------------------------------------- #


def parse_fixes(items: Sequence[str]) -> dict[str, float]:
    """``--fix KEY=VALUE`` options as ``{key: value}``: each key one of the robot's nine
    shared parameters, each value a finite positive number. Raises :class:`ConfigError`."""
    names = RobotSpec.shared_names()
    out: dict[str, float] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep:
            raise ConfigError("--fix", item, "KEY=VALUE (such as m=36.2)")
        if key not in names:
            raise ConfigError("--fix", item, f"a key among {', '.join(names)} (the wheel geometry is the nominal "
                              "robot's)")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not math.isfinite(value) or value <= 0:
            raise ConfigError(f"--fix {key}", text.strip()[:40], "a finite number > 0")
        if key in out:
            raise ConfigError("--fix", item, f"{key} once")
        out[key] = value
    return out


@dataclass(frozen=True)
class _Geometry:
    """The numbers the fit uses: ``W0`` (N x 3, motor speeds per body twist), its
    least-squares inverse ``K``, ``B0`` (3 x N), the contact Jacobians ``J0_i`` (2 x 3),
    the matrices ``dM[k]`` (3 x 3), and ``lin[k]`` (3 x 3) and ``quad[k]`` (3 x 3 x 3) with
    ``(C + D) nu`` per unit of combination k equal to ``lin[k] nu + quad[k](nu, nu)``."""

    W0: np.ndarray
    K: np.ndarray
    B0: np.ndarray
    J0: tuple[np.ndarray, ...]
    dM: tuple[np.ndarray, ...]
    lin: np.ndarray
    quad: np.ndarray

    def cd(self, theta: np.ndarray, nu: np.ndarray) -> np.ndarray:
        """``(C + D) nu`` (n x 3) at the twists ``nu`` (n x 3) for the first four of ``theta``."""
        L = np.tensordot(theta[:4], self.lin, axes=1)
        Qd = np.tensordot(theta[:4], self.quad, axes=1)
        return nu @ L.T + np.einsum("ijk,nj,nk->ni", Qd, nu, nu)


def _geometry(model, robot: RobotSpec, s: float) -> _Geometry:
    """The fit's numbers for ``robot`` (derived as ``model``) with ``r/n = s``."""
    from omr_codegen.lower import NU
    from omr_codegen.model import PARAMS as P
    from omr_codegen.model import Q

    M0, CD0, B0, W0 = _body_frame(model)
    geometry = {P["L_0"]: sp.Rational(str(robot.L_0))} if robot.L_0 is not None else {}
    rn = {P["r"]: sp.Float(s) * P["n"]}
    W0n = np.array(sp.N(W0.xreplace(geometry).xreplace(rn)).tolist(), dtype=float)
    K = np.linalg.pinv(W0n)
    B0n = np.array(sp.N(B0.xreplace(geometry)).tolist(), dtype=float)
    J0 = tuple(np.array(sp.N(J.subs(Q[2], 0).xreplace(geometry)).tolist(), dtype=float)
               for J in model.contact_jacobians)
    Mth = M0.applyfunc(_in_combinations).xreplace(geometry).xreplace({S_RN: s})
    CDth = (CD0 * sp.Matrix(NU)).applyfunc(_in_combinations).xreplace(geometry).xreplace({S_RN: s})
    dM = tuple(np.array(sp.N(Mth.diff(th)).tolist(), dtype=float) for th in THETA)
    zero = dict.fromkeys(NU, 0)
    lin = np.array([[[float(sp.N(CDth[i].diff(th).diff(a).xreplace(zero))) for a in NU] for i in range(3)]
                    for th in THETA])
    quad = np.array([[[[float(sp.N(CDth[i].diff(th).diff(a).diff(b))) / 2 for b in NU] for a in NU]
                      for i in range(3)] for th in THETA])
    return _Geometry(W0=W0n, K=K, B0=B0n, J0=J0, dM=dM, lin=lin, quad=quad)


def _filter_bank(w_f: float, T_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The state-variable filter ``F(s) = w_f^3/(s + w_f)^3``, its state the filtered
    signal and its first two derivatives, discretised exactly at ``T_s``: returns
    ``(Phi, G1, G2, G0)`` with ``x[k+1] = Phi x[k] + G1 v[k] + G2 (v[k+1] - v[k]) / T_s``
    for a signal linear between samples (first-order hold: the sampled angles) and
    ``x[k+1] = Phi x[k] + G0 v[k]`` for one held between them (zero-order hold: the
    voltages; ``G0 = G1``)."""
    from scipy.linalg import expm

    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-w_f**3, -3 * w_f**2, -3 * w_f]])
    B = np.array([0.0, 0.0, w_f**3])
    big = np.zeros((5, 5))
    big[:3, :3], big[:3, 3], big[3, 4] = A, B, 1.0
    E = expm(big * T_s)
    return E[:3, :3], E[:3, 3], E[:3, 4], E[:3, 3]


def _apply(bank: tuple[np.ndarray, ...], x: np.ndarray, hold: str, T_s: float) -> np.ndarray:
    """The filter (:func:`_filter_bank`) on each column of ``x`` (n, k), from rest, with
    ``hold`` "foh" (an angle: less its first row, since only its derivatives are used
    and from its start value the filter starts at rest) or "zoh" (a held voltage).
    Returns (n, 3, k): the filtered signal and its first two derivatives."""
    Phi, G1, G2, G0 = bank
    v = x - x[0] if hold == "foh" else x
    out = np.zeros((x.shape[0], 3, x.shape[1]))
    state = np.zeros((3, x.shape[1]))
    if hold == "foh":
        drive = G1[:, None, None] * v[None, :-1] + G2[:, None, None] * (np.diff(v, axis=0)[None] / T_s)
    else:
        drive = G0[:, None, None] * v[None, :-1]
    for k in range(x.shape[0] - 1):
        state = Phi @ state + drive[:, k]
        out[k + 1] = state
    return out


@dataclass(frozen=True)
class _Regression:
    """The stacked equations ``y = Phi theta`` (rows: sample-major, channel x, y, theta)."""

    Phi: np.ndarray
    y: np.ndarray


def _regression(geo: _Geometry, dphi: np.ndarray, ddphi: np.ndarray, u: np.ndarray) -> _Regression:
    """Eq. 1 with the plant's friction, linear in :data:`UNKNOWNS`, at each sample of the
    (filtered) motor speeds ``dphi``, accelerations ``ddphi`` and voltages ``u`` (n x N)."""
    nu = dphi @ geo.K.T
    nudot = ddphi @ geo.K.T
    a = nudot + nu[:, 2:3] * np.stack([-nu[:, 1], nu[:, 0], np.zeros(len(nu))], axis=1)
    n = len(nu)
    cols = []
    for k, dM in enumerate(geo.dM):
        cols.append(a @ dM.T + nu @ geo.lin[k].T + np.einsum("ijk,nj,nk->ni", geo.quad[k], nu, nu))
    speed = nu @ geo.W0.T
    smooth = speed / np.sqrt(speed**2 + HELD_SMOOTHING["omega_coulomb"] ** 2)
    cols.append(smooth @ geo.W0)  # W0^T sigma(W0 nu): the Coulomb torques' generalized force, sign flipped
    rolling = np.zeros_like(nu)
    for J in geo.J0:
        v = nu @ J.T
        rolling += (v / np.sqrt((v**2).sum(axis=1, keepdims=True) + HELD_SMOOTHING["v_roll"] ** 2)) @ J
    cols.append(rolling * GRAVITY / len(geo.J0))
    Phi = np.stack(cols, axis=2).reshape(n * 3, len(cols))
    y = (u @ geo.B0.T).reshape(n * 3)
    return _Regression(Phi=Phi, y=y)


def _hac(Phi: np.ndarray, e: np.ndarray, lags: int) -> np.ndarray:
    """The Newey-West (Bartlett) estimate of the scores' long-run covariance, the
    scores summed over each sample's three channels."""
    g = (Phi * e[:, None]).reshape(-1, 3, Phi.shape[1]).sum(axis=1)
    S = g.T @ g
    for lag in range(1, lags + 1):
        w = 1 - lag / (lags + 1)
        G = g[lag:].T @ g[:-lag]
        S += w * (G + G.T)
    return S


def _speeds(phi: np.ndarray, T_s: float) -> np.ndarray:
    """Motor speeds from sampled angles by centred differences (one-sided at the ends)."""
    return np.gradient(phi, T_s, axis=0)



def _fit_percent(measured: np.ndarray, model: np.ndarray) -> float:
    """MATLAB's NRMSE fit, percent: ``100 (1 - |y - yhat| / |y - mean y|)``."""
    spread = np.linalg.norm(measured - measured.mean(axis=0))
    return float(100 * (1 - np.linalg.norm(measured - model) / spread)) if spread > 0 else float("nan")

@dataclass(frozen=True)
class Identification:
    """What :func:`identify` found.

    ``robot``: the identified robot (the nominal's geometry); ``values`` its nine shared
    parameters; ``intervals`` the 95 % half-widths of those estimated (None for one held);
    ``held`` the parameters held and why; ``theta``/``covariance`` the estimates of
    :data:`UNKNOWNS` and their covariance (7 x 7, zero rows and columns for those held;
    ``fitted`` says which were estimated); ``start`` the equation-error start;
    ``covariance_physical`` the 9 x 9 covariance of the shared physical parameters in
    :meth:`RobotSpec.shared_names` order (zero rows and columns for the held ones), the
    delta method through the map back from the combinations; ``friction`` the Coulomb
    torque (N m) and rolling-resistance coefficient with half-widths; ``matrices`` the
    diagonals of M(0) and D(0) with half-widths; ``holdout`` the scores on the held-out
    end; ``split_held`` whether p0/p2 was held because the accelerations do not split M(0)
    between m and the rotors (the layout's ``J^T J`` is diagonal with equal x and y);
    ``identifiability`` the structural statement; ``practical`` the practical one (the
    Fisher information of the log, :func:`_practical`; None without the refinement);
    ``fit`` how the refinement ran (None without it); ``log_sha256``, ``samples``,
    ``filter_bandwidth`` (rad/s, the start's filter) describe the fit; ``pose_given``
    whether the log has ``x, y, theta`` (then the refinement uses them); ``kernel`` and
    ``refinement`` the refinement's :class:`~omr_codegen.shooting.Kernel` and
    :class:`~omr_codegen.shooting.ShootingFit` (None without it), for :func:`bootstrap`.
    """

    robot: RobotSpec
    nominal: RobotSpec
    values: dict[str, float]
    intervals: dict[str, float | None]
    held: dict[str, str]
    theta: np.ndarray
    covariance: np.ndarray
    fitted: tuple[bool, ...]
    start: np.ndarray
    covariance_physical: np.ndarray
    friction: dict[str, tuple[float, float]]
    matrices: dict[str, list[tuple[float, float]]]
    holdout: dict[str, Any]
    split_held: bool
    identifiability: Identifiability
    practical: dict[str, Any] | None
    fit: dict[str, Any] | None
    log_sha256: str
    samples: dict[str, int]
    filter_bandwidth: float
    pose_given: bool
    kernel: Any = dataclasses.field(default=None, repr=False, compare=False)
    refinement: Any = dataclasses.field(default=None, repr=False, compare=False)

    def determined(self) -> dict[str, tuple[float, float]]:
        """What the log determined, each as ``(value, 95 % half-width)``: every fitted
        combination of :data:`UNKNOWNS` and, where p0/p2 was held (the split of M(0) not
        resolved), the diagonal of M(0) in its place (``M0[0]``, ``M0[2]``: the fitted
        m/p2 and I_v/p2 are M(0)'s entries less the held rotor share). These are the
        quantities the coverage check compares with the true robot's
        (:func:`true_determined`)."""
        out: dict[str, tuple[float, float]] = {}
        for j, name in enumerate(UNKNOWNS):
            if not self.fitted[j] or (self.split_held and name in ("m/p2", "I_v/p2")):
                continue
            out[name] = (float(self.theta[j]), float(Z95 * math.sqrt(max(self.covariance[j, j], 0.0))))
        if self.split_held:
            out["M0[0]"] = self.matrices["M0"][0]
            out["M0[2]"] = self.matrices["M0"][2]
        return out

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready record of everything above."""
        names = RobotSpec.shared_names()
        return {
            "robot": self.robot.as_dict(),
            "intervals_95": self.intervals,
            "held": self.held,
            "combinations": {name: {"value": float(v), "half_width_95": float(Z95 * math.sqrt(max(c, 0.0))),
                                    "fitted": f, "start": float(s0)}
                             for name, v, c, f, s0 in zip(UNKNOWNS, self.theta, np.diag(self.covariance),
                                                          self.fitted, self.start)},
            "determined": {k: {"value": v, "half_width_95": w} for k, (v, w) in self.determined().items()},
            "covariance_physical": {"names": names, "matrix": self.covariance_physical.tolist()},
            "friction": {k: {"value": v, "half_width_95": w} for k, (v, w) in self.friction.items()},
            "held_smoothing": dict(HELD_SMOOTHING),
            "M0_diagonal": [{"value": v, "half_width_95": w} for v, w in self.matrices["M0"]],
            "D0_diagonal": [{"value": v, "half_width_95": w} for v, w in self.matrices["D0"]],
            "holdout": self.holdout,
            "r_over_n": self.values["r"] / self.values["n"],
            "r_over_n_fitted": bool(self.fitted[4]),
            "p0_split_held": self.split_held,
            "identifiability": self.identifiability.as_dict(),
            "practical_identifiability": self.practical,
            "fit": self.fit,
            "log_sha256": self.log_sha256,
            "samples": self.samples,
            "filter_bandwidth": self.filter_bandwidth,
            "external_pose": ("given, used by the fit" if self.fit is not None else "given, not used (no refinement)")
            if self.pose_given else "not given",
            "method": ("output error by multiple shooting on the plant kernel, from an equation-error start"
                       if self.fit is not None else
                       "equation error on state-variable-filtered derivatives, weighted linear least squares"),
        }

    def robot_toml(self) -> str:
        """The identified robot file: every verb accepts it; comments give each value's
        95 % interval, the log's digest, what was held and why, and the identifiability
        (structural, and practical: the Fisher information of this log)."""
        from omr_codegen import __version__

        lines = [f"# Identified by omr-codegen {__version__} identify from a log of u and phi (issue 21).",
                 f"# log sha256: {self.log_sha256}",
                 f"# nominal robot sha256: {self.nominal.digest()}"]
        if self.fit is not None:
            f = self.fit
            lines.append(f"# fit: output error by multiple shooting on the plant kernel ({f['segments']} segments of "
                         f"{f['segment_seconds']:g} s, RK4 substeps of {f['substep'] * 1e3:.4g} ms as the FMU's; "
                         f"the angles{' and the external pose' if self.pose_given else ''}), from an equation-error "
                         f"start (w_f = {self.filter_bandwidth:.4g} rad/s); {self.samples['fit']} samples fitted, "
                         f"the last {self.samples['holdout']} held out")
        else:
            lines.append(f"# fit: equation error on filtered derivatives (w_f = {self.filter_bandwidth:.4g} rad/s), "
                         f"{self.samples['fit']} samples fitted, the last {self.samples['holdout']} held out")
        lines.append(f"# hold-out: motor-speed fit {self.holdout['speed_fit_percent']:.1f} % (the plant kernel "
                     f"simulated from the voltages), equation-error fit {self.holdout['equation_fit_percent']:.1f} %")
        lines += [f"# {line}" for line in self.identifiability.lines()]
        if self.practical is not None:
            lines += [f"# {line}" for line in _practical_lines(self.practical)]
        elif self.pose_given:
            lines.append("# the log's external pose (x, y, theta) was read and checked, not used by this fit")
        lines.append("")
        if self.robot.wheels is not None:
            lines.append("schema = 2")
        units = {f.name: f.metadata["unit"] for f in dataclasses.fields(RobotSpec)}
        for name in RobotSpec.names():
            if name == "L_0":
                if self.robot.L_0 is not None:
                    lines.append(f"L_0 = {self.robot.L_0!r}  # {units['L_0']}, geometry: the nominal's")
                continue
            value = self.values[name]
            if name in self.held:
                note = f"held: {self.held[name]}"
                lines.append(f"{name} = {value!r}  # {units[name]}, {note}")  # exactly the value held
                continue
            width = self.intervals[name]
            note = f"95 % interval {_number(value - width)} .. {_number(value + width)}"
            lines.append(f"{name} = {_number(value)}  # {units[name]}, {note}")
        (tau, tau_w), (c, c_w) = self.friction["tau_coulomb"], self.friction["c_roll"]
        lines += ["",
                  "# Not robot-file keys (a scenario's [plant] table takes them), estimated beside eq. 1:",
                  f"#   tau_coulomb = {tau:.4g} +- {tau_w:.2g} N m, c_roll = {c:.4g} +- {c_w:.2g} "
                  f"(omega_coulomb = {HELD_SMOOTHING['omega_coulomb']:g} rad/s and v_roll = "
                  f"{HELD_SMOOTHING['v_roll']:g} m/s held: they only smooth the sign)"]
        for name, mat in (("M(0)", "M0"), ("D(0)", "D0")):
            entries = ", ".join(f"{v:.5g} +- {w:.2g}" for v, w in self.matrices[mat])
            lines.append(f"#   diagonal of {name}: {entries}")
        if self.robot.wheels is not None:
            for w in self.robot.wheels:
                lines += ["", "[[wheel]]"]
                for key, text in w.as_dict().items():
                    lines.append(f"{key} = {_exact_decimal(text)}")
        return "\n".join(lines) + "\n"


def _percent(value: float | None) -> str:
    """A relative standard error for the comments: two significant digits and a percent sign."""
    return "n/a" if value is None else f"{value:.2g} %"


def _practical_lines(practical: Mapping[str, Any]) -> list[str]:
    """The practical-identifiability statement (:func:`_practical`), one line each."""
    combos = practical["combinations"]
    fitted = ", ".join(f"{k} {_percent(v['rse_fisher_percent'])}" for k, v in combos.items() if v["fitted"])
    out = [f"practical identifiability (the Fisher information of this log, the segments' initial states profiled "
           f"out): relative standard errors {fitted}; condition number {practical['condition']:.3g} (of the "
           f"correlations)"]
    for k, v in combos.items():
        if not v["fitted"]:
            if v.get("rse_fisher_percent_if_fitted") is not None:
                out.append(f"{k} held: fitted from this log its relative standard error would be "
                           f"{_percent(v['rse_fisher_percent_if_fitted'])} ({v['why']})")
            else:
                out.append(f"{k} held: {v['why']}")
    rn = practical.get("r_over_n_pose")
    if rn is not None:
        if rn["half_width_95_angles_only"] is None:
            without = "not identifiable from the angles alone"
        else:
            held = " (the Coriolis term, the split of M(0) held)" if rn["angles_only_conditional"] else ""
            without = (f"Fisher +- {rn['half_width_95_angles_only']:.3g} from the angles alone{held}: the pose "
                       f"narrows it {rn['narrowing']:.3g}-fold")
        out.append(f"r/n with the external pose: +- {rn['half_width_95']:.3g} (95 %, cluster-robust; Fisher "
                   f"{rn['half_width_95_fisher']:.3g}); {without}")
    return out


def _number(value: float) -> str:
    """A float as the robot file writes it: seven significant digits, always a float."""
    text = f"{value:.7g}"
    return text if any(ch in text for ch in ".en") else text + ".0"


def _exact_decimal(text: str) -> str:
    """An exact rational (``"24/125"``, from a decimal in the nominal file) as the decimal
    it was written as."""
    from decimal import Decimal, localcontext
    from fractions import Fraction

    f = Fraction(text)
    with localcontext() as ctx:
        ctx.prec = 80
        d = Decimal(f.numerator) / Decimal(f.denominator)
    out = format(d.normalize(), "f")
    return out if "." in out else out + ".0"

def _physical(theta: np.ndarray, nominal: RobotSpec, fixes: Mapping[str, float], G: np.ndarray,
              split_held: bool, rn_identifiable: bool = False, rn_fitted: bool = False
              ) -> tuple[dict[str, float], dict[str, str]]:
    """The nine parameters from the four combinations (``theta[:4]``), the
    unidentifiable ones at ``fixes`` or their nominal values. ``G`` is ``J(0)^T J(0)``
    (``M(0) = diag(m, m, I_v)/p2 + (p0/p2) G``); with ``split_held`` the fit held p0/p2,
    so only ``M(0)`` itself is taken from ``theta`` and I_0 stays held;
    ``rn_identifiable`` only words why r and n are held; with ``rn_fitted`` r/n is
    ``theta[4]``, the gear ratio n held (or r, when fixed) and the other taking it. Returns
    ``(values, held)``: ``held`` maps each parameter not estimated to why. Raises
    :class:`ConfigError` for fixes that over-determine the scale or a solution that is
    not positive."""
    v = {k: float(getattr(nominal, k)) for k in RobotSpec.shared_names()}
    v.update(fixes)
    held: dict[str, str] = {}
    th_m, th_I, th_0, th_1 = (float(x) for x in theta[:4])
    M_xx, M_tt = th_m + G[0, 0] * th_0, th_I + G[2, 2] * th_0
    why = lambda k, text: "--fix" if k in fixes else text  # noqa: E731
    if rn_fitted:
        s = float(theta[4])
        if "r" in fixes:
            v["n"] = v["r"] / s
            held["r"] = "--fix"
        else:
            v["r"] = s * v["n"]
            held["n"] = why("n", "nominal (r against n is invisible: the gear ratio is held, the wheel radius "
                                 "takes the fitted r/n)")
    else:
        s = v["r"] / v["n"]
        for k in ("r", "n"):
            held[k] = why(k, "nominal (r against n is invisible; r/n rests on the Coriolis term alone, and this "
                             "fit holds it)" if rn_identifiable else
                          "nominal (r against n is invisible, and r/n is not identifiable from u and phi)")
    scale = [k for k in ("m", "I_v", "I_0") if k in fixes and not (split_held and k == "I_0")]
    drive = [k for k in ("k_t", "R_a") if k in fixes]
    if len(scale) > 1 or (scale and len(drive) == 2):
        raise ConfigError("--fix", ", ".join(scale + drive), "at most one of m, I_v, I_0 (or both k_t and R_a, "
                          "not with them): the log fixes their ratios, so more over-determine the scale p2")
    p0 = v["I_0"] / s**2
    if len(drive) == 2:
        p2 = v["k_t"] / (s * v["R_a"])
        held["k_t"] = held["R_a"] = "--fix"
    else:
        # the scale p2 from the mass (nominal unless fixed: a robot can be weighed) or the
        # one inertia fixed; the drive's R_a (or k_t, when R_a is fixed) takes it
        k = scale[0] if scale else "m"
        if split_held:
            p2 = (v[k] + (G[0, 0] if k == "m" else G[2, 2]) * p0) / (M_xx if k == "m" else M_tt)
        else:
            p2 = v[k] / {"m": th_m, "I_v": th_I, "I_0": th_0 * s**2}[k]
        held[k] = why(k, "nominal (a common scale of the masses against k_t/R_a is invisible: the mass sets it; "
                         "weigh the robot and pass --fix m=...)")
        solved = "R_a" if "R_a" not in fixes else "k_t"
        other = "k_t" if solved == "R_a" else "R_a"
        if solved == "R_a":
            v["R_a"] = v["k_t"] / (s * p2)
        else:
            v["k_t"] = p2 * s * v["R_a"]
        held[other] = why(other, "nominal (k_t against R_a is invisible)")
    if split_held:
        th_0 = p0 / p2
        th_m, th_I = M_xx - G[0, 0] * th_0, M_tt - G[2, 2] * th_0
        held["I_0"] = why("I_0", "nominal (the accelerations give M(0) only: m against the rotors' p0 rests on the "
                                 "Coriolis term, about 1 % of D, which equation error on filtered signals does "
                                 "not resolve without bias)")
    for k, th, factor in (("m", th_m, 1.0), ("I_v", th_I, 1.0), ("I_0", th_0, s**2)):
        if k not in held:
            v[k] = th * p2 * factor
    damping = th_1 * p2 * s**2  # b_0 + k_t k_b / R_a
    emf = v["k_t"] / v["R_a"]
    if "b_0" in fixes or ("k_b" not in fixes and damping - emf * v["k_b"] <= 0):
        if "k_b" in fixes:
            raise ConfigError("--fix", "b_0 and k_b", "at most one of them: the log gives b_0 + k_t k_b/R_a")
        v["k_b"] = (damping - v["b_0"]) / emf
        held["b_0"] = why("b_0", "nominal (b_0 against k_b is invisible, and b_0 solved from the damping would "
                                 "not be positive)")
    else:
        v["b_0"] = damping - emf * v["k_b"]
        held["k_b"] = why("k_b", "nominal (b_0 against k_b is invisible)")
    for k, value in v.items():
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(k, value, "a positive value from the identified combinations (the log's damping or "
                              "inertia is not positive, or a --fix contradicts it)")
    return v, held


def _weighted_fit(Phi: np.ndarray, y: np.ndarray, lags: int, where: str) -> tuple[np.ndarray, np.ndarray,
                                                                                 np.ndarray, np.ndarray]:
    """``y = Phi theta`` by least squares in two passes (ordinary, then each channel
    weighted by its residual's spread), columns scaled to unit norm. Returns
    ``(theta, covariance, weighted design, weighted residual)``; the covariance is
    Gauss-Newton's with a Newey-West sandwich of ``lags``. Raises :class:`ConfigError`
    when the design is rank-deficient (the log does not excite every unknown)."""
    scale = np.linalg.norm(Phi, axis=0)
    if np.any(scale == 0):
        raise ConfigError("log", "a regressor that is zero throughout", "motion in every channel", where)
    theta, *_ = np.linalg.lstsq(Phi / scale, y, rcond=None)
    e = y - (Phi / scale) @ theta
    sigma = e.reshape(-1, 3).std(axis=0)
    sigma[sigma == 0] = 1.0
    w = np.tile(1 / sigma, len(e) // 3)
    A = Phi / scale * w[:, None]
    sv = np.linalg.svd(A, compute_uv=False)
    if sv[-1] <= 1e-10 * sv[0]:
        raise ConfigError("log", f"condition number {sv[0] / max(sv[-1], 1e-300):.3g}", "a log that excites every "
                          "combination (the regression is rank-deficient: move in x, y and theta)", where)
    theta_s, *_ = np.linalg.lstsq(A, y * w, rcond=None)
    e_w = y * w - A @ theta_s
    H_inv = np.linalg.inv(A.T @ A)
    cov_s = H_inv @ _hac(A, e_w, lags) @ H_inv
    return theta_s / scale, cov_s / np.outer(scale, scale), A, e_w

def _practical(sfit, ident: Identifiability, pose: bool) -> dict[str, Any]:
    """The practical identifiability of the log at hand, from the refinement's Fisher
    information (``sfit``, a :class:`~omr_codegen.shooting.ShootingFit`): per combination of
    :data:`UNKNOWNS` the relative standard error (percent) from the Fisher information and
    from the cluster-robust covariance when fitted, or, for one held, what it would be
    fitted beside the others (None where the structure leaves it invisible); the condition
    number of the fitted ones' information in correlation form (how collinear they are);
    and with an external pose, r/n's 95 % half-width with it and from the angles alone."""
    theta, mask, tie = sfit.theta, np.array(sfit.fitted), sfit.tie
    idx = np.flatnonzero(mask)
    info = sfit.information
    sub = tie.T @ info @ tie  # the free unknowns' (m/p2 carries p0/p2 along where the split is held)
    d = np.sqrt(np.diag(sub))
    condition = float(np.linalg.cond(sub / np.outer(d, d)))
    combos: dict[str, dict[str, Any]] = {}
    for j, name in enumerate(UNKNOWNS):
        size = abs(float(theta[j])) or 1.0
        if mask[j]:
            combos[name] = {"fitted": True,
                            "rse_fisher_percent": 100 * math.sqrt(sfit.fisher_covariance[j, j]) / size,
                            "rse_percent": 100 * math.sqrt(sfit.covariance[j, j]) / size}
            continue
        entry: dict[str, Any] = {"fitted": False, "rse_fisher_percent_if_fitted": None}
        if name == "r/n":
            # r/n beside the free unknowns as they moved (the split of M(0) tied where it was
            # held): what the Coriolis term gives it in this log
            ext = np.hstack([tie, np.eye(len(UNKNOWNS))[:, [j]]])
            entry["rse_fisher_percent_if_fitted"] = _rse_last(ext.T @ info @ ext, size)
            if ident.rn_identifiable:
                entry["why"] = "fixed by --fix r and n"
            elif entry["rse_fisher_percent_if_fitted"] is None:
                entry["why"] = "not identifiable from u and phi (structural): the pose columns x, y, theta fix it"
            else:
                entry["why"] = ("not separable from the split of M(0) between the body and the rotors (structural); "
                                "the figure is what the Coriolis term gives with that split held at the nominal's "
                                "ratio: the pose columns x, y, theta fix r/n without it")
        else:
            ext = np.append(idx, j)
            entry["rse_fisher_percent_if_fitted"] = _rse_last(info[np.ix_(ext, ext)], size)
            entry["why"] = "only the Coriolis term splits M(0) between the body and the rotors in this layout"
        combos[name] = entry
    out: dict[str, Any] = {"combinations": combos, "condition": condition}
    j = UNKNOWNS.index("r/n")
    if pose and mask[j]:
        # the same fit's information from the angles' residuals alone: the Coriolis term's
        # share (with the split of M(0) held where the layout does not resolve it)
        angles = None
        a = tie.T @ sfit.information_angles @ tie
        da = np.sqrt(np.diag(a))
        col = int(np.flatnonzero(tie[j])[0])
        if np.all(da > 0) and np.linalg.cond(a / np.outer(da, da)) < 1e12:
            angles = float(Z95 * math.sqrt(_inverse_spd(a)[col, col]))
        with_pose = float(Z95 * math.sqrt(sfit.fisher_covariance[j, j]))
        out["r_over_n_pose"] = {"half_width_95": float(Z95 * math.sqrt(sfit.covariance[j, j])),
                                "half_width_95_fisher": with_pose,
                                "half_width_95_angles_only": angles,
                                "angles_only_conditional": not ident.rn_identifiable,
                                "narrowing": None if angles is None else angles / with_pose}
    return out


def _rse_last(m: np.ndarray, size: float) -> float | None:
    """The relative standard error (percent of ``size``) of the last unknown of the
    information matrix ``m``, or None where ``m`` is singular (the unknown not determined)."""
    dm = np.sqrt(np.maximum(np.diag(m), 0.0))
    if not np.all(dm > 0) or np.linalg.cond(m / np.outer(dm, dm)) >= 1e12:
        return None
    return float(100 * math.sqrt(_inverse_spd(m)[-1, -1]) / size)


def _inverse_spd(H: np.ndarray) -> np.ndarray:
    """``H^-1`` of a symmetric positive-definite matrix, through its diagonal scaling."""
    d = np.sqrt(np.diag(H))
    return np.linalg.inv(H / np.outer(d, d)) / np.outer(d, d)


def true_determined(model, robot: RobotSpec, tau_coulomb: float, c_roll: float) -> dict[str, float]:
    """The true values of every quantity :meth:`Identification.determined` may name, for
    ``robot`` (derived as ``model``) with the plant's Coulomb torque ``tau_coulomb`` (N m)
    and rolling coefficient ``c_roll``: eq. 1's combinations, ``tau_coulomb/p2`` and
    ``c_roll*m/p2``, and the diagonal of M(0) (``M0[i]``). For the coverage check."""
    from omr_codegen.model import Q, substitutions

    v = {k: float(getattr(robot, k)) for k in RobotSpec.shared_names()}
    p2 = v["n"] * v["k_t"] / (v["r"] * v["R_a"])
    p0 = v["n"] ** 2 * v["I_0"] / v["r"] ** 2
    p1 = v["n"] ** 2 / v["r"] ** 2 * (v["b_0"] + v["k_t"] * v["k_b"] / v["R_a"])
    out = {"m/p2": v["m"] / p2, "I_v/p2": v["I_v"] / p2, "p0/p2": p0 / p2, "p1/p2": p1 / p2,
           "r/n": v["r"] / v["n"], "tau_coulomb/p2": tau_coulomb / p2, "c_roll*m/p2": c_roll * v["m"] / p2}
    M = model.M.subs(Q[2], 0).subs(substitutions(robot))
    out.update({f"M0[{i}]": float(M[i, i]) for i in range(3)})
    return out


def _start_from_equation_error(theta: np.ndarray, cov: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """The equation-error estimate of its six unknowns as the seven of :data:`UNKNOWNS`
    (r/n put in as ``s``), with its covariance (zero for r/n)."""
    keep = [0, 1, 2, 3, 5, 6]
    out = np.insert(np.asarray(theta, dtype=float), 4, s)
    full = np.zeros((7, 7))
    full[np.ix_(keep, keep)] = cov
    return out, full


def identify(log: Log, nominal: RobotSpec, model=None, fixes: Mapping[str, float] | None = None,
             refine: bool = True, kernels=None, compiled: bool = True) -> Identification:
    """Identify ``nominal``'s robot (its geometry known) from ``log``.

    ``model`` is eq. 1 derived for its layout (derived when None); ``fixes`` pins
    parameters the user has measured; ``kernels`` the plant's
    :class:`~omr_codegen.lower.PlantKernels` when the caller has them. Two stages: the
    equation-error fit on filtered derivatives (convex, no initial guess: the start),
    then, with ``refine`` (the default), output error by multiple shooting on the plant
    kernel (:mod:`omr_codegen.shooting`), whose cluster-robust Gauss-Newton covariance
    gives the intervals. Fitted there: m/p2, I_v/p2, p0/p2 (unless the layout leaves
    only the Coriolis term to split M(0): the paper's), p1/p2, ``tau_coulomb/p2`` and
    ``c_roll m/p2``, and r/n where the structure determines it or the log has an external
    pose (unless ``--fix`` gives both r and n); the smoothing constants are held
    (:data:`HELD_SMOOTHING`). With ``compiled`` (the default) the refinement's Jacobians
    come from the plant kernels with forward sensitivities compiled to C (cached); without
    it from CasADi's virtual machine (the same numbers, about 15 times slower per step,
    no compiler run: for short logs). Without ``refine`` the start is the answer (the slice's
    fit, for comparison). Returns an :class:`Identification`. Raises
    :class:`ConfigError` when the log does not determine the combinations (a rank-
    deficient regression, a refinement that does not settle) or the mapping back fails
    (:func:`_physical`).
    """
    from omr_codegen import shooting
    from omr_codegen.model import derive

    fixes = dict(fixes or {})
    model = derive(nominal) if model is None else model
    if model.wheel_count != log.u.shape[1]:
        raise ConfigError("log", f"{log.u.shape[1]} motors", f"{model.wheel_count} motors (the nominal robot's)",
                          log.where)
    ident = structural_identifiability(model, nominal)
    s = fixes.get("r", nominal.r) / fixes.get("n", nominal.n)
    geo = _geometry(model, nominal, s)
    T_s = log.T_s
    if refine and log.pose is not None and not {"r", "n"} <= fixes.keys():
        # r/n will be fitted against the pose: start it (and so the equation error's
        # metre scale) from the kinematics alone, the pose's displacements against the
        # encoders', so the refinement does not have to carry M(0)'s scale along with it
        s = _pose_scale(log, geo, s)
        geo = _geometry(model, nominal, s)
    G = geo.dM[2]
    w_f = FILTER_FRACTION * math.pi / T_s
    bank = _filter_bank(w_f, T_s)
    phi_f = _apply(bank, log.phi, "foh", T_s)
    u_f = _apply(bank, log.u, "zoh", T_s)
    settle = int(math.ceil(20 / (w_f * T_s)))
    n = len(log.t)
    split = settle + int((n - settle) * (1 - HOLDOUT))
    rows = lambda a, b: slice(3 * a, 3 * b)  # noqa: E731
    reg = _regression(geo, phi_f[:, 1, :], phi_f[:, 2, :], u_f[:, 0, :])
    Phi, y = reg.Phi[rows(settle, split)], reg.y[rows(settle, split)]
    lags = int(math.ceil(12 / (w_f * T_s)))
    theta_ee, cov_ee, A, e_w = _weighted_fit(Phi, y, lags, log.where)
    # The accelerations see M(0) = diag(m, m, I_v)/p2 + (p0/p2) G: when G lies in the span
    # of diag(1, 1, 0) and diag(0, 0, 1) (the paper's layout), only the Coriolis term
    # splits m from p0, so p0/p2 is held.
    basis = np.stack([geo.dM[0].ravel(), geo.dM[1].ravel(), G.ravel()])
    split_held = bool(np.linalg.matrix_rank(basis, tol=1e-9 * np.abs(basis).max()) < 3)
    if split_held:
        # hold p0/p2 at the held parameters' value (any value: M(0) comes out the same)
        v = {k: float(getattr(nominal, k)) for k in RobotSpec.shared_names()} | fixes
        th_0 = v["n"] ** 2 * v["I_0"] / v["r"] ** 2 / (v["n"] * v["k_t"] / (v["r"] * v["R_a"]))
        keep = [0, 1, 3, 4, 5]
        sub, sub_cov, A, e_w = _weighted_fit(Phi[:, keep], y - th_0 * Phi[:, 2], lags, log.where)
        theta_ee = np.insert(sub, 2, th_0)
        cov_ee = np.zeros((6, 6))
        cov_ee[np.ix_(keep, keep)] = sub_cov
    start, start_cov = _start_from_equation_error(theta_ee, cov_ee, s)
    rn_fitted = refine and (ident.rn_identifiable or log.pose is not None) and not {"r", "n"} <= fixes.keys()
    fitted = (True, True, not split_held, True, rn_fitted, True, True)
    free = [j for j in range(len(UNKNOWNS)) if fitted[j]]
    tie = np.zeros((len(UNKNOWNS), len(free)))
    tie[free, range(len(free))] = 1.0
    if split_held:
        # M(0) is what the log determines: its split between body and rotors is held at the
        # nominal's ratio p0/m (so m/p2, which also sets the Coriolis term and the normal
        # load, stays near the truth: holding p0/p2 itself could drive it negative)
        v = {k: float(getattr(nominal, k)) for k in RobotSpec.shared_names()} | fixes
        rho = v["n"] ** 2 * v["I_0"] / v["r"] ** 2 / v["m"]
        tie[2, 0] = rho
        M_xx, M_tt = start[0] + G[0, 0] * start[2], start[1] + G[2, 2] * start[2]
        start[0] = M_xx / (1 + G[0, 0] * rho)
        start[2] = rho * start[0]
        start[1] = M_tt - G[2, 2] * start[2]
    speeds = _speeds(log.phi, T_s)
    kernel = shooting.build_kernel(model, nominal, T_s, HELD_SMOOTHING, kernels, compiled=compiled and refine)
    sfit = None
    if refine:
        nu = speeds @ geo.K.T  # the body twist the encoders give at the start's r/n
        pose = _fit_pose(log)
        world = nu
        if pose is not None:
            c, sn = np.cos(pose[:, 2]), np.sin(pose[:, 2])
            world = np.stack([c * nu[:, 0] - sn * nu[:, 1], sn * nu[:, 0] + c * nu[:, 1], nu[:, 2]], axis=1)
        sfit = shooting.fit(kernel, log.phi, log.u, pose, start, tie, fitted, 0, split, world, log.where)
        theta, cov = sfit.theta, sfit.covariance
    else:
        theta, cov = start, start_cov
    # hold-out: the equation error of the start, and the plant kernel simulated from the voltages
    Phi_h, y_h = reg.Phi[rows(split, n)], reg.y[rows(split, n)]
    eq_fit = _fit_percent(y_h.reshape(-1, 3), (Phi_h @ theta_ee).reshape(-1, 3))
    nu_split = geo.K @ speeds[split] * (theta[4] / s)
    simulated = shooting.simulate_angles(kernel, theta, log.u[split:], nu_split)
    speed_fit = _fit_percent(speeds[split:], _speeds(simulated, T_s))
    # back to the physical parameters, intervals by the delta method
    values, held = _physical(theta, nominal, fixes, G, split_held, ident.rn_identifiable, rn_fitted)
    names = RobotSpec.shared_names()
    jac = np.zeros((len(names), len(theta)))
    for j in (j for j in range(5) if cov[j, j] > 0):  # p0/p2 too where it moves tied to m/p2
        step = 1e-6 * abs(theta[j])
        for sign in (1, -1):
            t2 = theta.copy()
            t2[j] += sign * step
            v2, _ = _physical(t2, nominal, fixes, G, split_held, ident.rn_identifiable, rn_fitted)
            jac[:, j] += sign * np.array([v2[k] for k in names]) / (2 * step)
    cov_phys = jac @ cov @ jac.T
    estimated = np.array([k not in held for k in names])
    cov_phys[~estimated, :] = 0.0
    cov_phys[:, ~estimated] = 0.0
    intervals = {k: (None if k in held else float(Z95 * math.sqrt(max(cov_phys[i, i], 0.0))))
                 for i, k in enumerate(names)}
    p2 = values["n"] * values["k_t"] / (values["r"] * values["R_a"])
    # c_roll = (c_roll m/p2) / (m/p2), the mass as the robot file has it (held where the
    # log does not split M(0)); its variance by the delta method over both when m/p2 is fitted
    th_m = values["m"] / p2
    g_c = np.zeros(len(theta))
    g_c[6] = 1 / th_m
    if not split_held:
        g_c[0] = -theta[6] / th_m**2
    friction = {"tau_coulomb": (float(theta[5] * p2), float(Z95 * math.sqrt(cov[5, 5]) * p2)),
                "c_roll": (float(theta[6] / th_m), float(Z95 * math.sqrt(max(g_c @ cov @ g_c, 0.0))))}
    # the diagonals of M(0) and D(0), linear in the combinations
    matrices: dict[str, list[tuple[float, float]]] = {"M0": [], "D0": []}
    for i in range(3):
        unit = np.eye(3)[i]
        gm = np.zeros(len(theta))
        gm[:4] = [dM[i, i] for dM in geo.dM]
        gd = np.zeros(len(theta))
        gd[3] = float((geo.lin[3] @ unit)[i])
        for key, g in (("M0", gm), ("D0", gd)):
            matrices[key].append((float(g @ theta), float(Z95 * math.sqrt(max(g @ cov @ g, 0.0)))))
    robot = RobotSpec(**{k: values[k] for k in names}, L_0=nominal.L_0, wheels=nominal.wheels)
    fit_record = None if sfit is None else {
        "segments": sfit.segments, "segment_seconds": sfit.length * T_s, "substep": kernel.h,
        "substeps_per_sample": kernel.substeps, "iterations": sfit.iterations, "residual_spread": sfit.sigma,
        "unknowns": {"shared": int(sum(fitted)),
                     "local": int(sfit.segments * ((3 if log.pose is None else 6) + log.u.shape[1]))},
        "residuals": int(sfit.residuals.size),
        "covariance": "cluster-robust sandwich over the segments (Gauss-Newton bread, the segments' initial states "
                      "profiled out), small-sample factor G/(G-1) N/(N-P)"}
    return Identification(
        robot=robot, nominal=nominal, values=values, intervals=intervals, held=held, theta=theta,
        covariance=cov, fitted=fitted, start=start, covariance_physical=cov_phys, friction=friction,
        matrices=matrices,
        holdout={"speed_fit_percent": speed_fit, "equation_fit_percent": eq_fit,
                 "seconds": float(log.t[-1] - log.t[split])},
        split_held=split_held, identifiability=ident,
        practical=None if sfit is None else _practical(sfit, ident, log.pose is not None),
        fit=fit_record, log_sha256=log.sha256,
        samples={"total": n, "settle": settle,
                 "fit": split - settle if sfit is None else sfit.segments * sfit.length, "holdout": n - split},
        filter_bandwidth=float(w_f), pose_given=log.pose is not None, kernel=kernel, refinement=sfit)


#: The window (s) over which :func:`_pose_scale` compares displacements.
POSE_WINDOW = 1.0


def _pose_scale(log: Log, geo: _Geometry, s: float) -> float:
    """r/n from the kinematics alone: the external pose's displacements over windows of
    :data:`POSE_WINDOW` against the encoders' (the body twist ``geo.K`` gives at ``s``,
    turned by the measured heading and summed), by least squares on x and y, over the
    first 80 % of the log (the fit's part). Returns ``s`` when the robot does not move."""
    pose = _fit_pose(log)
    T_s = log.T_s
    nu = _speeds(log.phi, T_s) @ geo.K.T
    c, sn = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    world = np.stack([c * nu[:, 0] - sn * nu[:, 1], sn * nu[:, 0] + c * nu[:, 1]], axis=1)
    # trapezoidal sums of the encoders' world velocity: the displacement between samples
    path = np.vstack([np.zeros((1, 2)), np.cumsum((world[1:] + world[:-1]) / 2 * T_s, axis=0)])
    stop = int(len(log.t) * (1 - HOLDOUT))
    step = max(1, int(round(POSE_WINDOW / T_s)))
    k = np.arange(0, stop - step, step)
    predicted = (path[k + step] - path[k]).ravel()
    measured = (pose[k + step, :2] - pose[k, :2]).ravel()
    size = float(predicted @ predicted)
    return s * float(measured @ predicted) / size if size > 0 else s


def _fit_pose(log: Log) -> np.ndarray | None:
    """The log's external pose as the refinement fits it (theta unwrapped: a camera's
    heading jumps by 2 pi where the kernel's does not), or None."""
    if log.pose is None:
        return None
    pose = log.pose.copy()
    pose[:, 2] = np.unwrap(pose[:, 2])
    return pose


def bootstrap(log: Log, result: Identification, draws: int, seed: int) -> np.ndarray:
    """A cluster bootstrap of ``result`` (:func:`identify` of ``log``, refined): ``draws``
    refits of the output error on the log's shooting segments resampled with replacement
    (:func:`omr_codegen.shooting.bootstrap`). Returns the (draws, 7) estimates of
    :data:`UNKNOWNS`; their spread checks the intervals. Raises :class:`ConfigError` for a
    result without the refinement."""
    from omr_codegen import shooting

    if result.refinement is None:
        raise ConfigError("identification", "equation error only", "a refined identification to bootstrap")
    return shooting.bootstrap(result.kernel, log.phi, log.u, _fit_pose(log), result.refinement, 0, draws, seed)
