"""timeseries.csv: one row per control step, the reference once and every controller's columns
prefixed by its name (``afttcs.x``, ``mrac.u1`` ...)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..sim.runlog import RunLog

STATE_COLS = ("x", "vx", "y", "vy", "z", "vz", "phi", "phi_rate", "theta", "theta_rate", "psi",
              "psi_rate", "F1", "F2", "F3", "F4")


def write_timeseries(runs: dict[str, RunLog], path: Path) -> None:
    first = next(iter(runs.values()))
    n = min(len(r.t) for r in runs.values())
    header = ["t_s", "ref_x", "ref_y", "ref_z", "ref_psi"]
    blocks = [first.t[:n, None], first.r[:n]]
    for kind, run in runs.items():
        header += [f"{kind}.{c}" for c in STATE_COLS]
        header += [f"{kind}.u{i}" for i in range(1, 5)]
        header += [f"{kind}.pwm{i}_us" for i in range(1, 5)]
        header += [f"{kind}.gamma{i}" for i in range(1, 5)]
        header += [f"{kind}.gamma_hat{i}" for i in range(1, 5)]
        blocks += [run.x[:n], run.u[:n], run.pwm_us[:n], run.gamma[:n], run.gamma_hat[:n]]
        if run.thrust_margin is not None:
            header.append(f"{kind}.thrust_margin")
            blocks.append(run.thrust_margin[:n, None])
    data = np.hstack(blocks)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in data:
            w.writerow(["" if np.isnan(v) else f"{v:.6g}" for v in row])

