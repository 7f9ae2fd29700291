"""Process supervision: the children a run starts are always stopped (on success, on error
and on Ctrl-C), a child that exits early is reported with the cause from its log, and every
flight gets UDP ports no other flight of this process was given.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

from ..errors import ProcessFailed


def qafttc_command() -> list[str]:
    """The argv prefix that runs this package's command line in a child process."""
    return [sys.executable, "-m", "qafttc_mav"]


_HANDED_OUT: list[int] = []          # the ports free_udp_port gave out last, newest at the end
_HANDED_OUT_KEEP = 64
_HANDED_OUT_LOCK = threading.Lock()


PORT_SHARE_ENV = "QAFTTC_PORT_SHARE"


def _port_share() -> tuple[int, int]:
    """(i, n) of ``QAFTTC_PORT_SHARE=i/n``: this process and its children hand out only ports p
    with p % n == i, so that n parallel test workers (and the processes they start) never hand
    out the same port; (0, 1) when unset."""
    v = os.environ.get(PORT_SHARE_ENV, "")
    try:
        i, n = (int(a) for a in v.split("/"))
    except ValueError:
        return 0, 1
    return (i % n, n) if n > 0 else (0, 1)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to now and that this process has not handed
    out among its last 64. The kernel may give the same free port to two bind(0) calls in a row,
    and the two processes it was meant for then collide ("Address already in use", seen once in
    CI: a SITL and a companion given the same port). Within ``QAFTTC_PORT_SHARE`` if it is set
    (:func:`_port_share`)."""
    share, n = _port_share()
    with _HANDED_OUT_LOCK:
        for _ in range(1000):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
            s.close()
            if port % n == share and port not in _HANDED_OUT:
                _HANDED_OUT.append(port)
                del _HANDED_OUT[:-_HANDED_OUT_KEEP]
                return port
    raise OSError("no free UDP port that was not handed out just before")


# the last line of a child's log that says why it failed: our CLI's one-line error (argparse's
# too), a logged ERROR/CRITICAL, or the final line of a traceback ("ValueError: ...")
_CAUSE_RE = re.compile(r"^(?:qafttc-mav[^:]*: (?:error|internal error): .*"
                       r"|(?:ERROR|CRITICAL) \S+: .*"
                       r"|[A-Za-z_][\w.]*(?:Error|Exception|Timeout|Failed|Exit)(?:: .*)?)$")
_CAUSE_TAIL_BYTES = 65536


def failure_cause(log_path: Path | None) -> str | None:
    """The last error line of a child's log (see _CAUSE_RE; without a leading
    "qafttc-mav: error: "), or None."""
    if log_path is None:
        return None
    try:
        with open(log_path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(0, fh.tell() - _CAUSE_TAIL_BYTES))
            text = fh.read().decode(errors="replace")
    except OSError:
        return None
    for line in reversed(text.splitlines()):
        line = line.strip()
        if _CAUSE_RE.match(line):
            return line.removeprefix("qafttc-mav: error: ")[:500]
    return None


# every ProcessGroup with running children, so that an interrupt of the main thread can stop
# those that other threads started (bench runs flights in threads)
_LIVE_GROUPS: "weakref.WeakSet[ProcessGroup]" = weakref.WeakSet()
SHUTTING_DOWN = threading.Event()     # stop_all_groups ran: no new processes


def stop_all_groups(timeout: float = 0.5) -> None:
    """Stop every live ProcessGroup's children and refuse new ones (an interrupted command)."""
    SHUTTING_DOWN.set()
    groups = list(_LIVE_GROUPS)
    taken = [g._take() for g in groups]
    for procs in taken:                 # every child gets SIGTERM at once, then one deadline
        _terminate(procs)
    deadline = time.monotonic() + timeout
    for g, procs in zip(groups, taken):
        _reap(procs, deadline)
        _LIVE_GROUPS.discard(g)


def _terminate(procs) -> None:
    for _, proc in procs:
        if proc.poll() is None:
            try:
                proc.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass


def _reap(procs, deadline: float) -> None:
    """Wait for each process until ``deadline``, then SIGKILL its process group."""
    for _, proc in procs:
        try:
            proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()


def shutting_down() -> bool:
    """stop_all_groups ran (an interrupted command): the processes of every flight are ending."""
    return SHUTTING_DOWN.is_set()


def allow_new_groups() -> None:
    """Undo stop_all_groups' refusal of new processes (a new command in the same process)."""
    SHUTTING_DOWN.clear()


class ProcessGroup:
    """Child processes that are always stopped (SIGTERM, then SIGKILL)."""

    def __init__(self):
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.logs: dict[int, Path] = {}          # pid -> its log file
        self._lock = threading.Lock()
        self.stopped = False                     # stop() ran: check() fails from then on

    def start(self, name: str, argv: list[str], log_path: Path | None = None) -> subprocess.Popen:
        if SHUTTING_DOWN.is_set():
            raise ProcessFailed(f"not starting {name}: interrupted")
        self.stopped = False
        out = open(log_path, "wb") if log_path else subprocess.DEVNULL
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        try:
            proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=env,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
        finally:
            if log_path:
                out.close()          # the child has its own copy of the descriptor
        with self._lock:
            self.procs.append((name, proc))
            if log_path:
                self.logs[proc.pid] = Path(log_path)
        _LIVE_GROUPS.add(self)
        return proc

    def check(self) -> None:
        """ProcessFailed if a child has exited: its exit code and the cause from its log."""
        if self.stopped:
            raise ProcessFailed("the flight's processes were stopped")
        for name, proc in list(self.procs):
            if proc.poll() is not None:
                log_path = self.logs.get(proc.pid)
                msg = f"{name} exited early with code {proc.returncode}"
                cause = failure_cause(log_path)
                if cause:
                    msg += f": {cause}"
                if log_path:
                    msg += f" (log: {log_path})"
                raise ProcessFailed(msg)

    def _take(self) -> list:
        """The children, handed over for stopping (check() fails from now on)."""
        with self._lock:
            procs = list(self.procs)
            self.procs.clear()
            self.stopped = True
        return procs

    def stop(self, timeout: float = 3.0) -> None:
        """SIGTERM to every child, SIGKILL to those still running ``timeout`` s later."""
        procs = self._take()
        _terminate(procs)
        _reap(procs, time.monotonic() + timeout)
        _LIVE_GROUPS.discard(self)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        # interrupted: the user waits, so children get 0.5 s after SIGTERM before SIGKILL
        self.stop(0.5 if exc_type is not None and issubclass(exc_type, KeyboardInterrupt)
                  else 3.0)


@dataclass
class FlightPorts:
    driver: int
    sitl_gcs: int
    sitl_offboard: int
    companion: int

    @classmethod
    def free(cls) -> "FlightPorts":
        return cls(*sorted(free_udp_port() for _ in range(4)))     # four distinct ports
