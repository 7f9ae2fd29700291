"""Physical parameters of the QBall-X4 (frozen dataclasses loaded and validated from YAML).

These are *data*: the vehicle (truth model) loads them as the truth, the companion loads the same
file as its nominal model. Neither direction imports the other's code.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .config import REPO_CONFIGS, from_mapping, load_yaml, require_positive, require_within

DEFAULT_VEHICLE_CONFIG = REPO_CONFIGS / "qballx4.yaml"


CONTROL_RATE_RANGE_HZ = (10.0, 1000.0)
MAX_PHYSICS_SUBSTEPS = 100


# the battery of the vehicle's telemetry (model/battery.py has the model)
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
class VehicleParams:
    """Parameters of eq. 1, 2, 5, 6 (units in names)."""

    mass_kg: float
    gravity_mps2: float
    arm_length_m: float                    # L, eq. 2
    ixx_kgm2: float
    iyy_kgm2: float
    izz_kgm2: float
    thrust_gain_n: float                   # K, eq. 5 (N per unit PWM input)
    motor_bandwidth_radps: float           # omega, eq. 5
    yaw_moment_coeff_m: float              # K_y, eq. 2 (N m per N)
    pwm_input_max: float                   # u_max: controls[i] = 1 maps to u = u_max
    thrust_max_n: float                    # F-bar, eq. 5
    thrust_rate_min_nps: float             # lower bound of F_d, eq. 6
    thrust_rate_max_nps: float             # upper bound of F_d, eq. 6
    drag_translational_nspm: tuple[float, float, float]   # k1, k2, k3, eq. 1
    drag_rotational: tuple[float, float, float]           # k4, k5 (N s), k6 (N m s), eq. 1
    control_rate_hz: float
    physics_substeps: int                  # RK4 steps per control period
    crash_speed_mps: float                 # touchdown faster than this is a crash
    crash_tilt_rad: float                  # tilt beyond this is a crash (vehicle lost)
    # how the truth differs from the nominal vehicle (uncertainty.py; the nominal has neither)
    motor_thrust_scale: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    cog_offset_m: tuple[float, float] = (0.0, 0.0)   # centre of gravity [x, y], body frame

    def validate(self) -> None:
        require_positive(self, "mass_kg", "gravity_mps2", "arm_length_m", "ixx_kgm2", "iyy_kgm2",
                         "izz_kgm2", "thrust_gain_n", "motor_bandwidth_radps", "pwm_input_max",
                         "thrust_max_n", "thrust_rate_max_nps", "control_rate_hz",
                         "physics_substeps", "crash_speed_mps", "crash_tilt_rad")
        # bounds a machine can run (a 0.001 Hz rate or 10^6 RK4 substeps would look like a hang)
        if not CONTROL_RATE_RANGE_HZ[0] <= self.control_rate_hz <= CONTROL_RATE_RANGE_HZ[1]:
            raise ValueError("control_rate_hz", f"must be within {CONTROL_RATE_RANGE_HZ} Hz, got "
                             f"{self.control_rate_hz}")
        if self.physics_substeps > MAX_PHYSICS_SUBSTEPS:
            raise ValueError("physics_substeps", f"must be at most {MAX_PHYSICS_SUBSTEPS}, got "
                             f"{self.physics_substeps}")
        if self.thrust_rate_min_nps >= 0:
            raise ValueError("thrust_rate_min_nps", "must be < 0")
        if 4 * self.thrust_max_n <= self.mass_kg * self.gravity_mps2:
            raise ValueError("thrust_max_n", "four motors cannot lift the vehicle")
        for name in ("drag_translational_nspm", "drag_rotational"):
            if any(k < 0 for k in getattr(self, name)):
                raise ValueError(name, "drag coefficients must be >= 0")
        if not all(v > 0 for v in self.motor_thrust_scale):
            raise ValueError("motor_thrust_scale", "must be > 0")

    @property
    def dt_s(self) -> float:
        """Control (sampling) period, eq. 12."""
        return 1.0 / self.control_rate_hz

    @property
    def hover_thrust_n(self) -> float:
        """Per-motor thrust at hover: m g / 4."""
        return self.mass_kg * self.gravity_mps2 / 4.0

    @property
    def hover_input(self) -> float:
        """Per-motor PWM input at hover: m g / (4 K)."""
        return self.hover_thrust_n / self.thrust_gain_n


@dataclass(frozen=True)
class RotorParams:
    """The rotors as spinning bodies, for ``plant: rigid_body`` only (vehicle/rigid_plant.py): the
    paper's eq. 1-2 have no rotor inertia. A rotor's speed is Omega = sqrt(F / k_T) (static
    thrust F = k_T Omega^2, e.g. Bouabdallah 2007, eq. 2.11); its angular momentum J_r Omega is
    along the body z axis, signed by its spin (eq. 2: rotors 1, 2 clockwise, 3, 4
    counter-clockwise seen from above). None of the three is published for the QBall-X4; the
    values in configs/qballx4.yaml are chosen for its 10-inch propellers (reasons there)."""

    inertia_kgm2: float = 5.0e-5        # J_r: propeller, hub and motor bell about the spin axis
    thrust_coeff_nps2: float = 1.4e-5   # k_T, N s^2 (F = k_T Omega^2)
    speed_min_radps: float = 100.0      # floor of Omega in d Omega / dt = F' / (2 k_T Omega)

    def validate(self) -> None:
        if not self.inertia_kgm2 >= 0:
            raise ValueError("inertia_kgm2", "must be >= 0")
        for name in ("thrust_coeff_nps2", "speed_min_radps"):
            if not getattr(self, name) > 0:
                raise ValueError(name, "must be > 0")


@dataclass(frozen=True)
class NoiseParams:
    """Standard deviations of the white measurement noise added to the measured state."""

    position_m: float
    velocity_mps: float
    attitude_rad: float
    rate_radps: float

    def validate(self) -> None:
        for n in ("position_m", "velocity_mps", "attitude_rad", "rate_radps"):
            if getattr(self, n) < 0:
                raise ValueError(n, "must be >= 0")

    def state_sigma(self):
        """Sigma per entry of the 12-state measurement x_p (eq. 4 ordering)."""
        p, v, a, r = self.position_m, self.velocity_mps, self.attitude_rad, self.rate_radps
        return (p, v, p, v, p, v, a, r, a, r, a, r)


@dataclass(frozen=True)
class HomeParams:
    """Geodetic home point for GLOBAL_POSITION_INT (default: Concordia University, Montreal,
    as configs/qballx4.yaml)."""

    lat_deg: float = 45.4972
    lon_deg: float = -73.5789
    alt_m: float = 30.0            # AMSL

    def validate(self) -> None:
        require_within(self, "lat_deg", -90, 90)
        require_within(self, "lon_deg", -180, 180)


@dataclass(frozen=True)
class VehicleConfig:
    vehicle: VehicleParams
    noise: NoiseParams
    home: HomeParams = field(default_factory=HomeParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    rotor: RotorParams = field(default_factory=RotorParams)


def load_vehicle_config(path: str | Path = DEFAULT_VEHICLE_CONFIG) -> VehicleConfig:
    """Load and validate ``configs/qballx4.yaml`` (or another file of the same schema)."""
    return from_mapping(VehicleConfig, load_yaml(path), path)


__all__ = ["VehicleParams", "RotorParams", "NoiseParams", "HomeParams", "VehicleConfig",
           "load_vehicle_config", "DEFAULT_VEHICLE_CONFIG"]
