"""``qafttc-mav bench``: speed, measured in one sitting (bench.py)."""

from __future__ import annotations

import time
from pathlib import Path

from .options import REALTIME_SECONDS


def cmd_bench(args) -> int:
    from ..bench import format_bench, run_bench
    out = Path(args.json) if args.json else Path("runs") / f"bench-{time.strftime('%Y%m%d-%H%M%S')}.json"
    out.parent.mkdir(parents=True, exist_ok=True)      # an unusable --json fails now, not at the end
    existed = out.exists()
    with open(out, "a"):
        pass
    if not existed:
        out.unlink()
    r = run_bench(out, realtime_s=args.realtime_seconds)
    print(format_bench(r))
    print(f"JSON: {out}")
    return 0


def add_parser(sub) -> None:
    b = sub.add_parser("bench", help="measure speed: real-time factors, step costs, latency")
    b.add_argument("--json", help="write the table as JSON here (default runs/bench-<timestamp>.json)")
    b.add_argument("--realtime-seconds", type=REALTIME_SECONDS, default=60.0, metavar="S",
                   help="length of the real-time measurement, 2..3600 s (default %(default)s)")
    b.set_defaults(func=cmd_bench)
