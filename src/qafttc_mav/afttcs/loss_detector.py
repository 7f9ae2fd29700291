"""A sudden motor loss read from the body rates within a few periods (the hand-over to the
relaxed hover, relaxed_hover.py; not in the paper).

Why: a motor that stops (LOE 0.95-1) must be handed over within two or three periods, before
its pair's imbalance has built a pitch or roll rate that a pair with one dead motor cannot stop
(it can push one way only). The ATSKF (eq. 12-29) sees the loss only through its thrust estimate,
which follows the motor's first-order lag (eq. 5) and its spin-down limit (eq. 6): 5-6 periods.
The body rates carry the loss sooner: motor i's thrust deficit d_i turns the vehicle about its
pair's axis, I_y q' = L (F1 - F2), I_x p' = L (F3 - F4), so after n periods the rate has moved by
(L / I) times the deficit's integral, against a measurement noise of 0.01 rad/s.

**The test** (the generalised likelihood ratio of Willsky and Jones, "A generalized likelihood
ratio approach to the detection and estimation of jumps in linear systems", IEEE TAC 21(1),
1976): over a window of the last W periods,

- the *baseline* model flies each motor at its present estimate (1 - gamma-hat_i) through
  eq. 5-6 with the inputs the vehicle applied, and predicts each period's change of p and q
  (Euler's equations with the rotational drag and the rotors' momentum h, as the rigid-body
  plant: I_x p' = L (F3 - F4) - L k4 p - q (r (I_z - I_y) + h), I_y q' = L (F1 - F2) - L k5 q +
  p (r (I_z - I_x) + h)); the measured changes less the predicted ones, summed from the window's
  start, are the data S (p and q);
- each *hypothesis* (motor i, onset at the start of window period j, loss gamma on a grid) flies
  that motor from the baseline's thrust at j towards (1 - gamma) K u, through the same lag and
  limits, and predicts the deficit's signature on its pair's axis;
- the noise: each S_k is the measured rate at k less the one at the window's start, so
  Cov(S) = sigma^2 (I + 1 1^T); a constant torque the model does not know (a centre-of-gravity
  offset, a pre-existing loss the estimate has not reached) is fitted as a nuisance slope, so
  only a change shows;
- J (the weighted residual, chi-square units) of every hypothesis; the statistic is the least
  J of the hypotheses that stay inside the yaw-balanced envelope (no loss, or gamma at most
  ``gamma_limit``) less the least J of those beyond it. Above ``threshold``: the loss is
  beyond the envelope, reported with the best hypothesis (motor, gamma, the motor's thrust now).

A loss that only just leaves the envelope (LOE 0.6) looks like one that stays inside it for many
periods; the statistic stays small, and the ATSKF's slower hand-over takes it. A dead motor's
statistic passes 25 in two to three periods.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..params import RotorParams, VehicleParams
from .relaxed_hover import SPIN

SUBSTEPS = 4                    # the motor models' integration steps per control period
GAMMAS = np.linspace(0.0, 1.0, 21)
SIGN = np.array([-1.0, 1.0, -1.0, 1.0])   # a deficit on motor i moves its axis's rate this way
AXIS = (1, 1, 0, 0)             # motors 1, 2 turn about q (F1 - F2), 3, 4 about p (F3 - F4)


@njit(cache=True)
def _lag(f, target, lag, lo, hi, top):
    """One motor one period on (eq. 5-6: SUBSTEPS lag steps towards ``target`` with the rate
    limits [lo, hi] per step, the clamp [0, top]) and its trapezoidal mean over the period."""
    total = 0.5 * f
    for k in range(SUBSTEPS):
        f = min(max(f + min(max(lag * (target - f), lo), hi), 0.0), top)
        total += f if k < SUBSTEPS - 1 else 0.5 * f
    return f, total / SUBSTEPS


@njit(cache=True)
def _advance(B, w0, om, Ku, base, gammas, spin, F, D, inc, P):
    """LossDetector.update's period (the module doc), in place: the baseline thrusts B (4) and
    the change of p, q it predicts from the rates w0 measured at the period's start, the
    residual change against ``om`` into inc's last row, the window moved on by one period, a new
    onset at the period's start and every hypothesis's thrusts F (W, 4, G) and mean deficits
    D (W, W, 4, G) a period on. ``spin``: each rotor's spin along body z (relaxed_hover.SPIN).
    P: lag, lo, hi, top, dt, I_x, I_y, I_z, L, k4, k5, J_r, k_T."""
    lag, lo, hi, top, dt = P[0], P[1], P[2], P[3], P[4]
    ix, iy, iz, L, k4, k5, jr, kt = P[5], P[6], P[7], P[8], P[9], P[10], P[11], P[12]
    W, G = F.shape[0], F.shape[2]
    B0 = B.copy()
    Bm = np.empty(4)
    h = 0.0
    for i in range(4):
        B[i], Bm[i] = _lag(B0[i], base[i] * Ku[i], lag, lo, hi, top)
        if kt > 0.0:
            h += spin[i] * math.sqrt(max(B0[i], 0.0) / kt)
    h *= jr
    dp = dt / ix * (L * (Bm[2] - Bm[3]) - L * k4 * w0[0] - w0[1] * (w0[2] * (iz - iy) + h))
    dq = dt / iy * (L * (Bm[0] - Bm[1]) - L * k5 * w0[1] + w0[0] * (w0[2] * (iz - ix) + h))
    for j in range(W - 1):
        inc[j, 0], inc[j, 1] = inc[j + 1, 0], inc[j + 1, 1]
        F[j] = F[j + 1]
        D[j, :W - 1] = D[j + 1, 1:]
    inc[W - 1, 0] = om[0] - w0[0] - dp
    inc[W - 1, 1] = om[1] - w0[1] - dq
    D[W - 1] = 0.0
    for i in range(4):
        for g in range(G):
            F[W - 1, i, g] = B0[i]
    for j in range(W):
        for i in range(4):
            for g in range(G):
                F[j, i, g], mean = _lag(F[j, i, g], (1.0 - gammas[g]) * Ku[i], lag, lo, hi, top)
                D[j, W - 1, i, g] = Bm[i] - mean


class LossDetector:
    """The test of the module doc; :meth:`update` once a period with the measured body rates and
    the inputs applied over the period that led to them."""

    def __init__(self, p: VehicleParams, rotor: RotorParams | None, sigma_radps: tuple[float, float],
                 window: int, threshold: float, gamma_limit: float):
        self.p = p
        rotor = rotor if rotor is not None else RotorParams(inertia_kgm2=0.0)
        self.jr, self.kt = rotor.inertia_kgm2, rotor.thrust_coeff_nps2
        self.sigma2 = np.asarray(sigma_radps, dtype=float) ** 2     # p's, q's
        self.W, self.threshold = int(window), float(threshold)
        self.beyond = GAMMAS > gamma_limit
        h = p.dt_s / SUBSTEPS
        k4, k5, _ = p.drag_rotational
        L = p.arm_length_m
        self.P = np.array([1.0 - math.exp(-p.motor_bandwidth_radps * h), p.thrust_rate_min_nps * h,
                           p.thrust_rate_max_nps * h, p.thrust_max_n, p.dt_s, p.ixx_kgm2,
                           p.iyy_kgm2, p.izz_kgm2, L, k4, k5, self.jr, self.kt])
        self.gain = np.array([L / p.ixx_kgm2, L / p.iyy_kgm2]) * p.dt_s   # rad/s per N over a period
        self.spin = np.array(SPIN)
        # the last period's statistic (or, below the threshold, a bound on it: _test)
        self.statistic = 0.0
        self.reset()

    def reset(self) -> None:
        """Forget the window (a lost state, a hand-over, the ground)."""
        W, G = self.W, len(GAMMAS)
        self.B: np.ndarray | None = None          # the baseline thrusts now (N)
        self.om: np.ndarray | None = None         # the body rates measured at the last period
        self.n = 0                                # periods of data in the window
        self.inc = np.zeros((W, 2))               # measured less predicted change of p, q
        self.F = np.zeros((W, 4, G))              # each onset's hypothesised thrusts now
        self.D = np.zeros((W, W, 4, G))           # [onset j, period l]: the mean deficit (N)

    def update(self, om: np.ndarray, u: np.ndarray | None, gamma: np.ndarray,
               thrusts: np.ndarray) -> tuple[int, float, float] | None:
        """This period's verdict: (motor 0-based, gamma, its thrust now, N) when a loss beyond
        the envelope is read (module doc), else None. ``om`` the measured body rates (p, q, r),
        ``u`` the PWM inputs applied over the period that led to them (None: not known, the
        window starts again), ``gamma`` the present estimates, ``thrusts`` the ATSKF's (which
        start the baseline)."""
        om = np.asarray(om, dtype=float)
        if u is None or self.B is None or self.om is None:
            self.reset()
            self.B = np.clip(np.asarray(thrusts, dtype=float), 0.0, self.p.thrust_max_n)
            self.om = om.copy()
            return None
        p = self.p
        Ku = p.thrust_gain_n * np.clip(np.asarray(u, dtype=float), 0.0, p.pwm_input_max)
        base = 1.0 - np.clip(np.asarray(gamma, dtype=float), 0.0, 1.0)
        _advance(self.B, self.om, om, Ku, base, GAMMAS, self.spin, self.F, self.D, self.inc,
                 self.P)
        self.om = om.copy()
        self.n = min(self.n + 1, self.W)
        return self._test()

    def _test(self) -> tuple[int, float, float] | None:
        n, W = self.n, self.W
        S = np.cumsum(self.inc[W - n:], axis=0)                     # (n, 2)
        k = np.arange(1.0, n + 1.0)
        c = 1.0 / (n + 1.0)
        ksum = k.sum()
        kk = k @ k - c * ksum ** 2

        def J(e: np.ndarray, var) -> np.ndarray:
            """Residuals e (..., n) in chi-square units, the nuisance slope fitted out."""
            se = e.sum(axis=-1)
            ee = (e * e).sum(axis=-1) - c * se ** 2
            ke = e @ k - c * ksum * se
            return (ee - ke ** 2 / kk) / var

        null = J(S.T, self.sigma2)                                  # p's, q's
        # no hypothesis can do better than a perfect fit of its own axis: below the threshold
        # there, the statistic is too (and the hypotheses are not evaluated)
        self.statistic = float(null.max())
        if self.statistic <= self.threshold:
            return None
        axis = list(AXIS)
        D = self.D[W - n:, W - n:]                                   # (onset, period, 4, G)
        sig = np.cumsum(D, axis=1) * (SIGN * self.gain[axis])[:, None]
        e = S[None, :, axis, None] - sig                             # (onset, period, 4, G)
        Jm = J(np.moveaxis(e, 1, -1), self.sigma2[axis][:, None])    # (onset, 4, G)
        Jm += null[[1 - a for a in axis]][:, None]                   # the other axis's fit
        best_in = min(float(null.sum()), float(Jm[..., ~self.beyond].min()))
        out = Jm[..., self.beyond]
        j, i, g = np.unravel_index(int(np.argmin(out)), out.shape)
        self.statistic = best_in - float(out[j, i, g])
        if self.statistic <= self.threshold:
            return None
        gi = int(np.flatnonzero(self.beyond)[g])
        return int(i), float(GAMMAS[gi]), float(self.F[W - n + j, i, gi])


__all__ = ["LossDetector"]
