"""The vehicle's status at one moment, as the services read it (PX4's vehicle_status and
friends): built by the vehicle when a service asks (``Sitl.status`` in vehicle.py), read-only.
The services return messages made from it instead of reaching into the plant or the navigator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

from ..autopilot.modes import Mode
from ..autopilot.navigator import Landed
from ..mavlink.frames import NedState
from ..model.battery import BatteryState
from ..params import BatteryParams, HomeParams


@dataclass(frozen=True)
class VehicleStatus:
    k: int                         # control step (simulated time k dt)
    t_s: float
    time_us: int
    armed: bool
    mode: Mode
    landed: Landed
    crashed: bool
    fdd_mask: int                  # the companion's diagnosis (bit i-1: motor i; bit 4: yaw given up)
    failsafe: bool                 # the vehicle's own failsafe flies it
    ned: NedState                  # the true state in NED (telemetry is the truth)
    u_applied: tuple[float, ...]   # the inputs the plant applied in the last period
    u_max: float
    battery: BatteryState
    battery_params: BatteryParams
    home: HomeParams
    instance: int
    # the pre-arm checks are evaluated when first read (most periods nobody reads them)
    prearm_checks: Callable[[], list[str]] = field(repr=False, compare=False)

    @cached_property
    def prearm_failures(self) -> tuple[str, ...]:
        """What the pre-arm checks refuse now, evaluated once per snapshot."""
        return tuple(self.prearm_checks())

    @property
    def battery_low(self) -> bool:
        return self.battery.remaining(self.battery_params) < self.battery_params.low_remaining
