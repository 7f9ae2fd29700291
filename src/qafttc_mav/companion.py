"""``qafttc-mav companion``: the AFTTCS as an offboard computer.

It knows only what arrives over MAVLink and its own nominal model (configs). For every ODOMETRY
(the state of control step k) it runs the ATSKF and the adaptive law and answers with exactly one
HIL_ACTUATOR_CONTROLS echoing ``time_usec``; a repeated state gets the same answer again (the
controller is not stepped twice). References come as SET_POSITION_TARGET_LOCAL_NED (position and
yaw, NED); the vehicle's navigator sends them, so every flight mode only sets this reference.
It publishes gamma-hat as NAMED_VALUE_FLOAT LOE1..LOE4 (10 Hz by default, ``--loe-interval``;
scripted runs ask for every step), every event of the fault monitor as NAMED_VALUE_FLOAT FDD_M1..
FDD_M4 / FDD_THR (the data runs rebuild), a STATUSTEXT for people per fault (once its estimate
settled, when it grows, when it clears: announcer.py), NAMED_VALUE_INT
``FDD`` (bit i-1 set while motor i is diagnosed faulty; on change and at 1 Hz) and a 1 Hz
HEARTBEAT as MAV_TYPE_ONBOARD_CONTROLLER (compid 191).

The vehicle's HEARTBEAT (armed flag) and EXTENDED_SYS_STATE (landed state) say when to fly:
while the vehicle is disarmed or on the ground the controller is held at its start (nothing
adapts or integrates against the ground) and the answer is zero thrust; it starts afresh at the
state where the vehicle takes off. While the vehicle reports LANDING (or ON_GROUND), set-points down to
LAND_FLOOR_M below the ground are accepted (the envelope's floor otherwise), and below
TOUCHDOWN_QUIET_M the FDD's events are not announced (the ground's reaction is not a fault). A
companion that never heard the vehicle's status flies every state, as before.
"""

from __future__ import annotations

import logging
import math
import signal
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from .afttcs.controller import ControllerConfig, TrackingController, design
from .params import VehicleConfig
from .afttcs.heading import wrap_angle
from .announcer import FddAnnouncer
from .mavlink.ids import COMPANION_COMPID as COMPID
from .mavlink.frames import (FDD_MASK_YAW_FREE, POS_IGNORE, PREDICTED_BLOCKS,
                             THRUST_MARGIN_NAME, YAW_IGNORE, encode_plan, fdd_event_value,
                             fdd_text, ned_to_model, reference_from_ned)
from .mavlink.link import UdpLink, write_counters, write_stats
from .mavlink.ports import instance_ports
from .mavlink.signing import Signer
from .sim.warmup import warm_up

log = logging.getLogger(__name__)
M = mavlink2
JUMP_US = 1_000_000          # a state this far after the last one is a time jump (see _accept_jump)
JUMP_CONFIRM = 3             # consecutive consistent states that confirm a jump
JUMP_WALL_S = 0.5            # or this long without any state
TOUCHDOWN_QUIET_M = 0.15     # landing below this height: FDD events are not announced
LAND_FLOOR_M = 0.5           # while landing, set-points may go this far below the ground
MAX_GAP_PERIODS = 50         # lost states bridged by prediction (longer gaps: 50 periods)


@dataclass(frozen=True)
class CompanionOptions:
    instance: int = 0
    controller: str = "afttcs"
    bind: tuple[str, int] | None = None
    remote: tuple[str, int] | None = None     # the SITL (default: instance i's offboard port)
    vehicle_sysid: int | None = None          # the vehicle's system id (default: 1 + instance)
    loe_interval_s: float = 0.1               # NAMED_VALUE_FLOAT LOE1..4 at 10 Hz
    lockstep_flag: bool = True
    max_idle_s: float | None = None           # exit after this long without any state
    stats_path: str | None = None             # write step timing statistics here on exit
    counters_path: str | None = None          # the link's counters (JSON), 1 Hz and on exit
    spin_s: float = 0.002                     # spin this long for the next state before sleeping
    signing_key: str | None = None            # MAVLink 2 signing (signing.py)
    predicted_blocks: int = PREDICTED_BLOCKS   # inputs predicted with each command (frames.py)
    plant: str = "nonlinear"                  # the vehicle's dynamics: rigid_body flies the
                                              # hand-over to the relaxed hover (relaxed_hover.py)

    @property
    def sysid(self) -> int:
        return 1 + self.instance

    @property
    def vehicle(self) -> tuple[int, int]:
        """(system, component) of the vehicle: the only sender whose state, status, applied
        inputs and set-points the companion acts on."""
        return (self.sysid if self.vehicle_sysid is None else self.vehicle_sysid, 1)


# what the vehicle tells the companion: acted on only when it comes from the vehicle itself
VEHICLE_ONLY = frozenset({"ODOMETRY", "EXTENDED_SYS_STATE", "ACTUATOR_OUTPUT_STATUS",
                          "SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT"})


# a state beyond these is not a quadrotor's: rejected, never flown on (e.g. 1e38 fields)
STATE_MAX_POSITION_M, STATE_MAX_SPEED_MPS, STATE_MAX_RATE_RADPS = 1.0e4, 1.0e3, 1.0e3


def _state_in_range(vals) -> bool:
    """ODOMETRY fields (x y z, vx vy vz, p q r, q0..q3) within physical bounds, with a unit
    quaternion (norm within 10 %)."""
    pos, vel, rates, q = vals[0:3], vals[3:6], vals[6:9], vals[9:13]
    qn = math.sqrt(sum(v * v for v in q))
    return (all(abs(v) <= STATE_MAX_POSITION_M for v in pos) and
            all(abs(v) <= STATE_MAX_SPEED_MPS for v in vel) and
            all(abs(v) <= STATE_MAX_RATE_RADPS for v in rates) and 0.9 <= qn <= 1.1)


class Companion:
    def __init__(self, vcfg: VehicleConfig, ccfg: ControllerConfig, opts: CompanionOptions):
        if not (isinstance(opts.predicted_blocks, int)
                and 0 <= opts.predicted_blocks <= PREDICTED_BLOCKS):
            raise ValueError(f"predicted_blocks must be in 0..{PREDICTED_BLOCKS}, got "
                             f"{opts.predicted_blocks!r}")
        self.p = vcfg.vehicle
        self.rotor = vcfg.rotor
        self.ccfg = ccfg
        self.opts = opts
        warm_up(vcfg, ccfg, (opts.controller,))   # kernels ready before the first state arrives
        ports = instance_ports(opts.instance)
        # bound to one SITL address: nothing from another sender is read, and no one else
        # learns its telemetry (PX4's ports: the SITL's offboard link of instance i sends from
        # 14580+i)
        self.link = UdpLink("companion", opts.bind or ("127.0.0.1", ports.companion),
                            opts.remote or ("127.0.0.1", ports.offboard_local), opts.sysid, COMPID,
                            learn_peers=False)
        self.signer = None
        if opts.signing_key:
            self.signer = Signer(opts.signing_key, f"companion{opts.instance}")
            self.signer.attach(self.link, 3)
        self._key_check = 0.0
        self.design = design(self.p, ccfg, opts.controller)
        self.ctrl: TrackingController | None = None
        self.reference: np.ndarray | None = None
        self.last_state_us: int | None = None
        self.last_answer = None
        self.next_loe_s = 0.0
        self.stop = False
        self.steps = 0
        self.step_times: list[float] | None = [] if opts.stats_path else None   # --stats only
        self._hb = 0.0
        self._applied = None          # the last ACTUATOR_OUTPUT_STATUS: (time_usec, active, values)
        self._timing: dict[str, list[float]] = {}   # the controller's step timing (--stats)
        self._jump = None             # (time_usec, count) of states far ahead of the last one
        self._last_state_wall = time.monotonic()
        self.vehicle_armed: bool | None = None   # from the vehicle's HEARTBEAT (None: not heard)
        self.landed_state: int | None = None     # from its EXTENDED_SYS_STATE
        self._fdd_mask, self._fdd_sent = 0, -1e9

    def run(self) -> int:
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        log.info("companion (%s) listening on %s", self.opts.controller, self.link.address)
        try:
            while not self.stop:
                now = time.monotonic()
                if now - self._hb >= 1.0:
                    self._hb = now
                    self.link.send(self.link.tx.heartbeat_encode(
                        M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                        M.MAV_STATE_ACTIVE))
                    self._publish_counters()
                    self.link.quiet.flush()
                    if self.opts.counters_path:
                        write_counters(self.opts.counters_path, (self.link,))
                if self.signer is not None and now - self._key_check >= 0.1:
                    self._key_check = now        # follow a key changed by SETUP_SIGNING
                    self.signer.tick()
                if self.opts.max_idle_s is not None and now - self._last_state_wall > self.opts.max_idle_s:
                    log.info("companion: no state for %.0f s, exiting", self.opts.max_idle_s)
                    break
                r = self.link.wait_readable(0.05, self.opts.spin_s if self.steps else 0.0)
                if not r:
                    self.link.flush()
                if r:
                    unbound_seen = None
                    for msg, _raw, peer in self.link.receive():
                        if peer != self.link.remote:
                            # only the bound vehicle is read (counted once per datagram)
                            if unbound_seen is not peer:
                                unbound_seen = peer
                                self.link.counters.count("unbound", "not the bound vehicle")
                                self.link.quiet.warning("not the bound vehicle", "companion: dropped "
                                                        "frames from %s, not the bound vehicle %s",
                                                        peer, self.link.remote)
                            continue
                        try:
                            self._handle(msg)
                        except Exception as exc:   # a handler bug must never stop the loop
                            self.link.counters.count("rejected", "handler error")
                            self.link.quiet.warning("handler error", "companion: error handling "
                                                    "%s: %s: %s", msg.get_type(),
                                                    type(exc).__name__, exc)
        finally:
            if self.signer is not None:
                self.signer.persist()
            if self.opts.counters_path:
                write_counters(self.opts.counters_path, (self.link,))
            self.link.close()
            if self.opts.stats_path:
                write_stats(self.opts.stats_path, {
                    "companion_step_s": self.step_times,
                    **{f"controller_{k}_s": v for k, v in self._timing.items()}})
        return 0

    def _on_signal(self, *_):
        self.stop = True

    def _handle(self, msg) -> None:
        mtype = msg.get_type()
        ts = getattr(msg, "target_system", None)
        if ts not in (None, 0, self.opts.sysid):
            self.link.counters.count("wrong_target", "wrong target system")
            return
        if mtype in VEHICLE_ONLY and (msg.get_srcSystem(), msg.get_srcComponent()) != self.opts.vehicle:
            # the vehicle routes ground tools' frames to us too: a HEARTBEAT of theirs is
            # normal; a state, status or set-point not from the vehicle is refused and counted
            if mtype != "HEARTBEAT" or msg.get_srcComponent() == 1:
                self.link.counters.count("rejected", "not from the vehicle")
                self.link.quiet.warning("not from the vehicle", "companion: dropped %s from %d/%d, "
                                        "not the vehicle %d/%d", mtype, msg.get_srcSystem(),
                                        msg.get_srcComponent(), *self.opts.vehicle)
            return
        if mtype == "ODOMETRY":
            self._on_state(msg)
        elif mtype == "HEARTBEAT":
            self.vehicle_armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        elif mtype == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif mtype == "ACTUATOR_OUTPUT_STATUS":
            self._applied = (int(msg.time_usec), int(msg.active), list(msg.actuator))
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_component in (0, COMPID):
                self._on_target(msg)
        elif mtype == "COMMAND_LONG" and msg.target_component == COMPID:
            self.link.send(self.link.tx.command_ack_encode(msg.command, M.MAV_RESULT_UNSUPPORTED,
                                                           0, 0, msg.get_srcSystem(),
                                                           msg.get_srcComponent()))

    def _accept_jump(self, t_us: int) -> bool:
        """A state more than JUMP_US after or before the last accepted one (or behind it after
        JUMP_WALL_S of silence). A single such state (a hostile or corrupted time_usec) is
        rejected and counted, and later states on the old time line go on as before. The
        vehicle's clock really moved (a SITL restarted, with its state at 0 lost on the way, or
        with another start time; a link outage) when the jump repeats: JUMP_CONFIRM states in
        a row, each at most JUMP_US after the one before, or any after JUMP_WALL_S of silence.
        Then the controller starts over at the new state (the reference is kept)."""
        cand = self._jump
        if cand is not None and 0 < t_us - cand[0] <= JUMP_US:
            self._jump = (t_us, cand[1] + 1)
        else:
            self._jump = (t_us, 1)
        if self._jump[1] < JUMP_CONFIRM and not self._silent():
            self.link.counters.count("rejected", "state time jump")
            self.link.quiet.warning("state time jump", "rejected ODOMETRY %+.3f s from the last state",
                                    (t_us - self.last_state_us) * 1e-6)
            return False
        log.warning("companion: vehicle time jumped to %.3f s, restarting the controller", t_us * 1e-6)
        self._jump = None
        self.ctrl = None
        return True

    def _silent(self) -> bool:
        """No state accepted for JUMP_WALL_S (wall clock)."""
        return time.monotonic() - self._last_state_wall > JUMP_WALL_S

    def _periods(self, t_us: int):
        """The inputs the vehicle applied in each period since the previous state, oldest
        first, from the ACTUATOR_OUTPUT_STATUS sent with this state (None where unknown); None
        when there is no report and no gap (the controller then assumes its own command)."""
        dt_us = self.p.dt_s * 1e6
        n = 1 if self.last_state_us is None else max(1, int(round((t_us - self.last_state_us) / dt_us)))
        n = min(n, MAX_GAP_PERIODS)
        rep = self._applied if self._applied is not None and self._applied[0] == t_us else None
        if rep is None:
            return None if n == 1 else [None] * n
        _, active, vals = rep
        out = []
        umax = self.p.pwm_input_max
        for j in range(n):                       # j = 0: the period just before this state
            bits = (active >> (4 * j)) & 0xF
            u = vals[4 * j:4 * j + 4] if 4 * j + 4 <= len(vals) else None
            if bits == 0xF and u is not None and all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in u):
                out.append(np.array(u, dtype=float) * umax)
            else:
                out.append(None)
        return out[::-1]

    def _on_target(self, msg) -> None:
        if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            self.link.counters.count("rejected", "set-point frame not LOCAL_NED")
            self.link.quiet.warning("set-point frame not LOCAL_NED", "rejected SET_POSITION_TARGET_LOCAL_NED "
                                    "in frame %d", msg.coordinate_frame)
            return
        r = self.reference.copy() if self.reference is not None else np.zeros(4)
        new = r.copy()
        ned = reference_from_ned(msg.x, msg.y, msg.z, msg.yaw)
        if not msg.type_mask & POS_IGNORE:
            new[:3] = ned[:3]
            env = self.ccfg.envelope
            # landing, or landed with the landing set-point kept (it is resent once a second)
            landing = self.landed_state in (M.MAV_LANDED_STATE_LANDING, M.MAV_LANDED_STATE_ON_GROUND)
            inside = env.contains(new) or (landing and env.contains((new[0], new[1], env.z_min_m))
                                           and -LAND_FLOOR_M <= new[2] <= env.z_min_m)
            if not (np.all(np.isfinite(new[:3])) and inside):
                self.link.counters.count("rejected", "set-point outside the envelope")
                self.link.quiet.warning("set-point outside the envelope", "rejected set-point %s: outside "
                                        "the flight envelope", new[:3])
                return
        if not msg.type_mask & YAW_IGNORE:
            if math.isfinite(msg.yaw) and abs(msg.yaw) <= 2.0 * math.pi:
                new[3] = wrap_angle(ned[3])
            else:
                # the position still counts (a LAND must land whatever yaw came with it); the
                # yaw reference stays what it was
                self.link.counters.count("rejected", "set-point yaw not finite or beyond 2 pi")
                self.link.quiet.warning("set-point yaw not finite or beyond 2 pi", "set-point yaw %r "
                                        "refused, its position taken", msg.yaw)
        self.reference = new

    def _on_state(self, msg) -> None:
        t_us = int(msg.time_usec)
        vals = [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed,
                msg.yawspeed, *msg.q]
        if not all(math.isfinite(v) for v in vals):
            self.link.counters.count("rejected", "non-finite state")
            self.link.quiet.warning("non-finite state", "rejected ODOMETRY with non-finite fields")
            return
        if not _state_in_range(vals):
            self.link.counters.count("rejected", "state out of range")
            self.link.quiet.warning("state out of range", "rejected ODOMETRY out of range: %s",
                                    [round(v, 3) for v in vals])
            return
        if self.last_state_us is not None and t_us == self.last_state_us and self.last_answer is not None:
            self.link.send(self.last_answer)           # the SITL resent the state
            return
        if self.last_state_us is not None and t_us < self.last_state_us:
            if t_us == 0:                              # a new flight: start over
                log.info("companion: state time went back to 0, restarting the controller")
                self.ctrl = None
                self.last_state_us = None
                self.next_loe_s = 0.0
                self._jump = None
            elif self.last_state_us - t_us <= JUMP_US and not self._silent():
                self.link.counters.count("rejected", "stale state")
                return
        if self.last_state_us is not None and (abs(t_us - self.last_state_us) > JUMP_US or
                                               t_us < self.last_state_us):
            # far ahead or far behind, or behind after a silence (see _accept_jump)
            if not self._accept_jump(t_us):
                return
            self.next_loe_s = 0.0
        y = ned_to_model((msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), msg.q,
                         (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
        self._last_state_wall = time.monotonic()
        if self._grounded():
            self._idle(t_us)
            return
        t0 = time.perf_counter()
        if self.ctrl is None:
            self.ctrl = TrackingController(self.p, self.ccfg, self.opts.controller, y, d=self.design,
                                           yaw_free=self.opts.plant == "rigid_body",
                                           rotor=self.rotor)
            self.announcer = FddAnnouncer(self.ccfg.detect_threshold)
            if self.opts.stats_path:
                self._timing = self.ctrl.time_steps()
            if self.reference is None:
                self.reference = np.array([y[0], y[2], y[4], 0.0])
        info = self.ctrl.step(y, self.reference, self._periods(t_us))
        # the command and the inputs predicted for the periods after it (frames.py): a real-time
        # vehicle whose answers are late or lost flies on them instead of holding the last one
        n = self.opts.predicted_blocks
        plan = [info.u, *self.ctrl.predicted_inputs(info.u, self.reference, n)]
        controls, flags = encode_plan(plan, self.p.pwm_input_max)
        flags |= 1 if self.opts.lockstep_flag else 0
        self.last_answer = self.link.tx.hil_actuator_controls_encode(
            t_us, controls, M.MAV_MODE_FLAG_SAFETY_ARMED, flags)
        self.last_state_us = t_us
        self.link.send(self.last_answer)
        if self.step_times is not None:
            self.step_times.append(time.perf_counter() - t0)
        self.steps += 1
        t_s = t_us * 1e-6
        tb = int(round(t_s * 1000))
        if info.gamma_hat is not None and t_s + 1e-9 >= self.next_loe_s:
            self.next_loe_s = t_s + self.opts.loe_interval_s - 1e-6
            for i, g in enumerate(info.gamma_hat):
                self.link.queue(self.link.tx.named_value_float_encode(tb, f"LOE{i + 1}".encode(), float(g)))
            self.link.queue(self.link.tx.named_value_float_encode(
                tb, THRUST_MARGIN_NAME.encode(), float(info.thrust_margin)))
        if self.landed_state == M.MAV_LANDED_STATE_LANDING and y[4] < TOUCHDOWN_QUIET_M:
            # touching down: the ground's reaction looks like a change of thrust to the ATSKF;
            # the diagnosis is kept as it was and nothing is announced
            for ev in info.events:
                log.info("not announced (touch-down): %s", fdd_text(ev, t_s))
            return
        for ev in info.events:                     # every event, as data (runs rebuild them)
            log.info("%s", fdd_text(ev, t_s))
            name, value = fdd_event_value(ev)
            self.link.queue(self.link.tx.named_value_float_encode(tb, name.encode(), value))
        if info.gamma_hat is not None:             # the texts a person reads (announcer.py)
            for ev in self.announcer.step(t_s, info.gamma_hat, info.events):
                severity = {"thrust": M.MAV_SEVERITY_NOTICE, "yaw_free": M.MAV_SEVERITY_CRITICAL,
                            "yaw_held": M.MAV_SEVERITY_NOTICE}.get(ev.kind, M.MAV_SEVERITY_WARNING)
                self.link.queue(self.link.tx.statustext_encode(severity, fdd_text(ev)[:50].encode()))
        self._publish_fdd()
        # LOE and STATUSTEXT leave with the next answer (one datagram, one wake-up of the SITL),
        # or when the link goes idle

    def _grounded(self) -> bool:
        """The vehicle says it is disarmed or on the ground (unknown: fly)."""
        return self.vehicle_armed is False or self.landed_state == M.MAV_LANDED_STATE_ON_GROUND

    def _idle(self, t_us: int) -> None:
        """Answer a state of a vehicle on the ground: zero thrust, the controller held at its
        start (it starts afresh from the state of the take-off)."""
        self.ctrl = None
        self.last_state_us = t_us
        self.last_answer = self.link.tx.hil_actuator_controls_encode(
            t_us, [0.0] * 16, 0, 1 if self.opts.lockstep_flag else 0)
        self.link.send(self.last_answer)
        self.steps += 1
        self._publish_fdd()

    def _publish_fdd(self) -> None:
        """NAMED_VALUE_INT FDD: the motors diagnosed faulty (bit i-1: motor i) and bit 4 while
        yaw is given up (the relaxed hover flies), on change and 1 Hz."""
        mask = 0
        if self.ctrl is not None:
            for i, d in enumerate(self.ctrl.detected):
                mask |= int(bool(d)) << i
            if self.ctrl.yaw_given_up:
                mask |= FDD_MASK_YAW_FREE
        now = time.monotonic()
        if mask != self._fdd_mask or now - self._fdd_sent >= 1.0:
            self._fdd_mask, self._fdd_sent = mask, now
            tb = int(round((self.last_state_us or 0) * 1e-3))
            self.link.queue(self.link.tx.named_value_int_encode(tb, b"FDD", mask))

    def _publish_counters(self) -> None:
        """The companion's own link counters, 1 Hz, as NAMED_VALUE_INT (full 32-bit counts):
        C_RX datagrams received, C_DROP everything refused, C_BAD bad data and truncated
        frames, C_REJ decoded but refused, C_WRONG for another system, C_SIG refused by signing
        (unsigned, badly signed, timestamp too old)."""
        c = self.link.counters
        tb = int(round((self.last_state_us or 0) * 1e-3)) & 0xFFFFFFFF
        for name, value in (("C_RX", c.datagrams), ("C_DROP", c.dropped),
                            ("C_BAD", c.bad_data + c.truncated), ("C_REJ", c.rejected),
                            ("C_WRONG", c.wrong_target), ("C_SIG", c.signing_refused)):
            self.link.queue(self.link.tx.named_value_int_encode(tb, name.encode(),
                                                                min(value, 2 ** 31 - 1)))
        self.link.flush()
