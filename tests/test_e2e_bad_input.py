"""End to end: malformed and hostile input against both processes.

Each case is sent to a running SITL (its GCS port, or its offboard port where that is where the
message belongs) and to a running companion (its bind port). Afterwards the process must still
answer (SITL: PARAM_REQUEST_READ; companion: HIL_ACTUATOR_CONTROLS for a fresh ODOMETRY, and its
HEARTBEAT) and must not exit. The SITL must count the drop in SYS_STATUS (errors_comm = all
drops, errors_count1 = bad data, 2 = truncated, 3 = wrong target, 4 = rejected); the companion,
which has no SYS_STATUS, must log it (it runs with ``-v``).
"""

from __future__ import annotations

import math
import random
import time

import pytest

from e2e_helpers import (M, MavClient, ProcessGroup, corrupt_crc,
                         patch_msgid, pid_str, read_log, start_companion, start_sitl,
                         wait_sitl_heartbeat)
from qafttc_mav.mavlink.frames import PREDICTED_BLOCKS, PREDICTED_SHIFT, predicted_count

NAN = math.nan
NAN21 = [NAN] + [0.0] * 20
COUNTERS = ("errors_comm", "errors_count1", "errors_count2", "errors_count3", "errors_count4")
BAD_DATA, TRUNCATED, WRONG_TARGET, REJECTED = 1, 2, 3, 4
RANDOM_BYTES = random.Random(20240).randbytes(64)


# ------------------------------------------------------------------ processes
@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    """A real-time SITL without companion; a GCS client and an offboard-side client."""
    log_dir = tmp_path_factory.mktemp("e2e_bad_sitl")
    procs = ProcessGroup()
    gcs = MavClient()
    off = MavClient(sysid=1, compid=191)           # poses as the companion
    try:
        s = start_sitl(procs, gcs.port, offboard_remote_port=off.port,
                       log_path=log_dir / "sitl.log")
        gcs.remote, off.remote = s.gcs, s.offboard
        wait_sitl_heartbeat(gcs, s.proc)
        yield s, gcs, off
        assert s.proc.poll() is None, "the SITL exited on bad input"
    finally:
        procs.stop()
        gcs.close()
        off.close()


@pytest.fixture(scope="module")
def companion(tmp_path_factory):
    """A companion alone; the test client plays the SITL (sends ODOMETRY, gets commands)."""
    log_dir = tmp_path_factory.mktemp("e2e_bad_companion")
    procs = ProcessGroup()
    veh = MavClient(sysid=1, compid=1)
    try:
        c = start_companion(procs, veh.port, verbose=True, log_path=log_dir / "companion.log")
        veh.remote = c.bind
        veh.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191, 20.0,
                 "the companion's HEARTBEAT")
        state = {"t_us": 0, "proc": c.proc, "log": c.log_path}
        _companion_answers(veh, state)
        yield veh, state
        assert c.proc.poll() is None, "the companion exited on bad input"
    finally:
        procs.stop()
        veh.close()


# ------------------------------------------------------------------ liveness / counters
def _sitl_counters(gcs: MavClient) -> tuple:
    """SITL drop counters as of after everything sent so far was handled."""
    gcs.param_read("SIM_MASS_KG")        # a round trip: earlier datagrams have been handled
    ss = gcs.sys_status()                # generated after that reply
    return tuple(getattr(ss, k) for k in COUNTERS)


def _odometry(client: MavClient, t_us: int, x=0.0, z=-1.0):
    return client.tx.odometry_encode(t_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, x, 0.0, z,
                                     [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                     NAN21, NAN21, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)


def _companion_answers(veh: MavClient, state) -> list:
    state["t_us"] += 20_000
    t_us = state["t_us"]
    veh.send(_odometry(veh, t_us))
    m = veh.wait(lambda m: m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == t_us, 3.0,
                 f"HIL_ACTUATOR_CONTROLS answering ODOMETRY t={t_us} us")
    u = list(m.controls[:4])
    assert all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in u), u
    # and the inputs it predicts for the next periods (frames.py), on the same scale
    assert predicted_count(m.flags) == PREDICTED_BLOCKS, m.flags
    pred = list(m.controls[4:4 + 4 * PREDICTED_BLOCKS])
    assert all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in pred), pred
    return u


def _log_count(state, text: str) -> int:
    return read_log(state["log"]).count(text)


# ------------------------------------------------------------------ the cases
def _param_read_frame(c: MavClient) -> bytes:
    return c.pack(c.tx.param_request_read_encode(1, 1, b"SIM_MASS_KG", -1))


def _raw(fn):
    return lambda c: ("raw", fn(c))


SITL_CASES = {
    # name: (make(client) -> ("raw", bytes) | ("msg", msg), link, counter that must grow)
    "random_bytes": (lambda c: ("raw", RANDOM_BYTES), "gcs", BAD_DATA),
    "truncated_frame": (lambda c: ("raw", _param_read_frame(c)[:-5]), "gcs", TRUNCATED),
    "header_only": (lambda c: ("raw", _param_read_frame(c)[:8]), "gcs", TRUNCATED),
    "corrupted_crc": (lambda c: ("raw", corrupt_crc(_param_read_frame(c))), "gcs", BAD_DATA),
    "param_set_other_system": (lambda c: ("msg", c.tx.param_set_encode(
        42, 1, b"SIM_MOT1_LOE", 0.9, M.MAV_PARAM_TYPE_REAL32)), "gcs", WRONG_TARGET),
    "command_other_system": (lambda c: ("msg", c.tx.command_long_encode(
        42, 1, M.MAV_CMD_INJECT_FAILURE, 0, M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 0,
        0, 0, 0, 0)), "gcs", WRONG_TARGET),
    "param_set_unknown": (lambda c: ("msg", c.tx.param_set_encode(
        1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)), "gcs", REJECTED),
    "param_set_out_of_range": (lambda c: ("msg", c.tx.param_set_encode(
        1, 1, b"SIM_MOT1_LOE", 7.0, M.MAV_PARAM_TYPE_REAL32)), "gcs", REJECTED),
    "param_set_nan": (lambda c: ("msg", c.tx.param_set_encode(
        1, 1, b"SIM_MOT1_LOE", NAN, M.MAV_PARAM_TYPE_REAL32)), "gcs", REJECTED),
    "command_nan_param": (lambda c: ("msg", c.tx.command_long_encode(
        1, 1, M.MAV_CMD_INJECT_FAILURE, 0, NAN, NAN, NAN, 0, 0, 0, 0)), "gcs", REJECTED),
    "hil_controls_nan": (lambda c: ("msg", c.tx.hil_actuator_controls_encode(
        0, [NAN] * 4 + [0.0] * 12, M.MAV_MODE_FLAG_SAFETY_ARMED, 0)), "offboard", REJECTED),
    "hil_controls_out_of_range": (lambda c: ("msg", c.tx.hil_actuator_controls_encode(
        0, [1.7, -0.5, 0.5, 0.5] + [0.0] * 12, M.MAV_MODE_FLAG_SAFETY_ARMED, 0)), "offboard",
        REJECTED),
    # the predicted inputs after a valid command (frames.encode_plan)
    "hil_predicted_nan": (lambda c: ("msg", c.tx.hil_actuator_controls_encode(
        0, [0.5] * 4 + [0.5, NAN, 0.5, 0.5] + [0.5] * 8, M.MAV_MODE_FLAG_SAFETY_ARMED,
        3 << PREDICTED_SHIFT)), "offboard", REJECTED),
    "hil_predicted_out_of_range": (lambda c: ("msg", c.tx.hil_actuator_controls_encode(
        0, [0.5] * 4 + [0.5] * 7 + [1e30] + [0.5] * 4, M.MAV_MODE_FLAG_SAFETY_ARMED,
        3 << PREDICTED_SHIFT)), "offboard", REJECTED),
}


def _send_case(client: MavClient, make) -> None:
    kind, payload = make(client)
    if kind == "raw":
        client.send_raw(payload)
    else:
        client.send(payload)


@pytest.mark.parametrize("case", list(SITL_CASES))
def test_sitl_drops_counts_and_keeps_answering(sitl, case):
    s, gcs, off = sitl
    make, link, counter = SITL_CASES[case]
    gcs.drain()
    before = _sitl_counters(gcs)
    _send_case(gcs if link == "gcs" else off, make)
    after = _sitl_counters(gcs)
    assert after[0] > before[0], f"errors_comm did not grow: {before} -> {after}"
    assert after[counter] > before[counter], \
        f"{COUNTERS[counter]} did not grow: {before} -> {after}"
    assert s.proc.poll() is None
    # nothing of it took effect
    for name in ("SIM_MOT1_LOE", "SIM_MOT2_LOE"):
        assert gcs.param_read(name).param_value == 0.0
    assert gcs.wait_type("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1)


@pytest.mark.parametrize("msgid", [0xFFFFF0, 60000])
def test_sitl_counts_unknown_message_id(sitl, msgid):
    s, gcs, _ = sitl
    before = _sitl_counters(gcs)
    gcs.send_raw(patch_msgid(_param_read_frame(gcs), msgid))
    after = _sitl_counters(gcs)
    assert s.proc.poll() is None
    assert after[BAD_DATA] > before[BAD_DATA], f"unknown id not counted: {before} -> {after}"


def test_sitl_survives_a_burst_of_garbage(sitl):
    s, gcs, off = sitl
    rng = random.Random(7)
    before = _sitl_counters(gcs)
    frame = _param_read_frame(gcs)
    for i in range(200):
        n = rng.randrange(1, 300)
        blob = rng.randbytes(n) if i % 3 else frame[:rng.randrange(1, len(frame))]
        (gcs if i % 2 else off).send_raw(blob)
    after = _sitl_counters(gcs)
    assert after[0] >= before[0] + 150, f"{before} -> {after}"
    assert s.proc.poll() is None


def test_sitl_oversized_and_empty_datagrams(sitl):
    s, gcs, _ = sitl
    gcs.send_raw(b"")
    gcs.send_raw(bytes([M.PROTOCOL_MARKER_V2]) * 60000)
    gcs.param_read("SIM_MASS_KG", timeout=5.0)
    assert s.proc.poll() is None


# ------------------------------------------------------------------ companion
COMPANION_CASES = {
    # name: (make(client), text the companion's log must gain, or None)
    "random_bytes": (lambda c: ("raw", RANDOM_BYTES), "dropped"),
    "truncated_frame": (lambda c: ("raw", _param_read_frame(c)[:-5]), "dropped truncated frame"),
    "corrupted_crc": (lambda c: ("raw", corrupt_crc(_param_read_frame(c))), "invalid MAVLink CRC"),
    "unknown_message_id": (lambda c: ("raw", patch_msgid(_param_read_frame(c), 0xFFFFF0)), None),
    "param_set_other_system": (lambda c: ("msg", c.tx.param_set_encode(
        42, 191, b"SIM_MOT1_LOE", 0.9, M.MAV_PARAM_TYPE_REAL32)), None),
    "param_set_unknown": (lambda c: ("msg", c.tx.param_set_encode(
        1, 191, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)), None),
    "param_set_out_of_range": (lambda c: ("msg", c.tx.param_set_encode(
        1, 0, b"SIM_MOT1_LOE", 7.0, M.MAV_PARAM_TYPE_REAL32)), None),
    "setpoint_nan": (lambda c: ("msg", c.tx.set_position_target_local_ned_encode(
        0, 1, 191, M.MAV_FRAME_LOCAL_NED, 0, NAN, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0.0, 0)),
        "rejected set-point"),
    "setpoint_nan_yaw": (lambda c: ("msg", c.tx.set_position_target_local_ned_encode(
        0, 1, 191, M.MAV_FRAME_LOCAL_NED, 0, 0.0, 0.0, -1.0, 0, 0, 0, 0, 0, 0, NAN, 0)),
        "rejected set-point"),
    "setpoint_far_away": (lambda c: ("msg", c.tx.set_position_target_local_ned_encode(
        0, 1, 191, M.MAV_FRAME_LOCAL_NED, 0, 1e7, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0.0, 0)),
        "rejected set-point"),
    "setpoint_other_system": (lambda c: ("msg", c.tx.set_position_target_local_ned_encode(
        0, 42, 191, M.MAV_FRAME_LOCAL_NED, 0, 5.0, 5.0, -5.0, 0, 0, 0, 0, 0, 0, 0.0, 0)), None),
    "setpoint_outside_envelope": (lambda c: ("msg", c.tx.set_position_target_local_ned_encode(
        0, 1, 191, M.MAV_FRAME_LOCAL_NED, 0, 5.5, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0.0, 0)),
        "outside the flight envelope"),
    "setpoint_too_low": (lambda c: ("msg", c.tx.set_position_target_local_ned_encode(
        0, 1, 191, M.MAV_FRAME_LOCAL_NED, 0, 0.0, 0.0, -0.1, 0, 0, 0, 0, 0, 0, 0.0, 0)),
        "outside the flight envelope"),
    "setpoint_yaw_1e9": (lambda c: ("msg", c.tx.set_position_target_local_ned_encode(
        0, 1, 191, M.MAV_FRAME_LOCAL_NED, M.POSITION_TARGET_TYPEMASK_X_IGNORE |
        M.POSITION_TARGET_TYPEMASK_Y_IGNORE | M.POSITION_TARGET_TYPEMASK_Z_IGNORE,
        0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 1e9, 0)), "rejected set-point yaw"),
    # a state far in the future must not lock the companion out: later states still answered
    "odometry_time_2e62": (lambda c: ("msg", c.tx.odometry_encode(
        2 ** 62, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 0.0, 0.0, -1.0, [1.0, 0, 0, 0],
        0, 0, 0, 0, 0, 0, NAN21, NAN21, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)),
        "rejected ODOMETRY"),
    "odometry_nan": (lambda c: ("msg", c.tx.odometry_encode(
        10 ** 12, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, NAN, 0.0, -1.0, [1.0, 0, 0, 0],
        0, 0, 0, 0, 0, 0, NAN21, NAN21, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)),
        "rejected ODOMETRY with non-finite fields"),
    # finite but not a quadrotor's state (a float32 1e38 position, a zero quaternion)
    "odometry_1e38": (lambda c: ("msg", c.tx.odometry_encode(
        10 ** 12, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 1e38, 0.0, -1.0, [1.0, 0, 0, 0],
        0, 0, 0, 0, 0, 0, NAN21, NAN21, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)),
        "rejected ODOMETRY out of range"),
    "odometry_zero_quaternion": (lambda c: ("msg", c.tx.odometry_encode(
        10 ** 12, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 0.0, 0.0, -1.0, [0.0, 0, 0, 0],
        0, 0, 0, 0, 0, 0, NAN21, NAN21, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)),
        "rejected ODOMETRY out of range"),
    "hil_controls_nan": (lambda c: ("msg", c.tx.hil_actuator_controls_encode(
        0, [NAN] * 16, 0, 0)), None),
}


def _companion_drops(veh, wait: float = 0.0):
    """The latest C_DROP the companion published (waiting up to ``wait`` s for one)."""
    deadline = time.monotonic() + wait
    while True:
        vals = [m.value for _, m in veh.log if m.get_type() == "NAMED_VALUE_INT" and
                pid_str(m.name) == "C_DROP"]
        if vals or time.monotonic() >= deadline:
            return vals[-1] if vals else -1
        veh.recv(0.1)


@pytest.mark.parametrize("case", list(COMPANION_CASES))
def test_companion_drops_and_keeps_answering(companion, case):
    veh, state = companion
    make, log_text = COMPANION_CASES[case]
    hover = _companion_answers(veh, state)
    n_log = _log_count(state, log_text) if log_text else 0
    drops_before = _companion_drops(veh, wait=2.5) if log_text else None
    _send_case(veh, make)
    u = _companion_answers(veh, state)
    # the reference did not move: the command stays a hover command
    assert u == pytest.approx(hover, abs=0.05), f"{case} changed the command {hover} -> {u}"
    if log_text:
        # logged (the first of a reason at once, then at most a line a second with the counts
        # held back) and counted in the companion's
        # published counters (NAMED_VALUE_INT C_DROP, 1 Hz)
        deadline = time.monotonic() + 3.0
        while _log_count(state, log_text) <= n_log and time.monotonic() < deadline:
            if drops_before is not None and _companion_drops(veh) > drops_before:
                break
            veh.recv(0.05)
        assert _log_count(state, log_text) > n_log or _companion_drops(veh) > drops_before, \
            f"the companion neither logged nor counted the drop ({log_text!r})"
    assert state["proc"].poll() is None


def test_companion_keeps_its_heartbeat(companion):
    veh, state = companion
    veh.drain()
    hb = veh.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191, 2.5,
                  "the companion's HEARTBEAT after the bad input")
    assert hb.type == M.MAV_TYPE_ONBOARD_CONTROLLER
    _companion_answers(veh, state)
    assert state["proc"].poll() is None
    texts = [pid_str(m.text) for _, m in veh.log if m.get_type() == "STATUSTEXT"]
    assert not [t for t in texts if "FDD" in t], f"bad input caused a fault detection: {texts}"
