"""Compiled (numba) ATSKF cycle, eq. 14-28, for the structure used here: the measurement selects
the leading ``m`` state entries (C = [I 0]) and Q^gamma = q I. The numpy implementation in
atskf.py is the general reference; tests check that both agree (tests/test_kernels.py).

The matrices are small (16 states, 12 measured, 4 faults), so the cycle is written as loops
rather than as calls into BLAS and LAPACK, whose per-call overhead (and numba's unpickling of
their error objects, 9 per cycle) was most of its cost: 33 us a cycle, now a fraction of it.
- eq. 15's eigen-decomposition of the 4 x 4 P^gamma is cyclic Jacobi (to machine precision);
- the gains of eq. 16 and 21 are solved with a Cholesky factor of the innovation covariances
  (symmetric positive definite: R > 0) instead of an explicit inverse;
- products with A skip its zeros (78 of 256 entries are non-zero; the pattern is read from A at
  every cycle, as A_k is scheduled on the heading).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..layout import mat, vec
from .state import CT, K, ST

# fused multiply-adds only: full fastmath (reassociation) vectorises the reductions with a
# split that depends on the arrays' alignment, so the same flight gave results differing in
# the last bit from one process to another (campaign tables must be equal whatever the
# worker count); it was 1 us a cycle faster
FMA = {"contract"}
JACOBI_SWEEPS = 30           # 4 x 4: converges in 4-6 sweeps
# the fault filter's range: gamma = 1 - (effectiveness / the model's) of a motor. Above 0 a loss,
# below 0 a motor stronger than the model (a lighter vehicle, a higher thrust gain: at most
# twice the model's, uncertainty.SCALE_RANGE); the FDD reads a fault relative to the common part
# (period.monitor), so a fault on a stronger-than-modelled vehicle is still a loss in [0, 1]
GAMMA_LO, GAMMA_HI = -1.0, 1.0
N_GAMMA = 4                  # the faults' entries of the bias vector; the RBFNN's weights follow


@njit(cache=True, fastmath=FMA)
def eigh_jacobi(P):
    """Eigen-decomposition of a small symmetric matrix: (w, V) with P = V diag(w) V^T."""
    p = P.shape[0]
    a = P.copy()
    V = np.eye(p)
    scale = 0.0
    for i in range(p):
        for j in range(p):
            scale += a[i, j] * a[i, j]
    for _ in range(JACOBI_SWEEPS):
        off = 0.0
        for i in range(p):
            for j in range(i + 1, p):
                off += a[i, j] * a[i, j]
        if off <= 1e-34 * scale:
            break
        for i in range(p - 1):
            for j in range(i + 1, p):
                aij = a[i, j]
                if aij == 0.0:
                    continue
                theta = (a[j, j] - a[i, i]) / (2.0 * aij)
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(p):                    # A J
                    aki, akj = a[k, i], a[k, j]
                    a[k, i] = c * aki - s * akj
                    a[k, j] = s * aki + c * akj
                for k in range(p):                    # J^T (A J)
                    aik, ajk = a[i, k], a[j, k]
                    a[i, k] = c * aik - s * ajk
                    a[j, k] = s * aik + c * ajk
                for k in range(p):                    # V J
                    vki, vkj = V[k, i], V[k, j]
                    V[k, i] = c * vki - s * vkj
                    V[k, j] = s * vki + c * vkj
    w = np.empty(p)
    for i in range(p):
        w[i] = a[i, i]
    return w, V


@njit(cache=True, fastmath=FMA)
def cholesky_solve(S, Bm):
    """X with S X = Bm, S symmetric positive definite (Cholesky, S = L L^T)."""
    n = S.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        d = S[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if d <= 0.0:
            raise ValueError("innovation covariance not positive definite")
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            v = S[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / L[j, j]
    X = Bm.copy()
    _substitute(L, X, True)                           # L Z = Bm
    _substitute(L, X, False)                          # L^T X = Z
    return X


@njit(cache=True, fastmath=FMA)
def _substitute(L, X, forward):
    """X <- L^-1 X (``forward``, row 0 first) or L^-T X (row n-1 first), L lower triangular."""
    n, q = X.shape[0], X.shape[1]
    for r in range(n):
        i = r if forward else n - 1 - r
        lo = 0 if forward else i + 1
        hi = i if forward else n
        for k in range(lo, hi):
            f = L[i, k] if forward else L[k, i]
            for c in range(q):
                X[i, c] -= f * X[k, c]
        d = 1.0 / L[i, i]
        for c in range(q):
            X[i, c] *= d


@njit(cache=True, fastmath=FMA)
def matmul(X, Y):
    """X Y for small dense matrices (loops: no BLAS call)."""
    r, q, c = X.shape[0], X.shape[1], Y.shape[1]
    out = np.zeros((r, c))
    for i in range(r):
        for j in range(c):
            v = 0.0
            for k in range(q):
                v += X[i, k] * Y[k, j]
            out[i, j] = v
    return out


@njit(cache=True, fastmath=FMA)
def add_product(out, M, v):
    """out += M v (loops: no BLAS call; each entry summed in column order)."""
    for i in range(M.shape[0]):
        for k in range(M.shape[1]):
            out[i] += M[i, k] * v[k]


@njit(cache=True, fastmath=FMA)
def add_sparse_product(out, A, nz, cnt, X):
    """out += A X, reading only A's non-zeros (row i: columns nz[i, :cnt[i]])."""
    for i in range(A.shape[0]):
        for t in range(cnt[i]):
            k = nz[i, t]
            a_ik = A[i, k]
            for j in range(X.shape[1]):
                out[i, j] += a_ik * X[k, j]


@njit(cache=True, fastmath=FMA)
def project_box(g_all, Pg_all):
    """The constrained estimate of eq. 17: the gamma in [GAMMA_LO, GAMMA_HI]^p nearest to ``g``
    in the metric of its covariance, argmin (gamma - g)^T Pg^-1 (gamma - g) (estimate projection, Simon,
    "Kalman filtering with state constraints: a survey of linear and nonlinear algorithms",
    IET Control Theory Appl. 4(8), 2010, section 2.3). ``g`` itself when it is inside; else the
    one active set (each motor free, at 0 or at 1: 3^p of them, 81 for 4 motors) whose
    solution meets the Karush-Kuhn-Tucker conditions, exact for this strictly convex problem.
    A motor held at a bound moves the others by their correlation: not a clip. Entries after the
    first N_GAMMA (the RBFNN's weights, rbfnn.py) are unconstrained: they move by their
    correlation with gamma's correction, g_w + P_wg P_gg^-1 (gamma - g_gamma), which is the
    minimum over them of the same cost."""
    g = np.ascontiguousarray(g_all[:N_GAMMA])
    Pg = np.ascontiguousarray(Pg_all[:N_GAMMA, :N_GAMMA])
    p = g.shape[0]
    inside = True
    for i in range(p):
        if g[i] < GAMMA_LO or g[i] > GAMMA_HI:
            inside = False
    if inside:
        return g_all
    W = cholesky_solve(Pg, np.eye(p))
    best = np.empty(p)
    for i in range(p):
        best[i] = min(max(g[i], GAMMA_LO), GAMMA_HI)
    best_cost = np.inf
    x = np.empty(p)
    state = np.empty(p, dtype=np.int64)            # 0 free, 1 at the lower bound, 2 at the upper
    for code in range(3 ** p):
        c = code
        n_free = 0
        for i in range(p):
            state[i] = c % 3
            c //= 3
            if state[i] == 0:
                n_free += 1
        for i in range(p):
            x[i] = GAMMA_LO if state[i] == 1 else GAMMA_HI if state[i] == 2 else g[i]
        if n_free:                                  # W_FF (x_F - g_F) = -W_FB (x_B - g_B)
            free = np.empty(n_free, dtype=np.int64)
            t = 0
            for i in range(p):
                if state[i] == 0:
                    free[t] = i
                    t += 1
            Wff = np.empty((n_free, n_free))
            rhs = np.empty((n_free, 1))
            for a_ in range(n_free):
                i = free[a_]
                v = 0.0
                for j in range(p):
                    if state[j] != 0:
                        v -= W[i, j] * (x[j] - g[j])
                rhs[a_, 0] = v
                for b_ in range(n_free):
                    Wff[a_, b_] = W[i, free[b_]]
            d = cholesky_solve(Wff, rhs)
            for a_ in range(n_free):
                x[free[a_]] = g[free[a_]] + d[a_, 0]
        ok = True
        for i in range(p):                          # feasible, and the multipliers' signs
            grad = 0.0
            for j in range(p):
                grad += W[i, j] * (x[j] - g[j])
            if state[i] == 0 and (x[i] < GAMMA_LO - 1e-12 or x[i] > GAMMA_HI + 1e-12):
                ok = False
            elif (state[i] == 1 and grad < -1e-12 * W[i, i]) or \
                    (state[i] == 2 and grad > 1e-12 * W[i, i]):
                ok = False
        if ok:
            cost = 0.0
            for i in range(p):
                for j in range(p):
                    cost += (x[i] - g[i]) * W[i, j] * (x[j] - g[j])
            if cost < best_cost:
                best_cost = cost
                for i in range(p):
                    best[i] = min(max(x[i], GAMMA_LO), GAMMA_HI)
    out = g_all.copy()
    out[:p] = best
    n_all = g_all.shape[0]
    if n_all > p:
        z = np.zeros(p)                            # P_gg^-1 (gamma - g_gamma), W = P_gg^-1
        for i in range(p):
            for j in range(p):
                z[i] += W[i, j] * (best[j] - g[j])
        for i in range(p, n_all):
            for j in range(p):
                out[i] += Pg_all[i, j] * z[j]
    return out


@njit(cache=True, fastmath=FMA)
def _prediction(A, B, Q, k, x_bar, gamma, Px, Pg, V, u, E, f):
    """Eq. 14-15, 19-20, 24-25: (P^gamma_{k+1|k}, its inverse, V_{k+1|k}, W P^gamma, x-bar_{k+1|k},
    P^x_{k+1|k}), with eq. 15's eigenvalue floor (the module doc of atskf.py)."""
    n, p, nu = A.shape[0], gamma.shape[0], u.shape[0]
    # A's non-zero pattern, row by row
    nz = np.empty((n, n), dtype=np.int64)
    cnt = np.zeros(n, dtype=np.int64)
    for i in range(n):
        for j in range(n):
            if A[i, j] != 0.0:
                nz[i, cnt[i]] = j
                cnt[i] += 1
    # eq. 15 (eigenvalue floor) and the inverse of P^gamma_{k+1|k}: on the faults' block; the
    # RBFNN's weights after it get the same floor on their variances (a raise of the diagonal,
    # which keeps the whole positive definite) and the inverse is then a Cholesky solve: an
    # eigen-decomposition of the whole (12 x 12 with 8 weights) cost 27 us a period, 4 x 4 3 us
    q = min(p, N_GAMMA)
    alpha, vecs = eigh_jacobi(np.ascontiguousarray(Pg[:q, :q]))
    adaptive, amin, amax = k[K.adaptive] != 0.0, k[K.alpha_min], k[K.alpha_max]
    for i in range(q):
        if adaptive and alpha[i] <= amax:
            alpha[i] = amin + alpha[i] * (amax - amin) / amax
        alpha[i] += k[K.q_gamma]
    Pg_pred = np.zeros((p, p))
    Pg_pred_inv = np.zeros((p, p))
    for i in range(q):
        for j in range(q):
            a_, b_ = 0.0, 0.0
            for c in range(q):
                vv = vecs[i, c] * vecs[j, c]
                a_ += vv * alpha[c]
                b_ += vv / alpha[c]
            Pg_pred[i, j] = a_
            Pg_pred_inv[i, j] = b_
    if p > q:
        for i in range(p):
            for j in range(p):
                if i >= q or j >= q:
                    Pg_pred[i, j] = Pg[i, j]
        for i in range(q, p):
            d = Pg[i, i]
            if adaptive and d <= amax:
                d = amin + d * (amax - amin) / amax
            Pg_pred[i, i] = d + k[K.q_gamma]
        Pg_pred_inv = cholesky_solve(Pg_pred, np.eye(p))
    # eq. 24-25: W = A V + E, V_pred = W Pg Pg_pred^-1
    W = E.copy()
    add_sparse_product(W, A, nz, cnt, V)
    WPg = matmul(W, Pg)
    V_pred = matmul(WPg, Pg_pred_inv)
    WmV = W - V_pred
    # eq. 19-20
    x_pred = np.empty(n)
    for i in range(n):
        v = f[i]
        for t in range(cnt[i]):
            j = nz[i, t]
            v += A[i, j] * x_bar[j]
        for j in range(nu):
            v += B[i, j] * u[j]
        for j in range(p):
            v += WmV[i, j] * gamma[j]
        x_pred[i] = v
    AP = np.zeros((n, n))
    add_sparse_product(AP, A, nz, cnt, Px)
    Px_pred = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            v = Q[i, j]
            for c in range(n):                          # dense: contiguous, vectorised
                v += AP[i, c] * A[j, c]
            for c in range(p):
                v += WmV[i, c] * WPg[j, c]
            Px_pred[i, j] = v
            Px_pred[j, i] = v
    return Pg_pred, V_pred, x_pred, Px_pred


@njit(cache=True, fastmath=FMA)
def atskf_predict(S, LS, C, LC, A, Q, f, u, E):
    """Eq. 14-15, 19-20, 24-25 without a measurement: a period whose state never arrived. The
    fault estimate keeps its value (eq. 14), its covariance grows (eq. 15), the state estimate
    is propagated with the input the vehicle applied; the next :func:`atskf_step` corrects
    both."""
    Pg, V = mat(S, LS, ST.Pg), mat(S, LS, ST.V)
    Pg_pred, V_pred, x_pred, Px_pred = _prediction(
        A, mat(C, LC, CT.Bd), Q, vec(C, LC, CT.scal), vec(S, LS, ST.x_bar),
        vec(S, LS, ST.gamma), mat(S, LS, ST.Px), Pg, V, u, E, f)
    vec(S, LS, ST.x_bar)[:] = x_pred
    mat(S, LS, ST.Px)[:, :] = Px_pred
    Pg[:, :] = Pg_pred
    V[:, :] = V_pred


@njit(cache=True, fastmath=FMA)
def atskf_step(S, LS, C, LC, A, Q, f, u, y, E, learn):
    """One ATSKF cycle (eq. 14-27): predict with the input ``u`` (deviation from the trim)
    applied over the period and its fault matrix ``E`` (eq. 10, -B U_k), ``f`` a known forcing
    added to eq. 19's prediction, then correct with the measurement ``y`` (C = [I 0]: the
    leading entries of the state). Updates the filter's slots of the state buffer, with the
    residual, its covariance and the gains (res, res_cov, K_x, K_gamma). Eq. 17's estimate is
    kept in its range [GAMMA_LO, GAMMA_HI] by :func:`project_box`. Unless ``learn``, the
    fault filter is not corrected (gamma kept, its covariance predicted only, K_gamma 0): a
    period the model does not hold for (FDDConfig)."""
    x_bar, gamma = vec(S, LS, ST.x_bar), vec(S, LS, ST.gamma)
    Px, Pg, V = mat(S, LS, ST.Px), mat(S, LS, ST.Pg), mat(S, LS, ST.V)
    R = mat(C, LC, CT.R)
    n, m, p = A.shape[0], y.shape[0], gamma.shape[0]
    Pg_pred, V_pred, x_pred, Px_pred = _prediction(A, mat(C, LC, CT.Bd), Q, vec(C, LC, CT.scal),
                                                   x_bar, gamma, Px, Pg, V, u, E, f)
    # eq. 21-23 (S_bar = C Px_pred C^T + R; K_x = Px_pred C^T S_bar^-1)
    S_bar = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            S_bar[i, j] = Px_pred[i, j] + R[i, j]
    CP = np.ascontiguousarray(Px_pred[:m])
    K_xT = cholesky_solve(S_bar, CP)                  # S_bar^-1 C Px_pred  (m x n)
    K_x = np.ascontiguousarray(K_xT.T)
    r = np.empty(m)
    for i in range(m):
        r[i] = y[i] - x_pred[i]
    x_new = x_pred.copy()
    add_product(x_new, K_x, r)
    # eq. 23: K_x C Px_pred = Px_pred C^T S_bar^-1 C Px_pred is symmetric: one triangle
    Px_new = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            v = Px_pred[i, j]
            for c in range(m):
                v -= K_xT[c, i] * CP[c, j]
            Px_new[i, j] = Px_new[j, i] = v
    # eq. 16-18 (eq. 26: H = C V_pred)
    H = np.ascontiguousarray(V_pred[:m])
    if learn:
        HPg = matmul(H, Pg_pred)
        Sc = S_bar.copy()
        for i in range(m):
            for j in range(m):
                v = 0.0
                for c in range(p):
                    v += HPg[i, c] * H[j, c]
                Sc[i, j] += v
        K_gT = cholesky_solve(Sc, HPg)                    # S^-1 H Pg_pred  (m x p)
        K_g = np.ascontiguousarray(K_gT.T)
        innov = r.copy()
        for i in range(m):
            for c in range(p):
                innov[i] -= H[i, c] * gamma[c]
        g_new = gamma.copy()
        add_product(g_new, K_g, innov)
        Pg_new = np.empty((p, p))
        for i in range(p):
            for j in range(i, p):
                a_, b_ = Pg_pred[i, j], Pg_pred[j, i]
                for c in range(m):
                    a_ -= K_g[i, c] * HPg[c, j]
                    b_ -= K_g[j, c] * HPg[c, i]
                Pg_new[i, j] = Pg_new[j, i] = 0.5 * (a_ + b_)
        g_new = project_box(g_new, Pg_new)
    else:
        Sc = S_bar.copy()
        K_g = np.zeros((p, m))
        g_new = gamma.copy()
        Pg_new = Pg_pred.copy()
    V_new = V_pred.copy()                             # eq. 27
    for i in range(n):
        for j in range(p):
            for c in range(m):
                V_new[i, j] -= K_x[i, c] * H[c, j]
    x_bar[:] = x_new
    gamma[:] = g_new
    Px[:, :] = Px_new
    Pg[:, :] = Pg_new
    V[:, :] = V_new
    vec(S, LS, ST.res)[:] = r
    mat(S, LS, ST.res_cov)[:, :] = Sc
    mat(S, LS, ST.K_x)[:, :] = K_x
    mat(S, LS, ST.K_gamma)[:, :] = K_g
