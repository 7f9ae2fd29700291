"""MAVLink 2 signing timestamps (signing.py), between two real UdpLinks on loopback.

- Sent timestamps follow the wall clock however few frames a link sends (they used to advance
  one 10 us tick per frame, so a stream lagged the clock by its uptime and a receiver that
  started a minute later refused it).
- A receiver persists its streams' timestamps and refuses, after a restart, a frame captured
  before it (a replay), counted as "timestamp too old"; a frame whose signature does not
  verify stays "bad signature"; a new stream more than a minute behind is too old.
- A restarted process starts after its persisted timestamp (a clock stepped back).
"""

from __future__ import annotations

import hashlib
import json
import time

from pymavlink.dialects.v20 import common as M

from qafttc_mav.orchestration.supervision import free_udp_port
from qafttc_mav.mavlink.link import UdpLink
from qafttc_mav.mavlink.signing import Signer, keygen, now_ts

TEXT = "signing-unit"


def link(name: str, port: int, remote: int, sysid: int, key, role: str) -> UdpLink:
    ln = UdpLink(name, ("127.0.0.1", port), ("127.0.0.1", remote), sysid, 1)
    Signer(key, role).attach(ln, sysid)
    return ln


def ts_of(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


def deliver(a: UdpLink, b: UdpLink, msg) -> list:
    a.send(msg)
    assert b.wait_readable(1.0)
    return b.receive()


def test_sent_timestamps_follow_the_clock(tmp_path):
    key = keygen(tmp_path / "key", TEXT)
    pa, pb = free_udp_port(), free_udp_port()
    a, b = link("a", pa, pb, 1, key, "a"), link("b", pb, pa, 2, key, "b")
    try:
        frames = []
        for _ in range(3):
            frames.append(a.pack(a.tx.heartbeat_encode(2, 0, 0, 0, 4)))
            time.sleep(0.2)
        steps = [ts_of(y) - ts_of(x) for x, y in zip(frames, frames[1:])]
        print(f"SIGNING three frames 0.2 s apart: timestamps {steps} ticks apart "
              f"(one frame a tick would be 1)")
        assert all(19_000 <= s <= 40_000 for s in steps), steps
        assert abs(ts_of(frames[-1]) - now_ts()) < 50_000         # within 0.5 s of the clock
    finally:
        a.close()
        b.close()


def test_a_frame_signed_before_a_restart_is_refused_as_too_old(tmp_path):
    key = keygen(tmp_path / "key", TEXT)
    pa, pb = free_udp_port(), free_udp_port()
    a = link("a", pa, pb, 1, key, "a")
    b = link("b", pb, pa, 2, key, "b")
    try:
        deliver(a, b, a.tx.param_request_list_encode(2, 1))
        captured = a.pack(a.tx.param_request_list_encode(2, 1))      # not sent: captured
        time.sleep(0.25)
        deliver(a, b, a.tx.param_request_list_encode(2, 1))   # b persists its streams (0.2 s)
        b.close()                                       # killed: no persist at exit
        b = link("b", pb, pa, 2, key, "b")              # restarted
        a.send_raw(captured)                            # the replay
        assert b.wait_readable(1.0) and b.receive() == []
        assert b.counters.old_timestamp == 1
        assert b.counters.by_reason == {"timestamp too old": 1}
        got = deliver(a, b, a.tx.param_request_list_encode(2, 1))        # a fresh frame
        assert [m.get_type() for m, _, _ in got] == ["PARAM_REQUEST_LIST"]
        # a forged frame (another key) with an old timestamp is a bad signature, not old
        forger = M.MAVLink(None, srcSystem=1, srcComponent=1)
        forger.signing.secret_key = hashlib.sha256(b"other").digest()
        forger.signing.sign_outgoing, forger.signing.link_id = True, 1
        forger.signing.timestamp = ts_of(captured)
        a.send_raw(forger.param_request_list_encode(2, 1).pack(forger))
        assert b.wait_readable(1.0) and b.receive() == []
        assert b.counters.by_reason == {"timestamp too old": 1, "bad signature": 1}
    finally:
        a.close()
        b.close()


def test_a_new_stream_a_minute_behind_is_too_old_and_a_late_one_is_taken(tmp_path):
    """A sender heard for the first time may be at most a minute behind (pymavlink's rule): a
    GCS whose timestamps lag gets in as long as it is within it."""
    key = keygen(tmp_path / "key", TEXT)
    pa, pb = free_udp_port(), free_udp_port()
    a, b = link("a", pa, pb, 1, key, "a"), link("b", pb, pa, 2, key, "b")
    try:
        a.tx.signing.timestamp = now_ts() - 30 * 100_000          # 30 s behind: accepted
        frame = a.tx.param_request_list_encode(2, 1).pack(a.tx)
        a.send_raw(frame)
        assert b.wait_readable(1.0) and len(b.receive()) == 1
        c = M.MAVLink(None, srcSystem=3, srcComponent=1)           # a new stream 90 s behind
        c.signing.secret_key, c.signing.sign_outgoing = hashlib.sha256(TEXT.encode()).digest(), True
        c.signing.timestamp = now_ts() - 90 * 100_000
        a.send_raw(c.param_request_list_encode(2, 1).pack(c))
        assert b.wait_readable(1.0) and b.receive() == []
        assert b.counters.by_reason == {"timestamp too old": 1}
    finally:
        a.close()
        b.close()


def test_a_restart_starts_after_the_persisted_timestamp(tmp_path):
    key = keygen(tmp_path / "key", TEXT)
    ahead = now_ts() + 3600 * 100_000                 # as if the clock had stepped back 1 h
    (tmp_path / "key.a.timestamp").write_text(f"{ahead}\n")
    pa, pb = free_udp_port(), free_udp_port()
    a, b = link("a", pa, pb, 1, key, "a"), link("b", pb, pa, 2, key, "b")
    try:
        frame = a.pack(a.tx.heartbeat_encode(2, 0, 0, 0, 4))
        assert ts_of(frame) > ahead
        a.signing.persist()
        assert json.loads((tmp_path / "key.a.timestamp").read_text())["send"] > ahead
    finally:
        a.close()
        b.close()
