"""Independent NumPy implementations of the discrete POFC and RAC laws.

Written from docs/paper-decisions.md (sections 2, 4-6) and the paper's printed
formulas, not from omr_codegen: B from eq. 1 as printed, gains from math.comb, the
observer matrices typed from the reconstructed eq. 9, the ZOH by scipy.linalg.expm,
and B^-1 by a linear solve.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm


def B_paper(theta: float, L_0: float) -> np.ndarray:
    c, s, r3 = math.cos(theta), math.sin(theta), math.sqrt(3.0)
    return 0.5 * np.array([[-c - r3 * s, -c + r3 * s, 2 * c],
                           [-s + r3 * c, -s - r3 * c, 2 * s],
                           [2 * L_0, 2 * L_0, 2 * L_0]])


def observer_matrices(p: int, omega: float, Lam: float):
    """Continuous observer x' = F x + G [e, tau] for one channel, states [e1, e2, w1..wp]."""
    lam = [math.comb(p + 2, i) * omega ** (p + 2 - i) for i in range(p + 2)]
    n = p + 2
    F = np.zeros((n, n))
    G = np.zeros((n, 2))
    # e1' = e2 - Lam e1 + (lam_{p+1} - Lam)(e - e1)
    F[0, 0] = -Lam - (lam[p + 1] - Lam)
    F[0, 1] = 1.0
    G[0, 0] = lam[p + 1] - Lam
    # e2' = tau + w1 + lam_p (e - e1)
    F[1, 0] = -lam[p]
    F[1, 2] = 1.0
    G[1, 0] = lam[p]
    G[1, 1] = 1.0
    # w_k' = w_{k+1} + lam_{p-k} (e - e1)
    for k in range(1, p + 1):
        row = 1 + k
        F[row, 0] = -lam[p - k]
        G[row, 0] = lam[p - k]
        if k < p:
            F[row, row + 1] = 1.0
    return F, G, lam


def zoh(F: np.ndarray, G: np.ndarray, Ts: float):
    n, m = G.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = F, G
    E = expm(aug * Ts)
    return E[:n, :n], E[:n, n:]


def heading_error(q, q_d) -> np.ndarray:
    """``q - q_d`` with the heading error wrapped to (-pi, pi] (the controllers do this so
    that they do not depend on how many turns have been made)."""
    e = np.asarray(q, float) - np.asarray(q_d, float)
    r = math.remainder(e[2], 2 * math.pi)
    e[2] = r + 2 * math.pi if r <= -math.pi else r
    return e


def layout_J(theta: float, wheels, n: float = 1.0, r: float = 1.0) -> np.ndarray:
    """The wheel Jacobian (motor speeds per qdot, N x 3) of the rolling constraint
    ``(r/n) phidot_i = t_i . v_contact_i``, ``t_i = d_i + tan(roller_i) d_i_perp``, for
    ``wheels`` given as (x, y, heading, roller) in m and rad, body frame."""
    c, s = math.cos(theta), math.sin(theta)
    R_T = np.array([[c, s], [-s, c]])
    rows = []
    for x, y, h, rho in wheels:
        t = np.array([math.cos(h), math.sin(h)]) + math.tan(rho) * np.array([-math.sin(h), math.cos(h)])
        rows.append((n / r) * np.concatenate([t @ R_T, [t @ np.array([-y, x])]]))
    return np.array(rows)


def B_layout(theta: float, wheels) -> np.ndarray:
    """B of eq. 1 for any layout: ``(r/n) J^T``, 3 x N (volts to eq. 1's tau)."""
    return layout_J(theta, wheels).T


def layout_matrices(robot: dict, wheels, theta: float, dtheta: float):
    """M, C, D, B from the Jacobian: M = (diag(m, m, I_v) + I_0 J^T J)/p2,
    C = I_0 J^T Jdot / p2, D = (b_0 + k_t k_b/R_a) J^T J / p2, B = (k_t/R_a) J^T / p2."""
    m, I_v, r, I_0 = (robot[k] for k in ("m", "I_v", "r", "I_0"))
    k_t, k_b, n, b_0, R_a = (robot[k] for k in ("k_t", "k_b", "n", "b_0", "R_a"))
    p2 = n * k_t / (r * R_a)
    J = layout_J(theta, wheels, n, r)
    eps = 1e-6  # Jdot = dJ/dtheta dtheta, by a central difference of the closed form
    dJ = (layout_J(theta + eps, wheels, n, r) - layout_J(theta - eps, wheels, n, r)) / (2 * eps)
    M = (np.diag([m, m, I_v]) + I_0 * J.T @ J) / p2
    C = I_0 * J.T @ (dJ * dtheta) / p2
    D = (b_0 + k_t * k_b / R_a) * J.T @ J / p2
    return M, C, D, (k_t / R_a) * J.T / p2


class PofcReference:
    """Discrete POFC; state per channel [e1, e2, w1..wp]. ``L_0`` gives the paper's
    B (eq. 1 as printed); ``B_of``, a function of theta, any layout's, allocated by
    the Moore-Penrose pseudo-inverse (for a B of full row rank, B^T (B B^T)^-1).
    ``b_hat`` is the input gain per channel (docs/paper-decisions.md section 10): the
    observer's second line ``d/dt e2_hat = b tau + w1_hat + lambda_p e_tilde`` and the
    law divided by b (1: the paper's)."""

    def __init__(self, L_0, Lambda, K_d, omega, p, Ts, u_max, B_of=None, b_hat=(1.0, 1.0, 1.0)):
        self.L_0, self.K_d, self.p, self.u_max = L_0, np.array(K_d), p, u_max
        self.b_hat = np.array(b_hat, dtype=float)
        self.B_of = B_of or (lambda theta: B_paper(theta, L_0))
        self.Phi, self.Gam, self.lam = [], [], []
        for j in range(3):
            F, G, lam = observer_matrices(p, omega[j], Lambda[j])
            G = G.copy()
            G[:, 1] *= b_hat[j]
            Phi, Gam = zoh(F, G, Ts)
            self.Phi.append(Phi)
            self.Gam.append(Gam)
            self.lam.append(lam)
        self.x = np.zeros((3, p + 2))

    def step(self, q, q_d):
        q, q_d = np.asarray(q, float), np.asarray(q_d, float)
        e = heading_error(q, q_d)
        et = e - self.x[:, 0]
        tau = np.array([(-self.K_d[j] * (self.x[j, 1] + self.lam[j][self.p + 1] * et[j]) - self.x[j, 2])
                        / self.b_hat[j] for j in range(3)])
        B = self.B_of(q[2])
        u = np.clip(np.linalg.pinv(B) @ tau, -self.u_max, self.u_max)
        tau_applied = B @ u
        w = self.x[:, 2].copy()
        for j in range(3):
            self.x[j] = self.Phi[j] @ self.x[j] + self.Gam[j] @ np.array([e[j], tau_applied[j]])
        return u, w

    def state_quantity_major(self) -> np.ndarray:
        return self.x.T.reshape(-1)


def eq1_matrices(robot: dict, theta: float, dtheta: float):
    """M, C, D, B of eq. 1 as printed in the paper, at one state."""
    m, I_v, r, L_0, I_0 = (robot[k] for k in ("m", "I_v", "r", "L_0", "I_0"))
    k_t, k_b, n, b_0, R_a = (robot[k] for k in ("k_t", "k_b", "n", "b_0", "R_a"))
    p0 = n**2 * I_0 / r**2
    p1 = n**2 / r**2 * (b_0 + k_t * k_b / R_a)
    p2 = n * k_t / (r * R_a)
    M = np.diag([1.5 * p0 + m, 1.5 * p0 + m, 3 * p0 * L_0**2 + I_v]) / p2
    C = np.array([[0, 1.5 * p0 * dtheta, 0], [-1.5 * p0 * dtheta, 0, 0], [0, 0, 0]]) / p2
    D = np.diag([1.5 * p1, 1.5 * p1, 3 * p1 * L_0**2]) / p2
    return M, C, D, B_paper(theta, L_0)


def rac_reference(robot: dict, Kp, Kd, u_max, q, dq, q_d, dq_d, ddq_d, wheels=None):
    """u = B^+ [M (qdd_d - Kd edot - Kp e) + (C + D) dq], from eq. 1 as printed (or, with
    ``wheels``, from :func:`layout_matrices`), B^+ the pseudo-inverse."""
    q, dq, q_d, dq_d, ddq_d = map(np.asarray, (q, dq, q_d, dq_d, ddq_d))
    if wheels is None:
        M, C, D, B = eq1_matrices(robot, q[2], dq[2])
    else:
        M, C, D, B = layout_matrices(robot, wheels, q[2], dq[2])
    a = ddq_d - np.asarray(Kd) * (dq - dq_d) - np.asarray(Kp) * heading_error(q, q_d)
    u = np.linalg.pinv(B) @ (M @ a + (C + D) @ dq)
    return np.clip(u, -u_max, u_max)


def eq1_rhs(robot: dict, u):
    """qdot, qddot of eq. 1 as printed, for constant voltages ``u`` (for solve_ivp)."""
    u = np.asarray(u, float)

    def f(t, s):
        q, dq = s[:3], s[3:]
        M, C, D, B = eq1_matrices(robot, q[2], dq[2])
        ddq = np.linalg.solve(M, B @ u - (C + D) @ dq)
        return np.concatenate([dq, ddq])

    return f


def circle_drive(t: float) -> list[float]:
    """Open-loop motor voltages (V) that drive a three-wheeled robot round and round
    while it turns: a voltage pattern rotating once in the circle scenario's 30 s over
    the three motors, 120 degrees apart, plus a common part that turns the body.
    Held over each sample by the caller."""
    phase = 2 * math.pi * t / 30.0
    return [6.0 * math.sin(phase + 2 * math.pi * i / 3) + 1.0 for i in range(3)]
