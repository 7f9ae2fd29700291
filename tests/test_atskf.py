"""ATSKF (eq. 12-29): equivalence with the augmented-state Kalman filter (filterpy) when the
adaptive part is off, the eq. 15 eigenvalue floor, and fault tracking with realistic noise."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy.linalg import block_diag

from reference.atskf import ATSKF, adapt_covariance
from qafttc_mav.afttcs.controller import design
from qafttc_mav.model.linear import actuator_model, discretize, fault_input_matrix
from qafttc_mav.statevec import IZ, NA, NP


@pytest.fixture(scope="module")
def model(p, ccfg):
    act = actuator_model(p)
    A, B = discretize(act.A, act.B, p.dt_s)
    C = np.hstack([np.eye(NP), np.zeros((NP, 4))])
    # a stabilising feedback (the mrac design's LQR gain) keeps the open-loop integrators bounded
    K1 = design(p, ccfg, "mrac").K1
    return A, B, C, K1


def test_atskf_equals_augmented_kalman_filter(p, ccfg, model):
    A, B, C, K1 = model
    c = ccfg.atskf
    Q, R, Qg = np.diag(c.q_state), np.diag(c.r_meas), c.q_gamma * np.eye(4)
    P0x, P0g = c.p0_state * np.eye(NA), c.p0_gamma * np.eye(4)
    x = np.zeros(NA)
    x[IZ] = 1.0
    f = ATSKF.with_covariances(A, B, C, Q, R, Qg, P0x, P0g, x, np.zeros(4), adaptive=False)
    kf = KalmanFilter(dim_x=NA + 4, dim_z=NP, dim_u=4)
    kf.x = np.concatenate([x, np.zeros(4)])
    kf.P = block_diag(P0x, P0g)
    kf.Q = block_diag(Q, Qg)
    kf.R = R
    kf.H = np.hstack([C, np.zeros((NP, 4))])
    kf.B = np.vstack([B, np.zeros((4, 4))])
    rng = np.random.default_rng(42)
    gamma = np.zeros(4)
    worst = dict(x=0.0, gamma=0.0, P=0.0, cross=0.0, Pg=0.0)
    n_steps = 600
    lost = set(range(150, 600, 7)) | {400, 401, 402}     # states that never arrived
    for k in range(n_steps):
        if k == 100:
            gamma[0] = 0.25
        if k == 300:
            gamma[3] = 0.40
        # time-varying U_k: feedback plus an excitation
        u_dev = K1 @ x + 0.003 * np.sin(0.05 * k + np.arange(4))
        E = fault_input_matrix(B, p.hover_input + u_dev)
        x = A @ x + B @ u_dev + E @ gamma + rng.multivariate_normal(np.zeros(NA), Q)
        y = C @ x + rng.multivariate_normal(np.zeros(NP), R)
        kf.F = np.block([[A, E], [np.zeros((4, NA)), np.eye(4)]])
        kf.predict(u=u_dev)
        if k in lost:                  # a lost packet: prediction only (eq. 14-15, 19-20, 24-25)
            f.predict(u_dev, E)
            continue
        f.step(u_dev, y, E)
        kf.update(y)
        worst["x"] = max(worst["x"], np.abs(f.x - kf.x[:NA]).max())
        worst["gamma"] = max(worst["gamma"], np.abs(f.gamma - kf.x[NA:]).max())
        worst["P"] = max(worst["P"], np.abs(f.P - kf.P[:NA, :NA]).max())
        worst["cross"] = max(worst["cross"], np.abs(f.V @ f.Pg - kf.P[:NA, NA:]).max())
        worst["Pg"] = max(worst["Pg"], np.abs(f.Pg - kf.P[NA:, NA:]).max())
    # the two-stage filter is algebraically the augmented filter: only rounding differs (seen
    # ~1e-15); 1e-8 is the acceptance bound
    for key, val in worst.items():
        assert val < 1e-8, (key, val)
    # and the comparison is not vacuous: the faults were estimated
    np.testing.assert_allclose(kf.x[NA:], [0.25, 0.0, 0.0, 0.40], atol=0.03)


# -- eq. 15 ------------------------------------------------------------------------------------

def test_adapt_covariance_maps_eigenvalues():
    rng = np.random.default_rng(9)
    amin, amax = 1e-4, 1e-2
    Qm, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    alpha = np.array([0.0, 5e-4, 5e-3, 0.2])   # the last is above alpha_max: kept (rho = 1)
    P = (Qm * alpha) @ Qm.T
    Pa = adapt_covariance(P, amin, amax)
    np.testing.assert_allclose(Pa, Pa.T, atol=1e-15)
    expected = np.where(alpha <= amax, amin + alpha * (amax - amin) / amax, alpha)
    np.testing.assert_allclose(np.sort(np.linalg.eigvalsh(Pa)), np.sort(expected), rtol=1e-9,
                               atol=1e-15)
    # eigenvectors are kept
    np.testing.assert_allclose(Pa @ Qm, Qm * expected, atol=1e-12)


def test_adapt_covariance_floor_random():
    rng = np.random.default_rng(10)
    amin, amax = 1e-4, 1e-2
    for _ in range(50):
        M = rng.standard_normal((4, 4)) * rng.uniform(1e-4, 0.2)
        P = M @ M.T
        ev = np.linalg.eigvalsh(adapt_covariance(P, amin, amax))
        assert ev.min() >= amin * (1 - 1e-9)
        # monotone map: never shrinks an eigenvalue below alpha_max
        assert np.all(ev >= np.minimum(np.linalg.eigvalsh(P), amax) * (1 - 1e-9))


def _fault_run(p, ccfg, vcfg, adaptive, seed=3, onset=150, n=500, motor=2, loe=0.3):
    """Linear truth (eq. 9, exact model), measurement noise of configs/qballx4.yaml."""
    d = design(p, ccfg, "mrac")
    cfg = dataclasses.replace(ccfg.atskf, adaptive=adaptive)
    sig = np.array(vcfg.noise.state_sigma())
    rng = np.random.default_rng(seed)
    x = np.zeros(NA)
    x[IZ] = 1.0
    f = ATSKF(d.Ad, d.Bd, d.Cy, cfg, x0=x)
    g = np.zeros(4)
    err, min_eig = [], []
    for k in range(n):
        if k == onset:
            g[motor - 1] = loe
        u_dev = d.K1 @ x
        E = fault_input_matrix(d.Bd, p.hover_input + u_dev)
        x = d.Ad @ x + d.Bd @ u_dev + E @ g
        y = x[:NP] + sig * rng.standard_normal(NP)
        f.step(u_dev, y, E)
        err.append(np.abs(f.gamma - g).max())
        min_eig.append(np.linalg.eigvalsh(f.Pg).min())
    return np.array(err), np.array(min_eig), cfg


def test_adaptive_floor_keeps_fault_covariance_alert(p, ccfg, vcfg):
    _, eig_on, cfg = _fault_run(p, ccfg, vcfg, adaptive=True)
    _, eig_off, _ = _fault_run(p, ccfg, vcfg, adaptive=False)
    assert np.all(eig_on >= cfg.alpha_min)
    # without the floor the covariance collapses below alpha_min (so the check above can fail)
    assert eig_off[-1] < cfg.alpha_min


def test_adaptive_filter_tracks_step_fault_within_2s(p, ccfg, vcfg):
    onset, two_s = 150, int(round(2.0 / p.dt_s))
    err, _, _ = _fault_run(p, ccfg, vcfg, adaptive=True, onset=onset)
    # 0.05 is the acceptance bound: from onset + 2 s to the end the estimate stays within it
    assert err[onset + two_s:].max() <= 0.05
    # no false alarm before the fault either (the start-up transient is over after 1 s)
    assert err[50:onset].max() <= 0.05
