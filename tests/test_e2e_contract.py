"""End to end: the rest of the SITL's GCS-side wire contract (docs/mavlink.md, "Contract") with a companion
flying the vehicle in real time: HEARTBEAT, default stream rates, MAV_CMD_SET_MESSAGE_INTERVAL,
MAV_CMD_REQUEST_MESSAGE, the mission and command protocols, and the companion's messages routed
through the SITL to the GCS side.
"""

from __future__ import annotations

import pytest

from e2e_helpers import (M, MavClient, ProcessGroup, free_udp_port, pid_str, start_companion,
                         start_sitl, wait_sitl_heartbeat)

STREAMS = ["SYS_STATUS", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
           "EXTENDED_SYS_STATE", "GPS_RAW_INT", "VFR_HUD",
           "SERVO_OUTPUT_RAW"]


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("e2e_contract")
    procs = ProcessGroup()
    gcs = MavClient()
    try:
        comp_port = free_udp_port()
        s = start_sitl(procs, gcs.port, offboard_remote_port=comp_port,
                       log_path=log_dir / "sitl.log")
        c = start_companion(procs, s.offboard[1], bind_port=comp_port,
                            log_path=log_dir / "companion.log")
        gcs.remote = s.gcs
        wait_sitl_heartbeat(gcs, s.proc)
        # the companion is up and flying once its commands come back through the SITL
        gcs.wait(lambda m: m.get_type() == "HIL_ACTUATOR_CONTROLS", 20.0,
                 "the companion's HIL_ACTUATOR_CONTROLS routed to the GCS link")
        yield s, c, gcs
        assert s.proc.poll() is None, "the SITL exited"
        assert c.proc.poll() is None, "the companion exited"
    finally:
        procs.stop()
        gcs.close()


@pytest.fixture
def gcs(flight):
    client = flight[2]
    client.drain()
    return client


@pytest.fixture(scope="module")
def sample(flight):
    """3 s of what the GCS side receives, with receive times."""
    client = flight[2]
    client.drain()
    return client.collect(3.0)


def _rate(sample, pred) -> float:
    times = [t for t, m in sample if pred(m)]
    if len(times) < 2:
        return 0.0
    return (len(times) - 1) / (times[-1] - times[0])


def test_heartbeat(sample):
    hbs = [m for _, m in sample if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and
           m.get_srcComponent() == 1]
    assert len(hbs) >= 2, "expected a 1 Hz HEARTBEAT from the SITL"
    for hb in hbs:
        assert hb.type == M.MAV_TYPE_QUADROTOR
        assert hb.autopilot == M.MAV_AUTOPILOT_GENERIC
        assert hb.system_status == M.MAV_STATE_ACTIVE      # flying, no fault
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # the companion's commands arm it
    assert 0.6 <= _rate(sample, lambda m: m in hbs) <= 1.6


def test_companion_heartbeat_reaches_the_gcs(sample):
    hbs = [m for _, m in sample if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191]
    assert hbs, "no companion HEARTBEAT (compid 191) on the GCS link"
    for hb in hbs:
        assert hb.type == M.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.get_srcSystem() == 1


def test_companion_loe_estimates_reach_the_gcs(sample):
    for i in range(1, 5):
        rate = _rate(sample, lambda m, i=i: m.get_type() == "NAMED_VALUE_FLOAT" and
                     pid_str(m.name) == f"LOE{i}")
        # 10 Hz by default: enough for a GCS, a fifth of the link load of every step
        assert 8.0 <= rate <= 10.5, f"NAMED_VALUE_FLOAT LOE{i} at {rate:.1f} Hz"
    vals = [m.value for _, m in sample if m.get_type() == "NAMED_VALUE_FLOAT" and
            pid_str(m.name).startswith("LOE")]
    assert max(abs(v) for v in vals) < 0.1, "no fault, yet gamma-hat is large"
    # the FDD's hover thrust over the maximum, with the estimates: the nominal vehicle's here
    margin = [m.value for _, m in sample if m.get_type() == "NAMED_VALUE_FLOAT" and
              pid_str(m.name) == "THR_MARGIN"]
    assert 8.0 <= _rate(sample, lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and
                        pid_str(m.name) == "THR_MARGIN") <= 10.5
    assert all(0.42 < v < 0.53 for v in margin), margin
    # the diagnosis as one number (no motor diagnosed faulty), on change and at 1 Hz
    fdd = [m for _, m in sample if m.get_type() == "NAMED_VALUE_INT" and pid_str(m.name) == "FDD"]
    assert fdd and all(m.value == 0 for m in fdd)


@pytest.mark.parametrize("mtype", STREAMS)
def test_default_stream_rates(sample, mtype):
    rate = _rate(sample, lambda m: m.get_type() == mtype and m.get_srcComponent() == 1)
    assert rate >= 4.0, f"{mtype} at {rate:.1f} Hz"
    assert rate <= 60.0


def test_stream_contents(sample):
    last = {}
    for _, m in sample:
        last[m.get_type()] = m
    lp = last["LOCAL_POSITION_NED"]
    assert lp.z == pytest.approx(-1.0, abs=0.3), "hover at 1 m is z = -1 in NED"
    gp = last["GLOBAL_POSITION_INT"]
    assert gp.relative_alt == pytest.approx(1000, abs=300)
    assert gp.lat == pytest.approx(45.4972e7, abs=2000)        # home: configs/qballx4.yaml
    assert gp.lon == pytest.approx(-73.5789e7, abs=3000)
    servo = [m for _, m in sample if m.get_type() == "SERVO_OUTPUT_RAW"]
    for m in servo:
        pwm = [m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw]
        assert all(1000 <= v <= 2000 for v in pwm), pwm
    assert 1200 < servo[-1].servo1_raw < 1800, "hover needs about half of full-scale PWM"
    ss = last["SYS_STATUS"]
    assert ss.errors_count1 == ss.errors_count2 == 0


def _measure(client, mtype, duration=2.0) -> float:
    client.drain()
    sample = client.collect(duration, lambda m: m.get_type() == mtype)
    return _rate(sample, lambda m: True)


def test_set_message_interval_changes_rate(gcs):
    mid = M.MAVLINK_MSG_ID_SYS_STATUS
    try:
        ack = gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 50_000)      # 20 Hz
        assert ack.result == M.MAV_RESULT_ACCEPTED
        fast = _measure(gcs, "SYS_STATUS", 1.5)
        assert 15.0 <= fast <= 25.0, f"SYS_STATUS at {fast:.1f} Hz after asking for 20 Hz"
        ack = gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 500_000)     # 2 Hz
        assert ack.result == M.MAV_RESULT_ACCEPTED
        slow = _measure(gcs, "SYS_STATUS", 2.6)
        assert 1.5 <= slow <= 2.6, f"SYS_STATUS at {slow:.1f} Hz after asking for 2 Hz"
        ack = gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1)          # off
        assert ack.result == M.MAV_RESULT_ACCEPTED
        gcs.drain(0.1)
        assert gcs.collect(1.0, lambda m: m.get_type() == "SYS_STATUS") == []
    finally:
        ack = gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 0)           # default
        assert ack.result == M.MAV_RESULT_ACCEPTED
    default = _measure(gcs, "SYS_STATUS", 1.5)
    assert default >= 4.0


def test_set_message_interval_of_unstreamed_message_is_unsupported(gcs):
    ack = gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 100_000)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED


def test_request_message_autopilot_version(gcs):
    gcs.send(gcs.tx.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                        M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    got = gcs.collect(1.0, lambda m: m.get_type() in ("COMMAND_ACK", "AUTOPILOT_VERSION"))
    acks = [m for _, m in got if m.get_type() == "COMMAND_ACK" and
            m.command == M.MAV_CMD_REQUEST_MESSAGE]
    versions = [m for _, m in got if m.get_type() == "AUTOPILOT_VERSION"]
    assert acks and acks[0].result == M.MAV_RESULT_ACCEPTED
    assert len(versions) == 1
    assert versions[0].capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert versions[0].get_srcSystem() == 1 and versions[0].get_srcComponent() == 1


def test_request_message_unknown_is_unsupported(gcs):
    ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 9999)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED


def test_mission_request_list_is_empty(gcs):
    gcs.send(gcs.tx.mission_request_list_encode(1, 1, M.MAV_MISSION_TYPE_MISSION))
    mc = gcs.wait_type("MISSION_COUNT", 3.0)
    assert mc.count == 0
    assert mc.target_system == 255 and mc.target_component == 190


@pytest.mark.parametrize("cmd", [M.MAV_CMD_DO_SET_RELAY, M.MAV_CMD_DO_SET_SERVO, 31999])
def test_unknown_command_long_is_unsupported(gcs, cmd):
    ack = gcs.command(cmd, 1.0)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    assert ack.get_srcComponent() == 1


def test_user_1_hold_is_denied_in_real_time(gcs):
    assert gcs.command(M.MAV_CMD_USER_1, 5.0).result == M.MAV_RESULT_DENIED


def test_command_int_is_handled_and_acked(gcs):
    gcs.send(gcs.tx.command_int_encode(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                       0, 0, 0, 0, 0, 0, 0))
    ack = gcs.wait_type("COMMAND_ACK", 3.0, lambda m: m.command == M.MAV_CMD_DO_REPOSITION)
    assert ack.result == M.MAV_RESULT_DENIED          # lat/lon 0/0: far outside the geofence
    gcs.send(gcs.tx.command_int_encode(1, 1, M.MAV_FRAME_GLOBAL, 31999, 0, 0,
                                       0, 0, 0, 0, 0, 0, 0))
    ack = gcs.wait_type("COMMAND_ACK", 3.0, lambda m: m.command == 31999)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED


def test_heartbeat_still_flying_after_all(gcs):
    hb = gcs.wait_type("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1)
    assert hb.system_status == M.MAV_STATE_ACTIVE
    lp = gcs.wait_type("LOCAL_POSITION_NED", 3.0)
    assert lp.z == pytest.approx(-1.0, abs=0.3)


def test_command_to_companion_is_acked_through_the_sitl(gcs):
    before = gcs.sys_status().errors_count3
    gcs.send(gcs.tx.command_long_encode(1, 191, M.MAV_CMD_DO_SET_MODE, 0, 1, 0, 0, 0, 0, 0, 0))
    got = gcs.collect(2.0, lambda m: m.get_type() in ("COMMAND_ACK", "SYS_STATUS"))
    acks = [m for _, m in got if m.get_type() == "COMMAND_ACK" and
            m.command == M.MAV_CMD_DO_SET_MODE and m.get_srcComponent() == 191]
    assert acks and acks[0].result == M.MAV_RESULT_UNSUPPORTED, \
        "the companion's COMMAND_ACK did not reach the GCS"
    after = [m for _, m in got if m.get_type() == "SYS_STATUS"][-1].errors_count3
    assert after == before, "the SITL counted the companion's ACK as addressed to another system"
