"""End to end: the companion restarted mid-flight (real time), and the LAND failsafe.

Real processes on free loopback ports. The vehicle hovers in GUIDED at a set-point; the
companion is killed (SIGKILL) and started again on the same port:
- killed long enough for the failsafe (SIM_FS_TMO 0.5 s, then a COM_FAIL_ACT_T hold) to start
  landing, but restarted while the vehicle is still in the air: the vehicle goes back to
  GUIDED and its set-point;
- killed and restarted 1 s later, within the hold: back at the hover point at once;
- killed for good: the failsafe holds for COM_FAIL_ACT_T, then lands where it began (holding
  the horizontal position) and disarms; a companion started afterwards leaves it landed and
  disarmed until commanded.
"""

from __future__ import annotations

import math
import os
import signal
import time

import pytest

from e2e_helpers import (M, MavClient, ProcessGroup, free_udp_port, pid_str, start_companion,
                         start_sitl, wait_sitl_heartbeat)

# run after the parallel part of the suite, alone (back at the hover point within 5 s of a restart (issue 9)): README, "Quick start"
pytestmark = pytest.mark.alone

TARGET = (1.0, 0.0, -2.5)          # NED


@pytest.fixture
def flight(tmp_path):
    procs = ProcessGroup()
    gcs = MavClient()
    comp_port = free_udp_port()
    try:
        s = start_sitl(procs, gcs.port, offboard_remote_port=comp_port, args=("--speed", 1),
                       log_path=tmp_path / "sitl.log")
        gcs.remote = s.gcs
        c = start_companion(procs, s.offboard[1], bind_port=comp_port,
                            log_path=tmp_path / "companion-1.log")
        wait_sitl_heartbeat(gcs, s.proc)
        yield s, c, gcs, procs, comp_port, tmp_path
    finally:
        procs.stop()
        gcs.close()


def _pos(gcs):
    m = gcs.wait_type("LOCAL_POSITION_NED", 2.0)
    return m.x, m.y, m.z


def _text(gcs, prefix, timeout):
    return gcs.wait(lambda m: m.get_type() == "STATUSTEXT" and pid_str(m.text).startswith(prefix),
                    timeout, f"STATUSTEXT {prefix!r}")


def _fly_to(gcs, target, within: float, timeout: float):
    """A position set-point (NED, yaw 0) to the companion; wait until the vehicle is there."""
    mask = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
            M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
            M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
            M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
    gcs.send(gcs.tx.set_position_target_local_ned_encode(0, 1, 191, M.MAV_FRAME_LOCAL_NED, mask,
                                                         *target, 0, 0, 0, 0, 0, 0, 0.0, 0))
    deadline = time.monotonic() + timeout
    while math.dist(_pos(gcs), target) > within:
        assert time.monotonic() < deadline, f"never reached {target}: at {_pos(gcs)}"


def _fly_to_target(gcs):
    _fly_to(gcs, TARGET, 0.1, 12.0)


def _kill(c):
    os.kill(c.proc.pid, signal.SIGKILL)
    c.proc.wait(5.0)


def test_restarted_companion_returns_to_the_set_point(flight):
    s, c, gcs, procs, comp_port, tmp_path = flight
    _fly_to_target(gcs)
    _kill(c)
    _text(gcs, "Failsafe: offboard link lost", 3.0)
    start = _pos(gcs)
    _text(gcs, "Failsafe: landing", 5.0)               # after the hold (COM_FAIL_ACT_T 3 s)
    c2 = start_companion(procs, s.offboard[1], bind_port=comp_port,
                         log_path=tmp_path / "companion-2.log")
    _text(gcs, "Failsafe cleared: back to GUIDED", 15.0)
    low = _pos(gcs)
    assert low[2] < -0.5, f"it should still be in the air when the companion is back: {low}"
    deadline = time.monotonic() + 10.0
    while math.dist(_pos(gcs), TARGET) > 0.15:
        assert time.monotonic() < deadline, f"not back at {TARGET}: at {_pos(gcs)}"
    drift = math.hypot(low[0] - start[0], low[1] - start[1])
    assert drift < 0.3, f"the LAND failsafe drifted {drift:.3f} m sideways"
    assert c2.proc.poll() is None and s.proc.poll() is None


def test_failsafe_lands_in_place_and_stays_landed_after_a_restart(flight):
    s, c, gcs, procs, comp_port, tmp_path = flight
    _fly_to_target(gcs)
    _kill(c)
    _text(gcs, "Failsafe: offboard link lost", 3.0)
    start = _pos(gcs)
    worst = 0.0
    deadline = time.monotonic() + 15.0
    while True:
        m = gcs.wait(lambda m: m.get_type() in ("LOCAL_POSITION_NED", "STATUSTEXT"), 2.0, "telemetry")
        if m.get_type() == "LOCAL_POSITION_NED":
            worst = max(worst, math.hypot(m.x - start[0], m.y - start[1]))
        elif pid_str(m.text).startswith("Disarmed"):
            break
        assert time.monotonic() < deadline, "the failsafe never landed and disarmed"
    end = _pos(gcs)
    touchdown = math.hypot(end[0] - start[0], end[1] - start[1])
    print(f"LAND-FAILSAFE worst {worst:.3f} m, touch-down {touchdown:.3f} m from its start")
    # the stale last command (SIM_FS_TMO) may leave it moving: it brakes, then comes back
    assert worst < 0.2 and touchdown < 0.1, (worst, touchdown)
    assert abs(end[2]) < 0.05
    start_companion(procs, s.offboard[1], bind_port=comp_port, log_path=tmp_path / "companion-2.log")
    _text(gcs, "Failsafe cleared: stays landed", 15.0)
    time.sleep(2.0)
    hb = gcs.wait_type("HEARTBEAT", 2.0, lambda m: m.get_srcComponent() == 1)
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert abs(_pos(gcs)[2]) < 0.05


def test_kill_at_1p5_m_restart_after_1_s(flight):
    """Issue 9's Must show: companion SIGKILL in a real-time hover at 1.5 m; the failsafe starts
    within 0.6 s, horizontal drift stays within 0.2 m; a companion restarted 1 s after the kill
    has the vehicle back at the hover point, within 0.1 m, within 5 s of the restart (the
    failsafe holds it there for COM_FAIL_ACT_T = 3 s before landing; the new companion takes
    over about 1.3 s after its start)."""
    s, c, gcs, procs, comp_port, tmp_path = flight
    hover = (0.0, 0.0, -1.5)
    _fly_to(gcs, hover, 0.05, 10.0)
    time.sleep(1.0)
    start = _pos(gcs)
    t_kill = time.monotonic()
    _kill(c)
    _text(gcs, "Failsafe: offboard link lost", 3.0)
    t_fs = time.monotonic() - t_kill
    time.sleep(max(0.0, 1.0 - (time.monotonic() - t_kill)))
    t_restart = time.monotonic()
    start_companion(procs, s.offboard[1], bind_port=comp_port, log_path=tmp_path / "companion-2.log")
    worst = 0.0
    t_back = None
    deadline = time.monotonic() + 20.0
    resumed = None
    while time.monotonic() < deadline:
        m = gcs.wait(lambda m: m.get_type() in ("LOCAL_POSITION_NED", "STATUSTEXT"), 2.0, "telemetry")
        if m.get_type() == "STATUSTEXT":
            if pid_str(m.text).startswith("Failsafe cleared"):
                resumed = time.monotonic()
            continue
        worst = max(worst, math.hypot(m.x - start[0], m.y - start[1]))
        if resumed is not None and math.dist((m.x, m.y, m.z), hover) <= 0.1:
            t_back = time.monotonic() - t_restart
            break
    print(f"KILL-RESTART failsafe after {t_fs:.2f} s, drift {worst:.3f} m, the new companion "
          f"took over {None if resumed is None else round(resumed - t_restart, 2)} s after its "
          f"start, back within 0.1 m {t_back} s after its start")
    assert t_fs <= 0.6, t_fs                  # SIM_FS_TMO 0.5 s, checked every 20 ms
    assert worst <= 0.2, worst               # issue 9's bar
    assert t_back is not None and t_back <= 5.0, (t_back, resumed)
