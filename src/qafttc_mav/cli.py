"""``qafttc-mav``: the command line (DESIGN section 3)."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

from .errors import QafttcError

log = logging.getLogger("qafttc_mav")

KINDS = {"afttcs": ("afttcs",), "mrac": ("mrac",), "both": ("afttcs", "mrac")}


def _default_out(scenario: str) -> Path:
    return Path("runs") / f"{scenario}-{time.strftime('%Y%m%d-%H%M%S')}"


def _progress(msg: str) -> None:
    print(f"  .. {msg}", file=sys.stderr, flush=True)


def cmd_simulate(args) -> int:
    from .afttcs.controller import load_controller_config
    from .analysis.metrics import format_table
    from .analysis.report import write_artefacts
    from .params import load_vehicle_config
    from .scenario import load_scenario
    from .sim.simulate import simulate_with_twins

    scenario = load_scenario(args.scenario)
    vcfg = load_vehicle_config(args.vehicle_config) if args.vehicle_config else load_vehicle_config()
    ccfg = (load_controller_config(args.controller_config) if args.controller_config
            else load_controller_config())
    out = Path(args.out) if args.out else _default_out(scenario.name)
    t0 = time.perf_counter()
    runs, twins = simulate_with_twins(scenario, vcfg, ccfg, KINDS[args.controller], args.seed,
                                      progress=_progress)
    wall = time.perf_counter() - t0
    metrics = write_artefacts(out, scenario.name, args.seed, runs, twins)
    print(format_table(metrics))
    print(f"{len(runs) + len(twins)} runs of {scenario.duration_s:.0f} s in {wall:.1f} s wall; "
          f"artefacts in {out}")
    return 0


def cmd_bench(args) -> int:
    from .bench import format_bench, run_bench
    out = Path(args.json) if args.json else Path("runs") / f"bench-{time.strftime('%Y%m%d-%H%M%S')}.json"
    r = run_bench(out, realtime_s=args.realtime_seconds)
    print(format_bench(r))
    print(f"JSON: {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="qafttc-mav", description=__doc__)
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = ap.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="plant and controller in one process (no MAVLink)")
    s.add_argument("scenario", help="scenario YAML, or a name in configs/scenarios (scenario2)")
    s.add_argument("--controller", choices=tuple(KINDS), default="both")
    s.add_argument("--out", help="output directory (default runs/<scenario>-<timestamp>)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--vehicle-config", help="vehicle YAML (default configs/qballx4.yaml)")
    s.add_argument("--controller-config", help="controller YAML (default configs/afttcs.yaml)")
    s.set_defaults(func=cmd_simulate)

    b = sub.add_parser("bench", help="measure speed: real-time factors, step costs, latency")
    b.add_argument("--json", help="write the table as JSON here (default runs/bench-<timestamp>.json)")
    b.add_argument("--realtime-seconds", type=float, default=60.0)
    b.set_defaults(func=cmd_bench)

    try:
        from .mavlink import cli as mavcli
    except ImportError:  # pragma: no cover - the MAVLink layer is part of the package
        mavcli = None
    if mavcli is not None:
        mavcli.add_commands(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        prof_dir = os.environ.get("QAFTTC_PROFILE")
        if prof_dir:   # profile this process (any subcommand) into QAFTTC_PROFILE/<cmd>-<pid>.prof
            import cProfile
            prof = cProfile.Profile()
            try:
                return prof.runcall(args.func, args)
            finally:
                Path(prof_dir).mkdir(parents=True, exist_ok=True)
                prof.dump_stats(str(Path(prof_dir) / f"{args.command}-{os.getpid()}.prof"))
        return args.func(args)
    except QafttcError as exc:
        print(f"qafttc-mav: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:        # e.g. a UDP port already in use, an unwritable --out
        print(f"qafttc-mav: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("qafttc-mav: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
