"""``qafttc-mav run``: start the SITL and the companion as OS processes, fly a scenario over UDP,
record every frame to a tlog and rebuild the run from the telemetry.

In lockstep the driver holds the SITL's clock at each scenario event (MAV_CMD_USER_1, see
sitl.py), sends the event (SET_POSITION_TARGET_LOCAL_NED to the companion, PARAM_SET
SIM_MOTn_LOE or MAV_CMD_INJECT_FAILURE to the vehicle) and releases the clock to the next event,
so every change takes effect on the same control step as in ``simulate``.

Processes it starts are always stopped: on success, on error and on Ctrl-C.
"""

from __future__ import annotations

import logging
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from ..errors import LockstepTimeout, ProcessFailed
from ..events import FddEvent
from ..scenario import Scenario
from ..sim.runlog import RunLog
from ..statevec import NA
from ..mavlink.frames import attitude_to_model, parse_fdd_text, reference_to_ned
from ..mavlink.link import TlogWriter, UdpLink, frame_msgid, split_frames
from ..mavlink.ports import check_instance, instance_ports

log = logging.getLogger(__name__)
M = mavlink2
DRIVER_SYSID, DRIVER_COMPID = 255, 190
FAULT_RE = re.compile(r"FAULT m(\d) LOE ([0-9.]+) t=([0-9.]+)")
CRASH_RE = re.compile(r"CRASH (.*) t=([0-9.]+)")


_HANDED_OUT: list[int] = []          # the ports free_udp_port gave out last, newest at the end
_HANDED_OUT_KEEP = 64
_HANDED_OUT_LOCK = threading.Lock()


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to now and that this process has not handed
    out among its last 64. The kernel may give the same free port to two bind(0) calls in a row,
    and the two processes it was meant for then collide ("Address already in use", seen once in
    CI: a SITL and a companion given the same port)."""
    with _HANDED_OUT_LOCK:
        for _ in range(1000):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
            s.close()
            if port not in _HANDED_OUT:
                _HANDED_OUT.append(port)
                del _HANDED_OUT[:-_HANDED_OUT_KEEP]
                return port
    raise OSError("no free UDP port that was not handed out just before")


# the last line of a child's log that says why it failed: our CLI's one-line error (argparse's
# too), a logged ERROR/CRITICAL, or the final line of a traceback ("ValueError: ...")
_CAUSE_RE = re.compile(r"^(?:qafttc-mav[^:]*: (?:error|internal error): .*"
                       r"|(?:ERROR|CRITICAL) \S+: .*"
                       r"|[A-Za-z_][\w.]*(?:Error|Exception|Timeout|Failed|Exit)(?:: .*)?)$")
_CAUSE_TAIL_BYTES = 65536


def failure_cause(log_path: Path | None) -> str | None:
    """The last error line of a child's log (see _CAUSE_RE; without a leading
    "qafttc-mav: error: "), or None."""
    if log_path is None:
        return None
    try:
        with open(log_path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(0, fh.tell() - _CAUSE_TAIL_BYTES))
            text = fh.read().decode(errors="replace")
    except OSError:
        return None
    for line in reversed(text.splitlines()):
        line = line.strip()
        if _CAUSE_RE.match(line):
            return line.removeprefix("qafttc-mav: error: ")[:500]
    return None


# every ProcessGroup with running children, so that an interrupt of the main thread can stop
# those that other threads started (bench runs flights in threads)
_LIVE_GROUPS: "weakref.WeakSet[ProcessGroup]" = weakref.WeakSet()
_SHUTTING_DOWN = threading.Event()


def stop_all_groups(timeout: float = 0.5) -> None:
    """Stop every live ProcessGroup's children and refuse new ones (an interrupted command)."""
    _SHUTTING_DOWN.set()
    groups = list(_LIVE_GROUPS)
    taken = [g._take() for g in groups]
    for procs in taken:                 # every child gets SIGTERM at once, then one deadline
        _terminate(procs)
    deadline = time.monotonic() + timeout
    for g, procs in zip(groups, taken):
        _reap(procs, deadline)
        _LIVE_GROUPS.discard(g)


def _terminate(procs) -> None:
    for _, proc in procs:
        if proc.poll() is None:
            try:
                proc.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass


def _reap(procs, deadline: float) -> None:
    """Wait for each process until ``deadline``, then SIGKILL its process group."""
    for _, proc in procs:
        try:
            proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()


def allow_new_groups() -> None:
    """Undo stop_all_groups' refusal of new processes (a new command in the same process)."""
    _SHUTTING_DOWN.clear()


class ProcessGroup:
    """Child processes that are always stopped (SIGTERM, then SIGKILL)."""

    def __init__(self):
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.logs: dict[int, Path] = {}          # pid -> its log file
        self._lock = threading.Lock()
        self.stopped = False                     # stop() ran: check() fails from then on

    def start(self, name: str, argv: list[str], log_path: Path | None = None) -> subprocess.Popen:
        if _SHUTTING_DOWN.is_set():
            raise ProcessFailed(f"not starting {name}: interrupted")
        self.stopped = False
        out = open(log_path, "wb") if log_path else subprocess.DEVNULL
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        try:
            proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=env,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
        finally:
            if log_path:
                out.close()          # the child has its own copy of the descriptor
        with self._lock:
            self.procs.append((name, proc))
            if log_path:
                self.logs[proc.pid] = Path(log_path)
        _LIVE_GROUPS.add(self)
        return proc

    def check(self) -> None:
        """ProcessFailed if a child has exited: its exit code and the cause from its log."""
        if self.stopped:
            raise ProcessFailed("the flight's processes were stopped")
        for name, proc in list(self.procs):
            if proc.poll() is not None:
                log_path = self.logs.get(proc.pid)
                msg = f"{name} exited early with code {proc.returncode}"
                cause = failure_cause(log_path)
                if cause:
                    msg += f": {cause}"
                if log_path:
                    msg += f" (log: {log_path})"
                raise ProcessFailed(msg)

    def _take(self) -> list:
        """The children, handed over for stopping (check() fails from now on)."""
        with self._lock:
            procs = list(self.procs)
            self.procs.clear()
            self.stopped = True
        return procs

    def stop(self, timeout: float = 3.0) -> None:
        """SIGTERM to every child, SIGKILL to those still running ``timeout`` s later."""
        procs = self._take()
        _terminate(procs)
        _reap(procs, time.monotonic() + timeout)
        _LIVE_GROUPS.discard(self)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        # interrupted: the user waits, so children get 0.5 s after SIGTERM before SIGKILL
        self.stop(0.5 if exc_type is not None and issubclass(exc_type, KeyboardInterrupt)
                  else 3.0)


@dataclass
class FlightPorts:
    driver: int
    sitl_gcs: int
    sitl_offboard: int
    companion: int

    @classmethod
    def free(cls) -> "FlightPorts":
        return cls(*sorted(free_udp_port() for _ in range(4)))     # four distinct ports


def keep_for_record(msg, vehicle_sysid: int) -> bool:
    """Whether a frame the driver received belongs in its run's record (tlog and Recorder): sent
    by the vehicle's system (the SITL or its companion) and, when it has target fields, addressed
    to the driver (DRIVER_SYSID / DRIVER_COMPID) or broadcast (0). Ground tools sharing the
    vehicle's GCS link get answers (COMMAND_ACK, MISSION_*, ...) the driver also receives."""
    if msg.get_srcSystem() != vehicle_sysid:
        return False
    ts = getattr(msg, "target_system", None)
    if ts is not None and ts not in (0, DRIVER_SYSID):
        return False
    tc = getattr(msg, "target_component", None)
    return tc is None or tc in (0, DRIVER_COMPID)


# the vehicle's own clock in a frame: (field, seconds per unit); time_usec above ~11 days is an
# epoch (wall-clock) time, not the vehicle's
_SIM_TIME_FIELDS = (("time_boot_ms", 1e-3), ("time_usec", 1e-6))
_MAX_SIM_TIME_S = 1e6


def frame_sim_time(msg) -> float | None:
    """The vehicle time (s) a decoded frame carries, or None."""
    for name, scale in _SIM_TIME_FIELDS:
        v = getattr(msg, name, None)
        if v is not None:
            t = v * scale
            return t if 0.0 <= t < _MAX_SIM_TIME_S else None
    return None


class Recorder:
    """Rebuilds per-step arrays from the telemetry stream."""


    def __init__(self, n_steps: int, dt: float, u_max: float):
        self.n, self.dt, self.u_max = n_steps, dt, u_max
        self.x = np.full((n_steps, NA), np.nan)
        self.u = np.full((n_steps, 4), np.nan)
        self.gh = np.full((n_steps, 4), np.nan)
        self.onsets: list[tuple[float, int, float]] = []
        self.crash: tuple[float, str] | None = None
        self.statustexts: list[str] = []
        # FDD events of the companion ("FDD: motor 1 LOE 0.25 t=25.060")
        self.detections: list[FddEvent] = []
        self.actuator_msgs = 0
        self.last_boot_ms = -1

    def _k(self, ms: float) -> int | None:
        k = int(round(ms / (self.dt * 1000)))
        return k if 0 <= k < self.n else None

    def add(self, msg) -> None:
        t = msg.get_type()
        if t == "LOCAL_POSITION_NED":
            self.last_boot_ms = max(self.last_boot_ms, msg.time_boot_ms)
            k = self._k(msg.time_boot_ms)
            if k is not None:
                self.x[k, [0, 2, 4]] = (msg.x, -msg.y, -msg.z)
                self.x[k, [1, 3, 5]] = (msg.vx, -msg.vy, -msg.vz)
        elif t == "ATTITUDE":
            k = self._k(msg.time_boot_ms)
            if k is not None:
                self.x[k, 6:12] = attitude_to_model(msg.roll, msg.pitch, msg.yaw, msg.rollspeed,
                                                    msg.pitchspeed, msg.yawspeed)
        elif t == "HIL_ACTUATOR_CONTROLS":
            self.actuator_msgs += 1
            k = self._k(msg.time_usec / 1000.0)
            if k is not None:
                self.u[k] = np.array(msg.controls[:4]) * self.u_max
        elif t == "NAMED_VALUE_FLOAT":
            name = msg.name.decode() if isinstance(msg.name, bytes) else msg.name
            name = name.split("\x00")[0]
            if name in ("LOE1", "LOE2", "LOE3", "LOE4"):
                k = self._k(msg.time_boot_ms)
                if k is not None:
                    self.gh[k, int(name[3]) - 1] = msg.value
        elif t == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            text = text.split("\x00")[0]
            self.statustexts.append(text)
            m = FAULT_RE.match(text)
            if m:
                self.onsets.append((float(m.group(3)), int(m.group(1)), float(m.group(2))))
            m = CRASH_RE.match(text)
            if m and self.crash is None:
                self.crash = (float(m.group(2)), m.group(1))
            self._add_detection(text)

    def _add_detection(self, text: str) -> None:
        """An FDD event with the step time the companion appended; its time is put on the step
        grid (k dt, the same float as ``simulate``'s t). A repeated frame is kept once."""
        ev = parse_fdd_text(text)
        if ev is None:
            return
        det = ev._replace(t_s=int(round(ev.t_s / self.dt)) * self.dt)
        if det not in self.detections:
            self.detections.append(det)

    def runlog(self, scenario: Scenario, controller: str) -> RunLog:
        t = np.arange(self.n) * self.dt
        r = np.array([scenario.reference_at(tk) for tk in t])
        gamma = np.zeros((self.n, 4))
        for t0, motor, loe in sorted(self.onsets):
            gamma[t >= t0 - 1e-9, motor - 1] = loe
        x = _ffill(self.x)
        u = _ffill(self.u)
        # estimates whenever the companion sent any LOEi (mrac sends none: all NaN)
        gh = _ffill(self.gh) if not np.all(np.isnan(self.gh)) else self.gh.copy()
        crashed = self.crash is not None
        return RunLog(controller, t, r, x, u, gamma, gh, crashed,
                      self.crash[0] if crashed else None, self.crash[1] if crashed else "",
                      sorted(self.onsets), self.u_max,
                      detections=sorted(self.detections, key=lambda d: d[0]))


def _ffill(a: np.ndarray) -> np.ndarray:
    """Fill steps whose frame was not received with the previous value (leading gaps, as at the
    start of a real-time run, with the first received one)."""
    a = a.copy()
    for k in range(1, len(a)):
        bad = np.isnan(a[k])
        a[k, bad] = a[k - 1, bad]
    for j in range(a.shape[1]):
        col = a[:, j]
        ok = np.flatnonzero(~np.isnan(col))
        if len(ok) and ok[0] > 0:
            col[:ok[0]] = col[ok[0]]
    return a


def _py() -> list[str]:
    return [sys.executable, "-m", "qafttc_mav"]


def fly(scenario: Scenario, scenario_path: Path, controller: str, *, seed: int = 0,
        with_faults: bool = True, realtime: bool = False, speed: float = 1.0,
        tlog: TlogWriter | None = None, log_dir: Path | None = None,
        vehicle_config: str | None = None, controller_config: str | None = None,
        ports: FlightPorts | None = None, step_timeout_s: float = 20.0,
        sitl_args: tuple[str, ...] = (), companion_args: tuple[str, ...] = (),
        instance: int | None = None, signing_key: str | None = None) -> RunLog:
    """Fly one scenario with one controller over MAVLink; returns the run rebuilt from telemetry.

    ``instance`` (real time only): the SITL and companion use instance i's PX4 ports
    (ports.instance_ports), the SITL sends its GCS stream to 14550 for ground tools to watch, and
    the driver is one more peer of the GCS link (it sends to 18570+i from a free port; its
    HEARTBEATs at 1 Hz keep it heard). Without it every port is a fresh private one."""
    from ..params import load_vehicle_config
    vcfg = load_vehicle_config(vehicle_config) if vehicle_config else load_vehicle_config()
    p = vcfg.vehicle
    if instance is not None:
        check_instance(instance)
        if not realtime:
            raise ValueError("instance ports are for real-time runs; lockstep runs use private ports")
        if ports is not None:
            raise ValueError("give ports or instance, not both")
        ip = instance_ports(instance)
        ports = FlightPorts(free_udp_port(), ip.gcs_local, ip.offboard_local, ip.companion)
        gcs_remote = ip.gcs_remote
        inst_args = ["--instance", str(instance)]
    else:
        ports = ports or FlightPorts.free()
        gcs_remote = ports.driver
        inst_args = []
    n_steps = int(round(scenario.duration_s / p.dt_s))
    rec = Recorder(n_steps, p.dt_s, p.pwm_input_max)
    cfg_args = ["--config", vehicle_config] if vehicle_config else []
    sitl_argv = _py() + ["sitl", *cfg_args, *inst_args, "--scenario", str(scenario_path),
                         "--seed", str(seed),
                         "--gcs-bind", f"127.0.0.1:{ports.sitl_gcs}",
                         "--gcs-remote", f"127.0.0.1:{gcs_remote}",
                         "--offboard-bind", f"127.0.0.1:{ports.sitl_offboard}",
                         "--offboard-remote", f"127.0.0.1:{ports.companion}",
                         "--max-time", f"{scenario.duration_s + 1.0}"]
    sitl_argv += ["--speed", str(speed)] if realtime else ["--lockstep", "--hold-start"]
    sitl_argv += list(sitl_args)
    sign_args = ["--signing-key", str(signing_key)] if signing_key else []
    sitl_argv += sign_args
    comp_argv = _py() + ["companion", *cfg_args, *inst_args, "--controller", controller,
                         "--bind", f"127.0.0.1:{ports.companion}",
                         "--remote", f"127.0.0.1:{ports.sitl_offboard}", "--max-idle", "60",
                 "--loe-interval", "0.02"]
    if controller_config:
        comp_argv += ["--controller-config", controller_config]
    if not realtime:
        comp_argv += ["--predict", "0"]      # a lockstep vehicle flies every command it waits for
    comp_argv += list(companion_args) + sign_args
    link = UdpLink("driver", ("127.0.0.1", ports.driver), ("127.0.0.1", ports.sitl_gcs),
                   DRIVER_SYSID, DRIVER_COMPID, learn_peers=False)
    if signing_key:                     # the driver is one more signed party (MAVLink 2 signing)
        from ..mavlink.signing import Signer
        Signer(signing_key, "driver").attach(link, 4)
    tag = f"{controller}{'' if with_faults else '-twin'}"
    drv = None
    with ProcessGroup() as procs:
        procs.start("sitl", sitl_argv, log_dir / f"sitl-{tag}.log" if log_dir else None)
        procs.start("companion", comp_argv, log_dir / f"companion-{tag}.log" if log_dir else None)
        try:
            drv = _Driver(link, rec, procs, scenario, with_faults, p.dt_s, step_timeout_s,
                          realtime, tlog, sysid=1 + (instance or 0),
                          heartbeat=instance is not None)
            # any frame of the vehicle's system, not only its 1 Hz HEARTBEAT: a peer of a shared
            # GCS link is answered from the moment it is heard, mid-way between HEARTBEATs
            drv.wait_heard(1, 30.0, "the SITL's first frames")
            # the companion must be listening before the first set-point is routed to it
            drv.wait_heard(191, 30.0, "the companion's first frames (routed by the SITL)")
            for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE):
                drv.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, p.dt_s * 1e6)
            if realtime:
                drv.fly_realtime()
            else:
                drv.fly_lockstep()
        except BaseException as exc:
            if isinstance(exc, KeyboardInterrupt) or _SHUTTING_DOWN.is_set():
                # the user is waiting (stop within 1 s): stop the children, and leave the tlog of
                # an interrupted flight unwritten (decoding a whole flight takes ~0.7 s); the same
                # for a flight of another thread (bench) that stop_all_groups ended
                procs.stop(0.5)
                raise
            if drv is not None:         # the tlog of a failed flight shows what happened
                try:
                    drv.finish()
                except Exception:
                    log.exception("driver: could not write the failed flight's tlog")
            raise
        finally:
            link.close()
    drv.finish()
    run = rec.runlog(scenario, controller)
    run.flight_wall_s = drv.flight_wall_s
    return run


# what the driver must decode during a flight; everything else is kept raw and decoded after it
LIVE_IDS = {M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_COMMAND_ACK, M.MAVLINK_MSG_ID_PARAM_VALUE,
            M.MAVLINK_MSG_ID_STATUSTEXT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED}


class _Driver:
    def __init__(self, link, rec, procs, scenario, with_faults, dt, step_timeout_s, realtime=False,
                 tlog: TlogWriter | None = None, sysid: int = 1, heartbeat: bool = False):
        self.link, self.rec, self.procs, self.sc = link, rec, procs, scenario
        self.with_faults, self.dt, self.step_timeout_s = with_faults, dt, step_timeout_s
        self.sysid = sysid                  # the vehicle's (1 + instance)
        self.realtime = realtime
        self.raw: list[bytes] = []
        self.raw_wall: list[float] = []     # wall-clock receive time of each raw frame
        self.tlog = tlog
        self.t0_wall = time.time()          # wall-clock epoch at the flight's start
        self.dropped = 0                    # frames kept out of the record (keep_for_record)
        self.flight_wall_s: float | None = None
        self.live = LIVE_IDS if realtime else LIVE_IDS - {M.MAVLINK_MSG_ID_LOCAL_POSITION_NED}
        # a peer of a shared GCS link: HEARTBEAT at 1 Hz, as a GCS does, keeps the SITL sending
        # to the driver (it answers peers heard in the last link.PEER_TTL_S)
        self.heartbeat = heartbeat
        self._next_heartbeat = 0.0
        self.heard: set[int] = set()        # components of the vehicle's system heard from
        self._watch_heard = False           # (frame headers looked at while wait_heard runs)

    def _send_heartbeat(self) -> None:
        now = time.monotonic()
        if now >= self._next_heartbeat:
            # 5 Hz until the SITL answers (the first ones may precede its socket): a real-time
            # SITL's clock runs from its start, and the flight's events wait for the driver
            self._next_heartbeat = now + (1.0 if self.raw else 0.2)
            self.link.send(self.link.tx.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID,
                                                         0, 0, M.MAV_STATE_ACTIVE))

    def pump(self, timeout: float) -> list:
        """Receive; keep every frame in memory, decode only what the flight needs now (what is
        not the vehicle's or not for the driver is not handed out, see keep_for_record)."""
        import select
        if self.heartbeat:
            self._send_heartbeat()
        r, _, _ = select.select([self.link], [], [], timeout)
        if not r:
            return []
        out = []
        for data, peer in self.link.receive_raw():
            now = time.time()
            for frame in split_frames(data):
                self.raw.append(frame)
                self.raw_wall.append(now)
                if self._watch_heard and len(frame) > 6:
                    v2 = frame[0] == 0xFD
                    if frame[5 if v2 else 3] == self.sysid:
                        self.heard.add(frame[6 if v2 else 4])
                if frame_msgid(frame) in self.live:
                    out += [(m, frame, peer) for m in self.link.decode(frame)
                            if keep_for_record(m, self.sysid)]
        for m, _, _ in out:
            if m.get_type() == "LOCAL_POSITION_NED":
                self.rec.last_boot_ms = max(self.rec.last_boot_ms, m.time_boot_ms)
        return out

    def finish(self) -> None:
        """Decode the whole flight's telemetry into the recorder and write the tlog, both with
        only the frames of keep_for_record. Lockstep tlog stamps are simulated time (t0_wall +
        the latest vehicle time at that frame, 0 before the first); real-time ones wall-clock."""
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        tlog, realtime, sysid, t0 = self.tlog, self.realtime, self.sysid, self.t0_wall
        sim_t = 0.0
        for data, wall in zip(self.raw, self.raw_wall):
            parser.buf, parser.buf_index = bytearray(), 0
            parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA":
                    continue
                if not keep_for_record(m, sysid):
                    self.dropped += 1
                    continue
                self.rec.add(m)
                if tlog is not None:
                    if not realtime:
                        t = frame_sim_time(m)
                        if t is not None and t > sim_t:
                            sim_t = t
                    tlog.write(bytes(m.get_msgbuf()), wall if realtime else t0 + sim_t)
        self.raw, self.raw_wall = [], []
        if self.dropped:
            log.info("driver: %d frames not from vehicle %d or not for the driver were left "
                     "out of the record", self.dropped, sysid)

    def wait_heard(self, compid: int, timeout: float, what: str) -> None:
        """Wait until a frame from component ``compid`` of the vehicle's system arrived."""
        self._watch_heard = True
        try:
            self.wait_for(lambda m: False, timeout, what, done=lambda: compid in self.heard)
        finally:
            self._watch_heard = False

    def wait_for(self, pred, timeout: float, what: str, done=None):
        deadline = time.monotonic() + timeout
        last_progress = time.monotonic()
        while True:
            msgs = self.pump(0.2)
            if msgs:
                last_progress = time.monotonic()
            for msg, _, _ in msgs:
                if pred(msg):
                    return msg
            if done is not None and done():
                return None
            self.procs.check()
            now = time.monotonic()
            if now > deadline and now - last_progress > self.step_timeout_s:
                raise LockstepTimeout(f"driver: timed out waiting for {what}")
            if now > deadline + 600:
                raise LockstepTimeout(f"driver: timed out waiting for {what}")

    def command(self, cmd, p1=0.0, p2=0.0, p3=0.0, target_comp=1, timeout=10.0,
                final=(M.MAV_RESULT_ACCEPTED,)):
        self.link.send(self.link.tx.command_long_encode(self.sysid, target_comp, cmd, 0, p1, p2,
                                                        p3, 0, 0, 0, 0))
        ack = self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd and
                            m.get_srcComponent() == target_comp and
                            m.result != M.MAV_RESULT_IN_PROGRESS, timeout, f"COMMAND_ACK {cmd}")
        if ack.result not in final:
            raise ProcessFailed(f"vehicle refused command {cmd}: result {ack.result}")
        return ack

    def events(self):
        flown = self.sc if self.with_faults else self.sc.without_faults()
        times = {0.0, *flown.events()}
        # an event lands on the first control step at or after its time (as in simulate)
        return sorted({self._step_time(t) for t in times if t < self.sc.duration_s})

    def _step_time(self, t: float) -> float:
        return math.ceil(t / self.dt - 1e-9) * self.dt

    def send_events(self, t: float) -> None:
        r = self.sc.reference_at(t)
        x, y, z, yaw = reference_to_ned(r)
        mask = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
                M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
                M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
                M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        self.link.send(self.link.tx.set_position_target_local_ned_encode(
            int(t * 1000), self.sysid, 191, M.MAV_FRAME_LOCAL_NED, mask, x, y, z, 0, 0, 0,
            0, 0, 0, yaw, 0))
        if not self.with_faults:
            return
        for f in self.sc.faults:
            if abs(self._step_time(f.t_s) - t) > 1e-9:
                continue
            if self.sc.fault_injection == "command":
                ftype = M.FAILURE_TYPE_OFF if f.loe >= 1.0 else M.FAILURE_TYPE_OK
                self.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SYSTEM_MOTOR, ftype, f.motor)
            else:
                name = f"SIM_MOT{f.motor}_LOE"
                self.link.send(self.link.tx.param_set_encode(self.sysid, 1, name.encode(), f.loe,
                                                             M.MAV_PARAM_TYPE_REAL32))
                self.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and
                              _pid(m.param_id) == name, 10.0, f"PARAM_VALUE {name}")

    def fly_lockstep(self) -> None:
        ev = self.events()
        self.command(M.MAV_CMD_USER_1, ev[0])
        self.t0_wall = time.time()
        self.t_start = time.perf_counter()
        for i, t in enumerate(ev):
            self.send_events(t)
            nxt = ev[i + 1] if i + 1 < len(ev) else self.sc.duration_s
            self.command(M.MAV_CMD_USER_1, nxt, timeout=self.step_timeout_s)
        self.flight_wall_s = time.perf_counter() - self.t_start

    def fly_realtime(self) -> None:
        ev = self.events()
        i = 0
        self.t0_wall = time.time()
        self.t_start = time.perf_counter()
        while True:
            self.pump(0.01)
            self.procs.check()
            t = max(self.rec.last_boot_ms, 0) / 1000.0
            while i < len(ev) and t + self.dt / 2 >= ev[i]:
                self.send_events(ev[i])
                i += 1
            if t >= self.sc.duration_s - self.dt - 1e-9:
                self.flight_wall_s = time.perf_counter() - self.t_start
                return


def _pid(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


def inject(connect: str, motor: int | None, loe: float | None, off: bool, clear: bool,
           sysid: int = 1, timeout: float = 3.0, signing_key: str | None = None) -> str:
    """``qafttc-mav inject``: PARAM_SET SIM_MOTn_LOE (``--loe``, motor 1..4) or
    MAV_CMD_INJECT_FAILURE (``--off`` / ``--clear``, motor 1..4 or 0: all motors; the motor is
    never implied); returns the vehicle's answer as text."""
    if sum((loe is not None, off, clear)) != 1:
        raise ValueError("inject: give exactly one of --loe, --off, --clear")
    if motor is None:
        raise ValueError("inject: give --motor (1..4; 0 for all motors with --off/--clear)")
    if off or clear:
        if not 0 <= motor <= 4:
            raise ValueError(f"inject: --motor must be 0..4 (0: all motors), got {motor}")
    elif not 1 <= motor <= 4 or not 0.0 <= loe <= 1.0:     # (NaN fails the comparison)
        raise ValueError("inject: --motor must be 1..4 and --loe within [0, 1]")
    from pymavlink import mavutil
    url = connect if ":" in connect and not connect[0].isdigit() else f"udpout:{connect}"
    conn = mavutil.mavlink_connection(url, source_system=DRIVER_SYSID,
                                      source_component=DRIVER_COMPID, dialect="common")
    if signing_key:
        from ..mavlink.signing import UNSIGNED_OK, load_key
        conn.setup_signing(load_key(signing_key), sign_outgoing=True,
                           allow_unsigned_callback=lambda _m, msgid: msgid in UNSIGNED_OK)
    try:
        deadline = time.monotonic() + timeout
        if off or clear:
            ftype = M.FAILURE_TYPE_OFF if off else M.FAILURE_TYPE_OK
            conn.mav.command_long_send(sysid, 1, M.MAV_CMD_INJECT_FAILURE, 0,
                                       M.FAILURE_UNIT_SYSTEM_MOTOR, ftype, motor, 0, 0, 0, 0)
            while time.monotonic() < deadline:
                m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
                if m is not None and m.command == M.MAV_CMD_INJECT_FAILURE:
                    res = M.enums["MAV_RESULT"][m.result].name
                    return f"COMMAND_ACK MAV_CMD_INJECT_FAILURE: {res}"
            raise ProcessFailed(f"no COMMAND_ACK from the vehicle at {connect} within {timeout:g} s")
        name = f"SIM_MOT{motor}_LOE"
        conn.mav.param_set_send(sysid, 1, name.encode(), loe, M.MAV_PARAM_TYPE_REAL32)
        while time.monotonic() < deadline:
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if m is not None and _pid(m.param_id) == name:
                return f"PARAM_VALUE {name} = {m.param_value:.3f}"
        raise ProcessFailed(f"no PARAM_VALUE from the vehicle at {connect} within {timeout:g} s")
    finally:
        conn.close()
