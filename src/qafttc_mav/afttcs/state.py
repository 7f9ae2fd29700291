"""The controller's buffers, declared once (layout.py): its state, its constants, the scalars and
the nominal parameters among the constants, and the output of a period.

Every kernel of afttcs/ reads these by name (``ST.gamma``, ``CT.Ad``, ``K.u0``, ``O.u``); the
Python objects (controller.py) keep views of the same slots. Which object owns which slots:

- the estimator (eq. 12-29): x_bar, gamma, Px, Pg, V, res, res_cov, K_x, K_gamma (the filter,
  with its residual, its covariance and the gains after each cycle, as filterpy keeps them),
  xa (eq. 28's estimate after the last period) and unmodelled (the FDD's model terms);
- the tracking law (eq. 30-44, 37-40, 51): xm, e1, r_shaped, ramping, K1, dhat (the RBFNN's
  Delta-hat after the last period; its weights are gamma's entries after the four faults:
  rbfnn.py);
- the fault monitor: detected, announced (per motor), common (the thrust deficit common to all
  motors, and its announcement's counter);
- the period itself: u_prev (the last command), count (periods flown, projection hits, the
  last period's adaptation and RBFNN flags, a restart of the law asked for (controller.py's
  hand-back from the relaxed hover) and whether the fault filter is held (yaw-free flight)).
"""

from __future__ import annotations

from ..layout import Slots, fields
from ..model.rigid_body import BODY

STATE = Slots("ST", "x_bar gamma Px Pg V res res_cov K_x K_gamma xa unmodelled "
                    "xm e1 r_shaped ramping K1 dhat f_model detected announced common u_prev count")
ST = STATE.ids
# count's entries
N_PERIODS, N_CLIPPED, ACTIVE, APPLIED, RESTART, HOLD_GAMMA, QUIET = range(7)

CONSTANTS = Slots("CT", "Ad Bd R q0 fdd P BtP lo hi centers cc in_idx in_scale out_idx Amd "
                        "Bmd r_step reg scal")
CT = CONSTANTS.ids

# the scalars slot (CT.scal), entry by entry
K = fields("K", "q_gamma adaptive alpha_min alpha_max u0 rate dead_zone dt n_adapt inv2b2 "
                "w_max threshold gamma_max deadband u_max limit settle hold integral rbfnn modify "
                "compensation F0 detect clear fdd ground spin_max")

# the nominal parameters of the FDD's model terms (CT.fdd; kernels.model_terms): eq. 1's body
# parameters first, as model.rigid_body.BODY lays them out, then the motors and the FDD settings
M = fields("M", BODY._fields + ("w", "kw", "fd_lo", "fd_hi", "F0", "dt", "unc", "margin", "hold",
                                "q_unmodelled", "q_missing"))

# the output of one period (period.period)
OUTPUT = Slots("O", "u gamma_hat x_abs e_norm events n_events thrust_margin dhat")
O = OUTPUT.ids


def output_layout(n_dhat: int):
    return OUTPUT.layout({"u": 4, "gamma_hat": 4, "x_abs": 16, "e_norm": 1, "events": 5,
                          "n_events": 1, "thrust_margin": 1, "dhat": n_dhat})
