#!/usr/bin/env python3
"""A lossy, jittery UDP proxy between two loopback endpoints (issue 7, "Packet loss").

    endpoint A (e.g. the SITL's offboard link)          endpoint B (e.g. the companion)
        A  --->  [sock_a : --listen-a]  ==drop p_ab, delay 0..J==>  [sock_b]  --->  B
        A  <---  [sock_a]  <==drop p_ba, delay 0..J==  [sock_b : --listen-b]  <---  B

Endpoint A sends to ``--listen-a``; what survives leaves from sock_b towards ``--to-b``. Endpoint
B sends to ``--listen-b`` (the port sock_b is bound to); what survives leaves from sock_a towards
``--to-a``. Each endpoint therefore sees a single peer (the proxy's socket on its side), so a
program that answers the peer it learnt from the first packet answers through the proxy too.
``--to-a`` / ``--to-b`` may be left out: the target is then the last sender heard on that side.

Every datagram is dropped with the probability of its direction (``--loss-ab``, ``--loss-ba``,
or ``--loss`` for both); each one that survives is held for a uniform random 0..``--jitter-ms``
ms, so datagrams can overtake each other. Per-direction ``random.Random`` generators seeded from
``--seed`` make the drop pattern and the delays a function of each direction's datagram index.
At most ``--max-queue`` datagrams wait per direction; more are dropped and counted as overflow.

One thread: a heap of (due time, sequence) and a ``select`` loop. SIGTERM / SIGINT end it
cleanly (datagrams still held are discarded and counted as ``discarded_at_exit``); on exit the
counters go to ``--stats`` as JSON. Loopback addresses only. Standard library only, so the
script runs with any Python 3 (``python tests/lossy_proxy.py -h``); ``LossyProxy`` is the same
thing as an importable class (``poll()`` drives one round of the loop).
"""

from __future__ import annotations

import argparse
import heapq
import ipaddress
import json
import random
import select
import signal
import socket
import sys
import time

MAX_DATAGRAM = 65535
DIRECTIONS = ("a_to_b", "b_to_a")


def parse_addr(text: str) -> tuple[str, int]:
    """``HOST:PORT`` or ``PORT`` (host 127.0.0.1) as a loopback address; anything else raises."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", text
    host = host or "127.0.0.1"
    if host == "localhost":
        host = "127.0.0.1"
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback or ":" in host:
        raise ValueError(f"{text!r}: only IPv4 loopback addresses (127.0.0.0/8) are allowed")
    p = int(port)
    if not 0 <= p <= 65535:
        raise ValueError(f"{text!r}: port out of range")
    return host, p


class Direction:
    """Counters, RNG and delay queue of one direction."""

    def __init__(self, name: str, loss: float, jitter_s: float, seed: int, max_queue: int):
        if not 0.0 <= loss <= 1.0:
            raise ValueError(f"{name}: loss {loss} not in [0, 1]")
        self.name, self.loss, self.jitter_s, self.max_queue = name, loss, jitter_s, max_queue
        self.rng = random.Random(f"{seed}:{name}")
        self.queued = 0
        self.received = self.dropped = self.overflow = self.forwarded = 0
        self.send_errors = self.discarded_at_exit = self.reordered = 0
        self.max_queue_seen = 0
        self.max_lateness_s = 0.0          # actual send time minus due time (scheduling delay)
        self.sum_lateness_s = 0.0
        self._last_sent_index = -1

    def admit(self) -> float | None:
        """The delay for the next datagram, or None if it is dropped. Two draws per datagram
        whatever happens, so the pattern depends only on the datagram's index."""
        self.received += 1
        d, j = self.rng.random(), self.rng.random()
        if d < self.loss:
            self.dropped += 1
            return None
        if self.queued >= self.max_queue:
            self.overflow += 1
            return None
        self.queued += 1
        self.max_queue_seen = max(self.max_queue_seen, self.queued)
        return j * self.jitter_s

    def sent(self, index: int, lateness_s: float, ok: bool) -> None:
        self.queued -= 1
        if not ok:
            self.send_errors += 1
            return
        self.forwarded += 1
        if index < self._last_sent_index:
            self.reordered += 1
        self._last_sent_index = max(self._last_sent_index, index)
        self.max_lateness_s = max(self.max_lateness_s, lateness_s)
        self.sum_lateness_s += lateness_s

    def stats(self) -> dict:
        return {
            "loss": self.loss, "received": self.received, "dropped": self.dropped,
            "overflow": self.overflow, "forwarded": self.forwarded,
            "send_errors": self.send_errors, "discarded_at_exit": self.discarded_at_exit,
            "reordered": self.reordered, "max_queue": self.max_queue_seen,
            "drop_fraction": (self.dropped + self.overflow) / self.received if self.received else 0.0,
            "max_lateness_ms": self.max_lateness_s * 1e3,
            "mean_lateness_ms": (self.sum_lateness_s / self.forwarded * 1e3) if self.forwarded else 0.0,
        }


class LossyProxy:
    """See the module docstring. ``listen_a``/``listen_b`` port 0 binds an ephemeral port (read
    ``address_a``/``address_b``); ``to_a``/``to_b`` None learns the target from traffic."""

    def __init__(self, listen_a: tuple[str, int], listen_b: tuple[str, int] = ("127.0.0.1", 0), *,
                 to_a: tuple[str, int] | None = None, to_b: tuple[str, int] | None = None,
                 loss_ab: float = 0.0, loss_ba: float = 0.0, jitter_ms: float = 0.0,
                 seed: int = 0, max_queue: int = 1024, rcvbuf: int = 1 << 21):
        for addr in (listen_a, listen_b, to_a, to_b):
            if addr is not None:
                parse_addr(f"{addr[0]}:{addr[1]}")          # loopback only
        if jitter_ms < 0:
            raise ValueError("jitter must be >= 0 ms")
        if max_queue < 1:
            raise ValueError("max_queue must be >= 1")
        self.sock_a = self._socket(listen_a, rcvbuf)
        self.sock_b = self._socket(listen_b, rcvbuf)
        self.to_a, self.to_b = to_a, to_b
        self.learn_a, self.learn_b = to_a is None, to_b is None
        self.config = {"listen_a": list(self.address_a), "listen_b": list(self.address_b),
                       "to_a": list(to_a) if to_a else None, "to_b": list(to_b) if to_b else None,
                       "loss_ab": loss_ab, "loss_ba": loss_ba, "jitter_ms": jitter_ms,
                       "seed": seed, "max_queue": max_queue}
        self.dirs = {"a_to_b": Direction("a_to_b", loss_ab, jitter_ms / 1e3, seed, max_queue),
                     "b_to_a": Direction("b_to_a", loss_ba, jitter_ms / 1e3, seed, max_queue)}
        self.heap: list = []           # (due, global seq, direction, per-direction index, data)
        self._seq = 0
        self._index = {"a_to_b": 0, "b_to_a": 0}
        self.stopping = False
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self.started = time.monotonic()
        self.closed = False

    @staticmethod
    def _socket(addr, rcvbuf: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        s.bind(addr)
        s.setblocking(False)
        return s

    @property
    def address_a(self) -> tuple[str, int]:
        return self.sock_a.getsockname()

    @property
    def address_b(self) -> tuple[str, int]:
        return self.sock_b.getsockname()

    # ------------------------------------------------------------------ loop
    def stop(self) -> None:
        """Ask ``run`` to return (safe from a signal handler or another thread)."""
        self.stopping = True
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def run(self, duration_s: float | None = None) -> dict:
        end = None if duration_s is None else time.monotonic() + duration_s
        while not self.stopping:
            timeout = 0.5
            if end is not None:
                timeout = min(timeout, end - time.monotonic())
                if timeout <= 0:
                    break
            self.poll(timeout)
        return self.stats()

    def poll(self, timeout: float = 0.0) -> None:
        """Wait up to ``timeout`` s for a datagram or the next due time; handle what is there."""
        now = time.monotonic()
        if self.heap:
            timeout = min(timeout, self.heap[0][0] - now)
        timeout = max(0.0, timeout)
        try:
            r, _, _ = select.select([self.sock_a, self.sock_b, self._wake_r], [], [], timeout)
        except InterruptedError:
            r = []
        if self._wake_r in r:
            try:
                while self._wake_r.recv(64):
                    pass
            except (BlockingIOError, InterruptedError):
                pass
        if self.sock_a in r:
            self._receive(self.sock_a, "a_to_b")
        if self.sock_b in r:
            self._receive(self.sock_b, "b_to_a")
        self._send_due()

    def _receive(self, sock: socket.socket, dname: str) -> None:
        d = self.dirs[dname]
        while True:
            try:
                data, peer = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:          # ICMP port unreachable from an earlier send: not data
                continue
            now = time.monotonic()
            if dname == "a_to_b" and self.learn_a:
                self.to_a = peer
            elif dname == "b_to_a" and self.learn_b:
                self.to_b = peer
            delay = d.admit()
            index = self._index[dname]
            self._index[dname] += 1
            if delay is None:
                continue
            heapq.heappush(self.heap, (now + delay, self._seq, dname, index, data))
            self._seq += 1

    def _send_due(self) -> None:
        now = time.monotonic()
        while self.heap and self.heap[0][0] <= now:
            due, _seq, dname, index, data = heapq.heappop(self.heap)
            sock, dest = (self.sock_b, self.to_b) if dname == "a_to_b" else (self.sock_a, self.to_a)
            ok = dest is not None
            if ok:
                try:
                    sock.sendto(data, dest)
                except OSError:     # ECONNREFUSED (nobody listening yet), ENOBUFS, ...
                    ok = False
            self.dirs[dname].sent(index, now - due, ok)
            now = time.monotonic()

    # ------------------------------------------------------------------ results
    def stats(self) -> dict:
        return {"config": self.config, "uptime_s": time.monotonic() - self.started,
                "queued": len(self.heap), **{k: d.stats() for k, d in self.dirs.items()}}

    def close(self) -> dict:
        """Discard what is still held, close the sockets; the final counters."""
        if not self.closed:
            for _due, _seq, dname, _index, _data in self.heap:
                self.dirs[dname].discarded_at_exit += 1
                self.dirs[dname].queued -= 1
            self.heap.clear()
            for s in (self.sock_a, self.sock_b, self._wake_r, self._wake_w):
                s.close()
            self.closed = True
        return self.stats()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_json(path: str, data: dict) -> None:
    tmp = f"{path}.tmp"
    with open(tmp, "w") as fh:
        json.dump(data, fh, indent=2)
    import os
    os.replace(tmp, path)          # a reader never sees half a file


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--listen-a", required=True, type=parse_addr,
                    help="[HOST:]PORT endpoint A sends to")
    ap.add_argument("--to-a", type=parse_addr, help="HOST:PORT of endpoint A (default: learnt)")
    ap.add_argument("--listen-b", default="127.0.0.1:0", type=parse_addr,
                    help="[HOST:]PORT endpoint B sends to (default: ephemeral, see --ready)")
    ap.add_argument("--to-b", type=parse_addr, help="HOST:PORT of endpoint B (default: learnt)")
    ap.add_argument("--loss", type=float, default=None, help="drop probability, both directions")
    ap.add_argument("--loss-ab", type=float, default=None, help="drop probability A -> B")
    ap.add_argument("--loss-ba", type=float, default=None, help="drop probability B -> A")
    ap.add_argument("--jitter-ms", type=float, default=0.0,
                    help="each forwarded datagram is delayed by uniform 0..J ms")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-queue", type=int, default=1024, help="datagrams held per direction")
    ap.add_argument("--duration", type=float, default=None, help="exit after this many s")
    ap.add_argument("--stats", help="write the counters (JSON) here on exit")
    ap.add_argument("--ready", help="write the bound addresses (JSON) here once listening")
    args = ap.parse_args(argv)
    base = 0.0 if args.loss is None else args.loss
    loss_ab = base if args.loss_ab is None else args.loss_ab
    loss_ba = base if args.loss_ba is None else args.loss_ba
    try:
        proxy = LossyProxy(args.listen_a, args.listen_b, to_a=args.to_a, to_b=args.to_b,
                           loss_ab=loss_ab, loss_ba=loss_ba, jitter_ms=args.jitter_ms,
                           seed=args.seed, max_queue=args.max_queue)
    except (OSError, ValueError) as exc:
        print(f"lossy_proxy: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: proxy.stop())
    signal.signal(signal.SIGINT, lambda *_: proxy.stop())
    if args.ready:
        write_json(args.ready, {"listen_a": list(proxy.address_a),
                                "listen_b": list(proxy.address_b)})
    print(f"lossy_proxy: A -> {proxy.address_a} -> B {args.to_b or '(learnt)'}; "
          f"B -> {proxy.address_b} -> A {args.to_a or '(learnt)'}; loss a->b {loss_ab:g}, "
          f"b->a {loss_ba:g}, jitter 0..{args.jitter_ms:g} ms, seed {args.seed}", flush=True)
    try:
        proxy.run(args.duration)
    finally:
        stats = proxy.close()
        if args.stats:
            write_json(args.stats, stats)
        print("lossy_proxy: " + json.dumps({k: {c: stats[k][c] for c in
                                                ("received", "dropped", "forwarded")}
                                            for k in DIRECTIONS}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
