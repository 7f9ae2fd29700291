"""End to end, as a stranger on the GCS link and a careless operator would try it (issue "Trust,
round two"), with real processes over real UDP: a hovering vehicle (``sitl --scenario hover``:
armed, GUIDED, 1 m above home) flown by its companion in real time.

Each attack is sent for real; the vehicle must stay within 0.05 m of its hold point throughout,
never crash, and the SITL's or the companion's counters (``--counters FILE``) must show each
frame under its reason.
"""

from __future__ import annotations

import json
import math
import struct
import time

import pytest

from e2e_helpers import (PY, M, MavClient, ProcessGroup, free_udp_port, pid_str, read_log,
                         start_companion, start_sitl, wait_for, wait_sitl_heartbeat)

# run after the parallel part of the suite, alone (heartbeat counts and stream rates in real time): README, "Quick start"
pytestmark = pytest.mark.alone

HOLD = (0.0, 0.0, -1.0)          # hover.yaml's start, NED
BOUND_M = 0.05


def by_reason(path) -> dict:
    """Counts by reason summed over the links of a ``--counters`` file."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    out: dict = {}
    for link in data["links"].values():
        for k, v in link["by_reason"].items():
            out[k] = out.get(k, 0) + v
    return out


def reason_grows(path, reason: str, before: int, at_least: int, timeout: float = 4.0) -> int:
    """Waits until the counters file shows ``reason`` at least ``at_least`` above ``before``."""
    return wait_for(lambda: by_reason(path).get(reason, 0) - before >= at_least and
                    by_reason(path).get(reason, 0), timeout,
                    f"{at_least} more {reason!r} in {path.name} (from {before})", period=0.1)


class Pair:
    def __init__(self, tmp_path, procs, sitl_args=(), comp_args=()):
        self.tmp = tmp_path
        self.gcs = MavClient()
        self.comp_port = free_udp_port()
        self.sitl_counters = tmp_path / "sitl-counters.json"
        self.comp_counters = tmp_path / "comp-counters.json"
        self.s = start_sitl(procs, self.gcs.port, offboard_remote_port=self.comp_port,
                            args=("--speed", 1, "--counters", self.sitl_counters, *sitl_args),
                            log_path=tmp_path / "sitl.log")
        self.gcs.remote = self.s.gcs
        self.c = start_companion(procs, self.s.offboard[1], bind_port=self.comp_port,
                                 args=("--counters", self.comp_counters, *comp_args),
                                 log_path=tmp_path / "comp.log")
        wait_sitl_heartbeat(self.gcs, self.s.proc)
        # flying on the companion's commands (they are routed to the GCS link)
        self.gcs.wait_type("HIL_ACTUATOR_CONTROLS", 20.0)

    def positions(self, since: int = 0) -> list:
        return [m for _, m in self.gcs.log[since:] if m.get_type() == "LOCAL_POSITION_NED"
                and m.get_srcSystem() == 1]

    def texts(self, since: int = 0) -> list[str]:
        return [pid_str(m.text) for _, m in self.gcs.log[since:] if m.get_type() == "STATUSTEXT"]

    def deviation(self, since: int = 0) -> float:
        ps = self.positions(since)
        assert len(ps) > 5, "no LOCAL_POSITION_NED received"
        return max(math.dist((m.x, m.y, m.z), HOLD) for m in ps)

    def boot_ms(self) -> int:
        return self.gcs.wait_type("ATTITUDE", 3.0).time_boot_ms


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    procs = ProcessGroup()
    try:
        p = Pair(tmp_path_factory.mktemp("trust"), procs)
        yield p
    finally:
        procs.stop()


@pytest.fixture
def fresh(tmp_path):
    """A pair of its own (for attacks that change the flight)."""
    procs = ProcessGroup()
    try:
        yield Pair(tmp_path, procs)
    finally:
        procs.stop()


def _flood(pair: Pair, make, seconds: float = 2.0, rate_hz: float = 50.0) -> int:
    """A stranger (system 200) sends ``make(i)`` to the SITL's GCS port at ``rate_hz``."""
    stranger = MavClient(remote=pair.s.gcs, sysid=200, compid=1)
    n, t0 = 0, time.monotonic()
    try:
        while time.monotonic() - t0 < seconds:
            stranger.send(make(stranger.tx, n))
            n += 1
            pair.gcs.recv(max(0.0, t0 + n / rate_hz - time.monotonic()))
    finally:
        stranger.close()
    return n


# ------------------------------------------------------------------ 1. vehicle state from a stranger
def test_a_strangers_on_ground_status_moves_nothing(pair):
    before = by_reason(pair.sitl_counters).get("vehicle state from another system", 0)
    mark = len(pair.gcs.log)
    n = _flood(pair, lambda tx, i: tx.extended_sys_state_encode(
        M.MAV_VTOL_STATE_UNDEFINED, M.MAV_LANDED_STATE_ON_GROUND))
    pair.gcs.collect(0.5)
    dev = pair.deviation(mark)
    print(f"STRANGER ON_GROUND x{n} at 50 Hz: deviation {dev:.4f} m")
    assert dev < BOUND_M
    assert not [t for t in pair.texts(mark) if "CRASH" in t or "Failsafe" in t]
    reason_grows(pair.sitl_counters, "vehicle state from another system", before, int(0.9 * n))


def test_a_strangers_odometry_ahead_of_the_vehicle_moves_nothing(pair):
    before = by_reason(pair.sitl_counters).get("vehicle state from another system", 0)
    mark = len(pair.gcs.log)
    t_us = pair.boot_ms() * 1000 + 30_000          # 30 ms ahead of the vehicle's clock

    def odo(tx, i):
        if i % 2:
            return tx.actuator_output_status_encode(t_us + i * 20_000, 0xFFFF, [0.0] * 32)
        return tx.odometry_encode(t_us + i * 20_000, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD,
                                  0.0, 0.0, -3.0, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0, 0, 0,
                                  [math.nan] + [0.0] * 20, [math.nan] + [0.0] * 20, 0,
                                  M.MAV_ESTIMATOR_TYPE_MOCAP, 100)
    n = _flood(pair, odo)
    pair.gcs.collect(0.5)
    dev = pair.deviation(mark)
    texts = pair.texts(mark)
    print(f"STRANGER ODOMETRY/ACTUATOR_OUTPUT_STATUS x{n} 30 ms ahead: deviation {dev:.4f} m")
    assert dev < BOUND_M
    assert not [t for t in texts if "CRASH" in t or "FDD" in t], texts
    reason_grows(pair.sitl_counters, "vehicle state from another system", before, int(0.9 * n))
    assert by_reason(pair.comp_counters).get("stale state", 0) == 0


# ------------------------------------------------------------------ 3. LAND and RTL after a bad yaw
def _reposition_yaw_90(p: Pair):
    ack = p.gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 90, math.nan, math.nan, math.nan)
    assert ack.result == M.MAV_RESULT_DENIED, ack
    p.gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, math.nan, math.nan, math.nan)


def _landed(p: Pair, mark: int, timeout: float = 15.0):
    """Waits for EXTENDED_SYS_STATE ON_GROUND after ``mark``; the last position then."""
    p.gcs.wait_seen(lambda m: m.get_type() == "EXTENDED_SYS_STATE" and
                    m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, timeout,
                    f"ON_GROUND (texts so far: {p.texts(mark)})", since=mark)
    p.gcs.collect(0.3)
    return p.positions(mark)[-1]


def test_land_lands_after_a_mistyped_reposition(fresh):
    p = fresh
    mark = len(p.gcs.log)
    _reposition_yaw_90(p)
    assert p.gcs.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
    last = _landed(p, mark)
    texts = p.texts(mark)
    print(f"LAND after DO_REPOSITION yaw 90: landed at z {last.z:.3f} m, texts {texts}")
    assert "Landed" in texts and not [t for t in texts if "CRASH" in t]
    assert by_reason(p.comp_counters).get("set-point yaw not finite or beyond 2 pi", 0) == 0


def test_rtl_returns_after_a_mistyped_reposition(fresh):
    p = fresh
    ack = p.gcs.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, 45.4972 + 1.0 / 111195,
                        -73.5789, 31.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    p.gcs.collect(3.0)
    mark = len(p.gcs.log)
    _reposition_yaw_90(p)
    assert p.gcs.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == M.MAV_RESULT_ACCEPTED
    last = _landed(p, mark, 25.0)
    texts = p.texts(mark)
    print(f"RTL after DO_REPOSITION yaw 90: landed at ({last.x:.3f}, {last.y:.3f}) m, {texts}")
    assert math.hypot(last.x, last.y) < 0.3 and not [t for t in texts if "CRASH" in t]


# ------------------------------------------------------------------ 5. total handlers
def test_a_nan_legacy_mission_item_is_answered_and_logged_once(pair):
    log0 = len(read_log(pair.tmp / "sitl.log").splitlines())
    mark = len(pair.gcs.log)
    g = pair.gcs
    g.send(g.tx.mission_count_encode(1, 1, 1, M.MAV_MISSION_TYPE_MISSION))
    g.wait_type("MISSION_REQUEST_INT", 2.0)
    t0 = time.monotonic()
    g.send(g.tx.mission_item_encode(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1, 0, 0, 0,
                                    0, math.nan, -73.5789, 1.5, M.MAV_MISSION_TYPE_MISSION))
    ack = g.wait_type("MISSION_ACK", 2.0)
    assert ack.type == M.MAV_MISSION_INVALID_PARAM5_X, ack
    dt = time.monotonic() - t0
    for i in range(5000):            # the same frame outside an upload, 5000 times
        g.send(g.tx.mission_item_encode(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1, 0, 0,
                                        0, 0, math.nan, math.nan, 1.5, 0))
        if i % 100 == 0:
            g.recv(0.005)
    g.collect(1.5)
    text = read_log(pair.tmp / "sitl.log")
    lines = len(text.splitlines()) - log0
    print(f"NAN MISSION_ITEM: ACK {ack.type} in {dt * 1000:.0f} ms; 5000 more: +{lines} log lines")
    assert dt < 1.0 and lines < 30 and "Traceback" not in text
    assert pair.deviation(mark) < BOUND_M


# ------------------------------------------------------------------ 7. the smaller items
def test_smaller_items_get_the_protocols_answer(pair):
    g = pair.gcs
    mark = len(g.log)
    # NAV_TAKEOFF with altitude inf
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                     math.inf).result == M.MAV_RESULT_DENIED
    # INJECT_FAILURE instance 1.7 is not motor 1
    assert g.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF,
                     1.7).result == M.MAV_RESULT_DENIED
    assert g.param_read("SIM_MOT1_LOE").param_value == 0.0
    # PARAM_SET honours param_type: PX4's byte-wise INT32 3 is 3, a REAL64 is refused
    raw3 = struct.unpack("<f", struct.pack("<i", 3))[0]
    g.send(g.tx.param_set_encode(1, 1, b"COM_DISARM_LAND", raw3, M.MAV_PARAM_TYPE_INT32))
    v = g.wait_type("PARAM_VALUE", 3.0, lambda m: pid_str(m.param_id) == "COM_DISARM_LAND")
    assert v.param_value == 3.0
    g.send(g.tx.param_set_encode(1, 1, b"COM_DISARM_LAND", 5.0, M.MAV_PARAM_TYPE_REAL64))
    g.wait_type("PARAM_ERROR", 3.0)
    assert g.param_read("COM_DISARM_LAND").param_value == 3.0
    # a mission waypoint at lat/lon 0, 0 is not "here"
    g.send(g.tx.mission_count_encode(1, 1, 1, M.MAV_MISSION_TYPE_MISSION))
    g.wait_type("MISSION_REQUEST_INT", 2.0)
    g.send(g.tx.mission_item_int_encode(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 0, 1,
                                        0, 0, 0, math.nan, 0, 0, 1.5, M.MAV_MISSION_TYPE_MISSION))
    assert g.wait_type("MISSION_ACK", 2.0).type == M.MAV_MISSION_INVALID_PARAM5_X
    g.collect(1.0)
    print(f"SMALLER: texts {pair.texts(mark)}")
    assert pair.deviation(mark) < BOUND_M
    assert not [m for _, m in g.log[mark:] if m.get_type() == "HEARTBEAT"
                and m.get_srcComponent() == 1 and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED]


def _instance_free(i: int) -> bool:
    import socket
    from qafttc_mav.mavlink.ports import instance_ports
    ports = instance_ports(i)
    for port in (ports.gcs_local, ports.offboard_local, ports.companion):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        finally:
            s.close()
    return True


def test_a_restarted_companion_listens_to_its_vehicle_only(tmp_path):
    """A companion started on instance I's ports with no --remote, while a stranger on this
    machine spams HEARTBEATs (claiming system 1+I, component 1) and ODOMETRY at its port: it
    reads only the SITL at 14580+I and the vehicle keeps hovering. (Before, it bound itself to
    the first component 1 it heard: the stranger.)"""
    from qafttc_mav.mavlink.ports import instance_ports
    inst = next((i for i in range(61, 90) if _instance_free(i)), None)
    if inst is None:
        pytest.skip("no free PX4 instance ports")
    ports = instance_ports(inst)
    procs = ProcessGroup()
    gcs = MavClient(remote=("127.0.0.1", ports.gcs_local), sysid=255, compid=190)
    stranger = MavClient(remote=("127.0.0.1", ports.companion), sysid=1 + inst, compid=1)
    counters = tmp_path / "comp-counters.json"
    try:
        s = procs.start("sitl", PY + ["sitl", "--instance", str(inst), "--scenario", "hover",
                                      "--gcs-remote", f"127.0.0.1:{gcs.port}"],
                        tmp_path / "sitl.log")
        wait_sitl_heartbeat_sys(gcs, s, 1 + inst)
        t0 = time.monotonic()
        comp = None
        mark = len(gcs.log)
        n = 0
        while time.monotonic() - t0 < 6.0:
            stranger.send(stranger.tx.heartbeat_encode(M.MAV_TYPE_QUADROTOR,
                                                       M.MAV_AUTOPILOT_GENERIC, 0, 0, 4))
            stranger.send(stranger.tx.odometry_encode(
                n * 20_000, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 0, 0, -3.0,
                [1.0, 0, 0, 0], 0, 0, 0, 0, 0, 0, [math.nan] + [0.0] * 20,
                [math.nan] + [0.0] * 20, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100))
            n += 1
            if comp is None and time.monotonic() - t0 > 0.5:   # the stranger spoke first
                comp = procs.start("companion", PY + ["companion", "--instance", str(inst),
                                                      "--counters", str(counters)],
                                   tmp_path / "comp.log")
            gcs.recv(0.002)              # at 500 Hz: the first datagram it reads is his
        # what the vehicle routes from its companion: its HEARTBEAT (1 Hz) and its commands
        routed = [m for _, m in gcs.log[mark:] if m.get_srcComponent() == 191]
        hb = [m for m in routed if m.get_type() == "HEARTBEAT"]
        hil = [m for m in routed if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
        pos = [m for _, m in gcs.log[mark:] if m.get_type() == "LOCAL_POSITION_NED"]
        dev = max(math.dist((m.x, m.y, m.z), HOLD) for m in pos)
        unbound = by_reason(counters).get("not the bound vehicle", 0)
        print(f"RESTARTED COMPANION with a stranger at its port ({n} x2 frames): "
              f"{len(hil)} commands and {len(hb)} companion heartbeats routed by the vehicle, "
              f"deviation {dev:.4f} m, 'not the bound vehicle' {unbound}")
        got = stranger.recv(0.2) + [m for _, m in stranger.log]
        print(f"  the stranger received {len(got)} frames")
        assert len(hb) >= 2 and len(hil) > 100 and dev < BOUND_M and unbound > 0
        assert got == [], "the companion answered the stranger"
    finally:
        procs.stop()
        gcs.close()
        stranger.close()


def wait_sitl_heartbeat_sys(client, proc, sysid: int, timeout: float = 20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"SITL exited with {proc.returncode}"
        for m in client.recv(0.2):
            if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid:
                return m
    raise AssertionError("no HEARTBEAT from the SITL")

