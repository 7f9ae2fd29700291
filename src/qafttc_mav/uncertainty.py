"""Model uncertainty a user can name: how the simulated vehicle (the truth) differs from the
nominal one the controller is designed for (docs/design-choices.md, "Model uncertainty").

A scenario's ``uncertainty:`` block (or a campaign's axes of the same names):

- ``delta_a``: the paper's delta A = delta_a A (scenario 1: -0.4), realised on the nonlinear
  plant through the physical parameters behind A's non-kinematic entries (vehicle/plant.py);
- ``mass_scale``: the vehicle's mass is ``mass_scale`` times nominal (a payload, a heavier
  battery); hover needs that much more thrust, translational drag decelerates it less;
- ``thrust_gain_scale``: each motor gives this many times the nominal thrust for the same
  command, its maximum thrust included (propellers, motor wear, battery sag); one number for
  every motor or four, motor 1 first;
- ``inertia_scale``: the moments of inertia are this many times nominal (mass further out);
- ``cog_offset_m``: [x, y] of the centre of gravity from the rotors' centre in the body frame
  (x towards the nose, y to the left, z up): the total thrust then has a moment about it,
  roll -y U1 and pitch +x U1, which the motors must cancel in hover.

Every one applies to the truth plant only, ``nonlinear`` and ``linear`` alike; the controller and
its FDD keep the nominal parameters.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

SCALE_RANGE = (0.5, 2.0)        # a vehicle further off its nominal model is another vehicle
COG_MAX_M = 0.05                # a 5 cm offset on a 0.2 m arm needs a quarter of a motor's range


def _scale_ok(v: float) -> bool:
    return SCALE_RANGE[0] <= v <= SCALE_RANGE[1]


@dataclass(frozen=True)
class Uncertainty:
    delta_a: float = 0.0
    mass_scale: float = 1.0
    thrust_gain_scale: float | tuple[float, float, float, float] = 1.0
    inertia_scale: float = 1.0
    cog_offset_m: tuple[float, float] = (0.0, 0.0)

    def validate(self) -> None:
        if not -0.9 < self.delta_a < 1.0:
            raise ValueError("delta_a", f"must be within (-0.9, 1), got {self.delta_a}")
        for name in ("mass_scale", "inertia_scale"):
            if not _scale_ok(getattr(self, name)):
                raise ValueError(name, f"must be within {list(SCALE_RANGE)}, got "
                                       f"{getattr(self, name)}")
        if not all(_scale_ok(v) for v in self.thrust_gains):
            raise ValueError("thrust_gain_scale", f"each must be within {list(SCALE_RANGE)}, got "
                                                  f"{self.thrust_gain_scale}")
        if not all(math.isfinite(v) and abs(v) <= COG_MAX_M for v in self.cog_offset_m):
            raise ValueError("cog_offset_m", f"each must be within +/-{COG_MAX_M} m, got "
                                             f"{list(self.cog_offset_m)}")

    @property
    def thrust_gains(self) -> tuple[float, float, float, float]:
        """The thrust gain scale of each motor."""
        g = self.thrust_gain_scale
        return tuple(float(v) for v in g) if isinstance(g, tuple) else (float(g),) * 4

    @property
    def nominal(self) -> bool:
        return (self.delta_a == 0.0 and self.mass_scale == 1.0 and self.inertia_scale == 1.0
                and self.thrust_gains == (1.0,) * 4 and tuple(self.cog_offset_m) == (0.0, 0.0))

    def physical(self, p):
        """The vehicle parameters ``p`` (params.VehicleParams) of the truth, delta_a aside (the
        plant realises it by its kind): mass, inertias, thrust gains and centre of gravity."""
        return dataclasses.replace(
            p, mass_kg=p.mass_kg * self.mass_scale, ixx_kgm2=p.ixx_kgm2 * self.inertia_scale,
            iyy_kgm2=p.iyy_kgm2 * self.inertia_scale, izz_kgm2=p.izz_kgm2 * self.inertia_scale,
            motor_thrust_scale=self.thrust_gains, cog_offset_m=tuple(self.cog_offset_m))
