"""One control period of the controller, compiled: the only implementation that flies
(docs/architecture.md, "One control period").

:func:`period` takes the state that arrived and the inputs the vehicle applied in each period
since the previous one (oldest first; more than one when states were lost, an entry unknown
where its input is not known), and makes, in this order:

1. the heading made continuous with the estimate (the models need psi continuous through pi);
2. the ATSKF over those periods (eq. 12-29): a prediction (eq. 14-15, 19-20, 24-25) for each
   period whose state was lost, then the full cycle with this state. Each period uses A_k at the
   estimate's heading, Q^x_k and eq. 1's remainder f_k (kernels.model_terms) and E_k = -B U_k
   (eq. 10) of the input applied in it; an unknown input is taken as the last one known (the
   vehicle holds its last command). The fault filter is corrected only where its model holds:
   not in ground contact, not spinning, not in yaw-free flight (controller.YawFree), not with a
   motor commanded to zero (FDDConfig); its estimate stays
   in its range (atskf_kernel.project_box);
3. eq. 28's estimate;
4. the tracking law (kernels.law: shaping, eq. 30-44, 37-40, 51);
5. the fault monitor (:func:`monitor`): gamma-hat split into the thrust deficit common to all
   motors and each motor's loss relative to it; a detection when a motor's relative loss crosses
   the threshold, again when a detected fault's loss moves by more than it, a clearing below
   the clear threshold.

The first period of a controller initialises (its state is the filter's initial estimate: no
ATSKF cycle; the reference model starts at the vehicle); a period after a restart of the law
(controller.py, after the relaxed hover) starts the reference model at the vehicle too. :func:`plan` is the inputs the law
would command over the next periods if no state came (docs/design-choices.md, "Predicted
inputs"). No kernel returns an array to Python (numba boxes it through a Python call, in which a
pending SIGINT/SIGTERM handler raises and numba then crashes the process): each writes into the
arrays it is given.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..layout import mat, vec
from ..statevec import IPSI, IZ
from .atskf_kernel import N_GAMMA, atskf_predict, atskf_step
from .kernels import (common_mode, heading_model, law, limited, model_terms, rbfnn_columns,
                      rbfnn_terms, relative_loss, tracking_error, wrap)
from .state import CT, K, O, ST, HOLD_GAMMA, N_PERIODS, RESTART


@njit(cache=True)
def estimate(S, LS, C, LC, y, u, known, last, c, s, learn):
    """The ATSKF over one period with input ``u`` (total; ``known``: whether it is the input
    the vehicle applied) at the heading (c, s) of the estimate before the first period since
    the last state: the full cycle with the measurement ``y`` if ``last`` (the fault filter
    corrected only if ``learn``), else a prediction only. Then eq. 28's estimate into ST.xa."""
    k = vec(C, LC, CT.scal)
    xa = vec(S, LS, ST.xa)
    Bd = mat(C, LC, CT.Bd)
    A = heading_model(mat(C, LC, CT.Ad), c, s)
    gamma = vec(S, LS, ST.gamma)
    Q, f = model_terms(xa, gamma, u, vec(S, LS, ST.unmodelled), known, c, s, vec(C, LC, CT.q0),
                       vec(C, LC, CT.fdd))
    n, nu = Bd.shape
    du = np.empty(nu)
    for j in range(nu):
        du[j] = u[j] - k[K.u0]
    f_model, f_rate = vec(S, LS, ST.f_model), np.zeros(4)
    E = bias_matrix(xa, f_model, u, gamma, A, C, LC, f_rate)
    if last:
        atskf_step(S, LS, C, LC, A, Q, f, du, y, E, learn)
    else:
        atskf_predict(S, LS, C, LC, A, Q, f, du, E)
    if gamma.shape[0] > N_GAMMA:
        f_model += k[K.dt] * f_rate
        norm = np.sqrt((gamma[N_GAMMA:] ** 2).sum())   # the weights' bound (Remark 3)
        if norm > k[K.w_max]:
            gamma[N_GAMMA:] *= k[K.w_max] / norm
    xa[:] = vec(S, LS, ST.x_bar) + mat(S, LS, ST.V) @ gamma      # eq. 28


@njit(cache=True)
def motor_rate(f_model, u, gamma, C, LC, f_rate):
    """The nominal motors' thrust rate over one period (eq. 5 discretised: the thrust rows of
    A_d, B_d), driven by the input ``u`` as the fault estimate says each motor delivers it,
    (1 - gamma-hat) u, from the thrusts ``f_model`` (deviations from F0): the model whose thrusts
    the RBFNN's regressors use (rbfnn.py). Into ``f_rate``; f_model + dt f_rate is the next."""
    Ad, Bd = mat(C, LC, CT.Ad), mat(C, LC, CT.Bd)
    k = vec(C, LC, CT.scal)
    for i in range(4):
        g = min(max(gamma[i], 0.0), 1.0)
        nxt = Ad[12 + i, 12 + i] * f_model[i] + Bd[12 + i, i] * ((1.0 - g) * u[i] - k[K.u0])
        f_rate[i] = (nxt - f_model[i]) / k[K.dt]


@njit(cache=True)
def weight_terms(xa, f_model, u, gamma, A, C, LC, f_rate):
    """The RBFNN's G (kernels.rbfnn_terms: Delta-hat = G W-hat) over a period with the input
    ``u`` from the estimate ``xa`` and the motor model's thrusts ``f_model``; the model's rate
    over the period into ``f_rate`` (:func:`motor_rate`)."""
    motor_rate(f_model, u, gamma, C, LC, f_rate)
    G = np.empty((vec(C, LC, CT.out_idx).shape[0], gamma.shape[0] - N_GAMMA))
    rbfnn_terms(xa, f_model, f_rate, A, C, LC, G)
    return G


@njit(cache=True)
def bias_matrix(xa, f_model, u, gamma, A, C, LC, f_rate):
    """E_k of the bias vector ``gamma``: eq. 10's -B U_k for the four faults, then, with the
    RBFNN, its weights' columns (kernels.rbfnn_columns of :func:`weight_terms`; the motor
    model's rate into ``f_rate``)."""
    Bd = mat(C, LC, CT.Bd)
    n, nu = Bd.shape
    p = gamma.shape[0]
    E = np.zeros((n, p))
    for i in range(n):
        for j in range(nu):
            E[i, j] = -Bd[i, j] * u[j]
    if p > N_GAMMA:
        rbfnn_columns(weight_terms(xa, f_model, u, gamma, A, C, LC, f_rate), C, LC, E, N_GAMMA)
    return E


@njit(cache=True)
def model_error(S, LS, C, LC, xa, u, dhat):
    """The RBFNN's Delta-hat (eq. 40) over the period with the input ``u`` (total) from the
    estimate ``xa``, on its output rows, into ``dhat``."""
    gamma = vec(S, LS, ST.gamma)
    dhat[:] = 0.0
    if gamma.shape[0] == N_GAMMA:
        return
    A = heading_model(mat(C, LC, CT.Ad), np.cos(xa[IPSI]), np.sin(xa[IPSI]))
    G = weight_terms(xa, vec(S, LS, ST.f_model), u, gamma, A, C, LC, np.empty(4))
    dhat[:] = G @ gamma[N_GAMMA:]


THRUST_SETTLE_S = 1.0        # a common thrust deficit is announced after this long above threshold


@njit(cache=True)
def monitor(S, LS, k, out, LO, c):
    """The fault monitor of this period. The filter's gamma-hat (in ``out``'s gamma_hat on entry)
    is read as a thrust deficit common to every motor, ``c`` (:func:`common_mode` of this period,
    held in the state's common[0]: payload, thrust gain, battery sag) and each motor's loss
    relative to it (kernels.relative_loss): a fault is a motor weaker than the others. The losses replace gamma_hat in
    ``out`` (the FDD's per-motor estimate: telemetry, record), the hover thrust it leaves as a
    fraction of the maximum, u0 / (u_max (1 - c)), goes to its thrust_margin. ``out``'s events
    entry per motor is 1 (detected, or detected again), -1 (cleared) or 0; its fifth entry is 1
    when the common deficit has been above the detection threshold for THRUST_SETTLE_S
    (announced once, the estimate settled; re-armed below the clear threshold)."""
    det, ann = vec(S, LS, ST.detected), vec(S, LS, ST.announced)
    events = vec(out, LO, O.events)
    n = vec(out, LO, O.n_events)
    loss = vec(out, LO, O.gamma_hat)
    th = k[K.detect]
    common = vec(S, LS, ST.common)
    common[0] = c
    for i in range(4):
        loss[i] = relative_loss(loss[i], c)
    margin = vec(out, LO, O.thrust_margin)
    margin[0] = k[K.u0] / (k[K.u_max] * max(1.0 - c, 1e-9))
    for i in range(4):
        g = loss[i]
        if det[i] != 0.0 and g < k[K.clear]:
            det[i] = 0.0
            events[i] = -1.0
            n[0] += 1.0
        elif g > th and (det[i] == 0.0 or abs(g - ann[i]) > th):
            det[i] = 1.0
            ann[i] = g
            events[i] = 1.0
            n[0] += 1.0
    # common[1]: periods the deficit has been above the threshold, -1 once announced
    if c > th and common[1] >= 0.0:
        common[1] += 1.0
        if common[1] * k[K.dt] >= THRUST_SETTLE_S - 1e-9:
            common[1] = -1.0
            events[4] = 1.0
            n[0] += 1.0
    elif c < k[K.clear] or (c <= th and common[1] > 0.0):
        common[1] = 0.0


@njit(cache=True)
def period(S, LS, C, LC, y_meas, r_cmd, inputs, n_inputs, known, out, LO):
    """One control period (see the module doc). ``inputs`` (rows, total PWM) and ``known``
    (1 where the row is the input applied) hold the ``n_inputs`` periods since the last state,
    oldest first. Updates the state buffer ``S`` and writes the output vector ``out`` (its
    table ``LO``: state.O)."""
    k = vec(C, LC, CT.scal)
    count = vec(S, LS, ST.count)
    first = count[N_PERIODS] == 0.0
    xa = vec(S, LS, ST.xa)
    u_prev = vec(S, LS, ST.u_prev)
    y = y_meas.copy()
    if first:
        vec(S, LS, ST.r_shaped)[:] = r_cmd
    else:
        y[10] = xa[10] + wrap(y[10] - xa[10])             # continuous with the estimate
        guess = u_prev.copy()
        c, s = np.cos(xa[IPSI]), np.sin(xa[IPSI])
        aloft = y[IZ] > k[K.ground]                       # not in ground contact (FDDConfig)
        aloft = aloft and abs(y[IPSI + 1]) <= k[K.spin_max]   # nor spinning,
        aloft = aloft and count[HOLD_GAMMA] == 0.0            # nor flying yaw-free
        for j in range(n_inputs):
            u = inputs[j] if known[j] != 0.0 else guess
            learn = aloft and u.min() > 0.0               # a motor commanded to zero: no E column
            estimate(S, LS, C, LC, y, u, known[j] != 0.0, j == n_inputs - 1, c, s, learn)
            guess = u.copy()
    out[:] = 0.0
    gh = vec(out, LO, O.gamma_hat)
    gh[:] = vec(S, LS, ST.gamma)[:N_GAMMA]
    # this period's common thrust deficit: eq. 51 compensates it, the monitor reports it
    common = common_mode(gh, vec(S, LS, ST.common)[0], k[K.detect])
    restart = count[RESTART] != 0.0                       # the law restarted (controller.py)
    count[RESTART] = 0.0
    u, e_norm = law(S, LS, C, LC, xa, r_cmd, gh, common, first or restart)
    u_prev[:] = u
    # the model error the filter will predict over this period (this estimate, this command);
    # the next period's law adds it to the reference model (eq. 37)
    dhat = vec(S, LS, ST.dhat)
    model_error(S, LS, C, LC, xa, u, dhat)
    vec(out, LO, O.dhat)[:] = dhat
    count[N_PERIODS] += 1.0
    vec(out, LO, O.u)[:] = u
    xabs = vec(out, LO, O.x_abs)
    for i in range(16):
        xabs[i] = xa[i]
    for i in range(12, 16):
        xabs[i] += k[K.F0]
    vec(out, LO, O.e_norm)[0] = e_norm
    if k[K.fdd] != 0.0:
        monitor(S, LS, k, out, LO, common)


@njit(cache=True)
def plan(S, LS, C, LC, u, r_cmd, n, rows):
    """The inputs the law would command over the next ``n`` periods if no state came, after a
    period that commanded ``u`` towards ``r_cmd``, into ``rows``: the estimate carried forward
    with the filter's own model (A_k at the predicted heading, B_d, E gamma-hat with gamma-hat
    and the RBFNN's weights held, eq. 1's remainder f_k), each period driven by the input before it, the shaped
    reference moved on towards ``r_cmd``; at each predicted state eq. 34 with the present gains
    and integral, then eq. 51 and the limits. Nothing of the controller changes (a copy of the
    thrust-rate counters is used)."""
    k = vec(C, LC, CT.scal)
    Ad, Bd = mat(C, LC, CT.Ad), mat(C, LC, CT.Bd)
    xa = vec(S, LS, ST.xa).copy()
    gam_all = vec(S, LS, ST.gamma).copy()
    gam = gam_all[:N_GAMMA].copy()
    rs = vec(S, LS, ST.r_shaped).copy()
    r_step = vec(C, LC, CT.r_step)
    unmodelled = vec(S, LS, ST.unmodelled).copy()
    K1, e1 = mat(S, LS, ST.K1), vec(S, LS, ST.e1)
    n_x = mat(C, LC, CT.Amd).shape[0]
    u = u.copy()
    common = common_mode(gam, vec(S, LS, ST.common)[0], k[K.detect])
    f_model = vec(S, LS, ST.f_model).copy()
    for j in range(n):
        c, s = np.cos(xa[IPSI]), np.sin(xa[IPSI])
        A = heading_model(Ad, c, s)
        _, f = model_terms(xa, gam, u, unmodelled, True, c, s, vec(C, LC, CT.q0),
                           vec(C, LC, CT.fdd))
        f_rate = np.zeros(4)                       # the faults and the RBFNN's model error
        xa = A @ xa + Bd @ (u - k[K.u0]) + f + bias_matrix(xa, f_model, u, gam_all, A, C, LC,
                                                             f_rate) @ gam_all
        f_model += k[K.dt] * f_rate
        for i in range(4):                         # the shaping of kernels.shape_reference
            want = r_cmd[i] - rs[i]
            if i == 3:
                want = wrap(want)
            rs[i] += min(max(want, -r_step[i]), r_step[i])
        x = tracking_error(xa, e1, rs, n_x, k[K.integral] != 0.0)
        u = k[K.u0] + K1 @ x                       # eq. 34
        limited(u, gam, common, k)                 # eq. 51, limits
        rows[j, :] = u
