"""End to end with the real MAVProxy (``mavproxy.py``, driven headless under tmux) against
``qafttc-mav sitl`` + ``qafttc-mav companion`` in real time over UDP on 127.0.0.1.

One flight (module fixture) does every step in order, the way an operator types them:

    arm throttle / takeoff 1.5 / wp load FILE / wp list / mode GUIDED / mode LOITER /
    mode AUTO (a speed change, a DO_JUMP loop, a yaw and a loiter; the mission ends with RTL:
    lands, disarms) / arm throttle / takeoff 1.5 /
    long INJECT_FAILURE 101 1 0 (every motor off: it crashes) / arm throttle (denied) /
    reboot / arm throttle / takeoff 1.5 / reboot (denied: flying) / param set SIM_MOT2_LOE 0.45 /
    mode LAND / arm throttle (denied: the fault injected on the ground)

MAVProxy runs in a tmux session on a private tmux server (``tmux -S`` socket in tmp_path); its stdout goes through
``tee`` into a file in tmp_path, which is what the tests read (the typed commands are echoed by the
terminal only, so they are not in that file). Its state, logs and HOME are in tmp_path.

An independent pymavlink observer on the SITL's GCS link (it sends a HEARTBEAT every second, so
the SITL streams to it too) checks that the vehicle really did what MAVProxy's output claims.

Each test checks one claim of one step. A step that fails stops the flight: later steps' tests
then fail naming that step. Every wait has a deadline; MAVProxy, tmux and both processes are
always stopped.
"""

from __future__ import annotations

import math
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytest.importorskip("MAVProxy")
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
TMUX = shutil.which("tmux")
if not MAVPROXY.exists() or TMUX is None:
    pytest.skip("needs mavproxy.py next to the interpreter and tmux", allow_module_level=True)

from e2e_helpers import (COMPANION_COMPID, LOCAL, PY, SITL_COMPID, SITL_SYSID,  # noqa: E402
                         M, MavClient, ProcessGroup, free_udp_port, pid_str, read_log)

HOME_LAT, HOME_LON, HOME_ALT = 45.4972, -73.5789, 30.0
M_PER_DEG_LAT = 6371000.0 * math.pi / 180.0
DLAT = 1.0 / M_PER_DEG_LAT                                       # 1 m north
DLON = 1.0 / (M_PER_DEG_LAT * math.cos(math.radians(HOME_LAT)))  # 1 m east
# The mission's NAV_WAYPOINTs and its NAV_LOITER_TIME, as (north, east) metres from home.
WAYPOINTS_NE = {2: (1.0, 0.0), 4: (1.0, 1.0), 5: (1.0, 0.0), 8: (1.0, 0.0)}
SPEED = 0.5                 # DO_CHANGE_SPEED (seq 3): the legs after the first waypoint
JUMP_TO, REPEATS = 4, 2     # DO_JUMP (seq 6): the 4 -> 5 loop flown 1 + 2 times
YAW_DEG = 45.0              # CONDITION_YAW (seq 7)
LOITER_S = 1.0              # NAV_LOITER_TIME (seq 8)
N_ITEMS = 10

# PX4 custom_mode main/sub modes that the vehicle reports in HEARTBEAT.
PX4_OFFBOARD = (6, 0)
PX4_AUTO_LOITER = (4, 3)
PX4_AUTO_MISSION = (4, 4)

MAV_STATE_WAIT_S = 15.0


# ------------------------------------------------------------------------------ helpers
def px4_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def armed(hb) -> bool:
    return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def from_vehicle(m) -> bool:
    return m.get_srcSystem() == SITL_SYSID and m.get_srcComponent() == SITL_COMPID


def mission_text() -> str:
    """QGC WPL 110: home, NAV_TAKEOFF 1.5 m, a waypoint 1 m north at the default speed,
    DO_CHANGE_SPEED 0.5 m/s, two waypoints 1 m apart, DO_JUMP back to the first of them with 2
    repeats, CONDITION_YAW 45 deg, NAV_LOITER_TIME 1 s where the loop ends, RTL."""
    def at(seq, cmd, p=(0, 0, 0, 0)):
        n, e = WAYPOINTS_NE[seq]
        return (seq, 0, 3, cmd, *p, HOME_LAT + n * DLAT, HOME_LON + e * DLON, 1.5, 1)

    def do(seq, cmd, p):
        return (seq, 0, 2, cmd, *p, 0.0, 0.0, 0.0, 1)

    rows = [(0, 1, 0, 16, 0, 0, 0, 0, HOME_LAT, HOME_LON, HOME_ALT, 1),
            (1, 0, 3, 22, 0, 0, 0, 0, 0.0, 0.0, 1.5, 1),
            at(2, 16, (0, 0.3, 0, 0)),
            do(3, 178, (1, SPEED, -1, 0)),
            at(4, 16, (0, 0.3, 0, 0)),
            at(5, 16, (0, 0.3, 0, 0)),
            do(6, 177, (JUMP_TO, REPEATS, 0, 0)),
            do(7, 115, (YAW_DEG, 0, 1, 0)),
            at(8, 19, (LOITER_S, 0, 0, 0)),
            (9, 0, 3, 20, 0, 0, 0, 0, 0.0, 0.0, 0.0, 1)]
    assert len(rows) == N_ITEMS
    lines = ["QGC WPL 110"]
    for r in rows:
        lines.append("\t".join([*(str(x) for x in r[:4]), *(f"{x:g}" for x in r[4:8]),
                                f"{r[8]:.8f}", f"{r[9]:.8f}", f"{r[10]:g}", str(r[11])]))
    return "\n".join(lines) + "\n"


class Observer:
    """pymavlink on the SITL's GCS link, in a thread: a HEARTBEAT every second, and every message
    received kept (``client.log``: (monotonic time, msg))."""

    def __init__(self, sitl_gcs: tuple[str, int]):
        self.client = MavClient(remote=sitl_gcs, sysid=254, compid=190)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="observer", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                try:
                    self.client.send(self.client.tx.heartbeat_encode(
                        M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE))
                except OSError:
                    pass
                next_hb = now + 1.0
            try:
                self.client.recv(0.1)
            except (OSError, ValueError):
                time.sleep(0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.client.close()

    def now(self) -> float:
        return time.monotonic()

    def since(self, t0: float, mtype: str | None = None) -> list:
        return [(t, m) for t, m in list(self.client.log)
                if t >= t0 and (mtype is None or m.get_type() == mtype)]

    def wait(self, pred, timeout: float, what: str, t0: float, mtype: str | None = None):
        """The first (time, msg) received at or after ``t0`` for which ``pred`` holds."""
        deadline = time.monotonic() + timeout
        while True:
            for t, m in self.since(t0, mtype):
                if pred(m):
                    return t, m
            if time.monotonic() > deadline:
                raise AssertionError(f"observer: timed out after {timeout:g} s waiting for {what}"
                                     f"; vehicle STATUSTEXTs since then: {self.texts(t0)}")
            time.sleep(0.05)

    def texts(self, t0: float) -> list[str]:
        return [pid_str(m.text) for _, m in self.since(t0, "STATUSTEXT") if from_vehicle(m)]

    def wait_text(self, prefix: str, timeout: float, t0: float) -> tuple[float, str]:
        t, m = self.wait(lambda m: from_vehicle(m) and pid_str(m.text).startswith(prefix),
                         timeout, f"STATUSTEXT {prefix!r}", t0, "STATUSTEXT")
        return t, pid_str(m.text)

    def heartbeat(self, pred, timeout: float, what: str, t0: float):
        return self.wait(lambda m: from_vehicle(m) and pred(m), timeout, what, t0, "HEARTBEAT")

    def position(self, pred, timeout: float, what: str, t0: float):
        return self.wait(lambda m: from_vehicle(m) and pred(m), timeout, what, t0,
                         "LOCAL_POSITION_NED")

    def last_position_before(self, t_end: float):
        best = None
        for t, m in self.since(0.0, "LOCAL_POSITION_NED"):
            if t <= t_end and from_vehicle(m):
                best = m
        return best


class MavProxy:
    """mavproxy.py in a detached tmux session on a private tmux server; stdout tee'd to a file."""

    def __init__(self, workdir: Path, master_port: int):
        self.workdir = workdir
        self.out_path = workdir / "mavproxy.out"
        self.pid_path = workdir / "mavproxy.pid"
        self.state = workdir / "state"
        self.state.mkdir()
        # A private tmux server whose socket lives in tmp_path (or /tmp if that path is too long
        # for a unix socket); stop() kills that server and removes the socket.
        sock = workdir / "tmux.sock"
        if len(str(sock)) > 100:
            sock = Path(tempfile.gettempdir()) / f"qafttc-e2e-tmux-{os.getpid()}-{master_port}"
        self.socket_path = sock
        self.session = "mavproxy"
        inner = (f"echo $$ > {shlex.quote(str(self.pid_path))}; exec env "
                 f"HOME={shlex.quote(str(workdir))} PYTHONUNBUFFERED=1 "
                 f"{shlex.quote(str(MAVPROXY))} --master=udpin:{LOCAL}:{master_port} "
                 f"--state-basedir={shlex.quote(str(self.state))} "
                 f"--logfile={shlex.quote(str(self.state / 'mav.tlog'))}")
        self.shell_cmd = (f"cd {shlex.quote(str(workdir))} && sh -c {shlex.quote(inner)} 2>&1 "
                          f"| tee {shlex.quote(str(self.out_path))}")
        self.started = False

    def tmux(self, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        return subprocess.run([TMUX, "-S", str(self.socket_path), *args], capture_output=True,
                              text=True, timeout=10.0, check=check, stdin=subprocess.DEVNULL)

    def start(self) -> None:
        self.tmux("new-session", "-d", "-s", self.session, "-x", "200", "-y", "50",
                  self.shell_cmd)
        self.started = True

    def pid(self) -> int | None:
        try:
            return int(self.pid_path.read_text().strip())
        except (OSError, ValueError):
            return None

    def alive(self) -> bool:
        pid = self.pid()
        if pid is None:
            return self.started
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    def output(self) -> str:
        try:
            return self.out_path.read_text(errors="replace")
        except OSError:
            return ""

    def mark(self) -> int:
        return len(self.output())

    def send(self, line: str) -> int:
        """Type ``line`` + Enter; returns the output offset from before it was typed."""
        if not self.alive():
            raise AssertionError(f"MAVProxy is not running; its output:\n{self.tail()}")
        offset = self.mark()
        self.tmux("send-keys", "-t", self.session, "-l", line)
        self.tmux("send-keys", "-t", self.session, "Enter")
        return offset

    def wait(self, pattern: str, timeout: float, since: int, what: str | None = None) -> str:
        """The first output line after offset ``since`` that matches the regex ``pattern``."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            for line in self.output()[since:].splitlines():
                if rx.search(line):
                    return line
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"MAVProxy printed no line matching {pattern!r} ({what or 'output'}) within "
                    f"{timeout:g} s; its output since then:\n{self.output()[since:][-3000:]}")
            if not self.alive():
                raise AssertionError(f"MAVProxy exited; its output:\n{self.tail()}")
            time.sleep(0.05)

    def tail(self, n: int = 3000) -> str:
        return self.output()[-n:]

    def stop(self) -> None:
        if not self.started:
            return
        self.tmux("kill-server", check=False)         # SIGHUP to the pane's processes
        self.socket_path.unlink(missing_ok=True)
        pid = self.pid()
        if pid is None:
            return
        for sig in (None, signal.SIGTERM, signal.SIGKILL):
            if sig is not None:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    return
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                if not self.alive():
                    return
                time.sleep(0.05)


# ------------------------------------------------------------------------------ the flight
class StepResults:
    """The evidence of a flight run step by step (``results``, ``failed``: see run_steps)."""

    def step(self, name: str) -> dict:
        """The evidence a step recorded; fails the test when the step failed or never ran."""
        if name in self.results:
            return self.results[name]
        if self.failed and self.failed[0] == name:
            pytest.fail(f"step {name!r} failed: {self.failed[1]}", pytrace=False)
        why = f"step {self.failed[0]!r} failed before it" if self.failed else "not run"
        pytest.fail(f"step {name!r} did not run: {why}", pytrace=False)


@dataclass
class Flight(StepResults):
    mavproxy: MavProxy
    observer: Observer
    mission_path: Path
    results: dict = field(default_factory=dict)      # step -> evidence dict
    failed: tuple[str, str] | None = None            # (step, error)
    wall_s: float = 0.0


def _arm(f: Flight) -> dict:
    mp, ob = f.mavproxy, f.observer
    t0 = ob.now()
    off = mp.send("arm throttle")
    ack = mp.wait(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: \w+", 8.0, off, "arm ACK")
    assert "ACCEPTED" in ack, f"MAVProxy: {ack!r}"
    _, hb = ob.heartbeat(armed, 5.0, "an armed HEARTBEAT", t0)
    return {"ack": ack, "armed_hb": hb}


def _takeoff(f: Flight) -> dict:
    mp, ob = f.mavproxy, f.observer
    t0 = ob.now()
    off = mp.send("takeoff 1.5")
    ack = mp.wait(r"Got COMMAND_ACK: NAV_TAKEOFF: \w+", 8.0, off, "takeoff ACK")
    assert "ACCEPTED" in ack, f"MAVProxy: {ack!r}"
    t_up, pos = ob.position(lambda m: m.z <= -1.4, 10.0, "LOCAL_POSITION_NED z <= -1.4", t0)
    ob.wait_text("Mode HOLD", 10.0, t0)
    return {"ack": ack, "climb_s": t_up - t0, "z": pos.z}


def _wp_load(f: Flight) -> dict:
    mp, ob = f.mavproxy, f.observer
    t0 = ob.now()
    off = mp.send(f"wp load {f.mission_path}")
    sent = mp.wait(r"Sent all \d+ waypoints", 10.0, off, "wp load")
    ack = mp.wait(r"Got MISSION_ACK: TYPE_MISSION: \w+", 10.0, off, "MISSION_ACK")
    _, text = ob.wait_text("Mission of", 5.0, t0)
    return {"sent": sent, "ack": ack, "vehicle_text": text}


ITEM_LINE = re.compile(r"^(?:.*> )?(\d+) (\d+) (-?\d+\.\d+) (-?\d+\.\d+) (-?\d+\.\d+) "
                       r"p1=(\S+) p2=(\S+) p3=(\S+) p4=(\S+) cur=\d auto=\d")


def _wp_list(f: Flight) -> dict:
    mp = f.mavproxy
    off = mp.send("wp list")
    req = mp.wait(r"Requesting \d+ waypoints", 10.0, off, "wp list request")
    saved = mp.wait(r"Saved \d+ waypoints", 15.0, off, "wp list result")
    items = [ITEM_LINE.match(line) for line in mp.output()[off:].splitlines()]
    items = [tuple(float(x) for x in m.groups()) for m in items if m]
    return {"requested": req, "saved": saved, "items": items}


def _mode(f: Flight, name: str, text: str, px4: tuple[int, int]) -> dict:
    mp, ob = f.mavproxy, f.observer
    t0 = ob.now()
    off = mp.send(f"mode {name}")
    ack = mp.wait(r"Got COMMAND_ACK: DO_SET_MODE: \w+", 8.0, off, f"mode {name} ACK")
    assert "ACCEPTED" in ack, f"MAVProxy: {ack!r}"
    t_text, vtext = ob.wait_text(text, 5.0, t0)
    _, hb = ob.heartbeat(lambda m: px4_mode(m.custom_mode) == px4, 5.0,
                         f"HEARTBEAT with PX4 mode {px4}", t0)
    return {"ack": ack, "vehicle_text": vtext, "hb_mode": px4_mode(hb.custom_mode),
            "t": t_text}


def _guided(f: Flight) -> dict:
    r = _mode(f, "GUIDED", "Mode GUIDED", PX4_OFFBOARD)
    time.sleep(1.0)
    r["pos"] = f.observer.last_position_before(time.monotonic())
    return r


def _loiter(f: Flight) -> dict:
    r = _mode(f, "LOITER", "Mode HOLD", PX4_AUTO_LOITER)
    time.sleep(1.5)                      # it holds: altitude stays near 1.5 m
    r["zs"] = [m.z for _, m in f.observer.since(r["t"], "LOCAL_POSITION_NED")
               if from_vehicle(m)]
    return r


def _auto(f: Flight) -> dict:
    ob = f.observer
    t0 = ob.now()
    r = _mode(f, "AUTO", "Mode MISSION", PX4_AUTO_MISSION)
    # The mission: takeoff (already up), a leg, the speed change, the 4 -> 5 loop three times,
    # the yaw, the loiter, RTL (lands, disarms).
    _, done = ob.wait_text("Disarmed", 60.0, t0)
    t_end = ob.now()
    reached = [(t, m.seq) for t, m in ob.since(t0, "MISSION_ITEM_REACHED") if from_vehicle(m)]
    at, yaw_at = {}, {}
    for t, seq in reached:
        p = ob.last_position_before(t)
        at.setdefault(seq, (p.x, p.y, p.z) if p else None)
        att = [m for tm, m in ob.since(t0, "ATTITUDE") if tm <= t and from_vehicle(m)]
        yaw_at.setdefault(seq, math.degrees(att[-1].yaw) if att else None)
    t_of = dict((seq, t) for t, seq in reversed(reached))           # the first time each
    speeds = [(t, math.hypot(m.vx, m.vy)) for t, m in ob.since(t0, "LOCAL_POSITION_NED")
              if from_vehicle(m)]
    t_change = t_of.get(3, t_end)
    current = [m for _, m in ob.since(t0, "MISSION_CURRENT") if from_vehicle(m)]
    # at the loiter point (within NAV_ACC_RAD, 0.2 m): its hold starts
    t_arrive = next((t for t, m in ob.since(t_of.get(7, t_end), "LOCAL_POSITION_NED")
                     if from_vehicle(m) and math.hypot(m.x - WAYPOINTS_NE[8][0],
                                                       m.y - WAYPOINTS_NE[8][1]) < 0.2),
                    None) if 8 in t_of else None
    r.update(reached=[s for _, s in reached], at=at, yaw_at=yaw_at, end_text=done,
             texts=ob.texts(t0), duration_s=t_end - t0,
             peak_before=max((v for t, v in speeds if t < t_change), default=0.0),
             peak_after=max((v for t, v in speeds if t_change + 0.5 < t < t_of.get(8, t_end)),
                            default=0.0),
             loiter_s=t_of[8] - t_arrive if t_arrive is not None else None,
             last_current=(current[-1].seq, current[-1].mission_state) if current else None)
    return r


def _crash(f: Flight) -> dict:
    """Up again, past 0.8 m, then every motor off (MAV_CMD_INJECT_FAILURE, motors, OFF, all):
    it falls and touches down far above the crash speed; arming is refused after it."""
    mp, ob = f.mavproxy, f.observer
    arm = _arm(f)
    t0 = ob.now()
    off = mp.send("takeoff 1.5")
    ack = mp.wait(r"Got COMMAND_ACK: NAV_TAKEOFF: \w+", 8.0, off, "takeoff ACK")
    assert "ACCEPTED" in ack, f"MAVProxy: {ack!r}"
    ob.position(lambda m: m.z <= -0.8, 10.0, "LOCAL_POSITION_NED z <= -0.8", t0)
    off = mp.send(f"long INJECT_FAILURE {M.FAILURE_UNIT_SYSTEM_MOTOR} {M.FAILURE_TYPE_OFF} 0")
    inject = mp.wait(r"Got COMMAND_ACK: INJECT_FAILURE: \w+", 8.0, off, "INJECT_FAILURE ACK")
    _, crash = ob.wait_text("CRASH", 5.0, t0)
    ob.heartbeat(lambda m: not armed(m), 5.0, "a disarmed HEARTBEAT after the crash", t0)
    t1 = ob.now()
    off = mp.send("arm throttle")
    refused = mp.wait(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: \w+", 8.0, off, "arm ACK")
    _, why = ob.wait_text("Arming denied", 5.0, t1)
    return {"arm": arm, "inject_ack": inject, "crash_text": crash, "rearm_ack": refused,
            "rearm_text": why}


def _reboot(f: Flight) -> dict:
    """MAVProxy's `reboot` (PREFLIGHT_REBOOT_SHUTDOWN, param1 = 1) on the crashed vehicle: the
    vehicle answers ACCEPTED, restarts (time_boot_ms from 0, upright on the ground, faults
    cleared) and is armable again once the companion answers."""
    mp, ob = f.mavproxy, f.observer
    t0 = ob.now()
    t_cmd = time.monotonic()
    off = mp.send("reboot")
    ack = mp.wait(r"Got COMMAND_ACK: PREFLIGHT_REBOOT_SHUTDOWN: \w+", 8.0, off, "reboot ACK")
    _, text = ob.wait_text("Rebooted", 5.0, t0)
    _, hb = ob.heartbeat(lambda m: m.system_status == M.MAV_STATE_STANDBY, 5.0,
                         "a STANDBY HEARTBEAT after the reboot", t0)
    _, att = ob.wait(lambda m: from_vehicle(m) and m.time_boot_ms < 2000, 5.0,
                     "ATTITUDE with time_boot_ms < 2 s", t0, "ATTITUDE")
    _, ss = ob.wait(lambda m: from_vehicle(m) and
                    m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK, 5.0,
                    "SYS_STATUS with the pre-arm checks passing", t0, "SYS_STATUS")
    return {"ack": ack, "text": text, "hb_status": hb.system_status, "boot_ms": att.time_boot_ms,
            "tilt": max(abs(att.roll), abs(att.pitch)), "ready_s": time.monotonic() - t_cmd}


def _reboot_in_flight(f: Flight) -> dict:
    """`reboot` while flying: DENIED with the reason; the vehicle flies on (it holds)."""
    mp, ob = f.mavproxy, f.observer
    t0 = ob.now()
    off = mp.send("reboot")
    ack = mp.wait(r"Got COMMAND_ACK: PREFLIGHT_REBOOT_SHUTDOWN: \w+", 8.0, off, "reboot ACK")
    _, why = ob.wait_text("Reboot denied", 5.0, t0)
    time.sleep(0.5)
    zs = [m.z for _, m in ob.since(t0, "LOCAL_POSITION_NED") if from_vehicle(m)]
    return {"ack": ack, "text": why, "zs": zs}


def _rearm_takeoff(f: Flight) -> dict:
    a = _arm(f)
    t = _takeoff(f)
    return {"arm": a, "takeoff": t}


def _fdd(f: Flight) -> dict:
    mp, ob = f.mavproxy, f.observer
    # MAVProxy's `param set` refuses a name it has not fetched yet ("Unable to find parameter"):
    # its parameter download (MAVLink FTP first, then PARAM_REQUEST_LIST) must be complete.
    mp.wait(r"Received \d+ parameters", 30.0, 0, "MAVProxy's parameter download")
    time.sleep(1.0)                      # hover a moment in HOLD first
    t0 = ob.now()
    t_cmd = time.monotonic()
    off = mp.send("param set SIM_MOT2_LOE 0.45")
    line = mp.wait(r"FDD: motor 2", 5.0, off, "FDD detection")
    latency = time.monotonic() - t_cmd
    fault = ob.wait_text("FAULT m2", 2.0, t0)[1]     # the SITL really injected it
    return {"line": line, "latency_s": latency, "vehicle_fault_text": fault,
            "observer_fdd": [s for s in ob.texts(t0) if s.startswith("FDD")]}


def _land(f: Flight) -> dict:
    mp, ob = f.mavproxy, f.observer
    t0 = ob.now()
    off = mp.send("mode LAND")
    ack = mp.wait(r"Got COMMAND_ACK: DO_SET_MODE: \w+", 8.0, off, "mode LAND ACK")
    assert "ACCEPTED" in ack, f"MAVProxy: {ack!r}"
    t_gnd, _ = ob.wait(lambda m: from_vehicle(m) and m.landed_state == M.MAV_LANDED_STATE_ON_GROUND,
                       20.0, "EXTENDED_SYS_STATE landed_state ON_GROUND", t0,
                       "EXTENDED_SYS_STATE")
    t_dis, _ = ob.heartbeat(lambda m: not armed(m), 10.0, "a disarmed HEARTBEAT", t0)
    disarmed_line = mp.wait(r"DISARMED", 5.0, off, "DISARMED")
    return {"ack": ack, "ground_s": t_gnd - t0, "disarm_s": t_dis - t0,
            "texts": ob.texts(t0), "mp_disarmed": disarmed_line}


def _arm_injected(f: Flight) -> dict:
    """On the ground again with SIM_MOT2_LOE still 0.45: arming is refused with the reason."""
    mp = f.mavproxy
    off = mp.send("arm throttle")
    ack = mp.wait(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: \w+", 8.0, off, "arm ACK")
    reason = mp.wait(r"Arming denied: .*", 5.0, off, "the refusal's reason")
    return {"ack": ack, "reason": reason}


STEPS = [("arm", _arm), ("takeoff", _takeoff), ("wp_load", _wp_load), ("wp_list", _wp_list),
         ("guided", _guided), ("loiter", _loiter), ("auto", _auto),
         ("crash", _crash), ("reboot", _reboot), ("rearm_takeoff", _rearm_takeoff),
         ("reboot_in_flight", _reboot_in_flight), ("fdd", _fdd), ("land", _land),
         ("arm_injected", _arm_injected)]


def run_steps(session, steps, mavproxy, observer, procs, sitl_log) -> None:
    """Wait for the vehicle and the companion in MAVProxy, then run the steps in order; the
    first failing step is recorded in ``session.failed`` (its tests report it), and the rest
    are skipped."""
    try:
        mavproxy.wait(r"Detected vehicle 1:1 ", 20.0, 0, "the vehicle")
        mavproxy.wait(rf"Detected vehicle 1:{COMPANION_COMPID} ", 20.0, 0, "the companion")
        observer.heartbeat(lambda m: True, 5.0, "the SITL's HEARTBEAT", 0.0)
        procs.check()
    except Exception as exc:  # noqa: BLE001
        session.failed = ("start", f"{exc}\nSITL log:\n{read_log(sitl_log)[-2000:]}")
    for name, fn in steps:
        if session.failed:
            break
        try:
            session.results[name] = fn(session)
            procs.check()
        except Exception as exc:  # noqa: BLE001 - recorded, reported by the step's tests
            session.failed = (name, f"{type(exc).__name__}: {exc}")


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    work = tmp_path_factory.mktemp("mavproxy")
    ports: set[int] = set()
    while len(ports) < 4:
        ports.add(free_udp_port())
    g, t, o, c = sorted(ports)
    mission = work / "mission.txt"
    mission.write_text(mission_text())
    procs = ProcessGroup()
    mavproxy = MavProxy(work, t)
    observer = Observer((LOCAL, g))
    t_start = time.monotonic()
    try:
        mavproxy.start()                               # listening on T before the SITL sends
        procs.start("sitl", PY + ["sitl", "--speed", "1", "--gcs-bind", f"{LOCAL}:{g}",
                                  "--gcs-remote", f"{LOCAL}:{t}", "--offboard-bind",
                                  f"{LOCAL}:{o}", "--offboard-remote", f"{LOCAL}:{c}"],
                    work / "sitl.log")
        procs.start("companion", PY + ["companion", "--bind", f"{LOCAL}:{c}",
                                       "--remote", f"{LOCAL}:{o}"], work / "companion.log")
        observer.start()
        f = Flight(mavproxy, observer, mission)
        run_steps(f, STEPS, mavproxy, observer, procs, work / "sitl.log")
        f.wall_s = time.monotonic() - t_start
        yield f
    finally:
        mavproxy.stop()
        procs.stop()
        observer.close()


# ------------------------------------------------------------------------------ tests
def test_arm_throttle_is_accepted_and_the_vehicle_arms(flight):
    r = flight.step("arm")
    assert "COMPONENT_ARM_DISARM: ACCEPTED" in r["ack"]
    assert armed(r["armed_hb"])


def test_takeoff_1_5_is_accepted_and_the_vehicle_climbs_to_1_5_m(flight):
    r = flight.step("takeoff")
    assert "NAV_TAKEOFF: ACCEPTED" in r["ack"]
    assert r["z"] <= -1.4 and r["climb_s"] <= 10.0, r


def test_wp_load_sends_all_the_items_and_the_vehicle_accepts(flight):
    r = flight.step("wp_load")
    assert f"Sent all {N_ITEMS} waypoints" in r["sent"], r
    assert "TYPE_MISSION: ACCEPTED" in r["ack"], r
    assert f"{N_ITEMS} items" in r["vehicle_text"], r


def test_wp_list_reads_back_the_items_as_loaded(flight):
    r = flight.step("wp_list")
    assert f"Requesting {N_ITEMS} waypoints" in r["requested"], r
    assert f"Saved {N_ITEMS} waypoints" in r["saved"], r
    items = r["items"]
    assert len(items) == N_ITEMS, items

    def pos(seq):
        n, e = WAYPOINTS_NE[seq]
        return HOME_LAT + n * DLAT, HOME_LON + e * DLON, 1.5
    want = [(16, 0, HOME_LAT, HOME_LON, HOME_ALT), (22, 3, 0, 0, 1.5), (16, 3, *pos(2)),
            (178, 2, 0, 0, 0), (16, 3, *pos(4)), (16, 3, *pos(5)), (177, 2, 0, 0, 0),
            (115, 2, 0, 0, 0), (19, 3, *pos(8)), (20, 3, 0, 0, 0)]
    for got, exp in zip(items, want):
        cmd, frame, lat, lon, alt = got[:5]
        assert (cmd, frame) == exp[:2], (got, exp)
        assert abs(lat - exp[2]) < 2e-7 and abs(lon - exp[3]) < 2e-7, (got, exp)
        assert abs(alt - exp[4]) < 1e-3, (got, exp)
    assert [items[i][6] for i in (2, 4, 5)] == [0.3, 0.3, 0.3]     # p2: acceptance radius
    assert items[3][5:7] == (1.0, SPEED) and items[6][5:7] == (JUMP_TO, REPEATS)


def test_mode_guided_is_accepted_and_the_vehicle_switches_and_holds(flight):
    r = flight.step("guided")
    assert "DO_SET_MODE: ACCEPTED" in r["ack"]
    assert r["vehicle_text"] == "Mode GUIDED" and r["hb_mode"] == PX4_OFFBOARD, r
    assert r["pos"] is not None and abs(r["pos"].z + 1.5) < 0.2, r["pos"]


def test_mode_loiter_is_accepted_and_the_vehicle_holds(flight):
    r = flight.step("loiter")
    assert "DO_SET_MODE: ACCEPTED" in r["ack"]
    assert r["vehicle_text"] == "Mode HOLD" and r["hb_mode"] == PX4_AUTO_LOITER, r
    assert r["zs"] and all(abs(z + 1.5) < 0.2 for z in r["zs"]), r["zs"]


def test_mode_auto_flies_the_uploaded_mission(flight):
    r = flight.step("auto")
    print("MAVPROXY-MISSION", {k: (round(v, 2) if isinstance(v, float) else v) for k, v in r.items()
                               if k in ("duration_s", "peak_before", "peak_after", "loiter_s",
                                        "reached", "last_current")},
          "yaw at 7, 8:", r["yaw_at"].get(7), r["yaw_at"].get(8))
    assert "DO_SET_MODE: ACCEPTED" in r["ack"]
    # every item reported when done, the loop exactly 1 + REPEATS times, the jump never
    loop = [4, 5] * (1 + REPEATS)
    assert r["reached"] == [1, 2, 3, *loop, 7, 8, 9], (r["reached"], r["texts"])
    for seq, (n, e) in WAYPOINTS_NE.items():
        x, y, z = r["at"][seq]
        assert math.hypot(x - n, y - e) < 0.5 and abs(z + 1.5) < 0.3, (seq, r["at"][seq])
    # the legs after DO_CHANGE_SPEED at 0.5 m/s, the first one at the shaping's 1 m/s
    assert r["peak_after"] < SPEED + 0.1 and r["peak_before"] > SPEED + 0.15, r
    # CONDITION_YAW done within PX4's 12 deg (MIS_YAW_ERR), the heading kept after it
    assert abs(r["yaw_at"][7] - YAW_DEG) < 15.0 and abs(r["yaw_at"][8] - YAW_DEG) < 10.0, \
        r["yaw_at"]
    assert r["loiter_s"] >= LOITER_S - 0.25, r                     # NAV_LOITER_TIME held
    assert "Mission complete" in r["texts"] and "Landed" in r["texts"], r["texts"]
    assert r["last_current"] == (9, M.MISSION_STATE_COMPLETE), r["last_current"]


def test_a_crash_refuses_arming(flight):
    r = flight.step("crash")
    assert "INJECT_FAILURE: ACCEPTED" in r["inject_ack"], r
    assert r["crash_text"].startswith("CRASH touch-down"), r
    assert "COMPONENT_ARM_DISARM: DENIED" in r["rearm_ack"], r
    assert "vehicle crashed" in r["rearm_text"], r


def test_reboot_after_the_crash_restarts_the_vehicle(flight):
    r = flight.step("reboot")
    assert "PREFLIGHT_REBOOT_SHUTDOWN: ACCEPTED" in r["ack"], r
    assert r["text"].startswith("Rebooted"), r
    assert r["boot_ms"] < 2000 and r["tilt"] < 0.05, r
    assert r["ready_s"] < 5.0, r


def test_after_the_reboot_it_arms_and_takes_off_again(flight):
    r = flight.step("rearm_takeoff")
    assert "COMPONENT_ARM_DISARM: ACCEPTED" in r["arm"]["ack"], r
    assert "NAV_TAKEOFF: ACCEPTED" in r["takeoff"]["ack"], r
    assert r["takeoff"]["z"] <= -1.4, r


def test_reboot_in_flight_is_denied_with_the_reason(flight):
    r = flight.step("reboot_in_flight")
    assert "PREFLIGHT_REBOOT_SHUTDOWN: DENIED" in r["ack"], r
    assert r["text"] == "Reboot denied: flying (land and disarm first)", r
    assert r["zs"] and all(abs(z + 1.5) < 0.2 for z in r["zs"]), r["zs"]


def test_fdd_detection_shows_in_mavproxy_console(flight):
    r = flight.step("fdd")
    assert "FDD: motor 2" in r["line"] and r["latency_s"] <= 5.0, r


def test_mode_land_lands_and_disarms(flight):
    r = flight.step("land")
    assert "DO_SET_MODE: ACCEPTED" in r["ack"]
    assert "Landed" in r["texts"], r["texts"]
    assert r["ground_s"] <= 20.0 and r["disarm_s"] <= 30.0, r


def test_arming_with_a_fault_injected_on_the_ground_is_refused_with_the_reason(flight):
    r = flight.step("arm_injected")
    assert "DENIED" in r["ack"] or "FAILED" in r["ack"], r
    assert "motor 2 LOE 0.45 injected" in r["reason"], r


def test_one_detected_fault_makes_at_most_two_fdd_texts(flight):
    """The 0.45 fault: one text once its estimate settled (the monitor's re-announcements
    while it converged are data, not text), none cleared while it is injected."""
    flight.step("land")
    lines = [ln for ln in flight.mavproxy.output().splitlines() if "FDD: motor 2" in ln]
    assert 1 <= len(lines) <= 2, lines


def test_the_whole_flight_takes_under_90_s(flight):
    flight.step("land")
    rb, up = flight.results["reboot"], flight.results["rearm_takeoff"]["takeoff"]
    print("MAVPROXY-FLIGHT", {"wall_s": round(flight.wall_s, 1),
                              "crash": flight.results["crash"]["crash_text"],
                              "reboot_ready_s": round(rb["ready_s"], 2),
                              "boot_ms_after_reboot": rb["boot_ms"],
                              "climb_after_reboot_s": round(up["climb_s"], 2)})
    assert flight.wall_s < 90.0, flight.wall_s


def test_mavproxy_sees_no_false_alarms(flight):
    """No "fence breach" (SYS_STATUS reports the geofence present and healthy), no FTP
    time-outs (the vehicle refuses MAVLink FTP at once, so MAVProxy falls back to the parameter
    protocol), and no "fault cleared" while the fault is still injected (not even at
    touch-down, where the ground's reaction would fool the ATSKF)."""
    flight.step("land")
    out = flight.mavproxy.output()
    assert "fence breach" not in out
    assert "FTP: request timed out" not in out
    got = re.search(r"Received (\d+) parameters", out)
    # all of them: the param_count the vehicle announces (the observer hears the answers too)
    counts = {m.param_count for _, m in flight.observer.since(0.0, "PARAM_VALUE") if from_vehicle(m)}
    assert got and counts == {int(got.group(1))}, (got, counts, out[-2000:])
    assert "fault cleared" not in out
