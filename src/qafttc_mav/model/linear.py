"""Linear models: eq. 3-4 (hover), eq. 7 (with motors), eq. 9-11 (with LOE faults), eq. 12 (ZOH),
eq. 30-31 (with integral action).

All models are about the hover trim (Assumption 1, Remark 1): positions are absolute, motor thrusts
and PWM inputs are deviations from F0 = m g / 4 and u0 = m g / (4 K).

Note on eq. 7: the paper prints A_a0 = diag(A_p0, -omega I) and B_a = [K-bar B_p; K omega]. With
the thrusts F as states the consistent form is A_a0 = [[A_p0, B_p], [0, -omega I]] and
B_a = [0; K omega I]: the thrusts drive the rigid body through B_p and the PWM input drives the
thrusts. That is what is built here; its transfer function from u to x_p is the paper's
K omega/(s + omega) B_p.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from ..params import VehicleParams
from ..statevec import (IF, IPHI, IPHID, IPSI, IPSID, ITH, ITHD, IX, IXD, IY, IYD, IZ, IZD, NA,
                        NP, NU, NX, NY, OUTPUT_INDEX)


@dataclass(frozen=True)
class LinearModel:
    """x' = A x + B u (+ E-terms). Arrays are not hashable; treat as read-only."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray


def hover_model(p: VehicleParams) -> LinearModel:
    """Eq. 3-4: A_p0 (12x12), B_p (12x4, input = thrusts F), C_p (4x12, outputs x, y, z, psi)."""
    A = np.zeros((NP, NP))
    for pos, vel in ((IX, IXD), (IY, IYD), (IZ, IZD), (IPHI, IPHID), (ITH, ITHD), (IPSI, IPSID)):
        A[pos, vel] = 1.0
    A[IXD, ITH] = p.gravity_mps2
    A[IYD, IPHI] = -p.gravity_mps2
    B = np.zeros((NP, NU))
    B[IZD, :] = 1.0 / p.mass_kg
    B[IPHID, :] = np.array([0, 0, 1, -1]) * p.arm_length_m / p.ixx_kgm2
    B[ITHD, :] = np.array([1, -1, 0, 0]) * p.arm_length_m / p.iyy_kgm2
    B[IPSID, :] = np.array([1, 1, -1, -1]) * p.yaw_moment_coeff_m / p.izz_kgm2
    C = np.zeros((NY, NP))
    for row, idx in enumerate(OUTPUT_INDEX):
        C[row, idx] = 1.0
    return LinearModel(A, B, C)


def actuator_model(p: VehicleParams) -> LinearModel:
    """Eq. 7: x_a = [x_p; F], u = PWM inputs (deviation from hover)."""
    hp = hover_model(p)
    w, K = p.motor_bandwidth_radps, p.thrust_gain_n
    A = np.zeros((NA, NA))
    A[:NP, :NP] = hp.A
    A[:NP, IF] = hp.B
    A[IF, IF] = -w * np.eye(NU)
    B = np.zeros((NA, NU))
    B[IF, :] = K * w * np.eye(NU)
    C = np.zeros((NY, NA))
    C[:, :NP] = hp.C
    return LinearModel(A, B, C)


def fault_input_matrix(B: np.ndarray, u_total: np.ndarray) -> np.ndarray:
    """Eq. 10: E = -B U with U = diag(u), u the *total* PWM input (trim included), so that
    B (I - Gamma) u = B u + E gamma."""
    return -B * np.asarray(u_total)[None, :]


def uncertain(model: LinearModel, delta_a: float) -> LinearModel:
    """Model uncertainty delta A = delta_a * A (the paper's 'delta A = -40 % A' is delta_a=-0.4)."""
    return LinearModel(model.A * (1.0 + delta_a), model.B, model.C)


@dataclass(frozen=True)
class TrackingModel:
    """Eq. 30: x = [x_a; e1], e1' = r - y. A0 (20x20), B (20x4), B_r (20x4), C (4x20)."""

    A0: np.ndarray
    B: np.ndarray
    Br: np.ndarray
    C: np.ndarray


def tracking_model(act: LinearModel) -> TrackingModel:
    """Eq. 30-31: augment the integral of the tracking error as a state."""
    A0 = np.zeros((NX, NX))
    A0[:NA, :NA] = act.A
    A0[NA:, :NA] = -act.C
    B = np.zeros((NX, NU))
    B[:NA] = act.B
    Br = np.zeros((NX, NY))
    Br[NA:] = np.eye(NY)
    C = np.zeros((NY, NX))
    C[:, :NA] = act.C
    return TrackingModel(A0, B, Br, C)


def discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 12: zero-order-hold discretisation. The computation of
    ``scipy.signal.cont2discrete(..., method="zoh")`` (the exponential of [[A, B], [0, 0]] dt,
    scipy.linalg.expm), bit for bit (tested), without importing scipy.signal: that import
    pulls in scipy.stats and takes 1.3 s of every process start."""
    n, m = A.shape[0], B.shape[1]
    em = np.vstack((np.hstack((A, B)), np.zeros((m, n + m))))
    ms = expm(dt * em)[:n, :]
    return ms[:, :n], ms[:, n:]
