"""Pure dynamics functions of the QBall-X4, called from Python: eq. 1-2 and eq. 5-6 are the
compiled kernels the plant flies (model/rigid_body.py, vehicle/kernels.py), so what the closed-form
tests check is what flies. Every function is ``f(..., params) -> value`` with no state of its own.
"""

from __future__ import annotations

import numpy as np

from ..model.rigid_body import allocation, rigid_body_accel
from ..params import VehicleParams
from ..statevec import NA
from .kernels import PL, derivative, pack_params, thrust_rate


def motor_thrust_rate(thrust_n: float, u_eff: float, p: VehicleParams) -> float:
    """Eq. 5-6: F_d = K omega u - omega F, limited to [F_d_min, F_d_max] and so that F stays
    within [0, F-bar] (the rate is cut to zero when it would push F past a bound)."""
    w = p.motor_bandwidth_radps
    return thrust_rate(float(thrust_n), p.thrust_gain_n * w * float(u_eff), w,
                       p.thrust_rate_min_nps, p.thrust_rate_max_nps, p.thrust_max_n)


def state_derivative(t: float, x: np.ndarray, u_eff: np.ndarray, p: VehicleParams,
                     horizontal_coupling: float = 1.0) -> np.ndarray:
    """Full 16-state derivative of eq. 1 with motors eq. 5-6; ``u_eff`` is the PWM input after the
    LOE fault of eq. 8, i.e. (1 - gamma_i) u_i."""
    del t  # time-invariant; kept in the signature f(t, x, u, params)
    P = pack_params(p)
    xd = np.empty(NA)
    kwu = P[PL.kw] * np.asarray(u_eff, dtype=float) * np.asarray(p.motor_thrust_scale)
    derivative(np.asarray(x, dtype=float), kwu, P,
               float(horizontal_coupling), xd)
    return xd


def rk4_step(f, t: float, x: np.ndarray, h: float, *args) -> np.ndarray:
    """One classical fixed-step Runge-Kutta 4 step of x' = f(t, x, *args)."""
    k1 = f(t, x, *args)
    k2 = f(t + h / 2, x + h / 2 * k1, *args)
    k3 = f(t + h / 2, x + h / 2 * k2, *args)
    k4 = f(t + h, x + h * k3, *args)
    return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


__all__ = ["allocation", "rigid_body_accel", "motor_thrust_rate", "state_derivative", "rk4_step"]
