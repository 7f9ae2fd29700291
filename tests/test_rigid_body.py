"""Closed-form checks of ``plant: rigid_body`` (vehicle/rigid_plant.py): quaternion attitude,
Euler's equations with omega x I omega, the rotors' yaw drag and gyroscopic terms; and its
agreement with ``plant: nonlinear`` near hover, open loop and closed loop (bounds measured on
this branch, stated in docs/design-choices.md, "A plant for spinning flight")."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from qafttc_mav.faults import Fault
from qafttc_mav.scenario import Reference, ReferenceStep, Scenario
from qafttc_mav.sim.simulate import simulate_run
from qafttc_mav.statevec import IPSI, IPSID, IX, IZ, NA, VehicleState
from qafttc_mav.vehicle.plant import Plant
from qafttc_mav.vehicle.rigid_plant import NRB, RB, from_x_a, rigid_derivative, to_x_a


def _cfg(cfg, rotor=None, **vehicle):
    cfg = dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle, **vehicle))
    return cfg if rotor is None else dataclasses.replace(
        cfg, rotor=dataclasses.replace(cfg.rotor, **rotor))


def _rotation(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _euler_rotation(phi, theta, psi):
    """R = Rz(psi) Ry(theta) Rx(phi), eq. 1's (its third column is eq. 1's thrust direction)."""
    c, s = math.cos, math.sin
    rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    return rz @ ry @ rx


# -- the attitude's two forms ------------------------------------------------------------------

def test_quaternion_and_euler_angles_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(200):
        x = rng.standard_normal(NA)
        x[6], x[8], x[10] = rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)
        s = np.empty(NRB)
        from_x_a(x, s)
        assert np.linalg.norm(s[6:10]) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(_rotation(s[6:10]), _euler_rotation(x[6], x[8], x[10]),
                                   atol=1e-12)
        back = np.zeros(NA)
        back[10] = x[10] + 0.1                  # the previous psi: unwrapped against it
        to_x_a(s, back)
        np.testing.assert_allclose(back, x, atol=1e-9)


def test_psi_is_unwrapped_and_pitch_90_deg_stays_finite():
    s = np.zeros(NRB)
    x = np.zeros(NA)
    x[10] = 3.0
    s[6:10] = (math.cos(3.2 / 2), 0, 0, math.sin(3.2 / 2))     # psi 3.2 rad = -3.083 wrapped
    to_x_a(s, x)
    assert x[10] == pytest.approx(3.2, abs=1e-12)
    # gimbal lock: theta = 90 deg, spinning in roll and yaw; angles and rates stay finite
    s[6:10] = (math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0)
    s[10:13] = (0.3, 0.2, 0.5)
    to_x_a(s, x)
    assert x[8] == pytest.approx(math.pi / 2, abs=1e-7) and np.all(np.isfinite(x))


# -- closed form -------------------------------------------------------------------------------

def test_hover_derivative_is_zero(p, vcfg):
    s = np.empty(NRB)
    from_x_a(VehicleState.hover((0, 0, 1), p.hover_thrust_n).to_array(), s)
    np.testing.assert_allclose(rigid_derivative(s, np.full(4, p.hover_input), p, vcfg.rotor),
                               0.0, atol=1e-12)


def test_free_fall_without_drag_is_g_t2_over_2(quiet_cfg, p):
    cfg = _cfg(quiet_cfg, drag_translational_nspm=(0.0, 0.0, 0.0))
    plant = Plant(cfg, kind="rigid_body", initial=VehicleState.hover((0, 0, 10.0), 0.0))
    for _ in range(int(round(1.0 / p.dt_s))):
        plant.step(np.zeros(4))
    assert 10.0 - plant.x[IZ] == pytest.approx(0.5 * p.gravity_mps2, abs=1e-9)
    assert plant.x[IZ + 1] == pytest.approx(-p.gravity_mps2, abs=1e-9)


def _tumbling(quiet_cfg, omega, **vehicle):
    """A plant with no torque at all (motors off, no drag, no crash) spinning at ``omega``."""
    cfg = _cfg(quiet_cfg, drag_rotational=(0.0, 0.0, 0.0), crash_tilt_rad=1e9, **vehicle)
    plant = Plant(cfg, kind="rigid_body", initial=VehicleState.hover((0, 0, 1e4), 0.0))
    plant.rigid.s[RB.wx:RB.wz + 1] = omega
    return plant, cfg.vehicle


def test_torque_free_body_keeps_energy_momentum_and_a_unit_quaternion(quiet_cfg):
    # a body with three different inertias (omega x I omega is not zero) tumbling for 10 s
    plant, p = _tumbling(quiet_cfg, (1.5, -2.0, 3.0), ixx_kgm2=0.02, iyy_kgm2=0.03)
    inertia = np.array([p.ixx_kgm2, p.iyy_kgm2, p.izz_kgm2])

    def invariants():
        s = plant.rigid.s
        w = s[RB.wx:RB.wz + 1]
        return 0.5 * inertia @ w ** 2, _rotation(s[6:10]) @ (inertia * w)   # world frame

    e0, l0 = invariants()
    worst_q = 0.0
    for _ in range(500):
        plant.step(np.zeros(4))
        worst_q = max(worst_q, abs(np.linalg.norm(plant.rigid.quaternion) - 1.0))
    e1, l1 = invariants()
    # RK4 at 5 ms on rates ~3 rad/s: relative drift ~1e-9 over 10 s (measured 4e-10)
    assert e1 == pytest.approx(e0, rel=1e-8)
    np.testing.assert_allclose(l1, l0, atol=1e-8 * np.linalg.norm(l0))
    assert worst_q < 1e-14
    assert not np.allclose(plant.rigid.body_rates, (1.5, -2.0, 3.0), atol=0.1)  # it did tumble


def test_with_the_rotors_spinning_the_total_angular_momentum_is_kept(quiet_cfg, p):
    """Rotors 1, 2 at 2 N, 3, 4 at 4 N held steady (h = J_r sum s_i Omega_i != 0), no yaw drag
    moment (K_y = 0), no rotational drag: no external torque, so the body's and rotors'
    angular momentum R (I omega + h e3) is constant in the world frame, and the gyroscopic
    torque does no work (1/2 omega^T I omega constant). A wrong sign of -omega x h e3 breaks
    both."""
    f = np.array([2.0, 2.0, 4.0, 4.0])
    cfg = _cfg(quiet_cfg, drag_rotational=(0.0, 0.0, 0.0), crash_tilt_rad=1e9,
               yaw_moment_coeff_m=0.0, ixx_kgm2=0.02)
    plant = Plant(cfg, kind="rigid_body",
                  initial=VehicleState((0, 0, 1e4), (0, 0, 0), (0, 0, 0), (0, 0, 0), tuple(f)))
    plant.rigid.s[RB.wx:RB.wz + 1] = (2.0, -1.0, 1.5)
    rot, v = cfg.rotor, cfg.vehicle
    h = rot.inertia_kgm2 * 2 * (math.sqrt(4.0 / rot.thrust_coeff_nps2)
                                - math.sqrt(2.0 / rot.thrust_coeff_nps2))
    inertia = np.array([v.ixx_kgm2, v.iyy_kgm2, v.izz_kgm2])

    def invariants():
        s = plant.rigid.s
        w = s[RB.wx:RB.wz + 1]
        return 0.5 * inertia @ w ** 2, _rotation(s[6:10]) @ (inertia * w + [0.0, 0.0, h])

    e0, l0 = invariants()
    for _ in range(250):
        plant.step(f / v.thrust_gain_n)
    e1, l1 = invariants()
    assert h > 0.01                              # comparable with I omega (~0.05 N m s)
    assert e1 == pytest.approx(e0, rel=1e-8)
    np.testing.assert_allclose(l1, l0, atol=1e-8 * np.linalg.norm(l0))
    np.testing.assert_allclose(plant.thrust_n, f, atol=1e-12)


def test_axisymmetric_body_without_torque_keeps_the_size_of_omega(quiet_cfg):
    plant, p = _tumbling(quiet_cfg, (0.5, -0.3, 4.0))
    assert p.ixx_kgm2 == p.iyy_kgm2
    w0 = np.linalg.norm(plant.rigid.body_rates)
    for _ in range(250):
        plant.step(np.zeros(4))
        assert np.linalg.norm(plant.rigid.body_rates) == pytest.approx(w0, rel=1e-12)
    # omega precesses about body z at (Izz - Ixx) / Ixx * r (Euler's equations, closed form)
    lam = (p.izz_kgm2 - p.ixx_kgm2) / p.ixx_kgm2 * 4.0
    t = plant.t
    wx, wy = 0.5 * math.cos(lam * t) + 0.3 * math.sin(lam * t), \
        0.5 * math.sin(lam * t) - 0.3 * math.cos(lam * t)
    np.testing.assert_allclose(plant.rigid.body_rates, (wx, wy, 4.0), atol=1e-9)


def test_quaternion_derivative_is_orthogonal_to_the_quaternion(p, vcfg):
    rng = np.random.default_rng(5)
    for _ in range(50):
        s = rng.standard_normal(NRB)
        s[6:10] /= np.linalg.norm(s[6:10])
        s[13:] = np.abs(s[13:])
        d = rigid_derivative(s, np.full(4, p.hover_input), p, vcfg.rotor)
        assert abs(s[6:10] @ d[6:10]) < 1e-14


def test_pure_yaw_torque_spins_it_at_the_rate_the_drag_balances(quiet_cfg, p):
    """F1 = F2 = (1 + d) F_h, F3 = F4 = (1 - d) F_h: the lift is the weight, and the rotors' yaw
    drag U4 = K_y (F1 + F2 - F3 - F4) = 4 K_y d F_h spins the vehicle up to r = U4 / k6
    (eq. 1's yaw row, I_z r' = U4 - k6 r), with time constant I_z / k6 = 3.3 s."""
    d = 0.2
    f = p.hover_thrust_n * np.array([1 + d, 1 + d, 1 - d, 1 - d])
    plant = Plant(quiet_cfg, kind="rigid_body",
                  initial=VehicleState((0, 0, 10.0), (0, 0, 0), (0, 0, 0), (0, 0, 0), tuple(f)))
    u = f / p.thrust_gain_n
    for _ in range(int(round(40.0 / p.dt_s))):
        plant.step(u)
    r = 4 * p.yaw_moment_coeff_m * d * p.hover_thrust_n / p.drag_rotational[2]
    assert r == pytest.approx(4.58, abs=0.01)
    # 40 s = 12 time constants: exp(-12) r ~ 3e-5 rad/s left
    np.testing.assert_allclose(plant.rigid.body_rates, (0.0, 0.0, r), atol=1e-4)
    assert plant.x[IPSID] == pytest.approx(r, abs=1e-4)
    assert plant.x[IPSI] > 20 * math.pi                  # unwrapped, continuous: ~170 rad
    assert abs(plant.x[IZ] - 10.0) < 1e-9 and not plant.crashed


def test_relaxed_hover_after_a_motor_loss_spins_at_issue_17s_rate(quiet_cfg, p):
    """Motor 1 at LOE 0.6 and full command gives 0.4 F-bar = 2.88 N; its opposite (2) matches it
    and 3, 4 carry the rest of the weight: no roll or pitch moment, lift = weight, and the yaw
    drag spins the vehicle up to r = K_y (F1 + F2 - F3 - F4) / k6 = -3.69 rad/s (issue 17:
    about 3.7). It hovers there, level, spinning."""
    fa = 0.4 * p.thrust_max_n
    fb = (p.mass_kg * p.gravity_mps2 - 2 * fa) / 2
    f = np.array([fa, fa, fb, fb])
    plant = Plant(quiet_cfg, kind="rigid_body",
                  initial=VehicleState((0, 0, 2.0), (0, 0, 0), (0, 0, 0), (0, 0, 0), tuple(f)))
    plant.set_loe(1, 0.6)
    u = np.array([p.pwm_input_max, fa / p.thrust_gain_n, fb / p.thrust_gain_n,
                  fb / p.thrust_gain_n])
    for _ in range(int(round(40.0 / p.dt_s))):
        plant.step(u)
    r = p.yaw_moment_coeff_m * (2 * fa - 2 * fb) / p.drag_rotational[2]
    assert r == pytest.approx(-3.69, abs=0.01)
    np.testing.assert_allclose(plant.rigid.body_rates, (0.0, 0.0, r), atol=1e-4)
    assert abs(plant.x[IZ] - 2.0) < 1e-6 and not plant.crashed
    np.testing.assert_allclose(plant.thrust_n, f, atol=1e-9)


def test_gyroscopic_and_spin_up_terms_in_closed_form(p, vcfg):
    """Rotors 1 and 2 (clockwise) at F_a, 3 and 4 at F_b: h = J_r (2 Om_b - 2 Om_a) along
    body z, Om = sqrt(F / k_T). Rolling at p gives a pitch acceleration +p h / I_y (-omega x
    h e3); a thrust rate F' reacts on yaw with -J_r s F' / (2 k_T Om) / I_z."""
    rot = vcfg.rotor
    drag = dataclasses.replace(p, drag_rotational=(0.0, 0.0, 0.0))
    fa, fb = 2.0, 4.0
    s = np.zeros(NRB)
    s[6] = 1.0
    s[RB.wx] = 1.5
    s[13:] = (fa, fa, fb, fb)
    u_eff = s[13:] / p.thrust_gain_n                      # steady: F' = 0
    d = rigid_derivative(s, u_eff, drag, rot)
    om_a, om_b = math.sqrt(fa / rot.thrust_coeff_nps2), math.sqrt(fb / rot.thrust_coeff_nps2)
    h = rot.inertia_kgm2 * (2 * om_b - 2 * om_a)
    assert d[RB.wy] == pytest.approx(1.5 * h / p.iyy_kgm2, rel=1e-12)
    u4 = p.yaw_moment_coeff_m * (2 * fa - 2 * fb)
    assert d[RB.wz] == pytest.approx(u4 / p.izz_kgm2, rel=1e-12)
    u_eff = u_eff.copy()
    u_eff[2] += 0.001                                     # motor 3 (counter-clockwise) speeds up
    fd = p.thrust_gain_n * p.motor_bandwidth_radps * 0.001
    d = rigid_derivative(s, u_eff, drag, rot)
    hd = rot.inertia_kgm2 * fd / (2 * rot.thrust_coeff_nps2 * om_b)
    assert d[RB.wz] == pytest.approx((u4 - hd) / p.izz_kgm2, rel=1e-12)
    assert d[13 + 2] == pytest.approx(fd, rel=1e-12)
    # without rotor inertia both terms vanish
    no_rotor = dataclasses.replace(rot, inertia_kgm2=0.0)
    assert rigid_derivative(s, u_eff, drag, no_rotor)[RB.wy] == 0.0


# -- agreement with the nonlinear plant near hover ---------------------------------------------

def _open_loop(cfg, kind, amp, seconds=3.0):
    """Hover inputs with small differential sinusoids on every axis (the same for each plant)."""
    p = cfg.vehicle
    plant = Plant(cfg, kind=kind, initial=VehicleState.hover((0, 0, 5.0), p.hover_thrust_n))
    xs = []
    for k in range(int(round(seconds / p.dt_s))):
        t = k * p.dt_s
        a, b, c = math.sin(2 * t), math.sin(3 * t + 1), math.sin(1.3 * t)
        plant.step(p.hover_input * (1 + amp * np.array([a + c, -a + c, b - c, -b - c])))
        xs.append(plant.x.copy())
    return np.array(xs)


def _worst(a, b):
    d = np.abs(a - b).max(axis=0)
    return {"pos": d[[0, 2, 4]].max(), "vel": d[[1, 3, 5]].max(), "angle": d[[6, 8]].max(),
            "rate": d[[7, 9, 11]].max(), "psi": d[10], "thrust": d[12:].max()}


def test_open_loop_near_hover_agrees_with_the_nonlinear_plant(quiet_cfg):
    """3 s open loop, attitude up to 3.7 deg, drifting 0.7 m: measured differences pos 1.6 mm,
    vel 3.2 mm/s, roll/pitch 0.6 mrad, rates 1.7 mrad/s, psi 2.4 mrad (bounds 2.5x that)."""
    a = _open_loop(quiet_cfg, "nonlinear", 0.001)
    b = _open_loop(quiet_cfg, "rigid_body", 0.001)
    assert np.abs(a[:, [6, 8]]).max() == pytest.approx(0.065, abs=0.005)
    w = _worst(a, b)
    assert w["thrust"] == 0.0                              # the same motors, the same inputs
    for key, bound in (("pos", 4e-3), ("vel", 8e-3), ("angle", 1.5e-3), ("rate", 4.5e-3),
                       ("psi", 6e-3)):
        assert w[key] < bound, (key, w)


def test_without_rotor_inertia_the_difference_is_second_order(quiet_cfg):
    """omega x I omega and the Euler kinematics differ from eq. 1 in second-order terms only:
    doubling the excitation quadruples the difference (measured 4.1-4.3 in attitude)."""
    cfg = dataclasses.replace(quiet_cfg, rotor=dataclasses.replace(quiet_cfg.rotor,
                                                                   inertia_kgm2=0.0))
    small = _worst(_open_loop(cfg, "nonlinear", 0.0005), _open_loop(cfg, "rigid_body", 0.0005))
    large = _worst(_open_loop(cfg, "nonlinear", 0.001), _open_loop(cfg, "rigid_body", 0.001))
    for key in ("angle", "rate", "psi", "pos"):
        assert 3.5 < large[key] / small[key] < 4.6, (key, small, large)


def _closed_loop(vcfg, ccfg, plant, faults=(), delta_a=0.0):
    sc = Scenario(name="agree", description="", duration_s=12.0, plant=plant, delta_a=delta_a,
                  initial_position_m=(0.0, 0.0, 1.0),
                  reference=Reference((0.0, 0.0, 1.0, 0.0),
                                      (ReferenceStep(t_s=2.0, x=1.0, psi=0.5),)),
                  faults=faults)
    return simulate_run(sc, vcfg, ccfg, "afttcs", seed=0)


@pytest.mark.parametrize("delta_a,faults", [(0.0, ()), (-0.4, (Fault(6.0, 1, 0.3),))])
def test_closed_loop_flights_agree_and_a_fault_is_diagnosed_alike(vcfg, ccfg, delta_a, faults):
    """afttcs, a 1 m and 0.5 rad set-point step, noise seed 0 (12 s; tilt up to 0.16 rad):
    measured differences <= 3.1 mm in position, 5 mrad in roll/pitch, 24 mrad in psi (the
    rotors' spin-up torque in the yaw step); the LOE fault detected within 0.1 s alike."""
    a = _closed_loop(vcfg, ccfg, "nonlinear", faults, delta_a)
    b = _closed_loop(vcfg, ccfg, "rigid_body", faults, delta_a)
    assert not a.crashed and not b.crashed
    w = _worst(a.x, b.x)
    for key, bound in (("pos", 6e-3), ("angle", 1e-2), ("psi", 4e-2)):
        assert w[key] < bound, (key, w)
    assert abs(a.x[-1, IX] - 1.0) < 0.05 and abs(b.x[-1, IX] - 1.0) < 0.05
    first = [min((e.t_s for e in r.detections if e.kind == "detect"), default=None)
             for r in (a, b)]
    if faults:
        assert all(f is not None for f in first) and abs(first[0] - first[1]) <= 0.1
        assert {e.motor for e in b.detections if e.kind == "detect"} == {1}
    else:
        assert first == [None, None]


# -- faults, ground contact and crashes as on the nonlinear plant -------------------------------

def _until_crash(cfg, kind, u, initial, steps):
    plant = Plant(cfg, kind=kind, initial=initial)
    for _ in range(steps):
        plant.step(u)
        if plant.crashed:
            break
    return plant


@pytest.mark.parametrize("case", ["drop", "tilt"])
def test_crashes_come_when_and_as_on_the_nonlinear_plant(quiet_cfg, p, case):
    if case == "drop":        # motors off at 1 m: the same vertical fall, the same touch-down
        u, initial = np.zeros(4), VehicleState.hover((0, 0, 1.0), p.hover_thrust_n)
    else:                     # pitching hard at 50 m: tilt beyond crash_tilt_rad
        u = np.array([p.pwm_input_max, 0.0, p.hover_input, p.hover_input])
        initial = VehicleState.hover((0, 0, 50.0), p.hover_thrust_n)
    a = _until_crash(quiet_cfg, "nonlinear", u, initial, 200)
    b = _until_crash(quiet_cfg, "rigid_body", u, initial, 200)
    assert a.crashed and b.crashed
    assert a.crash_reason.split()[0] == b.crash_reason.split()[0]
    # measured: the same step for the drop; the tilt crash one step apart at most (the rotors'
    # gyroscopic torque)
    assert abs(a.t - b.t) <= p.dt_s + 1e-9
    if case == "drop":
        assert a.crash_reason == b.crash_reason and a.t == b.t
        np.testing.assert_allclose(b.x, a.x, atol=1e-12)          # on the ground, motors off


def test_landed_vehicle_stands_level_at_its_heading(quiet_cfg, p):
    x = VehicleState((0.2, 0.1, 0.05), (0.3, 0.0, -0.5), (0.05, -0.04, 1.0), (0.1, 0.2, 0.3),
                     (p.hover_thrust_n * 0.9,) * 4)
    plant = Plant(quiet_cfg, kind="rigid_body", initial=x)
    for _ in range(25):
        plant.step(np.full(4, p.hover_input * 0.9))
    assert plant.on_ground and not plant.crashed
    assert plant.x[IZ] == 0.0 and np.all(plant.x[[1, 3, 5, 6, 7, 8, 9, 11]] == 0.0)
    assert plant.x[IPSI] == pytest.approx(1.0 + 0.3 * 0.1, abs=0.05)   # the heading it had
    np.testing.assert_array_equal(plant.rigid.body_rates, 0.0)


# -- model uncertainty, as on the nonlinear plant ----------------------------------------------

def test_uncertainty_is_realised_as_on_the_nonlinear_plant(quiet_cfg):
    """The same physical parameters and tilt coupling; at any attitude with the rates zero the
    accelerations are eq. 1's exactly (the translational ones through R(q) e3 = eq. 1's thrust
    direction), and the body rates' the Euler angles' at a level attitude."""
    from qafttc_mav.uncertainty import Uncertainty
    from qafttc_mav.vehicle.kernels import derivative
    from qafttc_mav.vehicle.rigid_plant import rb_derivative
    truth = Uncertainty(delta_a=-0.4, mass_scale=1.2, thrust_gain_scale=(1.0, 0.9, 1.1, 1.0),
                        inertia_scale=1.3, cog_offset_m=(0.01, -0.02))
    nl = Plant(quiet_cfg, kind="nonlinear", uncertainty=truth)
    rb = Plant(quiet_cfg, kind="rigid_body", uncertainty=truth)
    assert rb.params == nl.params and rb.horizontal_coupling == nl.horizontal_coupling == 0.6
    P, Prb = nl._kernel_params(), rb._kernel_params()
    np.testing.assert_array_equal(Prb[:len(P)], P)
    rng = np.random.default_rng(9)
    for level in (False, True):
        x = np.zeros(NA)
        x[[0, 2, 4]] = rng.standard_normal(3)
        x[[1, 3, 5]] = rng.standard_normal(3)
        x[[6, 8]] = 0.0 if level else rng.uniform(-0.6, 0.6, 2)
        x[10] = rng.uniform(-3, 3)
        x[12:] = rng.uniform(1, 6, 4)
        kwu = rng.uniform(20, 80, 4)
        s = np.empty(NRB)
        from_x_a(x, s)
        a, b = np.empty(NA), np.empty(NRB)
        derivative(x, kwu, P, nl.horizontal_coupling, a)
        rb_derivative(s, kwu, Prb, rb.horizontal_coupling, b)
        np.testing.assert_allclose(b[3:6], a[[1, 3, 5]], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(b[13:], a[12:], rtol=1e-12, atol=1e-12)
        if level:        # rotor momentum aside: with J_r = 0 the rotational rows agree too
            b0 = np.empty(NRB)
            rb_derivative(s, kwu, np.concatenate([P, [0.0, Prb[-2], Prb[-1]]]),
                          rb.horizontal_coupling, b0)
            np.testing.assert_allclose(b0[10:13], a[[7, 9, 11]], rtol=1e-12, atol=1e-12)


def _rows(out):
    import json
    rows = [json.loads(x) for x in (out / "rows.jsonl").read_text().splitlines()]
    return {r["plant"]: r for r in rows if "case_id" in r}


def test_a_campaign_flies_both_plants_on_its_plant_axis(tmp_path):
    from qafttc_mav.campaign.runner import run_campaign
    from qafttc_mav.campaign.spec import load_campaign
    path = tmp_path / "plants.yaml"
    path.write_text("name: plants\nscenario: hover\nduration_s: 8.0\ncontrollers: [afttcs]\n"
                    "sampling: grid\naxes:\n  motor: [2]\n  loe: [0.3]\n  onset_s: [4.0]\n"
                    "  delta_a: [0.0]\n  seed: [0]\n  plant: [nonlinear, rigid_body]\n")
    c = load_campaign(str(path))
    assert [c.flight(k).plant for k in c.cases] == ["nonlinear", "rigid_body"]
    run_campaign(str(path), tmp_path / "out", workers=1, stream=None)
    rows = _rows(tmp_path / "out")
    assert set(rows) == {"nonlinear", "rigid_body"}
    for r in rows.values():
        assert r["error"] is None and not r["crashed"], r
    # over MAVLink, a lockstep pair reset between flights (MAV_CMD_USER_2's param6 = the
    # plant's index): the same rows (lockstep determinism)
    run_campaign(str(path), tmp_path / "mav", workers=1, stream=None, transport="mavlink")
    mav = _rows(tmp_path / "mav")
    for plant, r in rows.items():
        assert mav[plant]["error"] is None, mav[plant]
        for k in ("rms_x_m", "rms_z_m", "rms_psi_rad", "detection_delay_s"):
            assert mav[plant][k] == pytest.approx(r[k], rel=1e-6), (plant, k)
    assert mav["nonlinear"]["rms_psi_rad"] != mav["rigid_body"]["rms_psi_rad"]
    bad = tmp_path / "bad.yaml"
    bad.write_text(path.read_text().replace("rigid_body", "rigid"))
    with pytest.raises(Exception, match="nonlinear, linear, rigid_body"):
        load_campaign(str(bad))
