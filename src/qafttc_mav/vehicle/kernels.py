"""Compiled (numba) kernel of the plant's hot loop.

``control_period`` integrates one control period: ``n`` RK4 steps of eq. 1-2 with motors eq. 5-6
(the same operations, in the same order, as ``dynamics.rk4_step(dynamics.state_derivative)``),
the thrust clamp [0, F-bar] and ground contact after each step, exactly as ``Plant.step`` does
in Python for the linear plant. Tests check it against the pure-Python reference.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# layout of the parameter vector (see pack_params)
(P_M, P_G, P_L, P_KY, P_IXX, P_IYY, P_IZZ, P_C1, P_C2, P_C3, P_C4, P_C5, P_C6, P_W, P_KW,
 P_FDLO, P_FDHI, P_FMAX, P_CRASH_V, P_CRASH_TILT) = range(20)


def pack_params(p, horizontal_coupling: float) -> np.ndarray:
    k1, k2, k3 = p.drag_translational_nspm
    k4, k5, k6 = p.drag_rotational
    m = p.mass_kg
    return np.array([
        m, p.gravity_mps2, p.arm_length_m, p.yaw_moment_coeff_m, p.ixx_kgm2, p.iyy_kgm2,
        p.izz_kgm2, k1 / m, k2 / m, k3 / m, p.arm_length_m * k4 / p.ixx_kgm2,
        p.arm_length_m * k5 / p.iyy_kgm2, k6 / p.izz_kgm2, p.motor_bandwidth_radps,
        p.thrust_gain_n * p.motor_bandwidth_radps, p.thrust_rate_min_nps, p.thrust_rate_max_nps,
        p.thrust_max_n, p.crash_speed_mps, p.crash_tilt_rad])


@njit(cache=True)
def _deriv(s, kwu, P, hc, out):
    m, g, L, ky = P[P_M], P[P_G], P[P_L], P[P_KY]
    phi, theta, psi = s[6], s[8], s[10]
    f1, f2, f3, f4 = s[12], s[13], s[14], s[15]
    u1 = f1 + f2 + f3 + f4
    u2 = L * (f3 - f4)
    u3 = L * (f1 - f2)
    u4 = ky * (f1 + f2 - f3 - f4)
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    out[0] = s[1]
    out[1] = hc * (cphi * sth * cpsi + sphi * spsi) * u1 / m - P[P_C1] * s[1]
    out[2] = s[3]
    out[3] = hc * (cphi * sth * spsi - sphi * cpsi) * u1 / m - P[P_C2] * s[3]
    out[4] = s[5]
    out[5] = cphi * cth * u1 / m - g - P[P_C3] * s[5]
    out[6] = s[7]
    out[7] = u2 / P[P_IXX] - P[P_C4] * s[7]
    out[8] = s[9]
    out[9] = u3 / P[P_IYY] - P[P_C5] * s[9]
    out[10] = s[11]
    out[11] = u4 / P[P_IZZ] - P[P_C6] * s[11]
    w, lo, hi, fmax = P[P_W], P[P_FDLO], P[P_FDHI], P[P_FMAX]
    for i in range(4):
        F = s[12 + i]
        fd = kwu[i] - w * F
        if fd > hi:
            fd = hi
        elif fd < lo:
            fd = lo
        if F >= fmax and fd > 0.0:
            fd = 0.0
        elif F <= 0.0 and fd < 0.0:
            fd = 0.0
        out[12 + i] = fd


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
        kwu[i] = P[P_KW] * ((1.0 - gamma[i]) * v)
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
    fmax = P[P_FMAX]
    for _ in range(n):
        _deriv(x, kwu, P, hc, k1)
        for i in range(16):
            s[i] = x[i] + h2 * k1[i]
        _deriv(s, kwu, P, hc, k2)
        for i in range(16):
            s[i] = x[i] + h2 * k2[i]
        _deriv(s, kwu, P, hc, k3)
        for i in range(16):
            s[i] = x[i] + h * k3[i]
        _deriv(s, kwu, P, hc, k4)
        for i in range(16):
            x[i] = x[i] + h6 * (((k1[i] + 2 * k2[i]) + 2 * k3[i]) + k4[i])
        for i in range(12, 16):
            x[i] = min(max(x[i], 0.0), fmax)
        # ground contact and crash (Plant._contact)
        tilt = max(abs(x[6]), abs(x[8]))
        if not crashed and tilt > P[P_CRASH_TILT]:
            crashed = True
            event, value = 1, tilt
        if x[4] < 0.0:
            speed = -x[5]
            if not crashed and speed > P[P_CRASH_V]:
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
