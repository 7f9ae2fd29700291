"""MRAC (eq. 30-34, 41-44), RBFNN (eq. 37-40, 43) and fault compensation (eq. 50-51)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from qafttc_mav.afttcs.compensation import CompensationConfig
from qafttc_mav.afttcs.controller import design
from qafttc_mav.afttcs.mrac import (AdaptationConfig, feedforward_gain, lqr_gain,
                                   lyapunov_P)
from reference.controller import RBFNN, AdaptiveGains, compensate
from qafttc_mav.statevec import NA, NX, NY, OUTPUT_INDEX


@pytest.fixture(scope="module", params=["afttcs", "mrac"])
def designed(request, p, ccfg):
    return request.param, design(p, ccfg, request.param)


# -- eq. 44 ------------------------------------------------------------------------------------

def test_lyapunov_residual_of_designed_reference_model(designed, ccfg):
    kind, d = designed
    n = NX if kind == "afttcs" else NA
    assert d.Am.shape == (n, n) and d.P.shape == (n, n)
    assert np.max(np.linalg.eigvals(d.Am).real) < 0          # A_m Hurwitz
    # eq. 44 is solved on the proportional loop A_a + B_a K_1[:, x_a] (the x_a block of A_m),
    # the same for every controller; with integral action P is that block padded with zeros
    Am_p = d.Am[:NA, :NA]
    assert np.max(np.linalg.eigvals(Am_p).real) < 0
    np.testing.assert_array_equal(d.P[NA:], 0.0)
    np.testing.assert_array_equal(d.P[:, NA:], 0.0)
    Q = ccfg.adaptation.lyapunov_q * np.eye(NA)
    P = d.P[:NA, :NA]
    res = Am_p.T @ P + P @ Am_p + Q
    # scipy's Bartels-Stewart solve leaves rounding only (seen ~5e-12 with |P| ~ 50, |A_m| ~ 280)
    assert np.linalg.norm(res) < 1e-8 * np.linalg.norm(Q)
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0


def test_lyapunov_P_random_hurwitz():
    rng = np.random.default_rng(4)
    M = rng.standard_normal((6, 6))
    A = M - (np.max(np.linalg.eigvals(M).real) + 0.5) * np.eye(6)
    Q = np.diag(rng.uniform(0.5, 2.0, 6))
    P = lyapunov_P(A, Q)
    np.testing.assert_allclose(A.T @ P + P @ A, -Q, atol=1e-10)
    assert np.linalg.eigvalsh(P).min() > 0


def test_lqr_gain_scalar_closed_form():
    a, b, q, r = 0.7, 2.0, 3.0, 0.5
    K = lqr_gain(np.array([[a]]), np.array([[b]]), np.array([[q]]), np.array([[r]]))
    # Riccati 2 a X - b^2 X^2 / r + q = 0  ->  K = b X / r = (a + sqrt(a^2 + b^2 q / r)) / b
    assert K[0, 0] == pytest.approx((a + np.sqrt(a * a + b * b * q / r)) / b, rel=1e-10)


def test_reference_model_has_unit_dc_gain(designed):
    """With K_2 of eq. 32-33, hovering at the reference is the model's equilibrium: y_m -> r."""
    kind, d = designed
    n = d.Am.shape[0]
    C = np.zeros((NY, n))
    for row, idx in enumerate(OUTPUT_INDEX):
        C[row, idx] = 1.0
    dc = -C @ np.linalg.solve(d.Am, d.Bm)
    np.testing.assert_allclose(dc, np.eye(NY), atol=1e-9)
    if kind == "mrac":
        np.testing.assert_allclose(feedforward_gain(d.Am, d.B, C), d.K2, rtol=1e-8, atol=1e-10)


# -- eq. 41-42 ---------------------------------------------------------------------------------

def _scalar_mrac(rate: float, T=40.0, dt=0.01, delta=-1.5):
    """Double integrator p' = v, v' = (a0 + delta) v + b u with nominal a0 = 0, output p. The
    tied law acts on the tracking error x-tilde = (p - r, v): u = K1 x-tilde. Reference model
    A_m = A_0 + b K1 (poles -2, -2). The ideal gain differs from K1 by -delta / b in the v
    column. Returns the integral of |e|^2 over the second half."""
    b = 1.0
    A0 = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [b]])
    K1 = np.array([[-4.0, -4.0]])
    Am = A0 + B @ K1
    P = lyapunov_P(Am, np.eye(2))
    cfg = AdaptationConfig(rate_k1=rate, dead_zone=0.0, bound_rel=5.0, bound_abs=5.0,
                           lyapunov_q=1.0)
    gains = AdaptiveGains(K1, B, P, cfg)
    x = np.zeros(2)
    xm = np.zeros(2)                      # reference model in error coordinates
    cost = 0.0
    n = int(T / dt)
    r_prev = 0.0
    for k in range(n):
        r = 1.0 if (k * dt) % 4.0 < 2.0 else -1.0         # square wave: persistent excitation
        xm[0] -= r - r_prev                                # error coordinates follow r
        r_prev = r
        xt = np.array([x[0] - r, x[1]])
        e = xm - xt
        gains.update(e, xt, dt)
        u = gains.control(xt, 0.0)[0]
        x = x + dt * np.array([x[1], delta * x[1] + b * u])
        xm = xm + dt * (Am @ xm)
        if k >= n // 2:
            cost += dt * float(e @ e)
    return cost, gains


def test_mrac_adaptation_reduces_model_mismatch():
    cost0, g0 = _scalar_mrac(rate=0.0)
    cost_on, g_on = _scalar_mrac(rate=2.0)
    cost_flipped, _ = _scalar_mrac(rate=-2.0)    # the law with the wrong sign
    np.testing.assert_array_equal(g0.K1, g0.K1_nom)
    # adaptation moves the v gain towards the matching gain K1* = K1 - delta / b (-2.5) ...
    assert g_on.K1[0, 1] > g_on.K1_nom[0, 1] + 0.5
    # ... and the model tracking error shrinks several-fold (a flipped sign would make it grow)
    assert cost_on < 0.2 * cost0
    assert cost_flipped > cost0


def test_projection_keeps_gains_within_bounds(designed, ccfg):
    _, d = designed
    cfg = ccfg.adaptation
    gains = AdaptiveGains(d.K1, d.B, d.P, AdaptationConfig(
        rate_k1=1e6, dead_zone=0.0, bound_rel=cfg.bound_rel, bound_abs=cfg.bound_abs,
        lyapunov_q=cfg.lyapunov_q))
    rng = np.random.default_rng(8)
    n = d.Am.shape[0]
    w1 = cfg.bound_rel * np.abs(d.K1) + cfg.bound_abs
    for _ in range(50):
        gains.update(rng.standard_normal(n), rng.standard_normal(n), 0.02)
        assert np.all(np.abs(gains.K1 - d.K1) <= w1 * (1 + 1e-12))
        np.testing.assert_array_equal(gains.K2, -gains.K1[:, list(OUTPUT_INDEX)])   # tied
    # with such rates the bounds are reached, so the checks above are not vacuous
    assert np.isclose(np.abs(gains.K1 - d.K1), w1).any()
    assert gains.bound_hits > 0


def test_dead_zone_stops_adaptation(designed, ccfg):
    _, d = designed
    gains = AdaptiveGains(d.K1, d.B, d.P, ccfg.adaptation)
    n = d.Am.shape[0]
    e = np.ones(n)
    e *= 0.5 * ccfg.adaptation.dead_zone / np.sqrt(e @ d.P @ e)   # |e|_P = dead_zone / 2
    gains.update(e, np.ones(n), 0.02)
    assert not gains.active
    np.testing.assert_array_equal(gains.K1, d.K1)
    gains.update(4 * e, np.ones(n), 0.02)          # |e|_P = 2 dead_zone
    assert gains.active
    assert not np.array_equal(gains.K1, d.K1)


# -- eq. 51 ------------------------------------------------------------------------------------

def test_compensation_exact_form():
    cfg = CompensationConfig(gamma_max=0.8, deadband=0.03)
    u = np.array([0.03, 0.03, 0.03, 0.03])
    g = np.array([0.25, 0.02, 0.95, -0.1])
    out = compensate(u, g, 0.0, cfg)                 # no common deficit
    np.testing.assert_allclose(out, [0.03 / 0.75, 0.03, 0.03 / 0.2, 0.03])
    # the faulty motor then delivers the nominal input (eq. 8)
    assert (1 - 0.25) * out[0] == pytest.approx(0.03, rel=1e-12)
    # a common deficit 0.2 under the same estimates: every motor delivers the nominal input
    g = 1 - (1 - 0.2) * (1 - np.array([0.25, 0.0, 0.0, 0.0]))
    out = compensate(u, g, 0.2, cfg)
    np.testing.assert_allclose((1 - g) * out, 0.03, rtol=1e-12)


# -- eq. 37-40, 43 -----------------------------------------------------------------------------

def test_rbfnn_regressors_represent_delta_a_exactly_and_the_threshold_gates_eq_37(vcfg, ccfg):
    """On the linear model, delta A x = delta_a A x on every output row: with every weight
    delta_a and the motor model at the true thrusts, Delta-hat = delta_a ((A_d - I) x)/dt on
    those rows (the discretised drift); below Remark 3's threshold eq. 37 gets nothing."""
    p = vcfg.vehicle
    d = design(p, ccfg, "afttcs")
    net = RBFNN(ccfg.rbfnn, d, p)
    assert net.n_weights == len(ccfg.rbfnn.output_index)      # one centre, drift terms only
    rng = np.random.default_rng(6)
    rows = list(ccfg.rbfnn.output_index)
    for _ in range(20):
        x = rng.standard_normal(NA) * 0.3
        net.f_model = x[12:16].copy()
        G = net.G(x, d.Ad, np.zeros(4))
        h = net.hidden(x)[0]
        want = -0.4 * ((d.Ad @ x - x)[rows]) / p.dt_s
        np.testing.assert_allclose(G @ np.full(net.n_weights, -0.4) / h, want, rtol=1e-12,
                                   atol=1e-12)
    net.dhat = np.full(len(rows), 2.0 * ccfg.rbfnn.threshold)
    assert not ccfg.rbfnn.modify_reference                     # the shipped setting: eq. 37 off
    np.testing.assert_array_equal(net.modification(NX), 0.0)
    net = RBFNN(dataclasses.replace(ccfg.rbfnn, modify_reference=True), d, p)
    net.dhat = np.full(len(rows), 0.5 * ccfg.rbfnn.threshold)
    np.testing.assert_array_equal(net.modification(NX), 0.0)
    assert not net.applied
    net.dhat[1] = 2.0 * ccfg.rbfnn.threshold
    out = net.modification(NX)
    assert net.applied and set(np.flatnonzero(out)) <= set(rows)
