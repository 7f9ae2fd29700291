"""Subcommands of ``qafttc-mav`` that speak MAVLink: run, sitl, companion, inject."""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

from ..cli import LazyChoices, add_seed_options, controller_set_choices, controller_sets
from ..cli import (FAILSAFE_TIMEOUT, LOE, LOE_INTERVAL, MAX_IDLE, MAX_TIME, MOTOR, SEED, SPEED,
                   RunStatus, check_seed_range, number)
from ..errors import UsageError

log = logging.getLogger(__name__)

# companion --predict: 0..frames.PREDICTED_BLOCKS (kept numpy-free here; a test ties the two)
PREDICTED_BLOCKS = 3
_predicted_blocks = number("number of periods", 0, PREDICTED_BLOCKS, integer=True)
_sysid = number("system id", 1, 255, integer=True)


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


def _connect(text: str) -> str:
    """--connect: 'HOST:PORT' or a pymavlink UDP URL 'udpout:HOST:PORT' (the port is checked)."""
    _addr(text)
    return text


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
                                  instance=args.instance, signing_key=args.signing_key)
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
    from ..params import load_vehicle_config
    from ..scenario import check_run_size, load_scenario, resolve_scenario_path
    from .ports import check_instance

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
    from ..warmup import warm_up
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
    opts = SitlOptions(instance=args.instance, lockstep=args.lockstep, speed=args.speed,
                       hold_start=args.hold_start, seed=args.seed, gcs_bind=args.gcs_bind,
                       gcs_remote=args.gcs_remote, offboard_bind=args.offboard_bind,
                       offboard_remote=args.offboard_remote, failsafe_timeout_s=args.failsafe_timeout,
                       max_time_s=args.max_time, stats_path=args.stats, counters_path=args.counters,
                       signing_key=args.signing_key, allow_unsafe_params=args.allow_unsafe_params,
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
                            counters_path=args.counters, loe_interval_s=args.loe_interval,
                            signing_key=args.signing_key, predicted_blocks=args.predict,
                            vehicle_sysid=args.vehicle_sysid)
    return Companion(vcfg, ccfg, opts).run()


def cmd_inject(args) -> int:
    # --motor is always typed out (argparse: required); 0 (all motors) only with --off/--clear
    if args.loe is not None and args.motor == 0:
        raise UsageError("argument --motor: --loe needs a motor in [1, 4], got 0")
    from .driver import inject
    from .ports import instance_ports
    try:
        connect = args.connect or f"udpout:127.0.0.1:{instance_ports(args.instance).gcs_local}"
        print(inject(connect, args.motor, args.loe, args.off, args.clear, sysid=1 + args.instance,
                     signing_key=args.signing_key))
    except ValueError as exc:
        print(f"qafttc-mav: error: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_keygen(args) -> int:
    from .signing import keygen
    path = keygen(args.path, args.passphrase)
    how = "from the passphrase (MAVProxy: signing key TEXT)" if args.passphrase else "at random"
    print(f"wrote a 32-byte signing key {how} to {path} (mode 0600); use it with "
          f"--signing-key {path}")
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
    r.add_argument("--speed", type=SPEED, default=1.0,
                   help="with --realtime: real-time speed factor, 0.01..100")
    r.add_argument("--instance", type=_instance, metavar="I",
                   help="with --realtime: fly on PX4 instance I's ports (0..99; GCS stream to "
                        "14550 from 18570+I, system id 1+I) so ground tools can watch")
    r.add_argument("--vehicle-config")
    r.add_argument("--controller-config")
    r.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing end to end: the SITL, "
                   "the companion and the driver sign with this key (qafttc-mav keygen FILE)")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("sitl", help="the vehicle alone (for ground tools)")
    s.add_argument("--config", help="vehicle YAML (default configs/qballx4.yaml)")
    s.add_argument("--instance", type=_instance, default=0, metavar="I",
                   help="PX4 instance 0..99: ports (see sitl/README.md) and system id 1+I")
    s.add_argument("--lockstep", action="store_true")
    s.add_argument("--hold-start", action="store_true", help="lockstep: wait for a driver's hold")
    s.add_argument("--speed", type=SPEED, default=1.0, help="real-time speed factor, 0.01..100")
    s.add_argument("--seed", type=SEED, default=0, help="noise seed, 0..2**32-1")
    s.add_argument("--scenario", help="take plant kind, delta A and start position from a "
                   "scenario, and start armed and flying there in GUIDED (default: landed and "
                   "disarmed at home)")
    s.add_argument("--gcs-bind", type=_addr)
    s.add_argument("--gcs-remote", type=_addr)
    s.add_argument("--offboard-bind", type=_addr)
    s.add_argument("--offboard-remote", type=_addr)
    s.add_argument("--failsafe-timeout", type=FAILSAFE_TIMEOUT, default=0.5, metavar="S",
                   help="land after S s (0.05..10) of vehicle time without commands")
    s.add_argument("--max-time", type=MAX_TIME, metavar="S",
                   help="stop after S s (> 0, <= 1e6) of simulated time")
    s.add_argument("--stats", help="write timing statistics (JSON) here on exit")
    s.add_argument("--counters", metavar="FILE", help="write every link's counters (JSON) here, "
                   "once a second and on exit")
    s.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing on both links with "
                   "this key (qafttc-mav keygen FILE); unsigned frames are refused")
    s.add_argument("--allow-unsafe-params", action="store_true",
                   help="let safety parameters (SIM_FS_TMO, noise, mass, inertia, thrust, motor, "
                   "drag) change while armed and flying")
    s.set_defaults(func=cmd_sitl)

    c = sub.add_parser("companion", help="the AFTTCS alone (offboard computer)")
    c.add_argument("--config", help="vehicle (nominal model) YAML")
    c.add_argument("--controller-config")
    c.add_argument("--instance", type=_instance, default=0, metavar="I",
                   help="PX4 instance 0..99 (listen port, system id 1+I)")
    c.add_argument("--controller", choices=LazyChoices(_controller_kinds), default="afttcs",
                   metavar="KIND", help="%(choices)s (default %(default)s)")
    c.add_argument("--bind", type=_addr, help="listen address (default 127.0.0.1:14540+i)")
    c.add_argument("--remote", type=_addr, help="SITL address; only it is read (default: "
                   "instance I's offboard port, 127.0.0.1:14580+I)")
    c.add_argument("--vehicle-sysid", type=_sysid, metavar="N", help="the vehicle's system id "
                   "(1..255; default 1+I): state, status and set-points are taken from its "
                   "component 1 only")
    c.add_argument("--max-idle", type=MAX_IDLE, metavar="S",
                   help="exit after S s (> 0, <= 1e6) without a state")
    c.add_argument("--loe-interval", type=LOE_INTERVAL, default=0.1, metavar="S",
                   help="send gamma-hat (NAMED_VALUE_FLOAT LOE1..4) every S seconds of vehicle "
                   "time, 0.02..10 (default 0.1: 10 Hz; scripted runs use 0.02, every control "
                   "step)")
    c.add_argument("--predict", type=_predicted_blocks, default=PREDICTED_BLOCKS, metavar="N",
                   help="with each command, the inputs predicted for the next N periods (0..%d, "
                   "default %d), which a real-time vehicle flies on while answers are late or "
                   "lost; a lockstep vehicle uses none (scripted lockstep runs pass 0)"
                   % (PREDICTED_BLOCKS, PREDICTED_BLOCKS))
    c.add_argument("--stats", help="write timing statistics (JSON) here on exit")
    c.add_argument("--counters", metavar="FILE", help="write the link's counters (JSON) here, "
                   "once a second and on exit")
    c.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing with this key")
    c.set_defaults(func=cmd_companion)

    j = sub.add_parser("inject", help="inject a motor fault over UDP")
    j.add_argument("--motor", type=MOTOR, metavar="N", required=True,
                   help="motor 1..4; 0 = all motors (--off/--clear only); always required")
    what = j.add_mutually_exclusive_group(required=True)
    what.add_argument("--loe", type=LOE, metavar="F",
                      help="PARAM_SET SIM_MOTn_LOE = F, in [0, 1]")
    what.add_argument("--off", action="store_true", help="MAV_CMD_INJECT_FAILURE OFF (gamma = 1)")
    what.add_argument("--clear", action="store_true",
                      help="MAV_CMD_INJECT_FAILURE OK (gamma = 0)")
    j.add_argument("--instance", type=_instance, default=0, metavar="I")
    j.add_argument("--connect", type=_connect, help="vehicle address (default udpout:127.0.0.1:18570+i)")
    j.add_argument("--signing-key", metavar="FILE", help="sign the request with this key")
    j.set_defaults(func=cmd_inject)

    k = sub.add_parser("keygen", help="write a new MAVLink 2 signing key (hex, mode 0600)")
    k.add_argument("path", metavar="FILE", help="where to write it (must not exist)")
    k.add_argument("--passphrase", metavar="TEXT", help="derive the key as SHA-256(TEXT), as "
                   "MAVProxy's `signing setup/key TEXT` does (default: 32 random bytes)")
    k.set_defaults(func=cmd_keygen)
