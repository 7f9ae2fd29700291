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

from ..params import BatteryParams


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
