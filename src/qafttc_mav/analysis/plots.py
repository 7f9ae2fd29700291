"""Figures of a run, as the paper's Figs. 2-9 show them: tracking per axis (Figs. 2, 4, 7),
control inputs (Figs. 3, 5, 8) and fault estimates (Figs. 6, 9)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..sim.runlog import RunLog  # noqa: E402
from ..statevec import IPSI, IX, IY, IZ  # noqa: E402

STYLE = {"afttcs": dict(color="tab:blue", lw=1.2), "mrac": dict(color="tab:red", lw=1.0, ls="--")}
LABEL = {"afttcs": "AFTTCS", "mrac": "normal controller (MRAC)"}


def _faults(ax, run: RunLog):
    for t0, _, _ in run.fault_onsets:
        ax.axvline(t0, color="0.6", lw=0.8, ls=":")


def _figure(height: float):
    return plt.subplots(4, 1, figsize=(9, height), sharex=True)


def _finish(fig, axes, path: Path, title: str) -> None:
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_tracking(runs: dict, path: Path, title: str) -> None:
    """Figs. 2, 4, 7: reference and output per axis."""
    fig, axes = _figure(9)
    first = next(iter(runs.values()))
    for ax, idx, col, name in zip(axes, (IX, IY, IZ, IPSI), range(4), ("x (m)", "y (m)", "z (m)", "psi (rad)")):
        ax.plot(first.t, first.r[:, col], color="k", lw=1.0, label="reference")
        for kind, run in runs.items():
            ax.plot(run.t, run.x[:, idx], label=LABEL.get(kind, kind), **STYLE.get(kind, {}))
        _faults(ax, first)
        ax.set_ylabel(name)
    _finish(fig, axes, path, title)


def plot_inputs(runs: dict, path: Path, title: str) -> None:
    """Figs. 3, 5, 8: the PWM inputs of the four motors."""
    fig, axes = _figure(9)
    for i, ax in enumerate(axes):
        for kind, run in runs.items():
            ax.plot(run.t, run.u[:, i], label=LABEL.get(kind, kind), **STYLE.get(kind, {}))
            _faults(ax, run)
        ax.set_ylabel(f"u{i + 1} (PWM)")
    _finish(fig, axes, path, title)


def plot_fault_estimates(run: RunLog, path: Path, title: str) -> None:
    """Figs. 6, 9: true LOE and the ATSKF's estimate per motor."""
    fig, axes = _figure(8)
    for i, ax in enumerate(axes):
        ax.plot(run.t, run.gamma[:, i], color="k", lw=1.0, label="true LOE")
        ax.plot(run.t, run.gamma_hat[:, i], color="tab:blue", lw=1.0, label="ATSKF estimate")
        ax.set_ylabel(f"gamma{i + 1}")
        ax.set_ylim(-0.1, max(0.5, float(np.nanmax(run.gamma[:, i])) + 0.1))
    _finish(fig, axes, path, title)


def write_plots(runs: dict, out_dir: Path, scenario: str) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / "tracking.png", out_dir / "control_inputs.png"]
    plot_tracking(runs, paths[0], f"{scenario}: tracking performance")
    plot_inputs(runs, paths[1], f"{scenario}: control inputs")
    for kind, run in runs.items():
        if not np.all(np.isnan(run.gamma_hat)):
            p = out_dir / f"fault_estimates_{kind}.png"
            plot_fault_estimates(run, p, f"{scenario}: fault estimation ({kind})")
            paths.append(p)
    return paths
