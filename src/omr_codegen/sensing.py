"""Hardware-like sensing for the co-simulation: what pose the controllers are given.

Off by default (:data:`PERFECT`): the controllers see the plant's true pose, and a run
is exactly what it was before this module existed. A scenario's ``[sensing]`` table
(:func:`load_sensing`) switches on one pose source:

- **Encoders and odometry** (``[sensing.encoders]``, as on the paper's robot): each
  motor shaft's true angle (the plant FMU's ``phi1 .. phiN``), plus optional Gaussian
  reading noise (``noise``, counts), is quantised to ``counts`` per motor turn (an
  incremental encoder's count, ``floor``); the firmware turns the count increments
  into a body-frame twist through the **nominal** wheel kinematics, the least-squares
  (pseudo-) inverse of the nominal body-frame wheel map ``W0`` (exact for three wheels),
  and integrates it in the world frame with its own (odometric) heading at the
  mid-point of the sample. The controllers see the odometry of ``delay`` samples ago
  (the CAN bus); before that, the start pose.
- **An external pose source** (``[sensing.vision]``, an overhead camera as Small Size
  robots have): frames captured at ``t_j = j / rate`` (the true pose, linearly
  interpolated between the plant's samples, plus Gaussian ``noise_xy`` in m and
  ``noise_theta`` in rad per frame), each available ``latency`` seconds later, the
  newest available held between frames; before the first, the start pose.

The two are not fused (a scenario enables one). Noise is reproducible: every draw
comes from ``numpy.random.default_rng`` seeded by :class:`numpy.random.SeedSequence`
of the table's ``seed`` and the caller's stream (a study passes the sample number),
encoder draws and vision draws from separate children, in sample / frame order. Vision
draws one frame's noise for each frame the controllers see: every frame of a camera no
faster than the loop (``rate * T_s <= 1``); of a faster one, only the newest at each
sample (the others are never seen), so a run's work is bounded by its samples whatever
the rate.

The nominal kinematics are what the firmware knows: the robot the FMUs were built
from, read from the plant FMU's parameter start values (``r``, ``n`` and each wheel's
``wheel<i>_x, _y, _heading, _roller``), never the values a study gives the plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np

from omr_codegen.errors import ConfigError
from omr_codegen.spec import number, refuse_unknown

__all__ = ["Encoders", "Vision", "Sensing", "PERFECT", "load_sensing", "nominal_wheel_map", "PoseSensor",
           "SAMPLED_KEYS"]

#: Largest counts per turn, delay (samples) and rate (Hz) accepted: beyond any encoder,
#: bus or camera.
MAX_COUNTS = 2**31 - 1
MAX_DELAY = 100_000
MAX_RATE = 1e6


@dataclass(frozen=True)
class Encoders:
    """Quantised motor-shaft encoders: ``counts`` per motor turn, the odometry given
    ``delay`` samples late, each reading with Gaussian noise of ``noise`` counts (std)."""

    counts: int = 1024
    delay: int = 0
    noise: float = 0.0


@dataclass(frozen=True)
class Vision:
    """An external pose source: frames at ``rate`` Hz, each ``latency`` s late, with
    Gaussian noise of ``noise_xy`` m and ``noise_theta`` rad (std)."""

    rate: float = 60.0
    latency: float = 0.030
    noise_xy: float = 0.0
    noise_theta: float = 0.0


@dataclass(frozen=True)
class Sensing:
    """A scenario's sensing: at most one of ``encoders`` and ``vision``; ``seed`` seeds the noise."""

    encoders: Encoders | None = None
    vision: Vision | None = None
    seed: int = 0

    @property
    def enabled(self) -> bool:
        """Do the controllers see anything but the true pose?"""
        return self.encoders is not None or self.vision is not None

    def as_dict(self) -> dict[str, Any]:
        """Plain data (a study's digest), ``{}`` when off."""
        out: dict[str, Any] = {}
        if self.encoders is not None:
            out["encoders"] = vars(self.encoders).copy()
        if self.vision is not None:
            out["vision"] = vars(self.vision).copy()
        if out:
            out["seed"] = self.seed
        return out

    def with_values(self, values: Mapping[str, float]) -> "Sensing":
        """This sensing with ``values`` (``sensing.<section>.<key>``, see
        :data:`SAMPLED_KEYS`) put in; integer keys are rounded to the nearest integer."""
        out = self
        for name, value in values.items():
            _, section, key = name.split(".")
            part = getattr(out, section)
            v = int(round(value)) if is_integer_key(name) else float(value)
            out = replace(out, **{section: replace(part, **{key: v})})
        return out


#: The sensing off: the controllers see the true pose.
PERFECT = Sensing()

_INTEGER_KEYS = {"counts", "delay"}


def is_integer_key(name: str) -> bool:
    """Is the sampled sensing option ``name`` (``sensing.<section>.<key>``) a whole
    number (encoder counts, a delay in samples), drawn as a real and rounded to the
    nearest integer (half to even)?"""
    return name.startswith("sensing.") and name.rpartition(".")[2] in _INTEGER_KEYS

#: Every sensing option a study may sample, with its lower bound (strict?) and upper bound.
SAMPLED_KEYS: dict[str, tuple[float, bool, float]] = {
    "sensing.encoders.counts": (1.0, False, float(MAX_COUNTS)),
    "sensing.encoders.delay": (0.0, False, float(MAX_DELAY)),
    "sensing.encoders.noise": (0.0, False, 1e6),
    "sensing.vision.rate": (0.0, True, MAX_RATE),
    "sensing.vision.latency": (0.0, False, 1e5),
    "sensing.vision.noise_xy": (0.0, False, 1e6),
    "sensing.vision.noise_theta": (0.0, False, 1e6),
}


def _integer(table: Mapping[str, Any], key: str, where: str, prefix: str, low: int, high: int, default: int) -> int:
    raw = table.get(key, default)
    if isinstance(raw, bool) or not isinstance(raw, int) or not low <= raw <= high:
        raise ConfigError(prefix + key, raw, f"an integer from {low:,} to {high:,}", where)
    return raw


def load_sensing(raw: Any, where: str) -> Sensing:
    """The :class:`Sensing` of a scenario's ``[sensing]`` table (``None``: off).

    Keys: ``seed`` (integer, default 0); ``[sensing.encoders]`` with ``counts``
    (default 1024), ``delay`` (samples, default 0), ``noise`` (counts, default 0);
    ``[sensing.vision]`` with ``rate`` (Hz, default 60), ``latency`` (s, default
    0.03), ``noise_xy`` (m), ``noise_theta`` (rad) (default 0). Raises
    :class:`ConfigError` naming the key (``sensing.encoders.counts``).
    """
    if raw is None:
        return PERFECT
    if not isinstance(raw, dict):
        raise ConfigError("[sensing]", raw, "a table", where)
    refuse_unknown(raw, {"seed", "encoders", "vision"}, where, "sensing.")
    seed = _integer(raw, "seed", where, "sensing.", 0, 2**63 - 1, 0)
    encoders = vision = None
    if "encoders" in raw:
        t = raw["encoders"]
        if not isinstance(t, dict):
            raise ConfigError("[sensing.encoders]", t, "a table (counts, delay, noise)", where)
        p = "sensing.encoders."
        refuse_unknown(t, {"counts", "delay", "noise"}, where, p)
        encoders = Encoders(counts=_integer(t, "counts", where, p, 1, MAX_COUNTS, 1024),
                            delay=_integer(t, "delay", where, p, 0, MAX_DELAY, 0),
                            noise=_optional(t, "noise", 0.0, where, p, strict=False, maximum=1e6))
    if "vision" in raw:
        t = raw["vision"]
        if not isinstance(t, dict):
            raise ConfigError("[sensing.vision]", t, "a table (rate, latency, noise_xy, noise_theta)", where)
        p = "sensing.vision."
        refuse_unknown(t, {"rate", "latency", "noise_xy", "noise_theta"}, where, p)
        vision = Vision(rate=_optional(t, "rate", 60.0, where, p, strict=True, maximum=MAX_RATE),
                        latency=_optional(t, "latency", 0.030, where, p, strict=False, maximum=1e5),
                        noise_xy=_optional(t, "noise_xy", 0.0, where, p, strict=False, maximum=1e6),
                        noise_theta=_optional(t, "noise_theta", 0.0, where, p, strict=False, maximum=1e6))
    if encoders is not None and vision is not None:
        raise ConfigError("[sensing]", "encoders and vision", "one pose source, [sensing.encoders] or "
                          "[sensing.vision] (fusing the two is not modelled)", where)
    return Sensing(encoders=encoders, vision=vision, seed=seed)


def _optional(table: Mapping[str, Any], key: str, default: float, where: str, prefix: str, *, strict: bool,
              maximum: float) -> float:
    if key not in table:
        return default
    return number(table, key, where, minimum=0.0, strict=strict, prefix=prefix, maximum=maximum)


def nominal_wheel_map(start: Mapping[str, float], count: int) -> np.ndarray:
    """The nominal body-frame wheel map ``W0`` (N x 3): motor-shaft speeds (rad/s)
    ``phidot = W0 [v_x, v_y, omega]`` for a body-frame twist, from the plant
    parameters ``start`` (``r``, ``n``, ``wheel<i>_x, _y, _heading, _roller``).

    Wheel i's rolling constraint ``(r / n) phidot_i = (A_i, B_i) . v_contact`` with
    ``(A_i, B_i) = d_i + tan(roller_i) d_i_perp`` and ``v_contact = (v_x - omega y_i,
    v_y + omega x_i)``.
    """
    gear = start["n"] / start["r"]
    rows = []
    for i in range(1, count + 1):
        h, rho = start[f"wheel{i}_heading"], start[f"wheel{i}_roller"]
        a = math.cos(h) - math.tan(rho) * math.sin(h)
        b = math.sin(h) + math.tan(rho) * math.cos(h)
        x, y = start[f"wheel{i}_x"], start[f"wheel{i}_y"]
        rows.append([gear * a, gear * b, gear * (b * x - a * y)])
    return np.array(rows)


@dataclass
class PoseSensor:
    """The pose the controllers see, sample by sample, for one run (see the module).

    ``sensing`` is the scenario's; ``wheel_map`` the nominal ``W0``
    (:func:`nominal_wheel_map`); ``T_s`` the sample time; ``n`` the last sample
    index; ``stream`` extra seed words (a study's sample number).
    """

    sensing: Sensing
    wheel_map: np.ndarray
    T_s: float
    n: int
    stream: Sequence[int] = ()
    _pose: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        enc_seq, vis_seq = np.random.SeedSequence([self.sensing.seed, *self.stream]).spawn(2)
        self._enc_rng, self._vis_rng = np.random.default_rng(enc_seq), np.random.default_rng(vis_seq)
        self._pinv = np.linalg.pinv(self.wheel_map)
        self._pinv_rows = self._pinv.tolist()   # the odometry runs on Python floats: 3-vectors
        self._true = np.zeros((self.n + 1, 3))   # the true pose at every sample so far
        self._odo: list[tuple[float, float, float]] = []  # the odometry at every sample so far
        self._count_prev: list[float] = []
        self._frame = -1
        self._held = np.zeros(3)

    @property
    def inverse_map(self) -> np.ndarray:
        """The odometry's map from shaft-angle increments to a body-frame displacement
        (3 x N): the pseudo-inverse of :attr:`wheel_map`."""
        return self._pinv

    def frames(self) -> int:
        """How many camera frames a run of samples 0 .. n captures (0 without vision):
        every frame up to the newest available at the last sample."""
        vis = self.sensing.vision
        if vis is None:
            return 0
        t = self.n * self.T_s
        return max(0, math.floor((t - vis.latency) * vis.rate + 1e-9 * self.T_s * vis.rate) + 1)

    def draws(self) -> tuple[np.ndarray, np.ndarray]:
        """Every random number a run draws, drawn at once from fresh generators of the
        same seeds, in the order :meth:`measure` draws them (for a master that measures
        in C): the encoders' reading noise, (n + 1) x N standard normals (none without
        noise), and the camera frames', one triple for each frame the run sees (at most one
        new frame a sample: min(:meth:`frames`, n + 1) x 3)."""
        enc_seq, vis_seq = np.random.SeedSequence([self.sensing.seed, *self.stream]).spawn(2)
        enc = self.sensing.encoders
        count = self.wheel_map.shape[0]
        encoders = (np.random.default_rng(enc_seq).standard_normal((self.n + 1) * count).reshape(self.n + 1, count)
                    if enc is not None and enc.noise > 0.0 else np.zeros((0, count)))
        frames = np.random.default_rng(vis_seq).standard_normal(3 * min(self.frames(), self.n + 1)).reshape(-1, 3)
        return encoders, frames

    def measure(self, k: int, pose: Sequence[float], phi: Sequence[float] | None) -> list[float]:
        """The measured pose at sample ``k`` (called for k = 0, 1, ... in order), given
        the plant's true ``pose`` and shaft angles ``phi`` (for encoders) at ``t_k``."""
        self._true[k] = pose
        if self.sensing.encoders is not None:
            return self._odometry(k, phi if phi is not None else ())
        return self._vision(k)

    def counts(self, phi: Sequence[float]) -> list[float]:
        """The encoders' counts for true shaft angles ``phi`` (rad), noise drawn in order."""
        enc = self.sensing.encoders
        assert enc is not None
        per_rad = enc.counts / (2 * math.pi)
        reading = [float(a) * per_rad for a in phi]
        if enc.noise > 0.0:
            reading = [r + enc.noise * z for r, z in zip(reading, self._enc_rng.standard_normal(len(reading)).tolist())]
        return [float(math.floor(r)) for r in reading]

    def _odometry(self, k: int, phi: Sequence[float]) -> list[float]:
        enc = self.sensing.encoders
        assert enc is not None
        c = self.counts(phi)
        if k == 0:
            x, y, th = self._true[0].tolist()  # the firmware starts from the known start pose
            self._odo.append((x, y, th))
        else:
            rad = 2 * math.pi / enc.counts
            dphi = [(a - b) * rad for a, b in zip(c, self._count_prev)]
            dx, dy, dth = (math.fsum(w * d for w, d in zip(row, dphi)) for row in self._pinv_rows)
            x, y, th = self._odo[k - 1]
            mid = th + dth / 2
            self._odo.append((x + math.cos(mid) * dx - math.sin(mid) * dy,
                              y + math.sin(mid) * dx + math.cos(mid) * dy, th + dth))
        self._count_prev = c
        return list(self._odo[max(k - enc.delay, 0)])

    def _vision(self, k: int) -> list[float]:
        vis = self.sensing.vision
        assert vis is not None
        t = k * self.T_s
        # The newest frame j available at t: j / rate + latency <= t (to 1e-9 of a sample).
        newest = math.floor((t - vis.latency) * vis.rate + 1e-9 * self.T_s * vis.rate)
        if newest < 0:
            return [float(v) for v in self._true[0]]
        if newest != self._frame:
            # one frame's noise for each frame a sample sees, in order: every frame when the
            # camera is no faster than the loop; the frames a faster one captures between two
            # samples are never seen and draw nothing, so the work is one frame a sample at most
            z = self._vis_rng.standard_normal(3)
            noise = np.array([vis.noise_xy * z[0], vis.noise_xy * z[1], vis.noise_theta * z[2]])
            s = min(newest / vis.rate / self.T_s, float(k))  # the capture time in samples
            i = min(int(math.floor(s)), k - 1) if k > 0 else 0
            w = s - i
            pose = self._true[i] if k == 0 else (1 - w) * self._true[i] + w * self._true[i + 1]
            self._held = pose + noise
            self._frame = newest
        return [float(v) for v in self._held]
