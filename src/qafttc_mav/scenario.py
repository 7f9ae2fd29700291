"""Scenario configs (configs/scenarios/*.yaml): references, faults, model uncertainty, plant kind.

Model uncertainty is the ``uncertainty:`` block (uncertainty.py: delta_a, mass_scale,
thrust_gain_scale, inertia_scale, cog_offset_m); a top-level ``delta_a`` is the same as the
block's and may not be given with it. :attr:`Scenario.truth` is the uncertainty that applies.

References are piecewise constant (square waves are steps): ``reference.initial`` gives
[x, y, z, psi] (z-up, metres and radians) and each entry of ``reference.steps`` changes the named
axes from ``t_s`` on.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .config import REPO_CONFIGS, from_mapping, load_yaml, resolve_named
from .errors import ConfigError
from .faults import Fault, gamma_at
from .uncertainty import Uncertainty

SCENARIO_DIR = REPO_CONFIGS / "scenarios"
INJECTION_METHODS = ("param", "command")
# vehicle/plant.py's PLANT_KINDS; MAV_CMD_USER_2's param6 is a plant's index here
PLANTS = ("nonlinear", "linear", "rigid_body")
# what a run can hold: every flight keeps per-step arrays of its whole duration in memory (and
# the reference is evaluated against every step of it), so the sizes are capped at load
MAX_DURATION_S = 36000.0        # 10 h of simulated time
MAX_REFERENCE_STEPS = 1000
MAX_FAULTS = 100
MAX_CONTROL_STEPS = 3_600_000   # duration x control rate: 10 h at 100 Hz (about 2 GB per flight)


@dataclass(frozen=True)
class ReferenceStep:
    t_s: float
    x: float | None = None
    y: float | None = None
    z: float | None = None
    psi: float | None = None

    def validate(self) -> None:
        if self.t_s < 0:
            raise ValueError("t_s", "must be >= 0")
        if all(v is None for v in (self.x, self.y, self.z, self.psi)):
            raise ValueError("t_s", "a step must change at least one of x, y, z, psi")


@dataclass(frozen=True)
class Reference:
    initial: tuple[float, float, float, float]
    steps: tuple[ReferenceStep, ...] = ()


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    plant: str                          # one of PLANTS
    initial_position_m: tuple[float, float, float]
    reference: Reference
    faults: tuple[Fault, ...] = ()
    fault_injection: str = "param"      # over MAVLink: PARAM_SET SIM_MOTn_LOE or MAV_CMD_INJECT_FAILURE
    delta_a: float = 0.0                # model uncertainty: delta A = delta_a * A (or in the block)
    uncertainty: Uncertainty = Uncertainty()

    @property
    def truth(self) -> Uncertainty:
        """The model uncertainty of the simulated vehicle (the top-level delta_a folded in)."""
        if self.delta_a == 0.0:
            return self.uncertainty
        return replace(self.uncertainty, delta_a=self.delta_a)

    def validate(self) -> None:
        if not 0 < self.duration_s <= MAX_DURATION_S:
            raise ValueError("duration_s", f"must be > 0 and <= {MAX_DURATION_S:.0f} s, "
                                           f"got {self.duration_s:g}")
        if len(self.reference.steps) > MAX_REFERENCE_STEPS:
            raise ValueError("reference.steps", f"at most {MAX_REFERENCE_STEPS} steps, got "
                                                f"{len(self.reference.steps)}")
        if len(self.faults) > MAX_FAULTS:
            raise ValueError("faults", f"at most {MAX_FAULTS} faults, got {len(self.faults)}")
        if self.plant not in PLANTS:
            raise ValueError("plant", f"must be one of {', '.join(PLANTS)}, got {self.plant!r}")
        if not -0.9 < self.delta_a < 1.0:
            raise ValueError("delta_a", "must be within (-0.9, 1)")
        if self.delta_a != 0.0 and self.uncertainty.delta_a != 0.0:
            raise ValueError("delta_a", "given both at the top level and in uncertainty: give it "
                                        "once")
        if self.initial_position_m[2] < 0:
            raise ValueError("initial_position_m", "z must be >= 0 (z up)")
        if self.fault_injection not in INJECTION_METHODS:
            raise ValueError("fault_injection", f"must be one of {INJECTION_METHODS}")
        if self.fault_injection == "command" and any(f.loe not in (0.0, 1.0) for f in self.faults):
            raise ValueError("fault_injection", "MAV_CMD_INJECT_FAILURE can only set LOE 0 or 1")
        for f in self.faults:
            if f.t_s > self.duration_s:
                raise ValueError("faults", f"fault at {f.t_s} s is after the end of the run")

    def reference_at(self, t_s: float, eps: float = 1e-9) -> np.ndarray:
        r = np.array(self.reference.initial, dtype=float)
        for s in self.reference.steps:
            if s.t_s <= t_s + eps:
                for i, v in enumerate((s.x, s.y, s.z, s.psi)):
                    if v is not None:
                        r[i] = v
        return r

    def gamma_at(self, t_s: float) -> np.ndarray:
        return gamma_at(self.faults, t_s)

    def without_faults(self) -> "Scenario":
        """The fault-free twin (behind peak_deviation_m)."""
        return replace(self, faults=())

    def events(self) -> list[float]:
        """Times at which the reference or the faults change."""
        return sorted({s.t_s for s in self.reference.steps} | {f.t_s for f in self.faults})


def check_run_size(scenario: Scenario, dt_s: float, path: str | Path) -> None:
    """ConfigError (naming the scenario file and duration_s) if the scenario at control period
    ``dt_s`` (the vehicle config's) has more control steps than a run can hold in memory."""
    n = scenario.duration_s / dt_s
    if not n <= MAX_CONTROL_STEPS:
        raise ConfigError(path, "duration_s", f"{scenario.duration_s:g} s at a control rate of "
                          f"{1 / dt_s:g} Hz is {n:.3g} control steps, more than a run can hold "
                          f"({MAX_CONTROL_STEPS})")


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A scenario by path or by name in configs/scenarios/ ('scenario2'), from any working
    directory (config.resolve_named)."""
    return resolve_named(name_or_path, SCENARIO_DIR, "scenario")


def load_scenario(name_or_path: str | Path) -> Scenario:
    path = resolve_scenario_path(name_or_path)
    return from_mapping(Scenario, load_yaml(path), path)
