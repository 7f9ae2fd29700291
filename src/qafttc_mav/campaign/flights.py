"""One campaign task: a flight and its row of results (pure functions of their inputs, so that
any engine and any worker count give the same table, value for value).

A row holds the case's axes, the controller and, from the flight and its fault-free twin:

- ``crashed``, ``crash_time_s``;
- ``detection_delay_s``: onset to the detection of the last faulted motor (null if any faulted
  motor is never detected, or the controller has no FDD);
- ``isolated``: within 2 s of onset the FDD detected exactly the faulted motors, no other;
- ``worst_estimate_error_after_2s``: the largest |gamma-hat - gamma| on any motor from onset +
  2 s to the end;
- ``false_detections``, ``false_alarm_max`` (as metrics.json);
- ``peak_deviation_m`` (largest distance to the twin in the 10 s after onset) and per axis;
- ``rms_x_m`` .. ``rms_psi_rad``, ``max_overshoot_{x,y,z}_m``, ``final_error_m``,
  ``thrust_margin``, ``gamma_hat_min``, ``gamma_hat_max``, ``uncertainty_fit_ratio`` and
  ``reconfigured_at_s`` (as metrics.json), ``reconfigured`` (the companion handed over to
  yaw-free flight);
- the uncertainty it flew: ``plant``, ``mass_scale``, ``thrust_gain_scale`` (the mean of the
  four motors'), ``inertia_scale`` (Campaign.case_axes);
- ``error``: the exception's text for a task that raised (its other results null).
"""

from __future__ import annotations

import atexit
import enum
import functools
import logging
import math
import os
import traceback
from multiprocessing import util
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ..afttcs.controller import design, load_controller_config
from ..analysis import metrics as M
from ..orchestration.pair import LockstepPair
from ..params import load_vehicle_config
from ..sim.runlog import RunLog
from ..sim.simulate import simulate_run
from ..statevec import IX, IY, IZ
from .spec import Campaign, Case, load_campaign

RESULT_COLUMNS = ("crashed", "crash_time_s", "detection_delay_s", "isolated",
                  "worst_estimate_error_after_2s", "false_detections", "false_alarm_max",
                  "peak_deviation_m", "peak_deviation_x_m", "peak_deviation_y_m",
                  "peak_deviation_z_m", "rms_x_m", "rms_y_m", "rms_z_m", "rms_psi_rad",
                  "max_overshoot_x_m", "max_overshoot_y_m", "max_overshoot_z_m", "final_error_m",
                  "thrust_margin", "gamma_hat_min", "gamma_hat_max", "uncertainty_fit_ratio",
                  "reconfigured", "reconfigured_at_s", "flight_s", "error")
AXIS_COLUMNS = ("motor", "n_motors", "loe", "onset_s", "delta_a", "seed", "plant", "mass_scale",
                "thrust_gain_scale", "inertia_scale")
COLUMNS = ("case_id", "controller") + AXIS_COLUMNS + RESULT_COLUMNS


class ResultKind(str, enum.Enum):
    TWIN = "twin"                  # a fault-free twin's arrays
    ROW = "row"                    # a case's row of the table (an error row when it failed)
    TWIN_ERROR = "twin-error"      # a twin that failed: why (text)


class TaskResult(NamedTuple):
    """What a task returns to the campaign's main process."""

    kind: ResultKind
    key: str
    payload: Any


@dataclass(frozen=True)
class Task:
    """What a worker needs: picklable, no open files."""
    campaign_path: str
    case: Case | None           # None: the twin of (controller, delta_a, seed)
    controller: str
    twin_key: tuple                  # Case.twin_key: (delta_a, seed[, variant])
    transport: str = "inprocess"     # or "mavlink": this worker's persistent lockstep pair

    @property
    def key(self) -> str:
        if self.case is None:
            extra = f":{self.twin_key[2]!r}" if len(self.twin_key) > 2 else ""
            return f"twin:{self.controller}:{self.twin_key[0]!r}:{self.twin_key[1]}{extra}"
        return f"{self.case.case_id}:{self.controller}"


@functools.lru_cache(maxsize=4)
def _context(campaign_path: str):
    # a crash is one of a campaign's results, not a warning to print (it is in the table)
    logging.getLogger("qafttc_mav.vehicle.plant").setLevel(logging.ERROR)
    return load_campaign(campaign_path), load_vehicle_config(), load_controller_config()


@functools.lru_cache(maxsize=8)
def _design(campaign_path: str, controller: str):
    _, vcfg, ccfg = _context(campaign_path)
    return design(p=vcfg.vehicle, cfg=ccfg, kind=controller)


_PAIRS: dict = {}        # (controller, dynamics) -> LockstepPair of this worker process (mavlink)


def _dynamics(plant: str) -> str:
    """The companion's --plant for flights on ``plant``: the rigid body's (its hand-over to
    yaw-free flight) or eq. 1's (LockstepPair)."""
    return "rigid_body" if plant == "rigid_body" else "nonlinear"


def _pair(controller: str, plant: str = "nonlinear"):
    """This worker's pair for ``controller`` whose companion flies ``plant``'s dynamics."""
    dynamics = _dynamics(plant)
    pair = _PAIRS.get((controller, dynamics))
    if pair is None:
        pair = _PAIRS[(controller, dynamics)] = LockstepPair(controller, plant=dynamics)
        # stopped when this worker exits: a process-pool worker runs multiprocessing's
        # finalizers but not atexit; a Ray worker or the main process runs atexit
        util.Finalize(pair, pair.close, exitpriority=10)
        atexit.register(pair.close)
    return pair


def stop_worker() -> None:
    """Stop this worker's lockstep pairs now (a worker told to end: runner._worker_stop)."""
    for pair in list(_PAIRS.values()):
        pair.close()
    _PAIRS.clear()


def fly(campaign: Campaign, case: Case | None, controller: str, twin_key, vcfg, ccfg, d,
        transport: str = "inprocess") -> RunLog:
    if case is None:
        case = Case("twin", (), 0.0, 0.0, twin_key[0], twin_key[1],
                    twin_key[2] if len(twin_key) > 2 else ())
        sc = campaign.flight(case, with_faults=False)
    else:
        sc = campaign.flight(case)
    if transport == "mavlink":
        try:
            return _pair(controller, sc.plant).fly(sc, case.seed)
        except Exception:
            bad = _PAIRS.pop((controller, _dynamics(sc.plant)), None)   # a failed pair is replaced
            if bad is not None:
                bad.close()
            raise
    return simulate_run(sc, vcfg, ccfg, controller, seed=case.seed, d=d)


def twin_arrays(run: RunLog) -> dict:
    return {"t": run.t, "x": run.x}


def twin_from_arrays(a: dict, controller: str) -> RunLog:
    n = len(a["t"])
    z = np.zeros((n, 4))
    return RunLog(controller, a["t"], z, a["x"], z, z, z)


def _f(v) -> float | None:
    return None if v is None or not math.isfinite(float(v)) else float(v)


def row_of(case: Case, controller: str, run: RunLog, twin: RunLog | None,
           axes: dict | None = None) -> dict:
    """The results of one faulted flight (see the module docstring); ``axes`` its columns
    (Campaign.case_axes; the case's own axes if not given)."""
    cm = M.controller_metrics(run, twin)
    onset = case.onset_s
    motors = set(case.motors)
    has_est = M.has_estimates(run)
    delays = [f["detection_delay_s"] for f in cm["faults"] if f["motor"] in motors and f["loe"] > 0]
    delay = max(delays) if has_est and delays and all(d is not None for d in delays) else None
    isolated = None
    worst = None
    if has_est:
        seen = {ev.motor for ev in run.detections
                if ev.kind == "detect" and onset - 1e-9 <= ev.t_s <= onset + 2.0}
        isolated = seen == motors
        k2 = M._at(run.t, onset + 2.0)
        if k2 is not None:
            err = np.abs(run.gamma_hat[k2:] - run.gamma[k2:])
            worst = _f(np.nanmax(err)) if np.isfinite(err).any() else None
    peak = {a: None for a in "xyz"}
    peak_norm = None
    if twin is not None:
        k0 = M._at(run.t, onset)
        k1 = M._at(run.t, onset + 10.0) or len(run.t)
        k1 = min(k1, len(twin.t))
        if k0 is not None and k0 < k1:
            dx = run.x[k0:k1][:, [IX, IY, IZ]] - twin.x[k0:k1][:, [IX, IY, IZ]]
            peak = {a: float(np.max(np.abs(dx[:, i]))) for i, a in enumerate("xyz")}
            peak_norm = float(np.max(np.linalg.norm(dx, axis=1)))
    rms = cm["rms_error_m"]
    ov = cm["max_overshoot_m"]
    return {
        "case_id": case.case_id, "controller": controller, **(axes or case.axes()),
        "crashed": bool(cm["crashed"]), "crash_time_s": _f(run.crash_time_s) if run.crashed else None,
        "detection_delay_s": _f(delay), "isolated": isolated,
        "worst_estimate_error_after_2s": worst,
        "false_detections": cm.get("false_detections"), "false_alarm_max": _f(cm.get("false_alarm_max")),
        "peak_deviation_m": peak_norm, "peak_deviation_x_m": peak["x"],
        "peak_deviation_y_m": peak["y"], "peak_deviation_z_m": peak["z"],
        "rms_x_m": rms["x"], "rms_y_m": rms["y"], "rms_z_m": rms["z"], "rms_psi_rad": rms["psi_rad"],
        "max_overshoot_x_m": ov["x"], "max_overshoot_y_m": ov["y"], "max_overshoot_z_m": ov["z"],
        "final_error_m": _f(cm["final_error_m"]),
        "thrust_margin": _f(cm["thrust_margin"]), "gamma_hat_min": _f(cm["gamma_hat_min"]),
        "gamma_hat_max": _f(cm["gamma_hat_max"]),
        "uncertainty_fit_ratio": _f(cm["uncertainty_fit_ratio"]),
        "reconfigured": cm["reconfigured_at_s"] is not None,
        "reconfigured_at_s": _f(cm["reconfigured_at_s"]),
        "flight_s": float(run.t[-1] + (run.t[1] - run.t[0])) if len(run.t) > 1 else 0.0,
        "error": None,
    }


def error_row(case: Case, controller: str, exc: BaseException | str,
              axes: dict | None = None) -> dict:
    row = {c: None for c in COLUMNS}
    row.update(case_id=case.case_id, controller=controller, **(axes or case.axes()))
    text = exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"
    row["error"] = text[:500]
    return row


def _chaos(task: Task) -> None:
    """Resilience testing: QAFTTC_CAMPAIGN_CHAOS="kill:c00003,raise:c00005" makes the worker
    die (os._exit) or raise on those cases, as a crashing flight would (tests use it)."""
    spec = os.environ.get("QAFTTC_CAMPAIGN_CHAOS", "")
    if not spec or task.case is None:
        return
    for item in spec.split(","):
        what, _, case_id = item.partition(":")
        if case_id == task.case.case_id:
            if what == "kill":
                os._exit(9)
            if what == "raise":
                raise RuntimeError(f"chaos: {case_id} raised on purpose")


def run_task(task: Task, twin: dict | None = None):
    """A twin task returns its arrays (TWIN), a case task its row (ROW). Exceptions of a case
    become an error row, a twin's a TWIN_ERROR: the campaign goes on."""
    try:
        _chaos(task)
        campaign, vcfg, ccfg = _context(task.campaign_path)
        d = _design(task.campaign_path, task.controller)
        if task.case is None:
            run = fly(campaign, None, task.controller, task.twin_key, vcfg, ccfg, d, task.transport)
            return TaskResult(ResultKind.TWIN, task.key, twin_arrays(run))
        run = fly(campaign, task.case, task.controller, task.twin_key, vcfg, ccfg, d,
                  task.transport)
        tw = twin_from_arrays(twin, task.controller) if twin is not None else None
        if not task.case.faulted:               # a fault-free flight is its own twin
            tw = run
        return TaskResult(ResultKind.ROW, task.key, row_of(task.case, task.controller, run, tw,
                                                           campaign.case_axes(task.case)))
    except Exception as exc:  # noqa: BLE001 - recorded in the table, the campaign goes on
        if task.case is None:
            return TaskResult(ResultKind.TWIN_ERROR, task.key,
                              f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}")
        try:
            axes = _context(task.campaign_path)[0].case_axes(task.case)
        except Exception:  # noqa: BLE001 - the row says why the flight failed, not this
            axes = None
        return TaskResult(ResultKind.ROW, task.key, error_row(task.case, task.controller, exc,
                                                              axes))
