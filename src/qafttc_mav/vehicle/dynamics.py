"""Pure dynamics functions of the QBall-X4: eq. 1 (rigid body) and eq. 2 (allocation) from
model/rigid_body.py, eq. 5-6 (motors).

Every function is ``f(..., params) -> value`` with no state of its own, so the integrator and the
tests can call them freely.
"""

from __future__ import annotations


import numpy as np

from ..model.rigid_body import allocation, rigid_body_accel
from ..params import VehicleParams
from ..statevec import NA


def motor_thrust_rate(thrust_n: float, u_eff: float, p: VehicleParams) -> float:
    """Eq. 5-6: F_d = K omega u - omega F, limited to [F_d_min, F_d_max] and so that F stays
    within [0, F-bar] (the rate is cut to zero when it would push F past a bound)."""
    w = p.motor_bandwidth_radps
    fd = p.thrust_gain_n * w * u_eff - w * thrust_n
    if fd > p.thrust_rate_max_nps:
        fd = p.thrust_rate_max_nps
    elif fd < p.thrust_rate_min_nps:
        fd = p.thrust_rate_min_nps
    if thrust_n >= p.thrust_max_n and fd > 0.0:
        fd = 0.0
    elif thrust_n <= 0.0 and fd < 0.0:
        fd = 0.0
    return fd


def state_derivative(t: float, x: np.ndarray, u_eff: np.ndarray, p: VehicleParams,
                     horizontal_coupling: float = 1.0) -> np.ndarray:
    """Full 16-state derivative of eq. 1 with motors eq. 5-6; ``u_eff`` is the PWM input after the
    LOE fault of eq. 8, i.e. (1 - gamma_i) u_i."""
    del t  # time-invariant; kept in the signature f(t, x, u, params)
    xd = np.empty(NA)
    a = rigid_body_accel(x, p, horizontal_coupling)
    xd[0], xd[2], xd[4], xd[6], xd[8], xd[10] = x[1], x[3], x[5], x[7], x[9], x[11]
    xd[1], xd[3], xd[5], xd[7], xd[9], xd[11] = a
    for i in range(4):
        xd[12 + i] = motor_thrust_rate(x[12 + i], u_eff[i], p)
    return xd


def rk4_step(f, t: float, x: np.ndarray, h: float, *args) -> np.ndarray:
    """One classical fixed-step Runge-Kutta 4 step of x' = f(t, x, *args)."""
    k1 = f(t, x, *args)
    k2 = f(t + h / 2, x + h / 2 * k1, *args)
    k3 = f(t + h / 2, x + h / 2 * k2, *args)
    k4 = f(t + h, x + h * k3, *args)
    return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

