"""Events as data, from where they happen to where they are written (docs/architecture.md,
"Events"). Text is made of them only at the MAVLink edge (mavlink/frames.py), and read back
from the wire only there.
"""

from __future__ import annotations

from typing import NamedTuple


class FddEvent(NamedTuple):
    """A detection or a clearing of the fault monitor, at the time of its control period, or
    its announcement of a thrust deficit common to every motor (not a fault: motor 0, kind
    "thrust", ``gamma_hat`` the hover thrust as a fraction of the maximum), or the hand-over to
    the relaxed hover after a motor loss (kind "yaw_free": yaw given up, that motor's loss) and
    back (kind "yaw_held"; afttcs/controller.YawFree)."""

    t_s: float
    motor: int                      # 1..4 (0: all motors, kind "thrust")
    kind: str                       # "detect" (also a detected fault's estimate that moved), "clear", "thrust", "yaw_free", "yaw_held"
    gamma_hat: float | None = None  # a detection's loss (relative to the other motors); "thrust": the margin


class Detection(NamedTuple):
    """An :class:`FddEvent` as the controller makes it (it does not know the time)."""

    motor: int
    kind: str
    gamma_hat: float | None = None

    def at(self, t_s: float) -> FddEvent:
        return FddEvent(t_s, self.motor, self.kind, self.gamma_hat)


class FaultEvent(NamedTuple):
    """A fault onset (or a repair, ``loe`` 0) the vehicle applied: gamma of ``motor`` (eq. 8)."""

    t_s: float
    motor: int                      # 1..4
    loe: float


class CrashEvent(NamedTuple):
    """The vehicle crashed (sim/limits: ground impact, attitude or envelope)."""

    t_s: float
    reason: str
