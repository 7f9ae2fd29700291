"""Linear models: eq. 3-4 (hover), eq. 7 (motors), eq. 10 (fault input matrix), eq. 12 (ZOH),
eq. 30 (integral action), checked against closed forms and against the nonlinear eq. 1-2, 5-6."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.linalg import expm

from qafttc_mav.faults import apply_loe
from qafttc_mav.model.linear import (actuator_model, discretize, fault_input_matrix, hover_model,
                                     tracking_model, uncertain)
from qafttc_mav.statevec import (IF, IPHI, IPHID, IPSID, ITH, ITHD, IX, IXD, IY, IYD, IZ, IZD, NA,
                                 NP, NX, NY, VehicleState)
from qafttc_mav.vehicle.dynamics import state_derivative


def test_hover_model_signs(p):
    hm = hover_model(p)
    g = p.gravity_mps2
    assert hm.A[IXD, ITH] == g        # x'' = g theta
    assert hm.A[IYD, IPHI] == -g      # y'' = -g phi
    for pos, vel in ((IX, IXD), (IY, IYD), (IZ, IZD)):
        assert hm.A[pos, vel] == 1.0
    # thrusts: all lift, F1 - F2 pitches, F3 - F4 rolls
    np.testing.assert_allclose(hm.B[IZD], 1.0 / p.mass_kg)
    assert hm.B[ITHD, 0] > 0 > hm.B[ITHD, 1]
    assert hm.B[IPHID, 2] > 0 > hm.B[IPHID, 3]
    assert hm.C.shape == (NY, NP)
    np.testing.assert_array_equal(hm.C @ np.arange(NP), [IX, IY, IZ, 10])


def test_hover_model_signs_agree_with_nonlinear_dynamics(p):
    x = VehicleState.hover((0, 0, 1), p.hover_thrust_n).to_array()
    u = np.full(4, p.hover_input)
    eps = 1e-4
    xt, xp = x.copy(), x.copy()
    xt[ITH] = eps
    xp[IPHI] = eps
    # small-angle: a_x = g sin(theta) ~ g theta, a_y = -g sin(phi); relative error eps^2/6
    assert state_derivative(0, xt, u, p)[IXD] / eps == pytest.approx(p.gravity_mps2, rel=1e-6)
    assert state_derivative(0, xp, u, p)[IYD] / eps == pytest.approx(-p.gravity_mps2, rel=1e-6)


def test_actuator_model_is_the_jacobian_of_the_nonlinear_model(p):
    """Eq. 7 linearises eq. 1, 5-6 at hover (drag neglected, Assumption 1)."""
    p0 = dataclasses.replace(p, drag_translational_nspm=(0.0, 0.0, 0.0),
                             drag_rotational=(0.0, 0.0, 0.0))
    act = actuator_model(p0)
    x0 = VehicleState.hover((0, 0, 1), p0.hover_thrust_n).to_array()
    u0 = np.full(4, p0.hover_input)
    eps = 1e-6
    J = np.zeros((NA, NA))
    for i in range(NA):
        d = np.zeros(NA)
        d[i] = eps
        J[:, i] = (state_derivative(0, x0 + d, u0, p0) - state_derivative(0, x0 - d, u0, p0)) / (2 * eps)
    Ju = np.zeros((NA, 4))
    for i in range(4):
        d = np.zeros(4)
        d[i] = eps
        Ju[:, i] = (state_derivative(0, x0, u0 + d, p0) - state_derivative(0, x0, u0 - d, p0)) / (2 * eps)
    # central differences: truncation ~ eps^2 * third derivative, rounding ~ 1e-16 * |f| / eps;
    # both far below 1e-6 for entries of order <= 1800 (K omega)
    np.testing.assert_allclose(J, act.A, atol=1e-6)
    np.testing.assert_allclose(Ju, act.B, atol=1e-6)


def test_actuator_model_dc_gain_is_K(p):
    act = actuator_model(p)
    # the thrust block does not depend on the rigid body
    assert np.all(act.A[IF, :NP] == 0.0)
    dc = -np.linalg.solve(act.A[IF, IF], act.B[IF])
    np.testing.assert_allclose(dc, p.thrust_gain_n * np.eye(4), rtol=1e-12)
    # its time constant is 1 / omega
    np.testing.assert_allclose(np.linalg.eigvals(act.A[IF, IF]), -p.motor_bandwidth_radps)
    # thrusts drive the rigid body through B_p of eq. 3-4
    np.testing.assert_array_equal(act.A[:NP, IF], hover_model(p).B)


def _zoh_expm(A, B, dt):
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]


def _system(p, which, seed, n, m):
    """(A, B) of the named model, or a random pair with n states and m inputs from ``seed``."""
    if which == "random":
        rng = np.random.default_rng(seed)
        return rng.standard_normal((n, n)), rng.standard_normal((n, m))
    act = actuator_model(p)
    if which == "actuator":
        return act.A, act.B
    tm = tracking_model(act)
    if which == "tracking":
        return tm.A0, tm.B
    return tm.A0, np.eye(tm.A0.shape[0])              # "reference model": B = I


@pytest.mark.parametrize("which", ["actuator", "tracking", "random"])
def test_discretize_matches_expm_of_augmented_matrix(p, which):
    A, B = _system(p, which, 11, 6, 2)
    Ad, Bd = discretize(A, B, p.dt_s)
    Ae, Be = _zoh_expm(A, B, p.dt_s)
    # both are Pade/scaling-and-squaring expm of the same matrix: agree to rounding (entries
    # are O(1) in Ad and O(36) in Bd, 1e-10 absolute is ~1e5 ulp of margin)
    np.testing.assert_allclose(Ad, Ae, atol=1e-10)
    np.testing.assert_allclose(Bd, Be, atol=1e-10)


@pytest.mark.parametrize("which", ["actuator", "reference model", "random"])
def test_discretize_is_scipy_signal_cont2discrete_zoh_bit_for_bit(p, which):
    """discretize() does cont2discrete's computation without importing scipy.signal."""
    from scipy.signal import cont2discrete
    A, B = _system(p, which, 12, 7, 3)
    n = A.shape[0]
    Ad_ref, Bd_ref, *_ = cont2discrete((A, B, np.eye(n), np.zeros((n, B.shape[1]))), p.dt_s,
                                       method="zoh")
    Ad, Bd = discretize(A, B, p.dt_s)
    assert np.array_equal(Ad, Ad_ref) and np.array_equal(Bd, Bd_ref)


def test_fault_input_matrix_identity():
    """Eq. 10: B (I - Gamma) u == B u + E gamma with E = -B diag(u)."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        B = rng.standard_normal((16, 4))
        u = rng.uniform(0.0, 0.06, 4)
        gamma = rng.uniform(0.0, 1.0, 4)
        E = fault_input_matrix(B, u)
        lhs = B @ ((np.eye(4) - np.diag(gamma)) @ u)
        np.testing.assert_allclose(lhs, B @ u + E @ gamma, atol=1e-13)
        np.testing.assert_allclose(lhs, B @ apply_loe(u, gamma), atol=1e-13)
    np.testing.assert_array_equal(fault_input_matrix(np.eye(2), [2.0, 3.0]), -np.diag([2.0, 3.0]))


def test_uncertain_scales_A_only(p):
    act = actuator_model(p)
    u = uncertain(act, -0.4)
    np.testing.assert_allclose(u.A, 0.6 * act.A)
    np.testing.assert_array_equal(u.B, act.B)
    np.testing.assert_array_equal(u.C, act.C)


def test_tracking_model_integrates_r_minus_y(p):
    act = actuator_model(p)
    tm = tracking_model(act)
    assert tm.A0.shape == (NX, NX) and tm.B.shape == (NX, 4) and tm.Br.shape == (NX, NY)
    rng = np.random.default_rng(2)
    x = rng.standard_normal(NX)
    r = rng.standard_normal(NY)
    xd = tm.A0 @ x + tm.Br @ r
    # e1' = r - y with y = (x, y, z, psi)
    np.testing.assert_allclose(xd[NA:], r - x[[IX, IY, IZ, 10]], atol=1e-12)
    np.testing.assert_allclose(xd[:NA], act.A @ x[:NA], atol=1e-12)
    np.testing.assert_array_equal(tm.C @ x, x[[IX, IY, IZ, 10]])
    assert tm.A0[IPSID, IPSID] == 0.0
