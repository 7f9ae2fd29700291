"""MAVLink 2 message signing on our links, with pymavlink's own signing code.

One secret key (32 bytes) for the vehicle, its companion and the ground tools the user trusts:
``qafttc-mav keygen FILE`` writes one (hex, mode 0600); ``--signing-key FILE`` turns signing on
for ``sitl``, ``companion``, ``run`` (both processes and the driver) and ``inject``. A key file
that others can read is refused, as ssh does.

With signing on, a link signs every frame it sends (pymavlink ``MAVLink.signing``: link id,
48-bit timestamp in 10 us since 2015, SHA-256 signature) and accepts only frames signed with
the key; unsigned and badly signed frames are refused and counted (LinkCounters ``unsigned``,
``bad_signature``). RADIO_STATUS is the usual exception and passes unsigned, but it never makes
its sender a peer (link.py).

Timestamps (MAVLink 2's rule):

- **Sent**: each frame's timestamp is at least the wall clock's (10 us ticks since 2015) and at
  least the newest validly signed timestamp received, and it grows by one tick per frame, so it
  is monotonic per link and follows the clock however few frames a link sends. A process starts
  at max(wall clock, the last persisted timestamp + 1), so a clock stepped back cannot make a
  restarted process repeat its own timestamps.
- **Received**: a frame's timestamp must be newer than the last one of its (link id, system,
  component) stream, and a new stream's no more than a minute behind ours (pymavlink's check).
  The last timestamp of every stream is persisted too, and loaded at start: a frame captured
  before a restart is refused after it. (Persisted within PERSIST_STREAMS_S of a change and at
  exit: after a kill -9, frames of the last 0.2 s before it, or of a stream not heard before,
  are refused only by the one-minute window.)
- A frame refused for its timestamp is counted as ``old_timestamp`` ("timestamp too old"),
  one whose signature does not verify as ``bad_signature``.

Both live next to the key, ``FILE.<role>.timestamp`` (JSON: the send timestamp and each link's
streams, at most MAX_STREAMS per link).

pymavlink records a stream's timestamp *before* it compares the signature, so a forged frame
could move a stream's timestamp ahead and lock its real sender out; :class:`Signer` puts the
record back when the check fails (the table only grows with validly signed streams).

SETUP_SIGNING (router.py): accepted only on the GCS link and only when the frame itself was
signed with the current key (a trusted link); never forwarded. The new key is written to the key
file (0600) and used at once on both links; the companion follows the file (it reloads the key
when the file changes, checked every second).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import secrets
import stat
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as M

from ..errors import ConfigError

log = logging.getLogger(__name__)
EPOCH_2015 = 1420070400
PERSIST_S = 1.0           # the send timestamp is persisted this often (and at exit)
PERSIST_STREAMS_S = 0.2   # the received streams' timestamps: this long after they changed
MAX_STREAMS = 256         # streams persisted per link (the newest)
NEW_STREAM_TICKS = 6_000_000   # pymavlink: a new stream may be at most a minute behind ours
UNSIGNED_OK = frozenset({M.MAVLINK_MSG_ID_RADIO_STATUS})


def now_ts() -> int:
    """MAVLink signing time: 10 us units since 2015-01-01 UTC."""
    return int((max(time.time(), EPOCH_2015) - EPOCH_2015) * 100_000)


def keygen(path: str | Path, passphrase: str | None = None) -> Path:
    """Write a new key to ``path`` (hex, mode 0600): 32 random bytes, or SHA-256 of a
    passphrase (MAVProxy's ``signing setup/key PASSPHRASE`` derive the key so); refuses to
    overwrite."""
    path = Path(path)
    if path.exists():
        raise ConfigError(path, "<file>", "exists already: keygen does not overwrite a key")
    key = hashlib.sha256(passphrase.encode()).digest() if passphrase else secrets.token_bytes(32)
    write_key(path, key)
    return path


def write_key(path: Path, key: bytes) -> None:
    """Atomically (re)write the key file with mode 0600."""
    if len(key) != 32:
        raise ValueError("a MAVLink signing key is 32 bytes")
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, (key.hex() + "\n").encode())
    finally:
        os.close(fd)
    os.chmod(tmp, 0o600)
    os.replace(tmp, path)


def load_key(path: str | Path) -> bytes:
    """The 32-byte key of ``path`` (64 hex digits); ConfigError naming the problem otherwise."""
    path = Path(path)
    try:
        st = path.stat()
        text = path.read_text().strip()
    except OSError as exc:
        raise ConfigError(path, "<file>", f"cannot read the signing key: {exc.strerror}") from exc
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(path, "<file>", f"signing key is accessible by others (mode "
                          f"{stat.S_IMODE(st.st_mode):04o}); chmod 600 it")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ConfigError(path, "<file>", "not a signing key (64 hex digits expected; "
                          "make one with qafttc-mav keygen)")
    return key


class Signer:
    """Signing state of one process: the key, its file, the persisted send timestamp; attaches
    to any number of UdpLinks (each with its own link id)."""

    def __init__(self, key_path: str | Path, role: str):
        self.path = Path(key_path)
        self.key = load_key(self.path)
        self.ts_path = self.path.with_name(f"{self.path.name}.{role}.timestamp")
        self.links = []
        self._mtime = self._key_mtime()
        self._persisted_at = 0.0
        self._heard = 0                          # good signatures when last persisted
        send, self._streams = self._persisted()
        self._start_ts = max(now_ts(), send + 1)
        self._failures: dict[bytes, str] = {}   # frame -> why its check failed (one datagram)

    def _key_mtime(self) -> float:
        try:
            return self.path.stat().st_mtime
        except OSError:
            return 0.0

    def _persisted(self) -> tuple[int, dict]:
        """(send timestamp, {link name: {stream: timestamp}}) as persisted; (0, {}) if none."""
        try:
            data = json.loads(self.ts_path.read_text())
        except (OSError, ValueError):
            return 0, {}
        if isinstance(data, int):                 # the form of earlier versions
            return data, {}
        try:
            links = {str(name): {(int(a), int(b), int(c)): int(t) for a, b, c, t in rows}
                     for name, rows in data.get("streams", {}).items()}
            return int(data["send"]), links
        except (AttributeError, KeyError, TypeError, ValueError):
            log.warning("ignoring a malformed signing state in %s", self.ts_path)
            return 0, {}

    def attach(self, link, link_id: int) -> None:
        tx, rx = link.tx.signing, link.rx.signing
        tx.secret_key, tx.sign_outgoing, tx.link_id = self.key, True, link_id
        tx.timestamp = self._start_ts
        rx.secret_key = self.key
        rx.allow_unsigned_callback = lambda _mav, msgid: msgid in UNSIGNED_OK
        rx.timestamp = self._start_ts
        rx.stream_timestamps.update(self._streams.get(link.name, {}))
        self._guard(link.rx)
        link.signing = self
        self.links.append(link)

    def stamp(self, link) -> None:
        """Before a frame of ``link`` is signed: its timestamp follows the wall clock and the
        newest timestamp received (pymavlink adds one per frame after signing)."""
        tx = link.tx.signing
        tx.timestamp = max(tx.timestamp, now_ts(), link.rx.signing.timestamp)

    def _guard(self, mav) -> None:
        """pymavlink's check, with the stream's record put back when the check fails (see
        module doc) and the reason of a failure kept for the counters (:meth:`failure`)."""
        check = mav.check_signature
        missing = object()
        failures = self._failures

        def checked(msgbuf, src_system, src_component):
            streams = mav.signing.stream_timestamps
            key = (msgbuf[-13], src_system, src_component)
            ts = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
            before, before_ts = streams.get(key, missing), mav.signing.timestamp
            ok = check(msgbuf, src_system, src_component)
            if not ok:
                if before is missing:
                    streams.pop(key, None)
                else:
                    streams[key] = before
                mav.signing.timestamp = before_ts
                old = (ts <= before if before is not missing
                       else ts + NEW_STREAM_TICKS < before_ts)
                good_sig = hashlib.sha256(self.key + bytes(msgbuf[:-6])).digest()[:6] == \
                    bytes(msgbuf[-6:])
                if len(failures) < 1024:
                    failures[bytes(msgbuf)] = ("timestamp too old" if old and good_sig
                                               else "bad signature")
            return ok

        mav.check_signature = checked

    def failure(self, frame: bytes) -> str:
        """Why the signature check of ``frame`` failed: "timestamp too old" (a replay, or a
        sender whose clock lags) or "bad signature"."""
        return self._failures.pop(bytes(frame), "bad signature")

    def before_receive(self, rx) -> None:
        """Our notion of 'now' for a new stream's one-minute window; a new datagram."""
        rx.signing.timestamp = max(rx.signing.timestamp, now_ts())
        self._failures.clear()

    def after_receive(self) -> None:
        """After a link's batch of datagrams: persist the streams' timestamps if they moved
        and the last write is PERSIST_STREAMS_S old."""
        heard = sum(link.rx.signing.goodsig_count for link in self.links)
        if heard != self._heard and time.monotonic() - self._persisted_at >= PERSIST_STREAMS_S:
            self.persist()

    def set_key(self, key: bytes, store: bool = True) -> None:
        """A new key for every attached link (SETUP_SIGNING, or the file changed)."""
        if store:
            write_key(self.path, key)
            self._mtime = self._key_mtime()
        self.key = key
        for link in self.links:
            link.tx.signing.secret_key = key
            link.rx.signing.secret_key = key
            link.rx.signing.stream_timestamps.clear()
        log.warning("signing key changed%s", f" (stored in {self.path})" if store else "")

    def tick(self) -> None:
        """Once a second or so: follow a changed key file; persist the send timestamp."""
        mtime = self._key_mtime()
        if mtime and mtime != self._mtime:
            self._mtime = mtime
            try:
                key = load_key(self.path)
            except ConfigError as exc:
                log.warning("signing key file changed but cannot be used: %s", exc)
            else:
                if key != self.key:
                    self.set_key(key, store=False)
        if time.monotonic() - self._persisted_at >= PERSIST_S:
            self.persist()

    def persist(self) -> None:
        """Write the send timestamp and every link's streams (atomically)."""
        self._persisted_at = time.monotonic()
        self._heard = sum(link.rx.signing.goodsig_count for link in self.links)
        ts = max([link.tx.signing.timestamp for link in self.links] + [now_ts()])
        streams = {}
        for link in self.links:
            table = link.rx.signing.stream_timestamps
            newest = sorted(table.items(), key=lambda kv: kv[1])[-MAX_STREAMS:]
            streams[link.name] = [[*k, t] for k, t in newest]
        try:
            tmp = self.ts_path.with_name(self.ts_path.name + ".tmp")
            tmp.write_text(json.dumps({"send": ts, "streams": streams}) + "\n")
            os.replace(tmp, self.ts_path)
        except OSError as exc:
            log.warning("cannot persist the signing timestamps in %s: %s", self.ts_path, exc)
