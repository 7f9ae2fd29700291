"""Compiled (numba) per-step numerics of the controller: MRAC (eq. 41), the RBFNN (eq. 37-40,
43), the heading-scheduled model, the FDD's model terms and the control law. The ATSKF's own
kernel is atskf_kernel.py. The numpy implementations are the reference; tests check that both
agree."""

from __future__ import annotations

import numpy as np
from numba import njit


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


# layout of the parameter vector of model_terms (see controller.TrackingController._fdd_params)
(M_M, M_G, M_L, M_KY, M_IXX, M_IYY, M_IZZ, M_C1, M_C2, M_C3, M_C4, M_C5, M_C6, M_W, M_KW,
 M_FDLO, M_FDHI, M_F0, M_DT, M_UNC, M_MARGIN, M_HOLD, M_QUNM, M_QMISS) = range(24)


@njit(cache=True)
def model_terms(xa, gamma, u, unmodelled, known, c, s, q0, P):
    """TrackingController._model_terms compiled (the same operations): returns (Q^x_k, f_k)
    and updates ``unmodelled`` in place."""
    dt, k = P[M_DT], P[M_UNC]
    F = np.empty(4)
    for i in range(4):
        F[i] = xa[12 + i] + P[M_F0]
    lo, hi = P[M_FDLO], P[M_FDHI]
    q = q0.copy()
    for i in range(4):
        drive = P[M_KW] * (1.0 - min(max(gamma[i], 0.0), 1.0)) * u[i] - P[M_W] * F[i]
        if drive > P[M_MARGIN] * hi or drive < P[M_MARGIN] * lo:
            unmodelled[i] = int(P[M_HOLD]) + 1
        elif unmodelled[i] > 0:
            unmodelled[i] -= 1
        qi = q[12 + i] + (k * abs(min(max(drive, lo), hi)) * dt) ** 2
        if unmodelled[i] > 0:
            qi = max(qi, P[M_QUNM])
        if not known:
            qi = max(qi, P[M_QMISS])
        q[12 + i] = qi
    phi, th, psi = xa[6], xa[8], xa[10]
    L, ky, g, m = P[M_L], P[M_KY], P[M_G], P[M_M]
    q[7] += (k * L * (F[2] - F[3]) / P[M_IXX] * dt) ** 2
    q[9] += (k * L * (F[0] - F[1]) / P[M_IYY] * dt) ** 2
    q[11] += (k * ky * (F[0] + F[1] - F[2] - F[3]) / P[M_IZZ] * dt) ** 2
    tilt = (k * g * max(abs(th), abs(phi)) * dt) ** 2
    q[1] += tilt
    q[3] += tilt
    # eq. 1 (as model/rigid_body.rigid_body_accel) minus eq. 3 at the heading
    u1 = F[0] + F[1] + F[2] + F[3]
    u2 = L * (F[2] - F[3])
    u3 = L * (F[0] - F[1])
    u4 = ky * (F[0] + F[1] - F[2] - F[3])
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(th), np.sin(th)
    cpsi, spsi = np.cos(psi), np.sin(psi)
    a_nl = np.empty(6)
    a_nl[0] = (cphi * sth * cpsi + sphi * spsi) * u1 / m - P[M_C1] * xa[1]
    a_nl[1] = (cphi * sth * spsi - sphi * cpsi) * u1 / m - P[M_C2] * xa[3]
    a_nl[2] = cphi * cth * u1 / m - g - P[M_C3] * xa[5]
    a_nl[3] = u2 / P[M_IXX] - P[M_C4] * xa[7]
    a_nl[4] = u3 / P[M_IYY] - P[M_C5] * xa[9]
    a_nl[5] = u4 / P[M_IZZ] - P[M_C6] * xa[11]
    ax_h, ay_h = g * th, -g * phi
    a_lin = np.empty(6)
    a_lin[0] = c * ax_h - s * ay_h
    a_lin[1] = s * ax_h + c * ay_h
    a_lin[2] = (F[0] + F[1] + F[2] + F[3] - 4.0 * P[M_F0]) / m
    a_lin[3] = L * (F[2] - F[3]) / P[M_IXX]
    a_lin[4] = L * (F[0] - F[1]) / P[M_IYY]
    a_lin[5] = ky * (F[0] + F[1] - F[2] - F[3]) / P[M_IZZ]
    f = np.zeros(16)
    for j in range(6):
        d = a_nl[j] - a_lin[j]
        f[2 * j + 1] = dt * d
        f[2 * j] = 0.5 * dt * dt * d
    Q = np.zeros((16, 16))
    for i in range(16):
        Q[i, i] = q[i]
    return Q, f


@njit(cache=True)
def _wrap(a):
    return a - 2.0 * np.pi * np.floor((a + np.pi) / (2.0 * np.pi))


@njit(cache=True)
def _rotate_pairs(v, c, s, integral):
    """heading.rotate on (x, y), (x', y') and, with integral action, (e1_x, e1_y); in place."""
    for i, j in ((0, 2), (1, 3), (16, 17)):
        if i == 16 and not integral:
            break
        a, b = v[i], v[j]
        v[i] = c * a - s * b
        v[j] = s * a + c * b


@njit(cache=True)
def control_law(xa, r_cmd, r_shaped, r_step, xm_w, e1, ramping, first, gamma_hat, integral,
                use_rbfnn, compensation,
                K1, lo, hi, P, BtP, rate, dead_zone, dt, u0, n_adapt, centers, cc, in_idx,
                in_scale, out_idx, W, inv2b2, tau, w_max, threshold, Amd, Bmd, gamma_max,
                deadband, u_max, limit, gate):
    """TrackingController._law compiled (the same operations): returns
    (u, xm_w, active, clipped, applied, |e|); r_shaped, ramping, e1, K1 and W are updated in
    place (xm_w too, by the shaping)."""
    n = Amd.shape[0]
    out = (0, 2, 4, 10)
    r = np.empty(4)
    for i in range(4):                                # TrackingController._shape
        want = r_cmd[i] - r_shaped[i]
        if i == 3:
            want = _wrap(want)
        d = min(max(want, -r_step[i]), r_step[i])
        ramping[i] = abs(want - d) > 1e-12
        r_shaped[i] += d
        xm_w[out[i]] -= d
        r[i] = r_shaped[i]
    c, s = np.cos(xa[10]), np.sin(xa[10])
    x = np.zeros(n)                                   # the tracking error, heading frame
    x[:16] = xa
    if integral:
        x[16:20] = e1
    for i in range(4):
        x[out[i]] -= r[i]
    x[10] = _wrap(x[10])
    _rotate_pairs(x, c, -s, integral)
    if first:
        xm = x.copy()
    else:
        xm = xm_w.copy()
        _rotate_pairs(xm, c, -s, integral)
    e = xm - x
    u, active, clipped = mrac_step(e, x, P, BtP, K1, lo, hi, rate, dead_zone, dt, u0, n_adapt)
    applied = False
    term = np.zeros(n)
    if use_rbfnn:
        term, applied = rbfnn_step(x, e, P, centers, cc, in_idx, in_scale, out_idx, W, inv2b2,
                                   tau, w_max, threshold, n, active, dt)
    for i in range(4):
        v = u[i]
        if compensation:
            g = min(gamma_hat[i], gamma_max)
            if g < deadband:
                g = 0.0
            v = v / (1.0 - g)
        u[i] = min(max(v, 0.0), u_max)
    xm_next = Amd @ xm + Bmd @ term
    if integral:
        for i in range(4):
            err = r[i] - xa[out[i]]
            if i == 3:
                err = _wrap(err)
            if ramping[i] or abs(xm[out[i]]) > gate or abs(err) > gate:
                xm_next[16 + i] = xm[16 + i]
            else:
                e1[i] = min(max(e1[i] + dt * err, -limit), limit)
                xm_next[16 + i] = min(max(xm_next[16 + i], -limit), limit)
    _rotate_pairs(xm_next, c, s, integral)
    return u, xm_next, active, clipped, applied, np.sqrt(e @ e)


# -- the entry points called from Python -------------------------------------------------------
# They return no array: numba boxes a returned array through a Python call (the unpickling of
# its type), in which a pending SIGINT/SIGTERM handler raises, and numba then crashes the process
# (fused.fused_step's docstring). Each writes into arrays it is given instead.

@njit(cache=True)
def heading_model_into(A, c, s, out):
    """heading_model(A, c, s) written into ``out``."""
    out[:, :] = heading_model(A, c, s)


@njit(cache=True)
def model_terms_into(xa, gamma, u, unmodelled, known, c, s, q0, P, Q_out, f_out):
    """model_terms(...) written into ``Q_out, f_out``."""
    Q, f = model_terms(xa, gamma, u, unmodelled, known, c, s, q0, P)
    Q_out[:, :] = Q
    f_out[:] = f


@njit(cache=True)
def control_law_into(xa, r_cmd, r_shaped, r_step, xm_w, e1, ramping, first, gamma_hat, integral,
                     use_rbfnn, compensation, K1, lo, hi, P, BtP, rate, dead_zone, dt, u0,
                     n_adapt, centers, cc, in_idx, in_scale, out_idx, W, inv2b2, tau, w_max,
                     threshold, Amd, Bmd, gamma_max, deadband, u_max, limit, gate, u_out,
                     xm_out):
    """control_law(...) with u and the next reference-model state written into ``u_out`` and
    ``xm_out``; returns (active, clipped, applied, |e|)."""
    u, xm_next, active, clipped, applied, e_norm = control_law(
        xa, r_cmd, r_shaped, r_step, xm_w, e1, ramping, first, gamma_hat, integral, use_rbfnn,
        compensation, K1, lo, hi, P, BtP, rate, dead_zone, dt, u0, n_adapt, centers, cc, in_idx,
        in_scale, out_idx, W, inv2b2, tau, w_max, threshold, Amd, Bmd, gamma_max, deadband,
        u_max, limit, gate)
    u_out[:] = u
    xm_out[:] = xm_next
    return active, clipped, applied, e_norm
