"""``qafttc-mav sitl``: the vehicle. The QBall-X4 truth model behind an autopilot's MAVLink face.

Links (docs/architecture.md, ports in ports.py): a GCS link and an offboard link to the companion.
The face is a set of services, one concern each, composed here:

- :mod:`.router`          what arrives on either link, and where it goes
- :mod:`.params_service`  the parameter protocol (SIM_* and the navigator's parameters)
- :mod:`.commands`        COMMAND_LONG / COMMAND_INT with truthful COMMAND_ACKs
- :mod:`.missions`        the MISSION_INT protocol
- :mod:`..autopilot.navigator`  arming, land detection, modes, missions -> the set-point
- :mod:`.streams`         telemetry messages and their intervals
- :mod:`.clock`           simulated time and the lockstep hold

This module keeps the plant and the two loops. Each control period the companion gets, in one
datagram: the navigator's set-point (SET_POSITION_TARGET_LOCAL_NED, when it changed and once a
second), the vehicle's HEARTBEAT and EXTENDED_SYS_STATE (when they changed and once a second),
ACTUATOR_OUTPUT_STATUS (the inputs applied in the last 8 periods) and ODOMETRY (the state).

Motors: disarmed, they are off and the companion's commands are not applied; armed on the
ground, they idle; otherwise they take the companion's command (the AFTTCS flies every mode).

Real time: the plant advances on the wall clock times ``--speed`` and applies the newest command.
Until the first command a vehicle started in the air holds hover thrust; when commands stop for
SIM_FS_TMO seconds the SITL's own failsafe controller takes over and says so in STATUSTEXT: it
holds the position (HOLD) for COM_FAIL_ACT_T seconds, as PX4 delays its failsafe action, then
lands there (LAND: 0.5 m/s descent, motors off on touch-down); commands arriving again resume
control by the companion, in the mode it had.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import signal
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from ..autopilot.navigator import Landed, NavSettings, Navigator, VehicleView
from ..errors import LockstepTimeout
from ..model.battery import battery_initial, battery_step
from ..params import VehicleConfig
from ..statevec import (IF, IPHI, IPHID, IPSI, IPSID, ITH, ITHD, IX, IXD, IY, IYD, IZ, IZD,
                        VehicleState)
from ..vehicle.plant import Plant
from .clock import Clock
from .commands import CommandService
from ..mavlink.frames import model_to_ned, predicted_count
from ..mavlink.link import UdpLink
from .missions import MissionService
from .params_service import Param, ParamService
from .router import COMPANION_COMPID, COMPID, Router
from .streams import Streams

log = logging.getLogger(__name__)

M = mavlink2
NAN21 = [float("nan")] + [0.0] * 20
IDLE_FRACTION = 0.1           # armed on the ground: each motor at 10 % of its hover input
COMPANION_FRESH_S = 1.0       # pre-arm: a command from the companion within this long (wall)
SP_MASK = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE |
           M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE |
           M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE |
           M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


@dataclass(frozen=True)
class SitlOptions:
    instance: int = 0
    lockstep: bool = False
    speed: float = 1.0
    hold_start: bool = False
    seed: int = 0
    plant: str = "nonlinear"
    delta_a: float = 0.0
    initial_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_in_air: bool = False             # a scenario's start: armed, flying, GUIDED
    gcs_bind: tuple[str, int] | None = None
    gcs_remote: tuple[str, int] | None = None
    offboard_bind: tuple[str, int] | None = None
    offboard_remote: tuple[str, int] | None = None
    lockstep_timeout_s: float = 10.0
    startup_timeout_s: float = 30.0
    failsafe_timeout_s: float = 0.5
    max_time_s: float | None = None
    stats_path: str | None = None          # write timing statistics here on exit
    counters_path: str | None = None       # every link's counters (JSON), 1 Hz and on exit
    spin_s: float = 0.002                  # lockstep: spin this long for the answer before sleeping
    signing_key: str | None = None         # MAVLink 2 signing on both links (signing.py)
    allow_unsafe_params: bool = False      # let safety parameters change while flying

    @property
    def sysid(self) -> int:
        return 1 + self.instance


# the failsafe's hold before it lands (PX4's COM_FAIL_ACT_T, whose default is 5 s): long enough
# for a restarted companion (1.3 s to start) to take over where the vehicle was; shorter than
# PX4's because the SITL's own controller has no integral action and does not know a fault
FAILSAFE_HOLD_S = 3.0


class Sitl:
    def __init__(self, vcfg: VehicleConfig, opts: SitlOptions):
        from ..mavlink.ports import instance_ports
        self.vcfg = vcfg
        self.opts = opts
        Plant(vcfg).step(np.full(4, vcfg.vehicle.hover_input))   # compile/load the plant kernel
        ports = instance_ports(opts.instance)
        self.gcs = UdpLink("gcs", opts.gcs_bind or ("127.0.0.1", ports.gcs_local),
                           opts.gcs_remote or ("127.0.0.1", ports.gcs_remote), opts.sysid, COMPID)
        # the offboard link talks to the configured companion only (it learns no peers)
        self.off = UdpLink("offboard", opts.offboard_bind or ("127.0.0.1", ports.offboard_local),
                           opts.offboard_remote or ("127.0.0.1", ports.companion), opts.sysid, COMPID,
                           learn_peers=False)
        # one rate-limited log for the whole vehicle: a flood on every port still writes at
        # most a line a second (plus each reason's first)
        self.off.quiet = self.gcs.quiet
        self.signer = None
        if opts.signing_key:
            from ..mavlink.signing import Signer
            self.signer = Signer(opts.signing_key, f"sitl{opts.instance}")
            self.signer.attach(self.gcs, 1)
            self.signer.attach(self.off, 2)
        p = vcfg.vehicle
        thrust0 = p.hover_thrust_n if opts.start_in_air else 0.0
        self.plant = Plant(vcfg, delta_a=opts.delta_a, kind=opts.plant, seed=opts.seed,
                           initial=VehicleState.hover(opts.initial_position_m, thrust0))
        self.dt = p.dt_s
        self.dt_us = int(round(self.dt * 1e6))
        self.clock = Clock(self.dt, opts.lockstep, opts.hold_start)
        self.battery_params = vcfg.battery
        self.battery = battery_initial(vcfg.battery)
        self.streams = Streams(self, self.dt)
        self.nav = Navigator(NavSettings())
        (self.nav.start_in_air if opts.start_in_air else self.nav.start_landed)(self._view())
        self.fdd_mask = 0                              # the companion's diagnosis (router)
        self.last_command_wall: float | None = None
        self.stop = False
        self.boot_wall = time.monotonic()
        self._applied: deque = deque(maxlen=8)      # inputs of the last periods (ACTUATOR_OUTPUT_STATUS)
        self._flight_state()
        self.router = Router(self)
        self.commands = CommandService(self)
        self.missions = MissionService(self)
        self.params = ParamService(self._make_params(), self._apply_param, self.say,
                                   lambda: (self.gcs, self.off), time.monotonic,
                                   locked=lambda: self.nav.flying and not opts.allow_unsafe_params)
        self._state_buf = b""
        # timing statistics, kept only with --stats (a long real-time session must not grow):
        # physics_s plant.step per step; critical_s (lockstep) command in -> next state out;
        # offpath_s (lockstep) GCS streams after the state; wait_s (lockstep) waiting for the
        # command; tick_late_s (real time) actual - scheduled tick; latency_s (real time) state
        # sent -> its command received
        self.stats = ({k: [] for k in ("physics_s", "critical_s", "offpath_s", "wait_s",
                                       "tick_late_s", "latency_s")}
                      if opts.stats_path else None)
        self.missed = 0                        # real time: ticks without the previous answer
        self._sent_at: dict[int, float] = {}
        self._idle_hb = 0.0

    @property
    def k(self) -> int:
        return self.clock.k

    def _flight_state(self) -> None:
        """What one flight accumulates (at start, and again at a reset_flight)."""
        self.command: np.ndarray | None = None        # last valid command (PWM inputs)
        self.command_step: int | None = None          # time_usec // dt_us of that command
        self.plan: list[np.ndarray] = []              # the command and its predicted inputs
        self.held = 0                                 # real time: missed ticks past the plan
        self.failsafe = False
        self._before_failsafe = None                  # (mode, target) the failsafe interrupted
        self._failsafe_xy = None                      # where the failsafe holds
        self._failsafe_z = None                       # the altitude it holds before landing
        self._failsafe_t = 0.0                        # simulated time the failsafe began
        self.announced_crash = False
        self.started = False
        self._applied.clear()
        self._state_k = -1                            # the step whose state is in _state_buf
        self._sent_sp = None                          # the set-point last sent to the companion
        self._sent_status = None                      # (armed, mode, landed) last sent to it
        self._t_cmd: float | None = None

    # ------------------------------------------------------------------ parameters
    def _make_params(self) -> list[Param]:
        v, n, s = self.vcfg.vehicle, self.vcfg.noise, self.nav.settings
        ps = [Param(f"SIM_MOT{i}_LOE", 0.0, 0.0, 1.0, f"LOE factor gamma of motor {i} (eq. 8)")
              for i in range(1, 5)]
        # safety=True: refused while armed and flying (the fault injection of the paper,
        # SIM_MOTn_LOE, and its uncertainty SIM_DELTA_A stay open: they are the experiment)
        ps += [
            Param("SIM_MASS_KG", v.mass_kg, 0.5, 5.0, "vehicle mass", True),
            Param("SIM_IXX", v.ixx_kgm2, 0.001, 1.0, "roll inertia kg m^2", True),
            Param("SIM_IYY", v.iyy_kgm2, 0.001, 1.0, "pitch inertia kg m^2", True),
            Param("SIM_IZZ", v.izz_kgm2, 0.001, 1.0, "yaw inertia kg m^2", True),
            Param("SIM_ARM_L", v.arm_length_m, 0.05, 1.0, "arm length L m", True),
            Param("SIM_THR_K", v.thrust_gain_n, 10.0, 1000.0, "thrust gain K N per PWM unit", True),
            Param("SIM_MOT_BW", v.motor_bandwidth_radps, 1.0, 200.0, "motor bandwidth rad/s", True),
            Param("SIM_YAW_KY", v.yaw_moment_coeff_m, 0.0, 0.5, "yaw moment per thrust m", True),
            Param("SIM_DRAG_LIN", v.drag_translational_nspm[0], 0.0, 5.0, "translational drag", True),
            Param("SIM_DELTA_A", self.opts.delta_a, -0.8, 0.8, "model uncertainty dA = x A"),
            Param("SIM_NOISE_POS", n.position_m, 0.0, 1.0, "position noise sigma m", True),
            Param("SIM_NOISE_VEL", n.velocity_mps, 0.0, 1.0, "velocity noise sigma m/s", True),
            Param("SIM_NOISE_ATT", n.attitude_rad, 0.0, 1.0, "attitude noise sigma rad", True),
            Param("SIM_NOISE_RATE", n.rate_radps, 0.0, 1.0, "rate noise sigma rad/s", True),
            Param("SIM_FS_TMO", self.opts.failsafe_timeout_s, 0.05, 10.0,
                  "offboard link-loss failsafe timeout s (real time)", True),
            Param("COM_FAIL_ACT_T", FAILSAFE_HOLD_S, 0.0, 25.0,
                  "failsafe: hold this long (s) before landing", True),
            Param("MIS_TAKEOFF_ALT", s.takeoff_alt_m, s.alt_min_m, s.alt_max_m, "takeoff altitude m"),
            Param("RTL_RETURN_ALT", s.rtl_alt_m, s.alt_min_m, s.alt_max_m, "RTL altitude m"),
            Param("NAV_ACC_RAD", s.acceptance_radius_m, 0.05, 2.0, "waypoint acceptance radius m"),
            Param("COM_OF_LOSS_T", s.offboard_loss_s, 0.1, 10.0, "offboard set-point loss s -> HOLD"),
            Param("COM_DISARM_LAND", s.disarm_land_s, 0.0, 20.0, "disarm after landing s"),
            Param("COM_DISARM_PRFLT", s.disarm_preflight_s, 1.0, 60.0,
                  "disarm if no take-off within s"),
        ]
        return ps

    NAV_PARAMS = {"MIS_TAKEOFF_ALT": "takeoff_alt_m", "RTL_RETURN_ALT": "rtl_alt_m",
                  "NAV_ACC_RAD": "acceptance_radius_m", "COM_OF_LOSS_T": "offboard_loss_s",
                  "COM_DISARM_LAND": "disarm_land_s", "COM_DISARM_PRFLT": "disarm_preflight_s"}

    def _apply_param(self, name: str, value: float) -> None:
        if name.startswith("SIM_MOT") and name.endswith("_LOE"):
            self.set_loe(int(name[7]), value)
            return
        if name in self.NAV_PARAMS:
            setattr(self.nav.settings, self.NAV_PARAMS[name], value)
            return
        if name in ("SIM_FS_TMO", "COM_FAIL_ACT_T"):   # read where used, not plant parameters
            return
        pv = {k: p.value for k, p in self.params.params.items()}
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

    def set_loe(self, motor: int, loe: float) -> None:
        self.plant.set_loe(motor, loe)
        self.params.params[f"SIM_MOT{motor}_LOE"].value = loe
        text = f"FAULT m{motor} LOE {loe:.3f} t={self.k * self.dt:.3f}"
        log.info("%s", text)
        self.say(text, M.MAV_SEVERITY_WARNING if loe > 0 else M.MAV_SEVERITY_INFO)

    # ------------------------------------------------------------------ a new flight
    def reset_flight(self, seed: int, delta_a: float, position_m, plant: str) -> int:
        """MAV_CMD_USER_2: the vehicle as a fresh ``sitl --lockstep --hold-start --scenario``
        started with this seed, delta A, start position and plant kind would be: a new plant
        (noise stream from ``seed``), time 0, held at 0, faults cleared, armed and hovering at
        the start in GUIDED. The companion restarts its controller when the time goes back to
        0. Only in lockstep, while the clock is held (between flights of a campaign)."""
        if not (self.opts.lockstep and self.clock.at_hold()):
            return M.MAV_RESULT_DENIED
        if not (-0.9 < delta_a < 1.0 and seed >= 0 and all(math.isfinite(v) for v in position_m)
                and position_m[2] >= 0):
            return M.MAV_RESULT_DENIED
        p = self.vcfg.vehicle
        self.plant = Plant(self.vcfg, delta_a=delta_a, kind=plant, seed=seed,
                           initial=VehicleState.hover(tuple(position_m), p.hover_thrust_n))
        for i in range(1, 5):
            self.params.params[f"SIM_MOT{i}_LOE"].value = 0.0
        self.params.params["SIM_DELTA_A"].value = delta_a
        self.clock.k = 0
        self.clock.hold_t = 0.0
        self.clock.hold_acked = True              # this command's ACK is the answer
        self.battery = battery_initial(self.battery_params)
        self.nav = Navigator(self.nav.settings)
        self.nav.start_in_air(self._view())
        self._flight_state()
        self.streams.next_send = {mid: 0.0 for mid in self.streams.intervals}
        self.streams._ned_k = -1
        log.info("new flight: seed %d, delta A %g, start %s, %s plant", seed, delta_a,
                 tuple(position_m), plant)
        return M.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ state for services
    def say(self, text: str, severity=M.MAV_SEVERITY_INFO, links=None) -> None:
        for link in links or (self.gcs, self.off):
            link.send(link.tx.statustext_encode(severity, text[:50].encode()))

    def _view(self) -> VehicleView:
        ned = self.streams.ned()                    # the NED state of step k, computed once
        return VehicleView(self.k * self.dt, ned.pos[0], ned.pos[1], ned.pos[2], ned.vel[2],
                           ned.euler[2], bool(self.plant.on_ground), bool(self.plant.crashed))

    def companion_ok(self) -> bool:
        return (self.last_command_wall is not None and
                time.monotonic() - self.last_command_wall <= COMPANION_FRESH_S * max(1.0, 1 / self.opts.speed))

    def prearm_failures(self) -> list[str]:
        b_ok = self.battery.remaining(self.battery_params) >= self.battery_params.low_remaining
        out = self.nav.prearm_failures(self.companion_ok(), b_ok)
        if self.fdd_mask:
            out.append("motor fault diagnosed")
        if self.failsafe:
            out.append("failsafe active")
        return out

    def landed_state(self) -> Landed:
        return self.nav.landed

    # ------------------------------------------------------------------ companion link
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

    def _companion_status(self) -> bytes:
        """The navigator's set-point and the vehicle's status for the companion, when they
        changed (and once a second): they must precede the state they apply to."""
        out = b""
        tx = self.off
        # once a second, and with every state while the companion is silent (one that starts
        # or restarts gets the set-point and status with its first state)
        refresh = self.k % 50 == 0 or (not self.opts.lockstep and (
            self.last_command_wall is None or time.monotonic() - self.last_command_wall > 0.1))
        status = (self.nav.armed, self.nav.mode, self.nav.landed)
        if status != self._sent_status or refresh:
            self._sent_status = status
            out += tx.pack(self.streams.heartbeat(tx.tx)) + tx.pack(self.streams.extended_sys_state(tx.tx))
        sp = self.nav.target
        if sp is not None and (sp != self._sent_sp or refresh):
            self._sent_sp = sp
            out += tx.pack(tx.tx.set_position_target_local_ned_encode(
                int(round(self.k * self.dt * 1000)), self.opts.sysid, COMPANION_COMPID,
                M.MAV_FRAME_LOCAL_NED, SP_MASK, sp[0], sp[1], sp[2], 0, 0, 0, 0, 0, 0, sp[3], 0))
        return out

    def _odometry(self):
        mn = model_to_ned(self.plant.measure())
        return self.off.tx.odometry_encode(
            self.k * self.dt_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *mn.pos, mn.q,
            *mn.vel_body, *mn.rates, NAN21, NAN21, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)

    def _send_state(self) -> None:
        """ODOMETRY of step k. A resend repeats the same frame: drawing a new noisy measurement
        would shift the noise sequence (and make the run differ from ``simulate``)."""
        if self._state_k != self.k:
            self._state_buf = (self._companion_status() + self.off.pack(self._applied_inputs()) +
                               self.off.pack(self._odometry()))
            self._state_k = self.k
        self.off.send_raw(self._state_buf)      # after anything queued for the companion

    def on_controls(self, link, msg) -> None:
        umax = self.plant.params.pwm_input_max
        step = int(round(msg.time_usec / self.dt_us))
        if step > self.k:
            # an answer to a state not sent yet: a corrupted or forged time, which would
            # otherwise make every true answer after it look stale
            link.counters.count("rejected", "command ahead of the vehicle")
            return
        if self.command_step is not None and step < self.command_step:
            # overtaken on the way by a newer answer (jitter): its plan is older, never use it
            link.counters.count("rejected", "stale command")
            return
        c = self._checked(link, msg.controls[:4], "controls")
        if c is None:
            return
        self.command = np.array(c) * umax
        self.command_step = step
        self.plan = [self.command] + self._predicted(link, msg, umax)
        sent = self._sent_at.pop(self.command_step, None)
        if sent is not None and self.command_step > 50:
            self._stat("latency_s", time.perf_counter() - sent)
        self.last_command_wall = time.monotonic()

    def _checked(self, link, values, what: str) -> list[float] | None:
        """A HIL_ACTUATOR_CONTROLS' ``what`` ("controls" or "predicted controls"): None when one
        is not finite, else clamped to [0, 1]; either counted and logged (rate-limited)."""
        c = list(values)
        if not all(math.isfinite(v) for v in c):
            link.counters.count("rejected", f"non-finite {what}")
            self.router.quiet.warning(f"non-finite {what}", "rejected HIL_ACTUATOR_CONTROLS "
                                      "with non-finite %s %s", what, c)
            return None
        if not all(0.0 <= v <= 1.0 for v in c):
            link.counters.count("rejected", f"{what} out of [0, 1] (clamped)")
            self.router.quiet.warning(f"{what} clamped", "clamped HIL_ACTUATOR_CONTROLS%s out of "
                                      "[0, 1]: %s", "" if what == "controls" else " " + what, c)
            c = [min(max(v, 0.0), 1.0) for v in c]
        return c

    def _predicted(self, link, msg, umax: float) -> list[np.ndarray]:
        """The inputs a command predicts for the periods after its own (frames.py), checked as
        the command is; none when it has none or one is not finite (the command stands)."""
        n = predicted_count(msg.flags)
        p = self._checked(link, msg.controls[4:4 + 4 * n], "predicted controls") if n else None
        if p is None:
            return []
        return [np.array(p[4 * j:4 * j + 4]) * umax for j in range(n)]

    def _planned_input(self) -> np.ndarray:
        """Real time: the input for the coming period from the newest command. Its entry j is
        for the j-th period after its state's; this tick's is usually j = 1 (the answer to the
        previous state). Past its last entry (answers late or lost), the vehicle holds that
        one. A command without predictions has one entry: it is held, as before."""
        j = self.k - self.command_step
        if j >= max(2, len(self.plan)):
            self.held += 1              # the previous answer is missing and nothing is planned
        return self.plan[min(max(j, 0), len(self.plan) - 1)]

    # ------------------------------------------------------------------ the step
    def _motors(self, u) -> np.ndarray:
        """What the motors get: the companion's command only when armed and flying."""
        if not self.nav.armed:
            return np.zeros(4)
        if self.nav.landed == Landed.ON_GROUND:
            return np.full(4, IDLE_FRACTION * self.plant.params.hover_input)
        return u

    def _advance(self, u) -> None:
        """One control period: the plant with input ``u``, then the navigator and the battery."""
        self.plant.step(self._motors(u))
        self._applied.append(self.plant.u_applied.copy())
        self.clock.k += 1
        self.battery = battery_step(self.battery, self.plant.x[IF].tolist(), self.dt,
                                    self.battery_params)
        self.nav.step(self._view())
        for text in self.nav.events:
            self.say(text, M.MAV_SEVERITY_INFO)
        self.nav.events.clear()
        self.missions.step()
        self._check_crash()

    def _check_crash(self) -> None:
        if self.plant.crashed and not self.announced_crash:
            self.announced_crash = True
            self.say(f"CRASH {self.plant.crash_reason} t={self.k * self.dt:.3f}",
                     M.MAV_SEVERITY_EMERGENCY)

    def _streams(self) -> None:
        for mid in self.streams.due():
            self.gcs.queue(self.streams.message(mid, self.gcs.tx))
            if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
                for m in self.streams.counters(self.gcs.tx):
                    self.gcs.queue(m)
                if self.signer is not None:
                    self.signer.tick()
                self._once_a_second()

    def _once_a_second(self) -> None:
        self.gcs.quiet.flush()
        if self.opts.counters_path:
            from ..mavlink.link import write_counters
            write_counters(self.opts.counters_path, (self.gcs, self.off))

    # ------------------------------------------------------------------ main loops
    def run(self) -> int:
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        log.info("SITL instance %d: GCS %s -> %s, offboard %s -> %s, %s", self.opts.instance,
                 self.gcs.address, self.gcs.remote, self.off.address, self.off.remote,
                 "lockstep" if self.opts.lockstep else f"real time x{self.opts.speed}")
        try:
            return self._lockstep() if self.opts.lockstep else self._realtime()
        finally:
            if self.signer is not None:
                self.signer.persist()
            self._once_a_second()
            self.gcs.close()
            self.off.close()
            if self.stats is not None:
                from ..mavlink.link import write_stats
                write_stats(self.opts.stats_path, {**self.stats, "missed": [self.missed],
                                                   "held": [self.held],
                                                   "ticks": [len(self.stats["tick_late_s"])]})

    def poll(self, timeout: float, spin_s: float = 0.0) -> None:
        self.router.poll(timeout, spin_s)

    def _on_signal(self, *_):
        self.stop = True

    def _done(self) -> bool:
        return self.stop or (self.opts.max_time_s is not None and
                             self.k * self.dt >= self.opts.max_time_s - 1e-9)

    def _lockstep(self) -> int:
        while not self._done():
            # the driver's hold: stop before step k, say so, wait for the next hold
            last_input = time.monotonic()
            while self.clock.at_hold() and not self.stop:
                self.gcs.flush()
                self.off.flush()
                self.clock.ack_hold()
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
            self.gcs.send(self.streams.heartbeat(self.gcs.tx))

    def _realtime(self) -> int:
        period = self.dt / self.opts.speed
        next_tick = time.monotonic()
        while not self._done():
            now = time.monotonic()
            while now < next_tick and not self.stop:
                # spin briefly for the answer to the state just sent (a sleeping vCPU adds
                # milliseconds of wake-up latency), then sleep until the next tick
                waiting = self.k > 0 and self.command_step != self.k - 1
                # at most 0.2 s at a time: a signal is seen within that, whatever the speed
                self.poll(min(next_tick - now, 0.2), spin_s=self.opts.spin_s if waiting else 0.0)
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
        return 0

    def _realtime_input(self, now: float) -> np.ndarray:
        p = self.plant.params
        timeout = self.params.value("SIM_FS_TMO") / self.opts.speed
        if self.last_command_wall is None:
            if not self.nav.flying:
                return np.zeros(4)
            if now - self.boot_wall > self.opts.startup_timeout_s:
                return self._failsafe_input("no offboard commands")
            return np.full(4, p.hover_input)
        if now - self.last_command_wall > timeout and self.nav.flying:
            return self._failsafe_input("offboard link lost")
        if self.failsafe and now - self.last_command_wall <= timeout:
            self.failsafe = False
            resumed = self.nav.resume_after_failsafe(self._before_failsafe)
            self.say("Failsafe cleared: " + (f"back to {resumed.value}" if resumed else
                                             "stays landed until commanded"), M.MAV_SEVERITY_NOTICE)
        return self._planned_input()

    def _failsafe_input(self, why: str) -> np.ndarray:
        hold_s = self.params.value("COM_FAIL_ACT_T")
        y = self.plant.measure()
        if not self.failsafe:
            self.failsafe = True
            then = f"hold {hold_s:g} s, land" if hold_s > 0 else "landing"
            self.say(f"Failsafe: {why}; {then}", M.MAV_SEVERITY_CRITICAL)   # <= 50 chars
            log.warning("failsafe: %s, %s", why, then)
            self._before_failsafe = self.nav.failsafe_land(hold=hold_s > 0)
            self._failsafe_xy = (float(y[IX]), float(y[IY]))
            self._failsafe_z = float(y[IZ]) if hold_s > 0 else None
            self._failsafe_t = self.plant.t
        elif self._failsafe_z is not None and self.plant.t - self._failsafe_t >= hold_s:
            self._failsafe_z = None                  # the hold is over: land where it is
            self.say("Failsafe: landing", M.MAV_SEVERITY_CRITICAL)
            self.nav.failsafe_land()
        return land_controller(y, self.plant.params, self.plant.on_ground, self._failsafe_xy,
                               hold_z=self._failsafe_z)


def land_controller(y: np.ndarray, p, on_ground: bool,
                    hold_xy: tuple[float, float] | None = None,
                    hold_z: float | None = None) -> np.ndarray:
    """The SITL's own failsafe controller: 0.5 m/s descent (or, with ``hold_z``, that altitude
    held), yaw rate damping, motors off on the ground, and the horizontal position where it
    began held by tilting (a PD on position gives
    the tilt, limited to 0.25 rad; without ``hold_xy``, level attitude). A plain PD on the
    measured state with the allocation of eq. 2 inverted.

    It takes over from the dead companion's last command, flown open loop for SIM_FS_TMO: at
    hover that leaves up to 0.14 rad of tilt, 0.6 rad/s of roll rate and 0.2 m/s. The gains
    are chosen to catch that: attitude omega_n 10 rad/s, damping 0.7 (the motors' 15 rad/s
    lag sets the ceiling: 14 rad/s diverges with the sensor noise), position omega_n 2.5 rad/s,
    damping 1. Measured with tests/test_failsafe_controller.py's take-overs: over 12 seeds the
    worst horizontal excursion fell from 0.33 m (the former omega_n 6 / 1.5) to 0.14 m, and
    with a motor at LOE 0.3 from 0.15 m instead of 1.43 m."""
    if on_ground:
        return np.zeros(4)
    # climb rate wanted: -0.5 m/s (landing), or back to ``hold_z`` (holding) at most 0.5 m/s
    vz = -0.5 if hold_z is None else max(-0.5, min(0.5, 1.5 * (hold_z - y[IZ])))
    u1 = p.mass_kg * (p.gravity_mps2 + 2.0 * (vz - y[IZD])) / max(math.cos(y[IPHI]) * math.cos(y[ITH]), 0.5)
    phi_d = theta_d = 0.0
    if hold_xy is not None:
        # model frame (z up): +theta accelerates +x, +phi accelerates -y (heading psi)
        # (omega_n 2.5 rad/s, damping 1: well inside the 10 rad/s attitude loop)
        ax = -6.25 * (y[IX] - hold_xy[0]) - 5.0 * y[IXD]
        ay = -6.25 * (y[IY] - hold_xy[1]) - 5.0 * y[IYD]
        c, s = math.cos(y[IPSI]), math.sin(y[IPSI])
        theta_d = max(-0.25, min(0.25, (c * ax + s * ay) / p.gravity_mps2))
        phi_d = max(-0.25, min(0.25, -(-s * ax + c * ay) / p.gravity_mps2))
    m_roll = p.ixx_kgm2 * (-100.0 * (y[IPHI] - phi_d) - 14.0 * y[IPHID])
    m_pitch = p.iyy_kgm2 * (-100.0 * (y[ITH] - theta_d) - 14.0 * y[ITHD])
    m_yaw = p.izz_kgm2 * (-2.0 * y[IPSID])
    L, ky = p.arm_length_m, max(p.yaw_moment_coeff_m, 1e-6)
    # U1 = sum F, U2 = L (F3 - F4), U3 = L (F1 - F2), U4 = Ky (F1 + F2 - F3 - F4)
    a = u1 / 4 + m_yaw / (4 * ky)
    b = u1 / 4 - m_yaw / (4 * ky)
    f = np.array([a + m_pitch / (2 * L), a - m_pitch / (2 * L), b + m_roll / (2 * L),
                  b - m_roll / (2 * L)])
    return np.clip(f / p.thrust_gain_n, 0.0, p.pwm_input_max)


__all__ = ["Sitl", "SitlOptions", "land_controller", "IF", "IPSI", "IZ"]
