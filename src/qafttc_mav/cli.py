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


def controller_sets() -> dict[str, tuple[str, ...]]:
    """``--controller`` values: every kind of ``CONTROLLER_KINDS`` alone, ``both`` = afttcs and
    mrac, ``ablation`` = all of CONTROLLER_KINDS."""
    from .afttcs.controller import CONTROLLER_KINDS
    sets = {k: (k,) for k in CONTROLLER_KINDS}
    sets["both"] = ("afttcs", "mrac")
    sets["ablation"] = tuple(CONTROLLER_KINDS)
    return sets


class LazyChoices:
    """argparse ``choices`` computed on first use: importing the controller module costs ~2 s
    (scipy), which ``sitl``, ``inject`` and a plain ``simulate`` must not pay at start-up."""

    def __init__(self, values):
        self._fn, self._values = values, None

    def values(self) -> tuple[str, ...]:
        if self._values is None:
            self._values = tuple(self._fn())
        return self._values

    def __contains__(self, item) -> bool:
        return item in self.values()

    def __iter__(self):
        return iter(self.values())

    def __len__(self) -> int:
        return len(self.values())


def controller_set_choices() -> LazyChoices:
    return LazyChoices(lambda: tuple(controller_sets()))


def add_seed_options(parser, jobs: bool = False) -> None:
    parser.add_argument("--seed", type=int, default=0, help="noise seed (first seed with --seeds)")
    parser.add_argument("--seeds", type=_positive_int, default=1, metavar="N",
                        help="fly seeds SEED..SEED+N-1; N > 1: per-seed artefacts in "
                             "OUT/seed-<seed>/, mean/std/worst in OUT/metrics.json")
    if jobs:
        parser.add_argument("--jobs", type=_positive_int, default=1, metavar="J",
                            help="with --seeds: simulate J seeds at a time in worker processes "
                                 "(same results as serial)")


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from exc
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _default_out(scenario: str) -> Path:
    return Path("runs") / f"{scenario}-{time.strftime('%Y%m%d-%H%M%S')}"


def _progress(msg: str) -> None:
    print(f"  .. {msg}", file=sys.stderr, flush=True)


def _simulate_seed(task) -> tuple[dict, int]:
    """One seed of ``simulate``: fly, write its artefacts, return (metrics, number of runs).
    Module level, so that a process pool can run it; the same code runs serially."""
    from .analysis.report import write_artefacts
    from .sim.simulate import simulate_with_twins
    scenario, vcfg, ccfg, kinds, seed, out, tag = task
    progress = _progress if not tag else (lambda m: _progress(f"{tag}{m}"))
    runs, twins = simulate_with_twins(scenario, vcfg, ccfg, kinds, seed, progress=progress)
    return write_artefacts(out, scenario.name, seed, runs, twins), len(runs) + len(twins)


def cmd_simulate(args) -> int:
    from .afttcs.controller import load_controller_config
    from .analysis.metrics import format_table
    from .analysis.report import seed_dir, write_artefacts, write_seeds_summary
    from .params import load_vehicle_config
    from .scenario import load_scenario
    from .sim.simulate import simulate_with_twins

    scenario = load_scenario(args.scenario)
    vcfg = load_vehicle_config(args.vehicle_config) if args.vehicle_config else load_vehicle_config()
    ccfg = (load_controller_config(args.controller_config) if args.controller_config
            else load_controller_config())
    kinds = controller_sets()[args.controller]
    out = Path(args.out) if args.out else _default_out(scenario.name)
    t0 = time.perf_counter()
    if args.seeds == 1:
        runs, twins = simulate_with_twins(scenario, vcfg, ccfg, kinds, args.seed,
                                          progress=_progress)
        wall = time.perf_counter() - t0
        metrics = write_artefacts(out, scenario.name, args.seed, runs, twins)
        print(format_table(metrics))
        print(f"{len(runs) + len(twins)} runs of {scenario.duration_s:.0f} s in {wall:.1f} s wall; "
              f"artefacts in {out}")
        return 0
    seeds = list(range(args.seed, args.seed + args.seeds))
    tasks = [(scenario, vcfg, ccfg, kinds, s, seed_dir(out, s), f"seed {s}: ") for s in seeds]
    jobs = min(args.jobs, len(seeds))
    if jobs > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            results = list(pool.map(_simulate_seed, tasks))
    else:
        results = [_simulate_seed(t) for t in tasks]
    wall = time.perf_counter() - t0
    metrics = write_seeds_summary(out, scenario.name, [m for m, _ in results])
    print(format_table(metrics))
    n_runs = sum(n for _, n in results)
    print(f"{n_runs} runs of {scenario.duration_s:.0f} s ({len(seeds)} seeds, {jobs} job"
          f"{'s' if jobs > 1 else ''}) in {wall:.1f} s wall; artefacts in {out} "
          f"(per seed in {seed_dir(out, seeds[0]).name}/ ..)")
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
    s.add_argument("--controller", choices=controller_set_choices(), default="both",
                   metavar="KIND", help="%(choices)s: one controller kind, both (afttcs and "
                   "mrac) or ablation (every kind); default %(default)s")
    s.add_argument("--out", help="output directory (default runs/<scenario>-<timestamp>)")
    add_seed_options(s, jobs=True)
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
