"""Heading handling: the linear models of eq. 3-4 hold at psi = 0 (Assumption 1); any heading is
flown by expressing the horizontal translation in the heading frame.

Eq. 1 linearised at a heading psi (small roll and pitch, hover thrust) is eq. 3 with the
horizontal translation rotated by psi:

    x'' = g (theta cos psi + phi sin psi),   y'' = g (theta sin psi - phi cos psi).

With T(psi) the rotation of the pairs (x, y), (x', y') (and (e1_x, e1_y), the integral states of
eq. 30) by psi and the identity elsewhere, the world-frame model is exactly

    A(psi) = T A_0 T^T,   B(psi) = B (T leaves the thrust rows alone),

and its zero-order hold is T A_k T^T (T is orthogonal and constant over a period). So:

- the ATSKF (eq. 12) predicts with A_k(psi) = T A_k T^T (gain scheduling on the measured heading);
- the MRAC (eq. 30-44) works on the heading-frame tracking error T^T (x - S r): the paper's
  equations unchanged, in the frame in which they were derived.

Neither the Euler angles nor the thrusts are rotated: they are body quantities already.
"""

from __future__ import annotations

import math

import numpy as np

from ..statevec import IX, IXD, IY, IYD, NA

#: index pairs rotated by the heading, for x_a (16) and the tracking state x (20, e1 last)
PAIRS_XA = ((IX, IY), (IXD, IYD))
PAIRS_X = PAIRS_XA + ((NA, NA + 1),)


def wrap_angle(a: float) -> float:
    """a in (-pi, pi]."""
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


def rotate(v: np.ndarray, c: float, s: float, pairs=PAIRS_X) -> np.ndarray:
    """T(psi) v: each index pair (i, j) rotated by psi (c = cos psi, s = sin psi). A copy."""
    out = np.array(v, dtype=float)
    for i, j in pairs:
        a, b = v[i], v[j]
        out[i] = c * a - s * b
        out[j] = s * a + c * b
    return out


def to_heading(v: np.ndarray, c: float, s: float, pairs=PAIRS_X) -> np.ndarray:
    """T(psi)^T v: world frame -> heading frame."""
    return rotate(v, c, -s, pairs)


def rotation_matrix(n: int, c: float, s: float, pairs=PAIRS_XA) -> np.ndarray:
    T = np.eye(n)
    for i, j in pairs:
        T[i, i], T[i, j], T[j, i], T[j, j] = c, -s, s, c
    return T


def scheduled(A: np.ndarray, c: float, s: float, pairs=PAIRS_XA) -> np.ndarray:
    """T A T^T: the model at heading psi from the model at psi = 0 (the reference of
    kernels.heading_model)."""
    T = rotation_matrix(A.shape[0], c, s, pairs)
    return np.ascontiguousarray(T @ A @ T.T)
