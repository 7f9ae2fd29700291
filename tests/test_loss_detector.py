"""The sudden-loss test on the body rates (afttcs/loss_detector.py): the rigid-body plant at its
hover trim, open loop, the rates measured with the configured noise (seeded); a motor stopped,
one at LOE 0.5, none; and the flights it hands over in."""

from __future__ import annotations

import numpy as np
import pytest

from qafttc_mav.afttcs.controller import YawFree
from qafttc_mav.afttcs.loss_detector import GAMMAS, LossDetector
from qafttc_mav.analysis.metrics import reconfigured_at
from qafttc_mav.faults import Fault
from qafttc_mav.model.kinematics import euler_rates_to_body
from qafttc_mav.scenario import Reference, Scenario
from qafttc_mav.sim.simulate import simulate_run
from qafttc_mav.statevec import VehicleState
from qafttc_mav.vehicle.plant import Plant


def _open_loop(vcfg, ccfg, motor, loe, before=60, after=20, seed=0):
    """The detector's verdicts and statistics, period by period, on the rigid body at its hover
    trim; ``motor`` at ``loe`` from period ``before``."""
    p = vcfg.vehicle
    plant = Plant(vcfg, kind="rigid_body", seed=seed,
                  initial=VehicleState.hover((0.0, 0.0, 1.5), p.hover_thrust_n))
    det = YawFree(p, ccfg, vcfg.rotor).detector
    exact = LossDetector(p, vcfg.rotor, det.sigma2 ** 0.5, det.W, -np.inf, 1.0 - 3.26 / 7.2)
    u = np.full(4, p.hover_input)
    noise = plant.noise(before + after + 1)
    out = []
    for k in range(before + after):
        if k == before and motor:
            plant.set_loe(motor, loe)
        y = plant.measured(noise[k])
        om = euler_rates_to_body(y[6], y[8], y[7], y[9], y[11])
        args = (om, u if k else None, np.zeros(4), plant.thrust_n)
        exact.update(*args)                  # every hypothesis evaluated: the statistic itself
        out.append((det.update(*args), exact.statistic if k else 0.0))
        plant.step(u)
    return out


def test_a_stopped_motor_is_read_within_three_periods(vcfg, ccfg):
    """Motor 3 stopped: within three measured periods the detector names it, a loss >= 0.9 and
    the thrust it has left (the motor spins down at eq. 6's 30 N/s: 3.43 N less 0.6 N a
    period)."""
    out = _open_loop(vcfg, ccfg, 3, 1.0)
    assert all(v is None for v, _ in out[:61])          # up to the first faulted measurement
    hit = next(k for k, (v, _) in enumerate(out) if v is not None)
    assert hit <= 63
    motor, loss, thrust = out[hit][0]
    assert motor == 2 and loss >= 0.9
    assert thrust == pytest.approx(3.43 - 0.6 * (hit - 60), abs=0.15)


@pytest.mark.parametrize("motor,loe", [(0, 0.0), (1, 0.5), (4, 0.3)])
def test_no_loss_or_one_inside_the_envelope_is_not_read_as_beyond_it(vcfg, ccfg, motor, loe):
    """No fault, LOE 0.5 (the capacity 3.6 N still above a quarter of the weight) and 0.3: the
    statistic stays far below the threshold (measured here at most 3.2; 8.5 at LOE 0.5 in
    flight). 20 periods: open loop, LOE 0.5 tips the vehicle over in 28."""
    out = _open_loop(vcfg, ccfg, motor, loe, after=20)
    assert all(v is None for v, _ in out)
    assert max(s for _, s in out) < ccfg.relaxed_hover.loss_threshold / 2


def test_an_unknown_input_starts_the_window_again(vcfg, ccfg):
    p = vcfg.vehicle
    det = LossDetector(p, vcfg.rotor, (0.01, 0.01), 8, 25.0, 0.55)
    u, g, F = np.full(4, p.hover_input), np.zeros(4), np.full(4, p.hover_thrust_n)
    for _ in range(5):
        det.update(np.zeros(3), u, g, F)
    assert det.n == 4
    det.update(np.zeros(3), None, g, F)
    assert det.n == 0 and GAMMAS[0] == 0.0 and GAMMAS[-1] == 1.0


@pytest.mark.parametrize("motor", [2, 4])
def test_a_stopped_motor_hands_over_at_once(vcfg, ccfg, motor):
    """A flight: the motor stops in hover at 1.5 m (2 s); the hand-over comes within 0.06 s
    (three periods; the ATSKF alone took 0.10-0.12 s and the vehicle was lost) and the vehicle
    is not lost."""
    sc = Scenario(name="dead", description="", duration_s=6.0, plant="rigid_body", delta_a=0.0,
                  initial_position_m=(0.0, 0.0, 1.5), reference=Reference((0.0, 0.0, 1.5, 0.0), ()),
                  faults=(Fault(2.0, motor, 1.0),))
    run = simulate_run(sc, vcfg, ccfg, "afttcs", seed=0)
    t = reconfigured_at(run)
    assert t is not None and t - 2.0 <= 0.06 + 1e-9
    ev = next(e for e in run.detections if e.kind == "yaw_free")
    assert ev.motor == motor and ev.gamma_hat >= 0.9
    assert not run.crashed
