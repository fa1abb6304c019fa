"""An independent reconstruction of the sampled POFC loop, for tests/test_closedloop.py.

Written from docs/paper-decisions.md (sections 4, 5 and 10) and the closed form of
tests/reference.py, not from omr_codegen: the plant's M, C, D from the rolling-constraint
Jacobian (``reference.layout_matrices``), the observer typed from the reconstructed eq. 9
(``reference.observer_matrices``) with the input gain put into its second line by hand,
the ZOH by SciPy, and the law ``tau = (-K_d (e2 + lambda_{p+1} (e - e1)) - w1) / b``.
"""

from __future__ import annotations

import math

import numpy as np

from reference import layout_matrices, observer_matrices, zoh


def loop_matrix(robot: dict, wheels, theta: float, dtheta: float, T_s: float, p: int, Lambda, K_d, omega, b_hat,
                g=(1.0, 1.0, 1.0)) -> np.ndarray:
    """The closed-loop state matrix, state [q, qdot, xhat_x, xhat_y, xhat_theta], with the
    plant's input scaled by ``g`` per world channel."""
    M, C, D, _ = layout_matrices(robot, wheels, theta, dtheta)
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    A[3:, 3:] = -np.linalg.solve(M, C + D)
    B = np.zeros((6, 3))
    B[3:] = np.linalg.solve(M, np.diag(g))
    Ad, Bd = zoh(A, B, T_s)
    n = p + 2
    out = np.zeros((6 + 3 * n, 6 + 3 * n))
    out[:6, :6] = Ad
    for j in range(3):
        F, G, lam = observer_matrices(p, omega[j], Lambda[j])
        G = G.copy()
        G[1, 1] = b_hat[j]  # d/dt e2_hat = b tau + w1_hat + lambda_p e_tilde
        Phi, Gam = zoh(F, G, T_s)
        law_x = np.zeros(n)  # tau_j = law_x . xhat_j + law_e e_j
        law_x[0], law_x[1], law_x[2] = K_d[j] * lam[p + 1] / b_hat[j], -K_d[j] / b_hat[j], -1.0 / b_hat[j]
        law_e = -K_d[j] * lam[p + 1] / b_hat[j]
        rows = slice(6 + j * n, 6 + (j + 1) * n)
        out[:6, j] += Bd[:, j] * law_e
        out[:6, rows] += np.outer(Bd[:, j], law_x)
        out[rows, j] = Gam[:, 0] + Gam[:, 1] * law_e
        out[rows, rows] = Phi + np.outer(Gam[:, 1], law_x)
    return out


def spectral_radius(*args, **kw) -> float:
    return float(max(abs(np.linalg.eigvals(loop_matrix(*args, **kw)))))


def channel_radius(m: float, d: float, T_s: float, p: int, Lambda: float, K_d: float, omega: float, b: float) -> float:
    """One channel on its own: ``m qdd + d qd = tau`` with the same observer and law."""
    A = np.array([[0.0, 1.0], [0.0, -d / m]])
    B = np.array([[0.0], [1.0 / m]])
    Ad, Bd = zoh(A, B, T_s)
    F, G, lam = observer_matrices(p, omega, Lambda)
    G = G.copy()
    G[1, 1] = b
    Phi, Gam = zoh(F, G, T_s)
    n = p + 2
    law_x = np.zeros(n)
    law_x[0], law_x[1], law_x[2] = K_d * lam[p + 1] / b, -K_d / b, -1.0 / b
    law_e = -K_d * lam[p + 1] / b
    out = np.zeros((2 + n, 2 + n))
    out[:2, :2] = Ad + Bd[:, :1] * law_e @ np.array([[1.0, 0.0]])
    out[:2, 2:] = np.outer(Bd[:, 0], law_x)
    out[2:, 0] = Gam[:, 0] + Gam[:, 1] * law_e
    out[2:, 2:] = Phi + np.outer(Gam[:, 1], law_x)
    return float(max(abs(np.linalg.eigvals(out))))


def window_edge(stable, inside: float, outside: float, iterations: int = 40) -> float:
    """Bisect (in log) between a stable ``inside`` and an unstable ``outside`` gain."""
    for _ in range(iterations):
        mid = math.sqrt(inside * outside)
        if stable(mid):
            inside = mid
        else:
            outside = mid
    return math.sqrt(inside * outside)
