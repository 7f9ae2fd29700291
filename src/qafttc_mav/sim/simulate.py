"""``qafttc-mav simulate``: plant and controller in one process, no MAVLink.

Timing per control step k (t = k dt), the same in lockstep MAVLink runs: faults and reference
changes scheduled at t take effect at step k; the measurement of the state at t is taken, the
controller answers with u_k, and the plant advances to t + dt with u_k held.
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np

from ..afttcs.controller import ControllerConfig, Design, TrackingController, design
from ..params import VehicleConfig
from ..scenario import Scenario
from ..statevec import VehicleState
from ..vehicle.plant import Plant
from .runlog import RunLog, RunRecorder, parse_detection

log = logging.getLogger(__name__)


def simulate_run(scenario: Scenario, vcfg: VehicleConfig, ccfg: ControllerConfig, kind: str,
                 seed: int = 0, progress: Callable[[float], None] | None = None,
                 d: Design | None = None) -> RunLog:
    p = vcfg.vehicle
    plant = Plant(vcfg, delta_a=scenario.delta_a, kind=scenario.plant, seed=seed,
                  initial=VehicleState.hover(scenario.initial_position_m,
                                             p.hover_thrust_n))
    n_steps = int(round(scenario.duration_s / p.dt_s))
    rec = RunRecorder(kind, n_steps, p.pwm_input_max)
    ctrl = None
    onsets = []
    crash_t = None
    detections = []
    pending = sorted(scenario.faults, key=lambda f: f.t_s)
    ref_times = sorted(s.t_s for s in scenario.reference.steps)
    for k in range(n_steps):
        t = k * p.dt_s
        while pending and pending[0].t_s <= t + 1e-9:
            f = pending.pop(0)
            plant.set_loe(f.motor, f.loe)
            onsets.append((t, f.motor, f.loe))
        y = plant.measure()
        if ctrl is None:
            ctrl = TrackingController(p, ccfg, kind, y, d=d)
        if k == 0 or (ref_times and ref_times[0] <= t + 1e-9):
            while ref_times and ref_times[0] <= t + 1e-9:
                ref_times.pop(0)
            r = scenario.reference_at(t)          # it changes only at its steps' times
        info = ctrl.step(y, r, [plant.u_applied] if k else None)  # the input it applied
        for text in info.events:
            ev = parse_detection(text)
            if ev is not None:
                detections.append((t, *ev))
        rec.add(t, r, plant.x, info.u, plant.gamma, info.gamma_hat)
        plant.step(info.u)
        if plant.crashed and crash_t is None:
            crash_t = plant.t
        if progress is not None and k % 500 == 0:
            progress(k / n_steps)
    return rec.finish(plant.crashed, crash_t, plant.crash_reason, onsets, detections)


def simulate_with_twins(scenario: Scenario, vcfg: VehicleConfig, ccfg: ControllerConfig,
                        kinds: tuple[str, ...], seed: int = 0,
                        progress: Callable[[str], None] | None = None):
    """Each controller's run and, if the scenario has faults, its fault-free twin."""
    runs, twins = {}, {}
    for kind in kinds:
        d = design(p=vcfg.vehicle, cfg=ccfg, kind=kind)
        if progress:
            progress(f"{scenario.name}: {kind}")
        runs[kind] = simulate_run(scenario, vcfg, ccfg, kind, seed, d=d)
        if scenario.faults:
            if progress:
                progress(f"{scenario.name}: {kind} fault-free twin")
            twins[kind] = simulate_run(scenario.without_faults(), vcfg, ccfg, kind, seed, d=d)
    return runs, twins


__all__ = ["simulate_run", "simulate_with_twins", "RunLog", "np"]
