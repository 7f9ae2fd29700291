"""Losing a motor beyond the yaw-balanced envelope: the relaxed hover and the hand-over to it
(afttcs/relaxed_hover.py, afttcs/controller.YawFree; docs/design-choices.md, "Losing a motor:
yaw given up")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qafttc_mav.afttcs.relaxed_hover import (RelaxedHover, allocate, attitude_model,
                                             yaw_balance_limit)
from qafttc_mav.analysis.metrics import controller_metrics, reconfigured_at
from qafttc_mav.events import Detection
from qafttc_mav.faults import Fault
from qafttc_mav.mavlink.frames import fdd_event_value, fdd_text, parse_fdd_value
from qafttc_mav.model.kinematics import euler_rates_to_body, rotation
from qafttc_mav.scenario import Reference, ReferenceStep, Scenario
from qafttc_mav.sim.simulate import simulate_run
from qafttc_mav.vehicle.rigid_plant import NRB, RB, rigid_derivative
from scipy.linalg import solve_discrete_are
from scipy.signal import cont2discrete


def test_the_yaw_balanced_envelope_is_a_quarter_of_the_weight_per_motor(p):
    """1 - m g / (4 F-bar): 1 - 1.4 * 9.81 / 28.8 = 0.523 for the QBall-X4."""
    assert yaw_balance_limit(p) == pytest.approx(1 - 1.4 * 9.81 / (4 * 7.2), rel=1e-12)
    assert 0.52 < yaw_balance_limit(p) < 0.53


@pytest.mark.parametrize("total,d_roll,d_pitch,cap", [
    (13.73, 0.3, -0.2, (2.16, 7.2, 7.2, 7.2)),     # LOE 0.7 on motor 1: F1 at its capacity
    (13.73, 0.0, 0.0, (7.2, 7.2, 7.2, 7.2)),       # healthy: the four equal
    (13.73, 2.0, 0.5, (0.72, 7.2, 7.2, 7.2)),      # LOE 0.9: differences that fit
    (13.73, -5.0, 3.0, (0.72, 7.2, 7.2, 7.2)),     # too large: clipped, attitude first
    (30.0, 0.0, 0.0, (7.2, 7.2, 7.2, 7.2)),        # more than there is: the most there is
])
def test_allocation_keeps_each_motor_within_its_capacity(total, d_roll, d_pitch, cap):
    cap = np.array(cap)
    f = allocate(total, d_roll, d_pitch, cap)
    assert np.all(f >= -1e-12) and np.all(f <= cap + 1e-12)
    dp, dr = min(max(d_pitch, -cap[1]), cap[0]), min(max(d_roll, -cap[3]), cap[2])
    assert f[0] - f[1] == pytest.approx(dp, abs=1e-12)
    assert f[2] - f[3] == pytest.approx(dr, abs=1e-12)
    if total <= 2 * cap.min() * 2 and abs(d_roll) < 1 and abs(d_pitch) < 1 and cap.min() > 7:
        assert f.sum() == pytest.approx(total, abs=1e-12)
        assert f[0] + f[1] == pytest.approx(f[2] + f[3], abs=1e-12)     # no yaw torque
    if total == 30.0:
        np.testing.assert_allclose(f, cap)


def test_allocation_puts_the_least_spin_on_the_faulted_pair():
    """LOE 0.7 on motor 1: the pitch pair at motor 1's capacity (2.16 N each, balanced), the
    roll pair the rest of the lift: S_12 as close to S_34 as motor 1 allows."""
    f = allocate(13.734, 0.0, 0.0, np.array([2.16, 7.2, 7.2, 7.2]))
    np.testing.assert_allclose(f, [2.16, 2.16, (13.734 - 4.32) / 2, (13.734 - 4.32) / 2])


def test_the_attitude_model_is_the_rigid_body_linearised_about_the_spin(p, vcfg):
    """The body-rate rows of attitude_model equal a finite-difference linearisation of the
    rigid-body plant (vehicle/rigid_plant.py) about the spinning equilibrium of LOE 0.7 on
    motor 1 (level, r = -8.5 rad/s, F = 2.16, 2.16, 4.71, 4.71 N)."""
    rot = vcfg.rotor
    f = np.array([2.16, 2.16, 4.707, 4.707])
    r = p.yaw_moment_coeff_m * (2 * f[0] - 2 * f[2]) / p.drag_rotational[2]
    s0 = np.zeros(NRB)
    s0[RB.qw] = 1.0
    s0[RB.wz] = r
    s0[13:] = f
    om = np.sqrt(f / rot.thrust_coeff_nps2)
    h = rot.inertia_kgm2 * float(np.dot((-1, -1, 1, 1), om))
    A, B = attitude_model(p, r, h)
    u_eff = f / p.thrust_gain_n

    def rates(s):
        d = rigid_derivative(s, u_eff, p, rot)
        return np.array([d[RB.wx], d[RB.wy]])
    eps = 1e-6
    for col, idx in ((0, RB.wx), (1, RB.wy)):
        s = s0.copy()
        s[idx] += eps
        np.testing.assert_allclose((rates(s) - rates(s0)) / eps, A[:2, col], rtol=1e-5,
                                   atol=1e-6)
    # a thrust difference: F3 + e/2, F4 - e/2 is d_roll = e (at the motors' steady state)
    s = s0.copy()
    s[RB.f3] += eps / 2
    s[RB.f4] -= eps / 2
    np.testing.assert_allclose((rates(s) - rates(s0)) / eps, A[:2, 4], rtol=1e-4, atol=1e-4)
    s = s0.copy()
    s[RB.f1] += eps / 2
    s[RB.f2] -= eps / 2
    np.testing.assert_allclose((rates(s) - rates(s0)) / eps, A[:2, 5], rtol=1e-4, atol=1e-4)
    assert B[4, 0] == B[5, 1] == p.motor_bandwidth_radps


@pytest.mark.parametrize("r", [0.0, -3.7, -8.5, -13.3, -18.1])
def test_the_lqr_stabilises_the_spinning_attitude_and_satisfies_riccati(p, ccfg, vcfg, r):
    rh = RelaxedHover(p, ccfg.relaxed_hover, vcfg.rotor)
    K, Ad, Bd = rh.gain(r, 0.0)
    assert np.abs(np.linalg.eigvals(Ad - Bd @ K)).max() < 1.0
    P = solve_discrete_are(Ad, Bd, rh.Q, rh.R)
    resid = Ad.T @ P @ Ad - P - Ad.T @ P @ Bd @ K + rh.Q
    assert np.abs(resid).max() < 1e-8 * np.abs(P).max()
    A, B = attitude_model(p, round(r / 0.25) * 0.25, 0.0)
    Ad2, Bd2, *_ = cont2discrete((A, B, np.eye(6), np.zeros((6, 2))), p.dt_s)
    np.testing.assert_allclose(Ad, Ad2)


@pytest.mark.parametrize("motor", [0, 1, 2, 3])
@pytest.mark.parametrize("r", [-20.0, -3.0, 14.0])
def test_a_dead_motors_offset_is_an_equilibrium_of_the_spinning_attitude(p, ccfg, vcfg, motor, r):
    """With a motor dead (two motors carry 1.05 times the weight) its opposite gives Delta > 0
    more, balanced by the tilted spin axis's gyroscopic torque: A x-bar + B u-bar = 0 in the
    attitude model, the tilt within opposite_tilt_max_deg; with thrust to spare, no offset."""
    rh = RelaxedHover(p, ccfg.relaxed_hover, vcfg.rotor)
    rh.motor = motor
    h = 0.004 * np.sign(r)
    cap = np.full(4, p.thrust_max_n)
    cap[motor] = 0.01 * p.thrust_max_n
    u_bar, x_bar = rh.offset(cap, r, h)
    axis = 0 if motor >= 2 else 1                    # d_roll (F3 - F4) or d_pitch (F1 - F2)
    d = u_bar[axis] if motor % 2 == 1 else -u_bar[axis]
    assert d > 0.05 and u_bar[1 - axis] == 0.0       # the opposite motor gives more
    A, B = attitude_model(p, r, h)
    np.testing.assert_allclose(A @ x_bar + B @ u_bar, 0.0, atol=1e-12)
    tilt = math.hypot(x_bar[2], x_bar[3])
    assert tilt <= math.tan(math.radians(ccfg.relaxed_hover.opposite_tilt_max_deg)) + 1e-12
    half = cap.copy()
    half[motor] = 0.5 * p.thrust_max_n               # LOE 0.5: 1.5 x the weight balanced
    assert not np.any(rh.offset(half, r, h)[0])
    assert not np.any(rh.offset(cap, 0.5, h)[0])     # no spin, no tilted equilibrium


def test_rotation_and_body_rates_are_eq1s_zyx_convention():
    R = rotation(0.1, -0.2, 2.5)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # pure yaw rate on a level vehicle is body r
    np.testing.assert_allclose(euler_rates_to_body(0.0, 0.0, 0.0, 0.0, 3.0), (0.0, 0.0, 3.0))
    # a roll rate at zero attitude is body p
    np.testing.assert_allclose(euler_rates_to_body(0.0, 0.0, 1.0, 0.0, 0.0), (1.0, 0.0, 0.0))


def _loss_flight(vcfg, ccfg, plant, motor, loe, onset=2.0, duration=14.0, kind="afttcs",
                 steps=(ReferenceStep(t_s=8.0, x=0.8, y=-0.4),)):
    sc = Scenario(name="loss", description="", duration_s=duration, plant=plant, delta_a=0.0,
                  initial_position_m=(0.0, 0.0, 1.5),
                  reference=Reference((0.0, 0.0, 1.5, 0.0), steps),
                  faults=(Fault(onset, motor, loe),))
    return simulate_run(sc, vcfg, ccfg, kind, seed=0)


@pytest.mark.parametrize("motor,loe", [(1, 0.7), (4, 0.8)])
def test_a_motor_loss_beyond_the_envelope_hands_over_and_the_vehicle_keeps_position(
        vcfg, ccfg, motor, loe):
    """Rigid body, LOE 0.7 / 0.8 in hover at 1.5 m from 2 s, a 0.9 m move at 8 s: afttcs hands
    over within 0.3 s (measured 0.14-0.16 s), spins (8.5 / 13.3 rad/s) and holds; it settles
    on the new set-point (measured final error <= 0.01 m) without a false detection."""
    run = _loss_flight(vcfg, ccfg, "rigid_body", motor, loe)
    assert not run.crashed
    t = reconfigured_at(run)
    assert t is not None and 2.0 <= t <= 2.3
    assert [(e.motor, e.kind) for e in run.detections if e.kind.startswith("yaw")] == \
        [(motor, "yaw_free")]
    m = controller_metrics(run, None)
    assert m["final_error_m"] < 0.05
    assert m["false_detections"] == 0
    k = np.searchsorted(run.t, 7.0)
    assert np.abs(run.x[k:, 11]).min() > 5.0                      # spinning: yaw given up
    hold = np.linalg.norm(run.x[np.searchsorted(run.t, 4.0):k][:, [0, 2, 4]] - (0, 0, 1.5),
                          axis=1)
    assert hold.max() < 0.5


def test_inside_the_envelope_there_is_no_hand_over(vcfg, ccfg):
    """LOE 0.5 (the capacity 3.6 N above the 3.43 N a quarter of the weight needs)."""
    run = _loss_flight(vcfg, ccfg, "rigid_body", 2, 0.5, duration=10.0)
    assert not run.crashed and reconfigured_at(run) is None


@pytest.mark.parametrize("plant,kind", [("nonlinear", "afttcs"), ("rigid_body", "mrac")])
def test_no_hand_over_without_a_rigid_body_or_without_an_fdd(vcfg, ccfg, plant, kind):
    """Eq. 1's plant has no gyroscopic terms (the relaxed hover is not flown there), and mrac has
    no FDD to see the loss."""
    run = _loss_flight(vcfg, ccfg, plant, 1, 0.7, duration=4.0, kind=kind)
    assert reconfigured_at(run) is None


@pytest.mark.parametrize("ev", [Detection(3, "yaw_free", 0.7123), Detection(1, "yaw_held", 0.05)])
def test_the_hand_over_events_go_to_the_wire_and_back(ev):
    name, value = fdd_event_value(ev)
    back = parse_fdd_value(name, value, 12_340)
    assert (back.motor, back.kind, back.t_s) == (ev.motor, ev.kind, 12.34)
    assert back.gamma_hat == pytest.approx(ev.gamma_hat, abs=1e-12)
    text = fdd_text(ev, 1234.567)
    assert len(text) <= 50 and f"motor {ev.motor}" in text
    assert ("yaw given up" in text) == (ev.kind == "yaw_free")


def test_a_hostile_hand_over_value_is_dropped():
    assert parse_fdd_value("FDD_YAW2", 1.5, 0) is None
    assert parse_fdd_value("FDD_YAW2", -3.0, 0) is None
    assert parse_fdd_value("FDD_YAW2", math.nan, 0) is None


def test_when_the_fault_clears_it_brakes_the_spin_and_hands_back(vcfg, ccfg):
    """LOE 0.7 on motor 1 from 2 s, cleared at 8 s: the learned capacity comes back above the
    release, the relaxed hover brakes the spin, the tracking law takes over (measured: 1.6 s
    after the repair) and holds; yaw is flown again."""
    sc = Scenario(name="back", description="", duration_s=16.0, plant="rigid_body", delta_a=0.0,
                  initial_position_m=(0.0, 0.0, 1.5),
                  reference=Reference((0.0, 0.0, 1.5, 0.0), ()),
                  faults=(Fault(2.0, 1, 0.7), Fault(8.0, 1, 0.0)))
    run = simulate_run(sc, vcfg, ccfg, "afttcs", seed=0)
    assert not run.crashed
    yaw = [(e.kind, e.t_s) for e in run.detections if e.kind.startswith("yaw")]
    assert [k for k, _ in yaw] == ["yaw_free", "yaw_held"], yaw
    assert 8.0 < yaw[1][1] < 11.0
    k = np.searchsorted(run.t, yaw[1][1] + 3.0)
    assert np.abs(run.x[k:, 11]).max() < 0.6     # no longer spinning: back to psi 0 at 0.5 rad/s
    assert controller_metrics(run, None)["final_error_m"] < 0.05
