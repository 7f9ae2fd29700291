"""``qafttc-mav``: the command line (README, "Commands"), one module per command."""

from __future__ import annotations

import argparse
import gc
import logging
import os
import signal
import sys
import threading
import traceback
from pathlib import Path

from ..errors import QafttcError, UsageError
from . import bench, campaign, companion, inject, keygen, run, simulate, sitl
from .options import interrupted

log = logging.getLogger("qafttc_mav")
COMMANDS = (simulate, bench, run, sitl, companion, inject, keygen, campaign)


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``qafttc-mav run: error: argument --speed: ...``, exit 2),
    as every other error of the CLI; ``-h`` shows the usage. Subparsers are of this class too."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="qafttc-mav", description=__doc__)
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = ap.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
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
    supervision = sys.modules.get("qafttc_mav.orchestration.supervision")
    if supervision is not None:     # (an earlier interrupted main() in this process)
        supervision.allow_new_groups()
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
    supervision = sys.modules.get("qafttc_mav.orchestration.supervision")
    if supervision is not None:
        supervision.stop_all_groups()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
