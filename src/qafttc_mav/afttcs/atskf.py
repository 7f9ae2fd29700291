"""Adaptive two-stage Kalman filter (ATSKF) for LOE fault diagnosis: eq. 12-29.

Model (eq. 12-13), with E_k = -B_k U_k time-varying through the applied input u_k (eq. 10):

    x_{k+1} = A x_k + B u_k + E_k gamma_k + w^x,   gamma_{k+1} = gamma_k + w^gamma,
    y_k     = C x_k + v_k.

Two parallel sub-filters: the fault-free state filter (eq. 19-23) and the fault filter (eq. 14-18),
coupled by eq. 24-27; eq. 28-29 give the compensated estimate. With the adaptive part off, this
is the optimal two-stage Kalman filter and equals the augmented-state Kalman filter on [x; gamma]
(tests check it against filterpy to 1e-8).

The filter flies compiled (atskf_kernel.py, for the structure used here: C = [I 0], Q^gamma =
q I); its general numpy form (any C, any Q^gamma) is tests/reference/atskf.py, which tests check
against filterpy and the compiled cycle against.

The adaptive rule of eq. 15 (its rho is garbled in print) is read as docs/design-choices.md says: with
P^gamma_{k|k} = sum_i alpha_i e_i e_i^T, every eigenvalue alpha_i <= alpha_max is replaced by
alpha_min + alpha_i (alpha_max - alpha_min) / alpha_max (an eigenvalue floor that keeps the fault
filter alert to new faults); eigenvalues above alpha_max are kept (rho = 1). Then Q^gamma is added.
"""

from __future__ import annotations

from dataclasses import dataclass



@dataclass(frozen=True)
class ATSKFConfig:
    """Noise and adaptation settings of the ATSKF (diagonals; see configs/afttcs.yaml)."""

    q_state: tuple[float, ...]          # diag Q^x, 16 entries (x_a ordering)
    r_meas: tuple[float, ...]           # diag R, 12 entries (x_p ordering)
    q_gamma: float                      # Q^gamma = q_gamma I
    p0_state: float                     # P^x_0 = p0_state I
    p0_gamma: float                     # P^gamma_0 = p0_gamma I
    adaptive: bool                      # eq. 15 eigenvalue floor on/off
    alpha_min: float
    alpha_max: float

    def validate(self) -> None:
        if len(self.q_state) != 16:
            raise ValueError("q_state", f"must have 16 entries, got {len(self.q_state)}")
        if len(self.r_meas) != 12:
            raise ValueError("r_meas", f"must have 12 entries, got {len(self.r_meas)}")
        if any(v < 0 for v in self.q_state):
            raise ValueError("q_state", "entries must be >= 0")
        if any(v <= 0 for v in self.r_meas):
            raise ValueError("r_meas", "entries must be > 0")
        for n in ("q_gamma", "p0_state", "p0_gamma"):
            if getattr(self, n) <= 0:
                raise ValueError(n, "must be > 0")
        if not 0 < self.alpha_min < self.alpha_max:
            raise ValueError("alpha_min", "need 0 < alpha_min < alpha_max")
