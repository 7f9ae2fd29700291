"""``qafttc-mav companion``: the AFTTCS alone, as an offboard computer."""

from __future__ import annotations

from ..mavlink.ids import PREDICTED_BLOCKS
from .options import (LOE_INTERVAL, MAX_IDLE, PREDICTED, SYSID, LazyChoices, address,
                      controller_kinds, instance)
from .sitl import plant_kind


def cmd_companion(args) -> int:
    from ..afttcs.controller import load_controller_config
    from ..params import load_vehicle_config
    from ..companion import Companion, CompanionOptions
    vcfg = load_vehicle_config(args.config) if args.config else load_vehicle_config()
    ccfg = load_controller_config(args.controller_config) if args.controller_config else load_controller_config()
    opts = CompanionOptions(instance=args.instance, controller=args.controller, bind=args.bind,
                            remote=args.remote, max_idle_s=args.max_idle, stats_path=args.stats,
                            counters_path=args.counters, loe_interval_s=args.loe_interval,
                            signing_key=args.signing_key, predicted_blocks=args.predict,
                            vehicle_sysid=args.vehicle_sysid, plant=args.plant)
    return Companion(vcfg, ccfg, opts).run()


def add_parser(sub) -> None:
    c = sub.add_parser("companion", help="the AFTTCS alone (offboard computer)")
    c.add_argument("--config", help="vehicle (nominal model) YAML")
    c.add_argument("--controller-config")
    c.add_argument("--instance", type=instance, default=0, metavar="I",
                   help="PX4 instance 0..99 (listen port, system id 1+I)")
    c.add_argument("--controller", choices=LazyChoices(controller_kinds), default="afttcs",
                   metavar="KIND", help="%(choices)s (default %(default)s)")
    c.add_argument("--bind", type=address, help="listen address (default 127.0.0.1:14540+i)")
    c.add_argument("--remote", type=address, help="SITL address; only it is read (default: "
                   "instance I's offboard port, 127.0.0.1:14580+I)")
    c.add_argument("--vehicle-sysid", type=SYSID, metavar="N", help="the vehicle's system id "
                   "(1..255; default 1+I): state, status and set-points are taken from its "
                   "component 1 only")
    c.add_argument("--max-idle", type=MAX_IDLE, metavar="S",
                   help="exit after S s (> 0, <= 1e6) without a state")
    c.add_argument("--loe-interval", type=LOE_INTERVAL, default=0.1, metavar="S",
                   help="send gamma-hat (NAMED_VALUE_FLOAT LOE1..4) every S seconds of vehicle "
                   "time, 0.02..10 (default 0.1: 10 Hz; scripted runs use 0.02, every control "
                   "step)")
    c.add_argument("--predict", type=PREDICTED, default=PREDICTED_BLOCKS, metavar="N",
                   help="with each command, the inputs predicted for the next N periods (0..%d, "
                   "default %d), which a real-time vehicle flies on while answers are late or "
                   "lost; a lockstep vehicle uses none (scripted lockstep runs pass 0)"
                   % (PREDICTED_BLOCKS, PREDICTED_BLOCKS))
    c.add_argument("--plant", type=plant_kind, default="nonlinear", metavar="KIND",
                   help="the vehicle's dynamics, as the SITL's --plant: rigid_body (or a real "
                   "vehicle) flies the hand-over to yaw-free flight after a motor loss beyond "
                   "the yaw-balanced envelope; nonlinear and linear (eq. 1, no gyroscopic "
                   "terms) do not (default nonlinear)")
    c.add_argument("--stats", help="write timing statistics (JSON) here on exit")
    c.add_argument("--counters", metavar="FILE", help="write the link's counters (JSON) here, "
                   "once a second and on exit")
    c.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing with this key")
    c.set_defaults(func=cmd_companion)
