"""UDP MAVLink 2 endpoints built on pymavlink's framing.

Every datagram is parsed on its own (a UDP datagram holds whole frames; leftovers are a truncated
frame). What cannot be decoded -- random bytes, bad CRC, unknown message ids, truncated frames --
is dropped and counted, never raised. Replies go to the configured remote and to every peer heard
recently (so a GCS, ``qafttc-mav inject`` and a scenario driver can share one link).
"""

from __future__ import annotations

import json
import logging
import os
import select
import socket
import struct
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

log = logging.getLogger(__name__)

PEER_TTL_S = 10.0
MAX_DATAGRAM = 65535
# a datagram longer than this is dropped unread ("oversized datagram"): ours and every ground
# tool's stay under the 1500-byte MTU; a hostile 64 KiB one would cost a parse of 230 frames
MAX_ACCEPT_DATAGRAM = 2048
MAGIC = (b"\xfd", b"\xfe")
MAX_READ_BATCH = 256            # datagrams read per receive() call     # MAVLink 2 and MAVLink 1 frame starts
BATCH_BYTES = 1400        # queued frames share a datagram up to this size (no IP fragmentation)


def split_frames(data: bytes) -> list[bytes]:
    """The MAVLink frames of one datagram, by their header lengths (whatever does not look like a
    frame is returned as one chunk, for the parser to reject)."""
    out, i, n = [], 0, len(data)
    while i < n:
        b = data[i]
        if b == 0xFD and i + 10 <= n:
            ln = 10 + data[i + 1] + 2 + (13 if data[i + 2] & 0x01 else 0)
        elif b == 0xFE and i + 6 <= n:
            ln = 6 + data[i + 1] + 2
        else:
            out.append(data[i:])
            break
        out.append(data[i:i + ln])
        i += ln
    return out


def frame_crc_ok(frame: bytes) -> bool:
    """CRC check of one unsigned MAVLink 2 frame with pymavlink's CRC_EXTRA table (no decode)."""
    if len(frame) < 12 or frame[0] != 0xFD or frame[2] & 0x01:
        return False
    plen = frame[1]
    if len(frame) != 12 + plen:
        return False
    msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    cls = mavlink2.mavlink_map.get(msgid)
    if cls is None:
        return False
    crc = mavlink2.x25crc(frame[1:10 + plen])
    crc.accumulate(bytes((cls.crc_extra,)))
    return crc.crc == (frame[10 + plen] | (frame[11 + plen] << 8))


def reset_parser(parser) -> None:
    """Empty a pymavlink parser: a datagram is decoded on its own, so that a truncated frame at
    its end does not join the next datagram's bytes. pymavlink has no public reset; these are
    the fields its constructor sets."""
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False


def frame_msgid(frame: bytes) -> int | None:
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    if len(frame) >= 6 and frame[0] == 0xFE:
        return frame[5]
    return None


def parse_address(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """'HOST:PORT', ':PORT', 'PORT' or pymavlink-style 'udpout:HOST:PORT' -> (host, port)."""
    for prefix in ("udpout:", "udpin:", "udp:", "udp://", "udpout://", "udpin://"):
        if text.startswith(prefix):
            text = text[len(prefix):]
    host, _, port = text.rpartition(":")
    try:
        port_i = int(port)
    except ValueError as exc:
        raise ValueError(f"bad UDP address {text!r}: expected HOST:PORT") from exc
    if not 0 < port_i < 65536:
        raise ValueError(f"bad UDP port in {text!r}")
    return (host or default_host, port_i)


KINDS = ("bad_data", "truncated", "wrong_target", "rejected", "unsigned", "bad_signature",
         "old_timestamp", "unbound")
MAX_UNKNOWN_IDS = 32        # distinct unknown message ids tallied; the rest go under "other"
MAX_PEERS = 16              # peers a link answers at once (more are not learnt; with signing on,
#                             only a sender of a validly signed frame is learnt)
RATE_WINDOW_S = 10.0        # drop_rate_comm is the drop rate over this recent window


@dataclass
class LinkCounters:
    """What a link received and dropped. Counts never wrap (Python ints) and every table is
    bounded: reasons are a fixed set of keys (``count`` maps anything else to "other"), unknown
    message ids a table of at most MAX_UNKNOWN_IDS. A dropped datagram counts once in
    ``dropped_datagrams`` and once per reason it was dropped for, however many frames it held.

    Kinds: bad_data (random bytes, bad CRC, unknown id, bad header), truncated, wrong_target
    (addressed to another system), rejected (decoded but refused: NaN, out of range, unknown
    parameter ...), unsigned, bad_signature and old_timestamp (signing on: a signed frame
    whose timestamp is not newer than its stream's last, also across a restart, or a new
    stream's more than a minute behind), unbound
    (actuator commands or frames on the offboard link from a sender that is not the bound
    companion)."""

    datagrams: int = 0
    messages: int = 0
    bad_data: int = 0
    truncated: int = 0
    wrong_target: int = 0
    rejected: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    old_timestamp: int = 0
    unbound: int = 0
    dropped_datagrams: int = 0
    v1_messages: int = 0          # decoded from MAVLink 1 frames (accepted, as PX4 does)
    sent: int = 0
    by_reason: dict = field(default_factory=dict)
    unknown_ids: dict = field(default_factory=dict)
    _window: list = field(default_factory=list)      # (time, datagrams, dropped) samples

    @property
    def signing_refused(self) -> int:
        """Frames refused by signing: unsigned, badly signed or with too old a timestamp."""
        return self.unsigned + self.bad_signature + self.old_timestamp

    @property
    def dropped(self) -> int:
        """Everything refused, datagram by datagram and message by message."""
        return sum(getattr(self, k) for k in KINDS)

    def count(self, kind: str, reason: str) -> None:
        if kind not in KINDS:
            raise ValueError(f"unknown counter kind {kind!r}")
        setattr(self, kind, getattr(self, kind) + 1)
        key = reason if reason in REASONS else "other"
        self.by_reason[key] = self.by_reason.get(key, 0) + 1

    def unknown_id(self, msgid: int) -> None:
        key = msgid if (msgid in self.unknown_ids or len(self.unknown_ids) < MAX_UNKNOWN_IDS) else "other"
        self.unknown_ids[key] = self.unknown_ids.get(key, 0) + 1

    def snapshot(self) -> dict:
        """The counters as plain JSON-able values (for the counters file)."""
        return {"datagrams": self.datagrams, "messages": self.messages, "sent": self.sent,
                "dropped_datagrams": self.dropped_datagrams, "v1_messages": self.v1_messages,
                **{k: getattr(self, k) for k in KINDS},
                "by_reason": dict(sorted(self.by_reason.items())),
                "unknown_ids": {str(k): v for k, v in self.unknown_ids.items()}}

    def drop_rate(self, now: float | None = None) -> float:
        """Dropped / received datagrams over the last RATE_WINDOW_S (0..1)."""
        now = time.monotonic() if now is None else now
        w = self._window
        w.append((now, self.datagrams, self.dropped_datagrams))
        while len(w) > 2 and now - w[1][0] >= RATE_WINDOW_S:
            w.pop(0)
        t0, d0, x0 = w[0]
        got = self.datagrams - d0
        return min(1.0, (self.dropped_datagrams - x0) / got) if got > 0 else 0.0


# the reasons a counter may be kept under (a closed set: a hostile sender cannot grow the table)
REASONS = frozenset({
    "bad CRC", "bad prefix", "unknown message id", "malformed", "truncated frame",
    "unsigned frame", "bad signature", "wrong target system", "not the bound companion",
    "handler error", "non-finite command parameter", "non-finite controls",
    "controls out of [0, 1] (clamped)", "param index out of range", "unknown parameter",
    "parameter out of range", "parameter not applicable", "parameter locked in flight",
    "mission item outside an upload", "set-point frame not LOCAL_NED", "set-point frame not global",
    "set-point without position or yaw", "set-point yaw not finite or beyond 2 pi",
    "set-point refused", "set-point outside the envelope", "state time jump", "non-finite state",
    "stale state", "SETUP_SIGNING refused", "oversized datagram", "not the bound vehicle",
    "state out of range", "non-finite predicted controls",
    "predicted controls out of [0, 1] (clamped)", "stale command",
    "command ahead of the vehicle", "timestamp too old", "vehicle state from another system",
    "not from the vehicle", "parameter type mismatch", "mission item refused", "other"})


def bad_data_reason(text: str, frame: bytes = b"") -> tuple[str, str]:
    """(kind, reason) of one of pymavlink's BAD_DATA reasons."""
    if "signature" in text:
        signed = len(frame) > 2 and frame[0] == 0xFD and frame[2] & 0x01
        return ("bad_signature", "bad signature") if signed else ("unsigned", "unsigned frame")
    if "CRC" in text:
        return "bad_data", "bad CRC"
    if "prefix" in text:
        return "bad_data", "bad prefix"
    if "unknown MAVLink message" in text:
        return "bad_data", "unknown message id"
    return "bad_data", "malformed"


class QuietLog:
    """Rate-limited warnings: a hostile sender must not be able to fill the disk with log lines.

    The first time a reason comes up its line is written at once (the reasons are a closed set,
    so that is bounded). After that at most one line per ``period_s`` is written for all
    reasons together; the lines held back are counted per reason and their counts are added to
    the next line written, or written by :meth:`flush` (called once a second by the owner)."""

    def __init__(self, logger, period_s: float = 1.0):
        self.log, self.period = logger, period_s
        self._seen: set[str] = set()
        self._last = -1e9
        self._held: dict[str, int] = {}

    def warning(self, reason: str, fmt: str, *args) -> None:
        key = reason if reason in REASONS else "other"
        now = time.monotonic()
        if key in self._seen and now - self._last < self.period:
            self._held[key] = self._held.get(key, 0) + 1
            return
        self._seen.add(key)
        self._last = now
        self.log.warning(fmt + self._held_text(), *args)

    def flush(self) -> None:
        """Write the counts held back, if any and if a line is due."""
        now = time.monotonic()
        if self._held and now - self._last >= self.period:
            self._last = now
            self.log.warning("%s", "held back" + self._held_text())

    def _held_text(self) -> str:
        if not self._held:
            return ""
        held, self._held = self._held, {}
        return " (held back since the last line: " + ", ".join(
            f"{n} {k}" for k, n in sorted(held.items())) + ")"


def write_counters(path, links, extra: dict | None = None) -> None:
    """Every link's counters as JSON, replaced atomically (``--counters FILE``)."""
    data = {"links": {ln.name: ln.counters.snapshot() for ln in links}, **(extra or {})}
    tmp = f"{path}.tmp"
    with open(tmp, "w") as fh:
        json.dump(data, fh, indent=1)
    os.replace(tmp, path)


class TlogWriter:
    """MAVProxy/pymavlink tlog: each frame preceded by a big-endian uint64 of microseconds."""

    def __init__(self, path):
        self.fh = open(path, "wb")

    def write(self, raw: bytes, t: float | None = None) -> None:
        self.fh.write(struct.pack(">Q", int((time.time() if t is None else t) * 1e6)) + raw)

    def close(self) -> None:
        self.fh.close()


class UdpLink:
    """One UDP MAVLink endpoint (bound socket, remote(s), own parser and sender)."""

    def __init__(self, name: str, bind: tuple[str, int], remote: tuple[str, int] | None,
                 src_system: int, src_component: int, learn_peers: bool = True):
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.remote = remote
        self.learn_peers = learn_peers
        self.peers: dict[tuple[str, int], float] = {}
        self.tx = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = True
        self.counters = LinkCounters()
        self.quiet = QuietLog(log)
        self.signing = None            # a signing.Signer when MAVLink 2 signing is on
        self._pending: list[bytes] = []
        self._pending_bytes = 0
        self._last_flush = 0.0

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def destinations(self):
        now = time.monotonic()
        dests = [] if self.remote is None else [self.remote]
        for peer, seen in list(self.peers.items()):
            if now - seen > PEER_TTL_S:
                del self.peers[peer]
            elif peer != self.remote:
                dests.append(peer)
        return dests

    def pack(self, msg) -> bytes:
        if self.signing is not None:
            self.signing.stamp(self)
        buf = msg.pack(self.tx)
        self.tx.seq = (self.tx.seq + 1) % 256
        return buf

    def send(self, msg) -> None:
        """Send now (after whatever is queued, so the order on the link is kept)."""
        self.send_raw(self.pack(msg))

    def queue(self, msg) -> None:
        """Queue a frame; queued frames leave together (one datagram) at :meth:`flush`, or when
        they fill a datagram."""
        self.queue_raw(self.pack(msg))

    def queue_raw(self, buf: bytes) -> None:
        self._pending.append(bytes(buf))
        self._pending_bytes += len(buf)
        if self._pending_bytes >= BATCH_BYTES:
            self.flush()

    def flush_if_due(self, interval_s: float) -> None:
        if self._pending and time.monotonic() - self._last_flush >= interval_s:
            self.flush()

    def flush(self) -> None:
        self._last_flush = time.monotonic()
        if not self._pending:
            return
        frames, self._pending, self._pending_bytes = self._pending, [], 0
        chunk = b""
        for f in frames:
            if chunk and len(chunk) + len(f) > BATCH_BYTES:
                self._sendto_all(chunk)
                chunk = b""
            chunk += f
        if chunk:
            self._sendto_all(chunk)

    def send_raw(self, buf: bytes) -> None:
        """Send now, behind whatever is queued (order on the link is kept)."""
        if self._pending:
            self._pending.append(bytes(buf))
            self.flush()
            return
        self._sendto_all(buf)

    def _sendto_all(self, buf: bytes) -> None:
        for dest in self.destinations():
            try:
                self.sock.sendto(buf, dest)
                self.counters.sent += 1
            except OSError as exc:   # e.g. ECONNREFUSED from a peer that went away
                log.debug("%s: send to %s failed: %s", self.name, dest, exc)

    def wait_readable(self, timeout: float, spin_s: float = 0.0) -> bool:
        """True when a datagram is waiting. Spins (non-blocking peeks) for up to ``spin_s``
        before blocking in select: in lockstep the answer usually comes within a fraction of a
        millisecond, and a vCPU that went idle pays a wake-up penalty on every step."""
        if spin_s > 0.0:
            end = time.perf_counter() + min(spin_s, timeout)
            peek = self.sock.recv
            while True:
                try:
                    peek(1, socket.MSG_PEEK)
                    return True
                except (BlockingIOError, InterruptedError):
                    pass
                except OSError:
                    return True          # an error is waiting: let receive() consume it
                if time.perf_counter() >= end:
                    break
                os.sched_yield()         # other runnable processes first (several instances)
            timeout = max(0.0, timeout - spin_s)
        r, _, _ = select.select([self.sock], [], [], timeout)
        return bool(r)

    def receive_raw(self) -> list:
        """The datagrams waiting on the socket, undecoded: list of (bytes, peer). At most
        MAX_READ_BATCH at a time: under a flood the caller's loop gets back to its clock (the
        rest stay queued in the kernel for the next call)."""
        out = []
        for _ in range(MAX_READ_BATCH):
            try:
                data, peer = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError as exc:
                log.debug("%s: recv error %s", self.name, exc)
                continue
            self.counters.datagrams += 1
            if len(data) > MAX_ACCEPT_DATAGRAM:
                self.counters.count("bad_data", "oversized datagram")
                self.counters.dropped_datagrams += 1
                self.quiet.warning("oversized datagram", "%s: dropped an oversized datagram "
                                   "(%d bytes > %d) from %s", self.name, len(data),
                                   MAX_ACCEPT_DATAGRAM, peer)
                continue
            out.append((data, peer))
        return out

    def decode(self, data: bytes, peer=None) -> list:
        """Decode one datagram robustly: its good messages; what is dropped is counted and
        logged (random bytes, bad CRC, unknown message ids, a truncated frame)."""
        reset_parser(self.rx)
        if self.signing is not None:
            self.signing.before_receive(self.rx)
        dropped: dict[str, tuple[str, str]] = {}      # reason -> (kind, detail), once per datagram
        if data[:1] not in MAGIC:
            # what pymavlink's robust parser would report too, without its byte-by-byte walk
            # (233 us for 1400 junk bytes): skip to the first frame start, if any
            starts = [i for i in (data.find(b"\xfd"), data.find(b"\xfe")) if i >= 0]
            dropped["bad prefix"] = ("bad_data", f"{len(data)} bytes without a frame start"
                                     if not starts else f"{min(starts)} bytes before a frame start")
            data = data[min(starts):] if starts else b""
        try:
            msgs = self.rx.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises on some malformed input even when robust
            msgs = []
            dropped["malformed"] = ("bad_data", f"{type(exc).__name__}: {exc}")
        if self.rx.buf_len() > 0:
            dropped["truncated frame"] = ("truncated", f"{self.rx.buf_len()} bytes")
        good = []
        for m in msgs:
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                text = str(getattr(m, "reason", "bad data"))
                frame = bytes(getattr(m, "data", b"") or b"")
                kind, reason = bad_data_reason(text, frame)
                if kind == "bad_signature" and self.signing is not None:
                    reason = self.signing.failure(frame)
                    kind = "old_timestamp" if reason == "timestamp too old" else kind
                dropped.setdefault(reason, (kind, text))
            elif mtype.startswith("UNKNOWN"):     # a valid frame, message id unknown
                dropped.setdefault("unknown message id", ("bad_data", mtype))
                try:
                    self.counters.unknown_id(int(mtype.split("_", 1)[1]))
                except ValueError:
                    self.counters.unknown_id(-1)
            else:
                if m.get_msgbuf()[:1] == b"\xfe":
                    self.counters.v1_messages += 1
                good.append(m)
        for reason, (kind, detail) in dropped.items():
            self.counters.count(kind, reason)
            self.quiet.warning(reason, "%s: dropped %s from %s: %s", self.name, reason, peer, detail)
        if dropped:
            self.counters.dropped_datagrams += 1
        self.counters.messages += len(good)
        return good

    def receive(self, passthrough: frozenset = frozenset()) -> list:
        """All messages waiting on the socket: list of (msg, raw_bytes, peer). Frames whose id is
        in ``passthrough`` are only CRC-checked, not decoded: they come back as (None, raw, peer)
        (a router forwards them without reading them)."""
        out = []
        for data, peer in self.receive_raw():
            heard = False
            if passthrough and self.signing is None:     # signed frames are all verified
                rest = []
                for f in split_frames(data):
                    if frame_msgid(f) in passthrough and frame_crc_ok(f):
                        self.counters.messages += 1
                        out.append((None, f, peer))
                        heard = True
                    else:
                        rest.append(f)
                data = b"".join(rest)
            if data:
                msgs = self.decode(data, peer)
                out += [(m, bytes(m.get_msgbuf()), peer) for m in msgs]
                # with signing on, only a validly signed frame makes its sender a peer (an
                # unsigned RADIO_STATUS passes, but earns no telemetry and takes no place)
                heard = heard or any(self.signing is None or m.get_signed() for m in msgs)
            if heard and self.learn_peers and (peer in self.peers or len(self.peers) < MAX_PEERS):
                self.peers[peer] = time.monotonic()
        if self.signing is not None:
            self.signing.after_receive()
        return out

    def close(self) -> None:
        self.sock.close()


def write_stats(path, series: dict) -> None:
    """Timing series (seconds) as JSON, for ``qafttc-mav bench``."""
    with open(path, "w") as fh:
        json.dump({k: [float(v) for v in vals] for k, vals in series.items()}, fh)
