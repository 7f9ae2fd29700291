"""The options the commands share: controller sets, checked numeric options, run directories."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shlex
import sys
import time
from pathlib import Path

from ..errors import UsageError
from ..mavlink.ids import PREDICTED_BLOCKS

log = logging.getLogger("qafttc_mav")


def controller_sets() -> dict[str, tuple[str, ...]]:
    """``--controller`` values: every kind of ``CONTROLLER_KINDS`` alone, ``both`` = afttcs and
    mrac, ``ablation`` = all of CONTROLLER_KINDS."""
    from ..afttcs.controller import CONTROLLER_KINDS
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
PREDICTED = number("number of periods", 0, PREDICTED_BLOCKS, integer=True)
SYSID = number("system id", 1, 255, integer=True)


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


def default_out(scenario: str) -> Path:
    return Path("runs") / f"{scenario}-{time.strftime('%Y%m%d-%H%M%S')}"


def progress(msg: str) -> None:
    print(f"  .. {msg}", file=sys.stderr, flush=True)


def controller_kinds() -> tuple[str, ...]:
    from ..afttcs.design import CONTROLLER_KINDS
    return tuple(CONTROLLER_KINDS)


def instance(text: str) -> int:
    """--instance: an integer 0..99 (the PX4 port scheme, see mavlink/ports.py)."""
    from ..mavlink.ports import check_instance
    try:
        return check_instance(int(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc) if "instance" in str(exc) else
                                         f"instance must be an integer in 0..99, got {text!r}") from exc


def address(text: str):
    """An address option: 'HOST:PORT', ':PORT', 'PORT' or 'udpout:HOST:PORT'."""
    from ..mavlink.link import parse_address
    try:
        return parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def connect(text: str) -> str:
    """--connect: 'HOST:PORT' or a pymavlink UDP URL 'udpout:HOST:PORT' (the port is checked)."""
    address(text)
    return text
