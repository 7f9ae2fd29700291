"""End to end: 10^5 hostile datagrams at every port of a hovering real-time pair (issue 9).

A real SITL and companion hover in real time (signing off). From a stranger's socket the test
sends 100,000 datagrams, interleaved, to the SITL's GCS port, the SITL's offboard port and the
companion's port, six classes each:

- random bytes (no frame start in them);
- truncated frames (a valid frame cut short);
- valid frames with a bad CRC;
- MAVLink 1 frames (valid: the GCS port accepts MAVLink 1 as PX4 does, so there they carry
  non-finite parameters; on the other two ports they come from a stranger);
- oversized datagrams (2049..4096 bytes);
- valid MAVLink 2 frames with NaN, inf or 1e38 fields (PARAM_SET, SET_MESSAGE_INTERVAL and
  set-points at the GCS port; HIL_ACTUATOR_CONTROLS at the offboard port; ODOMETRY at the companion).

It paces itself on the receivers' kernel queues (/proc/net/udp), so that the kernel drops
nothing and every datagram sent reaches a counter; the kernel's own drop counts are checked.
Must show: no crash, no stall, hover within 0.1 m, RSS growth <= 5 MB, each class's counter
equal to what was sent, at most 200 log lines.

Run alone:  .venv/bin/python -m pytest tests/test_e2e_flood.py -s
"""

from __future__ import annotations

import gc
import json
import math
import random
import socket
import time

import pytest
from pymavlink.dialects.v10 import common as M1

from e2e_helpers import (M, MavClient, ProcessGroup, corrupt_crc, free_udp_port, read_log,
                         rss_kb, start_companion, start_sitl, udp_sockets, wait_sitl_heartbeat)

# run after the parallel part of the suite, alone (the vehicle keeps its 50 Hz while this process floods it): README, "Quick start"
pytestmark = pytest.mark.alone

TOTAL = 100_000
# per port: datagrams of each class (the GCS port gets the odd 1,000 more)
PLAN = {
    "gcs": {"random": 8000, "truncated": 8000, "bad_crc": 8000, "mavlink1": 3000,
            "oversized": 1000, "nonfinite": 6000},
    "offboard": {"random": 8000, "truncated": 8000, "bad_crc": 8000, "mavlink1": 3000,
                 "oversized": 1000, "nonfinite": 5000},
    "companion": {"random": 8000, "truncated": 8000, "bad_crc": 8000, "mavlink1": 3000,
                  "oversized": 1000, "nonfinite": 5000},
}
BAD_VALUES = (math.nan, math.inf, -math.inf, 1e38)
QUEUE_LIMIT = 256 * 1024          # bytes waiting at a receiver before the sender waits
RATE = 4000.0                     # datagrams per second, all ports together (at most)


def _clean(b: bytes) -> bytes:
    return bytes(0 if x in (0xFD, 0xFE) else x for x in b)


def build(rng: random.Random) -> list:
    """[(port name, class, datagram)] in a seeded random order."""
    tx = M.MAVLink(None, srcSystem=77, srcComponent=190)         # a stranger
    tx1 = M1.MAVLink(None, srcSystem=77, srcComponent=190)

    def pk(msg, t=tx):
        return msg.pack(t)

    def bad(i):
        return BAD_VALUES[i % len(BAD_VALUES)]

    pos_mask = 0b0000111111111000 | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | \
        M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    valid = {   # well-formed frames of each port, for truncation and bad CRCs
        "gcs": lambda i: pk(M.MAVLink_param_request_read_message(1, 1, b"SIM_MASS_KG", -1)),
        "offboard": lambda i: pk(M.MAVLink_hil_actuator_controls_message(
            i, [0.5] * 16, M.MAV_MODE_FLAG_SAFETY_ARMED, 0)),
        "companion": lambda i: pk(M.MAVLink_odometry_message(
            i, 1, 12, 0, 0, -1, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [math.nan] * 21,
            [math.nan] * 21, 0, 0, 0)),
    }
    nonfinite = {
        "gcs": lambda i: [
            pk(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", bad(i), M.MAV_PARAM_TYPE_REAL32)),
            pk(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33,
                                              bad(i) if i % 4 < 3 else math.nan, 0, 0, 0, 0, 0)),
            pk(M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, pos_mask, bad(i), 0, -1, 0, 0, 0, 0, 0, 0, 0, 0)),
        ][i % 3],
        "offboard": lambda i: pk(M.MAVLink_hil_actuator_controls_message(
            i, [bad(i)] * 4 + [0.0] * 12, M.MAV_MODE_FLAG_SAFETY_ARMED, 0)),
        "companion": lambda i: pk(M.MAVLink_odometry_message(
            i, 1, 12, bad(i), 0, -1, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [math.nan] * 21,
            [math.nan] * 21, 0, 0, 0)),
    }
    v1 = {
        "gcs": lambda i: pk(M1.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                            math.nan, 0, 0, 0, 0, 0, 0), tx1),
        "offboard": lambda i: pk(M1.MAVLink_hil_actuator_controls_message(
            i, [0.0] * 16, M.MAV_MODE_FLAG_SAFETY_ARMED, 0), tx1),
        "companion": lambda i: pk(M1.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_GENERIC, 0, 0, M.MAV_STATE_ACTIVE, 3), tx1),
    }
    out = []
    for port, plan in PLAN.items():
        for i in range(plan["random"]):
            out.append((port, "random", _clean(rng.randbytes(rng.randint(1, 1400)))))
        for i in range(plan["truncated"]):
            f = valid[port](i)
            out.append((port, "truncated", f[:rng.randint(1, len(f) - 1)]))
        for i in range(plan["bad_crc"]):
            out.append((port, "bad_crc", corrupt_crc(valid[port](i))))
        for i in range(plan["mavlink1"]):
            out.append((port, "mavlink1", v1[port](i)))
        for i in range(plan["oversized"]):
            out.append((port, "oversized", rng.randbytes(rng.randint(2049, 4096))))
        for i in range(plan["nonfinite"]):
            out.append((port, "nonfinite", nonfinite[port](i)))
    rng.shuffle(out)
    return out


def expected(port: str) -> dict:
    """The counter deltas each class must produce on the link of ``port``."""
    p = PLAN[port]
    exp = {"by_reason": {"bad prefix": p["random"], "truncated frame": p["truncated"],
                         "bad CRC": p["bad_crc"], "oversized datagram": p["oversized"]},
           "bad_data": p["random"] + p["bad_crc"] + p["oversized"],
           "truncated": p["truncated"],
           "dropped_datagrams": p["random"] + p["truncated"] + p["bad_crc"] + p["oversized"]}
    if port == "gcs":
        n = p["nonfinite"]
        exp["by_reason"].update({
            "parameter out of range": len(range(0, n, 3)),
            "non-finite command parameter": len(range(1, n, 3)) + p["mavlink1"],
            "set-point refused": len(range(2, n, 3))})
        exp["rejected"] = n + p["mavlink1"]
        exp["v1_messages"] = p["mavlink1"]
    else:
        key = "not the bound companion" if port == "offboard" else "not the bound vehicle"
        exp["by_reason"][key] = p["mavlink1"] + p["nonfinite"]
        exp["unbound"] = p["mavlink1"] + p["nonfinite"]
        exp["v1_messages"] = p["mavlink1"]
    return exp


def delta(after: dict, before: dict, exp: dict) -> dict:
    got = {k: after[k] - before[k] for k in exp if k != "by_reason"}
    got["by_reason"] = {r: after["by_reason"].get(r, 0) - before["by_reason"].get(r, 0)
                        for r in exp["by_reason"]}
    return got


def read_counters(path) -> dict:
    return json.loads(path.read_text())["links"]


@pytest.fixture
def pair(tmp_path):
    procs = ProcessGroup()
    gcs = MavClient()
    comp_port = free_udp_port()
    try:
        s = start_sitl(procs, gcs.port, offboard_remote_port=comp_port,
                       args=("--counters", tmp_path / "sitl-counters.json"),
                       log_path=tmp_path / "sitl.log")
        gcs.remote = s.gcs
        c = start_companion(procs, s.offboard[1], bind_port=comp_port,
                            args=("--counters", tmp_path / "companion-counters.json"),
                            log_path=tmp_path / "companion.log")
        wait_sitl_heartbeat(gcs, s.proc)
        yield s, c, gcs, tmp_path
    finally:
        procs.stop()
        gcs.close()


def _positions(gcs: MavClient, seconds: float) -> list:
    return [(t, (m.x, m.y, m.z)) for t, m in
            gcs.collect(seconds, lambda m: m.get_type() == "LOCAL_POSITION_NED")]


def test_1e5_hostile_datagrams_at_every_port_of_a_hovering_pair(pair):
    s, c, gcs, tmp_path = pair
    rng = random.Random(9)
    flood = build(rng)
    assert len(flood) == TOTAL
    ports = {"gcs": s.gcs, "offboard": s.offboard, "companion": c.bind}
    # settle in the hover (the scenario start: 1 m above home), then take the reference
    time.sleep(3.0)
    ref = _positions(gcs, 1.0)
    assert ref, "no LOCAL_POSITION_NED"
    hover = tuple(sum(p[i] for _, p in ref) / len(ref) for i in range(3))
    sitl_c, comp_c = tmp_path / "sitl-counters.json", tmp_path / "companion-counters.json"
    before = {**read_counters(sitl_c), **{"companion": read_counters(comp_c)["companion"]}}
    rss0 = {"sitl": rss_kb(s.proc.pid), "companion": rss_kb(c.proc.pid)}
    lines0 = {"sitl": len(read_log(s.log_path).splitlines()),
              "companion": len(read_log(c.log_path).splitlines())}
    kernel0 = udp_sockets()

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    worst, last_pos, longest_gap = 0.0, time.monotonic(), 0.0
    # the gaps are stamped when this process reads its socket, so a pause of this process (a
    # garbage collection of the suite's 800 MB heap) reads as a stall of the vehicle: in the
    # full suite 0.53 and 0.60 s were seen, alone 0.11 s. No collection while it sends.
    gc.collect()
    gc.freeze()
    gc.disable()
    t0 = time.monotonic()
    waits = 0
    try:
        for n, (port, _cls, data) in enumerate(flood):
            sock.sendto(data, ports[port])
            if n % 64 == 63:
                # pace: at most RATE a second, and never more than QUEUE_LIMIT queued at a
                # receiver (its kernel buffer would drop the rest)
                ahead = t0 + n / RATE - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
                while any(udp_sockets().get(a[1], (0, 0))[0] > QUEUE_LIMIT for a in ports.values()):
                    waits += 1
                    time.sleep(0.002)
                for m in gcs.recv(0.0):
                    if m.get_type() == "LOCAL_POSITION_NED":
                        longest_gap = max(longest_gap, m._rx_time - last_pos)
                        last_pos = m._rx_time
                        worst = max(worst, math.dist((m.x, m.y, m.z), hover))
                assert s.proc.poll() is None and c.proc.poll() is None, "a process died"
    finally:
        sock.close()
        gc.enable()
        gc.unfreeze()
    wall = time.monotonic() - t0
    # the hover after the flood, then every counter has been written (once a second)
    for t, p in _positions(gcs, 2.5):
        longest_gap = max(longest_gap, t - last_pos)
        last_pos = t
        worst = max(worst, math.dist(p, hover))
    kernel1 = udp_sockets()
    after = {**read_counters(sitl_c), **{"companion": read_counters(comp_c)["companion"]}}
    rss = {"sitl": rss_kb(s.proc.pid) - rss0["sitl"],
           "companion": rss_kb(c.proc.pid) - rss0["companion"]}
    sitl_log = read_log(s.log_path).splitlines()
    lines = {"sitl": len(sitl_log) - lines0["sitl"],
             "companion": len(read_log(c.log_path).splitlines()) - lines0["companion"]}
    kernel_drops = {k: kernel1[a[1]][1] - kernel0[a[1]][1] for k, a in ports.items()}
    counted = {k: delta(after[k], before[k], expected(k)) for k in PLAN}
    print(f"FLOOD {TOTAL} datagrams in {wall:.1f} s ({TOTAL / wall:.0f}/s, {waits} queue waits): "
          f"hover within {worst:.3f} m, longest telemetry gap {longest_gap:.2f} s, RSS growth "
          f"{rss} kB, log lines {lines}, kernel drops {kernel_drops}")
    for k in PLAN:
        print(f"  {k}: counted {counted[k]}")
    assert s.proc.poll() is None and c.proc.poll() is None
    assert kernel_drops == {k: 0 for k in PLAN}, f"the kernel dropped datagrams: {kernel_drops}"
    for k in PLAN:
        assert counted[k] == expected(k), (k, counted[k], expected(k))
    assert worst <= 0.1, f"the hover moved {worst:.3f} m"
    # a stall of the vehicle's loop or of the companion's commands: the vehicle's own failsafe
    # (SIM_FS_TMO, 0.5 s without a command) would have taken over and logged it
    assert not [ln for ln in sitl_log[lines0["sitl"]:] if "failsafe:" in ln], \
        "the vehicle's failsafe took over"
    # the gap as this process saw it: its own pauses (a busy machine, 4000 sends a second of
    # its own) are in it, so the bound is the companion-loss timeout's double, not the timeout
    assert longest_gap < 1.0, f"telemetry stalled for {longest_gap:.2f} s"
    assert max(rss.values()) <= 5 * 1024, f"RSS grew {rss} kB"
    assert sum(lines.values()) <= 200, f"{lines} log lines"
    # still answering, still flying on the companion
    gcs.param_read("SIM_MASS_KG", timeout=5.0)
    assert s.proc.poll() is None and c.proc.poll() is None
