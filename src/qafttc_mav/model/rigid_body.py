"""Eq. 1 (rigid body) and eq. 2 (force and moment allocation), compiled: the one implementation,
shared by the vehicle (which integrates it with its true, uncertain parameters:
vehicle/kernels.py) and the controller (whose FDD predicts with it on the nominal parameters:
afttcs/kernels.model_terms). A model, not the truth.

The parameters come as a vector laid out by ``BODY`` (:func:`pack_body`); the plant's and the
FDD's parameter vectors start with it. :func:`rigid_body_accel` and :func:`allocation` are the
same kernels called from Python (pure functions of the state and the parameters).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..layout import fields
from ..params import VehicleParams

# eq. 1's parameters: mass, gravity, arm, yaw moment per thrust, inertias, the drag terms as
# eq. 1 uses them (c1..c3 = k1..k3 / m, c4 = L k4 / Ixx, c5 = L k5 / Iyy, c6 = k6 / Izz) and the
# centre of gravity's offset (cx, cy; zero on the nominal vehicle: uncertainty.py)
BODY = fields("BODY", "m g L ky ixx iyy izz c1 c2 c3 c4 c5 c6 cx cy")


def pack_body(p: VehicleParams) -> list[float]:
    """The entries of ``BODY`` for ``p``."""
    k1, k2, k3 = p.drag_translational_nspm
    k4, k5, k6 = p.drag_rotational
    m = p.mass_kg
    return [m, p.gravity_mps2, p.arm_length_m, p.yaw_moment_coeff_m, p.ixx_kgm2, p.iyy_kgm2,
            p.izz_kgm2, k1 / m, k2 / m, k3 / m, p.arm_length_m * k4 / p.ixx_kgm2,
            p.arm_length_m * k5 / p.iyy_kgm2, k6 / p.izz_kgm2, *p.cog_offset_m]


@njit(cache=True)
def allocate(f1, f2, f3, f4, L, ky):
    """Eq. 2: motor thrusts -> (U1 total lift, U2 roll, U3 pitch, U4 yaw moment). Rotors 1 and 2
    turn clockwise, 3 and 4 counter-clockwise; pitch is F1 - F2, roll F3 - F4."""
    return f1 + f2 + f3 + f4, L * (f3 - f4), L * (f1 - f2), ky * (f1 + f2 - f3 - f4)


@njit(cache=True)
def body_accel(x, F, P, hc, out):
    """Eq. 1: the six second derivatives x'', y'', z'', phi'', theta'', psi'' into the rows 1, 3,
    5, 7, 9, 11 of ``out`` (the velocity rows of the state derivative), given the state ``x``
    (statevec order: angles x[6], x[8], x[10]; velocities and rates x[1], x[3], ..., x[11]),
    the motor thrusts ``F`` (4) and the parameters ``P`` (BODY first). ``hc`` scales the
    tilt-to-horizontal-acceleration terms: 1 for the nominal vehicle; how model uncertainty on
    those entries of A is realised (vehicle/plant.py). A centre of gravity off the rotors'
    centre (cx, cy) gives the total thrust a moment about it: roll -cy U1, pitch +cx U1."""
    m, g = P[BODY.m], P[BODY.g]
    u1, u2, u3, u4 = allocate(F[0], F[1], F[2], F[3], P[BODY.L], P[BODY.ky])
    u2 -= P[BODY.cy] * u1
    u3 += P[BODY.cx] * u1
    phi, theta, psi = x[6], x[8], x[10]
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    out[1] = hc * (cphi * sth * cpsi + sphi * spsi) * u1 / m - P[BODY.c1] * x[1]
    out[3] = hc * (cphi * sth * spsi - sphi * cpsi) * u1 / m - P[BODY.c2] * x[3]
    out[5] = cphi * cth * u1 / m - g - P[BODY.c3] * x[5]
    out[7] = u2 / P[BODY.ixx] - P[BODY.c4] * x[7]
    out[9] = u3 / P[BODY.iyy] - P[BODY.c5] * x[9]
    out[11] = u4 / P[BODY.izz] - P[BODY.c6] * x[11]


def allocation(f1: float, f2: float, f3: float, f4: float, p: VehicleParams):
    """Eq. 2 for the parameters ``p`` (the compiled :func:`allocate`)."""
    return allocate(float(f1), float(f2), float(f3), float(f4), p.arm_length_m,
                    p.yaw_moment_coeff_m)


def rigid_body_accel(x, p: VehicleParams, horizontal_coupling: float = 1.0):
    """Eq. 1 for the state ``x`` (16, thrusts x[12:16]) and the parameters ``p`` (the compiled
    :func:`body_accel`)."""
    x = np.asarray(x, dtype=float)
    out = np.zeros(12)
    body_accel(x, x[12:16].copy(), np.array(pack_body(p)), float(horizontal_coupling), out)
    return tuple(float(v) for v in out[1::2])
