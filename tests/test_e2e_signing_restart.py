"""End to end: MAVLink 2 signing over uptime and restarts (issue "Trust, round two"), with real
processes in real time, signed with one key.

- After 75 s of uptime a GCS that joins, a companion restarted with kill -9 and a SITL restarted
  with kill -9 are all accepted at once: no frame of theirs is refused, and they receive frames
  they can verify. (With timestamps that advanced one tick per frame, every one of them was
  refused: a stream lagged the clock by its uptime, a new receiver allows one minute.)
- A signed frame captured before the SITL's restart is refused after it, as "timestamp too old".
- With signing on, 16 strangers sending unsigned RADIO_STATUS (which signing lets through) take
  no place in the peer table and get no telemetry; a signed GCS is answered.

Two vehicle + companion pairs fly at once (P and Q), so that each restart happens while the
other side has the full uptime.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import time

import pytest

from e2e_helpers import (LOCAL, PY, M, MavClient, ProcessGroup, free_udp_port, pid_str,
                         wait_sitl_heartbeat)
from qafttc_mav.mavlink.signing import now_ts

# run after the parallel part of the suite, alone (a restarted process accepted within a bound of seconds): README, "Quick start"
pytestmark = pytest.mark.alone

TEXT = "uptime-test"
UPTIME_S = float(os.environ.get("QAFTTC_TEST_UPTIME_S", "75"))  # (shorter: debugging)


class SignedClient(MavClient):
    """A GCS that signs with the key (timestamps on the wall clock, as MAVProxy's follow ours)
    and verifies what it receives (``good``, ``bad``: pymavlink's signature counts)."""

    LINK_ID = 9

    def __init__(self, key: bytes, **kw):
        super().__init__(**kw)
        s = self.tx.signing
        s.secret_key, s.sign_outgoing, s.link_id = key, True, self.LINK_ID
        self.rx.signing.secret_key = key
        self.rx.signing.allow_unsigned_callback = lambda _m, msgid: False

    def pack(self, msg) -> bytes:
        self.tx.signing.timestamp = max(self.tx.signing.timestamp, now_ts())
        return super().pack(msg)

    @property
    def good(self) -> int:
        return self.rx.signing.goodsig_count

    @property
    def bad(self) -> int:
        return self.rx.signing.badsig_count


def counters(path) -> dict:
    try:
        return json.loads(path.read_text())["links"]
    except (OSError, ValueError, KeyError):
        return {}


def refused(path) -> dict:
    """Signing refusals summed over a --counters file's links."""
    out = {"unsigned": 0, "bad_signature": 0, "old_timestamp": 0}
    for c in counters(path).values():
        for k in out:
            out[k] += c.get(k, 0)
    return out


class SignedPair:
    """SITL (``--scenario hover``, real time) + companion on fixed ports, signed; each can be
    killed and started again on the same ports."""

    def __init__(self, name, tmp, procs: ProcessGroup, key_path, gcs_port: int):
        self.name, self.tmp, self.procs, self.key = name, tmp, procs, key_path
        self.g, self.o, self.c = free_udp_port(), free_udp_port(), free_udp_port()
        self.gcs_port = gcs_port
        self.sitl_counters = tmp / f"{name}-sitl-counters.json"
        self.comp_counters = tmp / f"{name}-comp-counters.json"
        self.sitl = self.start_sitl()
        self.comp = self.start_companion()

    def start_sitl(self, n: int = 0):
        return self.procs.start(f"{self.name}-sitl{n}", PY + [
            "sitl", "--speed", "1", "--scenario", "hover", "--gcs-bind", f"{LOCAL}:{self.g}",
            "--gcs-remote", f"{LOCAL}:{self.gcs_port}", "--offboard-bind", f"{LOCAL}:{self.o}",
            "--offboard-remote", f"{LOCAL}:{self.c}", "--signing-key", str(self.key),
            "--counters", str(self.sitl_counters)], self.tmp / f"{self.name}-sitl{n}.log")

    def start_companion(self, n: int = 0):
        return self.procs.start(f"{self.name}-comp{n}", PY + [
            "companion", "--bind", f"{LOCAL}:{self.c}", "--remote", f"{LOCAL}:{self.o}",
            "--signing-key", str(self.key), "--counters", str(self.comp_counters),
            "--max-idle", "120"], self.tmp / f"{self.name}-comp{n}.log")


def _commands_after(client: MavClient, t0: float, timeout: float):
    """The first HIL_ACTUATOR_CONTROLS routed to the GCS after ``t0`` (the vehicle accepted the
    companion's signed command)."""
    return client.wait(lambda m: m.get_type() == "HIL_ACTUATOR_CONTROLS" and m._rx_time >= t0,
                       timeout, "a companion command routed by the vehicle")


def test_after_75_s_a_new_gcs_a_restarted_companion_and_a_restarted_sitl_are_accepted(tmp_path):
    key_p, key_q = tmp_path / "key-p", tmp_path / "key-q"
    subprocess.run(PY + ["keygen", str(key_p), "--passphrase", TEXT], check=True,
                   capture_output=True)
    shutil.copy(key_p, key_q)
    key_q.chmod(0o600)
    key = bytes.fromhex(key_p.read_text().strip())
    procs = ProcessGroup()
    gp, gq = SignedClient(key), SignedClient(key)
    try:
        p = SignedPair("p", tmp_path, procs, key_p, gp.port)
        q = SignedPair("q", tmp_path, procs, key_q, gq.port)
        gp.remote, gq.remote = (LOCAL, p.g), (LOCAL, q.g)
        t_start = time.monotonic()
        wait_sitl_heartbeat(gp, p.sitl)
        wait_sitl_heartbeat(gq, q.sitl)
        _commands_after(gp, 0.0, 20.0)
        _commands_after(gq, 0.0, 20.0)
        # a signed frame of Q's GCS, obeyed now, captured for a replay after Q's restart
        captured = gq.pack(gq.tx.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 1.3,
                                                  M.MAV_PARAM_TYPE_REAL32))
        gq.send_raw(captured)
        assert gq.wait_type("PARAM_VALUE", 3.0,
                            lambda m: pid_str(m.param_id) == "MIS_TAKEOFF_ALT").param_value == \
            pytest.approx(1.3)
        while time.monotonic() - t_start < UPTIME_S:        # the uptime, heartbeats going on
            for g in (gp, gq):
                g.send(g.tx.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4))
                g.drain(0.5)
        up = time.monotonic() - t_start
        base_p, base_q = refused(p.sitl_counters), refused(q.comp_counters)

        # (1) a GCS joins P after 75 s: answered at once, and it verifies the vehicle's frames
        late = SignedClient(key, remote=(LOCAL, p.g))
        t0 = time.monotonic()
        late.send(late.tx.param_request_read_encode(1, 1, b"SIM_MOT1_LOE", -1))
        # refused, it is never answered (the failure this guards against); the bound leaves a
        # loaded 2-core machine its margin (one of 696 tests in CI took more than 1 s)
        late.wait_type("PARAM_VALUE", 3.0)
        join_s = time.monotonic() - t0
        late.collect(1.0)
        print(f"UPTIME {up:.0f} s: a new GCS answered in {join_s * 1000:.0f} ms; it verified "
              f"{late.good} frames, {late.bad} bad")
        assert late.good > 5 and late.bad == 0
        late.close()

        # (2) P's companion killed (-9) and started again
        p.comp.kill()
        p.comp.wait()
        t_kill = time.monotonic()
        gp.drain(0.3)                       # what the vehicle routed before the kill
        p.start_companion(1)
        _commands_after(gp, t_kill, 10.0)
        back_s = time.monotonic() - t_kill
        comp_refused = refused(p.comp_counters)
        print(f"UPTIME: companion restarted (kill -9), its commands flown again after "
              f"{back_s:.2f} s (start-up included); SITL refused {refused(p.sitl_counters)} "
              f"(before {base_p}), the new companion refused {comp_refused}")
        assert refused(p.sitl_counters) == base_p
        assert sum(comp_refused.values()) == 0

        # (3) Q's SITL killed (-9) and started again on the same ports
        q.sitl.kill()
        q.sitl.wait()
        gq.drain(0.3)                       # the old SITL's last frames
        q.sitl = q.start_sitl(1)
        wait_sitl_heartbeat(gq, q.sitl)
        t_hb = time.monotonic()
        try:
            _commands_after(gq, t_hb, 1.0)
        except AssertionError:
            time.sleep(1.5)
            raise AssertionError(f"no command within 1 s of the restarted SITL's heartbeat; "
                                 f"companion {counters(q.comp_counters)}, SITL "
                                 f"{counters(q.sitl_counters)}") from None
        accept_s = time.monotonic() - t_hb
        gq.send_raw(captured)                                # the replay
        gq.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)  # (signed now)
        time.sleep(1.5)                                      # counters are written at 1 Hz
        after_q = refused(q.sitl_counters)
        alt = gq.param_read("MIS_TAKEOFF_ALT").param_value
        print(f"UPTIME: SITL restarted (kill -9): companion commands {accept_s * 1000:.0f} ms "
              f"after its first heartbeat; the companion refused {refused(q.comp_counters)} "
              f"(before {base_q}); the replayed PARAM_SET: MIS_TAKEOFF_ALT {alt}, SITL refused "
              f"{after_q}")
        assert accept_s < 1.0
        assert refused(q.comp_counters) == base_q
        assert after_q == {"unsigned": 0, "bad_signature": 0, "old_timestamp": 1}
        assert alt == pytest.approx(1.0)                     # the default: the replay refused
    finally:
        procs.stop()
        gp.close()
        gq.close()


def test_unsigned_strangers_take_no_place_and_get_no_telemetry(tmp_path):
    key_path = tmp_path / "key"
    subprocess.run(PY + ["keygen", str(key_path), "--passphrase", TEXT], check=True,
                   capture_output=True)
    key = bytes.fromhex(key_path.read_text().strip())
    procs = ProcessGroup()
    configured = SignedClient(key)
    strangers = []
    try:
        pair = SignedPair("s", tmp_path, procs, key_path, configured.port)
        configured.remote = (LOCAL, pair.g)
        wait_sitl_heartbeat(configured, pair.sitl)
        strangers = [MavClient(remote=(LOCAL, pair.g), sysid=100 + i) for i in range(16)]
        for _ in range(5):                                  # refreshed every second
            for s in strangers:
                s.send(s.tx.radio_status_encode(200, 200, 100, 0, 0, 0, 0))
            time.sleep(1.0)
        gcs = SignedClient(key, remote=(LOCAL, pair.g))    # a second, signed GCS
        t0 = time.monotonic()
        gcs.send(gcs.tx.param_request_read_encode(1, 1, b"SIM_MOT1_LOE", -1))
        gcs.wait_type("PARAM_VALUE", 2.0)
        answer_ms = (time.monotonic() - t0) * 1000
        gcs.send(gcs.tx.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4))
        gcs.collect(1.0)
        got = sum(len(s.recv(0.0)) + len(s.log) for s in strangers)
        hil = [m for _, m in configured.collect(1.0) if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
        print(f"STRANGERS 16 with unsigned RADIO_STATUS: they received {got} frames; a signed "
              f"GCS answered in {answer_ms:.0f} ms and streamed {len(gcs.log)} frames; the "
              f"configured GCS {len(hil)} commands in 1 s")
        assert got == 0
        assert len(gcs.log) > 10 and len(hil) > 30
        assert not math.isnan(answer_ms)
    finally:
        procs.stop()
        configured.close()
        for s in strangers:
            s.close()
