"""Eq. 30's integral (afttcs/kernels.integrate): it removes a steady offset of any size, and it
waits until every axis's reference model has settled for ``integral_hold_s``, so the vehicle's
own transient after a step (a height dip while it brakes a horizontal move) is not taken in."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from qafttc_mav.afttcs.controller import TrackingController, design, load_controller_config
from qafttc_mav.afttcs.state import QUIET
from qafttc_mav.analysis.metrics import controller_metrics
from qafttc_mav.params import load_vehicle_config
from qafttc_mav.scenario import load_scenario
from qafttc_mav.sim.simulate import simulate_run
from qafttc_mav.statevec import VehicleState
from qafttc_mav.vehicle.plant import Plant

PAYLOAD = """name: payload_hover
description: hover with a payload (mass x1.3, thrust gain x0.9), then one x step
duration_s: {duration}
plant: nonlinear
uncertainty: {{mass_scale: 1.3, thrust_gain_scale: 0.9}}
initial_position_m: [0.0, 0.0, 1.0]
reference:
  initial: [0.0, 0.0, 1.0, 0.0]
  steps:
    - {{t_s: 4.0, x: 1.0}}
faults: []
"""


@pytest.fixture(scope="module")
def configs():
    return load_vehicle_config(), load_controller_config()


def _scenario(tmp_path, duration):
    path = tmp_path / "payload_hover.yaml"
    path.write_text(PAYLOAD.format(duration=duration))
    return load_scenario(path)


def test_the_integral_removes_a_payload_offset_that_the_proportional_loop_keeps(tmp_path,
                                                                               configs):
    vcfg, ccfg = configs
    sc = _scenario(tmp_path, 20.0)
    final = {kind: controller_metrics(simulate_run(sc, vcfg, ccfg, kind, seed=0), None)
             ["final_error_m"] for kind in ("afttcs-no-compensation", "mrac")}
    assert final["mrac"] > 0.1                           # 0.3 m low without the integral
    assert final["afttcs-no-compensation"] < 0.02       # the integral alone removes it


def _fly_e1(sc, vcfg, ccfg, n):
    """The height integral e1_z after each of ``n`` periods (afttcs-no-compensation)."""
    p = vcfg.vehicle
    plant = Plant(vcfg, uncertainty=sc.truth, kind=sc.plant, seed=0,
                  initial=VehicleState.hover(sc.initial_position_m, p.hover_thrust_n))
    noise = plant.noise(n)
    kind = "afttcs-no-compensation"
    d = design(p, ccfg, kind)
    ctrl, out = None, np.empty(n)
    for k in range(n):
        y = plant.measured(noise[k])
        if ctrl is None:
            ctrl = TrackingController(p, ccfg, kind, y, d=d, rotor=vcfg.rotor)
        r = np.asarray(sc.reference_at(k * p.dt_s), dtype=float)
        info = ctrl.step(y, r, [plant.u_applied] if k else None)
        out[k] = ctrl.state.view("e1")[2]
        plant.step(info.u)
    return out


def test_the_integral_waits_until_every_axis_has_settled_for_the_hold(tmp_path, configs):
    vcfg, ccfg = configs
    dt = vcfg.vehicle.dt_s
    sc = _scenario(tmp_path, 10.0)
    hold = ccfg.integral_hold_s
    assert hold == pytest.approx(2.0)
    e1 = _fly_e1(sc, vcfg, ccfg, int(10.0 / dt))
    # nothing in the first `hold` seconds (the model starts settled at the vehicle) ...
    assert np.all(e1[: int(hold / dt) - 1] == 0.0)
    # ... then the payload's height offset is integrated while the vehicle hovers
    assert e1[int(4.0 / dt) - 1] > 0.05
    # the x step at 4 s: the model ramps for 1 s and settles; e1_z is held for `hold` after it
    held = e1[int(4.0 / dt): int((5.0 + hold) / dt)]
    assert np.all(held == held[0])
    assert e1[-1] != held[0]
    # without the hold the same flight integrates during the move's last part
    free = _fly_e1(sc, vcfg, dataclasses.replace(ccfg, integral_hold_s=0.0), int(10.0 / dt))
    moving = free[int(5.2 / dt): int((5.0 + hold) / dt)]
    assert not np.all(moving == moving[0])


def test_a_law_restarted_after_yaw_free_flight_waits_the_hold_again(configs):
    """The tracking law restarts at the vehicle after a hand-back (no integral); its integral's
    hold starts again too, so the vehicle's transient out of the relaxed hover is not taken in."""
    vcfg, ccfg = configs
    p = vcfg.vehicle
    y = VehicleState.hover((0.0, 0.0, 1.5), p.hover_thrust_n).to_array()[:12]
    ctrl = TrackingController(p, ccfg, "afttcs", y, rotor=vcfg.rotor)
    for _ in range(int(3.0 / p.dt_s)):                   # 3 s at rest: past the hold
        ctrl.step(y, np.array([0.0, 0.0, 1.5, 0.0]), None)
    count = ctrl.state.view("count")
    assert count[QUIET] * p.dt_s >= ccfg.integral_hold_s
    ctrl._restart_law(y)
    assert count[QUIET] == 0.0 and np.all(ctrl.state.view("e1") == 0.0)
