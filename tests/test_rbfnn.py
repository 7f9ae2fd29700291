"""The RBFNN learns the model error (issue 20, item 2; afttcs/rbfnn.py): its weights, estimated
by the ATSKF beside gamma, converge to the paper's delta A on the rows where delta A x is
identifiable, Delta-hat follows the true model error (``uncertainty_fit_ratio``), and a nominal
vehicle leaves them near zero. Scenario 1's references, shortened to 40 s, seed 0."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from qafttc_mav.afttcs.config import load_controller_config
from qafttc_mav.analysis.metrics import false_detections, uncertainty_fit_ratio
from qafttc_mav.params import load_vehicle_config
from qafttc_mav.scenario import load_scenario
from qafttc_mav.sim.simulate import simulate_flight


def _fly(plant: str, delta_a: float, kind: str = "afttcs"):
    sc = dataclasses.replace(load_scenario("scenario1"), duration_s=40.0, plant=plant,
                             delta_a=delta_a)
    return simulate_flight(sc, load_vehicle_config(), load_controller_config(), kind, 0)


@pytest.mark.parametrize("plant,bound", [("linear", 0.3), ("nonlinear", 0.5)])
def test_the_network_learns_delta_a(plant, bound):
    fl = _fly(plant, -0.4)
    run, ctrl = fl.log, fl.ctrl
    assert not run.crashed
    fit = uncertainty_fit_ratio(run)
    rows = list(ctrl.cfg.rbfnn.output_index)
    W = dict(zip(rows, ctrl.law.W))
    print(f"RBFNN {plant}: fit {fit:.3f}, weights {np.round(ctrl.law.W, 3)}")
    assert fit <= bound
    # the tilt coupling (x'', y'' = (1 + delta_a) g theta, phi) on both plants
    assert W[1] == pytest.approx(-0.4, abs=0.05) and W[3] == pytest.approx(-0.4, abs=0.05)
    if plant == "linear":            # and the kinematics, which only the linear plant scales
        assert W[0] == pytest.approx(-0.4, abs=0.1) and W[2] == pytest.approx(-0.4, abs=0.1)
    assert false_detections(run) == 0


def test_a_nominal_vehicle_leaves_the_weights_near_zero_and_the_baseline_has_no_network():
    fl = _fly("nonlinear", 0.0)
    assert np.abs(fl.ctrl.law.W[[1, 3]]).max() < 0.05
    assert uncertainty_fit_ratio(fl.log) is not None and false_detections(fl.log) == 0
    mrac = _fly("nonlinear", -0.4, "mrac").log
    assert uncertainty_fit_ratio(mrac) is None and np.isnan(mrac.delta_hat).all()
