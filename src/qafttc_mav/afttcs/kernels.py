"""The control law and the FDD's model terms, compiled (numba): the one implementation that
flies. The same equations in numpy are the reference the tests compare with
(tests/reference/controller.py).

- :func:`heading_model`: A_k at the heading (afttcs/heading.py explains T A T^T);
- :func:`model_terms`: the FDD's Q^x_k raises and eq. 1's remainder f_k (FDDConfig);
- :func:`mrac_step`: eq. 41 (dead zone, projection) and eq. 34;
- :func:`rbfnn_terms`, :func:`rbfnn_columns`: eq. 38-40 as the ATSKF's regressors (rbfnn.py);
- :func:`law`: one period of the tracking law: reference shaping, the heading-frame tracking
  error, eq. 41/34, the RBFNN term, eq. 51 and the input limits, eq. 37 (32) for the reference
  model and eq. 30's integral of the model-following error with its anti-wind-up.

They read the controller's state and constants from its buffers (afttcs/state.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..layout import mat, vec
from ..model.rigid_body import body_accel
from ..statevec import IPHI, IPSI, ITH
from .atskf_kernel import GAMMA_HI, GAMMA_LO
from .state import CT, K, M, ST, N_CLIPPED, ACTIVE, APPLIED, QUIET

OUT_INDEX = (0, 2, 4, 10)          # statevec.OUTPUT_INDEX: x, y, z, psi


@njit(cache=True)
def heading_model(A, c, s):
    """T A T^T, T rotating the pairs (x, y) = (0, 2) and (x', y') = (1, 3) by the heading
    (c = cos psi, s = sin psi)."""
    M_ = A.copy()
    n = M_.shape[0]
    for i, j in ((0, 2), (1, 3)):
        for k in range(n):                       # T M: rows
            a, b = M_[i, k], M_[j, k]
            M_[i, k] = c * a - s * b
            M_[j, k] = s * a + c * b
    for i, j in ((0, 2), (1, 3)):
        for k in range(n):                       # (T M) T^T: columns
            a, b = M_[k, i], M_[k, j]
            M_[k, i] = c * a - s * b
            M_[k, j] = s * a + c * b
    return M_


@njit(cache=True)
def model_terms(xa, gamma, u, unmodelled, known, c, s, q0, P):
    """Q^x_k and the known forcing f_k of one period with input ``u`` at the estimate ``xa``
    (deviation thrusts, world frame; c, s of its heading); ``unmodelled`` (periods left with a
    rate-limited motor) is updated in place. See FDDConfig and docs/design-choices.md, "An FDD
    that knows where its model is wrong"."""
    dt, k = P[M.dt], P[M.unc]
    F = np.empty(4)
    for i in range(4):
        F[i] = xa[12 + i] + P[M.F0]
    lo, hi = P[M.fd_lo], P[M.fd_hi]
    q = q0.copy()
    for i in range(4):                           # eq. 6 before its limits
        drive = P[M.kw] * (1.0 - min(max(gamma[i], 0.0), 1.0)) * u[i] - P[M.w] * F[i]
        if drive > P[M.margin] * hi or drive < P[M.margin] * lo:
            unmodelled[i] = int(P[M.hold]) + 1
        elif unmodelled[i] > 0:
            unmodelled[i] -= 1
        qi = q[12 + i] + (k * abs(min(max(drive, lo), hi)) * dt) ** 2
        if unmodelled[i] > 0:
            qi = max(qi, P[M.q_unmodelled])
        if not known:
            qi = max(qi, P[M.q_missing])
        q[12 + i] = qi
    phi, th = xa[IPHI], xa[ITH]
    L, ky, g, m = P[M.L], P[M.ky], P[M.g], P[M.m]
    q[7] += (k * L * (F[2] - F[3]) / P[M.ixx] * dt) ** 2
    q[9] += (k * L * (F[0] - F[1]) / P[M.iyy] * dt) ** 2
    q[11] += (k * ky * (F[0] + F[1] - F[2] - F[3]) / P[M.izz] * dt) ** 2
    tilt = (k * g * max(abs(th), abs(phi)) * dt) ** 2
    q[1] += tilt
    q[3] += tilt
    # eq. 1 (nominal parameters) minus eq. 3 at the heading
    acc = np.zeros(12)
    body_accel(xa, F, P, 1.0, acc)
    ax_h, ay_h = g * th, -g * phi
    a_lin = np.empty(6)
    a_lin[0] = c * ax_h - s * ay_h
    a_lin[1] = s * ax_h + c * ay_h
    a_lin[2] = (F[0] + F[1] + F[2] + F[3] - 4.0 * P[M.F0]) / m
    a_lin[3] = L * (F[2] - F[3]) / P[M.ixx]
    a_lin[4] = L * (F[0] - F[1]) / P[M.iyy]
    a_lin[5] = ky * (F[0] + F[1] - F[2] - F[3]) / P[M.izz]
    f = np.zeros(16)
    for j in range(6):
        d = acc[2 * j + 1] - a_lin[j]
        f[2 * j + 1] = dt * d
        f[2 * j] = 0.5 * dt * dt * d
    Q = np.zeros((16, 16))
    for i in range(16):
        Q[i, i] = q[i]
    return Q, f


@njit(cache=True)
def mrac_step(e, x, P, BtP, K1, lo, hi, rate, dead_zone, dt, u0, n_adapt):
    """Eq. 41 (dead zone, Euler step, projection; the first ``n_adapt`` columns of K1 in place)
    and eq. 34 on the tracking-error state. Returns (u, active, clipped)."""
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
def rbfnn_terms(xa, f_model, f_rate, A, C, LC, G):
    """Eq. 38-40 at the estimate ``xa``: G (outputs x weights, in place) such that
    Delta-hat = G W-hat, W-hat the weights (the ATSKF's bias entries after gamma). Weight
    w = (centre j, output b, term t) of the table CT.reg has G[b, w] = h_j phi_bt, on output row
    b: t = 0 its drift ((A - I) x)_b / dt with the thrusts of ``f_model`` in x (the nominal
    motors' response to the inputs, not the estimate), t = 1 the same thrust terms of A applied
    to the model's thrust rate ``f_rate`` times 1 / omega (a motor slower or faster than the
    model's, to first order: rbfnn.py)."""
    k = vec(C, LC, CT.scal)
    dt = k[K.dt]
    tau = 1.0 / vec(C, LC, CT.fdd)[M.w]
    centers, cc = mat(C, LC, CT.centers), vec(C, LC, CT.cc)
    in_idx = vec(C, LC, CT.in_idx).astype(np.int64)
    in_scale = vec(C, LC, CT.in_scale)
    out_idx = vec(C, LC, CT.out_idx).astype(np.int64)
    reg = mat(C, LC, CT.reg)
    ni = in_idx.shape[0]
    s = np.empty(ni)
    for i in range(ni):
        s[i] = xa[in_idx[i]] / in_scale[i]
    d2 = cc - 2.0 * (centers @ s) + s @ s
    h = np.exp(-np.maximum(d2, 0.0) * k[K.inv2b2])
    no = out_idx.shape[0]
    drift = np.empty(no)
    lag = np.empty(no)
    n = A.shape[0]
    xr = xa.copy()
    for i in range(4):
        xr[12 + i] = f_model[i]
    for b in range(no):
        ob = out_idx[b]
        v = -xr[ob]
        for c in range(n):
            v += A[ob, c] * xr[c]
        drift[b] = v / dt
        w = 0.0
        for i in range(4):
            w += A[ob, 12 + i] * f_rate[i]
        lag[b] = w * tau / dt
    G[:, :] = 0.0
    for w in range(reg.shape[0]):
        j, b, t = int(reg[w, 0]), int(reg[w, 1]), int(reg[w, 2])
        G[b, w] = h[j] * (drift[b] if t == 0 else lag[b])


@njit(cache=True)
def rbfnn_columns(G, C, LC, E, first):
    """The weights' columns of E_k (from column ``first``, zero on entry): dt G on each output
    row, and for a rate row (odd, below 12) dt^2/2 G added on the angle or position before it (a
    period's constant acceleration)."""
    dt = vec(C, LC, CT.scal)[K.dt]
    out_idx = vec(C, LC, CT.out_idx).astype(np.int64)
    for b in range(out_idx.shape[0]):
        ob = out_idx[b]
        for w in range(G.shape[1]):
            E[ob, first + w] += dt * G[b, w]
            if ob < 12 and ob % 2 == 1:
                E[ob - 1, first + w] += 0.5 * dt * dt * G[b, w]


@njit(cache=True)
def wrap(a):
    """a in (-pi, pi] (afttcs/heading.wrap_angle)."""
    return a - 2.0 * np.pi * np.floor((a + np.pi) / (2.0 * np.pi))


@njit(cache=True)
def rotate_pairs(v, c, s, integral):
    """T(psi) v in place on (x, y), (x', y') and, with integral action, (e1_x, e1_y)."""
    for i, j in ((0, 2), (1, 3), (16, 17)):
        if i == 16 and not integral:
            break
        a, b = v[i], v[j]
        v[i] = c * a - s * b
        v[j] = s * a + c * b


@njit(cache=True)
def shape_reference(r_cmd, r_shaped, r_step, ramping, xm_w):
    """Reference shaping: the shaped reference moves towards ``r_cmd`` at no more than the
    rate limit (yaw the short way), the reference model (kept relative to it) back by as much;
    ``ramping`` says which axes are still on their way. Returns the shaped reference."""
    r = np.empty(4)
    for i in range(4):
        want = r_cmd[i] - r_shaped[i]
        if i == 3:
            want = wrap(want)
        d = min(max(want, -r_step[i]), r_step[i])
        ramping[i] = abs(want - d) > 1e-12
        r_shaped[i] += d
        xm_w[OUT_INDEX[i]] -= d
        r[i] = r_shaped[i]
    return r


@njit(cache=True)
def common_mode(gamma_hat, held, th):
    """The thrust deficit common to every motor. While the estimates lie within ``th`` of each
    other (no motor can be diagnosed weaker than another), the mean of the two smallest (a fault
    on one or two motors that is still growing leaves two motors that carry only the common
    part); once they spread further, a fault is there and the deficit is ``held`` as it was
    before it (a fault on three motors is not read as a common deficit)."""
    a, b = np.inf, np.inf
    hi = -np.inf
    for g in gamma_hat:
        hi = max(hi, g)
        if g < a:
            a, b = g, a
        elif g < b:
            b = g
    if hi - a > th:
        return held
    return min(max(0.5 * (a + b), GAMMA_LO), GAMMA_HI)


@njit(cache=True)
def relative_loss(g, c):
    """A motor's loss relative to the thrust deficit ``c`` common to every motor,
    max(0, 1 - (1 - g) / (1 - c)): what is left of its estimate ``g`` once the common part is
    taken out (``g`` itself when c >= 1: nothing is left to compare with)."""
    return g if c >= 1.0 else max(1.0 - (1.0 - g) / (1.0 - c), 0.0)


@njit(cache=True)
def limited(u, gamma_hat, common, k):
    """Eq. 51 where the controller compensates, then the input limits [0, u_max]; in place.
    gamma-hat is read as the fault monitor reads it (period.monitor): the thrust deficit
    ``common`` to every motor (:func:`common_mode`; c = 0 when it is below the deadband or
    negative) and each motor's loss relative to c, l_i = max(0, 1 - (1 - gamma-hat_i) / (1 - c));
    l_i counts as 0 below the deadband,
    and the motor is commanded u / ((1 - c)(1 - l_i)), its total loss 1 - (1 - c)(1 - l_i) at most
    gamma_max. A common deficit is compensated equally on every motor: the estimates' spread
    below the deadband moves no motor against another (a yaw torque: docs/design-choices.md,
    "Eq. 51")."""
    compensate = k[K.compensation] != 0.0
    gmax, band = k[K.gamma_max], k[K.deadband]
    # a common part below the deadband or negative (motors stronger than the model) is not
    # compensated, and the losses are then each motor's own, as the filter gives them: read
    # relative to a negative part, +-0.05 on the yaw pairs was a loss of 0.095 on two motors
    c = min(max(common, 0.0), gmax)
    if c < band:
        c = 0.0
    for i in range(4):
        g = 0.0
        if compensate:
            loss = relative_loss(gamma_hat[i], c)
            if loss < band:
                loss = 0.0
            g = min(1.0 - (1.0 - c) * (1.0 - loss), gmax)
        u[i] = min(max(u[i] / (1.0 - g), 0.0), k[K.u_max])


@njit(cache=True)
def tracking_error(xa, e1, r, n, integral):
    """x-tilde = T(psi)^T (x - S r): the tracking state relative to the reference, horizontal
    pairs in the heading frame, yaw error wrapped."""
    c, s = np.cos(xa[IPSI]), np.sin(xa[IPSI])
    x = np.zeros(n)
    x[:16] = xa
    if integral:
        x[16:20] = e1
    for i in range(4):
        x[OUT_INDEX[i]] -= r[i]
    x[10] = wrap(x[10])
    rotate_pairs(x, c, -s, integral)
    return x


@njit(cache=True)
def integrate(e, xm_w, e1, ramping, saturated, c, s, k, count):
    """Eq. 30's integral on the output the reference model does not explain: e1' = y_m - y
    (world frame; ``e`` = x_m - x is in the heading frame at (c, s)), which is r - y once the
    model has settled, so a steady offset of any size is removed, while the designed transient
    (the model's) adds nothing to it. Anti-wind-up: nothing integrates in a period with a motor
    at its limit (``saturated``), nor until every axis's shaped reference has stopped and its
    reference model (``xm_w``, world frame, relative to the shaped reference) has been within
    K.settle of it for K.hold (``count[QUIET]`` counts those periods): the designed transient
    is the model's, and the vehicle's own transient after it (a height dip while it brakes a
    horizontal move) is not an offset; |e1| is clamped (docs/design-choices.md, "Eq. 30")."""
    lim, dt, band = k[K.limit], k[K.dt], k[K.settle]
    for i in range(4):
        if ramping[i] or abs(xm_w[OUT_INDEX[i]]) > band:
            count[QUIET] = 0.0
            return
    count[QUIET] += 1.0
    if saturated or count[QUIET] * dt < k[K.hold] - 1e-9:
        return
    ew = e.copy()
    rotate_pairs(ew, c, s, False)               # to the world frame
    ew[10] = wrap(ew[10])
    for i in range(4):
        e1[i] = min(max(e1[i] + dt * ew[OUT_INDEX[i]], -lim), lim)


@njit(cache=True)
def law(S, LS, C, LC, xa, r_cmd, gamma_hat, common, first):
    """One period of the tracking law at the estimate ``xa`` towards ``r_cmd``: shaping, the
    tracking error, eq. 41/34, the RBFNN's term (eq. 37, its Delta-hat in ST.dhat), eq. 51 (with ``common``, the
    common thrust deficit of :func:`common_mode`) and the limits, one period of the reference
    model (eq. 37, 32 without the RBFNN) and of the integral (eq. 30). Updates the law's slots;
    returns (u, |e|)."""
    k = vec(C, LC, CT.scal)
    Amd = mat(C, LC, CT.Amd)
    n = Amd.shape[0]
    integral = k[K.integral] != 0.0
    ramping, e1 = vec(S, LS, ST.ramping), vec(S, LS, ST.e1)
    xm_w = vec(S, LS, ST.xm)
    r = shape_reference(r_cmd, vec(S, LS, ST.r_shaped), vec(C, LC, CT.r_step), ramping, xm_w)
    c, s = np.cos(xa[IPSI]), np.sin(xa[IPSI])
    x = tracking_error(xa, e1, r, n, integral)
    if first:                                   # the reference model starts at the vehicle
        xm = x.copy()
    else:
        xm = xm_w.copy()
        rotate_pairs(xm, c, -s, integral)
    e = xm - x                                  # the model tracking error
    ea = e.copy()                               # what eq. 41 and 43 read: not the thrusts' common
    mean_f = 0.25 * (e[12] + e[13] + e[14] + e[15])   # part, whose equilibrium is the vehicle's
    for i in range(12, 16):                     # hover thrust, not the model's
        ea[i] = e[i] - mean_f                   # (docs/design-choices.md, "Eq. 41 and 43")
    u, active, clipped = mrac_step(ea, x, mat(C, LC, CT.P), mat(C, LC, CT.BtP),
                                   mat(S, LS, ST.K1), mat(C, LC, CT.lo), mat(C, LC, CT.hi),
                                   k[K.rate], k[K.dead_zone], k[K.dt], k[K.u0],
                                   int(k[K.n_adapt]))
    applied = False
    term = np.zeros(n)
    if k[K.modify] != 0.0:                      # eq. 37 with Remark 3's threshold
        dhat = vec(S, LS, ST.dhat)
        out_idx = vec(C, LC, CT.out_idx)
        applied = np.abs(dhat).max() > k[K.threshold]
        if applied:
            for b in range(out_idx.shape[0]):
                term[int(out_idx[b])] = dhat[b]
    limited(u, gamma_hat, common, k)
    xm_next = Amd @ xm + mat(C, LC, CT.Bmd) @ term   # its integral states stay 0 (design.py)
    count = vec(S, LS, ST.count)
    if integral:
        saturated = False
        for i in range(4):
            if u[i] <= 0.0 or u[i] >= k[K.u_max]:
                saturated = True
        integrate(e, xm_w, e1, ramping, saturated, c, s, k, count)
    rotate_pairs(xm_next, c, s, integral)
    xm_w[:] = xm_next
    count[N_CLIPPED] += 1.0 if clipped else 0.0
    count[ACTIVE] = 1.0 if active else 0.0
    count[APPLIED] = 1.0 if applied else 0.0
    return u, np.sqrt(e @ e)
