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


class AdaptiveGains:
    """K-hat_1 of eq. 34 with the law of eq. 41 (see the module doc for the sign), acting on the
    tracking-error state x-tilde = x - S r (S puts r = [x, y, z, psi] into the output entries).

    Eq. 42 is not integrated separately: K-hat_2 = -K-hat_1 S is tied to K-hat_1, so

        u = u0 + K-hat_1 x + K-hat_2 r = u0 + K-hat_1 (x - S r)          (eq. 34)

    and hovering at the reference stays the equilibrium whatever the adaptation does. With a free
    K-hat_2 (and absolute positions in the regressors of eq. 41-42) the adapted gains depended on
    where the vehicle flew, and the equilibrium moved off the reference as K-hat_1 and K-hat_2
    adapted apart: a 3 m set-point drifted back by 3 m (issue 7)."""

    def __init__(self, K1: np.ndarray, B: np.ndarray, P: np.ndarray, cfg: AdaptationConfig,
                 n_adapt: int | None = None):
        self.n_adapt = K1.shape[1] if n_adapt is None else n_adapt   # adapted columns of K1
        self.K1_nom = K1.copy()
        self.K1 = K1.copy()
        self.BtP = np.ascontiguousarray(B.T @ P)
        self.P = P
        self.cfg = cfg
        w = cfg.bound_rel * np.abs(K1) + cfg.bound_abs
        self.lo, self.hi = K1 - w, K1 + w
        self.active = False
        self.bound_hits = 0          # steps in which the projection clipped a gain

    @property
    def K2(self) -> np.ndarray:
        """The tied feedforward gain K-hat_2 = -K-hat_1 S."""
        return -self.K1[:, list(OUTPUT_INDEX)]

    def update(self, e: np.ndarray, x: np.ndarray, dt: float) -> None:
        """Integrate eq. 41 over one period (Euler), with dead zone and projection."""
        self.active = float(e @ self.P @ e) > self.cfg.dead_zone ** 2
        if not self.active:
            return
        K1 = self.K1.copy()
        n = self.n_adapt
        K1[:, :n] += dt * self.cfg.rate_k1 * np.outer(self.BtP @ e, x[:n])
        clipped = np.minimum(np.maximum(K1, self.lo), self.hi)
        if not np.array_equal(clipped, K1):
            self.bound_hits += 1
        self.K1 = clipped

    def control(self, x: np.ndarray, u0: float) -> np.ndarray:
        """Eq. 34 on the tracking-error state."""
        return u0 + self.K1 @ x
