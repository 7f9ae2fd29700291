"""Eq. 1 (rigid body) and eq. 2 (force and moment allocation) as pure functions.

The paper's nonlinear model, shared by the vehicle (which integrates it with its true, uncertain
parameters) and the controller (whose ATSKF predicts with it on the nominal parameters, see
afttcs/controller.py): a model, not the truth.
"""

from __future__ import annotations

import math

import numpy as np

from ..params import VehicleParams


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
