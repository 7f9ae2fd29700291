"""Faults are data: (time, motor, LOE factor), the same in scenarios, parameters and commands.

The LOE factor gamma of eq. 8: u_i^f = (1 - gamma_i) u_i, gamma = 0 healthy, 1 failed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Fault:
    """From ``t_s`` on, motor ``motor`` (1-based) has LOE factor ``loe``."""

    t_s: float
    motor: int
    loe: float

    def validate(self) -> None:
        if self.motor not in (1, 2, 3, 4):
            raise ValueError("motor", f"must be 1..4, got {self.motor}")
        if not 0.0 <= self.loe <= 1.0:
            raise ValueError("loe", f"must be within [0, 1], got {self.loe}")
        if self.t_s < 0:
            raise ValueError("t_s", f"must be >= 0, got {self.t_s}")


def gamma_at(faults: tuple[Fault, ...], t_s: float, eps: float = 1e-9) -> np.ndarray:
    """True LOE vector at time ``t_s``: the latest fault per motor whose onset is <= t_s."""
    g = np.zeros(4)
    for f in sorted(faults, key=lambda f: f.t_s):
        if f.t_s <= t_s + eps:
            g[f.motor - 1] = f.loe
    return g


def apply_loe(u: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """Eq. 8: the input each motor actually receives."""
    return (1.0 - gamma) * u
