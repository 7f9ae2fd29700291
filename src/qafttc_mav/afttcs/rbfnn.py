"""RBF neural network that estimates the model uncertainty delta A x and modifies the reference
model: eq. 37 (modified reference model), eq. 38-40 (network), eq. 43 (weight law), Remark 3.

Reading of the paper (its eq. 43 shapes do not close as printed, DESIGN section 6):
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


class RBFNN:
    def __init__(self, cfg: RBFNNConfig, n_state: int):
        self.cfg = cfg
        self.n_state = n_state
        grid = np.linspace(-1.0, 1.0, cfg.centers_per_input) if cfg.centers_per_input > 1 else [0.0]
        self.centers = np.array(list(itertools.product(grid, repeat=len(cfg.input_index))))
        self.in_idx = np.array(cfg.input_index, dtype=int)
        self.in_scale = np.array(cfg.input_scale)
        self.out_idx = np.array(cfg.output_index, dtype=int)
        self.W = np.zeros((len(self.centers), len(self.out_idx)))    # W-hat, eq. 40
        self._inv2b2 = 1.0 / (2.0 * cfg.width ** 2)
        self._cc = (self.centers ** 2).sum(axis=1)          # |c_j|^2 for eq. 38
        self.h = np.zeros(len(self.centers))
        self.applied = False

    def hidden(self, x: np.ndarray) -> np.ndarray:
        """Eq. 38."""
        s = x[self.in_idx] / self.in_scale
        d2 = self._cc - 2.0 * (self.centers @ s) + s @ s      # |s - c_j|^2 expanded
        return np.exp(-np.maximum(d2, 0.0) * self._inv2b2)

    def output(self, x: np.ndarray) -> np.ndarray:
        """Eq. 40: delta-A-hat x as a full-size state vector."""
        self.h = self.hidden(x)
        out = np.zeros(self.n_state)
        out[self.out_idx] = self.W.T @ self.h
        return out

    def modification(self, x: np.ndarray) -> np.ndarray:
        """The term added to the reference model (eq. 37), zero below the Remark 3 threshold."""
        out = self.output(x)
        self.applied = bool(np.abs(out).max() > self.cfg.threshold)
        return out if self.applied else np.zeros(self.n_state)

    def update(self, e: np.ndarray, P: np.ndarray, dt: float) -> None:
        """Eq. 43 (uses the hidden layer of the last ``output`` call), with projection."""
        Pe = (P @ e)[self.out_idx]
        self.W -= dt * self.cfg.tau * np.outer(self.h, Pe)
        norm = np.linalg.norm(self.W)
        if norm > self.cfg.w_max:
            self.W *= self.cfg.w_max / norm
