"""Reference trajectories of the paper's experiments, with their derivatives.

One module owns the references so the controllers, the co-simulation master, the
example data and the tests all see the same signals. A reference is a planar path
``(x_d, y_d)`` made of sinusoids plus a heading that is held at zero and then
ramps: ``theta_d = 0`` for ``t < t_rotate``, ``rate (t - t_rotate)`` after.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Reference:
    """``x_d = ax cos(wx t)``, ``y_d = ay sin(wy t)``, heading held then ramped.

    Lengths in m, frequencies in rad/s, ``t_rotate`` in s, ``rate`` in rad/s.
    """

    ax: float
    wx: float
    ay: float
    wy: float
    t_rotate: float
    rate: float

    def __call__(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_d, dq_d, ddq_d)`` at time(s) ``t``; each has a leading axis of 3."""
        t = np.asarray(t, dtype=float)
        ramp = t >= self.t_rotate
        q = np.stack([self.ax * np.cos(self.wx * t), self.ay * np.sin(self.wy * t),
                      np.where(ramp, self.rate * (t - self.t_rotate), 0.0)])
        dq = np.stack([-self.ax * self.wx * np.sin(self.wx * t), self.ay * self.wy * np.cos(self.wy * t),
                       np.where(ramp, self.rate, 0.0)])
        ddq = np.stack([-self.ax * self.wx**2 * np.cos(self.wx * t), -self.ay * self.wy**2 * np.sin(self.wy * t),
                        np.zeros_like(t)])
        return q, dq, ddq


#: Section 4.1: a 0.8 m circle in 30 s; heading held for 10 s, then 0.35 rad/s.
CIRCLE = Reference(ax=0.8, wx=math.pi / 15, ay=0.8, wy=math.pi / 15, t_rotate=10.0, rate=0.35)

#: Section 4.2: the lemniscate; heading held for 40 s, then pi/40 rad/s.
LEMNISCATE = Reference(ax=0.4, wx=math.pi / 40, ay=0.4, wy=math.pi / 20, t_rotate=40.0, rate=math.pi / 40)

REFERENCES = {"circle": CIRCLE, "lemniscate": LEMNISCATE}
