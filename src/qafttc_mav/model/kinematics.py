"""The ZYX Euler angles of eq. 1 (R = Rz(psi) Ry(theta) Rx(phi), body to world) and their rates
against the body rates: the one implementation, for the MAVLink adapter (mavlink/frames.py)
and the relaxed hover (afttcs/relaxed_hover.py)."""

from __future__ import annotations

import math

import numpy as np


def euler_rates_to_body(phi, theta, phid, thetad, psid):
    """ZYX Euler rates -> body rates (p, q, r) in the same convention."""
    sphi, cphi = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    p = phid - psid * sth
    q = thetad * cphi + psid * sphi * cth
    r = -thetad * sphi + psid * cphi * cth
    return p, q, r


def body_to_euler_rates(phi, theta, p, q, r):
    """Body rates -> ZYX Euler rates (singular at theta = +/-90 deg, far outside the envelope)."""
    sphi, cphi = math.sin(phi), math.cos(phi)
    cth, tth = math.cos(theta), math.tan(theta)
    phid = p + (q * sphi + r * cphi) * tth
    thetad = q * cphi - r * sphi
    psid = (q * sphi + r * cphi) / cth
    return phid, thetad, psid


def rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi), body to world (eq. 1's thrust direction is R e3)."""
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([[cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
                     [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
                     [-st, ct * sf, ct * cf]])
