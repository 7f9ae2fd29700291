"""A mission flown with a motor fault injected mid-mission, for both controllers, over MAVLink.

Real processes on free loopback ports in lockstep: the test is the ground station *and* holds
the vehicle's clock (MAV_CMD_USER_1, see mavlink/clock.py), so the flight is repeatable and every
step happens at a known simulated time. It uploads a mission with the MISSION_INT protocol
(take-off, a 2 m square at 1.5 m with 1 s holds, RTL), arms, starts it with
MAV_CMD_DO_SET_MODE (PX4 AUTO.MISSION), injects SIM_MOT1_LOE = 0.3 at t = 7 s (on the square, after the
take-off) and lets it run to the end. Each controller also flies the fault-free twin (same seed), and
the peak deviation is the largest distance between the two trajectories in the 10 s after the
fault. The figures are printed (``-s``) as ``MISSION-FAULT {json}``.
"""

from __future__ import annotations

import json
import math

import pytest

from e2e_helpers import (M, MavClient, ProcessGroup, free_udp_port, pid_str, start_companion,
                         start_sitl, wait_sitl_heartbeat)

HOME = (45.4972, -73.5789, 30.0)
EARTH_R = 6378137.0
FAULT_T, FAULT_MOTOR, FAULT_LOE = 7.0, 1, 0.3
END_T = 32.0
SQUARE = [(2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0)]


def latlon_int(north: float, east: float):
    lat = HOME[0] + math.degrees(north / EARTH_R)
    lon = HOME[1] + math.degrees(east / (EARTH_R * math.cos(math.radians(HOME[0]))))
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def mission_items():
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [(M.MAV_CMD_NAV_TAKEOFF, rel, (0, 0, 0, math.nan), 0, 0, 1.5)]
    for n, e in SQUARE:
        items.append((M.MAV_CMD_NAV_WAYPOINT, rel, (1.0, 0.2, 0, math.nan), *latlon_int(n, e), 1.5))
    items.append((M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_FRAME_MISSION, (0, 0, 0, 0), 0, 0, 0.0))
    return items


def hold_until(gcs: MavClient, t: float) -> None:
    ack = gcs.command(M.MAV_CMD_USER_1, t, timeout=120.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED, ack


def upload(gcs: MavClient, items) -> None:
    gcs.send(gcs.tx.mission_count_encode(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION))
    for _ in items:
        req = gcs.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 5.0,
                       "MISSION_REQUEST_INT")
        assert req.get_type() == "MISSION_REQUEST_INT", req
        cmd, frame, p, x, y, z = items[req.seq]
        gcs.send(gcs.tx.mission_item_int_encode(1, 1, req.seq, frame, cmd, int(req.seq == 0), 1,
                                                *p, x, y, z, M.MAV_MISSION_TYPE_MISSION))
    ack = gcs.wait_type("MISSION_ACK", 5.0)
    assert ack.type == M.MAV_MISSION_ACCEPTED, ack


def fly(tmp_path, controller: str, with_fault: bool) -> dict:
    procs = ProcessGroup()
    gcs = MavClient()
    comp_port = free_udp_port()
    tag = f"{controller}-{'fault' if with_fault else 'twin'}"
    try:
        s = start_sitl(procs, gcs.port, offboard_remote_port=comp_port, start=None,
                       args=("--lockstep", "--hold-start", "--max-time", END_T + 1),
                       log_path=tmp_path / f"sitl-{tag}.log")
        gcs.remote = s.gcs
        start_companion(procs, s.offboard[1], controller=controller, bind_port=comp_port,
                        args=("--loe-interval", 0.02), log_path=tmp_path / f"companion-{tag}.log")
        wait_sitl_heartbeat(gcs, s.proc)
        gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20_000)
        hold_until(gcs, 0.0)
        upload(gcs, mission_items())
        hold_until(gcs, 0.5)               # the companion answers: the pre-arm checks pass
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        ack = gcs.command(M.MAV_CMD_DO_SET_MODE, 1 | 128, 4, 4)   # PX4 AUTO.MISSION, armed
        assert ack.result == M.MAV_RESULT_ACCEPTED, ack
        gcs.log.clear()
        hold_until(gcs, FAULT_T)
        if with_fault:
            gcs.param_set(f"SIM_MOT{FAULT_MOTOR}_LOE", FAULT_LOE)
            gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and
                     pid_str(m.param_id) == f"SIM_MOT{FAULT_MOTOR}_LOE", 5.0, "PARAM_VALUE")
        hold_until(gcs, END_T)
        msgs = [m for _, m in gcs.log]
    finally:
        procs.stop()
        gcs.close()
    pos = {m.time_boot_ms: (m.x, m.y, m.z) for m in msgs if m.get_type() == "LOCAL_POSITION_NED"}
    loe = {}
    for m in msgs:
        if m.get_type() == "NAMED_VALUE_FLOAT" and pid_str(m.name) == f"LOE{FAULT_MOTOR}":
            loe[m.time_boot_ms] = m.value
    states = [m.mission_state for m in msgs if m.get_type() == "MISSION_CURRENT"]
    texts = [pid_str(m.text) for m in msgs if m.get_type() == "STATUSTEXT"]
    return {"pos": pos, "loe": loe, "complete": M.MISSION_STATE_COMPLETE in states,
            "reached": sorted({m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"}),
            "texts": texts, "crashed": any(t.startswith("CRASH") for t in texts),
            "landed": "Landed" in texts}


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mission_fault")
    return {(c, f): fly(tmp, c, f) for c in ("afttcs", "mrac") for f in (True, False)}


def figures(flights, controller: str) -> dict:
    f, twin = flights[(controller, True)], flights[(controller, False)]
    t0 = int(round(FAULT_T * 1000))
    common = sorted(k for k in f["pos"] if k in twin["pos"] and t0 <= k <= t0 + 10_000)
    dev = [math.dist(f["pos"][k], twin["pos"][k]) for k in common]
    k2 = min((k for k in f["loe"] if k >= t0 + 2000), default=None)
    return {"controller": controller, "finished": f["complete"] and f["landed"],
            "crashed": f["crashed"], "reached": f["reached"],
            "peak_deviation_m": round(max(dev), 4) if dev else None,
            "gamma_hat_error_2s": None if k2 is None else round(abs(f["loe"][k2] - FAULT_LOE), 4),
            "fdd_texts": [t for t in f["texts"] if t.startswith("FDD")][:5],
            "twin_finished": twin["complete"] and twin["landed"],
            "end_offset_m": end_offset(f)}


def end_offset(f) -> float | None:
    """Distance at the end from the waypoint after the last one reached (None: all reached)."""
    nxt = max(f["reached"], default=-1) + 1
    if not 1 <= nxt <= len(SQUARE) or not f["pos"]:
        return None
    n, e = SQUARE[nxt - 1]
    last = f["pos"][max(f["pos"])]
    return round(math.dist(last, (n, e, -1.5)), 4)


@pytest.mark.parametrize("controller", ["afttcs", "mrac"])
def test_mission_with_a_mid_mission_fault(flights, controller):
    fig = figures(flights, controller)
    print("MISSION-FAULT " + json.dumps(fig))
    assert fig["twin_finished"] and not fig["crashed"], fig
    if controller == "afttcs":
        assert fig["finished"] and fig["reached"] == [0, 1, 2, 3, 4, 5], fig
        assert fig["peak_deviation_m"] is not None and fig["peak_deviation_m"] < 0.2, fig
        assert fig["gamma_hat_error_2s"] is not None and fig["gamma_hat_error_2s"] < 0.05, fig
        assert any("FDD: motor 1" in t for t in fig["fdd_texts"]), fig
        assert not any("cleared" in t for t in fig["fdd_texts"]), fig    # not even at touch-down
    else:
        # the baseline has no FDD, and (measured) does not finish: under the fault its steady
        # offset stays beyond the waypoint's 0.2 m acceptance radius, so the mission waits there
        assert fig["gamma_hat_error_2s"] is None
        assert fig["end_offset_m"] is not None


def test_afttcs_deviates_less_than_mrac(flights):
    a, m = figures(flights, "afttcs"), figures(flights, "mrac")
    assert a["peak_deviation_m"] < m["peak_deviation_m"], (a, m)
