"""``qafttc-mav bench``: one table of the product's speed, measured in one run on one machine.

- in-process ``simulate`` of scenario 2: real-time factor (simulated s / wall s) per controller,
  the best of 3 runs after a warm-up (and the slowest of them);
- lockstep over UDP (SITL and companion as processes), scenario 2, 100 s: real-time factor per
  controller (the flight, from the first released step to the last; process start-up apart);
- companion compute per control step (state in -> command out), and of it the compiled control
  period that flies (afttcs/period.py: ATSKF, law, fault monitor in one call): median and p99
  (from the lockstep flights);
- SITL physics per control step: median and p99;
- real time at 50 Hz for 60 s: tick lateness (control-period jitter) p99, state-to-command
  latency p99, missed periods;
- N instances in lockstep at once (N = 1, 2, 4): aggregate real-time factor.
It prints the table and writes it as JSON for later comparison. A figure whose run had an error
is not printed (nor written): the row says what failed instead.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from .afttcs.controller import design, load_controller_config
from .campaign.runner import run_campaign
from .config import REPO_CONFIGS
from .orchestration.driver import fly
from .orchestration.pair import LockstepPair
from .orchestration.supervision import FlightPorts, ProcessGroup
from .params import load_vehicle_config
from .scenario import load_scenario, resolve_scenario_path
from .sim.simulate import simulate_run
from .sim.warmup import warm_up

# the controller's timed parts (TrackingController.time_steps): the one compiled period
PARTS = ("period",)
PART_LABEL = {"period": "the compiled control period"}


def _pct(xs, q) -> float | None:
    return float(np.percentile(np.asarray(xs) * 1e6, q)) if len(xs) else None


def _stats_us(xs) -> dict:
    return {"median_us": _pct(xs, 50), "p99_us": _pct(xs, 99), "n": len(xs)}


INPROCESS_REPEATS = 3      # single runs vary by a quarter on a shared 2-vCPU machine


def bench_inprocess(scenario, vcfg, ccfg) -> dict:
    out = {}
    for kind in ("afttcs", "mrac"):
        d = design(vcfg.vehicle, ccfg, kind)
        simulate_run(scenario, vcfg, ccfg, kind, d=d)           # warm-up (compiled kernels)
        walls = []
        for _ in range(INPROCESS_REPEATS):                       # best of N, as timeit reports
            t0 = time.perf_counter()
            simulate_run(scenario, vcfg, ccfg, kind, d=d)
            walls.append(time.perf_counter() - t0)
        wall = min(walls)
        out[kind] = {"wall_s": wall, "rtf": scenario.duration_s / wall,
                     "rtf_worst": scenario.duration_s / max(walls), "repeats": len(walls)}
    return out


def bench_lockstep(scenario, path, tmp: Path) -> tuple[dict, dict, dict]:
    out, comp, phys = {}, {}, {}
    for kind in ("afttcs", "mrac"):
        cs, ss = tmp / f"companion-{kind}.json", tmp / f"sitl-{kind}.json"
        run = fly(scenario, path, kind, sitl_args=("--stats", str(ss)),
                  companion_args=("--stats", str(cs)))
        out[kind] = {"wall_s": run.flight_wall_s, "rtf": scenario.duration_s / run.flight_wall_s}
        c = json.loads(cs.read_text())
        s = json.loads(ss.read_text())
        comp[kind] = {"step": _stats_us(c["companion_step_s"]),
                      **{part: _stats_us(c[f"controller_{part}_s"]) for part in PARTS}}
        phys[kind] = _stats_us(s["physics_s"])
    return out, comp, phys


def bench_realtime(duration_s: float, tmp: Path) -> dict:
    ports = FlightPorts.free()
    py = [sys.executable, "-m", "qafttc_mav"]
    ss, cs = tmp / "sitl-rt.json", tmp / "companion-rt.json"
    with ProcessGroup() as procs:
        comp = procs.start("companion", py + ["companion", "--bind", f"127.0.0.1:{ports.companion}",
                                              "--remote", f"127.0.0.1:{ports.sitl_offboard}",
                                              "--stats", str(cs), "--max-idle", "5"])
        time.sleep(2.0)                                         # companion up before the clock starts
        sitl = procs.start("sitl", py + ["sitl", "--scenario", "hover", "--speed", "1",
                                         "--gcs-bind", f"127.0.0.1:{ports.sitl_gcs}",
                                         "--gcs-remote", f"127.0.0.1:{ports.driver}",
                                         "--offboard-bind", f"127.0.0.1:{ports.sitl_offboard}",
                                         "--offboard-remote", f"127.0.0.1:{ports.companion}",
                                         "--max-time", str(duration_s), "--stats", str(ss)])
        sitl.wait(timeout=duration_s + 60)
        comp.wait(timeout=30)
    s = json.loads(ss.read_text())
    late = np.asarray(s["tick_late_s"][50:])                   # the first second is start-up
    return {"duration_s": duration_s, "ticks": int(s["ticks"][0]),
            "jitter_p99_us": _pct(np.abs(late), 99), "jitter_max_us": float(np.abs(late).max() * 1e6),
            "latency_median_us": _pct(s["latency_s"], 50), "latency_p99_us": _pct(s["latency_s"], 99),
            "missed_periods": int(s["missed"][0])}


def bench_instances(scenario, path, ns=(1, 2, 4)) -> dict:
    out = {}
    for n in ns:
        results, errors = [None] * n, []

        def one(i):
            try:
                results[i] = fly(scenario, path, "afttcs")
            except Exception as exc:  # reported in the table
                errors.append(repr(exc))
        threads = [threading.Thread(target=one, args=(i,)) for i in range(n)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        out[str(n)] = instances_figure(scenario.duration_s, results, errors)
    return out


def instances_figure(duration_s: float, runs: list, errors: list[str]) -> dict:
    """N flights at once: the aggregate real-time factor, or none when one of them failed (a
    figure over fewer flights than N, or beside an error, is not N's)."""
    if errors or any(r is None for r in runs):
        return {"aggregate_rtf": None, "slowest_flight_wall_s": None,
                "errors": errors or ["a flight returned nothing"]}
    span = max(r.flight_wall_s for r in runs)
    return {"aggregate_rtf": len(runs) * duration_s / span, "slowest_flight_wall_s": span,
            "errors": []}


# what bench_campaign flies: in process, the first 128 envelope cases (256 flights of 30 s and
# their twins); over MAVLink, whose flights are ten times slower, smoke's first 8 (20 of 14 s)
CAMPAIGN_RUNS = {"inprocess": ("envelope.yaml", 128), "mavlink": ("smoke.yaml", 8)}


def bench_campaign(tmp: Path) -> dict:
    """Campaign throughput, flights per minute for 1 and 2 workers and both transports, over the
    campaign's flying phase: the pool's start-up (and each worker's persistent lockstep pair
    over MAVLink, ~3.5 s per controller and worker) included, the results' writing and plots
    after it not. A campaign must be long enough for the speed-up of 2 workers to show: at
    ~1000 times real time, smoke's 20 flights take 0.2 s, less than the pool's start. Per-flight
    overhead over MAVLink, measured apart on one warm pair: wall time per flight minus the
    flight itself."""
    out = {}
    for transport, (name, limit) in CAMPAIGN_RUNS.items():
        path = REPO_CONFIGS / "campaigns" / name
        for workers in (1, 2):
            t0 = time.perf_counter()
            s = run_campaign(path, tmp / f"{transport}-{workers}", workers=workers,
                             limit=limit, transport=transport, stream=open(os.devnull, "w"))
            total = time.perf_counter() - t0
            flying = s["run"]["wall_s"]
            errors = sum(c["errors"] for c in s["controllers"].values())
            out[f"{transport}_{workers}"] = {
                "campaign": name, "cases": limit, "flights": s["run"]["flights_flown"],
                "wall_s": flying, "total_s": total, "errors": errors,
                # a campaign whose flights failed flew something else than its flights
                "flights_per_min": None if errors else 60.0 * s["run"]["flights_flown"] / flying}
    pair = _mavlink_overhead()
    out["mavlink_flight_overhead_s"] = pair
    return out


def _mavlink_overhead(flights: int = 6) -> dict:
    """A persistent lockstep pair flying the hover scenario ``flights`` times: wall per flight
    minus the flight's own wall time (the reset on the wire, decoding the telemetry)."""
    sc = load_scenario("hover")
    pair = LockstepPair("afttcs")
    try:
        pair.fly(sc, 0)                           # warm
        over, rtf = [], []
        for i in range(flights):
            t0 = time.perf_counter()
            run = pair.fly(sc, i)
            wall = time.perf_counter() - t0
            over.append(wall - run.flight_wall_s)
            rtf.append(sc.duration_s / run.flight_wall_s)
    finally:
        pair.close()
    return {"median_s": float(np.median(over)), "max_s": float(np.max(over)),
            "flight_rtf_median": float(np.median(rtf))}


def machine() -> dict:
    info = {"python": platform.python_version(), "platform": platform.platform(),
            "cpus": os.cpu_count()}
    try:
        model = [ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")]
        info["cpu"] = model[0] if model else platform.processor()
    except OSError:
        info["cpu"] = platform.processor()
    try:
        info["git"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                     text=True, cwd=Path(__file__).parent).stdout.strip()
    except OSError:
        pass
    return info


def format_bench(r: dict) -> str:
    L = []
    f = lambda v, d=0: "-" if v is None else f"{v:.{d}f}"  # noqa: E731
    L.append(f"qafttc-mav bench  ({r['machine'].get('cpu', '?')}, {r['machine']['cpus']} cores, "
             f"Python {r['machine']['python']}, {r['machine'].get('git', '')})")
    L.append(f"{'measure':52s}{'afttcs':>12s}{'mrac':>12s}")
    L.append(f"{'in-process simulate scenario2, real-time factor (best of 3)':52s}"
             f"{f(r['inprocess']['afttcs']['rtf']):>12s}{f(r['inprocess']['mrac']['rtf']):>12s}")
    if "rtf_worst" in r["inprocess"]["afttcs"]:
        L.append(f"{'  the slowest of the 3':52s}{f(r['inprocess']['afttcs']['rtf_worst']):>12s}"
                 f"{f(r['inprocess']['mrac']['rtf_worst']):>12s}")
    L.append(f"{'lockstep over UDP scenario2 100 s, real-time factor':52s}"
             f"{f(r['lockstep']['afttcs']['rtf']):>12s}{f(r['lockstep']['mrac']['rtf']):>12s}")
    for part in ("step",) + PARTS:
        label = ("companion step (state in -> command out)" if part == "step"
                 else f"  of which {PART_LABEL[part]}")
        for q in ("median_us", "p99_us"):
            a, m = r["companion"]["afttcs"][part][q], r["companion"]["mrac"][part][q]
            L.append(f"{label + ' ' + q.replace('_us', '') + ' (us)':52s}{f(a, 1):>12s}{f(m, 1):>12s}")
    for q in ("median_us", "p99_us"):
        L.append(f"{'SITL physics per control step ' + q.replace('_us', '') + ' (us)':52s}"
                 f"{f(r['physics']['afttcs'][q], 1):>12s}{f(r['physics']['mrac'][q], 1):>12s}")
    rt = r["realtime"]
    L.append(f"real time 50 Hz, {rt['duration_s']:.0f} s (afttcs): tick jitter p99 {f(rt['jitter_p99_us'])} us, "
             f"state-to-command latency p99 {f(rt['latency_p99_us'])} us, missed periods {rt['missed_periods']}")
    L.append("lockstep instances at once (afttcs, scenario2): " + ", ".join(
        f"N={n}: " + (f"aggregate RTF {f(v['aggregate_rtf'])}" if not v["errors"] else
                      f"failed ({v['errors'][0][:80]}), no figure")
        for n, v in r["instances"].items()))
    c = r.get("campaign")
    if c:
        L.append("campaign throughput, flights/min over the flying phase (in-process: envelope's "
                 "first 128 cases, 256 flights + twins; mavlink: smoke's first 8): " + ", ".join(
                     f"{k.replace('_', ' x')}: " + (f(v['flights_per_min']) if not v["errors"]
                                                    else f"{v['errors']} flights failed, no figure")
                     for k, v in c.items() if isinstance(v, dict) and "flights_per_min" in v))
        if c.get("inprocess_1", {}).get("flights_per_min") and \
                c.get("inprocess_2", {}).get("flights_per_min"):
            L.append(f"  in-process speed-up 2 workers / 1: "
                     f"{c['inprocess_2']['flights_per_min'] / c['inprocess_1']['flights_per_min']:.2f}")
        o = c["mavlink_flight_overhead_s"]
        L.append(f"  mavlink persistent pair: per-flight overhead median {o['median_s']:.3f} s, "
                 f"max {o['max_s']:.3f} s (flight RTF {f(o['flight_rtf_median'])})")
    L.append(f"bench wall time {r['bench_wall_s']:.0f} s")
    return "\n".join(L)


def run_bench(out_json: Path | None, realtime_s: float = 60.0, instances=(1, 2, 4)) -> dict:
    warm_up()
    t0 = time.perf_counter()
    path = resolve_scenario_path("scenario2")
    sc = load_scenario(path)
    vcfg, ccfg = load_vehicle_config(), load_controller_config()
    r = {"machine": machine(), "scenario": sc.name, "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        print("  .. in-process", file=sys.stderr, flush=True)
        r["inprocess"] = bench_inprocess(sc, vcfg, ccfg)
        print("  .. lockstep over UDP", file=sys.stderr, flush=True)
        r["lockstep"], r["companion"], r["physics"] = bench_lockstep(sc, path, tmp)
        print(f"  .. real time, {realtime_s:.0f} s", file=sys.stderr, flush=True)
        r["realtime"] = bench_realtime(realtime_s, tmp)
        print("  .. instances", file=sys.stderr, flush=True)
        r["instances"] = bench_instances(sc, path, instances)
        print("  .. campaign throughput", file=sys.stderr, flush=True)
        r["campaign"] = bench_campaign(tmp)
    r["bench_wall_s"] = time.perf_counter() - t0
    if out_json is not None:
        out_json.parent.mkdir(parents=True, exist_ok=True)
        out_json.write_text(json.dumps(r, indent=2) + "\n")
    return r
