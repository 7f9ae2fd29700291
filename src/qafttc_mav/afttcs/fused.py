"""One control period of the compiled path in one call: the ATSKF (eq. 12-29), the control law
(eq. 30-44, 37-40, 51) and the FDD's detection logic, as TrackingController.step makes them one by
one. It is the period whose state arrived and whose input is known (every period of a flight
without lost packets); any other period takes the step-by-step path.

Why one call: each call of a compiled function from Python unboxes its arguments (about 0.1 us
per array) and boxes what it returns. The step-by-step path passes 60 arguments over its calls
and pays Python between them; here the controller's state is one float64 buffer and its constants
another, each entry a view at an offset recorded in a layout array (three arguments for all of
them). The Python objects keep their attributes (filter.Px, gains.K1, rbfnn.W, ...) as views of
the same buffer, so reading them sees the state the compiled call wrote.

The arithmetic is that of the kernels it calls (estimate_step, control_law), on the same values:
tests/test_fused.py checks flights through both paths are bit-identical.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .atskf_kernel import estimate_step
from .kernels import _wrap, control_law

ALIGN = 8               # float64 entries: every slot starts on a 64-byte boundary

# -- the state buffer's slots (mutable; views of it are the controller's attributes)
(S_XBAR, S_GAMMA, S_PX, S_PG, S_V, S_RES, S_SCOV, S_KX, S_KG, S_XA, S_XM, S_E1, S_RSHAPED,
 S_RAMPING, S_K1, S_W, S_UNMOD, S_DETECTED, S_ANNOUNCED) = range(19)
STATE_SLOTS = 19
# -- the constants buffer's slots
(C_AD, C_BD, C_BF, C_R, C_Q0, C_FDD, C_P, C_BTP, C_LO, C_HI, C_CENTERS, C_CC, C_INIDX,
 C_INSCALE, C_OUTIDX, C_AMD, C_BMD, C_RSTEP, C_SCAL) = range(19)
CONST_SLOTS = 19
# -- the scalars slot (C_SCAL), entry by entry
(K_QG, K_ADAPTIVE, K_AMIN, K_AMAX, K_U0, K_RATE, K_DEADZONE, K_DT, K_NADAPT, K_INV2B2, K_TAU,
 K_WMAX, K_THRESHOLD, K_GMAX, K_DEADBAND, K_UMAX, K_LIMIT, K_GATE, K_INTEGRAL, K_RBFNN, K_COMP,
 K_F0, K_DETECT, K_CLEAR, K_FDD) = range(25)
N_SCALARS = 25
# -- the output vector
O_U, O_GAMMA, O_XABS = 0, 4, 8
O_ENORM, O_ACTIVE, O_CLIPPED, O_APPLIED, O_EVENTS, O_NEVENTS = 24, 25, 26, 27, 28, 32
N_OUT = 33


class Buffer:
    """A float64 buffer of named slots, each 64-byte aligned, and its layout array
    (offset, rows, cols per slot; cols 0 for a vector)."""

    def __init__(self, shapes: list[tuple[int, ...]]):
        self.layout = np.zeros(3 * len(shapes), dtype=np.int64)
        off = 0
        for i, shape in enumerate(shapes):
            rows, cols = (shape[0], 0) if len(shape) == 1 else shape
            self.layout[3 * i:3 * i + 3] = (off, rows, cols)
            off += -(-(rows * max(cols, 1)) // ALIGN) * ALIGN
        raw = np.zeros(off + ALIGN)
        start = (-raw.ctypes.data // 8) % ALIGN        # the first 64-byte-aligned entry
        self.data = raw[start:start + off]

    def view(self, i: int) -> np.ndarray:
        off, rows, cols = (int(v) for v in self.layout[3 * i:3 * i + 3])
        if cols == 0:
            return self.data[off:off + rows]
        return self.data[off:off + rows * cols].reshape(rows, cols)


@njit(cache=True)
def _vec(buf, L, i):
    o = L[3 * i]
    return buf[o:o + L[3 * i + 1]]


@njit(cache=True)
def _mat(buf, L, i):
    o, r, c = L[3 * i], L[3 * i + 1], L[3 * i + 2]
    return buf[o:o + r * c].reshape((r, c))


@njit(cache=True)
def fused_step(S, LS, C, LC, y_meas, r_cmd, u_in, out):
    """One period (see the module's docstring): TrackingController.step's estimate and law for a
    state that arrived after a period with the known input ``u_in``. Updates the state buffer
    ``S`` in place and writes the output vector ``out`` (O_* entries).

    It returns nothing on purpose: numba boxes a returned array through a Python call (the
    unpickling of its type), where a pending SIGINT/SIGTERM handler raises, and numba then
    crashes the process (a segmentation fault, seen as `simulate` was stopped)."""
    k = _vec(C, LC, C_SCAL)
    xa = _vec(S, LS, S_XA)                       # the last estimate (eq. 28)
    x_bar, gamma = _vec(S, LS, S_XBAR), _vec(S, LS, S_GAMMA)
    V = _mat(S, LS, S_V)
    # TrackingController._unwrap_heading
    y = y_meas.copy()
    ref = xa[10]
    y[10] = ref + _wrap(y[10] - ref)
    # TrackingController._estimate: one period, its input known
    c, s = math.cos(xa[10]), math.sin(xa[10])
    estimate_step(_mat(C, LC, C_AD), c, s, xa, u_in, k[K_U0], True,
                  _vec(S, LS, S_UNMOD), _vec(C, LC, C_Q0), _vec(C, LC, C_FDD),
                  _mat(C, LC, C_BD), _mat(C, LC, C_BF), _mat(C, LC, C_R), k[K_QG],
                  k[K_ADAPTIVE] != 0.0, k[K_AMIN], k[K_AMAX], x_bar, gamma,
                  _mat(S, LS, S_PX), _mat(S, LS, S_PG), V, y, _vec(S, LS, S_RES),
                  _mat(S, LS, S_SCOV), _mat(S, LS, S_KX), _mat(S, LS, S_KG))
    xa[:] = x_bar + V @ gamma                    # eq. 28 (ATSKF.x)
    out[:] = 0.0
    gh = out[O_GAMMA:O_GAMMA + 4]
    gh[:] = gamma
    # TrackingController._law (kernels.control_law)
    xm = _vec(S, LS, S_XM)
    u, xm_next, active, clipped, applied, e_norm = control_law(
        xa, r_cmd, _vec(S, LS, S_RSHAPED), _vec(C, LC, C_RSTEP), xm, _vec(S, LS, S_E1),
        _vec(S, LS, S_RAMPING), False, gh, k[K_INTEGRAL] != 0.0, k[K_RBFNN] != 0.0,
        k[K_COMP] != 0.0, _mat(S, LS, S_K1), _mat(C, LC, C_LO), _mat(C, LC, C_HI),
        _mat(C, LC, C_P), _mat(C, LC, C_BTP), k[K_RATE], k[K_DEADZONE], k[K_DT], k[K_U0],
        int(k[K_NADAPT]), _mat(C, LC, C_CENTERS), _vec(C, LC, C_CC),
        _vec(C, LC, C_INIDX).astype(np.int64), _vec(C, LC, C_INSCALE),
        _vec(C, LC, C_OUTIDX).astype(np.int64), _mat(S, LS, S_W), k[K_INV2B2], k[K_TAU],
        k[K_WMAX], k[K_THRESHOLD], _mat(C, LC, C_AMD), _mat(C, LC, C_BMD), k[K_GMAX],
        k[K_DEADBAND], k[K_UMAX], k[K_LIMIT], k[K_GATE])
    xm[:] = xm_next
    out[O_U:O_U + 4] = u
    for i in range(16):
        out[O_XABS + i] = xa[i]
    for i in range(12, 16):
        out[O_XABS + i] += k[K_F0]
    out[O_ENORM] = e_norm
    out[O_ACTIVE] = 1.0 if active else 0.0
    out[O_CLIPPED] = 1.0 if clipped else 0.0
    out[O_APPLIED] = 1.0 if applied else 0.0
    if k[K_FDD] != 0.0:                          # TrackingController._detections
        det, ann = _vec(S, LS, S_DETECTED), _vec(S, LS, S_ANNOUNCED)
        th = k[K_DETECT]
        for i in range(4):
            g = gh[i]
            if det[i] != 0.0 and g < k[K_CLEAR]:
                det[i] = 0.0
                out[O_EVENTS + i] = -1.0                     # cleared
                out[O_NEVENTS] += 1.0
            elif g > th and (det[i] == 0.0 or abs(g - ann[i]) > th):
                det[i] = 1.0
                ann[i] = g
                out[O_EVENTS + i] = 1.0                      # detected (again)
                out[O_NEVENTS] += 1.0
