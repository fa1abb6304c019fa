"""The closed loop, linearised: the robot's sampled nominal loop with the POFC the tool
emits, and what it says about stability (docs/paper-decisions.md section 10).

The plant is eq. 1 at a frozen heading ``theta`` and turning rate ``thetadot``:
``M(theta) qdd + (C(theta, thetadot) + D(theta)) qd = g tau``, discretised exactly under
the zero-order hold of the sample time; ``g`` multiplies the plant's input matrix with the
controller held fixed (a gain the robot has and the controller does not know: a
battery, a motor constant, a wrong mass). The controller is the emitted one: each
channel's discrete observer as rounded into the C (:class:`~omr_codegen.lower.DiscreteObserver`)
and the law ``tau_j = (-K_d s_hat - w1_hat) / b_hat_j``. The allocation cancels
(``B(theta) B^+(theta) = I``), so in the linear loop the controller is three channel
blocks and the robot couples them through ``M`` and ``C + D`` in world axes; the
certificate checks that the emitted kernel's Jacobian is exactly this loop
(:func:`kernel_matches`).

The loop is closed on a grid of :data:`HEADINGS` headings, at rest and at a turning rate
(the reference's peak), because an asymmetric robot's ``M`` and ``D`` turn with it in
world axes. From its eigenvalues: the window of ``g`` in which every grid point is
stable (:class:`Window`), the same window with one sample of extra delay (a master that
passes values after every slave has stepped), per-channel gain windows (the loop-at-a-
time gain margins), phase margins, and every mode's damping and decay rate. It is
evidence from a linearisation (frozen heading, no saturation, the nominal model), not a
proof; the checks say so. :func:`closed_loop_checks` turns it into the certificate's
gate: stable for every ``g`` in :data:`GATE`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from omr_codegen.certificate import Certificate, Check
from omr_codegen.spec import CHANNELS, PofcGains, RobotSpec

if TYPE_CHECKING:  # the model and the lowering are imported where they are used: a cached
    # analysis (a certificate's) unpickles without SymPy
    from omr_codegen.lower import DiscreteObserver, Lowered
    from omr_codegen.model import RobotModel

__all__ = ["CLOSED_LOOP_CHECKS", "GATE", "HEADINGS", "ChannelLaw", "OperatingPoint", "Window", "Mode", "ChannelMargins",
           "ClosedLoopAnalysis", "channel_laws", "operating_points", "analyse_laws", "analyse",
           "closed_loop_checks", "kernel_matches", "peak_turning_rate", "predicted_errors"]

#: The plant-gain multipliers the certificate's gate requires the loop to be stable for.
GATE = (0.6, 1.6)

#: Frozen headings the loop is closed at, evenly spaced over half a turn: turning the
#: world axes by pi (x, y -> -x, -y) is a similarity of the whole loop, so a heading and
#: its opposite have the same eigenvalues (every 15 degrees).
HEADINGS = 12

#: The names of the certificate's closed-loop checks (:func:`closed_loop_checks`).
CLOSED_LOOP_CHECKS = (f"closed loop stable for g in [{GATE[0]:g}, {GATE[1]:g}]", "closed-loop model is the emitted POFC")

#: Ratio between neighbouring gains of the window scan; the edges are then bisected (an
#: unstable band narrower than this could be missed: the analysis is evidence, not proof).
SCAN_STEP = 1.1

#: Relative accuracy of a window edge after bisection.
EDGE_ACCURACY = 1e-3

#: The scan's range: a window edge beyond it is reported as 0 or infinity.
G_RANGE = (1e-3, 1e3)

#: Frequencies the phase margins are searched over, rad/s (up to the Nyquist frequency).
LOWEST_FREQUENCY = 1e-3


def peak_turning_rate() -> float:
    """The largest heading rate any shipped scenario's reference asks for, rad/s (the
    turning rate the certificate closes the loop at, besides rest)."""
    from omr_codegen.scenarios import SHIPPED, load_scenario

    peak = 0.0
    for name in SHIPPED:
        scenario = load_scenario(name)
        t = np.linspace(0.0, scenario.duration, 2001)
        _, dq_d, _ = scenario.reference(t)
        peak = max(peak, float(np.max(np.abs(dq_d[2]))))
    return peak


# --------------------------------------------------------------------------- #
# The pieces of the loop
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class ChannelLaw:
    """One channel of the POFC, linear, in its normalised form: the command
    ``v = k_e e + k_x . xhat`` the observer models as ``sdot = v + w1``, the observer
    ``xhat+ = Phi xhat + g_e e + g_v v``, and the torque ``tau = v / b_hat``.

    ``xhat`` is the channel's ``(e1_hat, e2_hat, w1_hat, ..., wp_hat)``.
    """

    channel: str
    Phi: np.ndarray
    g_e: np.ndarray
    g_v: np.ndarray
    k_e: float
    k_x: np.ndarray
    b_hat: float


def channel_laws(observers: Sequence[DiscreteObserver], gains: PofcGains) -> tuple[ChannelLaw, ...]:
    """The three :class:`ChannelLaw` of ``gains`` from its discrete observers (as
    emitted: ``Gamma_tau`` is ``b_hat`` times the normalised ``g_v``). The law is eq. 12,
    ``v = -K_d (e2_hat + lambda_{p+1} (e - e1_hat)) - w1_hat``."""
    p = gains.order
    laws = []
    for j, obs in enumerate(observers):
        kd, top, b = float(gains.K_d[j]), float(obs.gains[p + 1]), float(gains.b_hat[j])
        k_x = np.zeros(p + 2)
        k_x[0], k_x[1], k_x[2] = kd * top, -kd, -1.0
        laws.append(ChannelLaw(channel=obs.channel, Phi=np.array(obs.Phi, dtype=float),
                               g_e=np.array(obs.Gamma_e, dtype=float), g_v=np.array(obs.Gamma_tau, dtype=float) / b,
                               k_e=-kd * top, k_x=k_x, b_hat=b))
    return tuple(laws)


@dataclass(frozen=True)
class OperatingPoint:
    """Eq. 1 at a frozen heading (rad) and turning rate (rad/s): ``M`` and ``C + D``,
    3x3, world axes, the robot's values in."""

    heading: float
    turning_rate: float
    M: np.ndarray
    CD: np.ndarray


def operating_points(model: RobotModel, robot: RobotSpec, turning_rates: Sequence[float],
                     headings: int = HEADINGS) -> tuple[OperatingPoint, ...]:
    """:class:`OperatingPoint` for each of ``headings`` headings evenly spaced over
    [0, pi) (see :data:`HEADINGS`) and each turning rate, from the derived model at ``robot``'s values (translational velocity
    zero: the linearisation's frozen state)."""
    from omr_codegen.model import per_robot

    f_M, f_CD = per_robot(model, robot, "operating-point functions", lambda: _point_functions(model, robot))
    points = []
    for k in range(headings):
        theta = math.pi * k / headings
        for rate in turning_rates:
            args = (theta, 0.0, 0.0, float(rate))
            points.append(OperatingPoint(theta, float(rate), f_M(*args), f_CD(*args)))
    return tuple(points)


def _point_functions(model: RobotModel, robot: RobotSpec) -> tuple[Callable[..., np.ndarray], Callable[..., np.ndarray]]:
    """``M`` and ``C + D`` at ``robot``'s values as NumPy functions of ``(theta, *dq)``,
    lambdified from the floating-point matrices (:func:`~omr_codegen.model.numeric_matrices`)."""
    from omr_codegen.model import DQ, Q, numeric_matrices

    num = numeric_matrices(model, robot)
    symbols = (Q[2], *DQ)
    return _lambdify(symbols, num["M"]), _lambdify(symbols, num["C"] + num["D"])


def _lambdify(symbols: tuple, mat) -> Callable[..., np.ndarray]:
    import sympy as sp

    fn = sp.lambdify(symbols, mat, "numpy")
    return lambda *a: np.array(fn(*a), dtype=float).reshape(3, 3)


def _distinct(points: Sequence[OperatingPoint]) -> list[OperatingPoint]:
    """``points`` without repeats (a symmetric robot's matrices do not change with the
    heading): equal to 1e-12 relative."""
    out: list[OperatingPoint] = []
    for p in points:
        scale = max(np.abs(p.M).max(), np.abs(p.CD).max(), 1e-300)
        if not any(np.abs(p.M - o.M).max() <= 1e-12 * scale and np.abs(p.CD - o.CD).max() <= 1e-12 * scale
                   for o in out):
            out.append(p)
    return out


def _zoh(A: np.ndarray, B: np.ndarray, T_s: float) -> tuple[np.ndarray, np.ndarray]:
    import scipy.linalg

    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = A, B
    E = scipy.linalg.expm(aug * T_s)
    return E[:n, :n], E[:n, n:]


@dataclass(frozen=True)
class _Blocks:
    """The loop's pieces as stacked arrays: the discrete plant per operating point
    (``Ad`` P x 6 x 6, ``Bd`` P x 6 x 3) and the controller (``Ac``, ``Bc``, ``Cc``, ``Dc``:
    ``xc+ = Ac xc + Bc q``, ``tau = Cc xc + Dc q``)."""

    Ad: np.ndarray
    Bd: np.ndarray
    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray


def _controller(laws: Sequence[ChannelLaw]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The three channel laws as one linear controller, channel-major state:
    ``xc+ = Ac xc + Bc e``, ``tau = Cc xc + Dc e`` (the observer fed its own command)."""
    n = len(laws[0].k_x)
    NX = 3 * n
    Ac, Bc, Cc, Dc = np.zeros((NX, NX)), np.zeros((NX, 3)), np.zeros((3, NX)), np.zeros((3, 3))
    for j, law in enumerate(laws):
        s = slice(j * n, (j + 1) * n)
        Ac[s, s] = law.Phi + np.outer(law.g_v, law.k_x)
        Bc[s, j] = law.g_e + law.g_v * law.k_e
        Cc[j, s] = law.k_x / law.b_hat
        Dc[j, j] = law.k_e / law.b_hat
    return Ac, Bc, Cc, Dc


def _blocks(points: Sequence[OperatingPoint], laws: Sequence[ChannelLaw], T_s: float) -> _Blocks:
    Ad, Bd = [], []
    for p in points:
        Mi = np.linalg.inv(p.M)
        A = np.zeros((6, 6))
        A[:3, 3:] = np.eye(3)
        A[3:, 3:] = -Mi @ p.CD
        B = np.zeros((6, 3))
        B[3:] = Mi
        a, b = _zoh(A, B, T_s)
        Ad.append(a)
        Bd.append(b)
    return _Blocks(np.array(Ad), np.array(Bd), *_controller(laws))


def _loop(blocks: _Blocks, G: np.ndarray, delay: int = 0) -> np.ndarray:
    """The closed-loop state matrices, ``(..., P, N, N)`` for plant-input gains ``G``
    (``(..., 3, 3)``, world axes) and ``delay`` samples (0 or 1) between the controller's
    output and the plant."""
    G = np.asarray(G, dtype=float)
    lead = G.shape[:-2]
    P = blocks.Ad.shape[0]
    NX = blocks.Ac.shape[0]
    n = 6 + NX + 3 * delay
    A = np.zeros((*lead, P, n, n))
    BdG = np.einsum("pij,...jk->...pik", blocks.Bd, G)
    A[..., :6, :6] = blocks.Ad
    if delay == 0:
        A[..., :6, :3] += BdG @ blocks.Dc
        A[..., :6, 6:6 + NX] = BdG @ blocks.Cc
    else:
        A[..., :6, 6 + NX:] = BdG
        A[..., 6 + NX:, :3] = blocks.Dc
        A[..., 6 + NX:, 6:6 + NX] = blocks.Cc
    A[..., 6:6 + NX, :3] = blocks.Bc
    A[..., 6:6 + NX, 6:6 + NX] = blocks.Ac
    return A


def _radius(blocks: _Blocks, G: np.ndarray, delay: int = 0) -> np.ndarray:
    """The largest spectral radius over the operating points, per gain matrix in ``G``."""
    eig = np.linalg.eigvals(_loop(blocks, G, delay))
    return np.abs(eig).max(axis=(-1, -2))


# --------------------------------------------------------------------------- #
# What the loop says
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class Window:
    """The connected range ``[low, high]`` of a plant-gain multiplier around 1 in which
    the loop is stable at every operating point; ``low`` 0 or ``high`` inf where no edge
    lies inside :data:`G_RANGE`."""

    low: float
    high: float

    def contains(self, low: float, high: float) -> bool:
        return self.low < low and self.high > high

    @property
    def centre(self) -> float:
        """The geometric centre (the multiplier that would put the window symmetric about 1
        in ratio); for a window without a lower edge, the multiplier that puts its upper
        edge at 9 (3 times beyond the design target's 3)."""
        if self.low <= 0:
            return self.high / 9.0 if math.isfinite(self.high) else 1.0
        if not math.isfinite(self.high):
            return self.low * 9.0
        return math.sqrt(self.low * self.high)

    def text(self) -> str:
        lo = "0" if self.low <= 0 else f"{self.low:.3g}"
        hi = "inf" if not math.isfinite(self.high) else f"{self.high:.3g}"
        return f"[{lo}, {hi}]"

    def as_dict(self) -> dict[str, float | None]:
        return {"low": self.low, "high": self.high if math.isfinite(self.high) else None}


def _window(radius: Callable[[np.ndarray], np.ndarray]) -> Window | None:
    """The :class:`Window` of a family ``radius(gs) -> spectral radii``; None when the loop
    is unstable at g = 1. Each side is scanned outward from 1 in steps of
    :data:`SCAN_STEP`, eight gains at a time, up to the first unstable one, and the edge
    then narrowed to :data:`EDGE_ACCURACY` (eight gains inside the bracket a round)."""
    if radius(np.array([1.0]))[0] >= 1.0:
        return None
    edges = []
    for direction in (1, -1):
        inside, outside = 1.0, None
        while outside is None:
            batch = inside * SCAN_STEP ** (direction * np.arange(1, 9, dtype=float))
            batch = batch[(batch >= G_RANGE[0] / SCAN_STEP) & (batch <= G_RANGE[1] * SCAN_STEP)]
            if not len(batch):
                break
            stable = radius(batch) < 1.0
            if stable.all():
                inside = float(batch[-1])
                continue
            i = int(np.argmin(stable))
            inside, outside = (inside if i == 0 else float(batch[i - 1])), float(batch[i])
        if outside is None:
            edges.append(math.inf if direction > 0 else 0.0)
            continue
        while abs(math.log(outside / inside)) > EDGE_ACCURACY:  # eight gains a round: the bracket shrinks 9x
            trial = inside * (outside / inside) ** (np.arange(1, 9) / 9.0)
            stable = radius(trial) < 1.0
            i = int(np.argmin(stable)) if not stable.all() else 8
            inside, outside = (inside if i == 0 else float(trial[i - 1])), (outside if i == 8 else float(trial[i]))
        edges.append(inside)
    return Window(low=edges[1], high=edges[0])


@dataclass(frozen=True)
class Mode:
    """One closed-loop mode at g = 1: the channel whose states carry most of it, its
    damping ratio, decay rate (1/s) and frequency (rad/s, of ``s = ln z / T_s``), and the
    operating point."""

    channel: str
    damping: float
    decay: float
    frequency: float
    heading: float
    turning_rate: float

    def text(self) -> str:
        return (f"{self.channel}: damping {self.damping:.3g}, decay {self.decay:.3g} 1/s at {self.frequency:.3g} "
                f"rad/s (heading {math.degrees(self.heading):.0f} deg, turning {self.turning_rate:g} rad/s)")

    def as_dict(self) -> dict[str, float | str]:
        return {"channel": self.channel, "damping": self.damping, "decay": self.decay, "frequency": self.frequency,
                "heading_deg": math.degrees(self.heading), "turning_rate": self.turning_rate}


def _modes(blocks: _Blocks, points: Sequence[OperatingPoint], T_s: float) -> list[Mode]:
    A = _loop(blocks, np.eye(3))
    NX = blocks.Ac.shape[0]
    n = NX // 3
    groups = [np.r_[j, 3 + j, 6 + j * n + np.arange(n)] for j in range(3)]
    modes = []
    for k, p in enumerate(points):
        z, V = np.linalg.eig(A[k])
        for i, zi in enumerate(z):
            if abs(zi) < 1e-300:
                continue  # a dead-beat mode: gone after one sample
            s = np.log(complex(zi)) / T_s
            weight = [float(np.sum(np.abs(V[g, i]) ** 2)) for g in groups]
            damping = float(-s.real / abs(s)) if abs(s) > 0 else 0.0  # z = 1: an integrator, never decays
            modes.append(Mode(CHANNELS[int(np.argmax(weight))], damping, float(-s.real), float(abs(s.imag)),
                              p.heading, p.turning_rate))
    return modes


@dataclass(frozen=True)
class ChannelMargins:
    """One channel's loop-at-a-time margins (the loop broken at that channel's plant
    input, the others closed): the gain window of that channel alone and the smallest
    phase margin (degrees) over its gain crossovers and the operating points; None
    where the loop gain never crosses 1."""

    channel: str
    gain: Window | None
    phase_margin: float | None
    crossover: float | None

    def text(self) -> str:
        gain = self.gain.text() if self.gain else "unstable"
        pm = "no crossover" if self.phase_margin is None else \
            f"phase margin {self.phase_margin:.1f} deg at {self.crossover:.3g} rad/s"
        return f"{self.channel}: gain {gain}, {pm}"

    def as_dict(self) -> dict[str, object]:
        return {"channel": self.channel, "gain": self.gain.as_dict() if self.gain else None,
                "phase_margin_deg": self.phase_margin, "crossover": self.crossover}


def _frequency_response(A: np.ndarray, b: np.ndarray, c: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``c (z I - A)^-1 b`` at every ``z`` (one batched linear solve)."""
    n = len(b)
    x = np.linalg.solve(z[:, None, None] * np.eye(n) - A, np.broadcast_to(b.astype(complex), (len(z), n))[..., None])
    return x[..., 0] @ c


def _phase_margin(blocks: _Blocks, j: int, T_s: float) -> tuple[float | None, float | None]:
    """The smallest phase margin of channel ``j``'s loop gain ``L = -T`` (``T`` from an
    input injected at the plant's channel j to the controller's tau_j, the other channels
    closed) over all operating points, and its crossover frequency."""
    G = np.eye(3)
    G[j, j] = 0.0
    A = _loop(blocks, G)
    P, n = A.shape[0], A.shape[-1]
    NX = blocks.Ac.shape[0]
    Bw = np.zeros((P, n))
    Bw[:, :6] = blocks.Bd[:, :, j]
    Cy = np.zeros(n)
    Cy[:3] = blocks.Dc[j]
    Cy[6:6 + NX] = blocks.Cc[j]
    w = np.geomspace(LOWEST_FREQUENCY, math.pi / T_s * (1 - 1e-9), 160)
    best: tuple[float | None, float | None] = (None, None)
    for k in range(P):
        def loop_gain(freqs: np.ndarray) -> np.ndarray:
            return -_frequency_response(A[k], Bw[k], Cy, np.exp(1j * freqs * T_s))

        mag = np.log(np.abs(loop_gain(w)))
        for i in np.nonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))[0]:
            lo, hi, above = float(w[i]), float(w[i + 1]), mag[i] > 0
            for _ in range(14):  # bisect |L| = 1 to 1e-4 relative in frequency
                mid = math.sqrt(lo * hi)
                if (np.abs(loop_gain(np.array([mid])))[0] > 1) == above:
                    lo = mid
                else:
                    hi = mid
            crossover = math.sqrt(lo * hi)
            phase = float(np.angle(loop_gain(np.array([crossover]))[0]))
            margin = abs(math.degrees(math.remainder(phase + math.pi, 2 * math.pi)))
            if best[0] is None or margin < best[0]:
                best = (margin, crossover)
    return best


@dataclass(frozen=True)
class ClosedLoopAnalysis:
    """What the linearised sampled loop says (see the module docstring).

    ``radius`` is the largest spectral radius at g = 1; ``window`` the common plant-gain
    window (None: unstable at g = 1) and ``delayed`` the same with one sample of delay;
    ``channels`` the per-channel margins; ``modes`` every mode at g = 1 (the least damped
    and the slowest first: :attr:`least_damped`, :attr:`slowest`).
    """

    T_s: float
    headings: int
    turning_rates: tuple[float, ...]
    radius: float
    window: Window | None
    delayed: Window | None
    channels: tuple[ChannelMargins, ...]
    modes: tuple[Mode, ...]

    @property
    def least_damped(self) -> Mode:
        return min(self.modes, key=lambda m: (m.damping, m.decay))

    @property
    def slowest(self) -> Mode:
        return min(self.modes, key=lambda m: (m.decay, m.damping))

    def where(self) -> str:
        rates = " and ".join("at rest" if r == 0 else f"turning at {r:g} rad/s" for r in self.turning_rates)
        return f"{self.headings} frozen headings, {rates}"

    def summary(self) -> str:
        """One line for the stamp of generated files."""
        win = self.window.text() if self.window else f"none (spectral radius {self.radius:.4g} at g = 1)"
        delayed = self.delayed.text() if self.delayed else "none"
        return (f"stable for g in {win}, with one sample of delay {delayed}; "
                f"least damped {self.least_damped.damping:.2g}, slowest decay {self.slowest.decay:.2g} 1/s")

    def lines(self) -> list[str]:
        """The analysis in a few lines of text (``verify``)."""
        out = [f"Closed loop, linearised ({self.where()}; T_s = {self.T_s:g} s):",
               f"  spectral radius at g = 1: {self.radius:.6g}",
               f"  stable for plant-gain multipliers g in "
               f"{self.window.text() if self.window else 'none'}; with one sample of delay "
               f"{self.delayed.text() if self.delayed else 'none'}"]
        out += [f"  {m.text()}" for m in self.channels]
        out.append(f"  least damped mode: {self.least_damped.text()}")
        out.append(f"  slowest mode: {self.slowest.text()}")
        return out

    def as_dict(self) -> dict[str, object]:
        return {
            "T_s": self.T_s, "headings": self.headings, "turning_rates": list(self.turning_rates),
            "spectral_radius": self.radius, "window": self.window.as_dict() if self.window else None,
            "delayed_window": self.delayed.as_dict() if self.delayed else None,
            "channels": [c.as_dict() for c in self.channels],
            "least_damped": self.least_damped.as_dict(), "slowest": self.slowest.as_dict(),
            "modes": [m.as_dict() for m in self.modes],
        }


def analyse_laws(points: Sequence[OperatingPoint], laws: Sequence[ChannelLaw], T_s: float,
                 margins: bool = True, delayed: bool = True) -> ClosedLoopAnalysis:
    """The :class:`ClosedLoopAnalysis` of ``laws`` on the robot at ``points``
    (``margins`` and ``delayed`` False skip the phase margins and the delayed window,
    for a design search: they come out None)."""
    distinct = _distinct(points)
    blocks = _blocks(distinct, laws, T_s)

    def scaled(j: int | None, delay: int = 0) -> Callable[[np.ndarray], np.ndarray]:
        def radius(gs: np.ndarray) -> np.ndarray:
            G = np.zeros((len(gs), 3, 3))
            G[:] = np.eye(3)
            if j is None:
                G *= gs[:, None, None]
            else:
                G[:, j, j] = gs
            return _radius(blocks, G, delay)
        return radius

    radius = float(scaled(None)(np.array([1.0]))[0])
    window = _window(scaled(None))
    delayed_window = _window(scaled(None, 1)) if delayed else None
    channels = []
    for j, ch in enumerate(CHANNELS):
        gain = _window(scaled(j))
        pm, wc = _phase_margin(blocks, j, T_s) if margins and gain is not None else (None, None)
        channels.append(ChannelMargins(ch, gain, pm, wc))
    rates = tuple(sorted({p.turning_rate for p in points}))
    headings = len({p.heading for p in points})
    return ClosedLoopAnalysis(T_s, headings, rates, radius, window, delayed_window, tuple(channels),
                              tuple(_modes(blocks, distinct, T_s)))


def predicted_errors(point: OperatingPoint, laws: Sequence[ChannelLaw], T_s: float, dq_d: np.ndarray,
                     ddq_d: np.ndarray, window: slice) -> tuple[float, float, float]:
    """The largest tracking error per channel (m, m, rad) over the samples ``window`` of
    the linear loop at ``point`` following a reference with rates ``dq_d`` and
    accelerations ``ddq_d`` (3 x n, world axes, per sample): the error obeys the closed
    loop driven by the torque the reference needs, ``M qdd_d + (C + D) qd_d``, at the
    plant's input (held over each sample), from rest. A prediction of the nominal,
    unsaturated steady error: what the observer leaves of the reference's disturbance."""
    blocks = _blocks([point], laws, T_s)
    A = _loop(blocks, np.eye(3))[0]
    need = point.M @ ddq_d + point.CD @ dq_d
    drive = np.zeros((A.shape[0], 3))
    drive[:6] = blocks.Bd[0]
    x = np.zeros(A.shape[0])
    errors = np.zeros((dq_d.shape[1], 3))
    for k in range(dq_d.shape[1]):
        errors[k] = x[:3]
        x = A @ x - drive @ need[:, k]
    worst = np.abs(errors[window]).max(axis=0)
    return float(worst[0]), float(worst[1]), float(worst[2])


def analyse(lowered: Lowered, turning_rate: float | None = None) -> ClosedLoopAnalysis:
    """The :class:`ClosedLoopAnalysis` of ``lowered``'s POFC (its emitted observers and
    gains) on its robot's nominal model, at rest and at ``turning_rate`` (rad/s; by
    default :func:`peak_turning_rate`)."""
    rate = peak_turning_rate() if turning_rate is None else turning_rate
    points = operating_points(lowered.model, lowered.robot, (0.0, rate))
    laws = channel_laws(lowered.observers, lowered.controller.pofc)
    return analyse_laws(points, laws, lowered.controller.T_s)


def kernel_matches(lowered: Lowered, headings: int = HEADINGS) -> float:
    """The largest relative difference between the emitted POFC kernel's Jacobian (at
    ``xhat = 0``, ``q = q_d`` at each heading) and the linear law :func:`analyse` closes
    the loop with: ``u = B^+(theta) (Cc xhat + Dc e)``, ``xhat+ = Ac xhat + Bc e``."""
    import casadi as ca

    from omr_codegen.lower import to_body

    fn = lowered.pofc
    Ac, Bc, Cc, Dc = _controller(channel_laws(lowered.observers, lowered.controller.pofc))
    NX = Ac.shape[0]
    n = NX // 3
    # the kernel's state is quantity-major (xhat[3 k + j]); the blocks are channel-major
    perm = np.array([3 * k + j for j in range(3) for k in range(n)])
    xhat, q, q_d = ca.SX.sym("xhat", NX), ca.SX.sym("q", 3), ca.SX.sym("q_d", 3)
    u, x_next, _ = fn(xhat, q, q_d)
    jac = ca.Function("pofc_jacobian", [xhat, q, q_d], [ca.jacobian(u, xhat), ca.jacobian(u, q), ca.jacobian(x_next, xhat),
                                              ca.jacobian(x_next, q)])
    P0 = np.array(lowered.allocation.P0.evalf(20).tolist(), dtype=float)
    worst = 0.0
    for k in range(headings):
        theta = 2 * math.pi * k / headings
        point = np.array([0.0, 0.0, theta])
        Ju_x, Ju_q, Jx_x, Jx_q = (np.array(m, dtype=float) for m in jac(np.zeros(NX), point, point))
        c, s = math.cos(theta), math.sin(theta)
        alloc = P0 @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # B^+(theta) = P0 T(theta)^T
        pairs = ((Ju_x[:, perm], alloc @ Cc), (Ju_q, alloc @ Dc), (Jx_x[perm][:, perm], Ac), (Jx_q[perm], Bc))
        for got, want in pairs:
            scale = max(np.abs(want).max(), 1e-300)
            worst = max(worst, float(np.abs(got - want).max() / scale))
    return worst


def closed_loop_checks(lowered: Lowered, analysis: ClosedLoopAnalysis) -> Certificate:
    """The certificate's closed-loop checks for ``lowered`` and its ``analysis``:

    - **closed loop stable for g in [0.6, 1.6]**: the gate; every operating point's
      spectral radius below 1 for every plant-gain multiplier in :data:`GATE`;
    - **closed-loop model is the emitted POFC**: the kernel's Jacobian equals the linear
      law the loop was closed with (:func:`kernel_matches`), to 1e-9 relative.
    """
    lo, hi = GATE
    ok = analysis.window is not None and analysis.window.contains(lo, hi)
    found = (f"stable for g in {analysis.window.text()}" if analysis.window else
             f"unstable at g = 1 (spectral radius {analysis.radius:.6g})")
    detail = (f"{found}, required [{lo:g}, {hi:g}]; the sampled nominal loop linearised at {analysis.where()} "
              f"(exact ZOH plant at T_s, the emitted observer and law; gains scanned in {100 * (SCAN_STEP - 1):.0f} % "
              f"steps, edges narrowed to {100 * EDGE_ACCURACY:.1g} %): evidence from a linearisation, not a proof")
    checks = [Check(CLOSED_LOOP_CHECKS[0], ok, detail)]
    mismatch = kernel_matches(lowered)
    checks.append(Check(CLOSED_LOOP_CHECKS[1], mismatch <= 1e-9,
                        f"the kernel's Jacobian at xhat = 0 and {HEADINGS} headings over a turn equals the analysed law to "
                        f"{mismatch:.2g} relative (tolerance 1e-9)"))
    return Certificate(tuple(checks))
