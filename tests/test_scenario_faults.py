"""Fault schedules (faults are data: t, motor, loe) and when simulate applies them."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import scenario_dict, write_yaml
from qafttc_mav.faults import Fault, apply_loe, gamma_at
from qafttc_mav.scenario import load_scenario
from qafttc_mav.sim.simulate import simulate_run


def test_faults_gamma_at_before_at_after():
    faults = (Fault(2.0, 3, 0.3), Fault(1.0, 1, 0.25))     # unsorted on purpose
    np.testing.assert_array_equal(gamma_at(faults, 0.0), [0, 0, 0, 0])
    np.testing.assert_array_equal(gamma_at(faults, 1.0 - 1e-6), [0, 0, 0, 0])
    np.testing.assert_array_equal(gamma_at(faults, 1.0), [0.25, 0, 0, 0])      # at the onset
    np.testing.assert_array_equal(gamma_at(faults, 1.5), [0.25, 0, 0, 0])
    np.testing.assert_array_equal(gamma_at(faults, 2.0), [0.25, 0, 0.3, 0])
    np.testing.assert_array_equal(gamma_at(faults, 1e6), [0.25, 0, 0.3, 0])
    # floating-point time from k * dt: 50 * 0.02 is 1.0 but 0.02 summed 50 times is not
    t = sum([0.02] * 50)
    assert t != 1.0
    np.testing.assert_array_equal(gamma_at(faults, t), [0.25, 0, 0, 0])


def test_scenario2_schedule():
    s = load_scenario("scenario2")
    np.testing.assert_array_equal(s.gamma_at(24.98), [0, 0, 0, 0])
    np.testing.assert_array_equal(s.gamma_at(25.0), [0.25, 0, 0.30, 0])
    np.testing.assert_array_equal(s.gamma_at(49.98), [0.25, 0, 0.30, 0])
    np.testing.assert_array_equal(s.gamma_at(50.0), [0.25, 0, 0.30, 0.40])
    assert s.without_faults().faults == () and s.faults != ()


def test_scenario3_same_motor_changes_later():
    s = load_scenario("scenario3")
    assert s.delta_a == pytest.approx(-0.3)
    np.testing.assert_array_equal(s.gamma_at(14.98), [0, 0, 0, 0])
    np.testing.assert_array_equal(s.gamma_at(15.0), [0.20, 0, 0, 0])
    np.testing.assert_array_equal(s.gamma_at(40.0), [0.20, 0, 0, 0.30])
    np.testing.assert_array_equal(s.gamma_at(59.98), [0.20, 0, 0, 0.30])
    np.testing.assert_array_equal(s.gamma_at(60.0), [0.36, 0, 0, 0.30])   # worsens, not added
    np.testing.assert_array_equal(s.gamma_at(100.0), [0.36, 0, 0, 0.30])
    assert 60.0 in s.events() and 15.0 in s.events()


def test_reference_at_steps():
    s = load_scenario("scenario2")
    np.testing.assert_array_equal(s.reference_at(0.0), [0, 0, 1, 0])
    np.testing.assert_array_equal(s.reference_at(4.98), [0, 0, 1, 0])
    np.testing.assert_array_equal(s.reference_at(5.0), [1, 0, 1, 0])        # only x changes
    np.testing.assert_array_equal(s.reference_at(15.0), [1, 1, 1.5, 0])
    np.testing.assert_array_equal(s.reference_at(36.0), [0, 1, 1.5, 0])


def test_apply_loe_eq8():
    np.testing.assert_allclose(apply_loe(np.array([1.0, 2.0, 3.0, 4.0]), np.array([0, 0.5, 1, 0.25])),
                               [1.0, 1.0, 0.0, 3.0])


# -- simulate applies the fault at the control step at t ---------------------------------------

@pytest.fixture(scope="module")
def onset_runs(tmp_path_factory, vcfg, ccfg):
    d = tmp_path_factory.mktemp("onset")
    path = write_yaml(d / "onset.yaml", scenario_dict(
        duration_s=1.5, faults=[{"t_s": 1.0, "motor": 2, "loe": 0.3}]))
    s = load_scenario(path)
    run = simulate_run(s, vcfg, ccfg, "afttcs", seed=0)
    twin = simulate_run(s.without_faults(), vcfg, ccfg, "afttcs", seed=0)
    return s, run, twin


def test_simulate_records_fault_onset_at_exact_step(onset_runs, p):
    s, run, twin = onset_runs
    k_on = int(round(1.0 / p.dt_s))                  # step 50
    assert run.fault_onsets == [(pytest.approx(1.0, abs=1e-12), 2, 0.3)]
    assert run.t[k_on] == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(run.gamma[:k_on], 0.0)
    np.testing.assert_array_equal(run.gamma[k_on:, 1], 0.3)
    np.testing.assert_array_equal(run.gamma[:, [0, 2, 3]], 0.0)
    # recorded gamma equals the scenario's schedule at every sample
    np.testing.assert_array_equal(run.gamma, np.array([s.gamma_at(t) for t in run.t]))


def test_simulate_fault_takes_effect_on_that_step(onset_runs, p):
    _, run, twin = onset_runs
    k_on = int(round(1.0 / p.dt_s))
    # same seed: identical until the plant has integrated one period with the fault
    np.testing.assert_array_equal(run.x[:k_on + 1], twin.x[:k_on + 1])
    np.testing.assert_array_equal(run.u[:k_on + 1], twin.u[:k_on + 1])
    # the faulty motor's thrust is lower right after the faulted step
    assert run.x[k_on + 1, 13] < twin.x[k_on + 1, 13] - 1e-3
    assert twin.fault_onsets == []


def test_simulate_off_grid_fault_and_same_motor_change(tmp_path, vcfg, ccfg, p):
    path = write_yaml(tmp_path / "s.yaml", scenario_dict(
        duration_s=1.0, faults=[{"t_s": 0.41, "motor": 1, "loe": 0.2},
                                {"t_s": 0.8, "motor": 1, "loe": 0.36}]))
    run = simulate_run(load_scenario(path), vcfg, ccfg, "mrac", seed=0)
    # 0.41 s is between samples: applied at the first control step at or after it (0.42 s), and
    # the onset recorded is that actual time
    assert [(round(t, 9), m, g) for t, m, g in run.fault_onsets] == [(0.42, 1, 0.2), (0.8, 1, 0.36)]
    k1, k2 = 21, 40
    np.testing.assert_array_equal(run.gamma[:k1, 0], 0.0)
    np.testing.assert_array_equal(run.gamma[k1:k2, 0], 0.2)
    np.testing.assert_array_equal(run.gamma[k2:, 0], 0.36)
    assert np.all(np.isnan(run.gamma_hat))            # mrac reports no estimate
