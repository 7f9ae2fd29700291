"""Closed-form checks of the truth model: eq. 1-2 (rigid body, allocation), eq. 5-6 (motors),
eq. 8 (LOE), ground contact and crash detection."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from qafttc_mav.statevec import IF, IX, IY, IZ, IZD, NA, NP, VehicleState
from qafttc_mav.vehicle.dynamics import (allocation, motor_thrust_rate, rigid_body_accel, rk4_step,
                                         state_derivative)
from qafttc_mav.vehicle.plant import Plant


# the plants with eq. 1's physical parameters: the same motors, faults, contact and crash rules
PHYSICAL = ["nonlinear", "rigid_body"]


def _replace_vehicle(cfg, **kw):
    return dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle, **kw))


# -- state vector ------------------------------------------------------------------------------

def test_vehicle_state_round_trip():
    rng = np.random.default_rng(0)
    a = rng.standard_normal(NA)
    s = VehicleState.from_array(a)
    np.testing.assert_array_equal(s.to_array(), a)
    # named fields land on the documented slots (z is index 4, thrusts 12..15)
    assert s.position_m[2] == a[IZ]
    assert s.thrust_n == tuple(a[IF])


# -- allocation, eq. 2 -------------------------------------------------------------------------

def test_allocation_eq2(p):
    u1, u2, u3, u4 = allocation(1.0, 2.0, 3.0, 5.0, p)
    assert u1 == pytest.approx(11.0, abs=1e-12)
    assert u2 == pytest.approx(p.arm_length_m * (3.0 - 5.0), abs=1e-12)   # roll: F3 - F4
    assert u3 == pytest.approx(p.arm_length_m * (1.0 - 2.0), abs=1e-12)   # pitch: F1 - F2
    assert u4 == pytest.approx(p.yaw_moment_coeff_m * (1 + 2 - 3 - 5), abs=1e-12)


# -- hover trim --------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["nonlinear", "linear", "rigid_body"])
def test_hover_trim_keeps_vehicle_still(quiet_cfg, p, kind):
    plant = Plant(quiet_cfg, kind=kind, initial=VehicleState.hover((0.3, -0.2, 1.0), p.hover_thrust_n))
    x0 = plant.x.copy()
    for _ in range(int(round(2.0 / p.dt_s))):
        plant.step(np.full(4, p.hover_input))
    # F = K u0 = m g / 4 per motor: the sum is m g up to rounding (1e-9 N is ~1e6 ulp of 13.7 N)
    assert plant.thrust_n.sum() == pytest.approx(p.mass_kg * p.gravity_mps2, abs=1e-9)
    # net force is zero up to rounding, so over 2 s the position moves by ~1e-15 m
    assert np.max(np.abs(plant.x[[IX, IY, IZ]] - x0[[IX, IY, IZ]])) < 1e-9
    assert np.max(np.abs(plant.x[:NP] - x0[:NP])) < 1e-9
    assert not plant.crashed


def test_rigid_body_accel_zero_at_hover(p):
    x = VehicleState.hover((0, 0, 1), p.hover_thrust_n).to_array()
    np.testing.assert_allclose(rigid_body_accel(x, p), 0.0, atol=1e-12)


# -- free fall ---------------------------------------------------------------------------------

def test_free_fall_without_drag_is_g_t2_over_2(quiet_cfg, p):
    cfg = _replace_vehicle(quiet_cfg, drag_translational_nspm=(0.0, 0.0, 0.0))
    plant = Plant(cfg, initial=VehicleState.hover((0, 0, 10.0), 0.0))
    for _ in range(int(round(1.0 / p.dt_s))):
        plant.step(np.zeros(4))
    assert plant.t == pytest.approx(1.0, abs=1e-12)
    # RK4 integrates a quadratic exactly: only rounding remains
    assert 10.0 - plant.x[IZ] == pytest.approx(0.5 * p.gravity_mps2 * 1.0 ** 2, abs=1e-6)
    assert plant.x[IZD] == pytest.approx(-p.gravity_mps2, abs=1e-6)


@pytest.mark.parametrize("kind", PHYSICAL)
def test_free_fall_with_linear_drag_matches_closed_form(quiet_cfg, p, kind):
    plant = Plant(quiet_cfg, kind=kind, initial=VehicleState.hover((0, 0, 10.0), 0.0))
    for _ in range(int(round(1.0 / p.dt_s))):
        plant.step(np.zeros(4))
    g, m, k = p.gravity_mps2, p.mass_kg, p.drag_translational_nspm[2]
    t = 1.0
    drop_exact = g * m / k * (t - m / k * (1.0 - math.exp(-k * t / m)))
    drop = 10.0 - plant.x[IZ]
    # RK4 at 5 ms on an exponential with rate k/m ~ 0.009/s: global error ~1e-15, 1e-9 is margin
    assert drop == pytest.approx(drop_exact, abs=1e-9)
    # the drag effect is small (Assumption 1): below g t^2/2, by less than (k/m) g t^3/6 + 1 mm
    free = 0.5 * g * t ** 2
    assert drop < free
    assert free - drop < k / m * g * t ** 3 / 6.0 + 1e-3


@pytest.mark.parametrize("kind", PHYSICAL)
def test_thrust_decays_no_faster_than_rate_limit(quiet_cfg, p, kind):
    plant = Plant(quiet_cfg, kind=kind, initial=VehicleState.hover((0, 0, 50.0), p.hover_thrust_n))
    F0 = p.hover_thrust_n
    prev = plant.thrust_n
    rates = []
    for _ in range(50):
        plant.step(np.zeros(4))
        F = plant.thrust_n
        rates.append((F - prev) / p.dt_s)
        # never below the line of the fastest allowed decay (1e-9: rounding)
        assert np.all(F >= F0 + p.thrust_rate_min_nps * plant.t - 1e-9)
        assert np.all(F >= 0.0)
        prev = F
    rates = np.array(rates)
    assert rates.min() >= p.thrust_rate_min_nps - 1e-9
    # the unconstrained decay -omega F0 = -51 N/s is faster than the limit: the limit is active at
    # first (F0 - 30 t stays above 2 N = 30/omega over the first 20 ms, so the rate is exactly -30)
    assert -p.motor_bandwidth_radps * F0 < p.thrust_rate_min_nps
    np.testing.assert_allclose(rates[0], p.thrust_rate_min_nps, atol=1e-9)
    # and the thrust does decay to (nearly) zero within 1 s: first-order tail exp(-15 t)
    assert np.all(plant.thrust_n < 1e-3)


# -- motors, eq. 5-6 ---------------------------------------------------------------------------

def test_motor_step_reaches_63_percent_at_one_time_constant(p):
    K, w = p.thrust_gain_n, p.motor_bandwidth_radps
    u = 0.01
    # stays inside the rate limits: initial rate K w u = 18 N/s < 40 N/s
    assert K * w * u < p.thrust_rate_max_nps
    n = 50
    h = 1.0 / w / n
    F = 0.0
    for _ in range(n):
        F = rk4_step(lambda t, f: motor_thrust_rate(f, u, p), 0.0, F, h)
    # RK4 with w h = 0.02: global relative error ~ (w h)^4 / 120 ~ 1e-9; 1e-8 is the bound
    assert F / (K * u) == pytest.approx(1.0 - math.exp(-1.0), abs=1e-8)


@pytest.mark.parametrize("kind", PHYSICAL)
def test_plant_motor_step_follows_first_order_response(quiet_cfg, p, kind):
    K, w = p.thrust_gain_n, p.motor_bandwidth_radps
    du = 0.01
    plant = Plant(quiet_cfg, kind=kind, initial=VehicleState.hover((0, 0, 100.0), p.hover_thrust_n))
    for _ in range(50):
        plant.step(np.full(4, p.hover_input + du))
        expected = p.hover_thrust_n + K * du * (1.0 - math.exp(-w * plant.t))
        # RK4 at 5 ms (w h = 0.075): local error ~ (w h)^5/120 * K du ~ 2e-8 N, so 1e-6 N overall
        np.testing.assert_allclose(plant.thrust_n, expected, atol=1e-6)


def test_motor_thrust_rate_limits(p):
    big = 10.0 * p.pwm_input_max
    assert motor_thrust_rate(0.0, big, p) == p.thrust_rate_max_nps           # spin-up limit
    assert motor_thrust_rate(p.thrust_max_n, 0.0, p) == p.thrust_rate_min_nps  # spin-down limit
    assert motor_thrust_rate(p.thrust_max_n, big, p) == 0.0    # at F-bar: no further increase
    assert motor_thrust_rate(0.0, 0.0, p) == 0.0                # at 0: no further decrease
    F, u = 1.0, 0.01   # unsaturated: eq. 6 as printed
    assert motor_thrust_rate(F, u, p) == pytest.approx(
        p.thrust_gain_n * p.motor_bandwidth_radps * u - p.motor_bandwidth_radps * F, abs=1e-12)


@pytest.mark.parametrize("kind", PHYSICAL)
@pytest.mark.parametrize("thrust_max", [None, 5.0])
def test_thrust_and_rate_limits_hold_under_saturating_command(quiet_cfg, p, thrust_max, kind):
    # with the repository values K u_max == F-bar, so lower F-bar to exercise its clamp too
    cfg = quiet_cfg if thrust_max is None else _replace_vehicle(quiet_cfg, thrust_max_n=thrust_max)
    vp = cfg.vehicle
    plant = Plant(cfg, kind=kind, initial=VehicleState.hover((0, 0, 100.0), p.hover_thrust_n))
    prev = plant.thrust_n
    seen_max = 0.0
    for k in range(100):
        u = np.full(4, 1e3) if k < 50 else np.full(4, -1e3)   # clipped to [0, u_max]
        plant.step(u)
        F = plant.thrust_n
        rate = (F - prev) / vp.dt_s
        assert np.all(F <= vp.thrust_max_n) and np.all(F >= 0.0)
        assert np.all(rate <= vp.thrust_rate_max_nps + 1e-9)
        assert np.all(rate >= vp.thrust_rate_min_nps - 1e-9)
        seen_max = max(seen_max, F.max())
        prev = F
    assert np.all(plant.u_applied == 0.0)
    # the command did saturate: the thrust got within 1 % of F-bar
    assert seen_max > 0.99 * vp.thrust_max_n


@pytest.mark.parametrize("kind", PHYSICAL)
def test_plant_input_sanitising(quiet_cfg, p, kind):
    plant = Plant(quiet_cfg, kind=kind)
    plant.step(np.array([np.nan, -1.0, 0.5 * p.pwm_input_max, 2.0 * p.pwm_input_max]))
    np.testing.assert_array_equal(plant.u_applied, [0.0, 0.0, 0.5 * p.pwm_input_max,
                                                    p.pwm_input_max])


# -- LOE faults, eq. 8 -------------------------------------------------------------------------

@pytest.mark.parametrize("kind", PHYSICAL)
@pytest.mark.parametrize("motor,loe", [(1, 0.25), (2, 0.3), (3, 0.6), (4, 1.0)])
def test_loe_steady_thrust_is_one_minus_gamma_K_u(quiet_cfg, p, motor, loe, kind):
    # the asymmetric thrust tumbles the vehicle: switch off crash detection and fly high, the motor
    # model does not depend on the attitude
    cfg = _replace_vehicle(quiet_cfg, crash_tilt_rad=1e9, crash_speed_mps=1e9)
    plant = Plant(cfg, kind=kind, initial=VehicleState.hover((0, 0, 1000.0), p.hover_thrust_n))
    plant.set_loe(motor, loe)
    np.testing.assert_array_equal(plant.gamma, np.eye(4)[motor - 1] * loe)
    u = p.hover_input
    for _ in range(int(round(2.0 / p.dt_s))):
        plant.step(np.full(4, u))
    expected = np.full(4, p.thrust_gain_n * u)
    expected[motor - 1] *= 1.0 - loe
    # 2 s = 30 motor time constants: transient exp(-30) * 3.4 N ~ 3e-13 N
    np.testing.assert_allclose(plant.thrust_n, expected, atol=1e-9)


@pytest.mark.parametrize("kind", PHYSICAL)
def test_compensated_loe_keeps_hover(quiet_cfg, p, kind):
    plant = Plant(quiet_cfg, kind=kind, initial=VehicleState.hover((0, 0, 1.0), p.hover_thrust_n))
    plant.set_loe(1, 0.25)
    u = np.full(4, p.hover_input)
    u[0] /= 1.0 - 0.25          # eq. 8: the motor receives (1 - gamma) u = u0
    x0 = plant.x.copy()
    for _ in range(50):
        plant.step(u)
    np.testing.assert_allclose(plant.thrust_n, p.hover_thrust_n, atol=1e-9)
    assert np.max(np.abs(plant.x[:NP] - x0[:NP])) < 1e-9


@pytest.mark.parametrize("motor,loe", [(0, 0.1), (5, 0.1), (1, -0.1), (1, 1.5), (1, float("nan"))])
def test_set_loe_rejects_invalid(quiet_cfg, motor, loe):
    plant = Plant(quiet_cfg)
    with pytest.raises(ValueError):
        plant.set_loe(motor, loe)


def test_plant_rejects_bad_kind_and_delta(quiet_cfg):
    with pytest.raises(ValueError, match="plant kind"):
        Plant(quiet_cfg, kind="quantum")
    with pytest.raises(ValueError, match="delta_a"):
        Plant(quiet_cfg, delta_a=-0.95)


# -- ground contact and crash ------------------------------------------------------------------

@pytest.mark.parametrize("kind", PHYSICAL)
def test_drop_from_one_metre_crashes_and_never_goes_below_ground(quiet_cfg, p, kind):
    plant = Plant(quiet_cfg, kind=kind)     # hovering at 1 m, then the motors are switched off
    zs = []
    for _ in range(100):
        plant.step(np.zeros(4))
        zs.append(plant.x[IZ])
    assert plant.crashed
    assert "touch-down" in plant.crash_reason
    assert min(zs) >= 0.0
    assert plant.on_ground and plant.x[IZ] == 0.0
    # a crashed vehicle's motors stay off whatever is commanded
    plant.step(np.full(4, p.pwm_input_max))
    assert np.all(plant.thrust_n == 0.0) and np.all(plant.u_applied == 0.0)


@pytest.mark.parametrize("kind", PHYSICAL)
def test_slow_landing_is_not_a_crash(quiet_cfg, p, kind):
    v = 0.5
    assert v < p.crash_speed_mps
    plant = Plant(quiet_cfg, kind=kind, initial=VehicleState((0, 0, 0.3), (0, 0, -v), (0, 0, 0), (0, 0, 0),
                                                 (p.hover_thrust_n,) * 4))
    zs = []
    for _ in range(75):
        plant.step(np.full(4, p.hover_input))
        zs.append(plant.x[IZ])
    assert plant.on_ground
    assert not plant.crashed and plant.crash_reason == ""
    assert min(zs) >= 0.0 and plant.x[IZ] == 0.0 and plant.x[IZD] == 0.0


@pytest.mark.parametrize("kind", PHYSICAL)
def test_excessive_tilt_is_a_crash(quiet_cfg, p, kind):
    plant = Plant(quiet_cfg, kind=kind, initial=VehicleState.hover((0, 0, 50.0), p.hover_thrust_n))
    for _ in range(100):
        plant.step(np.array([p.pwm_input_max, 0.0, p.hover_input, p.hover_input]))  # pitch hard
        if plant.crashed:
            break
    assert plant.crashed and "tilt" in plant.crash_reason


# -- measurement -------------------------------------------------------------------------------

def test_measurement_noise_is_seeded_and_has_configured_sigma(vcfg):
    a, b, c = Plant(vcfg, seed=7), Plant(vcfg, seed=7), Plant(vcfg, seed=8)
    ya = np.array([a.measure() for _ in range(4000)])
    yb = np.array([b.measure() for _ in range(4000)])
    yc = np.array([c.measure() for _ in range(10)])
    np.testing.assert_array_equal(ya, yb)
    assert not np.allclose(ya[:10], yc)
    sigma = np.array(vcfg.noise.state_sigma())
    # 4000 samples: the sample std has relative standard error 1/sqrt(2 n) ~ 1.1 %; 6 % is > 5 sigma
    np.testing.assert_allclose((ya - a.x[:NP]).std(axis=0), sigma, rtol=0.06)
    np.testing.assert_allclose((ya - a.x[:NP]).mean(axis=0), 0.0, atol=5 * sigma.max() / np.sqrt(4000))


def test_state_derivative_kinematics(p):
    rng = np.random.default_rng(3)
    x = rng.standard_normal(NA) * 0.1
    x[IF] = p.hover_thrust_n
    xd = state_derivative(0.0, x, np.full(4, p.hover_input), p)
    np.testing.assert_array_equal(xd[[0, 2, 4, 6, 8, 10]], x[[1, 3, 5, 7, 9, 11]])
    np.testing.assert_allclose(xd[[1, 3, 5, 7, 9, 11]], rigid_body_accel(x, p), atol=0)


# -- model uncertainty (delta A) ---------------------------------------------------------------

def test_realise_uncertainty_scales_documented_parameters(p):
    from qafttc_mav.vehicle.plant import realise_uncertainty
    q = realise_uncertainty(p, -0.4)
    assert q.ixx_kgm2 == pytest.approx(p.ixx_kgm2 / 0.6)
    assert q.izz_kgm2 == pytest.approx(p.izz_kgm2 / 0.6)
    assert q.motor_bandwidth_radps == pytest.approx(0.6 * p.motor_bandwidth_radps)
    assert (q.thrust_gain_n, q.mass_kg) == (p.thrust_gain_n, p.mass_kg)   # DC gain, trim kept


def test_linear_plant_applies_delta_a_exactly(quiet_cfg, p):
    from qafttc_mav.model.linear import actuator_model, discretize, uncertain
    rng = np.random.default_rng(12)
    dev = np.zeros(NA)
    dev[:NP] = rng.standard_normal(NP) * 1e-3
    dev[IF] = rng.standard_normal(4) * 1e-3
    x0 = VehicleState.hover((0, 0, 5.0), p.hover_thrust_n).to_array() + dev
    du = rng.standard_normal(4) * 1e-5        # rates stay far inside the eq. 6 limits
    plant = Plant(quiet_cfg, kind="linear", delta_a=-0.4, initial=VehicleState.from_array(x0))
    plant.step(p.hover_input + du)
    lin = uncertain(actuator_model(p), -0.4)
    Ad, Bd = discretize(lin.A, lin.B, p.dt_s)
    expected = Ad @ dev + Bd @ du
    got = plant.x - VehicleState.hover((0, 0, 0.0), p.hover_thrust_n).to_array()
    # RK4 (4 x 5 ms) on a linear system with |A| h ~ 0.05: relative error ~1e-9 of |x| ~ 5
    np.testing.assert_allclose(got, expected + np.eye(NA)[IZ] * 5.0, atol=1e-8)
