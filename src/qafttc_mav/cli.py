"""``qafttc-mav``: the command line (README, "Commands")."""

from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import os
import shlex
import signal
import sys
import threading
import time
import traceback
from pathlib import Path

from .errors import QafttcError, UsageError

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


# ------------------------------------------------------------------ numeric options
def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e16 else f"{v:g}"


def number(what: str, lo: float, hi: float, *, lo_open: bool = False, integer: bool = False,
           note: str = ""):
    """An argparse ``type=``: a finite float (or an integer) in [lo, hi] ((lo, hi] with
    ``lo_open``); anything else is ``argument --opt: must be a finite <what> in [lo, hi], got X``."""
    interval = f"{'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}]"

    def parse(text: str):
        try:
            v = int(text, 10) if integer else float(text)
        except (TypeError, ValueError):
            v = None
        if v is None or not math.isfinite(v) or not (v > lo if lo_open else v >= lo) or v > hi:
            shown = text if isinstance(text, str) and text.strip() == text and text else repr(text)
            kind = "an integer" if integer else "a finite"
            raise argparse.ArgumentTypeError(f"must be {kind} {what} in {interval}{note}, "
                                             f"got {shown}")
        return v

    parse.__name__ = what           # argparse names the type in some messages
    return parse


# the ranges of every numeric option (README "Commands" lists them)
SEED_MAX = 2 ** 32 - 1
SEED = number("seed", 0, SEED_MAX, integer=True)
SEEDS = number("number of seeds", 1, 1000, integer=True)
JOBS = number("number of worker processes", 1, 64, integer=True)
SPEED = number("number of times real time", 0.01, 100)
FAILSAFE_TIMEOUT = number("number of seconds", 0.05, 10)
MAX_TIME = number("number of seconds of simulated time", 0, 1e6, lo_open=True)
MAX_IDLE = number("number of seconds", 0, 1e6, lo_open=True)
LOE_INTERVAL = number("number of seconds of vehicle time", 0.02, 10)
REALTIME_SECONDS = number("number of seconds", 2, 3600)
MOTOR = number("motor number", 0, 4, integer=True, note=" (0: all motors)")
LOE = number("loss-of-effectiveness factor", 0, 1)


def check_seed_range(args) -> None:
    """SEED..SEED+N-1 must all be valid seeds."""
    last = args.seed + args.seeds - 1
    if last > SEED_MAX:
        raise UsageError(f"--seed {args.seed} --seeds {args.seeds} goes up to seed {last}, "
                         f"above {SEED_MAX}")


def add_seed_options(parser, jobs: bool = False) -> None:
    parser.add_argument("--seed", type=SEED, default=0,
                        help="noise seed 0..2**32-1 (first seed with --seeds)")
    parser.add_argument("--seeds", type=SEEDS, default=1, metavar="N",
                        help="fly seeds SEED..SEED+N-1; N > 1: per-seed artefacts in "
                             "OUT/seed-<seed>/, mean/std/worst in OUT/metrics.json")
    if jobs:
        parser.add_argument("--jobs", type=JOBS, default=1, metavar="J",
                            help="with --seeds: simulate J seeds at a time in worker processes "
                                 "(same results as serial)")


def interrupted(exc: BaseException | None) -> bool:
    """Whether ``exc`` is, or was caused by, a KeyboardInterrupt (Ctrl-C or SIGTERM): raised
    inside a call from compiled code (numba) it comes out as a SystemError with the interrupt
    as its context."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


# ------------------------------------------------------------------ run directories
class RunStatus:
    """``OUT/status.json``: {"status": "partial" | "complete", "reason": ..., "command": ...},
    written "partial" when a run starts and rewritten at its end: "complete" if it finished,
    still "partial" with the error (or "interrupted") as reason if not."""

    def __init__(self, out: Path, argv: list[str] | None):
        self.path = Path(out) / "status.json"
        self.command = shlex.join(["qafttc-mav", *(argv or [])])
        self.reason = "finished"

    def write(self, status: str, reason: str) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps({"status": status, "reason": reason, "command": self.command},
                                  indent=2) + "\n")
        os.replace(tmp, self.path)

    def __enter__(self) -> "RunStatus":
        self.write("partial", "running (or stopped without a trace: killed)")
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.write("complete", self.reason)
            return
        reason = "interrupted" if interrupted(exc) else (str(exc) or exc_type.__name__)
        try:
            self.write("partial", reason)
        except OSError:
            log.warning("could not write %s", self.path)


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
    from .params import load_vehicle_config
    from .scenario import check_run_size, load_scenario, resolve_scenario_path

    check_seed_range(args)
    scenario = load_scenario(args.scenario)
    vcfg = load_vehicle_config(args.vehicle_config) if args.vehicle_config else load_vehicle_config()
    ccfg = (load_controller_config(args.controller_config) if args.controller_config
            else load_controller_config())
    check_run_size(scenario, vcfg.vehicle.dt_s, resolve_scenario_path(args.scenario))
    kinds = controller_sets()[args.controller]
    out = Path(args.out) if args.out else _default_out(scenario.name)
    with RunStatus(out, getattr(args, "argv", None)):
        return _simulate(args, scenario, vcfg, ccfg, kinds, out)


def _simulate(args, scenario, vcfg, ccfg, kinds, out: Path) -> int:
    from .analysis.metrics import format_table
    from .analysis.report import seed_dir, write_artefacts, write_seeds_summary
    from .sim.simulate import simulate_with_twins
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
        results = _map_in_pool(_simulate_seed, tasks, jobs)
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


def _pool_worker_init() -> None:
    # Ctrl-C reaches the whole foreground process group: the parent stops the workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _map_in_pool(fn, tasks: list, jobs: int) -> list:
    """``fn`` over ``tasks`` in ``jobs`` worker processes; on an error or an interrupt the
    workers are terminated at once (a plain ``with ProcessPoolExecutor`` waits for them)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_pool_worker_init)
    try:
        results = list(pool.map(fn, tasks))
    except BaseException:
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(1.0)
        raise
    pool.shutdown()
    return results


def cmd_bench(args) -> int:
    from .bench import format_bench, run_bench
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


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``qafttc-mav run: error: argument --speed: ...``, exit 2),
    as every other error of the CLI; ``-h`` shows the usage. Subparsers are of this class too."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="qafttc-mav", description=__doc__)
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
    b.add_argument("--realtime-seconds", type=REALTIME_SECONDS, default=60.0, metavar="S",
                   help="length of the real-time measurement, 2..3600 s (default %(default)s)")
    b.set_defaults(func=cmd_bench)

    try:
        from .mavlink import cli as mavcli
    except ImportError:  # pragma: no cover - the MAVLink layer is part of the package
        mavcli = None
    if mavcli is not None:
        mavcli.add_commands(sub)
    from .campaign import cli as campaign_cli
    campaign_cli.add_commands(sub)
    return ap


# commands that handle SIGINT/SIGTERM themselves (they stop their loops and exit 0)
OWN_SIGNALS = ("sitl", "companion")


def _on_stop_signal(signum, frame):
    """SIGINT/SIGTERM: KeyboardInterrupt once (the command cleans up: stops its processes,
    marks its run directory partial); further signals are ignored while it does."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt


def debug_enabled(args=None) -> bool:
    """``-v`` or QAFTTC_DEBUG=1: errors come with their traceback (QAFTTC_DEBUG is inherited by
    the SITL and companion processes ``run`` starts)."""
    return bool(getattr(args, "verbose", False)) or \
        os.environ.get("QAFTTC_DEBUG", "") not in ("", "0")


def _error(args, exc: BaseException, text: str, rc: int = 2) -> int:
    if debug_enabled(args):
        traceback.print_exception(type(exc), exc, exc.__traceback__, file=sys.stderr)
    print(f"qafttc-mav: error: {text}", file=sys.stderr)
    return rc


def main(argv: list[str] | None = None) -> int:
    own_process = argv is None      # the command line of this process, not a call from a test
    argv = list(sys.argv[1:] if argv is None else argv)
    driver = sys.modules.get("qafttc_mav.mavlink.driver")
    if driver is not None:          # (an earlier interrupted main() in this process)
        driver.allow_new_groups()
    args = build_parser().parse_args(argv)
    args.argv = argv
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    saved = None
    if args.command not in OWN_SIGNALS and threading.current_thread() is threading.main_thread():
        # Ctrl-C and SIGTERM stop the command (and what it started) even where SIGINT was
        # inherited as ignored (a background job of a non-interactive shell)
        saved = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
        signal.signal(signal.SIGINT, _on_stop_signal)
        signal.signal(signal.SIGTERM, _on_stop_signal)
    try:
        return _dispatch(args)
    finally:
        if saved is not None:
            signal.signal(signal.SIGINT, saved[0])
            signal.signal(signal.SIGTERM, saved[1])
        if own_process:
            _quick_exit_gc()


def _quick_exit_gc() -> None:
    """The process is about to exit: move every object out of the cyclic collector's reach.
    With numba's compiled kernels loaded, the interpreter's last collections walk hundreds of
    thousands of objects (0.2 s of a stop that must take under 1 s, measured: 0.20 s exit
    before, 0.04 s after). Objects are still freed by reference counting; only cyclic garbage
    is left to the operating system, and every file is closed by its ``with`` before this."""
    gc.collect()     # whatever finalizers are pending run now, as they would have at exit
    gc.freeze()


def _dispatch(args) -> int:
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
    except KeyboardInterrupt:
        _stop_started_processes()
        print("qafttc-mav: interrupted", file=sys.stderr)
        return 130
    except UsageError as exc:     # options that do not go together
        print(f"qafttc-mav: error: {exc}", file=sys.stderr)
        return 2
    except QafttcError as exc:    # config, lockstep and process errors: their message says it
        return _error(args, exc, str(exc))
    except OSError as exc:        # e.g. a UDP port already in use, an unwritable --out
        return _error(args, exc, str(exc))
    except ValueError as exc:     # a value no option check caught (e.g. in --connect)
        return _error(args, exc, str(exc) or type(exc).__name__)
    except MemoryError as exc:
        return _error(args, exc, "out of memory")
    except Exception as exc:      # a bug: one line; -v or QAFTTC_DEBUG=1 shows the traceback
        if interrupted(exc):
            _stop_started_processes()
            print("qafttc-mav: interrupted", file=sys.stderr)
            return 130
        hint = "" if debug_enabled(args) else " (run with -v or QAFTTC_DEBUG=1 for the traceback)"
        return _error(args, exc, f"internal error: {type(exc).__name__}: {exc}{hint}", rc=1)


def _stop_started_processes() -> None:
    """Stop the SITL and companion processes other threads (bench) may still have running."""
    driver = sys.modules.get("qafttc_mav.mavlink.driver")
    if driver is not None:
        driver.stop_all_groups()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
