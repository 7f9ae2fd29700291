"""``qafttc-mav run``: the SITL and the companion as processes, a scenario flown over MAVLink."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ..errors import UsageError
from .options import (SPEED, RunStatus, add_seed_options, check_seed_range,
                      controller_set_choices, controller_sets, instance)


def _fly_seed(sc, path, kinds, args, out: Path, seed: int, mode: str,
              tag: str = "") -> tuple[dict, int]:
    """Fly every controller (and its fault-free twin) with one seed; write its artefacts in out."""
    from ..analysis.report import write_artefacts
    from ..orchestration.driver import fly
    from ..mavlink.link import TlogWriter

    (out / "logs").mkdir(parents=True, exist_ok=True)
    runs, twins = {}, {}
    for kind in kinds:
        flights = [(True, runs)] + ([(False, twins)] if sc.faults else [])
        for with_faults, store in flights:
            what = "" if with_faults else " (fault-free twin)"
            print(f"  .. {tag}{sc.name}: {kind}{what} over MAVLink, {mode}", file=sys.stderr,
                  flush=True)
            tf = time.perf_counter()
            # one tlog per flight: telemetry-<controller>[-twin].tlog
            tlog = TlogWriter(out / tlog_name(kind, with_faults))
            try:
                store[kind] = fly(sc, path, kind, seed=seed, with_faults=with_faults,
                                  realtime=args.realtime, speed=args.speed, tlog=tlog,
                                  log_dir=out / "logs", vehicle_config=args.vehicle_config,
                                  controller_config=args.controller_config,
                                  instance=args.instance, signing_key=args.signing_key)
            finally:
                tlog.close()
            fw = store[kind].flight_wall_s
            print(f"     {sc.duration_s:.0f} s flown in {fw:.2f} s wall (real-time factor "
                  f"{sc.duration_s / fw:.0f}); {time.perf_counter() - tf:.1f} s with process start",
                  file=sys.stderr, flush=True)
    from ..params import load_vehicle_config
    vcfg = load_vehicle_config(args.vehicle_config) if args.vehicle_config else load_vehicle_config()
    metrics = write_artefacts(out, sc.name, seed, runs, twins,
                              extra={"transport": "mavlink", "mode": mode},
                              hover_input=vcfg.vehicle.hover_input)
    return metrics, len(runs) + len(twins)


def tlog_name(controller: str, with_faults: bool = True) -> str:
    """The tlog of one flight in a run (or seed) directory."""
    return f"telemetry-{controller}{'' if with_faults else '-twin'}.tlog"


def cmd_run(args) -> int:
    from ..params import load_vehicle_config
    from ..scenario import check_run_size, load_scenario, resolve_scenario_path
    from ..mavlink.ports import check_instance

    if args.instance is not None:
        if not args.realtime:
            raise UsageError("--instance needs --realtime (lockstep runs use private ports)")
        check_instance(args.instance)
    check_seed_range(args)
    # (main turns Ctrl-C and SIGTERM into KeyboardInterrupt: fly stops the processes)
    path = resolve_scenario_path(args.scenario)
    sc = load_scenario(path)
    vcfg = load_vehicle_config(args.vehicle_config) if args.vehicle_config else load_vehicle_config()
    check_run_size(sc, vcfg.vehicle.dt_s, path)
    from ..sim.warmup import warm_up
    warm_up()     # fill numba's cache once here, so the two processes load it instead of compiling
    kinds = controller_sets()[args.controller]
    out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    with RunStatus(out, getattr(args, "argv", None)) as status:
        return _run(args, sc, path, kinds, out, status)


def _run(args, sc, path, kinds, out: Path, status) -> int:
    from ..analysis.metrics import format_table
    from ..analysis.report import seed_dir, write_seeds_summary
    t0 = time.perf_counter()
    mode = "real time" if args.realtime else "lockstep"
    if args.seeds == 1:
        metrics, n = _fly_seed(sc, path, kinds, args, out, args.seed, mode)
    else:
        results = [_fly_seed(sc, path, kinds, args, seed_dir(out, s), s, mode, f"seed {s}: ")
                   for s in range(args.seed, args.seed + args.seeds)]
        metrics = write_seeds_summary(out, sc.name, [m for m, _ in results],
                                      extra={"transport": "mavlink", "mode": mode})
        n = sum(k for _, k in results)
    print(format_table(metrics))
    print(f"{n} flights over MAVLink in {time.perf_counter() - t0:.1f} s wall; "
          f"artefacts in {out}")
    status.reason = f"{n} flights flown"
    return 0


def add_parser(sub) -> None:
    r = sub.add_parser("run", help="SITL + companion as processes, fly a scenario over MAVLink")
    r.add_argument("scenario", nargs="?", default="scenario2",
                   help="scenario YAML or name in configs/scenarios (default: scenario2)")
    r.add_argument("--controller", choices=controller_set_choices(), default="both",
                   metavar="KIND", help="%(choices)s: one controller kind, both (afttcs and "
                   "mrac) or ablation (every kind); default %(default)s")
    r.add_argument("--out", help="output directory (default runs/<scenario>-<timestamp>)")
    add_seed_options(r)
    r.add_argument("--realtime", action="store_true", help="real time instead of lockstep")
    r.add_argument("--speed", type=SPEED, default=1.0,
                   help="with --realtime: real-time speed factor, 0.01..100")
    r.add_argument("--instance", type=instance, metavar="I",
                   help="with --realtime: fly on PX4 instance I's ports (0..99; GCS stream to "
                        "14550 from 18570+I, system id 1+I) so ground tools can watch")
    r.add_argument("--vehicle-config")
    r.add_argument("--controller-config")
    r.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing end to end: the SITL, "
                   "the companion and the driver sign with this key (qafttc-mav keygen FILE)")
    r.set_defaults(func=cmd_run)
