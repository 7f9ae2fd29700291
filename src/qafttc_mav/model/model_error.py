"""The true model error the RBFNN is to learn (issue 20's ``uncertainty_fit_ratio``): on each of
its output rows, what the truth did over a control period beyond the nominal discrete model
(eq. 9 as the controller's design discretises it) with the true fault applied:

    Delta_k = (x_{k+1} - A_d x_k - B_d (u_k - u0) + B_d diag(u_k) gamma_k) / dt

in deviations from the hover trim (thrusts minus F0), x the true state. On the linear plant it is
the discretised delta A x; on the nonlinear plant the truth's derivative minus the nominal linear
model's (eq. 1's nonlinear terms, the uncertainty, the motors' rate limits), as one period's
transition. The RBFNN's Delta-hat is the same quantity as the filter predicts it
(afttcs/rbfnn.py), so the two compare period by period.
"""

from __future__ import annotations

import numpy as np

from ..statevec import IF


def model_error_truth(x: np.ndarray, u: np.ndarray, gamma: np.ndarray, Ad: np.ndarray,
                      Bd: np.ndarray, u0: float, F0: float, rows, dt: float) -> np.ndarray:
    """(N, len(rows)) Delta_k of the module doc for a flight's true states ``x`` (N, 16; absolute
    thrusts), commands ``u`` (N, 4, total) and true LOE ``gamma`` (N, 4); the last row (no
    k + 1) and any step with a non-finite entry are NaN."""
    rows = list(rows)
    n = len(x)
    out = np.full((n, len(rows)), np.nan)
    if n < 2:
        return out
    xd = np.array(x, dtype=float)
    xd[:, IF] -= F0
    uu = np.asarray(u, dtype=float)
    pred = xd[:-1] @ Ad.T + (uu[:-1] - u0) @ Bd.T - (uu[:-1] * gamma[:-1]) @ Bd.T
    out[:-1] = (xd[1:, rows] - pred[:, rows]) / dt
    return out
