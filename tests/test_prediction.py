"""The inputs a controller predicts for the periods after its command (packetized predictive
control, frames.encode_plan), and how a real-time SITL flies on them."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from qafttc_mav.afttcs.controller import TrackingController, design
from qafttc_mav.mavlink.frames import PREDICTED_BLOCKS, encode_plan, predicted_count
from qafttc_mav.mavlink.link import LinkCounters
from qafttc_mav.sitl.offboard import Offboard
from qafttc_mav.vehicle.plant import Plant
from pymavlink.dialects.v20 import common as mavlink2


def _flight(vcfg, ccfg, kind, steps, predict_every=0, seed=3, delta_a=-0.2, fault_at=300,
            yaw=lambda k: 1.0 * (k > 200)):
    """A flight with an x step, a z step, a yaw turn and a fault; with ``predict_every``, the
    controller's predictions are asked for after every such step. Returns (commands,
    predictions, ctrl)."""
    p = vcfg.vehicle
    plant = Plant(vcfg, delta_a=delta_a, seed=seed)
    ctrl = TrackingController(p, ccfg, kind, plant.measure(), d=design(p, ccfg, kind))
    us, preds = [], []
    for k in range(steps):
        if k == fault_at:
            plant.set_loe(2, 0.3)
        r = np.array([1.0 * (k > 50), 0.0, 1.0 + 0.5 * (k > 150), yaw(k)])
        info = ctrl.step(plant.measure(), r, [plant.u_applied.copy()] if k else None)
        us.append(info.u.copy())
        if predict_every and k % predict_every == 0:
            preds.append((k, ctrl.predicted_inputs(info.u, r, 3)))
        plant.step(info.u)
    return np.array(us), preds, ctrl


@pytest.mark.parametrize("kind", ["afttcs", "mrac"])
def test_predicting_changes_nothing_of_the_controller(vcfg, ccfg, kind):
    """Asked for every period, the predictions leave the flight bit for bit as it was."""
    plain, _, c1 = _flight(vcfg, ccfg, kind, 450)
    asked, preds, c2 = _flight(vcfg, ccfg, kind, 450, predict_every=1)
    assert np.array_equal(plain, asked)
    assert np.array_equal(c1.state.data, c2.state.data)       # every slot of the state
    umax = vcfg.vehicle.pwm_input_max
    for _, blocks in preds:
        assert len(blocks) == 3
        for u in blocks:
            assert u.shape == (4,) and np.all(np.isfinite(u)) and np.all((0 <= u) & (u <= umax))


def _yaw_through_pi(k: int) -> float:
    return 0.0 if k <= 200 else 3.0 if k <= 330 else -3.0     # -3.0: the short way, through pi


def test_on_the_nominal_model_the_prediction_is_closer_to_the_next_commands_than_holding(
        vcfg, ccfg):
    """Without noise or uncertainty (where the filter's model is the plant's), through an x
    step, a z step, a yaw turn to 3 rad and on through +/-pi to -3 rad, and a 30 % fault on
    motor 2: the input predicted for period k+j is nearer the command the controller really
    gives at k+j than the command of period k that a vehicle would otherwise hold. Not in the
    0.6 s after the fault's onset, while gamma-hat moves (there the prediction is 1.5-1.7 times
    holding's error: it keeps gamma-hat)."""
    quiet = replace(vcfg, noise=replace(vcfg.noise, position_m=0.0, velocity_mps=0.0,
                                        attitude_rad=0.0, rate_radps=0.0))
    us, preds, _ = _flight(quiet, ccfg, "afttcs", 600, predict_every=1, delta_a=0.0,
                           fault_at=450, yaw=_yaw_through_pi)
    for lo, hi in ((0, 450), (480, 600)):
        err_pred, err_hold = np.zeros(3), np.zeros(3)
        for k, blocks in preds:
            for j, u in enumerate(blocks, start=1):
                if lo <= k and k + j < hi:
                    err_pred[j - 1] += np.abs(u - us[k + j]).sum()
                    err_hold[j - 1] += np.abs(us[k] - us[k + j]).sum()
        # measured: 0.05-0.10 of holding's error for j = 1..3 before the fault, 0.16 after its
        # transient (with the default noise about 0.9: the next state's noise is what neither
        # can predict)
        assert np.all(err_pred < 0.5 * err_hold), (lo, hi, err_pred, err_hold)


def _plan_vehicle(k, command_step, plan):
    return SimpleNamespace(k=k, command_step=command_step, plan=plan, held=0)


def test_a_real_time_vehicle_flies_the_block_of_its_period_then_holds_the_last():
    plan = [np.full(4, float(j)) for j in range(4)]      # block j = j
    for k, want, held in ((10, 1.0, 0),                  # the answer to the previous state
                          (11, 2.0, 0), (12, 3.0, 0),    # its answers lost: the predictions
                          (13, 3.0, 1), (20, 3.0, 1)):   # past them: the last one is held
        v = _plan_vehicle(k, 9, plan)
        assert np.array_equal(Offboard.planned_input(v), np.full(4, want)), k
        assert v.held == held, k
    # a command without predictions (another companion) is held, as before
    v = _plan_vehicle(12, 9, plan[:1])
    assert np.array_equal(Offboard.planned_input(v), plan[0]) and v.held == 1
    v = _plan_vehicle(10, 9, plan[:1])
    assert np.array_equal(Offboard.planned_input(v), plan[0]) and v.held == 0



def test_the_companion_option_matches_the_wire_format():
    from qafttc_mav.cli import build_parser
    from qafttc_mav.mavlink.frames import PREDICTED_BLOCKS
    args = build_parser().parse_args(["companion", "--predict", str(PREDICTED_BLOCKS)])
    assert args.predict == PREDICTED_BLOCKS
    with pytest.raises(SystemExit):
        build_parser().parse_args(["companion", "--predict", str(PREDICTED_BLOCKS + 1)])
    # 4 inputs a period: the command and its predictions fill HIL_ACTUATOR_CONTROLS' 16
    assert 4 * (1 + PREDICTED_BLOCKS) == 16


# ------------------------------------------------------------------ a lossy real-time link
def _lossy_hover(vcfg, ccfg, drops_seed: int, loss: float, predict: bool, flight_s: float):
    """The real-time loop of tests/test_e2e_lossy.py in one process, deterministic: at tick k
    the SITL measures state k, which is lost with probability ``loss``; the companion answers a
    state it gets, and the answer is lost with the same probability; a delivered answer to
    state k is first flown at tick k+1 (one period of transport), through the SITL's own
    :meth:`Offboard.planned_input`. Returns (crashed, max deviation from the hover point)."""
    from collections import deque
    from qafttc_mav.statevec import VehicleState
    p = vcfg.vehicle
    plant = Plant(vcfg, seed=0, initial=VehicleState.hover((0.0, 0.0, 1.0), p.hover_thrust_n))
    ab = np.random.default_rng([drops_seed, 1])
    ba = np.random.default_rng([drops_seed, 2])
    r = np.array([0.0, 0.0, 1.0, 0.0])
    applied = deque(maxlen=8)                  # ACTUATOR_OUTPUT_STATUS: the last 8 periods
    sitl = SimpleNamespace(k=0, command_step=-1, plan=[np.full(4, p.hover_input)], held=0)
    ctrl, last, arrived, dev = None, None, None, 0.0
    for k in range(int(flight_s / p.dt_s)):
        sitl.k = k
        if arrived is not None:                # the answer to the previous state
            sitl.command_step, sitl.plan = arrived
            arrived = None
        y = plant.measure()
        if ab.random() >= loss:
            if ctrl is None:
                ctrl = TrackingController(p, ccfg, "afttcs", y, d=design(p, ccfg, "afttcs"))
                periods = None
            else:
                gap = min(k - last, len(applied))
                periods = [a.copy() for a in list(applied)[len(applied) - gap:]]
            last = k
            info = ctrl.step(y, r, periods)
            plan = [info.u] + (ctrl.predicted_inputs(info.u, r, 3) if predict else [])
            if ba.random() >= loss:
                arrived = (k, plan)
        plant.step(Offboard.planned_input(sitl))
        applied.append(plant.u_applied.copy())
        if plant.crashed:
            return True, dev
        if k * p.dt_s >= 2.0:
            dev = max(dev, float(np.linalg.norm(plant.x[[0, 2, 4]] - r[:3])))
    return False, dev


def test_over_40pct_loss_each_way_predictions_fly_the_drop_patterns_that_holding_crashes(
        vcfg, ccfg):
    """Two of the 6 drop patterns (of 200, 30 s each) that crashed the hover while the vehicle
    held its last command: each crashes again that way, and stays within 0.1 m on the
    companion's predictions (measured: 0 of the 200 crashed, deviation p95 0.07 m, max 0.11)."""
    for seed, flight_s in ((113, 30.0), (70, 30.0)):
        assert _lossy_hover(vcfg, ccfg, seed, 0.4, predict=False, flight_s=flight_s)[0], seed
        crashed, dev = _lossy_hover(vcfg, ccfg, seed, 0.4, predict=True, flight_s=flight_s)
        assert not crashed and dev < 0.1, (seed, dev)


# ------------------------------------------------------------------ the wire, both ends
def _bare_sitl(k: int, umax: float):
    """The vehicle's offboard side with only what on_controls reads (no sockets, no plant)."""
    quiet = SimpleNamespace(warning=lambda *a, **kw: None)
    return Offboard(None, SimpleNamespace(k=k, dt_us=20_000), 1, lockstep=False, speed=1.0,
                    quiet=quiet)


def _frame(blocks, umax, t_us, lockstep=False):
    """A companion's answer as a real MAVLink 2 frame, packed and parsed by pymavlink."""
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    controls, flags = encode_plan(blocks, umax)
    msg = tx.hil_actuator_controls_encode(t_us, controls, mavlink2.MAV_MODE_FLAG_SAFETY_ARMED,
                                          flags | int(lockstep))
    rx = mavlink2.MAVLink(None)
    return rx.parse_char(msg.pack(tx))


@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_a_plan_goes_over_the_wire_entry_for_entry(vcfg, ccfg, n):
    """The companion's command and n predictions, through pymavlink, become the SITL's plan in
    order (float32 on the wire); past them the vehicle holds the last, never a padding zero."""
    umax = vcfg.vehicle.pwm_input_max
    _, preds, ctrl = _flight(vcfg, ccfg, "afttcs", 320, predict_every=1)
    k, blocks = preds[-1]
    u = ctrl.u_prev.copy()
    plan = [u] + blocks[:n]
    msg = _frame(plan, umax, k * 20_000, lockstep=True)
    assert predicted_count(msg.flags) == n and msg.flags & 1
    s = _bare_sitl(k + 1, umax)
    s.on_controls(SimpleNamespace(counters=LinkCounters()), msg, umax)
    assert len(s.plan) == 1 + n
    for got, want in zip(s.plan, plan):
        assert np.allclose(got, want, rtol=0, atol=1e-7 * umax), (got, want)
    for tick in range(k + 1, k + 6):        # entry j at tick k+j, then the last one held
        s.clock.k = tick
        assert np.array_equal(s.planned_input(), s.plan[min(tick - k, n)])
    with pytest.raises(ValueError):
        encode_plan([u] * (PREDICTED_BLOCKS + 2), umax)


def test_the_sitl_ignores_bad_predictions_and_stale_or_future_commands(vcfg):
    umax = vcfg.vehicle.pwm_input_max
    good = [np.full(4, 0.5 * umax)] * 4
    s = _bare_sitl(100, umax)
    link = SimpleNamespace(counters=LinkCounters())
    for bad in (np.nan, np.inf, -np.inf):
        msg = _frame(good, umax, 99 * 20_000)
        msg.controls = list(msg.controls[:9]) + [bad] + list(msg.controls[10:])
        s.on_controls(link, msg, umax)
        assert len(s.plan) == 1 and np.all(np.isfinite(s.plan[0])), bad   # the command alone
    assert link.counters.by_reason["non-finite predicted controls"] == 3
    msg = _frame(good, umax, 99 * 20_000)
    msg.controls = list(msg.controls[:15]) + [1e30]
    s.on_controls(link, msg, umax)
    assert s.plan[3][3] == umax and link.counters.by_reason[
        "predicted controls out of [0, 1] (clamped)"] == 1
    # an older answer that arrives late leaves the newer plan; one for a state not sent yet too
    s.on_controls(link, _frame([np.full(4, 0.1 * umax)] * 4, umax, 97 * 20_000), umax)
    s.on_controls(link, _frame([np.full(4, 0.2 * umax)] * 4, umax, 2 ** 40), umax)
    assert s.command_step == 99 and s.plan[1][0] == 0.5 * umax
    assert link.counters.by_reason["stale command"] == 1
    assert link.counters.by_reason["command ahead of the vehicle"] == 1
    assert link.counters.by_reason.get("other", 0) == 0
