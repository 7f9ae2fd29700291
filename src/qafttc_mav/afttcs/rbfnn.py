"""RBF neural network that estimates the model uncertainty delta A x and modifies the reference
model: eq. 37 (modified reference model), eq. 38-40 (network), eq. 43 (weight law), Remark 3.

Reading of the paper (its eq. 43 shapes do not close as printed: docs/design-choices.md):
- Hidden layer, eq. 38: h_j = exp(-|s - c_j|^2 / (2 b^2)) on a scaled sub-vector s of the state
  (``input_index`` / ``input_scale``); the centres are a grid over [-1, 1] per input.
- Output, eq. 40: delta-A-hat x = W-hat^T h(x), a vector of the full state size whose non-zero
  rows are ``output_index`` (the rows where the uncertainty can act: accelerations and thrusts).
- Eq. 37: the reference model becomes x_m' = A_m x_m + B_m r + delta-A-hat x, so that the model
  error e = x_m - x no longer carries the unmatched part of delta A x.
- Eq. 43 in the error sign used here (e = x_m - x, e' = A_M e + W-tilde^T h + ...):
  W-hat' = -tau h(x) (P e)^T restricted to the output rows, which cancels the cross term of
  V = e^T P e + tr(W-tilde^T W-tilde)/tau.
- Remark 3: projection keeps |W-hat|_F <= w_max, and the reference model is modified only while
  |delta-A-hat x|_inf exceeds ``threshold`` (the network keeps learning below it).

The network itself, each period, is compiled: afttcs/kernels.rbfnn_step; its numpy form is
tests/reference/controller.py.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np


MAX_CENTERS = 4096           # a grid of centres the 50 Hz step can afford (the default: 3^4 = 81)


@dataclass(frozen=True)
class RBFNNConfig:
    input_index: tuple[int, ...]
    input_scale: tuple[float, ...]
    output_index: tuple[int, ...]
    centers_per_input: int
    width: float                 # b_j (in scaled input units)
    tau: float                   # eq. 43 scale parameter
    w_max: float                 # projection bound on |W-hat|_F
    threshold: float             # Remark 3's delta-A-bar on |delta-A-hat x|_inf

    def validate(self) -> None:
        if len(self.input_index) != len(self.input_scale):
            raise ValueError("input_scale", "must have one entry per input_index")
        if any(s <= 0 for s in self.input_scale):
            raise ValueError("input_scale", "entries must be > 0")
        if self.centers_per_input < 1:
            raise ValueError("centers_per_input", "must be >= 1")
        n = self.centers_per_input ** len(self.input_index)
        if n > MAX_CENTERS:
            raise ValueError("centers_per_input", f"gives {self.centers_per_input}^"
                             f"{len(self.input_index)} = {n} centres, more than {MAX_CENTERS}")
        for n in ("width", "w_max"):
            if getattr(self, n) <= 0:
                raise ValueError(n, "must be > 0")
        for n in ("tau", "threshold"):
            if getattr(self, n) < 0:
                raise ValueError(n, "must be >= 0")


def rbf_grid(cfg: RBFNNConfig) -> np.ndarray:
    """The centres c_j of eq. 38: a grid over [-1, 1] per (scaled) input, one row per centre."""
    grid = np.linspace(-1.0, 1.0, cfg.centers_per_input) if cfg.centers_per_input > 1 else [0.0]
    return np.array(list(itertools.product(grid, repeat=len(cfg.input_index))))
