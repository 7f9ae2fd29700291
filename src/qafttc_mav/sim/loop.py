"""The in-process flight's steady stretches in one compiled loop: between two scheduled events (a
fault onset, a reference change), each control period is the plant's measurement, the
controller's fused step (afttcs/fused.py), the record and the plant's period (vehicle/kernels.py),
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
fused.fused_step on why a compiled call must not return an array.
"""

from __future__ import annotations

from numba import njit

from ..afttcs.fused import O_ACTIVE, O_APPLIED, O_CLIPPED, O_NEVENTS, fused_step
from ..vehicle.kernels import control_period

# the result vector of fly_stretch
R_K, R_EVENT, R_VALUE, R_ON_GROUND, R_CLIPPED, R_ACTIVE, R_APPLIED = range(7)
N_RES = 7
STRETCH = 500          # periods at most in one call


@njit(cache=True)
def fly_stretch(k0, k1, dt, r, x, gamma, u_applied, noise, umax, plant_params, hc, h, n_sub,
                crashed, S, LS, C, LC, rec_t, rec_r, rec_x, rec_u, rec_gamma, rec_gamma_hat,
                with_gamma_hat, res, out):
    """Periods k0 .. k1-1 at the reference ``r``; ``x`` and ``u_applied`` (the plant's) and the
    controller's state buffer ``S`` are updated in place, the record rows k0.. written. Writes
    the results vector ``res`` (R_*: the next period, the plant's event and value from
    control_period, on_ground, the number of periods whose gain projection clipped, the last
    period's active and applied flags) and the last period's fused output ``out``."""
    res[:] = 0.0
    for k in range(k0, k1):
        y = x[:12] + noise[k]
        fused_step(S, LS, C, LC, y, r, u_applied, out)
        rec_t[k] = k * dt
        rec_r[k] = r
        rec_x[k] = x
        rec_u[k] = out[:4]
        rec_gamma[k] = gamma
        if with_gamma_hat:
            rec_gamma_hat[k] = out[4:8]
        res[R_CLIPPED] += out[O_CLIPPED]
        event, value, on_ground = control_period(x, out[:4], gamma, umax, u_applied,
                                                 plant_params, hc, h, n_sub, crashed)
        res[R_K] = k + 1
        res[R_ON_GROUND] = 1.0 if on_ground else 0.0
        if event != 0 or out[O_NEVENTS] != 0.0:
            res[R_EVENT] = event
            res[R_VALUE] = value
            break
    res[R_ACTIVE] = out[O_ACTIVE]
    res[R_APPLIED] = out[O_APPLIED]
