"""The compiled kernels against their reference implementations (tests/reference/: plain
Python and numpy)."""

import dataclasses

import numpy as np

from qafttc_mav.afttcs.controller import TrackingController, design
from qafttc_mav.vehicle.plant import Plant
from reference.controller import ReferenceController
from reference.dynamics import plant_period


def _flight(vcfg, compiled, seed=3, delta_a=-0.3, steps=400):
    rng = np.random.default_rng(seed)
    plant = Plant(vcfg, delta_a=delta_a, seed=seed)
    plant.x[:12] += rng.normal(size=12) * 0.05
    xs = []
    for k in range(steps):
        if k == 100:
            plant.set_loe(2, 0.3)
        u = rng.uniform(0.0, 0.06, 4)
        if compiled:
            plant.step(u)
        else:                    # the textbook period, with the plant's own contact and crash rules
            plant.x, _ = plant_period(plant.x, u if not plant.crashed else np.zeros(4),
                                      plant.gamma, plant.params, plant.horizontal_coupling,
                                      plant._contact)
        xs.append(plant.x.copy())
    return np.array(xs), plant


def test_plant_kernel_is_bit_identical_to_reference_loop(vcfg):
    a, pa = _flight(vcfg, True)
    b, pb = _flight(vcfg, False)
    assert np.array_equal(a, b)            # same operations in the same order
    assert pa.crashed == pb.crashed and pa.crash_reason == pb.crash_reason


def test_plant_kernel_detects_the_same_crash(vcfg):
    # random full-range inputs tumble the vehicle: both paths must see the same crash
    a, pa = _flight(vcfg, True, seed=11, steps=600)
    b, pb = _flight(vcfg, False, seed=11, steps=600)
    assert pa.crashed and pb.crashed
    assert pa.crash_reason == pb.crash_reason
    assert np.array_equal(a, b)


def test_controller_kernels_match_numpy_reference(vcfg, ccfg):
    """With eq. 37 on (``modify_reference``; the period test flies the shipped setting)."""
    p = vcfg.vehicle
    ccfg = dataclasses.replace(ccfg, rbfnn=dataclasses.replace(ccfg.rbfnn, modify_reference=True))
    d = design(p, ccfg, "afttcs")
    plant = Plant(vcfg, delta_a=-0.3, seed=1)
    y0 = plant.measure()
    fast = TrackingController(p, ccfg, "afttcs", y0, d=d)
    ref = ReferenceController(p, ccfg, "afttcs", y0, d=d)
    worst = 0.0
    applied = 0
    for k in range(1500):
        if k == 300:
            plant.set_loe(1, 0.3)
        r = np.array([1.0 if k > 50 else 0.0, 0.0, 1.0 + 0.5 * (k > 800), 0.0])
        y = plant.measure()
        a, b = fast.step(y, r), ref.step(y, r)
        worst = max(worst, np.abs(a.u - b[0]).max(), np.abs(a.gamma_hat - b[1]).max(),
                    np.abs(fast.law.xm - ref.xm).max(), np.abs(fast.law.K1 - ref.gains.K1).max(),
                    np.abs(fast.law.W - ref.filter.gamma[4:]).max(),
                    np.abs(fast.law.dhat - ref.rbfnn.dhat).max())
        assert a.rbfnn_applied == b[4]
        applied += int(b[4])
        plant.step(a.u)
    assert applied > 100                   # eq. 37 acted
    # the comparison exercised learning: the network's weights and the gains moved
    assert np.abs(ref.filter.gamma[4:]).max() > 1e-3
    assert np.abs(ref.gains.K1 - ref.gains.K1_nom).max() > 1e-9
    assert worst < 1e-10                   # same algebra, summation order may differ


def test_jacobi_eigh_matches_lapack_and_reconstructs():
    """atskf_kernel.eigh_jacobi (eq. 15's decomposition of the 4 x 4 P^gamma) against numpy's
    LAPACK eigh: same eigenvalues, orthonormal vectors, P = V diag(w) V^T to rounding; also
    for a diagonal matrix and repeated eigenvalues."""
    from qafttc_mav.afttcs.atskf_kernel import eigh_jacobi
    rng = np.random.default_rng(15)
    cases = [np.diag([3e-3, 1e-4, 2e-2, 5e-5]), 0.01 * np.eye(4)]
    for _ in range(50):
        M = rng.normal(size=(4, 4))
        cases.append(M @ M.T * 10.0 ** rng.uniform(-5, 0) + 1e-6 * np.eye(4))
    for P in cases:
        w, V = eigh_jacobi(P)
        np.testing.assert_allclose(np.sort(w), np.linalg.eigvalsh(P), rtol=1e-12,
                                   atol=1e-15 * np.abs(P).max())
        np.testing.assert_allclose(V.T @ V, np.eye(4), atol=1e-13)
        np.testing.assert_allclose((V * w) @ V.T, P, atol=1e-13 * np.abs(P).max())


def test_cholesky_solve_matches_numpy_and_refuses_an_indefinite_matrix():
    import pytest

    from qafttc_mav.afttcs.atskf_kernel import cholesky_solve
    rng = np.random.default_rng(16)
    M = rng.normal(size=(12, 12))
    S = M @ M.T + 0.1 * np.eye(12)
    B = rng.normal(size=(12, 16))
    np.testing.assert_allclose(cholesky_solve(S, B), np.linalg.solve(S, B), rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="positive definite"):
        cholesky_solve(-S, B)


def test_the_motor_lag_weights_match_the_reference(vcfg, ccfg):
    """``rbfnn.motor_lag`` (off in configs/afttcs.yaml: not identifiable, docs/design-choices.md)
    adds a lag weight on each thrust-driven output row: the compiled period and the numpy
    reference give the same weights, Delta-hat and inputs with it, on phi'' and theta''."""
    p = vcfg.vehicle
    ccfg = dataclasses.replace(ccfg, rbfnn=dataclasses.replace(
        ccfg.rbfnn, output_index=(1, 3, 7, 9), motor_lag=True))
    d = design(p, ccfg, "afttcs")
    plant = Plant(vcfg, delta_a=-0.3, seed=2)
    y0 = plant.measure()
    fast = TrackingController(p, ccfg, "afttcs", y0, d=d)
    ref = ReferenceController(p, ccfg, "afttcs", y0, d=d)
    assert fast.law.W.shape == (6,)                # 1, 3: drift; 7, 9: drift and lag
    worst = 0.0
    for k in range(600):
        r = np.array([1.0 if k > 50 else 0.0, 0.5 if k > 200 else 0.0, 1.0, 0.0])
        y = plant.measure()
        a, b = fast.step(y, r), ref.step(y, r)
        worst = max(worst, np.abs(a.u - b[0]).max(),
                    np.abs(fast.law.W - ref.filter.gamma[4:]).max(),
                    np.abs(fast.law.dhat - ref.rbfnn.dhat).max())
        plant.step(a.u)
    assert np.abs(ref.filter.gamma[[7, 9]]).max() > 1e-4      # the lag weights moved
    assert worst < 1e-10
