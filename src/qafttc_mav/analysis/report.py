"""Write a run's artefacts (DESIGN section 4): metrics.json, timeseries.csv, plots/*.png."""

from __future__ import annotations

import json
from pathlib import Path

from .metrics import scenario_metrics
from .plots import write_plots
from .timeseries import write_timeseries


def write_artefacts(out_dir: Path, scenario_name: str, seed: int, runs: dict, twins: dict,
                    extra: dict | None = None) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = scenario_metrics(scenario_name, seed, runs, twins)
    if extra:
        metrics.update(extra)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    write_timeseries(runs, out_dir / "timeseries.csv")
    write_plots(runs, out_dir / "plots", scenario_name)
    return metrics
