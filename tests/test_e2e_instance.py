"""End to end, ``qafttc-mav run --realtime --instance i`` (issue #8 item 5): the flight uses PX4
instance i's ports, so a GCS on 14550 watches it live (system id 1+i), while the driver, one more
peer of the GCS link, keeps only its own frames in the run's record. Real processes, real UDP."""

from __future__ import annotations

import socket
import subprocess
import time

import pytest

from e2e_helpers import M, PY, MavClient, pid_str, read_tlog, run_cli, write_scenario
from qafttc_mav.mavlink.ports import instance_ports

# run after the parallel part of the suite, alone (the fixed ports of PX4 instance i and 14550): README, "Quick start"
pytestmark = pytest.mark.alone

INSTANCE = 37
SYSID = 1 + INSTANCE
OTHER_GCS = (246, 1)            # the watching GCS: not the driver's 255/190


def _free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def test_realtime_instance_flight_is_watched_on_14550(tmp_path):
    ports = instance_ports(INSTANCE)
    busy = [p for p in (ports.gcs_local, ports.offboard_local, ports.companion) if not _free(p)]
    if busy:
        pytest.skip(f"instance {INSTANCE}'s ports {busy} are busy")
    try:
        gcs = MavClient(remote=("127.0.0.1", ports.gcs_local), sysid=OTHER_GCS[0],
                        compid=OTHER_GCS[1], port=14550)
    except OSError:
        pytest.skip("UDP port 14550 is busy (a GCS is running?)")
    path = write_scenario(tmp_path / "rt.yaml", duration_s=3.0, name="inst",
                          steps=[{"t_s": 1.0, "z": 1.2}])
    out = tmp_path / "out"
    proc = subprocess.Popen(PY + ["run", str(path), "--controller", "afttcs", "--realtime",
                                  "--instance", str(INSTANCE), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, text=True)
    heartbeats, asked = [], False
    try:
        deadline = time.monotonic() + 90.0
        while proc.poll() is None and time.monotonic() < deadline:
            for m in gcs.recv(0.2):
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == SYSID:
                    heartbeats.append((time.monotonic(), m.get_srcComponent()))
                    if not asked:
                        # another tool's request: its answers reach the driver too
                        gcs.send(gcs.tx.command_long_encode(
                            SYSID, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
                        gcs.send(gcs.tx.command_long_encode(SYSID, 1, 31999, 0,
                                                            0, 0, 0, 0, 0, 0, 0))
                        gcs.send(gcs.tx.mission_request_list_encode(SYSID, 1, 0))
                        asked = True
        stdout, stderr = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.communicate(timeout=10.0)
        gcs.close()
    assert proc.returncode == 0, stderr[-2000:]
    got = [m for _, m in gcs.log]
    # the GCS on 14550 saw the flight live: the vehicle and its companion as system 38, with the
    # full telemetry stream and the answers to its own requests
    assert sum(1 for _, c in heartbeats if c == 1) >= 2, heartbeats
    assert any(c == 191 for _, c in heartbeats), "no companion HEARTBEAT on 14550"
    types = {m.get_type() for m in got if m.get_srcSystem() == SYSID}
    assert {"LOCAL_POSITION_NED", "ATTITUDE", "HIL_ACTUATOR_CONTROLS"} <= types, types
    acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == 31999]
    assert acks and (acks[0].target_system, acks[0].target_component) == OTHER_GCS
    assert not [m for m in got if m.get_srcSystem() not in (SYSID,)], "frames of another system"
    # the driver flew it as system 38 (tracking the step) and recorded only its own frames
    msgs = read_tlog(out / "telemetry-afttcs.tlog")
    assert msgs and {m.get_srcSystem() for m in msgs} == {SYSID}
    assert not [m for m in msgs if getattr(m, "target_system", 0) not in (0, 255)]
    assert not [m for m in msgs if m.get_type() == "MISSION_COUNT"]
    lp = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(lp) > 50 and lp[-1].time_boot_ms >= 2800
    assert -lp[-1].z == pytest.approx(1.2, abs=0.1), "the set-point did not reach the companion"
    texts = [pid_str(m.text) for m in msgs if m.get_type() == "STATUSTEXT"]
    assert not [t for t in texts if "CRASH" in t or "Failsafe" in t], texts


def test_instance_needs_realtime_and_a_valid_number():
    r = run_cli(["run", "hover", "--instance", "3"])
    assert r.returncode == 2
    assert r.stderr.strip() == ("qafttc-mav: error: --instance needs --realtime (lockstep runs "
                                "use private ports)")
    for bad in ("100", "-1"):
        r = run_cli(["run", "hover", "--realtime", "--instance", bad])
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "instance must be an integer in 0..99" in lines[0], r.stderr
    r = run_cli(["inject", "--motor", "1", "--loe", "0.2", "--instance", "100"])
    assert r.returncode == 2 and "instance must be an integer in 0..99" in r.stderr
