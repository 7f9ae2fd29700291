"""Model reference adaptive control with integral action: eq. 30-34 (model, reference model,
matching conditions, control law), eq. 41-42 (adaptive laws), eq. 44 (Lyapunov equation).

Sign convention. With the model tracking error e = x_m - x and Delta K = K-hat - K, the error
obeys e' = A_m e - B Delta K_1 x - B Delta K_2 r (+ terms of eq. 45), and V = e^T P e +
tr(Delta K_1^T R_1^-1 Delta K_1) + ... decreases (V' = -e^T Q e) for

    K-hat_1' = + R_1 B^T P e x^T,   K-hat_2' = + R_2 B^T P e r^T.

The paper prints a minus sign because its K-tilde = K - K-hat; the law here is the same law in
the error sign used here (and a test checks that adaptation reduces a model mismatch).

Implementation choices (the paper is thin here):
- The ideal gains K_1, K_2 are designed on the nominal model: K_1 = -K_lqr from the continuous
  LQR (scipy's Riccati solver), so A_m = A_0 + B K_1 (eq. 33) is Hurwitz by construction, and
  K_2 = -K_1[:, outputs] (see :func:`equilibrium_feedforward`).
- The laws are integrated at the 50 Hz control rate (Euler), with a dead zone on |e|_P (noise
  must not make the gains drift) and a projection that keeps every gain entry within
  K_nominal +/- (rel |K_nominal| + abs) -- the "projection or bound so gains stay finite".
- K-hat_2 is tied to K-hat_1: K-hat_2 = -K-hat_1 S, so u = u0 + K-hat_1 x + K-hat_2 r =
  u0 + K-hat_1 (x - S r) (eq. 34) and hovering at the reference stays the equilibrium whatever
  the adaptation does (docs/design-choices.md, "Eq. 34 and 42").

The law itself, each period, is compiled: afttcs/kernels.mrac_step; its numpy form is
tests/reference/controller.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov

from ..statevec import OUTPUT_INDEX


@dataclass(frozen=True)
class AdaptationConfig:
    """Rate and bounds of eq. 41 (eq. 42's K-hat_2 is tied to K-hat_1, see AdaptiveGains)."""

    rate_k1: float                  # R_1 = rate_k1 * I
    dead_zone: float                # no adaptation while sqrt(e^T P e) < dead_zone
    bound_rel: float                # projection: |K-hat - K| <= bound_rel |K| + bound_abs
    bound_abs: float
    lyapunov_q: float               # Q = lyapunov_q * I in eq. 44

    def validate(self) -> None:
        for n in ("rate_k1", "dead_zone", "bound_rel", "bound_abs"):
            if getattr(self, n) < 0:
                raise ValueError(n, "must be >= 0")
        if self.lyapunov_q <= 0:
            raise ValueError("lyapunov_q", "must be > 0")


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Continuous LQR: K such that u = -K x minimises the integral of x^T Q x + u^T R u."""
    X = solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ X)


def reference_model(A0, B, Br, K1, K2):
    """Eq. 33: A_m = A_0 + B K_1, B_m = B K_2 + B_r (eq. 32's matrices)."""
    return A0 + B @ K1, B @ K2 + Br


def lyapunov_P(AM: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Eq. 44: the symmetric positive definite P with A_M^T P + P A_M = -Q."""
    P = solve_continuous_lyapunov(AM.T, -Q)
    return 0.5 * (P + P.T)


def equilibrium_feedforward(K1: np.ndarray) -> np.ndarray:
    """K_2 = -K_1[:, outputs]: with it, hovering at the reference (x = r, zero velocities, angles
    and thrust deviations, e1 = 0) is the equilibrium of the ideal loop (u = u0), so the integral
    state only has to work against what the model does not know. For a model without integral
    action this is the same K_2 as :func:`feedforward_gain` (unit DC gain from r to y)."""
    return -K1[:, list(OUTPUT_INDEX)]


def feedforward_gain(Am: np.ndarray, B: np.ndarray, C: np.ndarray, Br: np.ndarray | None = None):
    """K_2 making the reference model's DC gain from r to y the identity (eq. 32 with x_m' = 0).

    For a model without integral action (B_r = 0): K_2 = -(C A_m^-1 B)^-1.
    """
    G = C @ np.linalg.solve(Am, B)
    off = 0.0 if Br is None else C @ np.linalg.solve(Am, Br)
    return -np.linalg.solve(G, np.eye(C.shape[0]) + off)


def gain_bounds(K1: np.ndarray, cfg: AdaptationConfig) -> tuple[np.ndarray, np.ndarray]:
    """The projection's bounds of eq. 41: every entry within K_nominal +/- (bound_rel |K| +
    bound_abs)."""
    w = cfg.bound_rel * np.abs(K1) + cfg.bound_abs
    return K1 - w, K1 + w
