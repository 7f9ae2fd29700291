"""The compiled control period (afttcs/period.py) against the numpy reference of the same
equations (tests/reference/controller.py), through lost states, unknown inputs, a fault and its
clearing, detections, the gains' projection and a turn through +/-pi (measured yaw wrapped, as
the companion's is); and what the kernels must not get wrong however rarely it flies."""

from dataclasses import replace

import numpy as np
import pytest

from qafttc_mav.afttcs.controller import TrackingController, design
from qafttc_mav.afttcs.heading import wrap_angle
from qafttc_mav.uncertainty import Uncertainty
from qafttc_mav.vehicle.plant import Plant
from reference.atskf import project_box as reference_projection
from reference.controller import ReferenceController, relative_loss


def _tight(ccfg):
    """Adaptation bounds so tight that the projection clips (law.bound_hits counts)."""
    return replace(ccfg, adaptation=replace(ccfg.adaptation, bound_rel=0.0, bound_abs=1e-4))


def _fly(vcfg, ccfg, kind, steps=900, payload=False):
    """The same flight through the compiled controller and the reference; the plant follows
    the compiled one's commands, both see the same states and applied inputs. ``payload``: a
    vehicle 25 % heavier than the controller's model (a common thrust deficit)."""
    p = vcfg.vehicle
    plant = Plant(vcfg, seed=4, uncertainty=Uncertainty(delta_a=-0.2,
                                                        mass_scale=1.25 if payload else 1.0))
    y0 = plant.measure()
    d = design(p, ccfg, kind)
    ctrl, ref = TrackingController(p, ccfg, kind, y0, d=d), ReferenceController(p, ccfg, kind, y0, d=d)
    worst, events, lost = 0.0, [], None
    for k in range(steps):
        if k == 250:
            plant.set_loe(3, 0.35)
        if k == 650:
            plant.set_loe(3, 0.0)                       # repaired: the detection clears
        yaw = 0.0 if k <= 100 else 3.0 if k <= 450 else -3.0   # through +pi the short way
        r = np.array([2.0 * (k > 40), -1.0 * (k > 400), 1.0 + 0.5 * (k > 600), yaw])
        y = plant.measure()
        y[10] = wrap_angle(y[10])
        if lost is not None:                   # this state arrives after lost ones
            applied, lost = lost + [plant.u_applied.copy()], None
        elif k % 97 == 50:                     # lose the next state (two periods)
            lost = [plant.u_applied.copy()]
            plant.step(ctrl.u_prev)
            continue
        elif k % 131 == 70:
            applied = [None]                   # the input of the last period is not known
        else:
            applied = [plant.u_applied.copy()] if k else None
        a = ctrl.step(y, r, applied)
        u, g, x_abs, e, _, ev = ref.step(y, r, applied)
        worst = max(worst, np.abs(a.u - u).max(), np.abs(a.x_hat - x_abs).max(),
                    abs(a.model_error - e),
                    0.0 if a.gamma_hat is None else np.abs(a.gamma_hat - g).max())
        assert [(e.motor, e.kind) for e in a.events] == [(e.motor, e.kind) for e in ev], k
        assert [e.gamma_hat for e in a.events] == pytest.approx([e.gamma_hat for e in ev])
        events += a.events
        plant.step(a.u)
        assert not plant.crashed
    return worst, events, ctrl, ref, plant


@pytest.mark.parametrize("kind,tight,payload", [("afttcs", False, False), ("mrac", False, False),
                                                ("afttcs", True, False), ("afttcs", False, True)])
def test_the_compiled_period_is_the_reference_through_losses_faults_and_a_turn(vcfg, ccfg, kind,
                                                                              tight, payload):
    worst, events, ctrl, ref, plant = _fly(vcfg, _tight(ccfg) if tight else ccfg, kind,
                                           payload=payload)
    print(f"PERIOD {kind}{' tight' if tight else ''}{' payload' if payload else ''}: worst "
          f"difference {worst:.2e}, events {[(e.motor, e.kind) for e in events]}")
    assert worst < 1e-9                 # the same algebra; summation order may differ
    for a, b in ((ctrl.law.K1, ref.gains.K1), (ctrl.law.xm, ref.xm), (ctrl.law.e1, ref.e1),
                 (ctrl.estimator.Px, ref.filter.Px), (ctrl.estimator.bias, ref.filter.gamma)):
        np.testing.assert_allclose(a, b, atol=1e-9, rtol=0)
    if kind == "afttcs":                        # the RBFNN learned, and gave the same Delta-hat
        np.testing.assert_allclose(ctrl.law.dhat, ref.rbfnn.dhat, atol=1e-9, rtol=0)
        assert np.abs(ctrl.law.W).max() > 1e-3
    assert plant.x[10] > np.pi + 0.05           # the flight went through +/-pi ...
    if tight:                                   # ... the projection clipped the gains ...
        assert ctrl.law.bound_hits == ref.gains.bound_hits > 0
    if kind == "afttcs":                        # ... and the FDD announced and cleared
        assert [e.kind for e in events if e.motor == 3][:1] == ["detect"]
        assert any(e.motor == 3 and e.kind == "clear" for e in events)
        assert all(e.motor == 3 for e in events if e.kind == "detect")
    thrust = [e for e in events if e.kind == "thrust"]
    if payload:                                 # the common deficit: announced once, as such
        assert len(thrust) == 1 and thrust[0].motor == 0
        assert 1.25 * ctrl.p.hover_input / ctrl.p.pwm_input_max == pytest.approx(
            thrust[0].gamma_hat, rel=0.1)
    else:
        assert thrust == []


def test_the_fault_estimate_is_projected_onto_its_range_in_its_covariance_metric():
    """atskf_kernel.project_box (the active set that meets the KKT conditions) against a
    bounded least-squares solver (scipy's BVLS) on correlated covariances: the same constrained
    optimum, the estimate kept where it is inside, and not a clip (a motor held at a bound
    moves a correlated one)."""
    from qafttc_mav.afttcs.atskf_kernel import GAMMA_HI, GAMMA_LO, project_box
    rng = np.random.default_rng(20)
    moved = 0
    for _ in range(300):
        M = rng.standard_normal((4, 4))
        Pg = M @ M.T * 10.0 ** rng.uniform(-5, -2) + 1e-6 * np.eye(4)
        g = rng.uniform(GAMMA_LO - 0.6, GAMMA_HI + 0.6, 4)
        got, want = project_box(g.copy(), Pg), reference_projection(g.copy(), Pg)
        assert np.all((got >= GAMMA_LO) & (got <= GAMMA_HI))
        np.testing.assert_allclose(got, want, atol=1e-7)
        moved += int(np.any(np.abs(got - np.clip(g, GAMMA_LO, GAMMA_HI)) > 1e-3))
        inside = rng.uniform(GAMMA_LO, GAMMA_HI, 4)
        assert np.array_equal(project_box(inside.copy(), Pg), inside)
    assert moved > 100                  # the metric matters: most cases are not the clip


def test_the_rbfnn_weights_beside_gamma_are_free_and_move_with_its_projection():
    """With the RBFNN's weights in the bias vector (p = 4 + weights), project_box bounds only
    the four faults: the weights are the minimum of the same cost (scipy's BVLS with them
    unbounded), so a fault held at a bound moves a correlated weight."""
    from qafttc_mav.afttcs.atskf_kernel import GAMMA_HI, GAMMA_LO, project_box
    rng = np.random.default_rng(21)
    moved = 0
    for _ in range(100):
        M = rng.standard_normal((9, 9))
        Pg = M @ M.T * 1e-3 + 1e-6 * np.eye(9)
        g = np.concatenate([rng.uniform(GAMMA_LO - 0.6, GAMMA_HI + 0.6, 4),
                            rng.uniform(-3.0, 3.0, 5)])
        got, want = project_box(g.copy(), Pg), reference_projection(g.copy(), Pg)
        assert np.all((got[:4] >= GAMMA_LO) & (got[:4] <= GAMMA_HI))
        np.testing.assert_allclose(got, want, atol=1e-7)
        moved += int(np.any(np.abs(got[4:] - g[4:]) > 1e-3))
    assert moved > 30


def test_the_parts_are_views_of_the_state_buffer(vcfg, ccfg):
    p = vcfg.vehicle
    plant = Plant(vcfg)
    ctrl = TrackingController(p, ccfg, "afttcs", plant.measure())
    info = ctrl.step(plant.measure(), np.array([0.0, 0.0, 1.0, 0.0]))
    info = ctrl.step(plant.measure(), np.array([0.0, 0.0, 1.0, 0.0]))
    for arr in (ctrl.estimator.Px, ctrl.estimator.gamma, ctrl.estimator.x, ctrl.law.xm,
                ctrl.law.K1, ctrl.law.W, ctrl.law.dhat, ctrl.monitor.detected):
        assert np.shares_memory(arr, ctrl.state.data)
    assert np.array_equal(info.gamma_hat, relative_loss(ctrl.estimator.gamma,
                                                         ctrl.monitor.common[0]))


def test_a_malformed_step_is_an_error_not_a_memory_read(vcfg, ccfg):
    p = vcfg.vehicle
    plant = Plant(vcfg)
    y = plant.measure()
    ctrl = TrackingController(p, ccfg, "afttcs", y)
    r = np.array([0.0, 0.0, 1.0, 0.0])
    ctrl.step(y, r)
    for args in ((y[:6], r), (y, r[:3]), (y, r, [np.zeros(3)]), (y, r, [None, np.zeros(5)])):
        with pytest.raises(ValueError, match="entries"):
            ctrl.step(*args)


def test_eq51_clips_gamma_hat_in_the_compiled_law(vcfg, ccfg):
    """An estimate above gamma_max (a motor lost, or a diverged filter) is compensated as
    gamma_max: the command is u / (1 - gamma_max), never u / (1 - gamma-hat) turned negative
    (then clamped to 0: the motor switched off) or beyond all bounds."""
    from qafttc_mav.afttcs.kernels import limited
    from qafttc_mav.afttcs.state import K
    p = vcfg.vehicle
    ctrl = TrackingController(p, ccfg, "afttcs", Plant(vcfg).measure())
    k = ctrl.consts.view("scal")
    gmax = k[K.gamma_max]
    for g in (gmax, 0.95, 1.0, 1.3, 5.0):
        u = np.full(4, 0.2 * p.pwm_input_max)
        limited(u, np.array([g, 0.0, 0.03, -0.5]), 0.0, k)
        assert u[0] == pytest.approx(min(0.2 * p.pwm_input_max / (1 - gmax), p.pwm_input_max))
        assert u[1] == u[2] == u[3] == pytest.approx(0.2 * p.pwm_input_max)   # deadband, < 0


def test_eq51_compensates_a_common_deficit_equally_and_a_fault_on_top_of_it(vcfg, ccfg):
    """A payload read as gamma-hat 0.30..0.33 on the four motors: every motor commanded
    u / (1 - c), c = 0.305 the common deficit (the mean of the two smallest); their spread below
    the deadband moves no motor against another. A motor at 0.5 on top of the same deficit: its
    relative loss 0.28 compensated as well."""
    from qafttc_mav.afttcs.kernels import common_mode, limited
    from qafttc_mav.afttcs.state import K
    p = vcfg.vehicle
    ctrl = TrackingController(p, ccfg, "afttcs", Plant(vcfg).measure())
    k = ctrl.consts.view("scal")
    u0 = 0.2 * p.pwm_input_max
    g = np.array([0.30, 0.32, 0.31, 0.33])
    c = common_mode(g, 0.0, k[K.detect])
    assert c == pytest.approx(0.305)
    u = np.full(4, u0)
    limited(u, g, c, k)
    assert u == pytest.approx(np.full(4, u0 / (1 - 0.305)))
    g = np.array([0.5, 0.30, 0.31, 0.31])
    u = np.full(4, u0)
    limited(u, g, 0.305, k)
    assert u[0] == pytest.approx(u0 / 0.5)                       # (1 - c)(1 - l) = 1 - 0.5
    assert u[1:] == pytest.approx(np.full(3, u0 / (1 - 0.305)))
