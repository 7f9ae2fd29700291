"""``qafttc-mav campaign CAMPAIGN.yaml [--out DIR] [--workers N] [--engine local|ray]
[--ray-address ADDR] [--transport inprocess|mavlink] [--limit N]``."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path


def _positive_int(lo: int, hi: int, what: str):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer number of {what} in "
                                             f"[{lo}, {hi}], got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer number of {what} in "
                                             f"[{lo}, {hi}], got {v}")
        return v
    return parse


def cmd_campaign(args) -> int:
    from ..campaign.results import format_summary
    from ..campaign.runner import run_campaign
    from ..campaign.spec import load_campaign
    campaign = load_campaign(args.campaign)          # the file is read and parsed here, once
    out = Path(args.out) if args.out else Path("runs") / f"campaign-{campaign.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    summary = run_campaign(args.campaign, out, workers=args.workers, engine=args.engine,
                           ray_address=args.ray_address, limit=args.limit,
                           transport=args.transport, campaign=campaign)
    print(format_summary(summary))
    run = summary["run"]
    print(f"{summary['rows']} flights ({run['flights_flown']} flown now) in {run['wall_s']:.1f} s "
          f"wall on {run['engine']} x{run['workers']}; results in {out}/results.parquet, "
          f"summary.json, plots/")
    return 0


def add_parser(sub) -> None:
    c = sub.add_parser("campaign", help="fly a fault-injection campaign (many flights) and "
                       "report the fault-tolerance envelope")
    c.add_argument("campaign", help="campaign YAML, or a name in configs/campaigns (smoke)")
    c.add_argument("--out", help="output directory (default runs/campaign-<name>-<timestamp>); "
                   "an existing one is continued")
    c.add_argument("--workers", type=_positive_int(1, 256, "worker processes"),
                   default=os.cpu_count() or 1, help="parallel flights (default: the cores, %(default)s)")
    c.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local process pool (default) or Ray")
    c.add_argument("--ray-address", metavar="ADDR", help="an existing Ray cluster (default: a "
                   "local ray.init())")
    c.add_argument("--transport", choices=("inprocess", "mavlink"), default="inprocess")
    c.add_argument("--limit", type=_positive_int(1, 10_000_000, "cases"),
                   help="fly only the first N cases")
    c.set_defaults(func=cmd_campaign)