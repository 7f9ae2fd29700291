"""End to end, real time: the SITL on the wall clock (``--speed``) with a companion, and the
link-loss failsafe when the companion is killed mid-flight (docs/architecture.md, "Processes and
links")."""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest

from e2e_helpers import (M, MavClient, ProcessGroup, free_udp_port, pid_str, start_companion,
                         start_sitl, wait_sitl_heartbeat)

# run after the parallel part of the suite, alone (speed factors and failsafe delays in real time): README, "Quick start"
pytestmark = pytest.mark.alone


def _fly(tmp_path, speed: float):
    """SITL + companion in real time at ``speed``; yields (sitl, companion, gcs client)."""
    procs = ProcessGroup()
    gcs = MavClient()
    try:
        comp_port = free_udp_port()
        s = start_sitl(procs, gcs.port, offboard_remote_port=comp_port,
                       args=("--speed", speed), log_path=tmp_path / "sitl.log")
        c = start_companion(procs, s.offboard[1], bind_port=comp_port,
                            log_path=tmp_path / "companion.log")
        gcs.remote = s.gcs
        wait_sitl_heartbeat(gcs, s.proc)
        gcs.wait(lambda m: m.get_type() == "HIL_ACTUATOR_CONTROLS", 20.0,
                 "the companion's HIL_ACTUATOR_CONTROLS routed to the GCS link")
        yield s, c, gcs, procs, comp_port, tmp_path
    finally:
        procs.stop()
        gcs.close()


@pytest.fixture
def fast_flight(tmp_path):
    yield from _fly(tmp_path, 2.0)


@pytest.fixture
def flight(tmp_path):
    yield from _fly(tmp_path, 1.0)


def test_speed_2_runs_twice_as_fast_and_holds_altitude(fast_flight):
    s, c, gcs = fast_flight[:3]
    gcs.drain(0.5)
    sample = gcs.collect(3.0)
    lp = [(t, m) for t, m in sample if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(lp) > 20
    wall = np.array([t for t, _ in lp])
    sim = np.array([m.time_boot_ms for _, m in lp]) / 1000.0
    ratio = np.polyfit(wall - wall[0], sim - sim[0], 1)[0]
    assert ratio == pytest.approx(2.0, rel=0.10), f"simulated time runs at {ratio:.2f} x wall time"
    z = np.array([m.z for _, m in lp])
    assert np.all(np.abs(z + 1.0) < 0.3), f"altitude not held: NED z in [{z.min()}, {z.max()}]"
    hbs = [m for _, m in sample if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
    assert hbs, "no HEARTBEAT"
    assert all(hb.system_status != M.MAV_STATE_EMERGENCY for hb in hbs)
    texts = [pid_str(m.text) for _, m in sample if m.get_type() == "STATUSTEXT"]
    assert not [t for t in texts if "CRASH" in t or "Failsafe" in t], texts
    # the companion is in control: one command per state (50 Hz of simulated time = 100 Hz wall)
    hil = [t for t, m in sample if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    assert len(hil) / 3.0 > 0.8 * 100
    assert s.proc.poll() is None and c.proc.poll() is None


def test_each_state_is_answered_within_its_own_period(tmp_path):
    """Real time, speed 1: the SITL waits (at most answer_wait_s, 5 ms) for the answer to the
    state it sent and flies it that period, as a flight computer does; a period late only when
    the answer is late. On loopback with an idle companion nearly every period is answered in
    time (a 2-core machine under load may delay some: 80 %)."""
    procs = ProcessGroup()
    gcs = MavClient()
    stats = tmp_path / "sitl-stats.json"
    try:
        comp_port = free_udp_port()
        s = start_sitl(procs, gcs.port, offboard_remote_port=comp_port,
                       args=("--stats", stats), log_path=tmp_path / "sitl.log")
        start_companion(procs, s.offboard[1], bind_port=comp_port,
                        log_path=tmp_path / "companion.log")
        gcs.remote = s.gcs
        wait_sitl_heartbeat(gcs, s.proc)
        gcs.wait(lambda m: m.get_type() == "HIL_ACTUATOR_CONTROLS", 20.0,
                 "the companion's HIL_ACTUATOR_CONTROLS routed to the GCS link")
        gcs.drain(4.0)
    finally:
        procs.stop()
        gcs.close()
    got = json.loads(stats.read_text())
    ticks, answered = got["ticks"][0], got["answered"][0]
    assert ticks > 150, got.keys()
    assert answered / ticks > 0.8, f"{answered} of {ticks} periods flew their own answer"


def test_companion_killed_mid_flight_triggers_failsafe(flight):
    s, c, gcs, procs, comp_port, tmp_path = flight
    gcs.drain(1.0)
    assert gcs.wait_type("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1).system_status \
        == M.MAV_STATE_ACTIVE
    z0 = gcs.wait_type("LOCAL_POSITION_NED", 2.0).z
    os.kill(c.proc.pid, signal.SIGKILL)
    c.proc.wait(5.0)
    t_kill = time.monotonic()
    fs = gcs.wait(lambda m: m.get_type() == "STATUSTEXT" and "Failsafe" in pid_str(m.text), 2.5,
                  "STATUSTEXT 'Failsafe' after the companion was killed")
    assert time.monotonic() - t_kill < 2.5
    assert fs.severity <= M.MAV_SEVERITY_WARNING
    # the vehicle keeps streaming and answering
    sample = gcs.collect(2.0)
    lp = [(t, m) for t, m in sample if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(lp) >= 8, "LOCAL_POSITION_NED stopped after the companion died"
    assert not [m for _, m in sample if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    pv = gcs.param_read("SIM_FS_TMO")
    assert pv.param_value == pytest.approx(0.5)
    hb = gcs.wait_type("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1)
    assert hb.system_status == M.MAV_STATE_CRITICAL, "failsafe is a critical system state"
    # the failsafe holds the altitude for COM_FAIL_ACT_T (3 s), then lands: NED z grows to 0
    assert pid_str(fs.text) == "Failsafe: offboard link lost; hold 3 s, land", pid_str(fs.text)
    z = [m.z for _, m in lp]
    assert max(abs(v - z0) for v in z) < 0.1, f"not holding: z0={z0:.2f}, z={min(z):.2f}..{max(z):.2f}"
    gcs.wait(lambda m: m.get_type() == "STATUSTEXT" and pid_str(m.text) == "Failsafe: landing",
             3.0, "STATUSTEXT 'Failsafe: landing' after the hold")
    sample2 = gcs.collect(1.5)
    z = [m.z for _, m in sample2 if m.get_type() == "LOCAL_POSITION_NED"]
    assert z[-1] > z0 + 0.2, f"not descending: z0={z0:.2f}, z={z[0]:.2f}..{z[-1]:.2f}"
    texts = [pid_str(m.text) for _, m in sample + sample2 if m.get_type() == "STATUSTEXT"]
    assert not [t for t in texts if "CRASH" in t], texts
    assert s.proc.poll() is None, "the SITL exited after losing the companion"
    # a companion that comes back takes over again
    start_companion(procs, s.offboard[1], bind_port=comp_port, log_path=tmp_path / "again.log",
                    name="companion-again")
    back = gcs.wait(lambda m: m.get_type() == "STATUSTEXT" and
                    "Failsafe cleared" in pid_str(m.text), 20.0,
                    "STATUSTEXT 'Failsafe cleared' after a companion came back")
    assert back.severity >= M.MAV_SEVERITY_WARNING
    gcs.wait_type("HIL_ACTUATOR_CONTROLS", 3.0)
    assert s.proc.poll() is None
