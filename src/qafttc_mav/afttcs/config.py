"""The controllers' settings (configs/afttcs.yaml), as frozen dataclasses validated on load."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path as FilePath

from ..config import REPO_CONFIGS, from_mapping, load_yaml, require_positive
from ..statevec import NA, NY
from .atskf import ATSKFConfig
from .compensation import CompensationConfig
from .mrac import AdaptationConfig
from .rbfnn import RBFNNConfig
from .relaxed_hover import RelaxedHoverConfig

DEFAULT_CONTROLLER_CONFIG = REPO_CONFIGS / "afttcs.yaml"


@dataclass(frozen=True)
class LQRConfig:
    """Weights of the LQR that designs the reference model (A_m = A_0 - B K_lqr)."""

    q_state: tuple[float, ...]      # 16 entries, x_a ordering
    q_integral: tuple[float, ...]   # 4 entries, e1 (x, y, z, psi)
    r_input: float

    def validate(self) -> None:
        if len(self.q_state) != NA:
            raise ValueError("q_state", f"must have {NA} entries")
        if len(self.q_integral) != NY:
            raise ValueError("q_integral", f"must have {NY} entries")
        for name in ("q_state", "q_integral"):
            if any(v < 0 for v in getattr(self, name)):
                raise ValueError(name, "weights must be >= 0")
        if self.r_input <= 0:
            raise ValueError("r_input", "must be > 0")


@dataclass(frozen=True)
class FDDConfig:
    """Where the ATSKF's input model (eq. 10-12) is known to be wrong, Q^x_k is raised for that
    period (eq. 12 lets Q^x vary with k), so the residual goes to the state and not to gamma:

    - a motor whose predicted thrust rate K omega (1 - gamma-hat) u - omega F-hat is beyond
      ``rate_margin`` times its eq. 6 limit is rate-limited, not linear: Q^x of its thrust is
      ``q_thrust_unmodelled`` (N^2) for that period and ``unmodelled_hold_steps`` after;
    - model uncertainty: the entries of A_a that delta A scales (rotational acceleration per
      thrust, tilt coupling, motor bandwidth) are known only within ``uncertainty`` (relative);
      Q^x of the rates they drive gets (uncertainty * |term| * dt)^2, zero in a steady hover, so
      a fault at hover is still seen at once;
    - a period whose applied input is unknown (a lost state without the input history) gets
      ``q_thrust_missing`` on every thrust.

    And where the model does not hold at all, the fault filter does not learn: with the measured
    height at or below ``ground_height_m`` the vehicle is in ground contact (the ground holds it;
    eq. 1 has no ground), and gamma-hat keeps its value while its covariance grows (eq. 14-15,
    as for a lost state); the state filter runs on. Likewise while the measured yaw rate is
    above ``spin_max_radps``: eq. 1's rotational rows have no gyroscopic terms, and a vehicle
    spinning after a motor loss (afttcs/relaxed_hover.py) is far outside them."""

    rate_margin: float
    q_thrust_unmodelled: float
    unmodelled_hold_steps: int
    uncertainty: float
    q_thrust_missing: float
    ground_height_m: float
    spin_max_radps: float

    def validate(self) -> None:
        if not self.spin_max_radps > 0:
            raise ValueError("spin_max_radps", "must be > 0")
        if not 0 < self.rate_margin <= 1:
            raise ValueError("rate_margin", "must be within (0, 1]")
        for n in ("q_thrust_unmodelled", "uncertainty", "q_thrust_missing", "ground_height_m"):
            if getattr(self, n) < 0:
                raise ValueError(n, "must be >= 0")
        if self.unmodelled_hold_steps < 0:
            raise ValueError("unmodelled_hold_steps", "must be >= 0")


@dataclass(frozen=True)
class EnvelopeConfig:
    """The flight envelope set-points must lie in (the companion rejects the rest):
    |x|, |y| <= xy_max_m and z_min_m <= z <= z_max_m (model frame, z up, m)."""

    xy_max_m: float
    z_min_m: float
    z_max_m: float

    def validate(self) -> None:
        require_positive(self, "xy_max_m")
        if not 0 <= self.z_min_m < self.z_max_m:
            raise ValueError("z_min_m", "need 0 <= z_min_m < z_max_m")

    def contains(self, r) -> bool:
        return (abs(r[0]) <= self.xy_max_m and abs(r[1]) <= self.xy_max_m
                and self.z_min_m <= r[2] <= self.z_max_m)


@dataclass(frozen=True)
class ControllerConfig:
    lqr: LQRConfig
    adaptation: AdaptationConfig
    atskf: ATSKFConfig
    fdd: FDDConfig
    rbfnn: RBFNNConfig
    compensation: CompensationConfig
    envelope: EnvelopeConfig
    relaxed_hover: RelaxedHoverConfig
    reference_rate_limit: tuple[float, float, float, float]  # shaping of r: x, y, z (m/s), psi (rad/s)
    integral_limit: float           # |e1| clamp (anti wind-up), m s
    integral_model_settled: float   # the integral runs once every |y_m - r| is below this (m, rad)
    integral_hold_s: float          # and has been for this long (s)
    detect_threshold: float         # gamma-hat above this: fault detected (STATUSTEXT)
    clear_threshold: float          # gamma-hat below this: fault cleared

    def validate(self) -> None:
        if len(self.reference_rate_limit) != 4 or any(v <= 0 for v in self.reference_rate_limit):
            raise ValueError("reference_rate_limit", "must be 4 entries > 0")
        if self.integral_limit <= 0:
            raise ValueError("integral_limit", "must be > 0")
        if self.integral_model_settled <= 0:
            raise ValueError("integral_model_settled", "must be > 0")
        if not 0 <= self.integral_hold_s <= 60:
            raise ValueError("integral_hold_s", "must be within [0, 60] s")
        if not 0 < self.clear_threshold < self.detect_threshold < 1:
            raise ValueError("detect_threshold", "need 0 < clear_threshold < detect_threshold < 1")


def load_controller_config(path: str | FilePath = DEFAULT_CONTROLLER_CONFIG) -> ControllerConfig:
    return from_mapping(ControllerConfig, load_yaml(path), path)
