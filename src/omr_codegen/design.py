"""Gains designed from the model: the POFC input gain, the observer and the law, and a
RAC at the same bandwidth (docs/paper-decisions.md section 10).

The paper's eq. 8 divides eq. 1 through by M and then assumes M = I: its observer and
law use a unit input gain in eq. 1's volts. For a robot far from the paper's that input
gain is off by orders of magnitude, and the sampled GPI loop, which for observer order
p >= 2 is stable only inside a window of plant gains, falls out of it. This module
computes, from the derived model:

- :func:`matched_input_gain`: per channel, the magnitude of the plant's tau -> qddot gain
  at the observer bandwidth, ``b_j = omega_j / |D_j + i omega_j M_j|``, with ``M_j`` and
  ``D_j`` the rotation-invariant diagonal of ``M(0)`` and ``D(0)`` (the mean of the xy
  entries, which turning the body does not change; the heading entry);
- :func:`centred_input_gain`: the geometric centre of each channel's stable window
  (:mod:`omr_codegen.closedloop`), starting from the matched gain;
- :func:`resolve_controller`: a controller file's ``input_gain`` rule turned into numbers;
- :func:`design_gains`: the whole design (observer order, bandwidths, K_d, b_hat and RAC's
  gains) with the reason for every number, checked against :data:`TARGET`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from omr_codegen.closedloop import (HEADINGS, ClosedLoopAnalysis, OperatingPoint, analyse_laws, channel_laws, operating_points,
                                    peak_turning_rate, predicted_errors)
from omr_codegen.lower import CHANNELS, approximate_observers
from omr_codegen.model import Q, RobotModel, numeric_matrices
from omr_codegen.spec import ControllerSpec, PofcGains, RacGains, RobotSpec, load_controller

__all__ = ["TARGET", "DesignTarget", "Design", "matched_input_gain", "centred_input_gain", "resolve_controller",
           "design_gains", "bandwidth_matched_rac"]


@dataclass(frozen=True)
class DesignTarget:
    """What a designed loop must show (checked by :func:`design_gains`, not by the
    certificate's gate): a common plant-gain window of at least ``[1/window, window]``,
    every mode's damping ratio at least ``damping`` and decay rate at least ``decay`` (1/s).

    Why these: a window of [1/3, 3] tolerates a drive three times stronger or weaker than
    the model, and clipping that halves the loop gain twice over; damping 0.3 keeps any
    overshoot below 37 %; and a decay of 1/s leaves under 1 % of a transient after 4.6 s,
    so a transient at the circle's heading ramp (10 s) is gone when its steady window
    opens (15 s).
    """

    window: float = 3.0
    damping: float = 0.3
    decay: float = 1.0

    def misses(self, analysis: ClosedLoopAnalysis) -> list[str]:
        """What ``analysis`` misses of the target, one phrase each (empty: met)."""
        out = []
        w = analysis.window
        if w is None or not w.contains(1 / self.window, self.window):
            out.append(f"window {w.text() if w else 'none'} does not span [1/{self.window:g}, {self.window:g}]")
        if analysis.least_damped.damping < self.damping:
            out.append(f"damping {analysis.least_damped.damping:.2g} < {self.damping:g} "
                       f"({analysis.least_damped.channel})")
        if analysis.slowest.decay < self.decay:
            out.append(f"decay {analysis.slowest.decay:.2g} 1/s < {self.decay:g} 1/s ({analysis.slowest.channel})")
        return out


#: The design target of :func:`design_gains`.
TARGET = DesignTarget()

#: The observer bandwidth and Lambda the design starts from, times T_s: the paper's own
#: omega_o T_s = 0.16 (16 rad/s at 10 ms).
START_BANDWIDTH = 0.16

#: Factor by which the design lowers a channel's observer bandwidth while its window is too narrow.
LOWER_BY = 0.75

#: The K_d the design tries, as multiples of Lambda.
K_D_FACTORS = (0.5, 1.0, 2.0)

#: The reference a design predicts its tracking error on (a shipped scenario).
DESIGN_SCENARIO = "circle"

#: What a tracking error is measured against when the design compares observer orders:
#: m in x and y, rad in theta (the issue's tracking bar: 5 mm and 0.01 rad).
TRACKING_SCALE = (0.005, 0.01)

#: Significant digits of a designed number (a controller file printed by ``gains --design``
#: and the same design in memory give the same C).
DIGITS = 4


def _round(value: float, digits: int = DIGITS) -> float:
    return float(f"{value:.{digits}g}")


def invariant_diagonal(model: RobotModel, robot: RobotSpec) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(M_bar, D_bar)``: the rotation-invariant diagonal of ``M(0)`` and ``D(0)`` per
    channel x, y, theta (the xy entries' mean for both x and y: turning the body moves
    weight between M_xx and M_yy but not their sum), from the symbolic model."""
    num = numeric_matrices(model, robot)
    out = []
    for mat in (num["M"], num["D"]):
        m0 = mat.xreplace({Q[2]: 0})  # numbers already (numeric_matrices' floats)
        xy = float((m0[0, 0] + m0[1, 1]) / 2)
        out.append((xy, xy, float(m0[2, 2])))
    return out[0], out[1]


def matched_input_gain(model: RobotModel, robot: RobotSpec, omega_o: Sequence[float],
                       diagonal: tuple[tuple[float, ...], tuple[float, ...]] | None = None) -> tuple[float, float, float]:
    """``b_j = omega_j / |D_j + i omega_j M_j|`` per channel (:func:`invariant_diagonal`,
    or ``diagonal`` when already computed): the magnitude of the plant's tau -> qddot gain
    at the observer bandwidth ``omega_o`` (rad/s). These drive trains are over-damped
    there (D/M of 10-70 1/s against omega_o of 4-16 rad/s), so it is far below 1/M."""
    M, D = diagonal or invariant_diagonal(model, robot)
    return tuple(_round(w / abs(complex(D[j], w * M[j]))) for j, w in enumerate(omega_o))  # type: ignore[return-value]


def _with_gains(controller: ControllerSpec, **changes) -> ControllerSpec:
    return dataclasses.replace(controller, pofc=dataclasses.replace(controller.pofc, **changes))


def _analysis(points: Sequence[OperatingPoint], controller: ControllerSpec, margins: bool = False) -> ClosedLoopAnalysis:
    """The loop of ``controller`` (observers in double precision) at ``points``."""
    laws = channel_laws(approximate_observers(controller), controller.pofc)
    return analyse_laws(points, laws, controller.T_s, margins=margins, delayed=margins)


#: Headings a design's search closes its loops at, at rest (its result is then checked at
#: the certificate's :data:`~omr_codegen.closedloop.HEADINGS` and turning rates).
SEARCH_HEADINGS = 4


def design_points(model: RobotModel, robot: RobotSpec, turning_rate: float | None = None,
                  headings: int = SEARCH_HEADINGS) -> tuple[OperatingPoint, ...]:
    """The operating points a design closes its loops at:
    :func:`~omr_codegen.closedloop.operating_points` at rest and at ``turning_rate`` (by
    default the shipped references' peak), at ``headings`` headings."""
    rate = peak_turning_rate() if turning_rate is None else turning_rate
    return operating_points(model, robot, (0.0, rate), headings)


def centred_input_gain(model: RobotModel, robot: RobotSpec, controller: ControllerSpec,
                       points: Sequence[OperatingPoint] | None = None,
                       diagonal: tuple[tuple[float, ...], tuple[float, ...]] | None = None
                       ) -> tuple[tuple[float, float, float], ClosedLoopAnalysis]:
    """Each channel's input gain at the geometric centre of its own stable window (the
    loop broken at that channel alone, :class:`~omr_codegen.closedloop.ChannelMargins`),
    starting from :func:`matched_input_gain`, and the analysis (without margins) there.

    The loop depends on a channel's plant gain only through ``g / b_hat``, so a window
    ``[lo, hi]`` at ``b`` is ``[lo, hi] b' / b`` at ``b'``: the centre is computed, not
    searched. The channels couple through M and D, so the centring is repeated (at most
    three times) until every channel's window is centred within 5 %. ``points``: the
    operating points (default :func:`design_points`). Raises
    :class:`~omr_codegen.errors.ModelError` when a channel has no stable window."""
    from omr_codegen.errors import ModelError

    points = design_points(model, robot) if points is None else points
    b = matched_input_gain(model, robot, controller.pofc.omega_o, diagonal)
    for attempt in range(4):
        analysis = _analysis(points, _with_gains(controller, input_gain=b, b_hat=b))
        centres = []
        for j, m in enumerate(analysis.channels):
            if m.gain is None:
                raise ModelError("pofc.input_gain", "centred", f"a stable window for channel {CHANNELS[j]} at the "
                                 f"input gain {b[j]:.4g} (none: choose other gains)")
            centres.append(m.gain.centre)
        if attempt and all(abs(math.log(c)) <= math.log(1.05) for c in centres) or attempt == 3:
            return b, analysis  # type: ignore[return-value]
        b = tuple(_round(b[j] / centres[j]) for j in range(3))
    raise AssertionError("unreachable")


def resolve_controller(model: RobotModel, robot: RobotSpec, controller: ControllerSpec) -> ControllerSpec:
    """``controller`` with its input gain in numbers: unchanged when the file gives them
    (``"paper"`` or three numbers), else ``b_hat`` computed from ``model`` at ``robot``'s
    values by the rule (``"matched"``: :func:`matched_input_gain`, ``"centred"``:
    :func:`centred_input_gain`)."""
    if controller.resolved:
        return controller
    rule = controller.pofc.input_gain
    if rule == "matched":
        b = matched_input_gain(model, robot, controller.pofc.omega_o)
    else:
        b, _ = centred_input_gain(model, robot, controller)
    return _with_gains(controller, b_hat=b)


def bandwidth_matched_rac(Lambda: Sequence[float]) -> RacGains:
    """RAC at POFC's error bandwidth: per channel a critically damped double pole at
    ``Lambda_j``, ``K_p = Lambda^2``, ``K_d = 2 Lambda`` (the paper's K_p = 16, K_d = 40
    put RAC's slowest pole at 0.41 1/s, forty times slower than POFC's)."""
    return RacGains(K_p=tuple(_round(l * l) for l in Lambda), K_d=tuple(_round(2 * l) for l in Lambda))  # type: ignore[arg-type]


@dataclass(frozen=True)
class Design:
    """A designed controller: ``controller`` (resolved: ``b_hat`` in numbers), its
    ``analysis`` (with margins), the ``target`` and what it ``misses`` of it (empty: met),
    ``reasons`` per key (``"pofc.order"``, ``"pofc.omega_o"``, ...) and the ``tried``
    alternatives (one line each)."""

    controller: ControllerSpec
    analysis: ClosedLoopAnalysis
    target: DesignTarget
    misses: tuple[str, ...]
    reasons: dict[str, str]
    tried: tuple[str, ...]

    @property
    def meets_target(self) -> bool:
        return not self.misses


def _design_order(model: RobotModel, robot: RobotSpec, base: ControllerSpec, order: int,
                  points: Sequence[OperatingPoint], target: DesignTarget, diagonal: tuple) -> tuple[ControllerSpec, ClosedLoopAnalysis, list[str], dict[str, str]]:
    """The design for one observer order: bandwidths lowered channel by channel until
    each channel's window spans the target, then K_d chosen by the closed loop."""
    start = _round(START_BANDWIDTH / base.T_s)
    omega = [start] * 3
    Lambda = (start,) * 3
    notes: dict[str, str] = {}
    lowered = [0, 0, 0]

    def centred(K_d: tuple[float, ...]) -> tuple[ControllerSpec, ClosedLoopAnalysis]:
        trial = dataclasses.replace(base, pofc=PofcGains(order=order, Lambda=Lambda, K_d=K_d, omega_o=tuple(omega),
                                                         input_gain="centred", b_hat=None))
        b, analysis = centred_input_gain(model, robot, trial, points, diagonal)
        return _with_gains(trial, input_gain=b, b_hat=b), analysis

    for _ in range(8):
        trial, analysis = centred(Lambda)
        narrow = [j for j, m in enumerate(analysis.channels)
                  if m.gain is None or not m.gain.contains(1 / target.window, target.window)]
        if not narrow:
            break
        for j in narrow:
            omega[j] = _round(omega[j] * LOWER_BY)
            lowered[j] += 1
    notes["pofc.omega_o"] = (f"started at 0.16/T_s = {start:g} rad/s (the paper's omega_o T_s); " + (
        "lowered by 0.75x until the channel's own window spans [1/3, 3]: " +
        ", ".join(f"{ch} {n} time{'s' if n != 1 else ''}" for ch, n in zip(CHANNELS, lowered) if n)
        if any(lowered) else "every channel's own window spans [1/3, 3] there"))
    # K_d from the closed loop: the candidate that meets the target and is best damped
    best = None
    for f in K_D_FACTORS:
        cand, a = (trial, analysis) if f == 1.0 else centred(tuple(_round(f * l) for l in Lambda))
        score = (not target.misses(a), round(a.least_damped.damping, 2), a.slowest.decay)
        if best is None or score > best[0]:
            best = (score, f, cand, a)
    _, f, trial, analysis = best
    notes["pofc.K_d"] = (f"{f:g} Lambda (1/s), the best damped of {', '.join(f'{x:g}' for x in K_D_FACTORS)} Lambda "
                         f"in the closed loop (least damping {analysis.least_damped.damping:.2g})")
    return trial, analysis, target.misses(analysis), notes


def _design_reference(scenario: str, T_s: float) -> tuple[np.ndarray, np.ndarray, slice]:
    """The rates and accelerations of ``scenario``'s reference per sample of ``T_s``, and
    the samples of its steady window (``steady`` if it has one, else its second half)."""
    from omr_codegen.scenarios import load_scenario

    sc = load_scenario(scenario)
    n = int(round(sc.duration / T_s)) + 1
    t = np.arange(n) * T_s
    _, dq_d, ddq_d = sc.reference(t)
    windows = dict((name, (a, b)) for name, a, b in sc.all_windows())
    a, b = windows.get("steady", (sc.duration / 2, sc.duration))
    return np.asarray(dq_d, float), np.asarray(ddq_d, float), slice(int(round(a / T_s)), int(round(b / T_s)) + 1)


def design_gains(model: RobotModel, robot: RobotSpec, base: ControllerSpec | None = None,
                 turning_rate: float | None = None, target: DesignTarget = TARGET,
                 scenario: str = DESIGN_SCENARIO) -> Design:
    """Design POFC and RAC gains for ``robot`` from ``model`` (``base`` gives ``T_s`` and
    ``u_max``; default the built-in controller file's).

    Per channel Lambda = omega_o = 0.16/T_s to start; b_hat centred in its window; a
    channel's omega_o lowered by 0.75x until its own window spans the target; K_d chosen
    from Lambda/4 .. 2 Lambda by the closed loop's damping; observer orders 2 and 1 both
    designed, and the one that meets :data:`TARGET` with the smaller predicted steady
    tracking error on ``scenario``'s reference kept
    (:func:`~omr_codegen.closedloop.predicted_errors`, relative to :data:`TRACKING_SCALE`). RAC:
    :func:`bandwidth_matched_rac` at the designed Lambda. Returns a :class:`Design`.
    """
    given = base is not None
    base = base or load_controller()
    rate = peak_turning_rate() if turning_rate is None else turning_rate
    points = operating_points(model, robot, (0.0,), SEARCH_HEADINGS)  # the search's; the result is checked below
    reference = _design_reference(scenario, base.T_s)
    diagonal = invariant_diagonal(model, robot)
    results = []
    for order in (2, 1):
        ctrl, analysis, misses, notes = _design_order(model, robot, base, order, points, target, diagonal)
        laws = channel_laws(approximate_observers(ctrl), ctrl.pofc)
        errors = predicted_errors(points[0], laws, ctrl.T_s, *reference)
        score = max(max(errors[:2]) / TRACKING_SCALE[0], errors[2] / TRACKING_SCALE[1])
        results.append((not misses, -score, order, ctrl, analysis, misses, notes, errors))
    results.sort(key=lambda r: (r[0], r[1]), reverse=True)
    _, _, order, ctrl, _, misses, notes, errors = results[0]
    other = results[1]

    def errors_text(e: Sequence[float]) -> str:
        return f"predicted steady error {1e3 * max(e[:2]):.3g} mm, {1e3 * e[2]:.3g} mrad"

    tried = (f"observer order {other[2]}: " + ("meets the target" if other[0] else "; ".join(other[5])) +
             f", {errors_text(other[7])}",)
    ctrl = dataclasses.replace(ctrl, rac=bandwidth_matched_rac(ctrl.pofc.Lambda))
    analysis = _analysis(design_points(model, robot, rate, HEADINGS), ctrl, margins=True)
    misses = target.misses(analysis)
    reasons = {
        "T_s": "from the controller file" if given else "the built-in controller file's",
        "pofc.order": f"p = {order}: " + ("meets the target" if not misses else "misses the target") +
                      f", {errors_text(errors)} on the {scenario} reference (linear, nominal; {tried[0]})",
        "pofc.Lambda": f"0.16/T_s = {ctrl.pofc.Lambda[0]:g} 1/s: the error's pole, at the paper's omega T_s",
        **notes,
        "pofc.input_gain": "centred: each channel's b_hat at the geometric centre of its own stable window, "
                           "starting from the plant's tau -> qddot gain at omega_o",
        "rac": "bandwidth-matched: a critically damped double pole at Lambda per channel (K_p = Lambda^2, "
               "K_d = 2 Lambda)",
    }
    return Design(ctrl, analysis, target, tuple(misses), reasons, tried)


def _numbers(values: Sequence[float]) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def controller_toml(design: Design, robot_where: str, robot_digest: str, base_where: str) -> str:
    """The designed controller as a controller file (TOML) that every verb accepts and
    that loads back to ``design.controller`` exactly, each number with its reason in
    the comment above it. ``robot_where``/``robot_digest`` name the robot designed for;
    ``base_where`` the file ``T_s`` and ``u_max`` came from."""
    from omr_codegen import __version__
    from omr_codegen.spec import INPUT_GAIN_UNITS

    c, r, a = design.controller, design.reasons, design.analysis
    target = design.target
    verdict = "met" if design.meets_target else "MISSED: " + "; ".join(design.misses)

    def why(key: str) -> list[str]:
        return [f"# {line}" for line in _wrap(r[key])]

    lines = [
        f"# Gains designed by omr-codegen {__version__} (`omr-codegen gains --design`) for the robot",
        f"# {robot_where} (sha256 {robot_digest[:16]}) from its derived model; T_s and u_max from {base_where}.",
        f"# Design target: window [1/{target.window:g}, {target.window:g}], damping >= {target.damping:g}, "
        f"decay >= {target.decay:g} 1/s: {verdict}.",
        *[f"# {line}" for line in a.lines()],
        "",
        f"T_s = {c.T_s!r}          # s, sample time ({r['T_s']})",
        f"u_max = {c.u_max!r}        # V, motor voltage limit ({r['T_s']})",
        "",
        "[pofc]",
        *why("pofc.order"),
        f"order = {c.pofc.order}",
        *why("pofc.Lambda"),
        f"Lambda = {_numbers(c.pofc.Lambda)}",
        *why("pofc.K_d"),
        f"K_d = {_numbers(c.pofc.K_d)}",
        *why("pofc.omega_o"),
        f"omega_o = {_numbers(c.pofc.omega_o)}",
        *why("pofc.input_gain"),
        f"# units {', '.join(INPUT_GAIN_UNITS)} (eq. 1's M^-1)",
        f"input_gain = {_numbers(c.pofc.b_hat)}",
        "",
        "[rac]",
        *why("rac"),
        f"K_p = {_numbers(c.rac.K_p)}",
        f"K_d = {_numbers(c.rac.K_d)}",
    ]
    return "\n".join(lines) + "\n"


def _wrap(text: str, width: int = 96) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width) or [""]
