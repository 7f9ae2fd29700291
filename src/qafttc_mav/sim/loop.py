"""The in-process flight's steady stretches in one compiled loop: between two scheduled events (a
fault onset, a reference change), each control period is the plant's measurement, the
controller's period (afttcs/period.py), the record and the plant's period (vehicle/kernels.py),
with no Python in between. simulate.simulate_run runs the same period in Python at a stretch's
first step and wherever the fused step does not apply; tests/test_sim_loop.py checks both give
the same flight bit for bit.

The measurement noise of the whole flight is drawn before it, in one call: numpy's Generator
gives the same numbers whether drawn 12 at a time or all at once (tested), so the flight is the
one Plant.measure would give.

A stretch stops early after a period with an FDD event or a crash, so that Python writes the
event's text and the crash's log line as the step-by-step loop does. simulate_run keeps a stretch
within 500 periods (10 s of flight, about 10 ms), so a Ctrl-C is acted on at once.

fly_stretch returns nothing (it writes its results into arrays it is given): see
afttcs/period.py on why a compiled call must not return an array.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..afttcs.period import period
from ..afttcs.state import O
from ..layout import vec
from ..vehicle.kernels import control_period
from ..vehicle.rigid_plant import rb_control_period

# the result vector of fly_stretch
R_K, R_EVENT, R_VALUE, R_ON_GROUND = range(4)
N_RES = 4
STRETCH = 500          # periods at most in one call


@njit(cache=True)
def fly_stretch(k0, k1, dt, r, noise, plant, plant_consts, ctrl, rec, with_gamma_hat, with_delta,
                res):
    """Periods k0 .. k1-1 at the reference ``r``. ``plant`` is the plant's (x, gamma,
    u_applied), updated in place; ``plant_consts`` (umax, parameters, coupling, h, substeps,
    rigid, crashed) the rest of control_period's arguments, ``rigid`` the rigid-body plant's own
    state (vehicle/rigid_plant.py, updated in place: its period flies) or empty (the nonlinear
    plant's); ``ctrl`` the controller's buffers
    (state, its table, constants, theirs, output, its table: period.period's); ``rec`` the
    record's (t, r, x, u, gamma, gamma-hat, thrust margin, Delta-hat) arrays, whose rows k0.. are written. Writes the
    results vector ``res`` (R_*: the next period, the plant's event and value from
    control_period, on_ground)."""
    x, gamma, u_applied = plant
    umax, P, hc, h, n_sub, rigid, crashed = plant_consts
    S, LS, C, LC, out, LO = ctrl
    rec_t, rec_r, rec_x, rec_u, rec_gamma, rec_gamma_hat, rec_margin, rec_dhat = rec
    inputs = np.empty((1, 4))
    known = np.ones(1)
    u = vec(out, LO, O.u)
    res[:] = 0.0
    for k in range(k0, k1):
        y = x[:12] + noise[k]
        inputs[0] = u_applied
        period(S, LS, C, LC, y, r, inputs, 1, known, out, LO)
        rec_t[k] = k * dt
        rec_r[k] = r
        rec_x[k] = x
        rec_u[k] = u
        rec_gamma[k] = gamma
        if with_gamma_hat:
            rec_gamma_hat[k] = vec(out, LO, O.gamma_hat)
            rec_margin[k] = vec(out, LO, O.thrust_margin)[0]
        if with_delta:
            rec_dhat[k] = vec(out, LO, O.dhat)
        if rigid.shape[0] == 0:
            event, value, on_ground = control_period(x, u, gamma, umax, u_applied, P, hc, h,
                                                     n_sub, crashed)
        else:
            event, value, on_ground = rb_control_period(rigid, x, u, gamma, umax, u_applied, P,
                                                        hc, h, n_sub, crashed)
        res[R_K] = k + 1
        res[R_ON_GROUND] = 1.0 if on_ground else 0.0
        if event != 0 or vec(out, LO, O.n_events)[0] != 0.0:
            res[R_EVENT] = event
            res[R_VALUE] = value
            break
