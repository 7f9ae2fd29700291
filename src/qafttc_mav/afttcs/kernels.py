"""Compiled (numba) core of the ATSKF step (eq. 14-28) for the structure used here: the
measurement selects the leading ``m`` state entries (C = [I 0]) and Q^gamma = q I. The numpy
implementation in atskf.py is the general reference; tests check that both agree."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def atskf_step(A, AT, B, Q, R, q_gamma, adaptive, alpha_min, alpha_max,
               x_bar, gamma, Px, Pg, V, u, y, E, f):
    """One ATSKF cycle (``f``: known forcing added to eq. 19's prediction); returns
    (x_bar, gamma, Px, Pg, V, r, S, K_x, K_g)."""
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
    x_pred = A @ x_bar + B @ u + f + WmV @ gamma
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


@njit(cache=True)
def mrac_step(e, x, P, BtP, K1, lo, hi, rate, dead_zone, dt, u0, n_adapt):
    """Eq. 41 (dead zone, Euler step, projection; the first ``n_adapt`` columns of K1 in place)
    and eq. 34 on the tracking-error state. Returns (u, active, clipped), as
    AdaptiveGains.update followed by .control."""
    active = e @ (P @ e) > dead_zone * dead_zone
    clipped = False
    if active:
        g = BtP @ e
        p = K1.shape[0]
        for i in range(p):
            gi = dt * rate * g[i]
            for j in range(n_adapt):
                v = K1[i, j] + gi * x[j]
                c = min(max(v, lo[i, j]), hi[i, j])
                if c != v:
                    clipped = True
                K1[i, j] = c
    u = u0 + K1 @ x
    return u, active, clipped


@njit(cache=True)
def rbfnn_step(x, e, P, centers, cc, in_idx, in_scale, out_idx, W, inv2b2, tau, w_max,
               threshold, n, learn, dt):
    """Eq. 38-40 (the reference-model term, zero below the Remark 3 threshold) and, if ``learn``,
    eq. 43 with projection (W in place). Returns (term, applied), as RBFNN.modification and
    RBFNN.update."""
    k = in_idx.shape[0]
    s = np.empty(k)
    for i in range(k):
        s[i] = x[in_idx[i]] / in_scale[i]
    d2 = cc - 2.0 * (centers @ s) + s @ s
    h = np.exp(-np.maximum(d2, 0.0) * inv2b2)
    outv = W.T @ h
    applied = np.abs(outv).max() > threshold
    term = np.zeros(n)
    if applied:
        for i in range(out_idx.shape[0]):
            term[out_idx[i]] = outv[i]
    if learn:
        Pe = P @ e
        nh, no = W.shape
        for a in range(nh):
            ha = dt * tau * h[a]
            for b in range(no):
                W[a, b] -= ha * Pe[out_idx[b]]
        norm = np.sqrt((W * W).sum())
        if norm > w_max:
            W *= w_max / norm
    return term, applied


@njit(cache=True)
def heading_model(A, c, s):
    """T A T^T, T rotating the pairs (x, y) = (0, 2) and
    (x', y') = (1, 3) by the heading (c = cos psi, s = sin psi): heading.scheduled, compiled."""
    M = A.copy()
    n = M.shape[0]
    for i, j in ((0, 2), (1, 3)):
        for k in range(n):                       # T M: rows
            a, b = M[i, k], M[j, k]
            M[i, k] = c * a - s * b
            M[j, k] = s * a + c * b
    for i, j in ((0, 2), (1, 3)):
        for k in range(n):                       # (T M) T^T: columns
            a, b = M[k, i], M[k, j]
            M[k, i] = c * a - s * b
            M[k, j] = s * a + c * b
    return M
