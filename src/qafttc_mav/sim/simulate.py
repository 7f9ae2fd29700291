"""``qafttc-mav simulate``: plant and controller in one process, no MAVLink.

Timing per control step k (t = k dt), the same in lockstep MAVLink runs: faults and reference
changes scheduled at t take effect at step k; the measurement of the state at t is taken, the
controller answers with u_k, and the plant advances to t + dt with u_k held.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..afttcs.controller import ControllerConfig, Design, TrackingController, design
from ..model.model_error import model_error_truth
from ..params import VehicleConfig
from ..scenario import Scenario
from ..statevec import VehicleState
from ..vehicle.plant import Plant
from .loop import N_RES, R_EVENT, R_K, R_ON_GROUND, R_VALUE, STRETCH, fly_stretch
from .runlog import RunLog, RunRecorder

log = logging.getLogger(__name__)
PROGRESS_EVERY = 500            # periods between progress calls


def simulate_run(scenario: Scenario, vcfg: VehicleConfig, ccfg: ControllerConfig, kind: str,
                 seed: int = 0, progress: Callable[[float], None] | None = None,
                 d: Design | None = None, compiled_loop: bool = True) -> RunLog:
    """One flight's record. ``compiled_loop``: fly the stretches between scheduled events in
    sim/loop.py's compiled loop (the same flight bit for bit; False: every period in Python)."""
    return simulate_flight(scenario, vcfg, ccfg, kind, seed, progress, d, compiled_loop).log


@dataclass(frozen=True)
class Flight:
    """A flight's record, and its plant and controller as they ended."""

    log: RunLog
    plant: Plant
    ctrl: TrackingController


def simulate_flight(scenario: Scenario, vcfg: VehicleConfig, ccfg: ControllerConfig, kind: str,
                    seed: int = 0, progress: Callable[[float], None] | None = None,
                    d: Design | None = None, compiled_loop: bool = True) -> Flight:
    """:func:`simulate_run`, keeping the plant and the controller."""
    p = vcfg.vehicle
    plant = Plant(vcfg, uncertainty=scenario.truth, kind=scenario.plant, seed=seed,
                  initial=VehicleState.hover(scenario.initial_position_m,
                                             p.hover_thrust_n))
    n_steps = int(round(scenario.duration_s / p.dt_s))
    d = d if d is not None else design(p, ccfg, kind)
    rows = ccfg.rbfnn.output_index
    rec = RunRecorder(kind, n_steps, p.pwm_input_max, len(rows))
    noise = plant.noise(n_steps)                  # what plant.measure() would draw, step by step
    plant_args = plant.stretch_args() if compiled_loop else None
    ctrl = None
    onsets = []
    crash_t = None
    detections = []
    pending = sorted(scenario.faults, key=lambda f: f.t_s)
    ref_times = sorted(s.t_s for s in scenario.reference.steps)
    k = 0
    while k < n_steps:
        t = k * p.dt_s
        while pending and pending[0].t_s <= t + 1e-9:
            f = pending.pop(0)
            plant.set_loe(f.motor, f.loe)
            onsets.append((t, f.motor, f.loe))
        if k == 0 or (ref_times and ref_times[0] <= t + 1e-9):
            while ref_times and ref_times[0] <= t + 1e-9:
                ref_times.pop(0)
            r = np.asarray(scenario.reference_at(t), dtype=float)   # it changes only here
            if r.shape != (4,):                   # the compiled loop reads it unchecked
                raise ValueError(f"{scenario.name}: the reference at {t:.2f} s has shape "
                                 f"{r.shape}, not (4,)")
        ctrl_args = ctrl.stretch_args() if ctrl is not None and plant_args is not None else None
        if ctrl_args is not None:
            # up to the next scheduled event, in one compiled call (sim/loop.py)
            end = min([n_steps] + [_first_step_at(x, p.dt_s) for x in
                                   (pending[0].t_s if pending else None,
                                    ref_times[0] if ref_times else None) if x is not None])
            end = min(end, (k // STRETCH + 1) * STRETCH)   # Python again every 10 ms or so
            res = np.empty(N_RES)
            fly_stretch(k, max(end, k + 1), p.dt_s, r, noise,
                        (plant.x, plant.gamma, plant.u_applied), (*plant_args, plant.crashed),
                        ctrl_args, (rec.t, rec.r, rec.x, rec.u, rec.gamma, rec.gamma_hat,
                                     rec.thrust_margin, rec.delta_hat),
                        kind != "mrac", d.features.rbfnn, res)
            k_next = int(res[R_K])
            rec.k = k_next
            _add_detections(detections, (k_next - 1) * p.dt_s, ctrl.after_stretch())
            plant.after_stretch(k_next - k, int(res[R_EVENT]), float(res[R_VALUE]),
                                bool(res[R_ON_GROUND]))
        else:
            y = plant.measured(noise[k])
            if ctrl is None:
                ctrl = TrackingController(p, ccfg, kind, y, d=d,
                                          yaw_free=scenario.plant == "rigid_body",
                                          rotor=vcfg.rotor)
            info = ctrl.step(y, r, [plant.u_applied] if k else None)  # the input it applied
            _add_detections(detections, t, info.events)
            rec.add(t, r, plant.x, info.u, plant.gamma, info.gamma_hat, info.thrust_margin,
                    info.delta_hat)
            plant.step(info.u)
            k_next = k + 1
        if plant.crashed and crash_t is None:
            crash_t = plant.t
        if progress is not None:                  # after every 500th period, as before
            for m in range(-(-k // PROGRESS_EVERY) * PROGRESS_EVERY, k_next, PROGRESS_EVERY):
                progress(m / n_steps)
        k = k_next
    truth = model_error_truth(rec.x[:rec.k], rec.u[:rec.k], rec.gamma[:rec.k], d.Ad, d.Bd,
                              p.hover_input, p.hover_thrust_n, rows, p.dt_s) \
        if d.features.rbfnn else None              # nothing to compare without a network
    return Flight(rec.finish(plant.crashed, crash_t, plant.crash_reason, onsets, detections,
                             truth), plant, ctrl)


def _add_detections(detections: list, t: float, events) -> None:
    """A period's detections, at its time ``t``."""
    detections.extend(ev.at(t) for ev in events)


def _first_step_at(t_s: float, dt: float) -> int:
    """The first step k whose time k dt reaches t_s (the loop's test: t_s <= k dt + 1e-9)."""
    k = max(0, math.ceil((t_s - 1e-9) / dt))
    while k > 0 and t_s <= (k - 1) * dt + 1e-9:
        k -= 1
    while not t_s <= k * dt + 1e-9:
        k += 1
    return k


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


__all__ = ["simulate_run", "simulate_flight", "Flight", "simulate_with_twins", "RunLog", "np"]
