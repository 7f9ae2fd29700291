"""The vehicle's clock: simulated time k dt, and the lockstep hold a scenario driver uses.

Lockstep: state k is sent as ODOMETRY and the plant advances only when HIL_ACTUATOR_CONTROLS with
the same ``time_usec`` arrives. A scenario driver holds the clock with ``MAV_CMD_USER_1``
(param1 = hold time in s): the SITL runs up to that control step, stops before applying it and
answers COMMAND_ACK ACCEPTED (IN_PROGRESS on receipt). Whatever the driver sends before its next
hold then takes effect on exactly that step (UDP on loopback keeps the order of one sender).
Real time: the plant advances on the wall clock times ``--speed``.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as M


class Clock:
    def __init__(self, dt: float, lockstep: bool, hold_start: bool):
        self.dt = dt
        self.dt_us = int(round(dt * 1e6))
        self.k = 0
        self.lockstep = lockstep
        self.hold_t: float | None = 0.0 if hold_start else None
        self.hold_acked = False
        self._hold = None            # (link, Cmd) of the hold to answer when reached

    @property
    def t(self) -> float:
        return self.k * self.dt

    @property
    def time_us(self) -> int:
        return self.k * self.dt_us

    def tick(self) -> None:
        """One control period has passed."""
        self.k += 1

    def restart(self) -> None:
        """A new flight (lockstep, while held): time 0, held at 0, the hold answered."""
        self.k = 0
        self.hold_t = 0.0
        self.hold_acked = True          # the new flight's command is the answer

    def reboot(self) -> None:
        """A reboot: time 0 again (time_boot_ms and the state's time_usec restart); a
        lockstep driver's hold stays as it asked."""
        self.k = 0

    def at_hold(self) -> bool:
        return self.hold_t is not None and self.t >= self.hold_t - 1e-9

    def request_hold(self, link, c):
        """MAV_CMD_USER_1 (a Cmd): hold before the step at param1 s. IN_PROGRESS now."""
        t = c.params[0]
        if not self.lockstep or not math.isfinite(t) or t < 0:
            return M.MAV_RESULT_DENIED
        self.hold_t = float(t)
        self.hold_acked = False
        self._hold = (link, c)
        return M.MAV_RESULT_IN_PROGRESS

    def ack_hold(self) -> None:
        """At the hold: answer the driver's command ACCEPTED, once."""
        if self.hold_acked or self._hold is None:
            return
        link, c = self._hold
        link.send(link.tx.command_ack_encode(c.command, M.MAV_RESULT_ACCEPTED, 100, 0, *c.src))
        self.hold_acked = True
