"""The metrics of DESIGN section 4, computed from RunLogs (the same code for in-process and
MAVLink runs).

- ``rms_error_m``: RMS of reference minus true output over the whole run (x, y, z in m, psi in rad).
- per fault (actual onset time as the vehicle applied it):
  ``estimate_abs_error.after_2s`` / ``after_5s``: |gamma-hat - gamma| of the faulted motor 2 s / 5 s
  after onset; ``time_to_within_0p05_s``: how long after onset the estimate enters and stays within
  0.05 of the truth, until that motor's next fault or the end of the run (null if never);
  ``peak_deviation_m``: largest |position - twin position| per axis in the 10 s after onset, the
  twin being the fault-free run of the same scenario, seed and controller.
- ``false_alarm_max``: largest |gamma-hat_i| on a motor with no fault at that time, not counting the
  2 s after any fault onset.
Estimates are null for a controller that has none (mrac).
"""

from __future__ import annotations

import math

import numpy as np

from ..sim.runlog import RunLog
from ..statevec import IPSI, IX, IY, IZ

AXES = {"x": IX, "y": IY, "z": IZ}


def _at(t: np.ndarray, when: float) -> int | None:
    k = int(np.searchsorted(t, when - 1e-9))
    return k if k < len(t) else None


def _num(v) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def rms_errors(run: RunLog) -> dict:
    err = run.r - run.x[:, [IX, IY, IZ, IPSI]]
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    return {"x": float(rms[0]), "y": float(rms[1]), "z": float(rms[2]), "psi_rad": float(rms[3])}


def fault_metrics(run: RunLog, twin: RunLog | None, onset: tuple[float, int, float],
                  all_onsets: list[tuple[float, int, float]]) -> dict:
    t0, motor, loe = onset
    m = motor - 1
    has_est = not np.all(np.isnan(run.gamma_hat))
    out = {"t_s": float(t0), "motor": int(motor), "loe": float(loe)}
    est = {"after_2s": None, "after_5s": None}
    ttw = None
    if has_est:
        err = np.abs(run.gamma_hat[:, m] - run.gamma[:, m])
        for key, dt in (("after_2s", 2.0), ("after_5s", 5.0)):
            k = _at(run.t, t0 + dt)
            est[key] = _num(err[k]) if k is not None else None
        later = [o[0] for o in all_onsets if o[1] == motor and o[0] > t0 + 1e-9]
        k0 = _at(run.t, t0)
        k1 = _at(run.t, min(later)) if later else len(run.t)
        k1 = len(run.t) if k1 is None else k1
        window = err[k0:k1]
        bad = np.nonzero(window > 0.05)[0]
        if len(window) and (len(bad) == 0 or bad[-1] < len(window) - 1):
            ttw = 0.0 if len(bad) == 0 else float(run.t[k0 + bad[-1] + 1] - t0)
    out["estimate_abs_error"] = est
    out["time_to_within_0p05_s"] = ttw
    peak = {a: None for a in AXES}
    if twin is not None:
        k0 = _at(run.t, t0)
        k1 = _at(run.t, t0 + 10.0) or len(run.t)
        n = min(len(run.t), len(twin.t))
        k1 = min(k1, n)
        if k0 is not None and k0 < k1:
            for a, i in AXES.items():
                peak[a] = float(np.max(np.abs(run.x[k0:k1, i] - twin.x[k0:k1, i])))
    out["peak_deviation_m"] = peak
    return out


def false_alarm_max(run: RunLog) -> float | None:
    if np.all(np.isnan(run.gamma_hat)):
        return None
    mask = run.gamma == 0.0
    for t0, _, _ in run.fault_onsets:
        mask[(run.t >= t0 - 1e-9) & (run.t < t0 + 2.0 - 1e-9)] = False
    vals = np.abs(run.gamma_hat)[mask]
    vals = vals[~np.isnan(vals)]          # steps with no estimate recorded (real-time start)
    return float(vals.max()) if vals.size else 0.0


def controller_metrics(run: RunLog, twin: RunLog | None) -> dict:
    return {
        "rms_error_m": rms_errors(run),
        "crashed": bool(run.crashed),
        "faults": [fault_metrics(run, twin, o, run.fault_onsets) for o in run.fault_onsets],
        "false_alarm_max": false_alarm_max(run),
    }


def scenario_metrics(name: str, seed: int, runs: dict, twins: dict) -> dict:
    return {"scenario": name, "seed": int(seed),
            "controllers": {k: controller_metrics(r, twins.get(k)) for k, r in runs.items()}}


def format_table(metrics: dict) -> str:
    """A short human table of the metrics."""
    lines = [f"scenario {metrics['scenario']}  seed {metrics['seed']}"]
    ctrls = metrics["controllers"]
    lines.append(f"{'':28s}" + "".join(f"{k:>12s}" for k in ctrls))
    def row(label, get):
        vals = []
        for c in ctrls.values():
            v = get(c)
            vals.append(f"{'-':>12s}" if v is None else (f"{v:>12.4f}" if isinstance(v, float) else f"{str(v):>12s}"))
        lines.append(f"{label:28s}" + "".join(vals))
    for a in ("x", "y", "z", "psi_rad"):
        row(f"rms error {a}", lambda c, a=a: c["rms_error_m"][a])
    row("crashed", lambda c: c["crashed"])
    row("false alarm max", lambda c: c["false_alarm_max"])
    first = next(iter(ctrls.values()))
    for i, f in enumerate(first["faults"]):
        tag = f"fault m{f['motor']} {f['loe']:.2f} @{f['t_s']:.1f}s"
        row(f"{tag} err 2s", lambda c, i=i: c["faults"][i]["estimate_abs_error"]["after_2s"])
        row(f"{tag} err 5s", lambda c, i=i: c["faults"][i]["estimate_abs_error"]["after_5s"])
        for a in ("x", "y", "z"):
            row(f"{tag} peak dev {a}", lambda c, i=i, a=a: c["faults"][i]["peak_deviation_m"][a])
    return "\n".join(lines)
