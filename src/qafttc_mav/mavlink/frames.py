"""Frame conversions between the paper's model frame and MAVLink's (the one place that does it).

The paper's model (eq. 1) is z-up: world frame x north, y west, z up (NWU) with a FLU body, Euler
angles ZYX (R = Rz(psi) Ry(theta) Rx(phi)); positive theta accelerates towards +x. MAVLink uses a
NED world frame and an FRD body. The two differ by T = diag(1, -1, -1) on both sides, so

    x_ned = x,  y_ned = -y,  z_ned = -z,   phi_ned = phi,  theta_ned = -theta,  psi_ned = -psi

and body rates p, q, r (FRD) = T (p, q, r) (FLU). The state keeps Euler *rates*; ODOMETRY and
ATTITUDE carry body rates, converted with the Euler kinematics in the NED convention.
"""

from __future__ import annotations

import math
import re

import numpy as np
from pymavlink.dialects.v20 import common as _M

from ..events import CrashEvent, FaultEvent, FddEvent
from ..model.kinematics import body_to_euler_rates, euler_rates_to_body
from ..statevec import NP
from .ids import PREDICTED_BLOCKS

# HIL_ACTUATOR_CONTROLS from the companion (docs/mavlink.md): controls[0:4] are the inputs for
# the period after the state of time_usec. Bits 1-2 of flags (beside MAVLink's LOCKSTEP, value 1)
# give n, 0..PREDICTED_BLOCKS: then controls[4 j:4 j + 4], j = 1..n, are the inputs the companion
# predicts for the j-th period after that one, for a real-time vehicle to apply while answers are
# late or lost (packetized predictive control) instead of holding the last input. In real time
# the answer to state k reaches the vehicle during period k, so entry 0 is never flown there: the
# vehicle flies entry 1 in period k+1, and so on; lockstep flies entry 0 only.
PREDICTED_SHIFT = 1

# SET_POSITION_TARGET_* type_mask bits: position ignored, yaw ignored; and the set-point of a
# position and a yaw only (everything else ignored), which is what the companion tracks
POS_IGNORE = (_M.POSITION_TARGET_TYPEMASK_X_IGNORE | _M.POSITION_TARGET_TYPEMASK_Y_IGNORE |
              _M.POSITION_TARGET_TYPEMASK_Z_IGNORE)
YAW_IGNORE = _M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
POSITION_YAW_MASK = (
    _M.POSITION_TARGET_TYPEMASK_VX_IGNORE | _M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
    _M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | _M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
    _M.POSITION_TARGET_TYPEMASK_AY_IGNORE | _M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
    _M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


def encode_plan(blocks, umax: float) -> tuple[list[float], int]:
    """A command and its predicted inputs (PWM, 1 + n arrays of 4) as HIL_ACTUATOR_CONTROLS'
    16 controls (0..1 scale, unused ones 0) and the flags' prediction bits."""
    n = len(blocks) - 1
    if not 0 <= n <= PREDICTED_BLOCKS:
        raise ValueError(f"a plan has 1..{PREDICTED_BLOCKS + 1} inputs, got {len(blocks)}")
    controls = [float(v) / umax for u in blocks for v in u]
    return controls + [0.0] * (16 - len(controls)), n << PREDICTED_SHIFT


def predicted_count(flags: int) -> int:
    """How many predicted inputs follow the command (see encode_plan)."""
    return (int(flags) >> PREDICTED_SHIFT) & 3


def euler_to_quaternion(phi, theta, psi):
    """ZYX Euler -> quaternion (w, x, y, z)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def quaternion_to_euler(q):
    """Quaternion (w, x, y, z) -> ZYX Euler (phi, theta, psi)."""
    w, x, y, z = q
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return phi, theta, psi


class NedState:
    """A vehicle state in MAVLink terms: NED position and velocity, NED Euler angles, quaternion,
    FRD body rates and body-frame (FRD) velocity."""

    __slots__ = ("pos", "vel", "euler", "q", "rates", "vel_body")

    def __init__(self, pos, vel, euler, rates):
        self.pos = pos
        self.vel = vel
        self.euler = euler
        self.q = euler_to_quaternion(*euler)
        self.rates = rates
        self.vel_body = _rotate(euler, vel, transpose=True)


def _rotate(euler, v, transpose=False):
    """R v (or R^T v) on floats, R the ZYX rotation with v_ned = R v_frd (NED Euler angles)."""
    phi, theta, psi = euler
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    r00, r01, r02 = cth * cpsi, sphi * sth * cpsi - cphi * spsi, cphi * sth * cpsi + sphi * spsi
    r10, r11, r12 = cth * spsi, sphi * sth * spsi + cphi * cpsi, cphi * sth * spsi - sphi * cpsi
    r20, r21, r22 = -sth, sphi * cth, cphi * cth
    a, b, c = v
    if transpose:
        return (r00 * a + r10 * b + r20 * c, r01 * a + r11 * b + r21 * c, r02 * a + r12 * b + r22 * c)
    return (r00 * a + r01 * b + r02 * c, r10 * a + r11 * b + r12 * c, r20 * a + r21 * b + r22 * c)


def model_to_ned(xp) -> NedState:
    """12-state x_p (z-up, eq. 4 ordering) -> NED state."""
    x, xd, y, yd, z, zd, phi, phid, th, thd, psi, psid = xp[:NP].tolist() if hasattr(xp, "tolist") else xp[:NP]
    euler = (phi, -th, -psi)
    rates = euler_rates_to_body(phi, -th, phid, -thd, -psid)
    return NedState((x, -y, -z), (xd, -yd, -zd), euler, rates)


def ned_to_model(pos, vel_body, q, rates) -> np.ndarray:
    """ODOMETRY-style NED position, FRD body velocity, quaternion and FRD body rates -> x_p."""
    phi_n, th_n, psi_n = quaternion_to_euler(q)
    vel = _rotate((phi_n, th_n, psi_n), vel_body)
    phid_n, thd_n, psid_n = body_to_euler_rates(phi_n, th_n, *rates)
    return np.array([pos[0], vel[0], -pos[1], -vel[1], -pos[2], -vel[2],
                     phi_n, phid_n, -th_n, -thd_n, -psi_n, -psid_n])


def attitude_to_model(roll, pitch, yaw, p, q, r):
    """ATTITUDE (NED Euler, FRD rates) -> (phi, phid, theta, thetad, psi, psid) in the model frame."""
    phid, thd, psid = body_to_euler_rates(roll, pitch, p, q, r)
    return roll, phid, -pitch, -thd, -yaw, -psid


def reference_to_ned(r):
    """Reference [x, y, z, psi] (model frame) -> (x, y, z, yaw) NED."""
    return float(r[0]), -float(r[1]), -float(r[2]), -float(r[3])


def reference_from_ned(x, y, z, yaw):
    return np.array([x, -y, -z, -yaw], dtype=float)



# ---------------------------------------------------------------------------------------------
# The fault monitor's events: the only place they become text (for people and logs) and frames
# (the data), and are read back.
THRUST_MARGIN_NAME = "THR_MARGIN"   # NAMED_VALUE_FLOAT: hover thrust over the maximum (FDD)
# NAMED_VALUE_INT FDD, the companion's diagnosis: bit i-1 motor i faulty, FDD_MASK_YAW_FREE yaw
# given up (the relaxed hover flies); FDD_MASK_BITS every bit that means something
FDD_MASK_YAW_FREE = 1 << 4
FDD_MASK_BITS = 0xF | FDD_MASK_YAW_FREE


def fdd_text(ev, t_s: float | None = None) -> str:
    """"FDD: motor 4 LOE 0.40" (a detection) / "FDD: motor 4 fault cleared" / "FDD: thrust
    low, hover at 62% of max" (a deficit common to every motor, not a fault) / "FDD: motor 1
    LOE 0.70, yaw given up" (the hand-over to the relaxed hover) / "FDD: motor 1 LOE 0.10, yaw
    held" (the hand-back), with " t=T" (the control period's time, s) when ``t_s`` is given;
    ``ev`` an events.Detection or FddEvent. At most 50 characters with the time (one
    STATUSTEXT)."""
    if ev.kind == "yaw_free":
        text = f"FDD: motor {ev.motor} LOE {ev.gamma_hat:.2f}, yaw given up"
    elif ev.kind == "yaw_held":
        text = f"FDD: motor {ev.motor} LOE {ev.gamma_hat:.2f}, yaw held"
    elif ev.kind == "thrust":
        text = f"FDD: thrust low, hover at {min(ev.gamma_hat, 9.99) * 100:.0f}% of max"
    elif ev.kind == "clear":
        text = f"FDD: motor {ev.motor} fault cleared"
    else:
        text = f"FDD: motor {ev.motor} LOE {ev.gamma_hat:.2f}"
    return text if t_s is None else f"{text} t={t_s:.3f}"


# Every event of the fault monitor goes to the wire as data (the texts are for people:
# announcer.py): NAMED_VALUE_FLOAT FDD_M1..FDD_M4 (a detection: its loss; a clearing: -1),
# FDD_THR (the common thrust deficit: the margin) and FDD_YAW1..FDD_YAW4 (the hand-over to the
# relaxed hover for that motor: its loss; the hand-back: -1 - its loss), time_boot_ms the
# control period's time.
FDD_EVENT_NAMES = ("FDD_THR", "FDD_M1", "FDD_M2", "FDD_M3", "FDD_M4")
FDD_YAW_NAMES = ("FDD_YAW1", "FDD_YAW2", "FDD_YAW3", "FDD_YAW4")
FDD_CLEAR_VALUE = -1.0


def fdd_event_value(ev) -> tuple[str, float]:
    """The NAMED_VALUE_FLOAT (name, value) of a monitor event (events.Detection or FddEvent)."""
    if ev.kind == "thrust":
        return FDD_EVENT_NAMES[0], float(ev.gamma_hat)
    if ev.kind in ("yaw_free", "yaw_held"):
        loss = float(ev.gamma_hat)
        return FDD_YAW_NAMES[ev.motor - 1], loss if ev.kind == "yaw_free" else -1.0 - loss
    return FDD_EVENT_NAMES[ev.motor], FDD_CLEAR_VALUE if ev.kind == "clear" else float(ev.gamma_hat)


def parse_fdd_value(name: str, value: float, time_boot_ms: int):
    """The events.FddEvent of an FDD_* NAMED_VALUE_FLOAT (:func:`fdd_event_value`), else None."""
    if not math.isfinite(value):
        return None
    t = time_boot_ms * 1e-3
    if name in FDD_YAW_NAMES:
        motor = FDD_YAW_NAMES.index(name) + 1
        if 0.0 <= value <= 1.0:
            return FddEvent(t, motor, "yaw_free", float(value))
        return FddEvent(t, motor, "yaw_held", -1.0 - float(value)) if -2.0 <= value <= -1.0 else None
    if name not in FDD_EVENT_NAMES:
        return None
    if name == FDD_EVENT_NAMES[0]:
        return FddEvent(t, 0, "thrust", float(value))
    motor = FDD_EVENT_NAMES.index(name)
    if value == FDD_CLEAR_VALUE:
        return FddEvent(t, motor, "clear")
    return FddEvent(t, motor, "detect", float(value)) if 0.0 <= value <= 1.0 else None


VEHICLE_EVENT_RE = re.compile(r"(?:FAULT m(\d) LOE ([0-9.]+)|CRASH (.*)) t=([0-9.]+)$")


def vehicle_event_text(ev) -> str:
    """"FAULT m2 LOE 0.400 t=50.000" / "CRASH <reason> t=12.340": the vehicle's STATUSTEXT of
    an events.FaultEvent or CrashEvent (<= 50 characters for our reasons)."""
    if isinstance(ev, FaultEvent):
        return f"FAULT m{ev.motor} LOE {ev.loe:.3f} t={ev.t_s:.3f}"
    return f"CRASH {ev.reason} t={ev.t_s:.3f}"


def parse_vehicle_event(text: str):
    """The events.FaultEvent or CrashEvent of a :func:`vehicle_event_text`, else None."""
    m = VEHICLE_EVENT_RE.match(text)
    if m is None:
        return None
    if m.group(1) is not None:
        return FaultEvent(float(m.group(4)), int(m.group(1)), float(m.group(2)))
    return CrashEvent(float(m.group(4)), m.group(3))


def mav_string(raw) -> str:
    """A MAVLink char[] field (a param_id, a STATUSTEXT's text, a NAMED_VALUE's name) as text:
    up to its first NUL (pymavlink gives str, or bytes for undecodable ones)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]
