"""Eq. 1-2 and eq. 5-6 in plain Python: the textbook form the compiled kernels
(src/qafttc_mav/model/rigid_body.py, vehicle/kernels.py) are checked against, and a plant period
integrated with them (Plant.step's operations, in Python)."""

from __future__ import annotations

import math

import numpy as np

from qafttc_mav.faults import apply_loe
from qafttc_mav.params import VehicleParams
from qafttc_mav.statevec import IF, NA
from qafttc_mav.vehicle.dynamics import rk4_step


def allocation(f1: float, f2: float, f3: float, f4: float, p: VehicleParams):
    """Eq. 2: motor thrusts -> (U1 total lift, U2 roll, U3 pitch, U4 yaw moment).

    Rotors 1 and 2 turn clockwise, 3 and 4 counter-clockwise; pitch is F1 - F2, roll F3 - F4.
    """
    u1 = f1 + f2 + f3 + f4
    u2 = p.arm_length_m * (f3 - f4)
    u3 = p.arm_length_m * (f1 - f2)
    u4 = p.yaw_moment_coeff_m * (f1 + f2 - f3 - f4)
    return u1, u2, u3, u4


def rigid_body_accel(x: np.ndarray, p: VehicleParams, horizontal_coupling: float = 1.0):
    """Eq. 1: the six second derivatives given the state (thrusts are x[12:16]).

    ``horizontal_coupling`` scales the tilt-to-horizontal-acceleration terms; it is 1 for the
    nominal vehicle and is how model uncertainty on those entries of A is realised (see plant.py).
    """
    phi, theta, psi = x[6], x[8], x[10]
    u1, u2, u3, u4 = allocation(x[12], x[13], x[14], x[15], p)
    m = p.mass_kg
    k1, k2, k3 = p.drag_translational_nspm
    k4, k5, k6 = p.drag_rotational
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    a_x = horizontal_coupling * (cphi * sth * cpsi + sphi * spsi) * u1 / m - k1 / m * x[1]
    a_y = horizontal_coupling * (cphi * sth * spsi - sphi * cpsi) * u1 / m - k2 / m * x[3]
    a_z = cphi * cth * u1 / m - p.gravity_mps2 - k3 / m * x[5]
    a_phi = u2 / p.ixx_kgm2 - p.arm_length_m * k4 / p.ixx_kgm2 * x[7]
    a_th = u3 / p.iyy_kgm2 - p.arm_length_m * k5 / p.iyy_kgm2 * x[9]
    a_psi = u4 / p.izz_kgm2 - k6 / p.izz_kgm2 * x[11]
    return a_x, a_y, a_z, a_phi, a_th, a_psi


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




def plant_period(x, u, gamma, p: VehicleParams, hc: float, contact) -> tuple[np.ndarray, np.ndarray]:
    """One control period as Plant.step integrates it: the inputs clamped (NaN -> 0), eq. 8,
    ``physics_substeps`` RK4 steps with the thrust clamp and ``contact(x)`` after each.
    Returns (x, u_applied)."""
    u_applied = np.where(np.isnan(u), 0.0, np.clip(u, 0.0, p.pwm_input_max))
    u_eff = apply_loe(u_applied, gamma)
    h = p.dt_s / p.physics_substeps
    for _ in range(p.physics_substeps):
        x = rk4_step(state_derivative, 0.0, x, h, u_eff, p, hc)
        np.clip(x[IF], 0.0, p.thrust_max_n, out=x[IF])
        contact(x)
    return x, u_applied
