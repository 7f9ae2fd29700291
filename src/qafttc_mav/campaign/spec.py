"""Campaign files (configs/campaigns/*.yaml): which flights a fault-injection campaign flies.

```yaml
name: smoke
scenario: hover          # base scenario (name or path): references, duration, start
duration_s: 20.0         # optional override
controllers: [afttcs, mrac]
sampling: grid           # or random: cases N, seed S, and the numeric axes give [lo, hi]
axes:
  motor: [1, 2, 3, 4]    # or pairs such as [1, 3] for simultaneous faults
  loe: [0.2, 0.5]
  onset_s: [8.0]
  delta_a: [0.0]
  seed: [0, 1]
  # optional: mass_scale, thrust_gain_scale, inertia_scale (uncertainty.py), plant
```

Grid: every combination of the axes, in that order (motor slowest). Random: ``cases`` draws
with numpy's PCG64 seeded by ``seed``: motor and seed are chosen from their lists; loe, onset_s
and delta_a uniformly in [lo, hi] when given two numbers, else chosen from the list. Every case
replaces the base scenario's faults with its own (the motors at ``onset_s`` with ``loe``) and
its delta A; references, plant and start stay the base scenario's. ``loe: [0.0]`` makes a case
without a fault (a fault-free campaign). The optional axes ``mass_scale``, ``thrust_gain_scale``
(every motor), ``inertia_scale`` and ``plant`` replace the base scenario's uncertainty and plant
kind where given (random sampling draws them after the others, so a file without them draws the
same cases as before).
"""

from __future__ import annotations

import hashlib
import itertools
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..afttcs.controller import CONTROLLER_KINDS
from ..config import REPO_CONFIGS, from_mapping, load_yaml, resolve_named, short
from ..errors import ConfigError
from ..faults import Fault
from ..scenario import PLANTS, Scenario, load_scenario, resolve_scenario_path
from ..uncertainty import SCALE_RANGE

AXES = ("motor", "loe", "onset_s", "delta_a", "seed")
UNCERTAINTY_AXES = ("mass_scale", "thrust_gain_scale", "inertia_scale")
OPTIONAL_AXES = UNCERTAINTY_AXES + ("plant",)
MAX_CASES = 100_000


@dataclass(frozen=True)
class Case:
    case_id: str
    motors: tuple[int, ...]
    loe: float
    onset_s: float
    delta_a: float
    seed: int
    variant: tuple[tuple[str, float | str], ...] = ()    # the optional axes given, by name

    @property
    def faulted(self) -> bool:
        """The case injects a fault (loe 0: a fault-free flight, its own twin)."""
        return self.loe > 0.0

    def twin_key(self) -> tuple:
        """Cases with the same key share their fault-free twin (per controller)."""
        return (self.delta_a, self.seed) + ((self.variant,) if self.variant else ())

    def axes(self) -> dict:
        return {"motor": "+".join(str(m) for m in self.motors), "n_motors": len(self.motors),
                "loe": self.loe, "onset_s": self.onset_s, "delta_a": self.delta_a,
                "seed": self.seed}


@dataclass(frozen=True)
class Campaign:
    name: str
    scenario: Scenario
    scenario_path: str
    controllers: tuple[str, ...]
    cases: tuple[Case, ...]
    spec: dict                  # the file's content, normalised (compared on resume)

    def flight(self, case: Case, with_faults: bool = True) -> Scenario:
        faults = tuple(Fault(case.onset_s, m, case.loe) for m in case.motors) \
            if with_faults and case.loe > 0 else ()
        v = dict(case.variant)
        truth = replace(self.scenario.truth, delta_a=case.delta_a,
                        **{k: v[k] for k in UNCERTAINTY_AXES if k in v})
        return replace(self.scenario, delta_a=0.0, uncertainty=truth, faults=faults,
                       plant=v.get("plant", self.scenario.plant),
                       name=f"{self.name}-{case.case_id}" if with_faults else f"{self.name}-twin")

    def case_axes(self, case: Case) -> dict:
        """A case's columns: its axes, and the plant and uncertainty it flies (the base
        scenario's where not an axis; a per-motor thrust scale as the mean of the four)."""
        sc = self.flight(case, with_faults=False)
        t = sc.truth
        return {**case.axes(), "plant": sc.plant, "mass_scale": t.mass_scale,
                "thrust_gain_scale": sum(t.thrust_gains) / 4, "inertia_scale": t.inertia_scale}


@dataclass(frozen=True)
class Axes:
    """A campaign file's ``axes`` (``motor``: motors 1..4 or lists of distinct motors)."""

    motor: list
    loe: tuple[float, ...]
    onset_s: tuple[float, ...]
    delta_a: tuple[float, ...]
    seed: tuple[int, ...]
    mass_scale: tuple[float, ...] | None = None
    thrust_gain_scale: tuple[float, ...] | None = None
    inertia_scale: tuple[float, ...] | None = None
    plant: tuple[str, ...] | None = None

    def given(self) -> tuple[str, ...]:
        """The optional axes this file gives."""
        return tuple(a for a in OPTIONAL_AXES if getattr(self, a) is not None)

    def validate(self) -> None:
        if not isinstance(self.motor, list) or not self.motor:
            raise ValueError("motor", "must be a non-empty list of motors (1..4) or motor lists")
        for name in AXES:
            if not getattr(self, name):
                raise ValueError(name, "must be a non-empty list")
        for i, m in enumerate(self.motor):
            group = m if isinstance(m, list) else [m]
            if not group or any(isinstance(x, bool) or not isinstance(x, int) or not 1 <= x <= 4
                                for x in group) or len(set(group)) != len(group):
                raise ValueError(f"motor[{i}]", "must be a motor 1..4 or a list of distinct "
                                 f"motors, got {short(m)}")
        if any(not 0 <= v <= 1 for v in self.loe):
            raise ValueError("loe", "every LOE must be within [0, 1] (0: no fault)")
        for name in self.given():
            if not getattr(self, name):
                raise ValueError(name, "must be a non-empty list")
        for name in UNCERTAINTY_AXES:
            if any(not SCALE_RANGE[0] <= v <= SCALE_RANGE[1] for v in getattr(self, name) or ()):
                raise ValueError(name, f"every scale must be within {list(SCALE_RANGE)}")
        if any(k not in PLANTS for k in self.plant or ()):
            raise ValueError("plant", f"every plant must be one of {', '.join(PLANTS)}")
        if any(not -0.9 < v < 1.0 for v in self.delta_a):
            raise ValueError("delta_a", "every delta A must be within (-0.9, 1)")
        if any(v < 0 for v in self.seed):
            raise ValueError("seed", "seeds must be >= 0")

    def motors(self) -> list[tuple[int, ...]]:
        return [tuple(sorted(m if isinstance(m, list) else [m])) for m in self.motor]


@dataclass(frozen=True)
class CampaignFile:
    """A campaign file as written (keys in the module docstring), checked key by key."""

    name: str
    scenario: str
    controllers: tuple[str, ...]
    axes: Axes
    duration_s: float | None = None
    sampling: str = "grid"
    cases: int | None = None
    seed: int | None = None
    description: str = ""

    def validate(self) -> None:
        if not self.name.replace("-", "").replace("_", "").isalnum():
            raise ValueError("name", "must be a word (letters, digits, - and _)")
        c = self.controllers
        if not c or any(k not in CONTROLLER_KINDS for k in c) or len(set(c)) != len(c):
            raise ValueError("controllers", "must be distinct controller kinds of "
                             + ", ".join(CONTROLLER_KINDS))
        if self.duration_s is not None and not 0 < self.duration_s <= 3600:
            raise ValueError("duration_s", "must be a number of seconds in (0, 3600], got "
                             f"{short(self.duration_s)}")
        if self.sampling == "grid":
            for k in ("cases", "seed"):
                if getattr(self, k) is not None:
                    raise ValueError(k, "only with sampling: random")
            n = math.prod(len(getattr(self.axes, a)) for a in AXES + self.axes.given())
            if n > MAX_CASES:                      # counted before a single case is built
                raise ValueError("axes", f"{n} cases: at most {MAX_CASES}")
        elif self.sampling == "random":
            if self.cases is None or not 1 <= self.cases <= MAX_CASES:
                raise ValueError("cases", f"must be an integer in 1..{MAX_CASES}")
            if self.seed is not None and self.seed < 0:
                raise ValueError("seed", "must be an integer >= 0")
        else:
            raise ValueError("sampling", f"must be grid or random, got {short(self.sampling)}")

    def combos(self) -> list[tuple]:
        """(motors, loe, onset, delta A, seed, variant) of every case, in order (the optional
        axes vary fastest)."""
        a, motors, given = self.axes, self.axes.motors(), self.axes.given()
        if self.sampling == "grid":
            return [(*c[:5], tuple(zip(given, c[5:]))) for c in itertools.product(
                motors, a.loe, a.onset_s, a.delta_a, a.seed, *(getattr(a, g) for g in given))]
        rng = np.random.Generator(np.random.PCG64(self.seed or 0))

        def draw(vals):
            if len(vals) == 2:
                return float(rng.uniform(min(vals), max(vals)))
            return float(vals[int(rng.integers(len(vals)))])
        out = []
        for _ in range(self.cases):
            m = motors[int(rng.integers(len(motors)))]
            row = (m, round(draw(a.loe), 4), round(draw(a.onset_s), 3),
                   round(draw(a.delta_a), 4), int(a.seed[int(rng.integers(len(a.seed)))]))
            variant = tuple((g, getattr(a, g)[int(rng.integers(len(getattr(a, g))))]
                             if g == "plant" else round(draw(getattr(a, g)), 4)) for g in given)
            out.append((*row, variant))
        return out


CAMPAIGN_DIR = REPO_CONFIGS / "campaigns"


def resolve_campaign_path(name_or_path: str | Path) -> Path:
    """A campaign by path or by name in configs/campaigns/ ('smoke'), from any working
    directory (config.resolve_named)."""
    return resolve_named(name_or_path, CAMPAIGN_DIR, "campaign")


def load_campaign(path: str | Path) -> Campaign:
    path = resolve_campaign_path(path)
    f = from_mapping(CampaignFile, load_yaml(path), path)
    try:
        sc_path = resolve_scenario_path(f.scenario)
        sc = load_scenario(sc_path)
    except ConfigError:
        raise
    except (OSError, ValueError) as exc:
        raise ConfigError(path, "scenario", str(exc)) from exc
    if f.duration_s is not None:
        sc = replace(sc, duration_s=f.duration_s)
    if any(not 0 <= v < sc.duration_s for v in f.axes.onset_s):
        raise ConfigError(path, "axes.onset_s", f"every onset must be within [0, {sc.duration_s:g}) s")
    cases = tuple(Case(f"c{i:05d}", m, l, t, d, s, v)
                  for i, (m, l, t, d, s, v) in enumerate(f.combos()))
    a = f.axes
    spec = {"name": f.name, "scenario": f.scenario,
            "scenario_sha256": hashlib.sha256(Path(sc_path).read_bytes()).hexdigest(),
            "duration_s": sc.duration_s, "controllers": list(f.controllers),
            "sampling": f.sampling, "cases": f.cases, "seed": f.seed,
            "axes": {"motor": [list(m) for m in a.motors()], "loe": list(a.loe),
                     "onset_s": list(a.onset_s), "delta_a": list(a.delta_a),
                     "seed": list(a.seed), **{g: list(getattr(a, g)) for g in a.given()}}}
    return Campaign(f.name, sc, str(sc_path), f.controllers, cases, spec)


def spec_changes(old: dict, new: dict, prefix: str = "") -> list[str]:
    """The keys (dotted) whose values differ between two normalised specs."""
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += spec_changes(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k} (was {short(a)}, now {short(b)})")
    return out
