"""A fault filter that knows when it cannot learn (FDDConfig, "ground_height_m"): in ground
contact the ground holds the vehicle, which eq. 1 does not model, so gamma-hat keeps its value;
the compiled period and the numpy reference agree through a touch-down; and a motor that loses
more than the vehicle can hover on brings it down without the FDD then calling the landing a
fault on every motor."""

import numpy as np
import pytest

from qafttc_mav.afttcs.controller import TrackingController, design
from qafttc_mav.faults import Fault
from qafttc_mav.scenario import load_scenario
from qafttc_mav.sim.simulate import simulate_run
from qafttc_mav.statevec import IZ
from qafttc_mav.vehicle.plant import Plant
from reference.controller import ReferenceController


def test_on_the_ground_gamma_hat_is_kept_and_the_reference_agrees(vcfg, ccfg):
    p = vcfg.vehicle
    plant = Plant(vcfg, seed=2)
    y0 = plant.measure()
    d = design(p, ccfg, "afttcs")
    ctrl = TrackingController(p, ccfg, "afttcs", y0, d=d)
    ref = ReferenceController(p, ccfg, "afttcs", y0, d=d)
    plant.set_loe(2, 0.3)
    landed_gamma, on_ground = None, 0
    for k in range(700):
        r = np.array([0.0, 0.0, 1.0 if k < 300 else -0.5, 0.0])     # down into the ground
        y = plant.measure()
        a = ctrl.step(y, r, [plant.u_applied.copy()] if k else None)
        u, g, *_ = ref.step(y, r, [plant.u_applied.copy()] if k else None)
        assert np.abs(a.u - u).max() < 1e-9 and np.abs(a.gamma_hat - g).max() < 1e-9, k
        if y[IZ] <= ccfg.fdd.ground_height_m:
            on_ground += 1
            if landed_gamma is None:
                landed_gamma = a.gamma_hat.copy()
            assert np.array_equal(a.gamma_hat, landed_gamma), k        # not learned
            assert not ctrl.estimator.K_gamma.any()
        else:
            landed_gamma = None
        plant.step(a.u)
    assert on_ground > 100 and not plant.crashed


@pytest.mark.parametrize("loe", [0.55, 0.65, 0.7])
def test_a_fault_that_brings_the_vehicle_down_is_not_a_fault_on_every_motor(vcfg, ccfg, loe):
    """Hover at 1 m, motor 1 loses ``loe`` at 5 s: beyond 0.52 the vehicle cannot hover with yaw
    held and comes down. Before the filter knew about the ground, gamma-hat went to -0.44 ..
    -3.9 after touch-down with 53 false detections (issue "Model uncertainty as the paper
    promises")."""
    sc = load_scenario("hover")
    sc = sc.__class__(**{**sc.__dict__, "duration_s": 20.0, "reference": sc.reference.__class__(
        (0.0, 0.0, 1.0, 0.0)), "faults": (Fault(5.0, 1, loe),)})
    run = simulate_run(sc, vcfg, ccfg, "afttcs", seed=0)
    touched = run.x[:, IZ] <= 0.0
    assert touched.any(), "the vehicle came down"
    after = np.argmax(touched)
    g = run.gamma_hat[after:]
    assert np.nanmin(g) >= -0.1 and np.nanmax(g[:, 1:]) <= 0.1, (np.nanmin(g), np.nanmax(g))
    false = [e for e in run.detections if e.kind == "detect" and e.motor != 1]
    assert not false, false
