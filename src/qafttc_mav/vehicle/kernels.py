"""The plant's control period, compiled (numba): eq. 1-2 (model/rigid_body.py, the one
implementation, shared with the controller's FDD) with the motors of eq. 5-6, integrated by RK4,
the thrust clamp [0, F-bar] and ground contact after each step, crashes detected.
vehicle/dynamics.py calls the same kernels from Python (the pure functions the tests check in
closed form); tests/reference/dynamics.py is the textbook form they are checked against.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..layout import fields
from ..model.rigid_body import BODY, body_accel, pack_body

# the plant's parameter vector: eq. 1's (BODY), then the motors' and the crash limits
# (s1..s4: each motor's thrust scale, uncertainty.py; 1 on the nominal vehicle)
PL = fields("PL", BODY._fields + ("w", "kw", "fd_lo", "fd_hi", "fmax", "crash_v", "crash_tilt",
                                  "s1", "s2", "s3", "s4"))


def pack_params(p) -> np.ndarray:
    """The plant's parameter vector (PL) for the vehicle parameters ``p``."""
    return np.array(pack_body(p) + [
        p.motor_bandwidth_radps, p.thrust_gain_n * p.motor_bandwidth_radps,
        p.thrust_rate_min_nps, p.thrust_rate_max_nps, p.thrust_max_n, p.crash_speed_mps,
        p.crash_tilt_rad, *p.motor_thrust_scale])


@njit(cache=True)
def thrust_rate(F, kwu, w, lo, hi, fmax):
    """Eq. 5-6: F_d = K omega u - omega F (``kwu`` = K omega u), limited to [lo, hi] and so that
    F stays within [0, F-bar] (the rate is cut to zero when it would push F past a bound)."""
    fd = kwu - w * F
    if fd > hi:
        fd = hi
    elif fd < lo:
        fd = lo
    if F >= fmax and fd > 0.0:
        fd = 0.0
    elif F <= 0.0 and fd < 0.0:
        fd = 0.0
    return fd


@njit(cache=True)
def derivative(s, kwu, P, hc, out):
    """The 16-state derivative of eq. 1 with the motors of eq. 5-6 into ``out``; ``kwu`` is
    K omega (1 - gamma) u per motor (eq. 8 and the motor's thrust scale applied); a motor's
    maximum thrust is F-bar times its thrust scale."""
    for i in range(6):                         # positions and angles: their rates
        out[2 * i] = s[2 * i + 1]
    body_accel(s, s[12:16], P, hc, out)
    for i in range(4):
        out[12 + i] = thrust_rate(s[12 + i], kwu[i], P[PL.w], P[PL.fd_lo], P[PL.fd_hi],
                                  P[PL.fmax] * P[PL.s1 + i])


@njit(cache=True)
def control_period(x, u, gamma, umax, u_applied, P, hc, h, n, crashed):
    """Advance ``x`` (16, in place) by ``n`` RK4 steps of ``h`` with the PWM inputs ``u`` held.
    The inputs are taken as Plant.step's reference path takes them, and written to
    ``u_applied``: NaN -> 0 (motor off), clamped to [0, umax], all 0 when ``crashed``; each motor
    receives (1 - gamma) u (eq. 8). Returns (event, value, on_ground): event 0 none, 1 tilt
    crash (value = tilt), 2 touch-down crash (value = speed)."""
    kwu = np.empty(4)
    for i in range(4):
        v = u[i]
        if crashed or v != v:
            v = 0.0
        else:
            v = min(max(v, 0.0), umax)
        u_applied[i] = v
        kwu[i] = P[PL.kw] * ((1.0 - gamma[i]) * v) * P[PL.s1 + i]
    k1 = np.empty(16)
    k2 = np.empty(16)
    k3 = np.empty(16)
    k4 = np.empty(16)
    s = np.empty(16)
    h2 = h / 2
    h6 = h / 6.0
    event = 0
    value = 0.0
    on_ground = x[4] <= 0.0
    fmax = P[PL.fmax]
    for _ in range(n):
        derivative(x, kwu, P, hc, k1)
        for i in range(16):
            s[i] = x[i] + h2 * k1[i]
        derivative(s, kwu, P, hc, k2)
        for i in range(16):
            s[i] = x[i] + h2 * k2[i]
        derivative(s, kwu, P, hc, k3)
        for i in range(16):
            s[i] = x[i] + h * k3[i]
        derivative(s, kwu, P, hc, k4)
        for i in range(16):
            x[i] = x[i] + h6 * (((k1[i] + 2 * k2[i]) + 2 * k3[i]) + k4[i])
        for i in range(12, 16):
            x[i] = min(max(x[i], 0.0), fmax * P[PL.s1 + i - 12])
        # ground contact and crash (Plant._contact)
        tilt = max(abs(x[6]), abs(x[8]))
        if not crashed and tilt > P[PL.crash_tilt]:
            crashed = True
            event, value = 1, tilt
        if x[4] < 0.0:
            speed = -x[5]
            if not crashed and speed > P[PL.crash_v]:
                crashed = True
                event, value = 2, speed
            x[4] = 0.0
            x[5] = max(x[5], 0.0)
            x[1] = 0.0
            x[3] = 0.0
            x[6] = 0.0
            x[8] = 0.0
            x[7] = 0.0
            x[9] = 0.0
            x[11] = 0.0
            on_ground = True
        else:
            on_ground = x[4] <= 0.0
        if crashed:
            for i in range(12, 16):
                x[i] = 0.0
    return event, value, on_ground
