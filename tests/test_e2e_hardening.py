"""End to end, as an attacker on the same machine would try it (issue 9), with real processes.

- The offboard link is bound to the configured companion: a stranger that sends a HEARTBEAT and
  then all-zero actuator commands at 200 Hz gets no state and moves no motor.
- MAVLink 2 signing on both links: unsigned frames, junk signatures and replayed signed frames
  are refused and counted; signed ones are obeyed; the key file is 0600.
- Counters: per datagram, bounded tables, no memory growth and a quiet log under a flood of
  bad frames with distinct message ids; drop_rate_comm is a recent rate, 0 on a clean link.
"""

from __future__ import annotations

import json
import os
import stat
import struct
import subprocess
import time

import pytest

from e2e_helpers import (M, PY, MavClient, ProcessGroup, free_udp_port, pid_str, read_log,
                         rss_kb, start_companion, start_sitl, wait_queue_below,
                         wait_sitl_heartbeat)

KEY_TEXT = "hardening-test"


def named_ints(client: MavClient, seconds: float = 1.3) -> dict:
    """The latest NAMED_VALUE_INT of each name received within ``seconds``."""
    out = {}
    for _, m in client.collect(seconds, lambda m: m.get_type() == "NAMED_VALUE_INT"):
        out[pid_str(m.name)] = m.value
    return out


@pytest.fixture
def hover(tmp_path):
    procs = ProcessGroup()
    gcs = MavClient()
    comp_port = free_udp_port()
    try:
        s = start_sitl(procs, gcs.port, offboard_remote_port=comp_port,
                       log_path=tmp_path / "sitl.log")
        gcs.remote = s.gcs
        start_companion(procs, s.offboard[1], bind_port=comp_port, log_path=tmp_path / "comp.log")
        wait_sitl_heartbeat(gcs, s.proc)
        yield s, gcs, tmp_path
    finally:
        procs.stop()
        gcs.close()


def test_a_stranger_on_the_offboard_port_gets_no_state_and_moves_no_motor(hover):
    s, gcs, _ = hover
    intruder = MavClient(remote=s.offboard, sysid=1, compid=191)     # claims to be the companion
    try:
        intruder.send(intruder.tx.heartbeat_encode(M.MAV_TYPE_ONBOARD_CONTROLLER,
                                                   M.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        before = named_ints(gcs).get("V_UNBOUND", 0)
        z = []
        t_end = time.monotonic() + 2.0
        k = 0
        while time.monotonic() < t_end:
            intruder.send(intruder.tx.hil_actuator_controls_encode(
                k * 20_000, [0.0] * 16, M.MAV_MODE_FLAG_SAFETY_ARMED, 1))
            k += 1
            for m in gcs.recv(0.005):
                if m.get_type() == "LOCAL_POSITION_NED":
                    z.append(m.z)
        got = [m for m in intruder.recv(0.3)] + [m for _, m in intruder.log]
        print(f"STRANGER {k} zero commands: altitude {min(z):.3f}..{max(z):.3f} m NED")
        assert not [m for m in got if m.get_type() == "ODOMETRY"], "the stranger got the state"
        assert z and max(abs(v + 1.0) for v in z) < 0.1, f"altitude moved: {min(z)}..{max(z)}"
        after = named_ints(gcs).get("V_UNBOUND", 0)
        assert after >= before + 0.9 * k, (before, after, k)
        texts = [pid_str(m.text) for _, m in gcs.log if m.get_type() == "STATUSTEXT"]
        assert not [t for t in texts if "CRASH" in t or "Failsafe" in t], texts
    finally:
        intruder.close()


def test_a_flood_of_bad_frames_is_counted_per_datagram_in_bounded_memory(hover):
    s, gcs, tmp_path = hover
    frame = gcs.pack(gcs.tx.param_request_read_encode(1, 1, b"SIM_MASS_KG", -1))
    body = bytearray(frame)
    rss0 = rss_kb(s.proc.pid)
    gcs.drain()
    ss0 = gcs.sys_status()
    n_dgrams, per = 1024, 48
    for d in range(n_dgrams):
        chunk = bytearray()
        for j in range(per):
            b = bytearray(body)
            b[7:10] = struct.pack("<I", (d * per + j) % (1 << 24))[:3]   # distinct ids, bad CRC
            chunk += b
        gcs.send_raw(bytes(chunk))
        if d % 16 == 0:
            time.sleep(0.005)        # the kernel's receive buffer would drop a faster burst
            # and wait while the SITL is behind: a busy vCPU let the kernel drop 9-14 % (CI)
            wait_queue_below(s.gcs[1], 64 * 1024)
    gcs.param_read("SIM_MASS_KG", timeout=5.0)       # still answering
    gcs.drain()
    ss1 = gcs.sys_status()
    grew = ss1.errors_comm - ss0.errors_comm
    # one count per datagram (per frame it would be ~48 times as many)
    assert n_dgrams * 0.9 <= grew <= n_dgrams + 5, f"{grew} for {n_dgrams} datagrams"
    assert rss_kb(s.proc.pid) - rss0 < 4000, f"RSS grew {rss_kb(s.proc.pid) - rss0} kB"
    lines = [ln for ln in read_log(tmp_path / "sitl.log").splitlines() if "dropped" in ln]
    print(f"FLOOD {n_dgrams} datagrams x {per} frames: errors_comm +{grew}, RSS "
          f"+{rss_kb(s.proc.pid) - rss0} kB, {len(lines)} log lines, drop_rate_comm "
          f"{ss1.drop_rate_comm / 100:.1f} %")
    assert len(lines) < 30, f"{len(lines)} log lines for {n_dgrams} bad datagrams"
    # drop_rate_comm is a rate over the last 10 s: it falls back to 0 on a clean link
    deadline = time.monotonic() + 15.0
    assert ss1.drop_rate_comm > 5000                 # the flood: most datagrams dropped
    while True:
        gcs.drain()
        if gcs.sys_status().drop_rate_comm == 0:
            break
        assert time.monotonic() < deadline, "drop_rate_comm does not recover on a clean link"
        time.sleep(0.5)


@pytest.fixture
def signed(tmp_path):
    key = tmp_path / "key"
    subprocess.run(PY + ["keygen", str(key), "--passphrase", KEY_TEXT], check=True,
                   capture_output=True)
    procs = ProcessGroup()
    gcs = MavClient()
    comp_port = free_udp_port()
    try:
        s = start_sitl(procs, gcs.port, offboard_remote_port=comp_port,
                       args=("--signing-key", key), log_path=tmp_path / "sitl.log")
        gcs.remote = s.gcs
        start_companion(procs, s.offboard[1], bind_port=comp_port,
                        args=("--signing-key", key), log_path=tmp_path / "comp.log")
        wait_sitl_heartbeat(gcs, s.proc)
        yield s, gcs, key
    finally:
        procs.stop()
        gcs.close()


def _sign(client: MavClient, text: str = KEY_TEXT) -> None:
    import hashlib
    from pymavlink.mavutil import mavlink
    sg = client.tx.signing
    sg.secret_key = hashlib.sha256(text.encode()).digest()
    sg.sign_outgoing = True
    sg.link_id = 7
    sg.timestamp = int((time.time() - 1420070400) * 1e5)
    assert mavlink


def test_signed_vehicle_obeys_only_signed_frames(signed):
    s, gcs, key = signed
    assert stat.S_IMODE(os.stat(key).st_mode) == 0o600
    hb = gcs.wait_type("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1)
    assert hb.get_header().incompat_flags & 0x01, "the vehicle does not sign"
    v0 = named_ints(gcs).get("V_SIG", 0)
    gcs.param_set("SIM_MOT1_LOE", 0.2)                         # unsigned: refused
    forger = M.MAVLink(None, srcSystem=255, srcComponent=190)   # signs with a key of its own:
    forger.signing.secret_key, forger.signing.sign_outgoing = os.urandom(32), True
    forger.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    gcs.send_raw(forger.param_set_encode(1, 1, b"SIM_MOT1_LOE", 0.3,       # good CRC, junk
                                         M.MAV_PARAM_TYPE_REAL32).pack(forger))  # signature
    time.sleep(0.5)
    _sign(gcs)
    assert gcs.param_read("SIM_MOT1_LOE").param_value == 0.0
    assert named_ints(gcs).get("V_SIG", 0) >= v0 + 2
    # signed: obeyed; a replay of a signed frame: refused
    frame = gcs.pack(gcs.tx.param_set_encode(1, 1, b"SIM_MOT1_LOE", 0.1, M.MAV_PARAM_TYPE_REAL32))
    gcs.send_raw(frame)
    assert gcs.param_read("SIM_MOT1_LOE").param_value == pytest.approx(0.1)
    gcs.param_set("SIM_MOT1_LOE", 0.0)
    gcs.wait_type("PARAM_VALUE", 3.0, lambda m: pid_str(m.param_id) == "SIM_MOT1_LOE")
    v1 = named_ints(gcs).get("V_SIG", 0)
    gcs.send_raw(frame)                                         # the replay
    time.sleep(0.5)
    assert gcs.param_read("SIM_MOT1_LOE").param_value == 0.0
    assert named_ints(gcs).get("V_SIG", 0) >= v1 + 1
    # the companion flies signed: one answer per state keeps coming (forwarded to the GCS)
    hil = gcs.collect(1.0, lambda m: m.get_type() == "HIL_ACTUATOR_CONTROLS")
    assert len(hil) > 40 and all(m.get_header().incompat_flags & 0x01 for _, m in hil)


def test_unsigned_setup_signing_is_refused(signed):
    s, gcs, key = signed
    before = key.read_text()
    gcs.send(gcs.tx.setup_signing_encode(1, 1, bytes(range(32)), 1))
    time.sleep(0.5)
    assert key.read_text() == before
    _sign(gcs)
    assert gcs.param_read("SIM_MOT1_LOE").param_value == 0.0   # the old key still works


def test_a_scripted_run_flies_signed_end_to_end(tmp_path):
    """``run --signing-key``: the SITL, the companion and the driver sign; every frame the
    driver recorded is signed, and the figures are those of the unsigned in-process reference."""
    from e2e_helpers import read_tlog, run_cli
    key = tmp_path / "key"
    subprocess.run(PY + ["keygen", str(key)], check=True, capture_output=True)
    res = run_cli(["run", "hover", "--controller", "afttcs", "--signing-key", key,
                   "--out", tmp_path / "run"], timeout=120)
    assert res.returncode == 0, res.stderr
    msgs = read_tlog(tmp_path / "run" / "telemetry-afttcs.tlog")
    assert len(msgs) > 1000
    assert all(m.get_header().incompat_flags & 0x01 for m in msgs)
    ref = run_cli(["simulate", "hover", "--controller", "afttcs", "--out", tmp_path / "sim"],
                  timeout=120)
    assert ref.returncode == 0, ref.stderr
    a = json.loads((tmp_path / "run" / "metrics.json").read_text())["controllers"]["afttcs"]
    b = json.loads((tmp_path / "sim" / "metrics.json").read_text())["controllers"]["afttcs"]
    for axis, v in b["rms_error_m"].items():
        assert a["rms_error_m"][axis] == pytest.approx(v, rel=1e-6), axis


def test_a_thousand_unsigned_or_forged_frames_are_refused_counted_and_without_effect(signed):
    """Issue 9's Must show: 1,000 unsigned or wrongly signed HIL_ACTUATOR_CONTROLS, PARAM_SET
    and COMMAND_LONG frames (to both of the SITL's ports) are refused and counted, and change
    nothing: the vehicle hovers, no fault is set, it is not disarmed."""
    s, gcs, key = signed
    forger = M.MAVLink(None, srcSystem=1, srcComponent=191)
    forger.signing.secret_key, forger.signing.sign_outgoing = os.urandom(32), True
    forger.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    plain = M.MAVLink(None, srcSystem=255, srcComponent=190)
    _sign(gcs)
    v0 = named_ints(gcs).get("V_SIG", 0)
    z = []
    for i in range(1000):
        mav = forger if i % 2 else plain
        kind = i % 3
        if kind == 0:
            frame = mav.hil_actuator_controls_encode(i * 20_000, [0.0] * 16, 128, 1).pack(mav)
            to = s.offboard
        elif kind == 1:
            frame = mav.param_set_encode(1, 1, b"SIM_MOT1_LOE", 0.9,
                                         M.MAV_PARAM_TYPE_REAL32).pack(mav)
            to = s.gcs
        else:
            frame = mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196,
                                            0, 0, 0, 0, 0).pack(mav)
            to = s.gcs
        gcs.send_raw(frame, to)
        if i % 20 == 0:
            time.sleep(0.004)
            z += [m.z for m in gcs.recv(0.0) if m.get_type() == "LOCAL_POSITION_NED"]
    time.sleep(0.5)
    assert gcs.param_read("SIM_MOT1_LOE").param_value == 0.0
    hb = gcs.wait_type("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, "disarmed by a forged command"
    v1 = named_ints(gcs, 2.5).get("V_SIG", 0)
    print(f"FORGED 1000 frames: V_SIG +{v1 - v0}, altitude {min(z):.3f}..{max(z):.3f} m NED")
    assert v1 - v0 >= 990, (v0, v1)         # (the kernel may drop a few of the burst)
    assert z and max(abs(v + 1.0) for v in z) < 0.05
