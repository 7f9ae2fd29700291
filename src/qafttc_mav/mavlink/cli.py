"""Subcommands of ``qafttc-mav`` that speak MAVLink: run, sitl, companion, inject."""

from __future__ import annotations

import logging
import signal
import sys
import time
from pathlib import Path

from ..cli import LazyChoices, add_seed_options, controller_set_choices, controller_sets

log = logging.getLogger(__name__)


def _controller_kinds() -> tuple[str, ...]:
    from ..afttcs.controller import CONTROLLER_KINDS
    return tuple(CONTROLLER_KINDS)


def _instance(text: str) -> int:
    """--instance: an integer 0..99 (the PX4 port scheme, see ports.py)."""
    import argparse
    from .ports import check_instance
    try:
        return check_instance(int(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc) if "instance" in str(exc) else
                                         f"instance must be an integer in 0..99, got {text!r}") from exc


def _addr(text: str):
    from .link import parse_address
    try:
        return parse_address(text)
    except ValueError as exc:
        import argparse
        raise argparse.ArgumentTypeError(str(exc)) from exc


def _raise_interrupt(*_):
    raise KeyboardInterrupt


def _fly_seed(sc, path, kinds, args, out: Path, seed: int, mode: str,
              tag: str = "") -> tuple[dict, int]:
    """Fly every controller (and its fault-free twin) with one seed; write its artefacts in out."""
    from ..analysis.report import write_artefacts
    from .driver import fly
    from .link import TlogWriter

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
                                  instance=args.instance)
            finally:
                tlog.close()
            fw = store[kind].flight_wall_s
            print(f"     {sc.duration_s:.0f} s flown in {fw:.2f} s wall (real-time factor "
                  f"{sc.duration_s / fw:.0f}); {time.perf_counter() - tf:.1f} s with process start",
                  file=sys.stderr, flush=True)
    metrics = write_artefacts(out, sc.name, seed, runs, twins,
                              extra={"transport": "mavlink", "mode": mode})
    return metrics, len(runs) + len(twins)


def tlog_name(controller: str, with_faults: bool = True) -> str:
    """The tlog of one flight in a run (or seed) directory."""
    return f"telemetry-{controller}{'' if with_faults else '-twin'}.tlog"


def cmd_run(args) -> int:
    from ..analysis.metrics import format_table
    from ..analysis.report import seed_dir, write_seeds_summary
    from ..scenario import load_scenario, resolve_scenario_path
    from .ports import check_instance

    if args.instance is not None:
        if not args.realtime:
            print("qafttc-mav: error: --instance needs --realtime (lockstep runs use private "
                  "ports)", file=sys.stderr)
            return 2
        try:
            check_instance(args.instance)
        except ValueError as exc:
            print(f"qafttc-mav: error: --instance: {exc}", file=sys.stderr)
            return 2
    # Ctrl-C and SIGTERM stop the run and its processes, even where SIGINT was inherited as
    # ignored (a background job of a non-interactive shell)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    path = resolve_scenario_path(args.scenario)
    from ..warmup import warm_up
    warm_up()     # fill numba's cache once here, so the two processes load it instead of compiling
    sc = load_scenario(path)
    kinds = controller_sets()[args.controller]
    out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}"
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
    return 0


def _scenario_vehicle_options(args) -> dict:
    if not args.scenario:
        return {}
    from ..scenario import load_scenario
    sc = load_scenario(args.scenario)
    return {"plant": sc.plant, "delta_a": sc.delta_a, "initial_position_m": sc.initial_position_m,
            "start_in_air": True}


def cmd_sitl(args) -> int:
    from ..params import load_vehicle_config
    from .sitl import Sitl, SitlOptions
    vcfg = load_vehicle_config(args.config) if args.config else load_vehicle_config()
    if args.speed <= 0:
        raise SystemExit("qafttc-mav sitl: --speed must be > 0")
    opts = SitlOptions(instance=args.instance, lockstep=args.lockstep, speed=args.speed,
                       hold_start=args.hold_start, seed=args.seed, gcs_bind=args.gcs_bind,
                       gcs_remote=args.gcs_remote, offboard_bind=args.offboard_bind,
                       offboard_remote=args.offboard_remote, failsafe_timeout_s=args.failsafe_timeout,
                       max_time_s=args.max_time, stats_path=args.stats,
                       **_scenario_vehicle_options(args))
    return Sitl(vcfg, opts).run()


def cmd_companion(args) -> int:
    from ..afttcs.controller import load_controller_config
    from ..params import load_vehicle_config
    from .companion import Companion, CompanionOptions
    vcfg = load_vehicle_config(args.config) if args.config else load_vehicle_config()
    ccfg = load_controller_config(args.controller_config) if args.controller_config else load_controller_config()
    opts = CompanionOptions(instance=args.instance, controller=args.controller, bind=args.bind,
                            remote=args.remote, max_idle_s=args.max_idle, stats_path=args.stats,
                            loe_interval_s=args.loe_interval)
    return Companion(vcfg, ccfg, opts).run()


def cmd_inject(args) -> int:
    from .driver import inject
    from .ports import instance_ports
    try:
        connect = args.connect or f"udpout:127.0.0.1:{instance_ports(args.instance).gcs_local}"
        print(inject(connect, args.motor, args.loe, args.off, args.clear, sysid=1 + args.instance))
    except ValueError as exc:
        print(f"qafttc-mav: error: {exc}", file=sys.stderr)
        return 2
    return 0


def add_commands(sub) -> None:
    r = sub.add_parser("run", help="SITL + companion as processes, fly a scenario over MAVLink")
    r.add_argument("scenario", nargs="?", default="scenario2",
                   help="scenario YAML or name in configs/scenarios (default: scenario2)")
    r.add_argument("--controller", choices=controller_set_choices(), default="both",
                   metavar="KIND", help="%(choices)s: one controller kind, both (afttcs and "
                   "mrac) or ablation (every kind); default %(default)s")
    r.add_argument("--out", help="output directory (default runs/<scenario>-<timestamp>)")
    add_seed_options(r)
    r.add_argument("--realtime", action="store_true", help="real time instead of lockstep")
    r.add_argument("--speed", type=float, default=1.0, help="real-time speed factor")
    r.add_argument("--instance", type=int, metavar="I",
                   help="with --realtime: fly on PX4 instance I's ports (0..99; GCS stream to "
                        "14550 from 18570+I, system id 1+I) so ground tools can watch")
    r.add_argument("--vehicle-config")
    r.add_argument("--controller-config")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("sitl", help="the vehicle alone (for ground tools)")
    s.add_argument("--config", help="vehicle YAML (default configs/qballx4.yaml)")
    s.add_argument("--instance", type=_instance, default=0, metavar="I",
                   help="PX4 instance 0..99: ports (see sitl/README.md) and system id 1+I")
    s.add_argument("--lockstep", action="store_true")
    s.add_argument("--hold-start", action="store_true", help="lockstep: wait for a driver's hold")
    s.add_argument("--speed", type=float, default=1.0, help="real-time speed factor")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--scenario", help="take plant kind, delta A and start position from a "
                   "scenario, and start armed and flying there in GUIDED (default: landed and "
                   "disarmed at home)")
    s.add_argument("--gcs-bind", type=_addr)
    s.add_argument("--gcs-remote", type=_addr)
    s.add_argument("--offboard-bind", type=_addr)
    s.add_argument("--offboard-remote", type=_addr)
    s.add_argument("--failsafe-timeout", type=float, default=0.5, help="s without commands")
    s.add_argument("--max-time", type=float, help="stop after this much simulated time")
    s.add_argument("--stats", help="write timing statistics (JSON) here on exit")
    s.set_defaults(func=cmd_sitl)

    c = sub.add_parser("companion", help="the AFTTCS alone (offboard computer)")
    c.add_argument("--config", help="vehicle (nominal model) YAML")
    c.add_argument("--controller-config")
    c.add_argument("--instance", type=_instance, default=0, metavar="I",
                   help="PX4 instance 0..99 (listen port, system id 1+I)")
    c.add_argument("--controller", choices=LazyChoices(_controller_kinds), default="afttcs",
                   metavar="KIND", help="%(choices)s (default %(default)s)")
    c.add_argument("--bind", type=_addr, help="listen address (default 127.0.0.1:14540+i)")
    c.add_argument("--remote", type=_addr, help="SITL address (default: learnt)")
    c.add_argument("--max-idle", type=float, help="exit after this many s without a state")
    c.add_argument("--loe-interval", type=float, default=0.1, metavar="S",
                   help="send gamma-hat (NAMED_VALUE_FLOAT LOE1..4) every S seconds of vehicle "
                   "time (default 0.1: 10 Hz; scripted runs use 0.02, every control step)")
    c.add_argument("--stats", help="write timing statistics (JSON) here on exit")
    c.set_defaults(func=cmd_companion)

    j = sub.add_parser("inject", help="inject a motor fault over UDP")
    j.add_argument("--motor", type=int)
    j.add_argument("--loe", type=float)
    j.add_argument("--off", action="store_true", help="MAV_CMD_INJECT_FAILURE OFF (gamma = 1)")
    j.add_argument("--clear", action="store_true", help="MAV_CMD_INJECT_FAILURE OK (gamma = 0)")
    j.add_argument("--instance", type=_instance, default=0, metavar="I")
    j.add_argument("--connect", help="vehicle address (default udpout:127.0.0.1:18570+i)")
    j.set_defaults(func=cmd_inject)
