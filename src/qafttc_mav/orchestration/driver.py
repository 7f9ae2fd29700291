"""``qafttc-mav run``: start the SITL and the companion as OS processes, fly a scenario over UDP,
record every frame to a tlog and rebuild the run from the telemetry (recorder.py).

In lockstep the driver holds the SITL's clock at each scenario event (MAV_CMD_USER_1, see
docs/mavlink.md), sends the event (SET_POSITION_TARGET_LOCAL_NED to the companion, PARAM_SET
SIM_MOTn_LOE or MAV_CMD_INJECT_FAILURE to the vehicle) and releases the clock to the next event,
so every change takes effect on the same control step as in ``simulate``.

Processes it starts are always stopped: on success, on error and on Ctrl-C (supervision.py).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import select
import time
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from ..errors import LockstepTimeout, ProcessFailed
from ..mavlink.frames import POSITION_YAW_MASK, mav_string, reference_to_ned
from ..mavlink.ids import AUTOPILOT_COMPID, COMPANION_COMPID, DRIVER_COMPID, DRIVER_SYSID
from ..mavlink.link import TlogWriter, UdpLink, frame_msgid, reset_parser, split_frames
from ..mavlink.ports import check_instance, instance_ports
from ..mavlink.signing import Signer
from ..params import load_vehicle_config
from ..scenario import Scenario
from ..sim.runlog import RunLog
from .recorder import Recorder, frame_sim_time, keep_for_record
from .supervision import (FlightPorts, ProcessGroup, free_udp_port, qafttc_command,
                          shutting_down)

log = logging.getLogger(__name__)
M = mavlink2


@dataclass(frozen=True)
class FlightOptions:
    """How :func:`fly` flies: ``instance`` (real time only) flies on instance i's PX4 ports
    (mavlink/ports.py), the SITL sending its GCS stream to 14550 for ground tools to watch and
    the driver one more peer of the GCS link (its HEARTBEATs at 1 Hz keep it heard); without
    it every port is a fresh private one (``ports``, or free ones)."""

    seed: int = 0
    with_faults: bool = True
    realtime: bool = False
    speed: float = 1.0
    tlog: TlogWriter | None = None
    log_dir: Path | None = None
    vehicle_config: str | None = None
    controller_config: str | None = None
    ports: FlightPorts | None = None
    step_timeout_s: float = 20.0
    sitl_args: tuple[str, ...] = ()
    companion_args: tuple[str, ...] = ()
    instance: int | None = None
    signing_key: str | None = None


def fly(scenario: Scenario, scenario_path: Path, controller: str,
        options: FlightOptions | None = None, **changes) -> RunLog:
    """Fly one scenario with one controller over MAVLink; returns the run rebuilt from telemetry.
    ``options`` (FlightOptions), with ``changes`` to its fields."""
    o = dataclasses.replace(options or FlightOptions(), **changes)
    p = (load_vehicle_config(o.vehicle_config) if o.vehicle_config
         else load_vehicle_config()).vehicle
    ports, gcs_remote = _flight_ports(o)
    sitl_argv, comp_argv = _process_argv(scenario, scenario_path, controller, o, ports,
                                         gcs_remote)
    rec = Recorder(int(round(scenario.duration_s / p.dt_s)), p.dt_s, p.pwm_input_max)
    link = UdpLink("driver", ("127.0.0.1", ports.driver), ("127.0.0.1", ports.sitl_gcs),
                   DRIVER_SYSID, DRIVER_COMPID, learn_peers=False)
    if o.signing_key:                   # the driver is one more signed party (MAVLink 2 signing)
        Signer(o.signing_key, "driver").attach(link, 4)
    tag = f"{controller}{'' if o.with_faults else '-twin'}"
    drv = None
    with ProcessGroup() as procs:
        for name, argv in (("sitl", sitl_argv), ("companion", comp_argv)):
            procs.start(name, argv, o.log_dir / f"{name}-{tag}.log" if o.log_dir else None)
        try:
            drv = Driver(link, rec, procs, scenario, o.with_faults, p.dt_s, o.step_timeout_s,
                         o.realtime, o.tlog, sysid=1 + (o.instance or 0),
                         heartbeat=o.instance is not None)
            drv.handshake()
            if o.realtime:
                drv.fly_realtime()
            else:
                drv.fly_lockstep()
        except BaseException as exc:
            if isinstance(exc, KeyboardInterrupt) or shutting_down():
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


def _flight_ports(o: FlightOptions) -> tuple[FlightPorts, int]:
    """The flight's ports, and where the SITL sends its GCS link."""
    if o.instance is None:
        ports = o.ports or FlightPorts.free()
        return ports, ports.driver
    check_instance(o.instance)
    if not o.realtime:
        raise ValueError("instance ports are for real-time runs; lockstep runs use private ports")
    if o.ports is not None:
        raise ValueError("give ports or instance, not both")
    ip = instance_ports(o.instance)
    return FlightPorts(free_udp_port(), ip.gcs_local, ip.offboard_local, ip.companion), \
        ip.gcs_remote


def _process_argv(scenario: Scenario, scenario_path: Path, controller: str, o: FlightOptions,
                  ports: FlightPorts, gcs_remote: int) -> tuple[list[str], list[str]]:
    """The SITL's and the companion's command lines."""
    cfg = ["--config", o.vehicle_config] if o.vehicle_config else []
    inst = ["--instance", str(o.instance)] if o.instance is not None else []
    sign = ["--signing-key", str(o.signing_key)] if o.signing_key else []
    sitl = qafttc_command() + [
        "sitl", *cfg, *inst, "--scenario", str(scenario_path), "--seed", str(o.seed),
        "--gcs-bind", f"127.0.0.1:{ports.sitl_gcs}", "--gcs-remote", f"127.0.0.1:{gcs_remote}",
        "--offboard-bind", f"127.0.0.1:{ports.sitl_offboard}",
        "--offboard-remote", f"127.0.0.1:{ports.companion}",
        "--max-time", f"{scenario.duration_s + 1.0}"]
    sitl += ["--speed", str(o.speed)] if o.realtime else ["--lockstep", "--hold-start"]
    sitl += [*o.sitl_args, *sign]
    comp = qafttc_command() + [
        "companion", *cfg, *inst, "--controller", controller,
        "--bind", f"127.0.0.1:{ports.companion}", "--remote", f"127.0.0.1:{ports.sitl_offboard}",
        "--max-idle", "60", "--loe-interval", "0.02", "--plant", scenario.plant]
    if o.controller_config:
        comp += ["--controller-config", o.controller_config]
    if not o.realtime:
        comp += ["--predict", "0"]      # a lockstep vehicle flies every command it waits for
    comp += [*o.companion_args, *sign]
    return sitl, comp


# what the driver must decode during a flight; everything else is kept raw and decoded after it
LIVE_IDS = {M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_COMMAND_ACK, M.MAVLINK_MSG_ID_PARAM_VALUE,
            M.MAVLINK_MSG_ID_STATUSTEXT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED}


class Driver:
    """The driver's side of one flight on its GCS link: receive and record, wait for answers,
    command the vehicle, send the scenario's events, hold and release the lockstep clock."""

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
            reset_parser(parser)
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

    def handshake(self) -> None:
        """Before a flight's first event: the SITL heard (any frame of the vehicle's system,
        not only its 1 Hz HEARTBEAT: a peer of a shared GCS link is answered from the moment it
        is heard), the companion listening (it must be before the first set-point is routed to
        it), and the position and attitude streamed every control period."""
        self.wait_heard(AUTOPILOT_COMPID, 30.0, "the SITL's first frames")
        self.wait_heard(COMPANION_COMPID, 30.0, "the companion's first frames (routed by the SITL)")
        for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE):
            self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, self.dt * 1e6)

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
        self.link.send(self.link.tx.set_position_target_local_ned_encode(
            int(t * 1000), self.sysid, COMPANION_COMPID, M.MAV_FRAME_LOCAL_NED, POSITION_YAW_MASK,
            x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0))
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
                              mav_string(m.param_id) == name, 10.0, f"PARAM_VALUE {name}")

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
