"""The fused step (afttcs/fused.py: one compiled call a period) against the step-by-step compiled
path it replaces: the same flight, bit for bit, through lost states, unknown inputs, a fault and
its clearing, detections, the gains' projection and a turn through +/-pi (measured yaw wrapped,
as the companion's is)."""

from dataclasses import replace

import numpy as np
import pytest

from qafttc_mav.afttcs.controller import TrackingController, design
from qafttc_mav.afttcs.heading import wrap_angle
from qafttc_mav.vehicle.plant import Plant


def _tight(ccfg):
    """Adaptation bounds so tight that the projection clips (gains.bound_hits counts)."""
    return replace(ccfg, adaptation=replace(ccfg.adaptation, bound_rel=0.0, bound_abs=1e-4))


def _fly(vcfg, ccfg, kind, fused, steps=900, switch_at=None):
    p = vcfg.vehicle
    plant = Plant(vcfg, delta_a=-0.2, seed=4)
    ctrl = TrackingController(p, ccfg, kind, plant.measure(), d=design(p, ccfg, kind))
    ctrl.fused = fused
    rng = np.random.default_rng(9)
    out, lost = [], None
    for k in range(steps):
        if k == 250:
            plant.set_loe(3, 0.35)
        if k == 650:
            plant.set_loe(3, 0.0)                       # repaired: the detection clears
        if switch_at is not None and k in switch_at:
            ctrl.use_kernel = not ctrl.use_kernel      # numpy reference for a while, and back
        # yaw 0 -> 3 rad, then -3 rad: the short way, through +pi
        yaw = 0.0 if k <= 100 else 3.0 if k <= 450 else -3.0
        r = np.array([2.0 * (k > 40), -1.0 * (k > 400), 1.0 + 0.5 * (k > 600), yaw])
        y = plant.measure()
        y[10] = wrap_angle(y[10])
        if lost is not None:                   # this state arrives after lost ones
            applied = lost + [plant.u_applied.copy()]
            lost = None
        elif k % 97 == 50:                     # lose the next state (two periods)
            lost = [plant.u_applied.copy()]
            plant.step(ctrl.u_prev)
            continue
        elif k % 131 == 70:
            applied = [None]                   # the input of the last period is not known
        else:
            applied = [plant.u_applied.copy()] if k else None
        info = ctrl.step(y, r, applied)
        out.append((info.u.copy(), None if info.gamma_hat is None else info.gamma_hat.copy(),
                    info.x_hat.copy(), info.model_error, info.rbfnn_applied, info.events))
        plant.step(info.u)
        if plant.crashed:
            break
    return out, ctrl, plant


def _state(ctrl):
    f = ctrl.filter
    arrays = [f.x_bar, f.gamma, f.Px, f.Pg, f.V, f.K_x, f.K_gamma, ctrl.xm, ctrl.e1,
              ctrl.r_shaped, ctrl.gains.K1, ctrl._nn_args.W, ctrl.unmodelled, ctrl.detected,
              ctrl.announced]
    return [np.array(a) for a in arrays] + [ctrl.gains.bound_hits, ctrl.steps]


@pytest.mark.parametrize("kind,tight", [("afttcs", False), ("mrac", False), ("afttcs", True)])
def test_fused_step_is_bit_identical_to_the_step_by_step_kernels(vcfg, ccfg, kind, tight):
    cfg = _tight(ccfg) if tight else ccfg
    a, ca, pa = _fly(vcfg, cfg, kind, fused=True)
    b, cb, pb = _fly(vcfg, cfg, kind, fused=False)
    assert len(a) == len(b) > 800 and not pa.crashed
    for sa, sb in zip(a, b):
        assert np.array_equal(sa[0], sb[0]) and np.array_equal(sa[2], sb[2])
        assert (sa[1] is None) == (sb[1] is None)
        if sa[1] is not None:
            assert np.array_equal(sa[1], sb[1])
        assert sa[3:] == sb[3:]
    for x, y in zip(_state(ca), _state(cb)):
        assert np.array_equal(x, y)
    # the flight went through +/-pi (the measured yaw jumped by about 2 pi)...
    assert pa.x[10] > np.pi + 0.05
    if tight:                                  # ... the projection clipped the gains ...
        assert ca.gains.bound_hits > 0
    if kind == "afttcs":                       # ... and the FDD announced and cleared
        events = [e for s in a for e in s[5]]
        assert any("motor 3 LOE" in e for e in events)
        assert "FDD: motor 3 fault cleared" in events


def test_the_attributes_are_views_of_the_fused_state(vcfg, ccfg):
    """After a fused period the Python attributes show what the compiled call wrote; after a
    period taken step by step (a lost state) the state is packed again."""
    out, ctrl, _ = _fly(vcfg, ccfg, "afttcs", fused=True, steps=60)
    buf = ctrl._S.data
    for arr in (ctrl.filter.Px, ctrl.filter.gamma, ctrl.xm, ctrl.gains.K1, ctrl.rbfnn.W):
        assert np.shares_memory(arr, buf)
    assert np.array_equal(out[-1][1], ctrl.filter.gamma)


def test_switching_to_the_numpy_reference_and_back_stays_on_it(vcfg, ccfg):
    a, ca, _ = _fly(vcfg, ccfg, "afttcs", fused=True, steps=500, switch_at=(150, 300))
    b, cb, _ = _fly(vcfg, ccfg, "afttcs", fused=False, steps=500, switch_at=(150, 300))
    assert len(a) == len(b) > 480            # lost states give no output
    assert all(np.array_equal(sa[0], sb[0]) for sa, sb in zip(a, b))
    for x, y in zip(_state(ca), _state(cb)):
        assert np.array_equal(x, y)


def test_a_malformed_step_is_an_error_not_a_memory_read(vcfg, ccfg):
    p = vcfg.vehicle
    plant = Plant(vcfg)
    y = plant.measure()
    ctrl = TrackingController(p, ccfg, "afttcs", y)
    r = np.array([0.0, 0.0, 1.0, 0.0])
    ctrl.step(y, r)
    for args in ((y[:6], r), (y, r[:3]), (y, r, [np.zeros(3)]),
                 (y, r, [None, np.zeros(5)])):      # the step-by-step path checks too
        with pytest.raises(ValueError, match="12, 4 and 4 entries"):
            ctrl.step(*args)
