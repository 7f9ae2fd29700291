"""End to end, lockstep: faults injected over the wire land on the scheduled control step, the
companion's estimate converges, and a MAVLink run reproduces ``simulate`` (docs/architecture.md, "One control period").

Flights are short (3.5-6 s of simulated time): a lockstep flight runs much faster than real time,
so process start-up dominates.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import re
import signal
import subprocess
import time

import numpy as np
import pytest

from e2e_helpers import (M, MavClient, ProcessGroup, free_udp_port, pid_str, read_log,
                         read_tlog, run_cli, start_companion, start_sitl, wait_sitl_heartbeat,
                         write_scenario)
from qafttc_mav.afttcs.controller import load_controller_config
from qafttc_mav.analysis.metrics import controller_metrics
from qafttc_mav.faults import Fault
from qafttc_mav.orchestration.driver import fly
from qafttc_mav.mavlink.link import TlogWriter
from qafttc_mav.params import load_vehicle_config
from qafttc_mav.scenario import load_scenario
from qafttc_mav.sim.simulate import simulate_run

DT_US = 20_000
FAULT_RE = re.compile(r"FAULT m(\d) LOE ([0-9.]+) t=([0-9.]+)")


@pytest.fixture(scope="module", autouse=True)
def warm_jit_cache(tmp_path_factory):
    """Fly 0.2 s in process first: numba compiles the plant and ATSKF kernels into its on-disk
    cache, so the first steps of the SITL and companion processes do not wait for a compile
    (a companion step slower than the SITL's 0.2 s resend timer duplicates commands, see
    test_paused_companion_gives_one_command_per_step)."""
    path = write_scenario(tmp_path_factory.mktemp("warm") / "warm.yaml", duration_s=0.2)
    simulate_run(load_scenario(path), load_vehicle_config(), load_controller_config(), "afttcs")


def _texts(msgs) -> list[str]:
    return [pid_str(m.text) for m in msgs if m.get_type() == "STATUSTEXT"]


def _loe_at(msgs, motor: int, t_ms: int) -> float:
    vals = [m.value for m in msgs if m.get_type() == "NAMED_VALUE_FLOAT" and
            pid_str(m.name) == f"LOE{motor}" and m.time_boot_ms == t_ms]
    assert vals, f"no NAMED_VALUE_FLOAT LOE{motor} with time_boot_ms {t_ms}"
    return vals[0]


def _flights(msgs) -> list[list]:
    """HIL_ACTUATOR_CONTROLS (time_usec, controls) per flight (a flight starts where time goes
    back)."""
    flights: list[list] = []
    last = None
    for m in msgs:
        if m.get_type() != "HIL_ACTUATOR_CONTROLS":
            continue
        if last is None or m.time_usec < last:
            flights.append([])
        flights[-1].append((m.time_usec, tuple(m.controls)))
        last = m.time_usec
    return flights


def _assert_one_command_per_step(flight, n_steps: int) -> None:
    """Exactly one command for every control step 0..n-1, in order (the SITL routes one answer
    per step to the GCS link even when it resent a state and the companion answered twice)."""
    times = [t for t, _ in flight]
    assert times == [k * DT_US for k in range(n_steps)], "not exactly one command per control step"


# ------------------------------------------------------------------ by hand
@pytest.fixture
def lockstep_pair(tmp_path):
    """SITL (--lockstep --hold-start, seed 5) + companion; the test client is the driver."""
    procs = ProcessGroup()
    drv = MavClient()
    try:
        scenario = write_scenario(tmp_path / "hand.yaml", duration_s=6.0)
        comp_port = free_udp_port()
        s = start_sitl(procs, drv.port, offboard_remote_port=comp_port,
                       args=("--lockstep", "--hold-start", "--seed", 5, "--scenario", scenario),
                       log_path=tmp_path / "sitl.log")
        c = start_companion(procs, s.offboard[1], bind_port=comp_port,
                            log_path=tmp_path / "companion.log")
        drv.remote = s.gcs
        wait_sitl_heartbeat(drv, s.proc)
        # the companion must be listening before the clock is released (a lost first state
        # would be resent and its command duplicated, see
        # test_paused_companion_gives_one_command_per_step)
        drv.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191, 20.0,
                 "the companion's HEARTBEAT routed through the SITL")
        yield s, c, drv, scenario
    finally:
        procs.stop()
        drv.close()


def _hold(drv: MavClient, t: float, timeout: float = 20.0):
    """MAV_CMD_USER_1: IN_PROGRESS at once, ACCEPTED when the SITL stands before step t."""
    drv.send(drv.tx.command_long_encode(1, 1, M.MAV_CMD_USER_1, 0, t, 0, 0, 0, 0, 0, 0))
    first = drv.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_USER_1,
                     5.0, f"COMMAND_ACK IN_PROGRESS for the hold at {t}")
    if first.result == M.MAV_RESULT_IN_PROGRESS:
        final = drv.wait(lambda m: m.get_type() == "COMMAND_ACK" and
                         m.command == M.MAV_CMD_USER_1 and m.result != M.MAV_RESULT_IN_PROGRESS,
                         timeout, f"COMMAND_ACK ACCEPTED for the hold at {t}")
    else:
        final = first
    return first, final


def test_lockstep_fault_by_hand_lands_on_schedule_and_matches_simulate(lockstep_pair):
    s, c, drv, scenario = lockstep_pair
    first, final = _hold(drv, 0.0)
    assert final.result == M.MAV_RESULT_ACCEPTED
    # the reference, as the driver sends it (position and yaw, NED), to the companion
    mask = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
            M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
            M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
            M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
    drv.send(drv.tx.set_position_target_local_ned_encode(0, 1, 191, M.MAV_FRAME_LOCAL_NED, mask,
                                                         0.0, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0.0, 0))
    start = len(drv.log)
    first, final = _hold(drv, 1.0)
    assert first.result == M.MAV_RESULT_IN_PROGRESS
    assert final.result == M.MAV_RESULT_ACCEPTED and final.progress == 100
    # held: the clock stands before t = 1.0
    drv.drain(0.3)
    tb = [m.time_boot_ms for _, m in drv.log[start:] if m.get_type() == "LOCAL_POSITION_NED"]
    assert tb and max(tb) < 1000, f"the SITL ran past its hold: {tb[-3:]}"
    # a fault sent while held takes effect on exactly the step at t = 1.0
    drv.param_set("SIM_MOT2_LOE", 0.3)
    echo = drv.wait_type("PARAM_VALUE", 5.0, lambda m: pid_str(m.param_id) == "SIM_MOT2_LOE")
    assert echo.param_value == pytest.approx(0.3, abs=1e-6)
    text = drv.wait_seen(lambda m: m.get_type() == "STATUSTEXT" and "FAULT" in pid_str(m.text),
                         5.0, "STATUSTEXT FAULT", since=start)
    mt = FAULT_RE.match(pid_str(text.text))
    assert mt, pid_str(text.text)
    assert (int(mt.group(1)), float(mt.group(2)), float(mt.group(3))) == (2, 0.3, 1.0)
    first, final = _hold(drv, 3.5)
    assert final.result == M.MAV_RESULT_ACCEPTED
    msgs = [m for _, m in drv.log[start:]]
    # the companion's estimate, routed through the SITL, converged 2 s after onset
    assert _loe_at(msgs, 2, 3000) == pytest.approx(0.3, abs=0.05)
    for other in (1, 3, 4):
        assert abs(_loe_at(msgs, other, 3000)) < 0.05
    assert any(t.startswith("FDD: motor 2") for t in _texts(msgs)), _texts(msgs)
    hb = drv.wait_type("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1)
    assert hb.system_status == M.MAV_STATE_CRITICAL      # a fault is active
    # the fault clears at 3.5 s: the estimate follows and the companion says so
    drv.param_set("SIM_MOT2_LOE", 0.0)
    drv.wait_type("PARAM_VALUE", 5.0, lambda m: pid_str(m.param_id) == "SIM_MOT2_LOE")
    assert _hold(drv, 6.0)[1].result == M.MAV_RESULT_ACCEPTED
    msgs = [m for _, m in drv.log[start:]]
    assert "FAULT m2 LOE 0.000 t=3.500" in _texts(msgs)
    assert abs(_loe_at(msgs, 2, 5500)) < 0.05
    assert any(t.startswith("FDD: motor 2") and "clear" in t for t in _texts(msgs)), _texts(msgs)
    hb = drv.wait_type("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1)
    assert hb.system_status == M.MAV_STATE_ACTIVE
    # one command per step, armed, lockstep flag set
    flights = _flights([m for _, m in drv.log])
    assert len(flights) == 1
    _assert_one_command_per_step(flights[0], 300)
    for m in (m for _, m in drv.log if m.get_type() == "HIL_ACTUATOR_CONTROLS"):
        assert m.mode & M.MAV_MODE_FLAG_SAFETY_ARMED and m.flags & 1
        assert all(0.0 <= u <= 1.0 for u in m.controls[:4])
    # the same flight in one process, same seed: the SITL and companion reproduce it
    sc = dataclasses.replace(load_scenario(scenario),
                             faults=(Fault(1.0, 2, 0.3), Fault(3.5, 2, 0.0)))
    ref = simulate_run(sc, load_vehicle_config(), load_controller_config(), "afttcs", seed=5)
    for m in msgs:
        if m.get_type() == "LOCAL_POSITION_NED":
            k = m.time_boot_ms // 20
            assert (m.x, -m.y, -m.z) == pytest.approx(tuple(ref.x[k, [0, 2, 4]]), abs=1e-4), \
                f"position at t={m.time_boot_ms} ms differs from simulate"
    for t_ms in (3000, 5500):
        assert _loe_at(msgs, 2, t_ms) == pytest.approx(ref.gamma_hat[t_ms // 20, 1], abs=1e-4)
    assert s.proc.poll() is None and c.proc.poll() is None


# ------------------------------------------------------------------ the driver
def test_fly_fault_over_the_wire(tmp_path):
    path = write_scenario(tmp_path / "fault.yaml", duration_s=6.0, steps=[{"t_s": 1.0, "z": 1.3}],
                          faults=[{"t_s": 2.5, "motor": 3, "loe": 0.25}])
    sc = load_scenario(path)
    tlog = TlogWriter(tmp_path / "telemetry.tlog")
    t0 = time.monotonic()
    try:
        run = fly(sc, path, "afttcs", seed=0, tlog=tlog, log_dir=tmp_path)
    finally:
        tlog.close()
    assert time.monotonic() - t0 < 60
    assert not run.crashed
    assert run.fault_onsets == [(2.5, 3, 0.25)]
    msgs = read_tlog(tmp_path / "telemetry.tlog")
    onsets = [FAULT_RE.match(t) for t in _texts(msgs)]
    onsets = [(int(o.group(1)), float(o.group(2)), float(o.group(3))) for o in onsets if o]
    assert onsets == [(3, 0.25, 2.5)], _texts(msgs)
    assert _loe_at(msgs, 3, 4500) == pytest.approx(0.25, abs=0.05)
    # the estimate was near zero before the fault and on the healthy motors
    assert abs(_loe_at(msgs, 3, 2400)) < 0.05
    for other in (1, 2, 4):
        assert abs(_loe_at(msgs, other, 4500)) < 0.05
    flights = _flights(msgs)
    assert len(flights) == 1
    _assert_one_command_per_step(flights[0], 300)
    assert np.all(np.isfinite(run.x[:, :12])) and np.all(np.isfinite(run.u))


def test_run_cli_artefacts_match_simulate(tmp_path):
    path = write_scenario(tmp_path / "cli.yaml", duration_s=6.0, name="clirun",
                          steps=[{"t_s": 1.0, "z": 1.4}, {"t_s": 4.0, "x": 0.3, "y": 0.2}],
                          faults=[{"t_s": 2.0, "motor": 1, "loe": 0.3}])
    out = tmp_path / "out"
    r = run_cli(["run", path, "--controller", "afttcs", "--out", out, "--seed", 2], timeout=150)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    for name in ("telemetry-afttcs.tlog", "telemetry-afttcs-twin.tlog", "metrics.json",
                 "timeseries.csv"):
        assert (out / name).stat().st_size > 0, name
    assert list((out / "plots").glob("*.png"))
    got = json.loads((out / "metrics.json").read_text())
    assert got["scenario"] == "clirun" and got["seed"] == 2
    mav = got["controllers"]["afttcs"]
    sc = load_scenario(path)
    ref = controller_metrics(simulate_run(sc, load_vehicle_config(), load_controller_config(),
                                          "afttcs", seed=2), None)
    assert mav["crashed"] is False
    for axis, v in ref["rms_error_m"].items():
        assert mav["rms_error_m"][axis] == pytest.approx(v, rel=0.05), axis
    assert len(mav["faults"]) == 1
    f_mav, f_ref = mav["faults"][0], ref["faults"][0]
    assert (f_mav["t_s"], f_mav["motor"], f_mav["loe"]) == (2.0, 1, 0.3)
    assert f_mav["estimate_abs_error"]["after_2s"] == pytest.approx(
        f_ref["estimate_abs_error"]["after_2s"], abs=0.005)
    assert f_mav["peak_deviation_m"]["z"] is not None     # the fault-free twin was flown
    # one tlog per flight (the flight and its fault-free twin), pymavlink-readable, each with
    # exactly one command per step
    for name in ("telemetry-afttcs.tlog", "telemetry-afttcs-twin.tlog"):
        flights = _flights(read_tlog(out / name))
        assert len(flights) == 1, name
        _assert_one_command_per_step(flights[0], 300)
    assert not (out / "telemetry.tlog").exists()
    msgs = read_tlog(out / "telemetry-afttcs.tlog")
    # frames end to end: model x north, y west, z up -> NED x north, y east, z down
    lp = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    end = [m for m in lp if m.time_boot_ms == 5900][0]            # the flight's last samples
    assert end.x > 0.15 and end.y < -0.1 and end.z < -1.3, (end.x, end.y, end.z)
    counts = collections.Counter(m.get_type() for m in msgs)
    for mtype in ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "NAMED_VALUE_FLOAT", "STATUSTEXT"):
        assert counts[mtype] > 0, mtype


# ------------------------------------------------------------------ known bugs
def test_off_grid_event_times_match_simulate(tmp_path):
    path = write_scenario(tmp_path / "offgrid.yaml", duration_s=5.0,
                          steps=[{"t_s": 1.01, "z": 1.5}],
                          faults=[{"t_s": 3.53, "motor": 2, "loe": 0.3}])
    sc = load_scenario(path)
    run = fly(sc, path, "afttcs")
    ref = simulate_run(sc, load_vehicle_config(), load_controller_config(), "afttcs")
    assert [o[0] for o in run.fault_onsets] == pytest.approx([o[0] for o in ref.fault_onsets])
    rms = controller_metrics(run, None)["rms_error_m"]
    rms_ref = controller_metrics(ref, None)["rms_error_m"]
    assert rms["z"] == pytest.approx(rms_ref["z"], rel=0.05)


def test_resent_state_is_the_same_state(tmp_path):
    """An unanswered state is sent again unchanged (a fresh noisy measurement would shift the
    noise sequence, and the run would no longer reproduce ``simulate`` with the same seed)."""
    procs = ProcessGroup()
    gcs = MavClient()
    fake = MavClient(sysid=1, compid=191)       # plays the companion but never answers
    try:
        s = start_sitl(procs, gcs.port, offboard_remote_port=fake.port, args=("--lockstep",),
                       log_path=tmp_path / "sitl.log")
        odo = []
        deadline = time.monotonic() + 20.0
        while len(odo) < 2 and time.monotonic() < deadline:
            odo += [m for m in fake.recv(0.2) if m.get_type() == "ODOMETRY"]
            assert s.proc.poll() is None
        assert len(odo) >= 2, "the SITL did not resend an unanswered state"
        a, b = odo[0], odo[1]
        assert a.time_usec == b.time_usec == 0
        fields = ("x", "y", "z", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed")
        assert [getattr(b, f) for f in fields] == [getattr(a, f) for f in fields]
        assert list(b.q) == list(a.q)
    finally:
        procs.stop()
        gcs.close()
        fake.close()


def test_paused_companion_gives_one_command_per_step(lockstep_pair):
    s, c, drv, _ = lockstep_pair
    assert _hold(drv, 0.5)[1].result == M.MAV_RESULT_ACCEPTED
    start = len(drv.log)
    os.kill(c.proc.pid, signal.SIGSTOP)          # a companion step that takes 0.7 s
    try:
        drv.send(drv.tx.command_long_encode(1, 1, M.MAV_CMD_USER_1, 0, 1.0, 0, 0, 0, 0, 0, 0))
        drv.drain(0.7)
    finally:
        os.kill(c.proc.pid, signal.SIGCONT)
    drv.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_USER_1 and
             m.result == M.MAV_RESULT_ACCEPTED, 20.0, "the hold at 1.0 s")
    hil = [m.time_usec for _, m in drv.log[start:] if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    assert sorted(set(hil)) == [k * DT_US for k in range(25, 50)], "the flight did not go on"
    dup = {t: n for t, n in collections.Counter(hil).items() if n > 1}
    assert not dup, f"several commands for one step (time_usec: copies): {dup}"


def test_lockstep_ends_with_a_clear_error_when_commands_stop(tmp_path):
    """A command that never comes ends the run after the lockstep timeout (10 s), never a hang."""
    procs = ProcessGroup()
    gcs = MavClient()
    fake = MavClient(sysid=1, compid=191)
    log = tmp_path / "sitl.log"
    try:
        s = start_sitl(procs, gcs.port, offboard_remote_port=fake.port, args=("--lockstep",),
                       log_path=log)
        fake.remote = s.offboard
        answered = 0
        deadline = time.monotonic() + 20.0
        while answered < 10 and time.monotonic() < deadline:
            for m in fake.recv(0.2):
                if m.get_type() == "ODOMETRY" and m.time_usec == answered * DT_US:
                    fake.send(fake.tx.hil_actuator_controls_encode(
                        m.time_usec, [0.4768] * 4 + [0.0] * 12, M.MAV_MODE_FLAG_SAFETY_ARMED, 1))
                    answered += 1
        assert answered == 10, "the SITL did not step in lockstep with the answers"
        t_stop = time.monotonic()
        try:
            rc = s.proc.wait(30.0)
        except subprocess.TimeoutExpired:
            pytest.fail("the SITL hung after the commands stopped")
        waited = time.monotonic() - t_stop
        assert rc != 0
        assert 5.0 < waited < 25.0, f"gave up after {waited:.1f} s"
        text = read_log(log)
        assert "Traceback" not in text, text[-2000:]
        assert "lockstep" in text and "t=0.200" in text, text[-2000:]
    finally:
        procs.stop()
        gcs.close()
        fake.close()
