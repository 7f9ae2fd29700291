"""Compiled (numba) core of the ATSKF step (eq. 14-28) for the structure used here: the
measurement selects the leading ``m`` state entries (C = [I 0]) and Q^gamma = q I. The numpy
implementation in atskf.py is the general reference; tests check that both agree."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def atskf_step(A, AT, B, Q, R, q_gamma, adaptive, alpha_min, alpha_max,
               x_bar, gamma, Px, Pg, V, u, y, E):
    """One ATSKF cycle; returns (x_bar, gamma, Px, Pg, V, r, S, K_x, K_g)."""
    m = y.shape[0]
    p = gamma.shape[0]
    # eq. 15 (eigenvalue floor) and the inverse of P^gamma_{k+1|k}
    alpha, vecs = np.linalg.eigh(Pg)
    if adaptive:
        for i in range(p):
            if alpha[i] <= alpha_max:
                alpha[i] = alpha_min + alpha[i] * (alpha_max - alpha_min) / alpha_max
    alpha = alpha + q_gamma
    vecs = np.ascontiguousarray(vecs)
    vT = np.ascontiguousarray(vecs.T)
    Pg_pred = (vecs * alpha) @ vT
    Pg_pred_inv = (vecs / alpha) @ vT
    # eq. 24-26
    W = A @ V + E
    WPg = W @ Pg
    V_pred = WPg @ Pg_pred_inv
    H = V_pred[:m].copy()
    # eq. 19-20
    WmV = W - V_pred
    x_pred = A @ x_bar + B @ u + WmV @ gamma
    Px_pred = A @ Px @ AT + Q + WmV @ np.ascontiguousarray(WPg.T)
    CP = Px_pred[:m].copy()
    S_bar = CP[:, :m] + R
    S_bar_inv = np.linalg.inv(S_bar)
    K_x = np.ascontiguousarray(CP.T) @ S_bar_inv  # eq. 21
    r = y - x_pred[:m]
    x_new = x_pred + K_x @ r                     # eq. 22
    Px_new = Px_pred - K_x @ CP                  # eq. 23
    Px_new = 0.5 * (Px_new + np.ascontiguousarray(Px_new.T))
    # eq. 16-18
    HPg = H @ Pg_pred
    S = HPg @ np.ascontiguousarray(H.T) + S_bar
    K_g = np.ascontiguousarray(np.linalg.solve(S, HPg).T)
    g_new = gamma + K_g @ (r - H @ gamma)
    Pg_new = Pg_pred - K_g @ HPg
    Pg_new = 0.5 * (Pg_new + np.ascontiguousarray(Pg_new.T))
    V_new = V_pred - K_x @ H                     # eq. 27
    return x_new, g_new, Px_new, Pg_new, V_new, r, S, K_x, K_g
