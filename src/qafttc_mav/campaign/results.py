"""A campaign's results: ``results.parquet``, ``summary.json``, the envelope plots, the table.

summary.json, per controller (over the rows without an error):

- ``flights``, ``errors``; ``survival_rate``: share of flights that did not crash;
  ``survived``: their number. The figures below are over the flights that survived (after a
  crash the estimator sees a vehicle on the ground, not a fault):
- ``detection_delay_s`` {p50, p95, n}: over the flights where every faulted motor was detected;
- ``isolation_rate``: share of the flights with an FDD where exactly the faulted motors were
  detected within 2 s;
- ``false_detections_per_flight_hour``: all false detections over all simulated flight time;
- ``worst_estimate_error``: the largest ``worst_estimate_error_after_2s``;
- the same by motor (``by_motor``) and by LOE bin of width 0.1 (``by_loe``);
- ``peak_deviation_ratio_vs_mrac`` {p50, p95, max}: this controller's peak deviation over
  mrac's in the same case (when both flew it).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .flights import COLUMNS

TYPES = {"case_id": "string", "controller": "string", "motor": "string", "n_motors": "int64",
         "loe": "float64", "onset_s": "float64", "delta_a": "float64", "seed": "int64",
         "plant": "string",
         "crashed": "bool", "crash_time_s": "float64", "detection_delay_s": "float64",
         "isolated": "bool", "false_detections": "int64", "error": "string"}


def write_parquet(path: Path, rows: list[dict]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    make = {"string": pa.string, "int64": pa.int64, "float64": pa.float64, "bool": pa.bool_}
    fields = [pa.field(c, make[TYPES.get(c, "float64")]()) for c in COLUMNS]
    schema = pa.schema(fields)
    cols = {c: [r.get(c) for r in rows] for c in COLUMNS}
    table = pa.Table.from_pydict(cols, schema=schema)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)


def _pct(vals, q):
    return float(np.percentile(vals, q)) if vals else None


def _group(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["error"] is None]
    out = {"flights": len(rows), "errors": len(rows) - len(ok)}
    if not ok:
        return out
    out["survival_rate"] = round(1.0 - sum(bool(r["crashed"]) for r in ok) / len(ok), 6)
    # the diagnosis figures over the flights that did not crash (after a crash the estimator
    # sees a vehicle on the ground, not a fault)
    ok = [r for r in ok if not r["crashed"]]
    out["survived"] = len(ok)
    if not ok:
        return out
    delays = [r["detection_delay_s"] for r in ok if r["detection_delay_s"] is not None]
    out["detection_delay_s"] = {"p50": _pct(delays, 50), "p95": _pct(delays, 95), "n": len(delays)}
    iso = [r["isolated"] for r in ok if r["isolated"] is not None]
    out["isolation_rate"] = round(sum(iso) / len(iso), 6) if iso else None
    hours = sum(r["flight_s"] or 0.0 for r in ok) / 3600.0
    fd = [r["false_detections"] for r in ok if r["false_detections"] is not None]
    out["false_detections_per_flight_hour"] = round(sum(fd) / hours, 6) if fd and hours else None
    we = [r["worst_estimate_error_after_2s"] for r in ok if r["worst_estimate_error_after_2s"] is not None]
    out["worst_estimate_error"] = max(we) if we else None
    return out


def summarize(rows: list[dict], controllers) -> dict:
    out = {}
    mrac = {r["case_id"]: r for r in rows if r["controller"] == "mrac" and r["error"] is None}
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        s = _group(rs)
        s["by_motor"] = {m: _group([r for r in rs if r["motor"] == m])
                         for m in sorted({r["motor"] for r in rs})}
        bins = sorted({min(int(r["loe"] * 10), 9) for r in rs})
        s["by_loe"] = {f"{b / 10:.1f}-{(b + 1) / 10:.1f}": _group(
            [r for r in rs if min(int(r["loe"] * 10), 9) == b]) for b in bins}
        if c != "mrac" and mrac:
            ratios = []
            for r in rs:
                m = mrac.get(r["case_id"])
                if m and r["peak_deviation_m"] is not None and m["peak_deviation_m"]:
                    ratios.append(r["peak_deviation_m"] / m["peak_deviation_m"])
            s["peak_deviation_ratio_vs_mrac"] = {"p50": _pct(ratios, 50), "p95": _pct(ratios, 95),
                                                 "max": max(ratios) if ratios else None,
                                                 "n": len(ratios)}
        out[c] = s
    return out


def _fmt(v, nd=3):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def format_summary(summary: dict) -> str:
    head = (f"{'controller':<24}{'flights':>8}{'errors':>7}{'survival':>9}{'delay p50':>10}"
            f"{'delay p95':>10}{'isolation':>10}{'FD/h':>8}{'worst est':>10}{'dev ratio':>10}")
    lines = [head, "-" * len(head)]
    for c, s in summary["controllers"].items():
        d = s.get("detection_delay_s") or {}
        ratio = (s.get("peak_deviation_ratio_vs_mrac") or {}).get("p50")
        lines.append(f"{c:<24}{s['flights']:>8}{s['errors']:>7}{_fmt(s.get('survival_rate')):>9}"
                     f"{_fmt(d.get('p50')):>10}{_fmt(d.get('p95')):>10}"
                     f"{_fmt(s.get('isolation_rate')):>10}"
                     f"{_fmt(s.get('false_detections_per_flight_hour'), 1):>8}"
                     f"{_fmt(s.get('worst_estimate_error')):>10}{_fmt(ratio):>10}")
    return "\n".join(lines)


def _heat(ax, rows, ykey, xkey, value, title, agg, vmin=None, vmax=None):
    ys = sorted({r[ykey] for r in rows})
    xs = sorted({r[xkey] for r in rows}, key=str)
    grid = np.full((len(ys), len(xs)), np.nan)
    for i, y in enumerate(ys):
        for j, x in enumerate(xs):
            vals = [value(r) for r in rows if r[ykey] == y and r[xkey] == x]
            vals = [v for v in vals if v is not None]
            if vals:
                grid[i, j] = agg(vals)
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", vmin=vmin, vmax=vmax)
    if grid.size <= 200:
        for i in range(len(ys)):
            for j in range(len(xs)):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=7,
                            color="w" if vmax is None or grid[i, j] < 0.6 * vmax else "k")
    ax.set_xticks(range(len(xs)), [str(x) for x in xs])
    ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
    ax.set_xlabel(xkey)
    ax.set_ylabel(ykey)
    ax.set_title(title, fontsize=9)
    ax.figure.colorbar(im, ax=ax)


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_plots(out: Path, rows: list[dict], controllers) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    pdir = out / "plots"
    pdir.mkdir(exist_ok=True)
    made = []
    ok = [r for r in rows if r["error"] is None]
    for c in controllers:
        rs = [r for r in ok if r["controller"] == c]
        if not rs:
            continue
        fig, axes = plt.subplots(2, 2, figsize=(11, 8))
        surv = lambda r: 0.0 if r["crashed"] else 1.0  # noqa: E731
        est = lambda r: r["worst_estimate_error_after_2s"]  # noqa: E731
        _heat(axes[0, 0], rs, "loe", "motor", surv, f"{c}: survival rate", np.mean, 0.0, 1.0)
        _heat(axes[0, 1], rs, "loe", "onset_s", surv, f"{c}: survival rate", np.mean, 0.0, 1.0)
        _heat(axes[1, 0], rs, "loe", "motor", est, f"{c}: worst estimate error after 2 s", max)
        _heat(axes[1, 1], rs, "loe", "onset_s", est, f"{c}: worst estimate error after 2 s", max)
        made.append(_save(fig, pdir / f"envelope-{c}.png"))
    fig, ax = plt.subplots(figsize=(7, 4))
    drawn = 0
    for c in controllers:
        d = [r["detection_delay_s"] for r in ok if r["controller"] == c and r["detection_delay_s"] is not None]
        if d:
            ax.hist(d, bins=30, alpha=0.6, label=f"{c} (n={len(d)})")
            drawn += 1
    ax.set_xlabel("detection delay (s)")
    ax.set_ylabel("flights")
    if drawn:
        ax.legend()
    else:
        ax.text(0.5, 0.5, "no detections", ha="center", transform=ax.transAxes)
    ax.set_title("detection delay")
    made.append(_save(fig, pdir / "detection_delay.png"))
    mrac = {r["case_id"]: r for r in ok if r["controller"] == "mrac"}
    if mrac and "afttcs" in controllers:
        pts = [(r["loe"], r["peak_deviation_m"] / mrac[r["case_id"]]["peak_deviation_m"])
               for r in ok if r["controller"] == "afttcs" and r["case_id"] in mrac
               and r["peak_deviation_m"] is not None and mrac[r["case_id"]]["peak_deviation_m"]]
        if pts:
            fig, ax = plt.subplots(figsize=(7, 4))
            ax.scatter([a for a, _ in pts], [b for _, b in pts], s=8)
            ax.axhline(1.0, color="k", lw=0.8)
            ax.set_xlabel("LOE")
            ax.set_ylabel("peak deviation afttcs / mrac")
            ax.set_title("fault effect against the baseline (per case)")
            made.append(_save(fig, pdir / "peak_deviation_ratio.png"))
    return made


def write_results(out: Path, campaign, rows: list[dict], run_info: dict) -> dict:
    rows = sorted(rows, key=lambda r: (r["case_id"], campaign.controllers.index(r["controller"])))
    write_parquet(out / "results.parquet", rows)
    summary = {"campaign": campaign.name, "scenario": campaign.spec["scenario"],
               "cases": len({r["case_id"] for r in rows}), "rows": len(rows),
               "controllers": summarize(rows, campaign.controllers), "run": run_info}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
    write_plots(out, rows, campaign.controllers)
    return summary


__all__ = ["write_results", "summarize", "format_summary", "write_parquet", "math"]
