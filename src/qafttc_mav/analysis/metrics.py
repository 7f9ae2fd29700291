"""The metrics of docs/metrics.md, computed from RunLogs (the same code for in-process and
MAVLink runs).

Per controller:

- ``rms_error_m``: RMS of reference minus true output over the whole run (x, y, z in m, psi in rad).
- ``crashed``: the vehicle crashed (tilt or hard touch-down).
- ``false_alarm_max``: largest |gamma-hat_i| on a motor with no fault at that time, not counting the
  2 s after any fault onset.
- ``false_detections``: number of FDD "detect" events naming a motor whose true gamma is 0 at the
  event's step.
- ``reconfigured_at_s``: the time of the first hand-over to yaw-free flight after a motor loss
  (event "yaw_free": afttcs/relaxed_hover.py), null if none.
- ``max_overshoot_m`` {x, y, z}: per axis, the largest excursion beyond a reference step's target,
  in the step's direction, from the step until the next step on that axis (or the end). A step is
  a control step where the reference on that axis changes (the initial reference is no step); an
  excursion that never passes the target counts 0; 0.0 on an axis without a step.

Per fault event (actual onset time as the vehicle applied it; "window" = from onset until that
motor's next fault event or the end of the run):

- ``estimate_abs_error.after_2s`` / ``after_5s``: |gamma-hat - gamma| of the faulted motor at the
  one sample 2 s / 5 s after onset; ``max_after_2s``: the worst |gamma-hat - gamma| of that motor
  over the window from onset + 2 s on (null if the window ends before onset + 2 s).
- ``time_to_within_0p05_s``: how long after onset the estimate enters and stays within 0.05 of the
  truth over the window (null if never).
- ``detection_delay_s``: onset to the first FDD "detect" event naming that motor within the
  window (for a repair, loe = 0: to the first "clear" event); null if none.
- ``peak_deviation_m``: largest |position - twin position| per axis in the 10 s after onset, the
  twin being the fault-free run of the same scenario, seed and controller.

Estimate figures (estimate errors, time to within, detection delay, false alarms, false
detections) are null for a controller that has no estimate (all gamma-hat NaN, as mrac).

Over several seeds (``seed_summary``), every numeric leaf becomes {mean, std, worst, n, nulls} and
every boolean leaf {count, any, n}; see ``summarize_leaf``.
"""

from __future__ import annotations

import math

import numpy as np

from ..sim.runlog import RunLog
from ..statevec import IPSI, IX, IY, IZ

AXES = {"x": IX, "y": IY, "z": IZ}
REF_COLUMN = {"x": 0, "y": 1, "z": 2}
FAULT_ID_KEYS = ("t_s", "motor", "loe")


def _at(t: np.ndarray, when: float) -> int | None:
    k = int(np.searchsorted(t, when - 1e-9))
    return k if k < len(t) else None


def _num(v) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def has_estimates(run: RunLog) -> bool:
    return not np.all(np.isnan(run.gamma_hat))


def rms_errors(run: RunLog) -> dict:
    err = run.r - run.x[:, [IX, IY, IZ, IPSI]]
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    return {"x": float(rms[0]), "y": float(rms[1]), "z": float(rms[2]), "psi_rad": float(rms[3])}


FINAL_WINDOW_S = 2.0


def final_error(run: RunLog) -> float:
    """Mean distance |position - reference| (m, 3-D) over the last FINAL_WINDOW_S of the flight:
    where the vehicle settled."""
    n = len(run.t)
    dt = float(run.t[1] - run.t[0]) if n > 1 else 1.0
    k = max(0, n - max(1, int(round(FINAL_WINDOW_S / dt))))
    err = run.r[k:, :3] - run.x[k:][:, [IX, IY, IZ]]
    return float(np.mean(np.linalg.norm(err, axis=1)))


def thrust_margin(run: RunLog) -> float | None:
    """Mean over the last FINAL_WINDOW_S of the FDD's hover thrust over the maximum (null
    without an FDD)."""
    m = run.thrust_margin
    if m is None or not np.isfinite(m).any():
        return None
    n = len(m)
    dt = float(run.t[1] - run.t[0]) if n > 1 else 1.0
    tail = m[max(0, n - max(1, int(round(FINAL_WINDOW_S / dt)))):]
    return _num(float(np.nanmean(tail))) if np.isfinite(tail).any() else None


AIRBORNE_M = 0.1          # "after take-off": from the first step the vehicle is above this


def uncertainty_fit_ratio(run: RunLog) -> float | None:
    """RMS |Delta-hat - Delta| / RMS |Delta| over the second half of the flight (the network's
    output rows; Delta: model/model_error.py), on periods flown above AIRBORNE_M before any
    crash. Null without a network, without the truth (MAVLink runs), or with no such period."""
    dh, dt_ = run.delta_hat, run.delta_true
    if dh is None or dt_ is None or dh.shape != dt_.shape or not dh.shape[1] \
            or not np.isfinite(dh).any():
        return None
    n = len(run.t)
    k = np.arange(n)
    z = run.x[:, IZ]
    up = np.zeros(n, dtype=bool)
    up[:-1] = (z[:-1] > AIRBORNE_M) & (z[1:] > AIRBORNE_M)
    keep = (k >= n // 2) & up & np.isfinite(dh).all(axis=1) & np.isfinite(dt_).all(axis=1)
    if run.crashed and run.crash_time_s is not None:
        keep &= run.t < run.crash_time_s
    if not keep.any():
        return None
    den = float(np.sqrt(np.mean(np.sum(dt_[keep] ** 2, axis=1))))
    num = float(np.sqrt(np.mean(np.sum((dh[keep] - dt_[keep]) ** 2, axis=1))))
    return _num(num / den) if den > 0.0 else None


def gamma_hat_range(run: RunLog) -> tuple[float | None, float | None]:
    """The smallest and largest LOE estimate over all motors and every step from take-off on
    (null without estimates, or if it never took off)."""
    if not has_estimates(run):
        return None, None
    up = np.flatnonzero(run.x[:, IZ] > AIRBORNE_M)
    if not len(up):
        return None, None
    g = run.gamma_hat[up[0]:]
    g = g[np.isfinite(g)]
    return (float(g.min()), float(g.max())) if g.size else (None, None)


def _window_end(run: RunLog, t0: float, motor: int,
                all_onsets: list[tuple[float, int, float]]) -> tuple[float | None, int]:
    """Time of that motor's next fault event after ``t0`` (None if none) and the step index where
    the window ends (exclusive)."""
    later = [o[0] for o in all_onsets if o[1] == motor and o[0] > t0 + 1e-9]
    t_next = min(later) if later else None
    k1 = _at(run.t, t_next) if t_next is not None else None
    return t_next, len(run.t) if k1 is None else k1


def detection_delay(run: RunLog, onset: tuple[float, int, float],
                    all_onsets: list[tuple[float, int, float]]) -> float | None:
    """Onset to the first event naming the motor at or after onset and before that motor's next
    fault event: "detect" for a fault (loe > 0), "clear" for a repair (loe = 0)."""
    t0, motor, loe = onset
    want = "detect" if loe > 0.0 else "clear"
    t_next, _ = _window_end(run, t0, motor, all_onsets)
    for ev in sorted(run.detections):
        t, m, kind = ev.t_s, ev.motor, ev.kind
        if m == motor and kind == want and t >= t0 - 1e-9 and (t_next is None or t < t_next - 1e-9):
            return round(max(0.0, float(t - t0)), 9)
    return None


def fault_metrics(run: RunLog, twin: RunLog | None, onset: tuple[float, int, float],
                  all_onsets: list[tuple[float, int, float]]) -> dict:
    t0, motor, loe = onset
    m = motor - 1
    has_est = has_estimates(run)
    out = {"t_s": float(t0), "motor": int(motor), "loe": float(loe)}
    est = {"after_2s": None, "after_5s": None, "max_after_2s": None}
    ttw = None
    delay = None
    if has_est:
        err = np.abs(run.gamma_hat[:, m] - run.gamma[:, m])
        for key, dt in (("after_2s", 2.0), ("after_5s", 5.0)):
            k = _at(run.t, t0 + dt)
            est[key] = _num(err[k]) if k is not None else None
        _, k1 = _window_end(run, t0, motor, all_onsets)
        k0 = _at(run.t, t0)
        k0 = len(run.t) if k0 is None else k0
        k2 = _at(run.t, t0 + 2.0)
        k2 = len(run.t) if k2 is None else k2
        late = err[k2:k1]
        late = late[~np.isnan(late)]
        if late.size:
            est["max_after_2s"] = float(late.max())
        window = err[k0:k1]
        bad = np.nonzero(window > 0.05)[0]
        if len(window) and (len(bad) == 0 or bad[-1] < len(window) - 1):
            ttw = 0.0 if len(bad) == 0 else round(float(run.t[k0 + bad[-1] + 1] - t0), 9)
        delay = detection_delay(run, onset, all_onsets)
    out["estimate_abs_error"] = est
    out["time_to_within_0p05_s"] = ttw
    out["detection_delay_s"] = delay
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
    if not has_estimates(run):
        return None
    mask = run.gamma == 0.0
    for t0, _, _ in run.fault_onsets:
        mask[(run.t >= t0 - 1e-9) & (run.t < t0 + 2.0 - 1e-9)] = False
    vals = np.abs(run.gamma_hat)[mask]
    vals = vals[~np.isnan(vals)]          # steps with no estimate recorded (real-time start)
    return float(vals.max()) if vals.size else 0.0


def false_detections(run: RunLog) -> int | None:
    """"detect" events naming a motor whose true gamma is 0 at the event's step (null for a
    controller without estimates that reported no event)."""
    if not has_estimates(run) and not run.detections:
        return None
    count = 0
    for ev in run.detections:
        if ev.kind != "detect":
            continue
        k = _at(run.t, ev.t_s)
        if k is not None and run.gamma[k, ev.motor - 1] == 0.0:
            count += 1
    return count


def reconfigured_at(run: RunLog) -> float | None:
    """The first "yaw_free" event's time (the hand-over to the relaxed hover), None if none."""
    times = [ev.t_s for ev in run.detections if ev.kind == "yaw_free"]
    return float(min(times)) if times else None


def max_overshoot(run: RunLog) -> dict:
    """Per axis, the largest excursion beyond a reference step's target in the step's direction,
    before the next step on that axis (0.0 if it never passes the target or there is no step)."""
    out = {}
    for a, i in AXES.items():
        ref = run.r[:, REF_COLUMN[a]]
        pos = run.x[:, i]
        steps = np.flatnonzero(np.diff(ref) != 0.0) + 1     # first step of each new target
        worst = 0.0
        for j, k in enumerate(steps):
            k_end = steps[j + 1] if j + 1 < len(steps) else len(ref)
            direction = math.copysign(1.0, ref[k] - ref[k - 1])
            exc = direction * (pos[k:k_end] - ref[k])
            exc = exc[~np.isnan(exc)]
            if exc.size:
                worst = max(worst, float(exc.max()))
        out[a] = worst
    return out


def controller_metrics(run: RunLog, twin: RunLog | None) -> dict:
    return {
        "rms_error_m": rms_errors(run),
        "crashed": bool(run.crashed),
        "faults": [fault_metrics(run, twin, o, run.fault_onsets) for o in run.fault_onsets],
        "false_alarm_max": false_alarm_max(run),
        "false_detections": false_detections(run),
        "max_overshoot_m": max_overshoot(run),
        "final_error_m": final_error(run),
        "reconfigured_at_s": reconfigured_at(run),
        "thrust_margin": thrust_margin(run),
        "gamma_hat_min": gamma_hat_range(run)[0],
        "gamma_hat_max": gamma_hat_range(run)[1],
        "uncertainty_fit_ratio": uncertainty_fit_ratio(run),
    }


def scenario_metrics(name: str, seed: int, runs: dict, twins: dict) -> dict:
    return {"scenario": name, "seed": int(seed),
            "controllers": {k: controller_metrics(r, twins.get(k)) for k, r in runs.items()}}


# ------------------------------------------------------------------ several seeds
WORST_IS_LOWEST = frozenset({"gamma_hat_min"})    # the one figure whose worst is its minimum


def summarize_leaf(values: list, worst_is_lowest: bool = False) -> dict:
    """One leaf over the seeds.

    Boolean (``crashed``): {count: seeds where true, any, n: seeds with a value}.
    Numeric: {mean, std, worst, n, nulls}: mean and sample standard deviation (ddof 1; null
    unless n >= 2) over the n seeds that have a value; ``nulls`` = seeds where it is null (or
    missing). Every numeric figure is an error, a delay, an overshoot or a count, so worst = the
    maximum (the minimum for the figures of WORST_IS_LOWEST, which bound from below), and worst
    is null as soon as one seed is null: a null delay means "never detected"
    (or never within 0.05), which no finite value may hide. ``nulls`` > 0 with n > 0 flags that.
    """
    if any(isinstance(v, bool) for v in values):
        vals = [bool(v) for v in values if v is not None]
        return {"count": int(sum(vals)), "any": bool(any(vals)), "n": len(vals)}
    vals = [v for v in values if v is not None and math.isfinite(float(v))]
    nulls = len(values) - len(vals)
    arr = np.array(vals, dtype=float)
    worst = None
    if arr.size and nulls == 0:
        pick = min if worst_is_lowest else max
        worst = pick(vals) if all(isinstance(v, int) for v in vals) else float(pick(arr))
    return {
        "mean": float(arr.mean()) if arr.size else None,
        "std": float(arr.std(ddof=1)) if arr.size >= 2 else None,
        "worst": worst,
        "n": int(arr.size),
        "nulls": int(nulls),
    }


def _summarize(values: list, key: str = ""):
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, dict) for v in present):
        keys = list(dict.fromkeys(k for v in present for k in v))
        out = {}
        for k in keys:
            col = [v.get(k) if isinstance(v, dict) else None for v in values]
            if k in FAULT_ID_KEYS:
                out[k] = next(c for c in col if c is not None)     # identity, not a figure
            else:
                out[k] = _summarize(col, k)
        return out
    if present and all(isinstance(v, list) for v in present):
        n = max(len(v) for v in present)
        return [_summarize([v[i] if isinstance(v, list) and i < len(v) else None for v in values])
                for i in range(n)]
    return summarize_leaf(values, key in WORST_IS_LOWEST)


def seed_summary(per_seed: list[dict]) -> dict:
    """Per controller, the tree of ``controller_metrics`` with each leaf summarised over the
    seeds (``summarize_leaf``); a fault is matched by its index in the scenario's fault list,
    its t_s / motor / loe are taken from the first seed."""
    kinds = list(dict.fromkeys(k for m in per_seed for k in m["controllers"]))
    return {k: _summarize([m["controllers"].get(k) for m in per_seed]) for k in kinds}


def seeds_metrics(name: str, per_seed: list[dict]) -> dict:
    return {"scenario": name, "seeds": [int(m["seed"]) for m in per_seed],
            "per_seed": per_seed, "summary": seed_summary(per_seed)}


# ------------------------------------------------------------------ tables
def _fault_tag(f: dict) -> str:
    return f"motor {f['motor']} LOE {f['loe']:.2f} at {f['t_s']:.1f} s:"


def _rows(first: dict) -> list[tuple[str, tuple]]:
    """(label, key path) of every figure in a controller's metrics, in table order."""
    rows = [(f"rms error {a} (m)", ("rms_error_m", a)) for a in AXES]
    rows += [("rms error psi (rad)", ("rms_error_m", "psi_rad"))]
    rows += [("crashed", ("crashed",)),
             ("false alarm max (LOE of a healthy motor)", ("false_alarm_max",)),
             ("false detections", ("false_detections",))]
    rows += [(f"max overshoot {a} (m)", ("max_overshoot_m", a)) for a in AXES]
    rows += [("final error, last 2 s (m)", ("final_error_m",)),
             ("thrust margin, last 2 s (hover / max)", ("thrust_margin",)),
             ("LOE estimate min", ("gamma_hat_min",)), ("LOE estimate max", ("gamma_hat_max",)),
             ("RBFNN fit (model error; 0 exact, 1 none)", ("uncertainty_fit_ratio",))]
    for i, f in enumerate(first["faults"]):
        tag = _fault_tag(f)
        rows += [(f"{tag} estimate error 2 s after", ("faults", i, "estimate_abs_error", "after_2s")),
                 (f"{tag} estimate error 5 s after", ("faults", i, "estimate_abs_error", "after_5s")),
                 (f"{tag} worst estimate error after 2 s",
                  ("faults", i, "estimate_abs_error", "max_after_2s")),
                 (f"{tag} time to within 0.05 (s)", ("faults", i, "time_to_within_0p05_s")),
                 (f"{tag} detection delay (s)", ("faults", i, "detection_delay_s"))]
        rows += [(f"{tag} peak deviation {a} (m)", ("faults", i, "peak_deviation_m", a))
                 for a in AXES]
    return rows


FIT_PATH = ("uncertainty_fit_ratio",)


def _present(rows: list, ctrls: dict) -> list:
    """``rows`` without the RBFNN's fit when no controller has one (no network, or a MAVLink
    run: null there)."""
    def has(c):
        v = _get(c, FIT_PATH)
        return v.get("mean") is not None if isinstance(v, dict) else v is not None
    if any(has(c) for c in ctrls.values()):
        return rows
    return [r for r in rows if r[1] != FIT_PATH]


def _get(tree, path):
    for p in path:
        if isinstance(p, int):
            if not isinstance(tree, list) or p >= len(tree):
                return None
        elif not isinstance(tree, dict) or p not in tree:
            return None
        tree = tree[p]
    return tree


def _cell(v, width: int) -> str:
    if v is None:
        return f"{'-':>{width}s}"
    if isinstance(v, bool) or isinstance(v, str):
        return f"{str(v):>{width}s}"
    if isinstance(v, int):
        return f"{v:>{width}d}"
    return f"{v:>{width}.4f}"


def format_table(metrics: dict) -> str:
    """A short human table of the metrics (one seed), or of the summary over seeds."""
    if "summary" in metrics:
        return format_summary_table(metrics)
    ctrls = metrics["controllers"]
    lines = [f"scenario {metrics['scenario']}  seed {metrics['seed']}"]
    if not ctrls:
        return lines[0]
    w = max(12, *(len(k) + 2 for k in ctrls))
    first = next(iter(ctrls.values()))
    rows = _present(_rows(first), ctrls)
    lw = max(len(label) for label, _ in rows) + 2
    lines.append(f"{'':{lw}s}" + "".join(f"{k:>{w}s}" for k in ctrls))
    for label, path in rows:
        lines.append(f"{label:{lw}s}" + "".join(_cell(_get(c, path), w) for c in ctrls.values()))
    return "\n".join(lines)


def _summary_cells(s, w: int) -> str:
    if not isinstance(s, dict):
        return _cell(None, w) * 3
    if "count" in s:                                   # boolean leaf: crashed seeds / seeds
        crashed = f"{s['count']}/{s['n']}"
        return _cell(None, w) * 2 + f"{crashed:>{w}s}"
    if s["worst"] is None and s["nulls"] and s["n"]:  # some seed has no value: flag it
        worst = f"{s['nulls']} null"
        return _cell(s["mean"], w) + _cell(s["std"], w) + f"{worst:>{w}s}"
    return _cell(s["mean"], w) + _cell(s["std"], w) + _cell(s["worst"], w)


def format_summary_table(metrics: dict) -> str:
    """mean / std / worst per controller; a worst shown as "k null" means k seeds had no value
    (for a delay: never detected), crashed shows crashed seeds / seeds."""
    summ = metrics["summary"]
    seeds = metrics["seeds"]
    lines = [f"scenario {metrics['scenario']}  seeds {seeds[0]}..{seeds[-1]} ({len(seeds)})"]
    if not summ:
        return lines[0]
    w = 10
    first = next(iter(summ.values()))
    rows = _present(_rows(first), summ)
    lw = max(len(label) for label, _ in rows) + 2
    lines.append(f"{'':{lw}s}" + "".join(f"{k:>{3 * w}s}" for k in summ))
    lines.append(f"{'':{lw}s}" + f"{'mean':>{w}s}{'std':>{w}s}{'worst':>{w}s}" * len(summ))
    for label, path in rows:
        lines.append(f"{label:{lw}s}" + "".join(_summary_cells(_get(c, path), w)
                                                for c in summ.values()))
    return "\n".join(lines)
