"""``qafttc-mav sitl``: the vehicle. The QBall-X4 truth model behind an autopilot's MAVLink face.

Links (docs/architecture.md, ports in mavlink/ports.py): a GCS link and an offboard link to the
companion. The face is a set of services, one concern each (the package docstring lists them); they
read the vehicle's status (:meth:`Sitl.status`, status.py) and act on the autopilot (the
navigator, autopilot/). This module keeps the plant and the two loops; the offboard link's
exchange is offboard.py, the parameter table parameters.py, the failsafe autopilot/failsafe.py.

Motors: disarmed, they are off and the companion's commands are not applied; armed on the
ground, they idle; otherwise they take the companion's command (the AFTTCS flies every mode).

Real time: the plant advances on the wall clock times ``--speed`` and applies the newest command.
Until the first command a vehicle started in the air holds hover thrust; when commands stop for
SIM_FS_TMO seconds the vehicle's own failsafe takes over and says so in STATUSTEXT
(autopilot/failsafe.py); commands arriving again resume control by the companion.
"""

from __future__ import annotations

import logging
import math
import signal
import time
import dataclasses
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from ..autopilot.failsafe import Failsafe
from ..autopilot.navigator import Landed, NavSettings, Navigator, VehicleView
from ..errors import LockstepTimeout
from ..events import CrashEvent, FaultEvent
from ..mavlink.frames import model_to_ned, vehicle_event_text
from ..mavlink.ids import AUTOPILOT_COMPID as COMPID
from ..mavlink.link import LinkCounters, UdpLink, write_counters, write_stats
from ..mavlink.ports import instance_ports
from ..mavlink.signing import Signer
from ..model.battery import battery_initial, battery_step
from ..params import VehicleConfig
from ..statevec import IF, VehicleState
from ..uncertainty import Uncertainty
from ..vehicle.plant import Plant
from .clock import Clock
from .commands import CommandService
from .missions import MissionService
from .offboard import Offboard
from .parameters import VehicleParameters
from .router import Router
from .status import VehicleStatus
from .streams import Streams

log = logging.getLogger(__name__)

M = mavlink2
IDLE_FRACTION = 0.1           # armed on the ground: each motor at 10 % of its hover input
# timing statistics (--stats): physics_s plant.step per step; critical_s (lockstep) command in
# -> next state out; offpath_s (lockstep) GCS streams after the state; wait_s (lockstep)
# waiting for the command; tick_late_s (real time) actual - scheduled tick; latency_s (real
# time) state sent -> its command received
STATS = ("physics_s", "critical_s", "offpath_s", "wait_s", "tick_late_s", "latency_s")


@dataclass(frozen=True)
class SitlOptions:
    instance: int = 0
    lockstep: bool = False
    speed: float = 1.0
    hold_start: bool = False
    seed: int = 0
    plant: str = "nonlinear"
    delta_a: float = 0.0
    uncertainty: Uncertainty | None = None     # a scenario's (its delta_a is the one above)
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
    answer_wait_s: float = 0.005           # real time: wait this long for the answer to a state
    signing_key: str | None = None         # MAVLink 2 signing on both links (signing.py)
    allow_unsafe_params: bool = False      # let safety parameters change while flying

    @property
    def sysid(self) -> int:
        return 1 + self.instance


class Stats:
    """Timing series (s), kept only with --stats: a long real-time session must not grow."""

    def __init__(self, on: bool):
        self.series = {k: [] for k in STATS} if on else None
        self.missed = 0                        # real time: ticks without the previous answer
        self.answered = 0                      # real time: ticks flown with their own answer

    def add(self, key: str, value: float) -> None:
        if self.series is not None:
            self.series[key].append(value)

    def write(self, path, held: int) -> None:
        if self.series is not None:
            write_stats(path, {**self.series, "missed": [self.missed], "held": [held],
                               "answered": [self.answered],
                               "ticks": [len(self.series["tick_late_s"])]})


class Sitl:
    def __init__(self, vcfg: VehicleConfig, opts: SitlOptions):
        self.vcfg, self.opts = vcfg, opts
        # compile/load the plant kernel
        Plant(vcfg, kind=opts.plant).step(np.full(4, vcfg.vehicle.hover_input))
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
            self.signer = Signer(opts.signing_key, f"sitl{opts.instance}")
            self.signer.attach(self.gcs, 1)
            self.signer.attach(self.off, 2)
        p = vcfg.vehicle
        thrust0 = p.hover_thrust_n if opts.start_in_air else 0.0
        self.plant = Plant(vcfg, uncertainty=self._truth_for(opts.delta_a), kind=opts.plant,
                           seed=opts.seed,
                           initial=VehicleState.hover(opts.initial_position_m, thrust0))
        self.dt = p.dt_s
        self.clock = Clock(self.dt, opts.lockstep, opts.hold_start)
        self.battery = battery_initial(vcfg.battery)
        self.stats = Stats(bool(opts.stats_path))
        self.offboard = Offboard(self.off, self.clock, opts.sysid, opts.lockstep, opts.speed,
                                 self.gcs.quiet, lambda s: self.stats.add("latency_s", s))
        self.streams = Streams(self, self.dt)
        self._truth = (-1, None)                       # (k, the true NED state of step k)
        self.nav = Navigator(NavSettings())
        self.nav.start(self._view(), in_air=opts.start_in_air)
        self.fdd_mask = 0                              # the companion's diagnosis (router)
        self.failsafe = Failsafe()
        self.stop = self.started = self.announced_crash = False
        self.boot_wall = time.monotonic()
        self.router = Router(self)
        self.commands = CommandService(self)
        self.missions = MissionService(self)
        self.parameters = VehicleParameters(self, (
            self.say, lambda: (self.gcs, self.off), time.monotonic,
            lambda: self.nav.flying and not opts.allow_unsafe_params))
        self.params = self.parameters.service
        self._t_cmd: float | None = None

    @property
    def k(self) -> int:
        return self.clock.k

    # ------------------------------------------------------------------ a new flight
    def _truth_for(self, delta_a: float) -> Uncertainty:
        """The scenario's model uncertainty with this flight's delta A."""
        return dataclasses.replace(self.opts.uncertainty or Uncertainty(), delta_a=delta_a)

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
        self.plant = Plant(self.vcfg, uncertainty=self._truth_for(delta_a), kind=plant, seed=seed,
                           initial=VehicleState.hover(tuple(position_m), p.hover_thrust_n))
        self.parameters.new_flight(delta_a)
        self.clock.restart()                      # held at 0; this command's ACK is the answer
        self.battery = battery_initial(self.vcfg.battery)
        self.nav = Navigator(self.nav.settings)
        self._truth = (-1, None)
        self.nav.start(self._view(), in_air=True)
        self.offboard.reset()
        self.failsafe = Failsafe()
        self.started = self.announced_crash = False
        self._t_cmd = None
        self.streams.restart()
        log.info("new flight: seed %d, delta A %g, start %s, %s plant", seed, delta_a,
                 tuple(position_m), plant)
        return M.MAV_RESULT_ACCEPTED

    def reboot(self) -> None:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (param1 = 1), disarmed (the commander refuses it
        otherwise): the vehicle as this process was at its start, on the ground: a new plant
        at the start position (same seed, upright, not crashed), time 0 (time_boot_ms
        restarts), battery full, a new navigator (disarmed, HOLD; the uploaded mission kept,
        from its first item, as PX4 keeps missions in storage), failsafe, offboard exchange,
        telemetry schedule and link counters afresh. Parameters are kept (PX4 keeps its
        parameters) and applied to the new plant; the fault injection SIM_MOTn_LOE is cleared.
        The companion sees the state's time go back to 0 and starts its controller over
        (companion.py); the same processes, sockets and signing keys go on."""
        self.nav.commander.check_reboot(self.nav.flying)
        x, y, _ = self.opts.initial_position_m
        self.plant = Plant(self.vcfg, uncertainty=self._truth_for(self.params.value("SIM_DELTA_A")),
                           kind=self.opts.plant, seed=self.opts.seed,
                           initial=VehicleState.hover((x, y, 0.0), 0.0))
        self.parameters.reboot()
        self.clock.reboot()
        self.battery = battery_initial(self.vcfg.battery)
        items = list(self.nav.mission.items)
        self.nav = Navigator(self.nav.settings)
        self._truth = (-1, None)
        self.nav.start(self._view(), in_air=False)
        self.nav.mission.load(self.nav, items)
        self.offboard.reset()
        self.offboard.last_command_wall = None
        self.failsafe = Failsafe()
        self.fdd_mask = 0
        self.started = self.announced_crash = False
        self._t_cmd = None
        self.boot_wall = time.monotonic()
        self.streams.restart()
        for link in (self.gcs, self.off):
            link.counters = LinkCounters()
        log.info("rebooted: on the ground at (%g, %g), disarmed, parameters kept, faults "
                 "cleared", x, y)

    # ------------------------------------------------------------------ state for services
    def say(self, text: str, severity=M.MAV_SEVERITY_INFO, links=None) -> None:
        for link in links or (self.gcs, self.off):
            link.send(link.tx.statustext_encode(severity, text[:50].encode()))

    def truth_ned(self):
        """The true state of step k in NED (computed once a step)."""
        if self._truth[0] != self.k:
            self._truth = (self.k, model_to_ned(self.plant.x))
        return self._truth[1]

    def _view(self) -> VehicleView:
        ned = self.truth_ned()
        return VehicleView(self.k * self.dt, ned.pos[0], ned.pos[1], ned.pos[2], ned.vel[2],
                           ned.euler[2], bool(self.plant.on_ground), bool(self.plant.crashed))

    def prearm_failures(self) -> list[str]:
        bp = self.vcfg.battery
        out = self.nav.commander.prearm_failures(self.nav.view, self.offboard.companion_ok(),
                                       self.battery.remaining(bp) >= bp.low_remaining)
        if self.fdd_mask:
            out.append("motor fault diagnosed")
        # a fault injected on the ground: a real FDD's motor test would find it, and the
        # companion (held at its start on the ground) cannot diagnose it before take-off
        out.extend(f"motor {i + 1} LOE {g:.2f} injected" for i, g in enumerate(self.plant.gamma)
                   if g > 0.0)
        if self.failsafe.active:
            out.append("failsafe active")
        return out

    def status(self) -> VehicleStatus:
        """The vehicle as the services see it now (status.py)."""
        nav, plant = self.nav, self.plant
        return VehicleStatus(
            self.k, self.clock.t, self.clock.time_us, nav.armed, nav.mode, nav.landed,
            bool(plant.crashed), self.fdd_mask, self.failsafe.active, self.truth_ned(),
            tuple(plant.u_applied.tolist()), plant.params.pwm_input_max, self.battery,
            self.vcfg.battery, self.vcfg.home, self.opts.instance, self.prearm_failures)

    def set_loe(self, motor: int, loe: float) -> None:
        """A fault onset (or a repair): gamma of ``motor`` (eq. 8), announced with its time."""
        self.plant.set_loe(motor, loe)
        self.params.params[f"SIM_MOT{motor}_LOE"].value = loe
        text = vehicle_event_text(FaultEvent(self.clock.t, motor, loe))
        log.info("%s", text)
        self.say(text, M.MAV_SEVERITY_WARNING if loe > 0 else M.MAV_SEVERITY_INFO)

    # ------------------------------------------------------------------ the step
    def _motors(self, u) -> np.ndarray:
        """What the motors get: the companion's command only when armed and flying."""
        if not self.nav.armed:
            return np.zeros(4)
        if self.nav.landed == Landed.ON_GROUND:
            return np.full(4, IDLE_FRACTION * self.plant.params.hover_input)
        return u

    def _advance(self, u) -> None:
        """One control period: the plant with input ``u``, then the navigator, the battery, the
        missions' progress, a crash's announcement."""
        t0 = time.perf_counter()
        self.plant.step(self._motors(u))
        self.offboard.record(self.plant.u_applied)
        self.clock.tick()
        self.battery = battery_step(self.battery, self.plant.x[IF].tolist(), self.dt,
                                    self.vcfg.battery)
        self.nav.step(self._view())
        for text in self.nav.events:
            self.say(text, M.MAV_SEVERITY_INFO)
        self.nav.events.clear()
        self.missions.step()
        if self.plant.crashed and not self.announced_crash:
            self.announced_crash = True
            self.say(vehicle_event_text(CrashEvent(self.clock.t, self.plant.crash_reason)),
                     M.MAV_SEVERITY_EMERGENCY)
        self.stats.add("physics_s", time.perf_counter() - t0)

    def _send_state(self, status: VehicleStatus | None = None) -> None:
        self.offboard.send_state(status or self.status(), self.nav.target, self.plant.measure,
                                 (self.streams.heartbeat, self.streams.extended_sys_state),
                                 self.plant.params.pwm_input_max)

    def _streams(self, status: VehicleStatus | None = None) -> None:
        if self.streams.send_due(self.gcs, status):  # the heartbeat went: once a second
            if self.signer is not None:
                self.signer.tick()
            self._once_a_second()

    def _once_a_second(self) -> None:
        self.gcs.quiet.flush()
        if self.opts.counters_path:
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
            self.stats.write(self.opts.stats_path, self.offboard.held)

    def _on_signal(self, *_):
        self.stop = True

    def _done(self) -> bool:
        return self.stop or (self.opts.max_time_s is not None and
                             self.clock.t >= self.opts.max_time_s - 1e-9)

    def _lockstep(self) -> int:
        off = self.offboard
        while not self._done():
            # the driver's hold: stop before step k, say so, wait for the next hold
            last_input = time.monotonic()
            while self.clock.at_hold() and not self.stop:
                self.gcs.flush()
                self.off.flush()
                self.clock.ack_hold()
                self.streams.idle_heartbeat(self.gcs)
                before = self.gcs.counters.datagrams + self.off.counters.datagrams
                self.router.poll(0.5)
                if self.gcs.counters.datagrams + self.off.counters.datagrams != before:
                    last_input = time.monotonic()
                elif time.monotonic() - last_input > max(self.opts.startup_timeout_s, 60.0):
                    raise LockstepTimeout("lockstep: the driver holding the clock went silent")
            if self.stop:
                break
            self.router.poll(0.0)
            status = self.status()        # this step's snapshot, for the companion and the GCS
            self._send_state(status)      # first: the companion starts computing at once
            t_sent = time.perf_counter()
            if self._t_cmd is not None:
                self.stats.add("critical_s", t_sent - self._t_cmd)
            self._streams(status)         # GCS telemetry of the same step meanwhile; it leaves
            self.gcs.flush_if_due(0.02)   # with the routed frames every 20 ms of wall time
            self.stats.add("offpath_s", time.perf_counter() - t_sent)
            wait_start = last_send = time.monotonic()
            limit = self.opts.startup_timeout_s if not self.started else self.opts.lockstep_timeout_s
            t_wait = time.perf_counter()
            while off.command_step != self.k and not self.stop:
                self.router.poll(0.2, spin_s=self.opts.spin_s)
                now = time.monotonic()
                if off.command_step == self.k:
                    break
                if now - wait_start > limit:
                    raise LockstepTimeout(
                        f"lockstep: no HIL_ACTUATOR_CONTROLS for t={self.clock.t:.3f} s "
                        f"within {limit:.0f} s (is the companion running on {self.off.remote}?)")
                if now - last_send > 0.5:
                    self._send_state()    # lost on the way? send the same state again
                    last_send = now
            if self.stop:
                break
            self.stats.add("wait_s", time.perf_counter() - t_wait)
            self.started = True
            self._t_cmd = time.perf_counter()
            self._advance(off.command)
        return 0

    def _realtime(self) -> int:
        period = self.dt / self.opts.speed
        next_tick = time.monotonic()
        off = self.offboard
        while not self._done():
            now = time.monotonic()
            while now < next_tick and not self.stop:
                # spin briefly for the answer to the state just sent (a sleeping vCPU adds
                # milliseconds of wake-up latency), then sleep until the next tick
                waiting = self.k > 0 and off.command_step != self.k - 1
                # at most 0.2 s at a time: a signal is seen within that, whatever the speed
                self.router.poll(min(next_tick - now, 0.2), spin_s=self.opts.spin_s if waiting else 0.0)
                now = time.monotonic()
            self.stats.add("tick_late_s", now - next_tick)
            # the answer to the previous state did not come (the first second is start-up)
            if self.k > 50 and (off.command_step is None or off.command_step < self.k - 1):
                self.stats.missed += 1
            next_tick += period
            if now - next_tick > 1.0:        # fell far behind (suspended): do not burst
                next_tick = now + period
            status = self.status()
            self._send_state(status)
            self.off.flush()
            # the answer to this state, if it comes within answer_wait_s, flies this period (a
            # flight computer's command follows its measurement within its compute time); else
            # the previous answer's plan does, a period late
            deadline = now + min(self.opts.answer_wait_s, 0.5 * period)
            while off.command_step != self.k and not self.stop:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    break
                self.router.poll(left, spin_s=min(left, self.opts.spin_s))
            self.stats.answered += off.command_step == self.k
            u = self._realtime_input(time.monotonic())
            self._streams(status)
            self.gcs.flush()
            self._advance(u)
        return 0

    def _realtime_input(self, now: float) -> np.ndarray:
        """This tick's input: the companion's plan; hover thrust before its first command; the
        failsafe's when its commands stopped (autopilot/failsafe.py)."""
        p, off, fs = self.plant.params, self.offboard, self.failsafe
        timeout = self.params.value("SIM_FS_TMO") / self.opts.speed
        why = None
        if off.last_command_wall is None:
            if not self.nav.flying:
                return np.zeros(4)
            if now - self.boot_wall <= self.opts.startup_timeout_s:
                return np.full(4, p.hover_input)
            why = "no offboard commands"
        elif now - off.last_command_wall > timeout and self.nav.flying:
            why = "offboard link lost"
        elif fs.active and now - off.last_command_wall <= timeout:
            fs.clear(self.nav)
        if why is not None:
            u = fs.input(why, self.nav, self.plant.measure(), p, self.plant.on_ground,
                         self.plant.t, self.params.value("COM_FAIL_ACT_T"))
        else:
            u = off.planned_input()
        for text in fs.texts:
            self.say(text, M.MAV_SEVERITY_CRITICAL if text.startswith("Failsafe:")
                     else M.MAV_SEVERITY_NOTICE)
        fs.texts.clear()
        return u


__all__ = ["Sitl", "SitlOptions", "IF"]
