"""Write a run's artefacts (docs/metrics.md): metrics.json, timeseries.csv, plots/*.png; with
several seeds, each seed's artefacts in DIR/seed-<seed>/ and the summary in DIR/metrics.json."""

from __future__ import annotations

import json
from pathlib import Path

from .metrics import scenario_metrics, seeds_metrics
from .plots import plot_ablation, write_plots
from .timeseries import write_timeseries


def write_metrics(path: Path, metrics: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(metrics, indent=2) + "\n")


def write_artefacts(out_dir: Path, scenario_name: str, seed: int, runs: dict, twins: dict,
                    extra: dict | None = None, hover_input: float | None = None) -> dict:
    """``hover_input``: the vehicle's per-motor hover input m g / (4 K), for the hover trim of
    control_inputs.png (none drawn without it)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = scenario_metrics(scenario_name, seed, runs, twins)
    if extra:
        metrics.update(extra)
    write_metrics(out_dir / "metrics.json", metrics)
    write_timeseries(runs, out_dir / "timeseries.csv")
    write_plots(runs, out_dir / "plots", scenario_name, hover_input)
    return metrics


def seed_dir(out_dir: Path, seed: int) -> Path:
    return out_dir / f"seed-{seed}"


def write_seeds_summary(out_dir: Path, scenario_name: str, per_seed: list[dict],
                        extra: dict | None = None) -> dict:
    """DIR/metrics.json of a --seeds N run: the per-seed metrics and their summary."""
    metrics = seeds_metrics(scenario_name, per_seed)
    if extra:
        metrics.update(extra)
    write_metrics(out_dir / "metrics.json", metrics)
    if len(metrics["summary"]) > 1:           # several controllers: the ablation bar chart
        (out_dir / "plots").mkdir(parents=True, exist_ok=True)
        plot_ablation({scenario_name: ablation_figures(metrics)}, out_dir / "plots" / "ablation.png",
                      title=f"{scenario_name}: {len(metrics['seeds'])} seeds, mean and std")
    return metrics


def ablation_figures(metrics: dict) -> dict:
    """controller -> figure -> (mean, std) from a --seeds summary: RMS per axis and, per fault,
    the peak deviation on the axis the baseline (mrac, else the first controller) deviates most."""
    summary = metrics["summary"]
    base = summary.get("mrac") or next(iter(summary.values()))
    out: dict = {}
    for kind, s in summary.items():
        figs = {f"RMS {a}": (s["rms_error_m"][a]["mean"], s["rms_error_m"][a]["std"])
                for a in ("x", "y", "z", "psi_rad")}
        for i, f in enumerate(s["faults"]):
            bp = base["faults"][i]["peak_deviation_m"]
            ax = max("xyz", key=lambda a: bp[a]["mean"] or 0.0)
            leaf = f["peak_deviation_m"][ax]
            figs[f"peak m{f['motor']}@{f['t_s']:g}s ({ax})"] = (leaf["mean"], leaf["std"])
        out[kind] = figs
    return out
