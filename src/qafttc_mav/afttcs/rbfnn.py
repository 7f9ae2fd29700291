"""RBF neural network that estimates the model uncertainty and modifies the reference model:
eq. 37 (modified reference model), eq. 38-40 (network), Remark 3; its weights are learned by the
ATSKF (the paper's section 4.3: the learned model error enters the filter's prediction), not by
eq. 43 (docs/design-choices.md, "RBFNN (eq. 37-40): what it learns and how").

- Hidden layer, eq. 38: h_j = exp(-|s - c_j|^2 / (2 b^2)) on a scaled sub-vector s of the state
  estimate (``input_index`` / ``input_scale``); the centres are a grid over [-1, 1] per input.
- Output, eq. 40, on each row b of ``output_index``: Delta-hat_b = sum_j h_j sum_t W_jbt
  phi_bt, the regressors phi_bt being the nominal model's own terms on that row: its drift
  ((A - I) x)_b / dt, with the thrusts of a nominal motor model driven by the inputs (not the
  filter's estimate, whose noise is the innovation's), and with ``motor_lag`` on a row the
  thrusts drive a second term, the same thrust entries of A on the model's thrust rate times
  1 / omega (a motor slower or faster than the model's, to first order). The paper's
  delta A x = delta_a A x is then every drift weight = delta_a. The hidden layer lets W vary
  with the operating point.
- Learning: the weights are parameters of the ATSKF's bias vector beside gamma (atskf_kernel:
  p = 4 + the number of weights), their column of E_k dt h_j phi_bt on row b; a Kalman filter
  on a model linear in its parameters is recursive least squares, here with the weights'
  cross-covariance to the state propagated and forgetting by eq. 15's floor on their variances
  (atskf_kernel._prediction). |W|_F <= ``w_max`` (a projection, Remark 3).
- Eq. 37 (``modify_reference``): the reference model becomes x_m' = A_m x_m + B_m r + Delta-hat
  while |Delta-hat|_inf exceeds ``threshold`` (Remark 3). Off in configs/afttcs.yaml: with a
  Delta-hat that is right, the modified model is the slower uncertain plant and overshoots
  (README, "Results").

The network's terms, each period, are compiled (afttcs/kernels.rbfnn_terms and rbfnn_columns,
afttcs/period.weight_terms); its numpy form is tests/reference/controller.py.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np


MAX_WEIGHTS = 48             # the ATSKF's bias vector grows by this many at most (cost ~ p^3)


@dataclass(frozen=True)
class RBFNNConfig:
    input_index: tuple[int, ...]
    input_scale: tuple[float, ...]
    output_index: tuple[int, ...]
    centers_per_input: int
    width: float                 # b_j (in scaled input units)
    p0_weight: float             # their initial variance
    motor_lag: bool              # a second weight per thrust-driven row: the motors' lag
    modify_reference: bool       # eq. 37: Delta-hat added to the reference model
    w_max: float                 # projection bound on |W-hat|_F
    threshold: float             # Remark 3's delta-A-bar on |delta-A-hat x|_inf

    def validate(self) -> None:
        if len(self.input_index) != len(self.input_scale):
            raise ValueError("input_scale", "must have one entry per input_index")
        if any(s <= 0 for s in self.input_scale):
            raise ValueError("input_scale", "entries must be > 0")
        if self.centers_per_input < 1:
            raise ValueError("centers_per_input", "must be >= 1")
        if any(not 0 <= i < 16 for i in self.output_index) or \
                len(set(self.output_index)) != len(self.output_index):
            raise ValueError("output_index", "must be distinct state rows 0..15")
        n = self.centers_per_input ** len(self.input_index) * 2 * len(self.output_index)
        if n > MAX_WEIGHTS:
            raise ValueError("centers_per_input", f"gives up to {n} weights "
                             f"(centres x 2 x outputs), more than {MAX_WEIGHTS}")
        for n in ("width", "w_max", "p0_weight"):
            if getattr(self, n) <= 0:
                raise ValueError(n, "must be > 0")
        if self.threshold < 0:
            raise ValueError("threshold", "must be >= 0")


def rbf_grid(cfg: RBFNNConfig) -> np.ndarray:
    """The centres c_j of eq. 38: a grid over [-1, 1] per (scaled) input, one row per centre."""
    grid = np.linspace(-1.0, 1.0, cfg.centers_per_input) if cfg.centers_per_input > 1 else [0.0]
    return np.array(list(itertools.product(grid, repeat=len(cfg.input_index))))


def regressor_table(cfg: RBFNNConfig, A: np.ndarray) -> np.ndarray:
    """The network's weights, one row each: (centre j, output position b, term t), t = 0 the
    drift, 1 the motors' lag (only on a row the thrusts drive in the continuous-time A). The
    weights' order in the ATSKF's bias vector after gamma."""
    rows = []
    for j in range(len(rbf_grid(cfg))):
        for b, ob in enumerate(cfg.output_index):
            rows.append((j, b, 0))
            if cfg.motor_lag and np.any(A[ob, 12:16] != 0.0):
                rows.append((j, b, 1))
    return np.array(rows, dtype=float).reshape(-1, 3)
