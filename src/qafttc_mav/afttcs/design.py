"""What is computed once from the nominal model: the LQR reference model (eq. 32-33), K_2, the
Lyapunov P (eq. 44) and the discretisations (eq. 12's ZOH, eq. 32's), per controller kind.

``afttcs`` (the paper's proposed system) has the three additions to conventional MRAC the
paper's conclusion names; ``mrac`` (the paper's "normal controller") has none of them, and keeps
the same proportional feedback, adaptive law, state estimator, shaping and limits, so the
comparison isolates the three additions. The single-removal ablations remove one each.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.linear import actuator_model, discretize, tracking_model
from ..params import VehicleParams
from ..statevec import NA, NP, NY, OUTPUT_INDEX
from .config import ControllerConfig
from .mrac import lqr_gain, lyapunov_P, reference_model


@dataclass(frozen=True)
class Features:
    """The paper's three additions to conventional MRAC."""

    integral: bool        # eq. 30: the integral of the tracking error as a state
    rbfnn: bool           # eq. 37-40: the RBFNN's model error (in the ATSKF; eq. 37 if configured)
    compensation: bool    # eq. 50-51: u / (1 - gamma-hat)


CONTROLLER_FEATURES = {
    "afttcs": Features(True, True, True),
    "mrac": Features(False, False, False),
    "afttcs-no-integral": Features(False, True, True),
    "afttcs-no-rbfnn": Features(True, False, True),
    "afttcs-no-compensation": Features(True, True, False),
}
CONTROLLER_KINDS = tuple(CONTROLLER_FEATURES)


@dataclass(frozen=True)
class Design:
    """Everything computed once from the nominal model (shared by a controller's instances)."""

    kind: str
    features: Features
    A0: np.ndarray
    B: np.ndarray
    Br: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    Am: np.ndarray
    Bm: np.ndarray
    P: np.ndarray
    Amd: np.ndarray     # ZOH of the reference model (eq. 32) on the proportional loop
    Bmd_mod: np.ndarray  # ZOH input matrix of the RBFNN term (eq. 37)
    Ad: np.ndarray      # ZOH of eq. 7 for the ATSKF (eq. 12), at psi = 0
    Bd: np.ndarray
    Cy: np.ndarray      # measurement matrix of the ATSKF (x_p measured)


def design(p: VehicleParams, cfg: ControllerConfig, kind: str) -> Design:
    """LQR reference model (eq. 32-33), K_2, Lyapunov P (eq. 44), discretisations.

    The proportional gain comes from one LQR on the tracking model with integral action
    (eq. 30); a controller without integral action keeps its x_a columns, so every controller
    has the same proportional feedback."""
    if kind not in CONTROLLER_FEATURES:
        raise ValueError(f"controller must be one of {CONTROLLER_KINDS}, got {kind!r}")
    feats = CONTROLLER_FEATURES[kind]
    act = actuator_model(p)
    tm = tracking_model(act)
    R = cfg.lqr.r_input * np.eye(4)
    K1_full = -lqr_gain(tm.A0, tm.B, np.diag(cfg.lqr.q_state + cfg.lqr.q_integral), R)
    if feats.integral:
        A0, B, Br, K1 = tm.A0, tm.B, tm.Br, K1_full
    else:
        A0, B, Br, K1 = act.A, act.B, np.zeros((NA, NY)), K1_full[:, :NA]
    K2 = -K1[:, list(OUTPUT_INDEX)]
    Am, Bm = reference_model(A0, B, Br, K1, K2)
    if np.max(np.linalg.eigvals(Am).real) >= 0:
        raise ValueError(f"{kind}: the reference model A_m is not Hurwitz")
    n = Am.shape[0]
    # eq. 44 on the proportional loop A_a + B K_1[:, x_a], the same P for every controller; with
    # integral action P is that block padded with zeros, so the adaptive laws (eq. 41, 43) see
    # the x_a part of the model error only and the integral gains stay as designed. Solving eq.
    # 44 on the 20-state A_m instead made adaptation raise afttcs's overshoot in scenario 1
    # (x: 0.11 m without adaptation, 0.15 m with it, against mrac's 0.11 -> 0.07 m).
    Am_p = act.A + act.B @ K1[:, :NA]
    P = np.zeros((n, n))
    P[:NA, :NA] = lyapunov_P(Am_p, cfg.adaptation.lyapunov_q * np.eye(NA))
    # the reference model flies the proportional loop: its integral states stay 0 (eq. 30's
    # integral acts on what the model does not explain, kernels.integrate), so with integral
    # action the model is eq. 32 on A_a + B K_1[:, x_a], the same model as mrac's
    Amd, Bmd_mod = np.zeros((n, n)), np.zeros((n, n))
    Amd[:NA, :NA], Bmd_mod[:NA, :NA] = discretize(Am_p, np.eye(NA), p.dt_s)
    Ad, Bd = discretize(act.A, act.B, p.dt_s)
    Cy = np.zeros((NP, NA))
    Cy[:, :NP] = np.eye(NP)
    c = np.ascontiguousarray       # the compiled kernels want C-ordered arrays
    return Design(kind, feats, c(A0), c(B), c(Br), c(K1), c(K2), c(Am), c(Bm), c(P), c(Amd),
                  c(Bmd_mod), c(Ad), c(Bd), c(Cy))
