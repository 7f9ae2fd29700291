"""sim/loop.py's compiled flight loop against simulate_run's Python loop: the same flight, bit
for bit, through fault onsets, reference changes, FDD events, a crash, a linear plant and the
rigid-body plant."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from qafttc_mav.faults import Fault
from qafttc_mav.scenario import load_scenario
from qafttc_mav.sim.simulate import _first_step_at, simulate_flight, simulate_run
from qafttc_mav.vehicle.plant import Plant


def _same_end(fa, fb):
    """Two flights (simulate_flight) ended in the same plant and controller state."""
    _same_flight(fa.log, fb.log)
    pa, pb, ca, cb = fa.plant, fb.plant, fa.ctrl, fb.ctrl
    assert (pa.t, pa.step_count, pa.on_ground, pa.crashed) == (pb.t, pb.step_count,
                                                              pb.on_ground, pb.crashed)
    assert np.array_equal(pa.x, pb.x) and np.array_equal(pa.u_applied, pb.u_applied)
    assert ca.steps == cb.steps
    assert np.array_equal(ca.state.data, cb.state.data)      # every slot of the controller


def _same_flight(a, b):
    for f in ("t", "r", "x", "u", "gamma", "gamma_hat"):
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f
    assert a.detections == b.detections
    assert (a.crashed, a.crash_time_s, a.crash_reason) == (b.crashed, b.crash_time_s,
                                                          b.crash_reason)
    assert a.fault_onsets == b.fault_onsets


@pytest.mark.parametrize("kind,tight", [("afttcs", False), ("mrac", False), ("afttcs", True)])
def test_the_compiled_loop_flies_scenario2_as_the_python_loop(vcfg, ccfg, kind, tight):
    sc = replace(load_scenario("scenario2"), duration_s=40.0)
    if tight:                                  # the gains' projection clips: bound_hits counts
        ccfg = replace(ccfg, adaptation=replace(ccfg.adaptation, bound_rel=0.0, bound_abs=1e-4))
    ticks = {True: [], False: []}
    runs = {c: simulate_flight(sc, vcfg, ccfg, kind, seed=3, compiled_loop=c,
                               progress=ticks[c].append) for c in (True, False)}
    _same_end(runs[True], runs[False])
    assert ticks[True] == ticks[False] and len(ticks[True]) == 4
    if tight:
        assert runs[True].ctrl.law.bound_hits > 0
    if kind == "afttcs":                       # the stretches stopped at FDD events
        assert len(runs[True].log.detections) >= 2


def test_the_compiled_loop_crashes_as_the_python_loop(vcfg, ccfg):
    sc = replace(load_scenario("scenario1"), duration_s=12.0, faults=(Fault(3.0, 2, 0.95),))
    a = simulate_flight(sc, vcfg, ccfg, "mrac", compiled_loop=True)
    b = simulate_flight(sc, vcfg, ccfg, "mrac", compiled_loop=False)
    assert a.log.crashed and a.log.crash_reason and a.plant.on_ground
    _same_end(a, b)


def test_the_compiled_loop_flies_the_rigid_body_as_the_python_loop(vcfg, ccfg):
    sc = replace(load_scenario("scenario2"), duration_s=40.0, plant="rigid_body")
    a = simulate_flight(sc, vcfg, ccfg, "afttcs", seed=3, compiled_loop=True)
    b = simulate_flight(sc, vcfg, ccfg, "afttcs", seed=3, compiled_loop=False)
    _same_end(a, b)
    assert np.array_equal(a.plant.rigid.s, b.plant.rigid.s)      # its own state too
    assert len(a.log.detections) >= 2 and not a.log.crashed


def test_the_compiled_loop_crashes_the_rigid_body_as_the_python_loop(vcfg, ccfg):
    sc = replace(load_scenario("scenario1"), duration_s=12.0, faults=(Fault(3.0, 2, 0.95),),
                 plant="rigid_body")
    a = simulate_flight(sc, vcfg, ccfg, "mrac", compiled_loop=True)
    b = simulate_flight(sc, vcfg, ccfg, "mrac", compiled_loop=False)
    assert a.log.crashed and a.log.crash_reason and a.plant.on_ground
    _same_end(a, b)
    assert np.array_equal(a.plant.rigid.s, b.plant.rigid.s)


def test_the_linear_plant_takes_the_python_loop(vcfg, ccfg):
    sc = replace(load_scenario("scenario1"), duration_s=4.0, plant="linear")
    _same_flight(simulate_run(sc, vcfg, ccfg, "afttcs"),
                 simulate_run(sc, vcfg, ccfg, "afttcs", compiled_loop=False))


def test_noise_drawn_at_once_is_the_noise_drawn_step_by_step(vcfg):
    a, b = Plant(vcfg, seed=8), Plant(vcfg, seed=8)
    block = a.noise(50)
    for k in range(50):
        assert np.array_equal(a.measured(block[k]), b.measure())
    assert np.array_equal(a.measure(), b.measure())      # both generators at the same place


@pytest.mark.parametrize("t_s", [0.0, 0.02, 1.0, 25.0, 25.01, 7.3333, 1e-10])
def test_first_step_at_matches_the_loops_test(t_s):
    dt = 0.02
    k = _first_step_at(t_s, dt)
    assert t_s <= k * dt + 1e-9 and (k == 0 or not t_s <= (k - 1) * dt + 1e-9)


def test_numba_caches_in_a_directory_named_by_the_kernel_sources():
    """A kernel compiled into another (period, fly_stretch) must not outlive an edit of it, or of
    a layout it reads, in numba's cache: the cache directory is named by a hash of every kernel
    source, and every module with a compiled function is among them."""
    import hashlib
    import os
    from pathlib import Path

    import numba.core.config
    import qafttc_mav
    here = Path(qafttc_mav.__file__).parent
    compiled = {str(f.relative_to(here)) for f in here.rglob("*.py") if "@njit" in f.read_text()}
    assert compiled <= set(qafttc_mav.KERNEL_SOURCES), compiled - set(qafttc_mav.KERNEL_SOURCES)
    h = hashlib.sha1()
    for rel in qafttc_mav.KERNEL_SOURCES:
        h.update((here / rel).read_bytes())
    want = f"numba-{h.hexdigest()[:12]}"
    assert Path(os.environ["NUMBA_CACHE_DIR"]).name == want
    assert Path(numba.core.config.CACHE_DIR).name == want
