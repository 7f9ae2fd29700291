"""Scenario configs (configs/scenarios/*.yaml): references, faults, model uncertainty, plant kind.

References are piecewise constant (square waves are steps): ``reference.initial`` gives
[x, y, z, psi] (z-up, metres and radians) and each entry of ``reference.steps`` changes the named
axes from ``t_s`` on.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import REPO_CONFIGS, from_mapping, load_yaml
from .faults import Fault, gamma_at

SCENARIO_DIR = REPO_CONFIGS / "scenarios"
INJECTION_METHODS = ("param", "command")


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
    plant: str                          # "nonlinear" | "linear"
    delta_a: float                      # model uncertainty: delta A = delta_a * A
    initial_position_m: tuple[float, float, float]
    reference: Reference
    faults: tuple[Fault, ...] = ()
    fault_injection: str = "param"      # over MAVLink: PARAM_SET SIM_MOTn_LOE or MAV_CMD_INJECT_FAILURE

    def validate(self) -> None:
        if self.duration_s <= 0:
            raise ValueError("duration_s", "must be > 0")
        if self.plant not in ("nonlinear", "linear"):
            raise ValueError("plant", "must be 'nonlinear' or 'linear'")
        if not -0.9 < self.delta_a < 1.0:
            raise ValueError("delta_a", "must be within (-0.9, 1)")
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
        from dataclasses import replace
        return replace(self, faults=())

    def events(self) -> list[float]:
        """Times at which the reference or the faults change."""
        return sorted({s.t_s for s in self.reference.steps} | {f.t_s for f in self.faults})


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path as given, or a bare name looked up in configs/scenarios/ ('scenario2')."""
    p = Path(name_or_path)
    if p.exists() or p.suffix in (".yaml", ".yml") or len(p.parts) > 1:
        return p
    return SCENARIO_DIR / f"{p.name}.yaml"


def load_scenario(name_or_path: str | Path) -> Scenario:
    path = resolve_scenario_path(name_or_path)
    return from_mapping(Scenario, load_yaml(path), path)
