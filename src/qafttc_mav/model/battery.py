"""A simple battery for the vehicle's telemetry (BATTERY_STATUS, SYS_STATUS): pure functions.

Model (documented in sitl/README.md): a 3S lithium-polymer pack. Electrical power is the rotors'
ideal induced power by momentum theory, P_i = F_i^(3/2) / sqrt(2 rho A), over a propulsion
efficiency eta, plus a constant avionics load. The open-circuit voltage falls linearly with the
charge used from ``v_full`` to ``v_empty``, and the terminal voltage sags by the current times the
internal resistance. It is telemetry only: thrust does not depend on the voltage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class BatteryParams:
    capacity_mah: float = 2500.0       # QBall-X4 3S pack
    cells: int = 3
    v_full_per_cell: float = 4.2
    v_empty_per_cell: float = 3.5
    internal_resistance_ohm: float = 0.03
    rotor_disc_area_m2: float = 0.0507   # 10-inch propeller, pi (0.127 m)^2
    air_density_kgpm3: float = 1.225
    propulsion_efficiency: float = 0.5
    avionics_w: float = 5.0
    low_remaining: float = 0.2         # pre-arm check: arming is refused below this

    def validate(self) -> None:
        for name in ("capacity_mah", "internal_resistance_ohm", "rotor_disc_area_m2",
                     "air_density_kgpm3", "avionics_w"):
            if not getattr(self, name) > 0:
                raise ValueError(name, "must be > 0")
        if not self.cells >= 1:
            raise ValueError("cells", "must be >= 1")
        if not 0 < self.v_empty_per_cell < self.v_full_per_cell:
            raise ValueError("v_empty_per_cell", "need 0 < v_empty_per_cell < v_full_per_cell")
        if not 0 < self.propulsion_efficiency <= 1:
            raise ValueError("propulsion_efficiency", "must be within (0, 1]")
        if not 0 <= self.low_remaining < 1:
            raise ValueError("low_remaining", "must be within [0, 1)")


@dataclass(frozen=True)
class BatteryState:
    consumed_mah: float = 0.0
    voltage_v: float = 0.0
    current_a: float = 0.0

    def remaining(self, p: BatteryParams) -> float:
        return max(0.0, 1.0 - self.consumed_mah / p.capacity_mah)


def electrical_power_w(thrusts_n, p: BatteryParams) -> float:
    """Electrical power (W) at the given motor thrusts (N; a list of floats is fastest)."""
    k = 1.0 / math.sqrt(2.0 * p.air_density_kgpm3 * p.rotor_disc_area_m2)
    induced = 0.0
    for f in thrusts_n:
        if f > 0.0:
            induced += f * math.sqrt(f)
    return induced * k / p.propulsion_efficiency + p.avionics_w


def open_circuit_v(consumed_mah: float, p: BatteryParams) -> float:
    frac = min(max(consumed_mah / p.capacity_mah, 0.0), 1.0)
    return p.cells * (p.v_full_per_cell - frac * (p.v_full_per_cell - p.v_empty_per_cell))


def battery_step(s: BatteryState, thrusts_n, dt_s: float, p: BatteryParams) -> BatteryState:
    """The battery after ``dt_s`` seconds at the given motor thrusts."""
    ocv = open_circuit_v(s.consumed_mah, p)
    power = electrical_power_w(thrusts_n, p)
    # terminal voltage V = ocv - I R with P = V I: the smaller root of R I^2 - ocv I + P = 0
    disc = ocv * ocv - 4.0 * p.internal_resistance_ohm * power
    current = (ocv - math.sqrt(max(disc, 0.0))) / (2.0 * p.internal_resistance_ohm)
    consumed = s.consumed_mah + current * dt_s / 3.6
    return BatteryState(consumed, ocv - current * p.internal_resistance_ohm, current)


def battery_initial(p: BatteryParams) -> BatteryState:
    return BatteryState(0.0, open_circuit_v(0.0, p), 0.0)
