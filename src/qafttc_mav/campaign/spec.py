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
```

Grid: every combination of the axes, in that order (motor slowest). Random: ``cases`` draws
with numpy's PCG64 seeded by ``seed``: motor and seed are chosen from their lists; loe, onset_s
and delta_a uniformly in [lo, hi] when given two numbers, else chosen from the list. Every case
replaces the base scenario's faults with its own (the motors at ``onset_s`` with ``loe``) and
its delta A; references, plant and start stay the base scenario's.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..config import load_yaml, short
from ..errors import ConfigError
from ..faults import Fault
from ..scenario import Scenario, load_scenario, resolve_scenario_path

KEYS = {"name", "scenario", "duration_s", "controllers", "sampling", "cases", "seed", "axes",
        "description"}
AXES = ("motor", "loe", "onset_s", "delta_a", "seed")
MAX_CASES = 100_000


@dataclass(frozen=True)
class Case:
    case_id: str
    motors: tuple[int, ...]
    loe: float
    onset_s: float
    delta_a: float
    seed: int

    def twin_key(self) -> tuple[float, int]:
        """Cases with the same key share their fault-free twin (per controller)."""
        return (self.delta_a, self.seed)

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
        faults = tuple(Fault(case.onset_s, m, case.loe) for m in case.motors) if with_faults else ()
        return replace(self.scenario, delta_a=case.delta_a, faults=faults,
                       name=f"{self.name}-{case.case_id}" if with_faults else f"{self.name}-twin")


def _err(path, key, msg):
    raise ConfigError(path, key, msg)


def _numbers(path, key, v, integer=False) -> list:
    if not isinstance(v, list) or not v:
        _err(path, key, "must be a non-empty list")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            _err(path, f"{key}[{i}]", f"must be a finite number, got {short(x)}")
        if integer and (not float(x).is_integer()):
            _err(path, f"{key}[{i}]", f"must be an integer, got {short(x)}")
        out.append(int(x) if integer else float(x))
    return out


def _motors(path, v) -> list[tuple[int, ...]]:
    if not isinstance(v, list) or not v:
        _err(path, "axes.motor", "must be a non-empty list of motors (1..4) or motor lists")
    out = []
    for i, m in enumerate(v):
        group = m if isinstance(m, list) else [m]
        if not group or any(isinstance(x, bool) or not isinstance(x, int) or not 1 <= x <= 4
                            for x in group) or len(set(group)) != len(group):
            _err(path, f"axes.motor[{i}]", f"must be a motor 1..4 or a list of distinct motors, got {short(m)}")
        out.append(tuple(sorted(group)))
    return out


def load_campaign(path: str | Path) -> Campaign:
    path = Path(path)
    data = load_yaml(path)
    for k in data:
        if k not in KEYS:
            _err(path, k, f"unknown key (expected one of: {', '.join(sorted(KEYS))})")
    for k in ("name", "scenario", "controllers", "axes"):
        if k not in data:
            _err(path, k, "missing")
    if not isinstance(data["name"], str) or not data["name"].replace("-", "").replace("_", "").isalnum():
        _err(path, "name", "must be a word (letters, digits, - and _)")
    from ..afttcs.controller import CONTROLLER_KINDS
    ctrls = data["controllers"]
    if not isinstance(ctrls, list) or not ctrls or any(c not in CONTROLLER_KINDS for c in ctrls) \
            or len(set(ctrls)) != len(ctrls):
        _err(path, "controllers", f"must be distinct controller kinds of {', '.join(CONTROLLER_KINDS)}")
    if not isinstance(data["scenario"], str):
        _err(path, "scenario", f"must be a scenario name or path, got {short(data['scenario'])}")
    try:
        sc_path = resolve_scenario_path(data["scenario"])
        sc = load_scenario(sc_path)
    except ConfigError:
        raise
    except (OSError, ValueError) as exc:
        _err(path, "scenario", str(exc))
    if "duration_s" in data:
        d = data["duration_s"]
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0 < d <= 3600:
            _err(path, "duration_s", f"must be a number of seconds in (0, 3600], got {short(d)}")
        sc = replace(sc, duration_s=float(d))
    axes = data["axes"]
    if not isinstance(axes, dict):
        _err(path, "axes", "must be a mapping")
    for k in axes:
        if k not in AXES:
            _err(path, f"axes.{k}", f"unknown axis (expected one of: {', '.join(AXES)})")
    for k in AXES:
        if k not in axes:
            _err(path, f"axes.{k}", "missing")
    motors = _motors(path, axes["motor"])
    loe = _numbers(path, "axes.loe", axes["loe"])
    onset = _numbers(path, "axes.onset_s", axes["onset_s"])
    delta = _numbers(path, "axes.delta_a", axes["delta_a"])
    seeds = _numbers(path, "axes.seed", axes["seed"], integer=True)
    if any(not 0 < v <= 1 for v in loe):
        _err(path, "axes.loe", "every LOE must be within (0, 1]")
    if any(not 0 <= v < sc.duration_s for v in onset):
        _err(path, "axes.onset_s", f"every onset must be within [0, {sc.duration_s:g}) s")
    if any(not -0.9 < v < 1.0 for v in delta):
        _err(path, "axes.delta_a", "every delta A must be within (-0.9, 1)")
    if any(v < 0 for v in seeds):
        _err(path, "axes.seed", "seeds must be >= 0")
    sampling = data.get("sampling", "grid")
    if sampling == "grid":
        for k in ("cases", "seed"):
            if k in data:
                _err(path, k, "only with sampling: random")
        n = math.prod(len(a) for a in (motors, loe, onset, delta, seeds))
        if n > MAX_CASES:                      # counted before a single case is built
            _err(path, "axes", f"{n} cases: at most {MAX_CASES}")
        combos = list(itertools.product(motors, loe, onset, delta, seeds))
    elif sampling == "random":
        n, s = data.get("cases"), data.get("seed", 0)
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_CASES:
            _err(path, "cases", f"must be an integer in 1..{MAX_CASES}")
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            _err(path, "seed", "must be an integer >= 0")
        rng = np.random.Generator(np.random.PCG64(s))

        def draw(vals):
            if len(vals) == 2:
                return float(rng.uniform(min(vals), max(vals)))
            return float(vals[int(rng.integers(len(vals)))])
        combos = []
        for _ in range(n):
            m = motors[int(rng.integers(len(motors)))]
            combos.append((m, round(draw(loe), 4), round(draw(onset), 3), round(draw(delta), 4),
                           int(seeds[int(rng.integers(len(seeds)))])))
    else:
        _err(path, "sampling", f"must be grid or random, got {short(sampling)}")
    cases = tuple(Case(f"c{i:05d}", m, l, t, d, s) for i, (m, l, t, d, s) in enumerate(combos))
    import hashlib
    spec = {"name": data["name"], "scenario": str(data["scenario"]),
            "scenario_sha256": hashlib.sha256(Path(sc_path).read_bytes()).hexdigest(),
            "duration_s": sc.duration_s,
            "controllers": list(ctrls), "sampling": sampling,
            "cases": data.get("cases"), "seed": data.get("seed"),
            "axes": {"motor": [list(m) for m in motors], "loe": loe, "onset_s": onset,
                     "delta_a": delta, "seed": seeds}}
    return Campaign(data["name"], sc, str(sc_path), tuple(ctrls), cases, spec)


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
