"""``qafttc-mav sitl``: the vehicle alone, for ground tools (or a scripted run)."""

from __future__ import annotations

import argparse
import logging

from ..scenario import PLANTS
from .options import FAILSAFE_TIMEOUT, MAX_TIME, SEED, SPEED, address, instance

log = logging.getLogger(__name__)


def plant_kind(text: str) -> str:
    """An argparse ``type=`` for ``--plant``: one of scenario.PLANTS (vehicle/plant.py)."""
    if text not in PLANTS:
        raise argparse.ArgumentTypeError(f"must be one of {', '.join(PLANTS)}, got {text!r}")
    return text


def _scenario_vehicle_options(args) -> dict:
    """The vehicle's options from ``--scenario`` and ``--plant``: a scenario's plant, delta A
    and start; ``--plant`` chooses the plant without a scenario and overrides a scenario's."""
    out = {}
    if args.scenario:
        from ..scenario import load_scenario
        sc = load_scenario(args.scenario)
        out = {"plant": sc.plant, "delta_a": sc.truth.delta_a, "uncertainty": sc.truth,
               "initial_position_m": sc.initial_position_m, "start_in_air": True}
    if args.plant is not None:
        if out and out["plant"] != args.plant:
            log.info("--plant %s instead of the scenario's %s", args.plant, out["plant"])
        out["plant"] = args.plant
    return out


def cmd_sitl(args) -> int:
    from ..params import load_vehicle_config
    from ..sitl.vehicle import Sitl, SitlOptions
    vcfg = load_vehicle_config(args.config) if args.config else load_vehicle_config()
    opts = SitlOptions(instance=args.instance, lockstep=args.lockstep, speed=args.speed,
                       hold_start=args.hold_start, seed=args.seed, gcs_bind=args.gcs_bind,
                       gcs_remote=args.gcs_remote, offboard_bind=args.offboard_bind,
                       offboard_remote=args.offboard_remote, failsafe_timeout_s=args.failsafe_timeout,
                       max_time_s=args.max_time, stats_path=args.stats, counters_path=args.counters,
                       signing_key=args.signing_key, allow_unsafe_params=args.allow_unsafe_params,
                       **_scenario_vehicle_options(args))
    return Sitl(vcfg, opts).run()


def add_parser(sub) -> None:
    s = sub.add_parser("sitl", help="the vehicle alone (for ground tools)")
    s.add_argument("--config", help="vehicle YAML (default configs/qballx4.yaml)")
    s.add_argument("--instance", type=instance, default=0, metavar="I",
                   help="PX4 instance 0..99: ports (see sitl/README.md) and system id 1+I")
    s.add_argument("--lockstep", action="store_true")
    s.add_argument("--hold-start", action="store_true", help="lockstep: wait for a driver's hold")
    s.add_argument("--speed", type=SPEED, default=1.0, help="real-time speed factor, 0.01..100")
    s.add_argument("--seed", type=SEED, default=0, help="noise seed, 0..2**32-1")
    s.add_argument("--scenario", help="take plant kind, delta A and start position from a "
                   "scenario, and start armed and flying there in GUIDED (default: landed and "
                   "disarmed at home)")
    s.add_argument("--plant", type=plant_kind, metavar="KIND",
                   help=f"the truth model: {', '.join(PLANTS)} (default: the scenario's, or "
                   "nonlinear; vehicle/plant.py)")
    s.add_argument("--gcs-bind", type=address)
    s.add_argument("--gcs-remote", type=address)
    s.add_argument("--offboard-bind", type=address)
    s.add_argument("--offboard-remote", type=address)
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
