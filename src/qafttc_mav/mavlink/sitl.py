"""``qafttc-mav sitl``: the vehicle. The QBall-X4 truth model behind an autopilot's MAVLink face.

Links (DESIGN section 1): a GCS link (sends to 14550+i from 18570+i) and an offboard link (sends
to the companion at 14540+i from 14580+i). Everything from one link is routed to the other,
except what is addressed to this component only.

Lockstep: state k is sent as ODOMETRY and the plant advances only when HIL_ACTUATOR_CONTROLS with
the same ``time_usec`` arrives. A scenario driver can hold the clock with ``MAV_CMD_USER_1``
(param1 = hold time in s): the SITL runs up to that control step, stops before applying it and
answers COMMAND_ACK ACCEPTED (IN_PROGRESS on receipt). Whatever the driver sends before its next
hold then takes effect on exactly that step (UDP on loopback keeps the order of one sender).

Real time: the plant advances on the wall clock times ``--speed`` and applies the newest command.
Until the first command it holds hover thrust; when commands stop for SIM_FS_TMO seconds it
applies the LAND failsafe (its own level-attitude, 0.5 m/s descent controller, motors off on
touch-down) and says so in STATUSTEXT; commands arriving again resume offboard control.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import deque
import math
import select
import signal
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from ..errors import LockstepTimeout
from ..params import VehicleConfig
from ..statevec import IF, IPHI, IPHID, IPSI, IPSID, ITH, ITHD, IZ, IZD, VehicleState
from ..vehicle.plant import Plant
from .frames import model_to_ned
from .link import UdpLink

log = logging.getLogger(__name__)

M = mavlink2
COMPID = 1
COMPANION_COMPID = 191
NAN21 = [float("nan")] + [0.0] * 20
DEFAULT_INTERVALS_S = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 0.2,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.05,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 0.1,
    M.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
}
EARTH_RADIUS_M = 6378137.0
# companion frames the vehicle only routes (no target fields, nothing to handle): CRC-checked and
# forwarded to the GCS link without decoding
PASSTHROUGH = frozenset({M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, M.MAVLINK_MSG_ID_HEARTBEAT,
                         M.MAVLINK_MSG_ID_STATUSTEXT})


@dataclass(frozen=True)
class SitlOptions:
    instance: int = 0
    lockstep: bool = False
    speed: float = 1.0
    hold_start: bool = False
    seed: int = 0
    plant: str = "nonlinear"
    delta_a: float = 0.0
    initial_position_m: tuple[float, float, float] = (0.0, 0.0, 1.0)
    gcs_bind: tuple[str, int] | None = None
    gcs_remote: tuple[str, int] | None = None
    offboard_bind: tuple[str, int] | None = None
    offboard_remote: tuple[str, int] | None = None
    lockstep_timeout_s: float = 10.0
    startup_timeout_s: float = 30.0
    failsafe_timeout_s: float = 0.5
    max_time_s: float | None = None
    stats_path: str | None = None          # write timing statistics here on exit
    spin_s: float = 0.002                  # lockstep: spin this long for the answer before sleeping

    @property
    def sysid(self) -> int:
        return 1 + self.instance


@dataclass
class Param:
    name: str
    value: float
    lo: float
    hi: float
    doc: str


class Sitl:
    def __init__(self, vcfg: VehicleConfig, opts: SitlOptions):
        self.vcfg = vcfg
        self.opts = opts
        Plant(vcfg).step(np.full(4, vcfg.vehicle.hover_input))   # compile/load the plant kernel
        i = opts.instance
        self.gcs = UdpLink("gcs", opts.gcs_bind or ("127.0.0.1", 18570 + i),
                           opts.gcs_remote or ("127.0.0.1", 14550 + i), opts.sysid, COMPID)
        self.off = UdpLink("offboard", opts.offboard_bind or ("127.0.0.1", 14580 + i),
                           opts.offboard_remote or ("127.0.0.1", 14540 + i), opts.sysid, COMPID)
        p = vcfg.vehicle
        self.plant = Plant(vcfg, delta_a=opts.delta_a, kind=opts.plant, seed=opts.seed,
                           initial=VehicleState.hover(opts.initial_position_m, p.hover_thrust_n))
        self.dt = p.dt_s
        self.dt_us = int(round(self.dt * 1e6))
        self.k = 0
        self.intervals = dict(DEFAULT_INTERVALS_S)
        self.next_send = {mid: 0.0 for mid in self.intervals}
        self.hold_t: float | None = 0.0 if opts.hold_start else None
        self.hold_acked = False
        self.command: np.ndarray | None = None        # last valid command (PWM inputs)
        self.command_step: int | None = None          # time_usec // dt_us of that command
        self.last_command_wall: float | None = None
        self.armed = False
        self.failsafe = False
        self.stop = False
        self.boot_wall = time.monotonic()
        self.params = self._make_params()
        self.param_names = list(self.params)
        self.announced_crash = False
        self.started = False
        self._ned, self._ned_k = None, -1
        self._state_buf, self._state_k = b"", -1
        self._applied: deque = deque(maxlen=8)      # inputs of the last periods (ACTUATOR_OUTPUT_STATUS)
        self._systems = {"gcs": set(), "offboard": set()}   # system ids heard on each link
        self._last_routed_hil = -1
        # timing statistics, kept only with --stats (a long real-time session must not grow):
        # physics_s plant.step per step; critical_s (lockstep) command in -> next state out;
        # offpath_s (lockstep) GCS streams after the state; wait_s (lockstep) waiting for the
        # command; tick_late_s (real time) actual - scheduled tick; latency_s (real time) state
        # sent -> its command received
        self.stats = ({k: [] for k in ("physics_s", "critical_s", "offpath_s", "wait_s",
                                       "tick_late_s", "latency_s")}
                      if opts.stats_path else None)
        self.missed = 0                        # real time: ticks without the previous answer
        self._t_cmd: float | None = None
        self._sent_at: dict[int, float] = {}
        self._hold_link = self._hold_msg = None
        self._idle_hb = 0.0

    # ------------------------------------------------------------------ parameters
    def _make_params(self) -> dict[str, Param]:
        v, n = self.vcfg.vehicle, self.vcfg.noise
        ps = [Param(f"SIM_MOT{i}_LOE", 0.0, 0.0, 1.0, f"LOE factor gamma of motor {i} (eq. 8)")
              for i in range(1, 5)]
        ps += [
            Param("SIM_MASS_KG", v.mass_kg, 0.5, 5.0, "vehicle mass"),
            Param("SIM_IXX", v.ixx_kgm2, 0.001, 1.0, "roll inertia kg m^2"),
            Param("SIM_IYY", v.iyy_kgm2, 0.001, 1.0, "pitch inertia kg m^2"),
            Param("SIM_IZZ", v.izz_kgm2, 0.001, 1.0, "yaw inertia kg m^2"),
            Param("SIM_ARM_L", v.arm_length_m, 0.05, 1.0, "arm length L m"),
            Param("SIM_THR_K", v.thrust_gain_n, 10.0, 1000.0, "thrust gain K N per PWM unit"),
            Param("SIM_MOT_BW", v.motor_bandwidth_radps, 1.0, 200.0, "motor bandwidth rad/s"),
            Param("SIM_YAW_KY", v.yaw_moment_coeff_m, 0.0, 0.5, "yaw moment per thrust m"),
            Param("SIM_DRAG_LIN", v.drag_translational_nspm[0], 0.0, 5.0, "translational drag"),
            Param("SIM_DELTA_A", self.opts.delta_a, -0.8, 0.8, "model uncertainty dA = x A"),
            Param("SIM_NOISE_POS", n.position_m, 0.0, 1.0, "position noise sigma m"),
            Param("SIM_NOISE_VEL", n.velocity_mps, 0.0, 1.0, "velocity noise sigma m/s"),
            Param("SIM_NOISE_ATT", n.attitude_rad, 0.0, 1.0, "attitude noise sigma rad"),
            Param("SIM_NOISE_RATE", n.rate_radps, 0.0, 1.0, "rate noise sigma rad/s"),
            Param("SIM_FS_TMO", self.opts.failsafe_timeout_s, 0.05, 60.0,
                  "offboard link-loss failsafe timeout s (real time)"),
        ]
        return {p.name: p for p in ps}

    def _apply_param(self, name: str, value: float) -> None:
        if name.startswith("SIM_MOT") and name.endswith("_LOE"):
            self._set_loe(int(name[7]), value)
            return
        if name == "SIM_FS_TMO":              # read where it is used, not a plant parameter
            return
        pv = {k: p.value for k, p in self.params.items()}
        v = self.plant.cfg.vehicle
        vehicle = dataclasses.replace(
            v, mass_kg=pv["SIM_MASS_KG"], ixx_kgm2=pv["SIM_IXX"], iyy_kgm2=pv["SIM_IYY"],
            izz_kgm2=pv["SIM_IZZ"], arm_length_m=pv["SIM_ARM_L"], thrust_gain_n=pv["SIM_THR_K"],
            motor_bandwidth_radps=pv["SIM_MOT_BW"], yaw_moment_coeff_m=pv["SIM_YAW_KY"],
            drag_translational_nspm=(pv["SIM_DRAG_LIN"],) * 3)
        noise = dataclasses.replace(self.plant.cfg.noise, position_m=pv["SIM_NOISE_POS"],
                                    velocity_mps=pv["SIM_NOISE_VEL"],
                                    attitude_rad=pv["SIM_NOISE_ATT"], rate_radps=pv["SIM_NOISE_RATE"])
        self.plant.reconfigure(vehicle, pv["SIM_DELTA_A"], noise)

    def _set_loe(self, motor: int, loe: float) -> None:
        self.plant.set_loe(motor, loe)
        self.params[f"SIM_MOT{motor}_LOE"].value = loe
        t = self.k * self.dt
        text = f"FAULT m{motor} LOE {loe:.3f} t={t:.3f}"
        log.info("%s", text)
        self.statustext(text, M.MAV_SEVERITY_WARNING if loe > 0 else M.MAV_SEVERITY_INFO)

    def _param_value(self, name: str):
        p = self.params[name]
        return self.gcs.tx.param_value_encode(name.encode(), p.value, M.MAV_PARAM_TYPE_REAL32,
                                              len(self.params), self.param_names.index(name))

    def _send_param(self, name: str, links) -> None:
        msg = self._param_value(name)
        for link in links:
            link.send(msg)

    # ------------------------------------------------------------------ outputs
    def statustext(self, text: str, severity=M.MAV_SEVERITY_INFO) -> None:
        msg = self.gcs.tx.statustext_encode(severity, text[:50].encode())
        self.gcs.send(msg)
        self.off.send(msg)

    def _time_boot_ms(self) -> int:
        return int(round(self.k * self.dt * 1000))

    def _system_status(self) -> int:
        if self.plant.crashed:
            return M.MAV_STATE_EMERGENCY
        if np.any(self.plant.gamma > 0) or self.failsafe:
            return M.MAV_STATE_CRITICAL
        return M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY

    def _msg(self, mid: int):
        tx = self.gcs.tx
        if self._ned_k != self.k:
            self._ned, self._ned_k = model_to_ned(self.plant.x), self.k
        ned = self._ned
        tb = self._time_boot_ms()
        p = self.plant.params
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
            if self.armed:
                base |= M.MAV_MODE_FLAG_SAFETY_ARMED
            return tx.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_GENERIC, base, 0,
                                       self._system_status())
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL |
                       M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
            health = sensors & ~(M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                                 if np.any(self.plant.gamma > 0) else 0)
            c = [self.gcs.counters, self.off.counters]
            recv = sum(x.datagrams for x in c)
            dropped = sum(x.dropped for x in c)
            drop_rate = int(min(10000, 10000 * dropped / recv)) if recv else 0
            return tx.sys_status_encode(sensors, sensors, health, 0, 12600, -1, -1, drop_rate,
                                        min(65535, dropped),
                                        min(65535, sum(x.bad_data for x in c)),
                                        min(65535, sum(x.truncated for x in c)),
                                        min(65535, sum(x.wrong_target for x in c)),
                                        min(65535, sum(x.rejected for x in c)))
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            return tx.attitude_encode(tb, *ned.euler, *ned.rates)
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return tx.local_position_ned_encode(tb, *ned.pos, *ned.vel)
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            h = self.vcfg.home
            lat = h.lat_deg + math.degrees(ned.pos[0] / EARTH_RADIUS_M)
            lon = h.lon_deg + math.degrees(ned.pos[1] / (EARTH_RADIUS_M * math.cos(math.radians(h.lat_deg))))
            hdg = int(round(math.degrees(ned.euler[2]) % 360 * 100)) % 36000
            return tx.global_position_int_encode(
                tb, int(round(lat * 1e7)), int(round(lon * 1e7)),
                int(round((h.alt_m - ned.pos[2]) * 1000)), int(round(-ned.pos[2] * 1000)),
                *(int(round(max(-32767, min(32767, v * 100)))) for v in ned.vel), hdg)
        if mid == M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            u = self.plant.u_applied
            pwm = [int(round(1000 + 1000 * min(max(v / p.pwm_input_max, 0.0), 1.0))) for v in u]
            return tx.servo_output_raw_encode((self.k * self.dt_us) & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0)
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT |
                    M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT |
                    M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
            return tx.autopilot_version_encode(caps, 0x00010000, 0, 0, 0, [0] * 8, [0] * 8,
                                               [0] * 8, 0, 0, 0x51BA11 + self.opts.instance)
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            h = self.vcfg.home
            return tx.home_position_encode(int(round(h.lat_deg * 1e7)), int(round(h.lon_deg * 1e7)),
                                           int(round(h.alt_m * 1000)), 0.0, 0.0, 0.0,
                                           [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                           self.k * self.dt_us)
        if mid == M.MAVLINK_MSG_ID_ODOMETRY:
            y = self.plant.measure()
            mn = model_to_ned(y)
            return self.off.tx.odometry_encode(
                self.k * self.dt_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *mn.pos, mn.q,
                *mn.vel_body, *mn.rates, NAN21, NAN21, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)
        return None

    def _streams(self) -> None:
        t = self.k * self.dt
        for mid, interval in self.intervals.items():
            if interval is None or interval <= 0:
                continue
            if t + 1e-9 >= self.next_send[mid]:
                self.gcs.queue(self._msg(mid))
                self.next_send[mid] += interval
                if self.next_send[mid] <= t + 1e-9:
                    self.next_send[mid] = t + interval

    def _applied_inputs(self):
        """ACTUATOR_OUTPUT_STATUS sent with (before) the ODOMETRY of step k: the inputs the
        plant applied in the periods before it, so that the companion's estimator uses what the
        vehicle really did (a lost or late command makes the vehicle hold its last one).
        ``actuator[4 j + i]`` is motor i+1's input over [t_k - (j+1) dt, t_k - j dt] on the
        HIL_ACTUATOR_CONTROLS scale (0..1), j = 0..7 (newest first); ``active`` has a bit per
        filled entry (none before the first step)."""
        umax = self.plant.params.pwm_input_max
        vals = [math.nan] * 32
        active = 0
        for j, u in enumerate(reversed(self._applied)):
            for i in range(4):
                vals[4 * j + i] = float(u[i]) / umax
                active |= 1 << (4 * j + i)
        return self.off.tx.actuator_output_status_encode(self.k * self.dt_us, active, vals)

    def _advance(self, u) -> None:
        """One control period of the plant with input ``u``; remember what it applied."""
        self.plant.step(u)
        self._applied.append(self.plant.u_applied.copy())

    def _send_state(self) -> None:
        """ODOMETRY of step k. A resend repeats the same frame: drawing a new noisy measurement
        would shift the noise sequence (and make the run differ from ``simulate``)."""
        if self._state_k != self.k:
            self._state_buf = (self.off.pack(self._applied_inputs()) +
                               self.off.pack(self._msg(M.MAVLINK_MSG_ID_ODOMETRY)))
            self._state_k = self.k
        self.off.send_raw(self._state_buf)      # after anything queued for the companion

    # ------------------------------------------------------------------ input
    def poll(self, timeout: float, spin_s: float = 0.0) -> None:
        """Wait up to ``timeout`` for input on either link and handle all of it (``spin_s``:
        first spin on the offboard link, see UdpLink.wait_readable)."""
        if spin_s > 0.0 and self.off.wait_readable(spin_s, spin_s):
            r = [self.off]
        else:
            try:
                r, _, _ = select.select([self.gcs, self.off], [], [], max(0.0, timeout - spin_s))
            except InterruptedError:
                return
        for link in r:
            other = self.off if link is self.gcs else self.gcs
            for msg, raw, _peer in link.receive(PASSTHROUGH if link is self.off else frozenset()):
                if msg is None:               # routed unread (see PASSTHROUGH)
                    other.queue_raw(raw)
                    continue
                try:
                    self._handle(link, other, msg, raw)
                except Exception:  # a handler bug must never stop the vehicle
                    link.counters.count("rejected", "handler error")
                    log.exception("%s: error handling %s", link.name, msg.get_type())

    def _targets_me(self, link, msg) -> tuple[bool, bool]:
        """(handle here, forward) following MAVLink routing rules."""
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        me = self.opts.sysid
        if ts is None:                       # broadcast message without a target
            return True, True
        if ts not in (0, me):
            other = self.off if link is self.gcs else self.gcs
            if ts in self._systems[other.name]:
                return False, True           # routed to the system on the other link
            link.counters.count("wrong_target", f"target system {ts}")
            log.info("%s: dropped %s for unknown system %d", link.name, msg.get_type(), ts)
            return False, False
        if tc in (None, 0):
            return True, True
        if tc == COMPID:
            return True, False
        return False, True                   # e.g. the companion's component

    def _handle(self, link, other, msg, raw) -> None:
        mtype = msg.get_type()
        if msg.get_srcSystem() == self.opts.sysid and msg.get_srcComponent() == COMPID:
            return                            # our own echo
        self._systems[link.name].add(msg.get_srcSystem())
        if mtype == "HIL_ACTUATOR_CONTROLS" and link is self.off:
            # one per control step on the GCS link, even when a resent state was answered twice
            if msg.time_usec == self._last_routed_hil:
                self._on_controls(link, msg)
                return
            self._last_routed_hil = msg.time_usec
        here, forward = self._targets_me(link, msg)
        if forward:
            other.queue_raw(raw)          # leaves with the next flush, in order
        if not here:
            return
        if mtype == "HIL_ACTUATOR_CONTROLS" and link is self.off:
            self._on_controls(link, msg)
        elif mtype == "COMMAND_LONG":
            self._on_command(link, msg)
        elif mtype == "COMMAND_INT":
            link.send(link.tx.command_ack_encode(msg.command, M.MAV_RESULT_UNSUPPORTED, 0, 0,
                                                 msg.get_srcSystem(), msg.get_srcComponent()))
        elif mtype == "PARAM_REQUEST_LIST":
            for name in self.param_names:
                link.send(self._param_value(name))
        elif mtype == "PARAM_REQUEST_READ":
            self._on_param_read(link, msg)
        elif mtype == "PARAM_SET":
            self._on_param_set(link, msg)
        elif mtype == "MISSION_REQUEST_LIST":
            link.send(link.tx.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                   getattr(msg, "mission_type", 0)))
        elif mtype == "TIMESYNC" and msg.tc1 == 0:
            link.send(link.tx.timesync_encode(int(time.monotonic() * 1e9), msg.ts1))

    def _on_controls(self, link, msg) -> None:
        umax = self.plant.params.pwm_input_max
        c = list(msg.controls[:4])
        if not all(math.isfinite(v) for v in c):
            link.counters.count("rejected", "non-finite controls")
            log.warning("rejected HIL_ACTUATOR_CONTROLS with non-finite controls %s", c)
            return
        if not all(0.0 <= v <= 1.0 for v in c):
            link.counters.count("rejected", "controls out of [0, 1] (clamped)")
            log.warning("clamped HIL_ACTUATOR_CONTROLS out of [0, 1]: %s", c)
            c = [min(max(v, 0.0), 1.0) for v in c]
        self.command = np.array(c) * umax
        self.command_step = int(round(msg.time_usec / self.dt_us))
        sent = self._sent_at.pop(self.command_step, None)
        if sent is not None and self.command_step > 50:
            self._stat("latency_s", time.perf_counter() - sent)
        self.last_command_wall = time.monotonic()
        self.armed = bool(msg.mode & M.MAV_MODE_FLAG_SAFETY_ARMED) or any(v > 0 for v in c)

    def _ack(self, link, msg, result, progress=0) -> None:
        link.send(link.tx.command_ack_encode(msg.command, result, progress, 0,
                                             msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_command(self, link, msg) -> None:
        cmd = msg.command
        vals = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        # only the parameters a command uses must be finite (MAVSDK sends NaN in unused ones)
        used = {M.MAV_CMD_REQUEST_MESSAGE: 1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: 1,
                M.MAV_CMD_SET_MESSAGE_INTERVAL: 2, M.MAV_CMD_INJECT_FAILURE: 3,
                M.MAV_CMD_COMPONENT_ARM_DISARM: 1, M.MAV_CMD_USER_1: 1}.get(cmd, 0)
        if not all(math.isfinite(v) for v in vals[:used]):
            link.counters.count("rejected", "non-finite command parameter")
            log.warning("rejected COMMAND_LONG %d with non-finite parameters %s", cmd, vals[:used])
            self._ack(link, msg, M.MAV_RESULT_DENIED)
            return
        if cmd == M.MAV_CMD_REQUEST_MESSAGE or cmd in (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                                                        M.MAV_CMD_REQUEST_PROTOCOL_VERSION):
            # PROTOCOL_VERSION (300) is no longer defined by pymavlink's dialects, so it cannot be
            # framed: requests for it get UNSUPPORTED, and MAVLink 2 support is advertised in
            # AUTOPILOT_VERSION.capabilities (MAV_PROTOCOL_CAPABILITY_MAVLINK2).
            mid = {M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                   M.MAV_CMD_REQUEST_PROTOCOL_VERSION: 300}.get(cmd, int(vals[0]))
            out = self._msg(mid) if mid != M.MAVLINK_MSG_ID_ODOMETRY else None
            if out is None:
                self._ack(link, msg, M.MAV_RESULT_UNSUPPORTED)
                return
            self._ack(link, msg, M.MAV_RESULT_ACCEPTED)
            link.send(out)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, us = int(vals[0]), vals[1]
            if mid not in DEFAULT_INTERVALS_S:
                self._ack(link, msg, M.MAV_RESULT_UNSUPPORTED)
                return
            if us == 0:
                self.intervals[mid] = DEFAULT_INTERVALS_S[mid]
            elif us < 0:
                self.intervals[mid] = None
            else:
                self.intervals[mid] = max(us * 1e-6, self.dt)
            self.next_send[mid] = self.k * self.dt
            self._ack(link, msg, M.MAV_RESULT_ACCEPTED)
        elif cmd == M.MAV_CMD_INJECT_FAILURE:
            unit, ftype, inst = int(vals[0]), int(vals[1]), int(vals[2])
            if unit != M.FAILURE_UNIT_SYSTEM_MOTOR or ftype not in (M.FAILURE_TYPE_OK, M.FAILURE_TYPE_OFF) \
                    or not 0 <= inst <= 4:
                self._ack(link, msg, M.MAV_RESULT_UNSUPPORTED)
                return
            loe = 1.0 if ftype == M.FAILURE_TYPE_OFF else 0.0
            motors = range(1, 5) if inst == 0 else (inst,)
            for m in motors:
                self._set_loe(m, loe)
            self._ack(link, msg, M.MAV_RESULT_ACCEPTED)
        elif cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if vals[0] >= 0.5:
                self.armed = True
                self._ack(link, msg, M.MAV_RESULT_ACCEPTED)
            elif self.plant.on_ground or (math.isfinite(vals[1]) and int(vals[1]) == 21196):
                self.armed = False
                self.command = np.zeros(4)
                self._ack(link, msg, M.MAV_RESULT_ACCEPTED)
            else:
                self._ack(link, msg, M.MAV_RESULT_DENIED)
        elif cmd == M.MAV_CMD_USER_1:
            if not self.opts.lockstep or not math.isfinite(vals[0]) or vals[0] < 0:
                self._ack(link, msg, M.MAV_RESULT_DENIED)
                return
            self.hold_t = float(vals[0])
            self.hold_acked = False
            self._hold_link = link
            self._hold_msg = msg
            self._ack(link, msg, M.MAV_RESULT_IN_PROGRESS)
        else:
            self._ack(link, msg, M.MAV_RESULT_UNSUPPORTED)

    def _on_param_read(self, link, msg) -> None:
        if msg.param_index >= 0:
            if msg.param_index >= len(self.param_names):
                link.counters.count("rejected", "param index out of range")
                return
            link.send(self._param_value(self.param_names[msg.param_index]))
            return
        name = _param_id(msg.param_id)
        if name not in self.params:
            link.counters.count("rejected", "unknown parameter")
            log.warning("PARAM_REQUEST_READ of unknown parameter %r", name)
            self.statustext(f"unknown parameter {name}"[:50], M.MAV_SEVERITY_WARNING)
            return
        link.send(self._param_value(name))

    def _on_param_set(self, link, msg) -> None:
        name = _param_id(msg.param_id)
        if name not in self.params:
            link.counters.count("rejected", "unknown parameter")
            log.warning("PARAM_SET of unknown parameter %r rejected", name)
            self.statustext(f"PARAM_SET rejected: unknown {name}"[:50], M.MAV_SEVERITY_WARNING)
            return
        p = self.params[name]
        v = float(msg.param_value)
        if not math.isfinite(v) or not p.lo <= v <= p.hi:
            link.counters.count("rejected", "parameter out of range")
            log.warning("PARAM_SET %s=%r rejected (range %g..%g)", name, v, p.lo, p.hi)
            self.statustext(f"{name} {v:g} out of [{p.lo:g},{p.hi:g}]"[:50], M.MAV_SEVERITY_WARNING)
            self._send_param(name, (link,))
            return
        p.value = v
        try:
            self._apply_param(name, v)
        except ValueError as exc:
            link.counters.count("rejected", "parameter not applicable")
            log.warning("PARAM_SET %s=%r not applicable: %s", name, v, exc)
        self._send_param(name, (self.gcs, self.off))

    # ------------------------------------------------------------------ main loops
    def _check_crash(self) -> None:
        if self.plant.crashed and not self.announced_crash:
            self.announced_crash = True
            self.statustext(f"CRASH {self.plant.crash_reason} t={self.k * self.dt:.3f}",
                            M.MAV_SEVERITY_EMERGENCY)

    def _at_hold(self) -> bool:
        return self.hold_t is not None and self.k * self.dt >= self.hold_t - 1e-9

    def run(self) -> int:
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        log.info("SITL instance %d: GCS %s -> %s, offboard %s -> %s, %s", self.opts.instance,
                 self.gcs.address, self.gcs.remote, self.off.address, self.off.remote,
                 "lockstep" if self.opts.lockstep else f"real time x{self.opts.speed}")
        try:
            return self._lockstep() if self.opts.lockstep else self._realtime()
        finally:
            self.gcs.close()
            self.off.close()
            if self.stats is not None:
                from .link import write_stats
                write_stats(self.opts.stats_path, {**self.stats, "missed": [self.missed],
                                                   "ticks": [len(self.stats["tick_late_s"])]})

    def _on_signal(self, *_):
        self.stop = True

    def _done(self) -> bool:
        return self.stop or (self.opts.max_time_s is not None and
                             self.k * self.dt >= self.opts.max_time_s - 1e-9)

    def _lockstep(self) -> int:
        while not self._done():
            # the driver's hold: stop before step k, say so, wait for the next hold
            last_input = time.monotonic()
            while self._at_hold() and not self.stop:
                self.gcs.flush()
                self.off.flush()
                if not self.hold_acked and self._hold_msg is not None:
                    self._ack(self._hold_link, self._hold_msg, M.MAV_RESULT_ACCEPTED, 100)
                    self.hold_acked = True
                self._streams_idle()
                before = self.gcs.counters.datagrams + self.off.counters.datagrams
                self.poll(0.5)
                if self.gcs.counters.datagrams + self.off.counters.datagrams != before:
                    last_input = time.monotonic()
                elif time.monotonic() - last_input > max(self.opts.startup_timeout_s, 60.0):
                    raise LockstepTimeout("lockstep: the driver holding the clock went silent")
            if self.stop:
                break
            self.poll(0.0)
            self._send_state()            # first: the companion starts computing at once
            t_sent = time.perf_counter()
            if self._t_cmd is not None:
                self._stat("critical_s", t_sent - self._t_cmd)
            self._streams()               # GCS telemetry of the same step meanwhile; it leaves
            self.gcs.flush_if_due(0.02)   # with the routed frames every 20 ms of wall time
            self._stat("offpath_s", time.perf_counter() - t_sent)
            wait_start = last_send = time.monotonic()
            limit = self.opts.startup_timeout_s if not self.started else self.opts.lockstep_timeout_s
            t_wait = time.perf_counter()
            while self.command_step != self.k and not self.stop:
                self.poll(0.2, spin_s=self.opts.spin_s)
                now = time.monotonic()
                if self.command_step == self.k:
                    break
                if now - wait_start > limit:
                    raise LockstepTimeout(
                        f"lockstep: no HIL_ACTUATOR_CONTROLS for t={self.k * self.dt:.3f} s "
                        f"within {limit:.0f} s (is the companion running on {self.off.remote}?)")
                if now - last_send > 0.5:
                    self._send_state()    # lost on the way? send the same state again
                    last_send = now
            if self.stop:
                break
            self._stat("wait_s", time.perf_counter() - t_wait)
            self.started = True
            t0 = time.perf_counter()
            self._advance(self.command)
            self._stat("physics_s", time.perf_counter() - t0)
            self.k += 1
            self._check_crash()
            self._t_cmd = t0
        return 0

    def _stat(self, key: str, value: float) -> None:
        if self.stats is not None:
            self.stats[key].append(value)

    def _streams_idle(self) -> None:
        """While held, keep the heartbeat going on the wall clock (a GCS must not time out)."""
        now = time.monotonic()
        if now - self._idle_hb >= 1.0:
            self._idle_hb = now
            self.gcs.send(self._msg(M.MAVLINK_MSG_ID_HEARTBEAT))

    def _realtime(self) -> int:
        period = self.dt / self.opts.speed
        next_tick = time.monotonic()
        while not self._done():
            now = time.monotonic()
            while now < next_tick and not self.stop:
                # spin briefly for the answer to the state just sent (a sleeping vCPU adds
                # milliseconds of wake-up latency), then sleep until the next tick
                waiting = self.k > 0 and self.command_step != self.k - 1
                self.poll(next_tick - now, spin_s=self.opts.spin_s if waiting else 0.0)
                now = time.monotonic()
            self._stat("tick_late_s", now - next_tick)
            # the answer to the previous state did not come (the first second is start-up)
            if self.k > 50 and (self.command_step is None or self.command_step < self.k - 1):
                self.missed += 1
            next_tick += period
            if now - next_tick > 1.0:        # fell far behind (suspended): do not burst
                next_tick = now + period
            u = self._realtime_input(now)
            self._send_state()
            self._sent_at[self.k] = time.perf_counter()
            self._sent_at.pop(self.k - 50, None)
            self._streams()
            self.gcs.flush()
            self.off.flush()
            t0 = time.perf_counter()
            self._advance(u)
            self._stat("physics_s", time.perf_counter() - t0)
            self.k += 1
            self._check_crash()
        return 0

    def _realtime_input(self, now: float) -> np.ndarray:
        p = self.plant.params
        timeout = self.params["SIM_FS_TMO"].value / self.opts.speed
        if self.last_command_wall is None:
            if now - self.boot_wall > self.opts.startup_timeout_s:
                return self._failsafe_input("no offboard commands since start")
            return np.full(4, p.hover_input)
        if now - self.last_command_wall > timeout:
            return self._failsafe_input("offboard link lost")
        if self.failsafe:
            self.failsafe = False
            self.statustext("Failsafe cleared: offboard control resumed", M.MAV_SEVERITY_NOTICE)
        return self.command

    def _failsafe_input(self, why: str) -> np.ndarray:
        if not self.failsafe:
            self.failsafe = True
            self.statustext(f"Failsafe: {why}, landing", M.MAV_SEVERITY_CRITICAL)
            log.warning("failsafe: %s, landing", why)
        return land_controller(self.plant.measure(), self.plant.params, self.plant.on_ground)


def land_controller(y: np.ndarray, p, on_ground: bool) -> np.ndarray:
    """The SITL's own LAND failsafe: level attitude, yaw rate damping, 0.5 m/s descent, motors off
    on the ground. A plain PD on the measured state with the allocation of eq. 2 inverted."""
    if on_ground:
        return np.zeros(4)
    u1 = p.mass_kg * (p.gravity_mps2 + 2.0 * (-0.5 - y[IZD])) / max(math.cos(y[IPHI]) * math.cos(y[ITH]), 0.5)
    m_roll = p.ixx_kgm2 * (-36.0 * y[IPHI] - 12.0 * y[IPHID])
    m_pitch = p.iyy_kgm2 * (-36.0 * y[ITH] - 12.0 * y[ITHD])
    m_yaw = p.izz_kgm2 * (-2.0 * y[IPSID])
    L, ky = p.arm_length_m, max(p.yaw_moment_coeff_m, 1e-6)
    # U1 = sum F, U2 = L (F3 - F4), U3 = L (F1 - F2), U4 = Ky (F1 + F2 - F3 - F4)
    a = u1 / 4 + m_yaw / (4 * ky)
    b = u1 / 4 - m_yaw / (4 * ky)
    f = np.array([a + m_pitch / (2 * L), a - m_pitch / (2 * L), b + m_roll / (2 * L),
                  b - m_roll / (2 * L)])
    return np.clip(f / p.thrust_gain_n, 0.0, p.pwm_input_max)


def _param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()


__all__ = ["Sitl", "SitlOptions", "land_controller", "IF", "IPSI", "IZ"]
