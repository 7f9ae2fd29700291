"""The vehicle's side of the offboard link: each control period's state datagram for the
companion, and the commands that come back (docs/mavlink.md).

Each period the companion gets, in one datagram: the navigator's set-point
(SET_POSITION_TARGET_LOCAL_NED, when it changed and once a second), the vehicle's HEARTBEAT and
EXTENDED_SYS_STATE (when they changed and once a second), ACTUATOR_OUTPUT_STATUS (the inputs
applied in the last 8 periods) and ODOMETRY (the measured state). A command (HIL_ACTUATOR_CONTROLS)
is checked (finite, clamped to [0, 1], not older than the newest, not for a state not yet sent)
and kept with its predicted inputs; in real time the vehicle flies the entry of the newest
command for the coming period (:meth:`Offboard.planned_input`).
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
from pymavlink.dialects.v20 import common as M

from ..mavlink.frames import POSITION_YAW_MASK, model_to_ned, predicted_count
from ..mavlink.ids import COMPANION_COMPID
from .status import VehicleStatus

NAN21 = [float("nan")] + [0.0] * 20
COMPANION_FRESH_S = 1.0       # pre-arm: a command from the companion within this long (wall)


class Offboard:
    """``link`` the offboard UdpLink, ``clock`` the vehicle's, ``sysid`` its system id,
    ``quiet`` the vehicle's rate-limited log; ``on_latency(s)`` gets each real-time answer's
    latency."""

    def __init__(self, link, clock, sysid: int, lockstep: bool, speed: float, quiet,
                 on_latency=None):
        self.link, self.clock, self.sysid = link, clock, sysid
        self.lockstep, self.speed, self.quiet = lockstep, speed, quiet
        self.on_latency = on_latency
        self.last_command_wall: float | None = None
        self._applied: deque = deque(maxlen=8)   # inputs of the last periods
        self._sent_at: dict[int, float] = {}
        self.reset()

    @property
    def k(self) -> int:
        return self.clock.k

    def reset(self) -> None:
        """What one flight accumulates (at start, and again at a new flight)."""
        self.command: np.ndarray | None = None        # last valid command (PWM inputs)
        self.command_step: int | None = None          # time_usec // dt_us of that command
        self.plan: list[np.ndarray] = []              # the command and its predicted inputs
        self.held = 0                                 # real time: missed ticks past the plan
        self._applied.clear()
        self._state_k = -1                            # the step whose state is in _state_buf
        self._state_buf = b""
        self._sent_sp = None                          # the set-point last sent to the companion
        self._sent_status = None                      # (armed, mode, landed) last sent to it

    def record(self, u_applied: np.ndarray) -> None:
        """The inputs the plant applied in the period that just ended."""
        self._applied.append(u_applied.copy())

    def companion_ok(self) -> bool:
        """A command from the companion within COMPANION_FRESH_S (wall; scaled below speed 1)."""
        return (self.last_command_wall is not None and time.monotonic() - self.last_command_wall
                <= COMPANION_FRESH_S * max(1.0, 1 / self.speed))

    # ------------------------------------------------------------------ the state datagram
    def send_state(self, status: VehicleStatus, target, measured, status_frames,
                   u_max: float) -> None:
        """The state datagram of step k (``measured()``: the noisy x_p, drawn only for a new
        step; ``status_frames``: the vehicle's HEARTBEAT and EXTENDED_SYS_STATE encoders). A
        resend repeats the same frame: a new noisy measurement would shift the noise sequence
        (the run would differ from ``simulate``)."""
        if self._state_k != self.k:
            self._state_buf = (self._companion_status(status, target, status_frames) +
                               self.link.pack(self._applied_inputs(u_max)) +
                               self.link.pack(self._odometry(measured())))
            self._state_k = self.k
        self.link.send_raw(self._state_buf)      # after anything queued for the companion
        if not self.lockstep:
            self._sent_at[self.k] = time.perf_counter()
            self._sent_at.pop(self.k - 50, None)

    def _applied_inputs(self, u_max: float):
        """ACTUATOR_OUTPUT_STATUS sent with (before) the ODOMETRY of step k: the inputs the
        plant applied in the periods before it, so that the companion's estimator uses what the
        vehicle really did (a lost or late command makes the vehicle hold its last one).
        ``actuator[4 j + i]`` is motor i+1's input over [t_k - (j+1) dt, t_k - j dt] on the
        HIL_ACTUATOR_CONTROLS scale (0..1), j = 0..7 (newest first); ``active`` has a bit per
        filled entry (none before the first step)."""
        vals = [math.nan] * 32
        active = 0
        for j, u in enumerate(reversed(self._applied)):
            for i in range(4):
                vals[4 * j + i] = float(u[i]) / u_max
                active |= 1 << (4 * j + i)
        return self.link.tx.actuator_output_status_encode(self.clock.time_us, active, vals)

    def _companion_status(self, status: VehicleStatus, sp, status_frames) -> bytes:
        """The navigator's set-point and the vehicle's status for the companion, when they
        changed (and once a second): they must precede the state they apply to."""
        out = b""
        tx = self.link
        # once a second, and with every state while the companion is silent (one that starts
        # or restarts gets the set-point and status with its first state)
        refresh = self.k % 50 == 0 or (not self.lockstep and (
            self.last_command_wall is None or time.monotonic() - self.last_command_wall > 0.1))
        now = (status.armed, status.mode, status.landed)
        if now != self._sent_status or refresh:
            self._sent_status = now
            heartbeat, extended = status_frames
            out += tx.pack(heartbeat(tx.tx)) + tx.pack(extended(tx.tx))
        if sp is not None and (sp != self._sent_sp or refresh):
            self._sent_sp = sp
            out += tx.pack(tx.tx.set_position_target_local_ned_encode(
                int(round(status.t_s * 1000)), self.sysid, COMPANION_COMPID,
                M.MAV_FRAME_LOCAL_NED, POSITION_YAW_MASK, sp[0], sp[1], sp[2], 0, 0, 0, 0, 0, 0, sp[3], 0))
        return out

    def _odometry(self, measured: np.ndarray):
        mn = model_to_ned(measured)
        return self.link.tx.odometry_encode(
            self.clock.time_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *mn.pos, mn.q,
            *mn.vel_body, *mn.rates, NAN21, NAN21, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)

    # ------------------------------------------------------------------ the commands
    def on_controls(self, link, msg, u_max: float) -> None:
        """A HIL_ACTUATOR_CONTROLS from the companion."""
        step = int(round(msg.time_usec / self.clock.dt_us))
        if step > self.k:
            # an answer to a state not sent yet: a corrupted or forged time, which would
            # otherwise make every true answer after it look stale
            link.counters.count("rejected", "command ahead of the vehicle")
            return
        if self.command_step is not None and step < self.command_step:
            # overtaken on the way by a newer answer (jitter): its plan is older, never use it
            link.counters.count("rejected", "stale command")
            return
        c = self.checked(link, msg.controls[:4], "controls")
        if c is None:
            return
        self.command = np.array(c) * u_max
        self.command_step = step
        self.plan = [self.command] + self._predicted(link, msg, u_max)
        sent = self._sent_at.pop(self.command_step, None)
        if sent is not None and self.command_step > 50 and self.on_latency is not None:
            self.on_latency(time.perf_counter() - sent)
        self.last_command_wall = time.monotonic()

    def checked(self, link, values, what: str) -> list[float] | None:
        """A HIL_ACTUATOR_CONTROLS' ``what`` ("controls" or "predicted controls"): None when one
        is not finite, else clamped to [0, 1]; either counted and logged (rate-limited)."""
        c = list(values)
        if not all(math.isfinite(v) for v in c):
            link.counters.count("rejected", f"non-finite {what}")
            self.quiet.warning(f"non-finite {what}", "rejected HIL_ACTUATOR_CONTROLS with "
                               "non-finite %s %s", what, c)
            return None
        if not all(0.0 <= v <= 1.0 for v in c):
            link.counters.count("rejected", f"{what} out of [0, 1] (clamped)")
            self.quiet.warning(f"{what} clamped", "clamped HIL_ACTUATOR_CONTROLS%s out of "
                               "[0, 1]: %s", "" if what == "controls" else " " + what, c)
            c = [min(max(v, 0.0), 1.0) for v in c]
        return c

    def _predicted(self, link, msg, u_max: float) -> list[np.ndarray]:
        """The inputs a command predicts for the periods after its own (frames.py), checked as
        the command is; none when it has none or one is not finite (the command stands)."""
        n = predicted_count(msg.flags)
        p = self.checked(link, msg.controls[4:4 + 4 * n], "predicted controls") if n else None
        if p is None:
            return []
        return [np.array(p[4 * j:4 * j + 4]) * u_max for j in range(n)]

    def planned_input(self) -> np.ndarray:
        """Real time: the input for the coming period from the newest command. Its entry j is
        for the j-th period after its state's; this tick's is usually j = 1 (the answer to the
        previous state). Past its last entry (answers late or lost), the vehicle holds that
        one. A command without predictions has one entry: it is held, as before."""
        j = self.k - self.command_step
        if j >= max(2, len(self.plan)):
            self.held += 1              # the previous answer is missing and nothing is planned
        return self.plan[min(max(j, 0), len(self.plan) - 1)]
