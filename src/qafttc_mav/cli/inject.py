"""``qafttc-mav inject``: a motor fault over UDP, as a ground tool sends it."""

from __future__ import annotations

import sys

from ..errors import UsageError
from .options import LOE, MOTOR, connect, instance


def cmd_inject(args) -> int:
    # --motor is always typed out (argparse: required); 0 (all motors) only with --off/--clear
    if args.loe is not None and args.motor == 0:
        raise UsageError("argument --motor: --loe needs a motor in [1, 4], got 0")
    from ..orchestration.inject import inject
    from ..mavlink.ports import instance_ports
    try:
        connect = args.connect or f"udpout:127.0.0.1:{instance_ports(args.instance).gcs_local}"
        print(inject(connect, args.motor, args.loe, args.off, args.clear, sysid=1 + args.instance,
                     signing_key=args.signing_key))
    except ValueError as exc:
        print(f"qafttc-mav: error: {exc}", file=sys.stderr)
        return 2
    return 0


def add_parser(sub) -> None:
    j = sub.add_parser("inject", help="inject a motor fault over UDP")
    j.add_argument("--motor", type=MOTOR, metavar="N", required=True,
                   help="motor 1..4; 0 = all motors (--off/--clear only); always required")
    what = j.add_mutually_exclusive_group(required=True)
    what.add_argument("--loe", type=LOE, metavar="F",
                      help="PARAM_SET SIM_MOTn_LOE = F, in [0, 1]")
    what.add_argument("--off", action="store_true", help="MAV_CMD_INJECT_FAILURE OFF (gamma = 1)")
    what.add_argument("--clear", action="store_true",
                      help="MAV_CMD_INJECT_FAILURE OK (gamma = 0)")
    j.add_argument("--instance", type=instance, default=0, metavar="I")
    j.add_argument("--connect", type=connect, help="vehicle address (default udpout:127.0.0.1:18570+i)")
    j.add_argument("--signing-key", metavar="FILE", help="sign the request with this key")
    j.set_defaults(func=cmd_inject)
