"""The flight envelope (issue 7): both controllers fly any reference inside |x|, |y| <= 5 m,
0.3 <= z <= 3 m and any yaw, steps of any size in any order, with up to two LOE faults <= 0.4
and delta A down to -40 %, without a crash, and settle. In process (``simulate``), seeded."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from qafttc_mav.afttcs.heading import scheduled, wrap_angle
from qafttc_mav.analysis.metrics import scenario_metrics
from qafttc_mav.faults import Fault
from qafttc_mav.model.linear import actuator_model
from qafttc_mav.scenario import Reference, ReferenceStep, Scenario, load_scenario
from qafttc_mav.sim.simulate import simulate_run, simulate_with_twins
from qafttc_mav.statevec import IPSI, IX, IY, IZ

SETTLE_S = 12.0          # the last step is held this long before the end
TOL_M = 0.15             # settled: every axis within this of the reference at the end


def _random_scenario(rng: np.random.Generator, i: int) -> Scenario:
    steps, t = [], 2.0
    for _ in range(int(rng.integers(2, 5))):
        kw = {}
        if rng.random() < 0.8:
            kw.update(x=float(rng.uniform(-5, 5)), y=float(rng.uniform(-5, 5)))
        if rng.random() < 0.6:
            kw["z"] = float(rng.uniform(0.3, 3.0))
        if rng.random() < 0.6 or not kw:
            kw["psi"] = float(rng.uniform(-math.pi, math.pi))
        steps.append(ReferenceStep(t_s=t, **kw))
        t += float(rng.uniform(9.0, 14.0))
    faults = []
    for motor in rng.choice(4, size=int(rng.integers(0, 3)), replace=False):
        faults.append(Fault(float(rng.uniform(3.0, t)), int(motor) + 1,
                            float(rng.uniform(0.1, 0.4))))
    return Scenario(name=f"random{i}", description="", duration_s=t + SETTLE_S,
                    plant="nonlinear", delta_a=float(rng.uniform(-0.4, 0.0)),
                    initial_position_m=(0.0, 0.0, 1.0),
                    reference=Reference((0.0, 0.0, 1.0, 0.0), tuple(steps)),
                    faults=tuple(faults))


def _end_error(run) -> np.ndarray:
    k = len(run.t) - 1
    err = run.r[k] - run.x[k, [IX, IY, IZ, IPSI]]
    err[3] = wrap_angle(err[3])
    return np.abs(err)


@pytest.mark.parametrize("kind", ["afttcs", "mrac"])
def test_random_references_faults_and_uncertainty_fly_and_settle(vcfg, ccfg, kind):
    rng = np.random.default_rng(7)
    flights = [_random_scenario(rng, i) for i in range(6)]
    assert any(abs(s.delta_a) > 0.3 for s in flights) and any(len(s.faults) == 2 for s in flights)
    for sc in flights:
        run = simulate_run(sc, vcfg, ccfg, kind, seed=3)
        assert not run.crashed, f"{kind} crashed in {sc}: {run.crash_reason}"
        last = run.x[run.t > run.t[-1] - 2.0][:, [IX, IY, IZ]]
        assert np.ptp(last, axis=0).max() < 0.05, f"{kind} still moving at the end of {sc}"
        err = _end_error(run)
        # afttcs settles on the reference; the normal controller has no integral action and no
        # compensation, so a fault leaves it a steady offset (seen up to 0.24 m and 0.32 rad)
        tol, tol_psi = (TOL_M, 0.05) if kind == "afttcs" else (0.5, 0.5)
        assert err[:3].max() < tol and err[3] < tol_psi, f"{kind} did not settle in {sc}: {err}"


@pytest.mark.parametrize("name", ["large_setpoints", "large_setpoints_fault",
                                  "large_setpoints_uncertain"])
def test_large_setpoint_flights(vcfg, ccfg, name):
    """Issue 7's three large set-point flights: no crash, no false detection, and afttcs ends
    within 0.15 m of the reference."""
    sc = load_scenario(name)
    runs, twins = simulate_with_twins(sc, vcfg, ccfg, ("afttcs", "mrac"), seed=0)
    m = scenario_metrics(sc.name, 0, runs, twins)["controllers"]
    for kind in ("afttcs", "mrac"):
        assert not m[kind]["crashed"], kind
    assert m["afttcs"]["false_detections"] == 0
    assert _end_error(runs["afttcs"])[:3].max() < TOL_M
    for f in m["afttcs"]["faults"]:
        assert f["detection_delay_s"] is not None and f["detection_delay_s"] <= 0.5


def test_scheduled_model_is_eq1_linearised_at_the_heading(p):
    """T A T^T against a finite-difference linearisation of eq. 1 at a heading psi."""
    from qafttc_mav.vehicle.dynamics import state_derivative
    A0 = actuator_model(p).A
    psi = 1.1
    x0 = np.zeros(16)
    x0[IPSI] = psi
    x0[12:] = p.hover_thrust_n
    u = np.full(4, p.hover_input)
    h = 1e-6
    J = np.zeros((16, 16))
    for j in range(16):
        d = np.zeros(16)
        d[j] = h
        J[:, j] = (state_derivative(0, x0 + d, u, p) - state_derivative(0, x0 - d, u, p)) / (2 * h)
    A = scheduled(A0, math.cos(psi), math.sin(psi))
    rows = [1, 3]                     # the horizontal accelerations carry the heading
    cols = [6, 8]                     # roll and pitch
    np.testing.assert_allclose(A[np.ix_(rows, cols)], J[np.ix_(rows, cols)], rtol=1e-5, atol=1e-6)


def test_yaw_set_point_turns_the_short_way(vcfg, ccfg):
    steps = (ReferenceStep(t_s=1.0, psi=3.0), ReferenceStep(t_s=9.0, psi=-3.0))
    sc = Scenario(name="yaw", description="", duration_s=16.0, plant="nonlinear", delta_a=0.0,
                  initial_position_m=(0.0, 0.0, 1.0),
                  reference=Reference((0.0, 0.0, 1.0, 0.0), steps), faults=())
    run = simulate_run(sc, vcfg, ccfg, "afttcs", seed=0)
    assert not run.crashed
    psi = run.x[:, IPSI]
    # from 3 rad to -3 rad the short way is +0.28 rad through pi, not -6 rad back through 0
    assert psi.max() > math.pi and psi[run.t > 9.0].min() > 2.5
    assert _end_error(run)[3] < 0.05


def test_fast_manoeuvres_do_not_read_as_faults(vcfg, ccfg):
    """At 3 m/s (x, y) and 2 m/s (z) the tilt costs thrust (U1 cos phi cos theta) and the
    excess thrust tilts the horizontal acceleration: eq. 1's remainder over the linear model.
    The ATSKF predicts with it, so these manoeuvres are not read as LOE faults (without it: 5
    false detections on all four motors, false_alarm_max 0.128)."""
    fast = replace(ccfg, reference_rate_limit=(3.0, 3.0, 2.0, 2.0))
    sc = load_scenario("large_setpoints")
    runs, twins = simulate_with_twins(sc, vcfg, fast, ("afttcs",), seed=0)
    m = scenario_metrics(sc.name, 0, runs, twins)["controllers"]["afttcs"]
    assert not m["crashed"]
    assert m["false_detections"] == 0
    assert m["false_alarm_max"] < 0.05


def test_a_rate_limited_motor_raises_its_thrust_noise(p, ccfg):
    """Eq. 6's rate limit is outside the ATSKF's linear motor model: a motor commanded to jump
    gets Q^x = q_thrust_unmodelled on its thrust, for unmodelled_hold_steps periods after."""
    from qafttc_mav.afttcs.controller import TrackingController
    y = np.zeros(12)
    y[IZ] = 1.0
    ctrl = TrackingController(p, ccfg, "afttcs", y)
    ctrl.step(y, np.array([0.0, 0.0, 1.0, 0.0]))
    hover = np.full(4, p.hover_input)

    from qafttc_mav.afttcs.kernels import model_terms
    unmodelled = ctrl.estimator.unmodelled

    def noise(u):
        Q, _ = model_terms(ctrl.estimator.x, ctrl.estimator.gamma, u, unmodelled, True, 1.0, 0.0,
                           ctrl.consts.view("q0"), ctrl.consts.view("fdd"))
        return np.diag(Q)
    q = noise(hover)
    assert np.all(q[12:] < ccfg.fdd.q_thrust_unmodelled)
    jump = hover.copy()
    jump[1] = p.pwm_input_max                     # K omega du = 1800 * 0.031 = 56 N/s > 40
    q = noise(jump)
    assert q[13] == ccfg.fdd.q_thrust_unmodelled and np.all(q[[12, 14, 15]] < q[13])
    for _ in range(ccfg.fdd.unmodelled_hold_steps):
        q = noise(hover)
        assert q[13] == ccfg.fdd.q_thrust_unmodelled
    q = noise(hover)
    assert q[13] < ccfg.fdd.q_thrust_unmodelled
