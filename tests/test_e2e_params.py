"""End to end: the SITL's parameter protocol and fault injection (docs/mavlink.md, "Contract"), against a
real ``qafttc-mav sitl`` process in real time over loopback UDP; ``qafttc-mav inject`` as a process.

One SITL serves the whole module (no companion: the vehicle holds hover thrust, which is enough
for the parameter and command protocol). Tests that change SIM_MOTn_LOE put it back.
"""

from __future__ import annotations

import time

import pytest

from e2e_helpers import (LOCAL, M, MavClient, ProcessGroup, pid_str, run_cli, start_sitl,
                         wait_sitl_heartbeat)

LOE_NAMES = [f"SIM_MOT{i}_LOE" for i in range(1, 5)]


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("e2e_params")
    procs = ProcessGroup()
    gcs = MavClient()
    try:
        s = start_sitl(procs, gcs.port, log_path=log_dir / "sitl.log")
        gcs.remote = s.gcs
        wait_sitl_heartbeat(gcs, s.proc)
        yield s, gcs
        assert s.proc.poll() is None, "the SITL exited during the parameter tests"
    finally:
        procs.stop()
        gcs.close()


@pytest.fixture
def gcs(sitl):
    s, client = sitl
    client.drain()
    yield client
    # leave the vehicle healthy for the next test
    for name in LOE_NAMES:
        client.param_set(name, 0.0)
    client.drain(0.2)


def _param_list(client: MavClient, timeout: float = 5.0) -> list:
    client.send(client.tx.param_request_list_encode(1, 1))
    got = {}
    count = None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and (count is None or len(got) < count):
        for m in client.recv(0.2):
            if m.get_type() == "PARAM_VALUE":
                count = m.param_count
                got[m.param_index] = m
    assert count is not None, "no PARAM_VALUE answered PARAM_REQUEST_LIST"
    return [got[i] for i in sorted(got)], count


def test_param_request_list_is_complete(gcs):
    values, count = _param_list(gcs)
    assert count >= 4
    assert [m.param_index for m in values] == list(range(count)), \
        "PARAM_VALUE indices are not 0..param_count-1"
    assert all(m.param_count == count for m in values)
    names = [pid_str(m.param_id) for m in values]
    assert len(set(names)) == count, f"duplicate parameter names: {names}"
    for n in LOE_NAMES:
        assert n in names
    for m in values:
        assert m.param_type == M.MAV_PARAM_TYPE_REAL32
    loe = {pid_str(m.param_id): m.param_value for m in values if pid_str(m.param_id) in LOE_NAMES}
    assert loe == {n: 0.0 for n in LOE_NAMES}


def test_param_request_read_by_name_and_by_index(gcs):
    values, count = _param_list(gcs)
    for m in (values[0], values[count // 2], values[-1]):
        name = pid_str(m.param_id)
        by_name = gcs.param_read(name)
        assert by_name.param_index == m.param_index
        assert by_name.param_count == count
        assert by_name.param_value == pytest.approx(m.param_value)
        by_index = gcs.param_read(index=m.param_index)
        assert pid_str(by_index.param_id) == name
        assert by_index.param_value == pytest.approx(m.param_value)
    # an index out of range is not answered
    gcs.send(gcs.tx.param_request_read_encode(1, 1, b"", count + 5))
    stray = gcs.collect(0.5, lambda m: m.get_type() == "PARAM_VALUE")
    assert stray == []


def test_param_request_read_unknown_name_is_not_answered(gcs):
    gcs.send(gcs.tx.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
    seen = gcs.collect(1.0, lambda m: m.get_type() in ("PARAM_VALUE", "STATUSTEXT"))
    assert not [m for _, m in seen if m.get_type() == "PARAM_VALUE"]
    assert any("NO_SUCH_PARAM" in pid_str(m.text) for _, m in seen if m.get_type() == "STATUSTEXT")


@pytest.mark.parametrize("name,value", [("SIM_MOT3_LOE", 0.35), ("MIS_TAKEOFF_ALT", 1.25)])
def test_param_set_echoes_and_reads_back(gcs, name, value):
    old = gcs.param_read(name).param_value
    try:
        gcs.param_set(name, value)
        echo = gcs.wait_type("PARAM_VALUE", 3.0, lambda m: pid_str(m.param_id) == name)
        assert echo.param_value == pytest.approx(value, abs=1e-6)
        assert gcs.param_read(name).param_value == pytest.approx(value, abs=1e-6)
    finally:
        gcs.param_set(name, old)
        gcs.wait_type("PARAM_VALUE", 3.0, lambda m: pid_str(m.param_id) == name)


@pytest.mark.parametrize("name,value", [("SIM_FS_TMO", 9.0), ("SIM_NOISE_POS", 0.5),
                                        ("SIM_MASS_KG", 3.0)])
def test_safety_parameters_are_locked_while_flying(gcs, name, value):
    """The vehicle hovers (armed, in the air): a parameter that could turn the failsafe off or
    change the vehicle under the controller is refused (PARAM_ERROR PERMISSION_DENIED, the
    unchanged PARAM_VALUE), unless the SITL runs with --allow-unsafe-params."""
    old = gcs.param_read(name).param_value
    gcs.param_set(name, value)
    err = gcs.wait_type("PARAM_ERROR", 3.0, lambda m: pid_str(m.param_id) == name)
    assert err.error == M.MAV_PARAM_ERROR_PERMISSION_DENIED
    echo = gcs.wait_type("PARAM_VALUE", 3.0, lambda m: pid_str(m.param_id) == name)
    assert echo.param_value == pytest.approx(old) and gcs.param_read(name).param_value == pytest.approx(old)


def test_param_set_unknown_name_gets_no_param_value(gcs):
    gcs.param_set("NO_SUCH_PARAM", 1.0)
    seen = gcs.collect(1.0, lambda m: m.get_type() in ("PARAM_VALUE", "STATUSTEXT"))
    assert not [m for _, m in seen if m.get_type() == "PARAM_VALUE" and
                pid_str(m.param_id) == "NO_SUCH_PARAM"]
    texts = [pid_str(m.text) for _, m in seen if m.get_type() == "STATUSTEXT"]
    assert any("NO_SUCH_PARAM" in t for t in texts), texts
    gcs.param_read("SIM_MOT1_LOE")           # still answering


@pytest.mark.parametrize("bad", [1.5, -0.2, float("nan")])
def test_param_set_out_of_range_keeps_value(gcs, bad):
    gcs.param_set("SIM_MOT4_LOE", 0.2)
    gcs.wait_type("PARAM_VALUE", 3.0, lambda m: pid_str(m.param_id) == "SIM_MOT4_LOE")
    gcs.param_set("SIM_MOT4_LOE", bad)
    echo = gcs.wait_type("PARAM_VALUE", 3.0, lambda m: pid_str(m.param_id) == "SIM_MOT4_LOE",
                         "PARAM_VALUE answering an out-of-range PARAM_SET")
    assert echo.param_value == pytest.approx(0.2, abs=1e-6)
    assert gcs.param_read("SIM_MOT4_LOE").param_value == pytest.approx(0.2, abs=1e-6)


def _inject(gcs, ftype, instance):
    return gcs.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SYSTEM_MOTOR, ftype, instance)


def test_inject_failure_off_and_ok(gcs):
    ack = _inject(gcs, M.FAILURE_TYPE_OFF, 2)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert ack.target_system == 255 and ack.target_component == 190
    assert gcs.param_read("SIM_MOT2_LOE").param_value == pytest.approx(1.0)
    for other in ("SIM_MOT1_LOE", "SIM_MOT3_LOE", "SIM_MOT4_LOE"):
        assert gcs.param_read(other).param_value == 0.0
    # health reports what the vehicle *knows*: with no companion nothing diagnoses the fault,
    # so the status is not CRITICAL (EMERGENCY if the motor-out vehicle has crashed meanwhile)
    # and the motor-outputs health bit stays set unless it crashed (diagnosed faults clear it:
    # tests/test_e2e_mavsdk_flight.py, tests/test_e2e_mavproxy.py)
    hb = gcs.wait_type("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1)
    assert hb.system_status in (M.MAV_STATE_ACTIVE, M.MAV_STATE_EMERGENCY)
    ack = _inject(gcs, M.FAILURE_TYPE_OK, 2)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert gcs.param_read("SIM_MOT2_LOE").param_value == 0.0


def test_inject_failure_instance_0_is_all_motors(gcs):
    assert _inject(gcs, M.FAILURE_TYPE_OFF, 0).result == M.MAV_RESULT_ACCEPTED
    for name in LOE_NAMES:
        assert gcs.param_read(name).param_value == pytest.approx(1.0)
    assert _inject(gcs, M.FAILURE_TYPE_OK, 0).result == M.MAV_RESULT_ACCEPTED
    for name in LOE_NAMES:
        assert gcs.param_read(name).param_value == 0.0


@pytest.mark.parametrize("unit,ftype,instance", [
    (M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_SLOW, 2),
    (M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_STUCK, 1),
    (M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF, 0),
    (M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 7),
])
def test_inject_failure_unsupported(gcs, unit, ftype, instance):
    ack = gcs.command(M.MAV_CMD_INJECT_FAILURE, unit, ftype, instance)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    for name in LOE_NAMES:
        assert gcs.param_read(name).param_value == 0.0


def _cli(*args):
    return run_cli(args, timeout=30.0)


def test_inject_cli_off_and_clear(sitl, gcs):
    s, _ = sitl
    url = f"udpout:{LOCAL}:{s.gcs[1]}"
    r = _cli("inject", "--off", "--motor", "2", "--connect", url)
    assert r.returncode == 0, r.stderr
    assert "COMMAND_ACK" in r.stdout and "MAV_RESULT_ACCEPTED" in r.stdout, r.stdout
    assert gcs.param_read("SIM_MOT2_LOE").param_value == pytest.approx(1.0)
    r = _cli("inject", "--clear", "--motor", "2", "--connect", url)
    assert r.returncode == 0, r.stderr
    assert "MAV_RESULT_ACCEPTED" in r.stdout, r.stdout
    assert gcs.param_read("SIM_MOT2_LOE").param_value == 0.0


def test_inject_cli_loe(sitl, gcs):
    s, _ = sitl
    r = _cli("inject", "--motor", "1", "--loe", "0.3", "--connect", f"udpout:{LOCAL}:{s.gcs[1]}")
    assert r.returncode == 0, r.stderr
    for part in ("PARAM_VALUE", "SIM_MOT1_LOE", "0.300"):
        assert part in r.stdout, r.stdout
    assert gcs.param_read("SIM_MOT1_LOE").param_value == pytest.approx(0.3, abs=1e-6)


def test_inject_cli_rejects_bad_arguments(sitl):
    s, _ = sitl
    r = _cli("inject", "--motor", "5", "--loe", "0.3", "--connect", f"udpout:{LOCAL}:{s.gcs[1]}")
    assert r.returncode != 0
    assert "Traceback" not in r.stderr, r.stderr
