"""The seed-0 figures of the paper's scenarios and of ``hover``, pinned (issue "One control
period, one implementation"): every controller kind flown in process, its metrics compared
with tests/data/seed0_metrics.json to 1e-12 (relative). A change of any figure is a change of
the algorithm: regenerate the file deliberately (``python tests/test_regression.py --update``)
and say why in the commit.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

from qafttc_mav.afttcs.controller import CONTROLLER_KINDS, load_controller_config
from qafttc_mav.analysis.metrics import scenario_metrics
from qafttc_mav.params import load_vehicle_config
from qafttc_mav.scenario import load_scenario
from qafttc_mav.sim.simulate import simulate_with_twins

PINNED = Path(__file__).with_name("data") / "seed0_metrics.json"
SCENARIOS = ("scenario1", "scenario2", "scenario3", "hover")
REL = 1e-12


def fly(name: str) -> dict:
    runs, twins = simulate_with_twins(load_scenario(name), load_vehicle_config(),
                                      load_controller_config(), tuple(CONTROLLER_KINDS), 0)
    return json.loads(json.dumps(scenario_metrics(name, 0, runs, twins)))


def _diff(a, b, path=""):
    """Where two metric trees differ (floats beyond REL), as 'path: a != b' lines."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}: keys {sorted(set(a) ^ set(b))}"] if set(a) != set(b) else []
        for k in sorted(set(a) & set(b)):
            out += _diff(a[k], b[k], f"{path}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} entries != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _diff(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float) and not isinstance(a, bool):
        same = (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=REL, abs_tol=0.0)
        return [] if same else [f"{path}: {a!r} != {b!r}"]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


@pytest.mark.parametrize("name", SCENARIOS)
def test_seed0_metrics_are_the_pinned_ones(name):
    pinned = json.loads(PINNED.read_text())[name]
    diffs = _diff(fly(name), pinned)
    assert not diffs, f"{len(diffs)} figures of {name} moved:\n" + "\n".join(diffs[:20])


if __name__ == "__main__" and "--update" in sys.argv:
    PINNED.write_text(json.dumps({n: fly(n) for n in SCENARIOS}, indent=1, sort_keys=True) + "\n")
    print(f"wrote {PINNED}")
