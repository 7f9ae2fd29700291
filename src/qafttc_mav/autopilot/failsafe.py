"""The vehicle's own failsafe when the companion's commands stop (real time): it holds the
position (HOLD) for COM_FAIL_ACT_T seconds, as PX4 delays its failsafe action, then lands there
(LAND: 0.5 m/s descent, motors off on touch-down), flown by :func:`land_controller`; commands
arriving again resume control by the companion, in the mode it had. Logic on the vehicle's
estimate and simulated time: no MAVLink, no truth model (it is given the measured state)."""

from __future__ import annotations

import logging
import math

import numpy as np

from ..statevec import IPHI, IPHID, IPSI, IPSID, ITH, ITHD, IX, IXD, IY, IYD, IZ, IZD
from .common import Landed
from .modes import Mode
from .navigator import Navigator

log = logging.getLogger(__name__)

# the failsafe's hold before it lands (PX4's COM_FAIL_ACT_T, whose default is 5 s): long enough
# for a restarted companion (1.3 s to start) to take over where the vehicle was; shorter than
# PX4's because the vehicle's own controller has no integral action and does not know a fault
FAILSAFE_HOLD_S = 3.0


class Failsafe:
    """Whether the failsafe flies the vehicle, and where it holds; the texts it has to say go
    to ``texts`` (the caller sends them)."""

    def __init__(self):
        self.active = False
        self._before = None              # (mode, target, landed) the failsafe interrupted
        self._xy = None                  # where it holds
        self._z = None                   # the altitude it holds before landing
        self._t0 = 0.0                   # simulated time it began
        self.texts: list[str] = []

    def input(self, why: str, nav: Navigator, y: np.ndarray, p, on_ground: bool, t: float,
              hold_s: float) -> np.ndarray:
        """The failsafe's input this period (``y`` the measured state, ``p`` the vehicle's
        parameters)."""
        if not self.active:
            self.active = True
            then = f"hold {hold_s:g} s, land" if hold_s > 0 else "landing"
            self.texts.append(f"Failsafe: {why}; {then}")     # <= 50 chars
            log.warning("failsafe: %s, %s", why, then)
            self._before = (nav.mode, nav.target, nav.landed)
            self._take_over(nav, Mode.HOLD if hold_s > 0 else Mode.LAND)
            self._xy = (float(y[IX]), float(y[IY]))
            self._z = float(y[IZ]) if hold_s > 0 else None
            self._t0 = t
        elif self._z is not None and t - self._t0 >= hold_s:
            self._z = None                   # the hold is over: land where it is
            self.texts.append("Failsafe: landing")
            self._take_over(nav, Mode.LAND)
        return land_controller(y, p, on_ground, self._xy, hold_z=self._z)

    def clear(self, nav: Navigator) -> None:
        """The companion is back: the navigator resumes what the failsafe interrupted."""
        self.active = False
        resumed = self._resume(nav)
        self.texts.append("Failsafe cleared: " + (f"back to {resumed.value}" if resumed else
                                                  "stays landed until commanded"))

    @staticmethod
    def _take_over(nav: Navigator, mode: Mode) -> None:
        """HOLD (the delay before the failsafe action, PX4's COM_FAIL_ACT_T) or LAND."""
        if nav.flying and nav.mode != mode:
            nav.enter(mode)

    def _resume(self, nav: Navigator) -> Mode | None:
        """Still in the air: back to the interrupted mode and target (returned). Landed
        meanwhile: it stays landed (and disarms) until commanded (None)."""
        if self._before is None or not nav.flying:
            return None
        mode, target, landed = self._before
        nav.mode, nav.target = mode, target
        nav.landed = Landed.IN_AIR if landed == Landed.LANDING and mode != Mode.LAND else (
            landed if landed != Landed.ON_GROUND else Landed.IN_AIR)
        nav.say(f"Mode {mode.value} (resumed)")
        return mode


def land_controller(y: np.ndarray, p, on_ground: bool,
                    hold_xy: tuple[float, float] | None = None,
                    hold_z: float | None = None) -> np.ndarray:
    """The SITL's own failsafe controller: 0.5 m/s descent (or, with ``hold_z``, that altitude
    held), yaw rate damping, motors off on the ground, and the horizontal position where it
    began held by tilting (a PD on position gives
    the tilt, limited to 0.25 rad; without ``hold_xy``, level attitude). A plain PD on the
    measured state with the allocation of eq. 2 inverted.

    It takes over from the dead companion's last command, flown open loop for SIM_FS_TMO: at
    hover that leaves up to 0.14 rad of tilt, 0.6 rad/s of roll rate and 0.2 m/s. The gains
    are chosen to catch that: attitude omega_n 10 rad/s, damping 0.7 (the motors' 15 rad/s
    lag sets the ceiling: 14 rad/s diverges with the sensor noise), position omega_n 2.5 rad/s,
    damping 1. Measured with tests/test_failsafe_controller.py's take-overs: over 12 seeds the
    worst horizontal excursion fell from 0.33 m (the former omega_n 6 / 1.5) to 0.14 m, and
    with a motor at LOE 0.3 from 0.15 m instead of 1.43 m."""
    if on_ground:
        return np.zeros(4)
    # climb rate wanted: -0.5 m/s (landing), or back to ``hold_z`` (holding) at most 0.5 m/s
    vz = -0.5 if hold_z is None else max(-0.5, min(0.5, 1.5 * (hold_z - y[IZ])))
    u1 = p.mass_kg * (p.gravity_mps2 + 2.0 * (vz - y[IZD])) / max(math.cos(y[IPHI]) * math.cos(y[ITH]), 0.5)
    phi_d = theta_d = 0.0
    if hold_xy is not None:
        # model frame (z up): +theta accelerates +x, +phi accelerates -y (heading psi)
        # (omega_n 2.5 rad/s, damping 1: well inside the 10 rad/s attitude loop)
        ax = -6.25 * (y[IX] - hold_xy[0]) - 5.0 * y[IXD]
        ay = -6.25 * (y[IY] - hold_xy[1]) - 5.0 * y[IYD]
        c, s = math.cos(y[IPSI]), math.sin(y[IPSI])
        theta_d = max(-0.25, min(0.25, (c * ax + s * ay) / p.gravity_mps2))
        phi_d = max(-0.25, min(0.25, -(-s * ax + c * ay) / p.gravity_mps2))
    m_roll = p.ixx_kgm2 * (-100.0 * (y[IPHI] - phi_d) - 14.0 * y[IPHID])
    m_pitch = p.iyy_kgm2 * (-100.0 * (y[ITH] - theta_d) - 14.0 * y[ITHD])
    m_yaw = p.izz_kgm2 * (-2.0 * y[IPSID])
    L, ky = p.arm_length_m, max(p.yaw_moment_coeff_m, 1e-6)
    # U1 = sum F, U2 = L (F3 - F4), U3 = L (F1 - F2), U4 = Ky (F1 + F2 - F3 - F4)
    a = u1 / 4 + m_yaw / (4 * ky)
    b = u1 / 4 - m_yaw / (4 * ky)
    f = np.array([a + m_pitch / (2 * L), a - m_pitch / (2 * L), b + m_roll / (2 * L),
                  b - m_roll / (2 * L)])
    return np.clip(f / p.thrust_gain_n, 0.0, p.pwm_input_max)
