"""The FDD texts a person reads (announcer.py): one per fault once its estimate settled, one
when it grows, one when it clears; every event stays in the data."""

import numpy as np
import pytest

from qafttc_mav.announcer import MAX_WAIT_S, SETTLE_S, FddAnnouncer
from qafttc_mav.events import Detection

DT = 0.02


def _fly(losses, events_at):
    """Step an announcer through per-step losses (rows) with the monitor's events at steps."""
    a, out = FddAnnouncer(0.1), []
    for k, loss in enumerate(losses):
        for ev in a.step(k * DT, loss, events_at.get(k, ())):
            out.append((round(k * DT, 2), ev))
    return out


def _ramp(n, start, end, k0, k1, motor=1):
    """Motor ``motor``'s loss: 0 before step k0, rising linearly to ``end`` at k1, then held."""
    g = np.zeros((n, 4))
    g[k0:k1, motor - 1] = np.linspace(start, end, k1 - k0)
    g[k1:, motor - 1] = end
    return g


def test_a_converging_fault_is_texted_once_with_its_settled_estimate():
    g = _ramp(200, 0.1, 0.3, 10, 60)           # detections at 0.1, 0.2, 0.3 as the monitor makes
    ev = {10: [Detection(1, "detect", 0.1)], 35: [Detection(1, "detect", 0.2)],
          60: [Detection(1, "detect", 0.3)]}
    texts = _fly(g, ev)
    assert len(texts) == 1, texts
    t, d = texts[0]
    assert d.motor == 1 and d.kind == "detect" and d.gamma_hat == pytest.approx(0.3)
    assert 60 * DT < t <= 60 * DT + SETTLE_S + 1e-9     # within 0.02 over the last 0.5 s


def test_a_fault_that_grows_is_texted_again_one_that_shrinks_is_not():
    g = _ramp(300, 0.3, 0.3, 10, 11)
    g[100:, 0] = 0.6                               # it worsens: texted again
    g[200:, 0] = 0.45                              # it recovers a little: not texted
    ev = {10: [Detection(1, "detect", 0.3)], 100: [Detection(1, "detect", 0.6)],
          200: [Detection(1, "detect", 0.45)]}
    texts = _fly(g, ev)
    assert [round(d.gamma_hat, 2) for _, d in texts] == [0.3, 0.6], texts


def test_a_clearing_is_texted_only_after_a_texted_detection():
    g = _ramp(200, 0.3, 0.3, 10, 11)
    g[120:, 0] = 0.0
    texts = _fly(g, {10: [Detection(1, "detect", 0.3)], 120: [Detection(1, "clear")]})
    assert [d.kind for _, d in texts] == ["detect", "clear"]
    blip = _ramp(200, 0.12, 0.12, 10, 11)          # detected, cleared before it settled
    blip[20:, 0] = 0.0
    assert _fly(blip, {10: [Detection(1, "detect", 0.12)], 20: [Detection(1, "clear")]}) == []


def test_an_estimate_that_never_settles_is_texted_after_the_longest_wait():
    n = 200
    g = np.zeros((n, 4))
    g[10:, 2] = 0.3 + 0.05 * np.sign(np.sin(np.arange(n - 10)))    # +-0.05 every step
    texts = _fly(g, {10: [Detection(3, "detect", 0.3)]})
    assert len(texts) == 1 and texts[0][1].motor == 3
    assert texts[0][0] == pytest.approx(10 * DT + MAX_WAIT_S, abs=DT)


def test_the_thrust_deficit_is_texted_as_it_comes():
    ev = Detection(0, "thrust", 0.62)
    assert _fly(np.zeros((3, 4)), {1: [ev]}) == [(0.02, ev)]
