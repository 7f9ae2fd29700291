"""``plant: rigid_body``: the QBall-X4 as a rigid body with spinning rotors, compiled (numba), for
flight far from hover (a vehicle spinning about its thrust axis after a motor loss, issue 17).

Its own state, 17 entries (``RB``): position p and velocity v in the world frame (z up, as
statevec.py), the attitude quaternion q = (w, x, y, z) from body to world (unit; no Euler-angle
singularity), the body rates omega = (p, q, r) and the four thrusts F. The equations:

- translation (eq. 1's first three rows in vector form): v' = R(q) e3 U1 / m - g e3 - (k_i / m)
  v_i, with the horizontal components of the thrust scaled by ``hc`` as on the nonlinear plant
  (how delta A acts on the tilt coupling, vehicle/plant.py);
- attitude kinematics: q' = q (x) (0, omega) / 2 (Hamilton product), renormalised after each
  RK4 step;
- rotation, Euler's equations for a body with spinning rotors (e.g. Mahony, Kumar and Corke,
  IEEE RAM 2012, eq. 6; Bouabdallah 2007, eq. 2.19): I omega' = tau - omega x (I omega + h e3)
  - h' e3 - D omega, with I = diag(Ixx, Iyy, Izz); tau = (U2 - cy U1, U3 + cx U1, U4) of eq. 2
  (U4 = K_y (F1 + F2 - F3 - F4): the rotors' yaw-drag torque, K_y their drag-to-thrust ratio);
  D omega eq. 1's rotational drag (L k4, L k5, k6) taken on the body rates (equal to the Euler
  rates at small attitude); h = J_r sum_i s_i Omega_i the rotors' angular momentum along the
  body z axis (s = -1, -1, +1, +1: rotors 1, 2 clockwise seen from above), Omega_i = sqrt(F_i /
  k_T); -omega x h e3 is the rotors' gyroscopic torque and -h' e3 the reaction to their spin-up,
  h' = J_r sum_i s_i F_i' / (2 k_T max(Omega_i, Omega_min)) (params.RotorParams);
- motors: eq. 5-6 (kernels.thrust_rate), faults eq. 8, the thrust clamp, ground contact and the
  crash rules of the nonlinear plant (kernels.control_period).

What the rest of the code sees is the 16-entry x_a of statevec.py, derived after every RK4 step
(:func:`to_x_a`): ZYX Euler angles phi = atan2(2(wx + yz), 1 - 2(x^2 + y^2)), theta =
asin(2(wy - zx)), psi = atan2(2(wz + xy), 1 - 2(y^2 + z^2)), the same angles as eq. 1's (its
thrust direction is R = Rz(psi) Ry(theta) Rx(phi) times e3); psi is unwrapped against the
previous value (continuous through +/-pi, as the nonlinear plant's integrated psi); the Euler
rates from the body rates, phi' = p + (q sin phi + r cos phi) tan theta, theta' = q cos phi -
r sin phi, psi' = (q sin phi + r cos phi) / cos theta. At theta = +/-90 deg these are singular
(gimbal lock: phi and psi are no longer separate, atan2 still gives a finite pair); cos theta
is held at least ``COS_MIN`` in magnitude so the rates stay finite. The vehicle crashes on
tilt at 75 deg (crash_tilt_rad) long before; only a crashed vehicle tumbling to the ground
reaches it, and its own state (the quaternion) is not affected.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..layout import fields
from ..model.rigid_body import allocate
from ..params import RotorParams, VehicleParams
from .kernels import PL, pack_params, thrust_rate

RB = fields("RB", "px py pz vx vy vz qw qx qy qz wx wy wz f1 f2 f3 f4")
NRB = 17
# the plant's parameters (PL) and the rotors' (params.RotorParams)
RPL = fields("RPL", PL._fields + ("jr", "kt", "om_min"))
COS_MIN = 1e-9          # |cos theta| floor in the Euler rates (pitch 90 deg)
SPIN = (-1.0, -1.0, 1.0, 1.0)   # each rotor's spin along body z (eq. 2: 1, 2 clockwise)


def pack_rigid(p: VehicleParams, rotor: RotorParams) -> np.ndarray:
    """The rigid-body plant's parameter vector (RPL) for ``p`` and ``rotor``."""
    return np.concatenate([pack_params(p), [rotor.inertia_kgm2, rotor.thrust_coeff_nps2,
                                            rotor.speed_min_radps]])


@njit(cache=True)
def rotor_momentum(F, Fd, jr, kt, om_min):
    """The rotors' angular momentum h along body z and its rate h' (see the module doc)."""
    h = 0.0
    hd = 0.0
    for i in range(4):
        om = math.sqrt(max(F[i], 0.0) / kt)
        h += SPIN[i] * om
        hd += SPIN[i] * Fd[i] / (2.0 * kt * max(om, om_min))
    return jr * h, jr * hd


@njit(cache=True)
def rb_derivative(s, kwu, P, hc, out):
    """The 17-state derivative (RB order) into ``out``; ``kwu`` is K omega (1 - gamma) u per
    motor (eq. 8 and the motor's thrust scale applied), as kernels.derivative's."""
    m = P[RPL.m]
    u1, u2, u3, u4 = allocate(s[13], s[14], s[15], s[16], P[RPL.L], P[RPL.ky])
    u2 -= P[RPL.cy] * u1
    u3 += P[RPL.cx] * u1
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    wx, wy, wz = s[10], s[11], s[12]
    a = u1 / m                                  # thrust along R(q) e3
    out[0], out[1], out[2] = s[3], s[4], s[5]
    out[3] = hc * 2.0 * (qx * qz + qw * qy) * a - P[RPL.c1] * s[3]
    out[4] = hc * 2.0 * (qy * qz - qw * qx) * a - P[RPL.c2] * s[4]
    out[5] = (1.0 - 2.0 * (qx * qx + qy * qy)) * a - P[RPL.g] - P[RPL.c3] * s[5]
    out[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    for i in range(4):
        out[13 + i] = thrust_rate(s[13 + i], kwu[i], P[RPL.w], P[RPL.fd_lo], P[RPL.fd_hi],
                                  P[RPL.fmax] * P[RPL.s1 + i])
    h, hd = rotor_momentum(s[13:17], out[13:17], P[RPL.jr], P[RPL.kt], P[RPL.om_min])
    ix, iy, iz = P[RPL.ixx], P[RPL.iyy], P[RPL.izz]
    lx, ly, lz = ix * wx, iy * wy, iz * wz + h     # body and rotors' angular momentum
    out[10] = (u2 - (wy * lz - wz * ly)) / ix - P[RPL.c4] * wx
    out[11] = (u3 - (wz * lx - wx * lz)) / iy - P[RPL.c5] * wy
    out[12] = (u4 - (wx * ly - wy * lx) - hd) / iz - P[RPL.c6] * wz


@njit(cache=True)
def to_x_a(s, x):
    """The 16-entry x_a of statevec.py from the rigid-body state ``s`` into ``x`` (module doc);
    x[10] on entry is the previous psi, which the new one is unwrapped against."""
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    for i in range(3):
        x[2 * i] = s[i]
        x[2 * i + 1] = s[3 + i]
    phi = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    theta = math.asin(min(max(2.0 * (qw * qy - qz * qx), -1.0), 1.0))
    psi = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    turn = psi - x[10]
    psi = x[10] + (turn - 2.0 * math.pi * math.floor((turn + math.pi) / (2.0 * math.pi)))
    ct = math.cos(theta)
    if abs(ct) < COS_MIN:
        ct = COS_MIN if ct >= 0.0 else -COS_MIN
    sp, cp = math.sin(phi), math.cos(phi)
    lean = s[11] * sp + s[12] * cp
    x[6], x[7] = phi, s[10] + lean * math.sin(theta) / ct
    x[8], x[9] = theta, s[11] * cp - s[12] * sp
    x[10], x[11] = psi, lean / ct
    for i in range(4):
        x[12 + i] = s[13 + i]


@njit(cache=True)
def from_x_a(x, s):
    """The rigid-body state ``s`` of the x_a ``x`` (its Euler angles and rates): q = qz(psi)
    qy(theta) qx(phi), omega = (phi' - psi' sin theta, theta' cos phi + psi' sin phi cos theta,
    psi' cos phi cos theta - theta' sin phi)."""
    for i in range(3):
        s[i] = x[2 * i]
        s[3 + i] = x[2 * i + 1]
    phi, theta, psi = x[6], x[8], x[10]
    c1, s1 = math.cos(phi / 2), math.sin(phi / 2)
    c2, s2 = math.cos(theta / 2), math.sin(theta / 2)
    c3, s3 = math.cos(psi / 2), math.sin(psi / 2)
    s[6] = c1 * c2 * c3 + s1 * s2 * s3
    s[7] = s1 * c2 * c3 - c1 * s2 * s3
    s[8] = c1 * s2 * c3 + s1 * c2 * s3
    s[9] = c1 * c2 * s3 - s1 * s2 * c3
    sp, cp, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    s[10] = x[7] - x[11] * st
    s[11] = x[9] * cp + x[11] * sp * ct
    s[12] = x[11] * cp * ct - x[9] * sp
    for i in range(4):
        s[13 + i] = x[12 + i]


@njit(cache=True)
def rk4(s, kwu, P, hc, h, ks, tmp):
    """One classical RK4 step of ``h`` of :func:`rb_derivative`, in place; the quaternion
    renormalised after it. ``ks`` (4 x 17) and ``tmp`` (17) are scratch."""
    weights = (0.0, 0.5, 0.5, 1.0)
    for stage in range(4):
        a = weights[stage] * h
        for i in range(NRB):
            tmp[i] = s[i] if stage == 0 else s[i] + a * ks[stage - 1, i]
        rb_derivative(tmp, kwu, P, hc, ks[stage])
    for i in range(NRB):
        s[i] += h / 6.0 * (ks[0, i] + 2.0 * ks[1, i] + 2.0 * ks[2, i] + ks[3, i])
    n = math.sqrt(s[6] * s[6] + s[7] * s[7] + s[8] * s[8] + s[9] * s[9])
    for i in range(6, 10):
        s[i] /= n


@njit(cache=True)
def level_on_ground(s, x):
    """Ground contact (the nonlinear plant's rule, kernels.control_period): on the ground,
    horizontal velocity and any sinking stop, the vehicle stands level at its heading, and
    it does not rotate. Also writes the x_a ``x``."""
    psi = x[10]
    s[2] = 0.0
    s[5] = max(s[5], 0.0)
    s[3] = s[4] = 0.0
    s[6], s[7], s[8], s[9] = math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)
    s[10] = s[11] = s[12] = 0.0
    to_x_a(s, x)
    x[10] = psi


@njit(cache=True)
def rb_control_period(s, x, u, gamma, umax, u_applied, P, hc, h, n, crashed):
    """Advance the rigid-body state ``s`` (17, in place) by ``n`` RK4 steps of ``h`` with the PWM
    inputs ``u`` held and write its x_a into ``x`` (16). Inputs, eq. 8, the thrust clamp, ground
    contact and crashes as kernels.control_period: NaN -> 0, clamped to [0, umax], all 0 when
    ``crashed``. Returns (event, value, on_ground): event 0 none, 1 tilt crash (value = tilt),
    2 touch-down crash (value = speed)."""
    kwu = np.empty(4)
    for i in range(4):
        v = 0.0 if crashed or u[i] != u[i] else min(max(u[i], 0.0), umax)
        u_applied[i] = v
        kwu[i] = P[RPL.kw] * ((1.0 - gamma[i]) * v) * P[RPL.s1 + i]
    ks = np.empty((4, NRB))
    tmp = np.empty(NRB)
    event, value = 0, 0.0
    on_ground = s[2] <= 0.0
    for _ in range(n):
        rk4(s, kwu, P, hc, h, ks, tmp)
        for i in range(4):
            s[13 + i] = min(max(s[13 + i], 0.0), P[RPL.fmax] * P[RPL.s1 + i])
        to_x_a(s, x)
        tilt = max(abs(x[6]), abs(x[8]))
        if tilt > P[RPL.crash_tilt] and not crashed:
            crashed, event, value = True, 1, tilt
        on_ground = s[2] <= 0.0
        if s[2] < 0.0:
            if -s[5] > P[RPL.crash_v] and not crashed:
                crashed, event, value = True, 2, -s[5]
            level_on_ground(s, x)
            on_ground = True
        if crashed:
            s[13:17] = 0.0
            x[12:16] = 0.0
    return event, value, on_ground


class RigidBody:
    """The rigid-body plant's own state and its compiled period (vehicle/plant.py flies it)."""

    def __init__(self, x_a: np.ndarray):
        self.s = np.empty(NRB)
        from_x_a(np.asarray(x_a, dtype=float), self.s)

    def period(self, x, u, gamma, umax, u_applied, P, hc, h, n, crashed):
        """:func:`rb_control_period` on this state; ``x`` is the plant's x_a, written."""
        return rb_control_period(self.s, x, u, gamma, umax, u_applied, P, hc, h, n, crashed)

    @property
    def quaternion(self) -> np.ndarray:
        return self.s[6:10].copy()

    @property
    def body_rates(self) -> np.ndarray:
        return self.s[10:13].copy()


def rigid_derivative(s, u_eff, p: VehicleParams, rotor: RotorParams,
                     horizontal_coupling: float = 1.0) -> np.ndarray:
    """The 17-state derivative (RB order) for the PWM inputs ``u_eff`` after eq. 8: the compiled
    :func:`rb_derivative` called from Python (a pure function, for the closed-form tests)."""
    P = pack_rigid(p, rotor)
    kwu = P[RPL.kw] * np.asarray(u_eff, dtype=float) * np.asarray(p.motor_thrust_scale)
    out = np.empty(NRB)
    rb_derivative(np.asarray(s, dtype=float), kwu, P, float(horizontal_coupling), out)
    return out


__all__ = ["RB", "NRB", "RPL", "SPIN", "RigidBody", "pack_rigid", "rigid_derivative",
           "rb_control_period", "to_x_a", "from_x_a"]
