"""Named layout of the state vectors (paper's z-up frame, eq. 4 and eq. 7 ordering).

x_p = [x, x', y, y', z, z', phi, phi', theta, theta', psi, psi']   (12, eq. 4)
x_a = [x_p, F1, F2, F3, F4]                                         (16, eq. 7)
x   = [x_a, e1_x, e1_y, e1_z, e1_psi]                               (20, eq. 30)

Shared by the vehicle and the controller: it is a layout, not a model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

IX, IXD, IY, IYD, IZ, IZD, IPHI, IPHID, ITH, ITHD, IPSI, IPSID = range(12)
IF = slice(12, 16)
NP = 12          # n_p
NU = 4           # p
NY = 4           # m: outputs x, y, z, psi
NA = NP + NU     # 16
NX = NA + NY     # 20
OUTPUT_INDEX = (IX, IY, IZ, IPSI)
POSITION_INDEX = (IX, IY, IZ)
VELOCITY_INDEX = (IXD, IYD, IZD)
EULER_INDEX = (IPHI, ITH, IPSI)
EULER_RATE_INDEX = (IPHID, ITHD, IPSID)


@dataclass(frozen=True)
class VehicleState:
    """Truth state of the vehicle (z-up world frame, Euler angles and their rates, motor thrusts)."""

    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    euler_rad: tuple[float, float, float]          # phi (roll), theta (pitch), psi (yaw)
    euler_rate_radps: tuple[float, float, float]
    thrust_n: tuple[float, float, float, float]

    def to_array(self) -> np.ndarray:
        a = np.zeros(NA)
        a[list(POSITION_INDEX)] = self.position_m
        a[list(VELOCITY_INDEX)] = self.velocity_mps
        a[list(EULER_INDEX)] = self.euler_rad
        a[list(EULER_RATE_INDEX)] = self.euler_rate_radps
        a[IF] = self.thrust_n
        return a

    @classmethod
    def from_array(cls, a) -> "VehicleState":
        a = np.asarray(a, dtype=float)
        t = lambda idx: tuple(float(a[i]) for i in idx)  # noqa: E731
        return cls(t(POSITION_INDEX), t(VELOCITY_INDEX), t(EULER_INDEX), t(EULER_RATE_INDEX),
                   tuple(float(v) for v in a[IF]))

    @classmethod
    def hover(cls, position_m=(0.0, 0.0, 1.0), hover_thrust_n: float = 0.0) -> "VehicleState":
        return cls(tuple(position_m), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                   (hover_thrust_n,) * 4)
