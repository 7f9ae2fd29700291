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
- ``peak_deviation_ratio_vs_mrac`` {p50, p95, max, n}: this controller's peak deviation over
  mrac's in the same case, over the cases both flew without crashing;
  ``peak_deviation_ratio_above_1``: those cases where the ratio is above 1 (worst first);
- ``by_regime``: the figures above over the flights with LOE at most the yaw-balanced limit
  (``yaw_balanced``) and above it (``beyond_yaw_balance``). The limit (top-level
  ``yaw_balanced_loe_limit``, 0.523 for configs/qballx4.yaml) is the largest LOE at which the
  faulted motor still gives a quarter of the weight at full thrust: 1 - (m g / 4) / F-bar; a
  case with a ``mass_scale`` or ``thrust_gain_scale`` has its own (``yaw_balanced_per_case``).
  Above it no controller can hover with the yaw moments balanced, the faulted motor saturates
  and many flights end on the ground; mixing those in hides the figures of the regime a
  fault-tolerant controller is built for.

Numbers are rounded to 4 significant digits.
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


# ------------------------------------------------------------------ regimes and rounding
YAW_BALANCED, BEYOND = "yaw_balanced", "beyond_yaw_balance"


def yaw_balanced_loe_limit(p) -> float:
    """The largest LOE at which one motor still gives a quarter of the weight at full thrust
    (``p``: VehicleParams): 1 - hover thrust / maximum thrust."""
    return 1.0 - p.hover_thrust_n / p.thrust_max_n


def nominal_loe_limit() -> float:
    """The yaw-balanced limit of the vehicle campaigns fly (configs/qballx4.yaml)."""
    from ..params import load_vehicle_config
    return yaw_balanced_loe_limit(load_vehicle_config().vehicle)


def regime_of(loe: float, limit: float) -> str:
    return YAW_BALANCED if loe <= limit + 1e-9 else BEYOND


def case_limit(row: dict, limit: float) -> float:
    """The yaw-balanced limit of the vehicle a case flies: the nominal ``limit`` with the
    hover thrust scaled by its ``mass_scale`` and the maximum thrust by its
    ``thrust_gain_scale`` (uncertainty campaigns)."""
    mass = row.get("mass_scale") or 1.0
    gain = row.get("thrust_gain_scale") or 1.0
    return 1.0 - (1.0 - limit) * mass / gain


def row_regime(row: dict, limit: float) -> str:
    return regime_of(row["loe"], case_limit(row, limit))


def regime_short(regime: str, limit: float, per_case: bool = False) -> str:
    """``per_case``: the campaign varies mass or thrust gain (case_limit)."""
    if per_case:
        return "yaw balanced" if regime == YAW_BALANCED else "beyond yaw balance"
    return f"LOE <= {limit:.2f}" if regime == YAW_BALANCED else f"LOE > {limit:.2f}"


def regime_title(regime: str, limit: float, per_case: bool = False) -> str:
    short = regime_short(regime, limit, per_case)
    if per_case:
        sign = "<=" if regime == YAW_BALANCED else ">"
        return (f"{short} (LOE {sign} the case's limit: {limit:.2f} for the nominal vehicle, "
                "scaled by mass / thrust gain)")
    if regime == YAW_BALANCED:
        return f"{short} (yaw balanced: the faulted motor still lifts a quarter of the weight)"
    return f"{short} (beyond yaw balance: the faulted motor saturates)"


def varies_thrust_or_mass(rows: list[dict]) -> bool:
    return any(case_limit(r, 0.5) != 0.5 for r in rows)


def rounded(obj, digits: int = 4):
    """``obj`` with every float rounded to ``digits`` significant digits (0.15000000000000002
    -> 0.15); ints, strings and None unchanged."""
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}") if math.isfinite(obj) else obj
    if isinstance(obj, dict):
        return {k: rounded(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [rounded(v, digits) for v in obj]
    return obj


# ------------------------------------------------------------------ summary
def _pct(vals, q):
    return float(np.percentile(vals, q)) if vals else None


def _loe_bin(loe: float) -> int:
    return min(int(math.floor(loe * 10 + 1e-9)), 9)


def peak_ratios(rows: list[dict], controller: str, mrac: dict) -> dict:
    """case_id -> this controller's peak deviation over mrac's, over the cases both flew
    without an error or a crash (after a crash the deviation measures where it came down)."""
    out = {}
    for r in rows:
        m = mrac.get(r["case_id"])
        if (r["controller"] != controller or m is None or r["error"] is not None or r["crashed"]
                or m["crashed"] or r["peak_deviation_m"] is None or not m["peak_deviation_m"]):
            continue
        out[r["case_id"]] = r["peak_deviation_m"] / m["peak_deviation_m"]
    return out


def _group(rows: list[dict], ratios: dict | None = None) -> dict:
    """The figures of ``rows``; with ``ratios`` (peak_ratios) also their peak-deviation ratio."""
    out = _figures(rows)
    if ratios is not None:
        rs = [ratios[r["case_id"]] for r in rows if r["case_id"] in ratios]
        out["peak_deviation_ratio_vs_mrac"] = {"p50": _pct(rs, 50), "p95": _pct(rs, 95),
                                               "max": max(rs) if rs else None, "n": len(rs)}
    return out


def _figures(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["error"] is None]
    out = {"flights": len(rows), "errors": len(rows) - len(ok)}
    if not ok:
        return out
    out["survival_rate"] = 1.0 - sum(bool(r["crashed"]) for r in ok) / len(ok)
    # the diagnosis figures over the flights that did not crash (after a crash the estimator
    # sees a vehicle on the ground, not a fault)
    ok = [r for r in ok if not r["crashed"]]
    out["survived"] = len(ok)
    if not ok:
        return out
    delays = [r["detection_delay_s"] for r in ok if r["detection_delay_s"] is not None]
    out["detection_delay_s"] = {"p50": _pct(delays, 50), "p95": _pct(delays, 95), "n": len(delays)}
    iso = [r["isolated"] for r in ok if r["isolated"] is not None]
    out["isolation_rate"] = sum(iso) / len(iso) if iso else None
    hours = sum(r["flight_s"] or 0.0 for r in ok) / 3600.0
    fd = [r["false_detections"] for r in ok if r["false_detections"] is not None]
    out["false_detections_per_flight_hour"] = sum(fd) / hours if fd and hours else None
    we = [r["worst_estimate_error_after_2s"] for r in ok if r["worst_estimate_error_after_2s"] is not None]
    out["worst_estimate_error"] = max(we) if we else None
    return out


def summarize(rows: list[dict], controllers, loe_limit: float | None = None) -> dict:
    """Per controller: the figures of the module docstring (not rounded)."""
    limit = nominal_loe_limit() if loe_limit is None else loe_limit
    out = {}
    mrac = {r["case_id"]: r for r in rows if r["controller"] == "mrac" and r["error"] is None}
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        ratios = peak_ratios(rs, c, mrac) if c != "mrac" and mrac else None
        s = _group(rs, ratios)
        s["by_regime"] = {g: _group([r for r in rs if row_regime(r, limit) == g], ratios)
                          for g in (YAW_BALANCED, BEYOND)}
        s["by_motor"] = {m: _group([r for r in rs if r["motor"] == m], ratios)
                         for m in sorted({r["motor"] for r in rs}, key=axis_sort_key)}
        bins = sorted({_loe_bin(r["loe"]) for r in rs})
        s["by_loe"] = {f"{b / 10:.1f}-{(b + 1) / 10:.1f}": _group(
            [r for r in rs if _loe_bin(r["loe"]) == b], ratios) for b in bins}
        if ratios is not None:
            by_id = {r["case_id"]: r for r in rs}
            above = sorted((v, k) for k, v in ratios.items() if v > 1.0)[::-1]
            s["peak_deviation_ratio_above_1"] = [
                {"case_id": k, "motor": by_id[k]["motor"], "loe": by_id[k]["loe"],
                 "onset_s": by_id[k]["onset_s"], "delta_a": by_id[k]["delta_a"],
                 "seed": by_id[k]["seed"], "regime": row_regime(by_id[k], limit), "ratio": v}
                for v, k in above]
        out[c] = s
    return out


def _fmt(v, nd=3):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def _table_line(name: str, s: dict) -> str:
    d = s.get("detection_delay_s") or {}
    ratio = (s.get("peak_deviation_ratio_vs_mrac") or {}).get("p50")
    return (f"{name:<24}{s['flights']:>8}{s['errors']:>7}{_fmt(s.get('survival_rate')):>9}"
            f"{_fmt(d.get('p50')):>10}{_fmt(d.get('p95')):>10}"
            f"{_fmt(s.get('isolation_rate')):>10}"
            f"{_fmt(s.get('false_detections_per_flight_hour'), 1):>8}"
            f"{_fmt(s.get('worst_estimate_error')):>10}{_fmt(ratio):>10}")


def above_1_groups(cases: list[dict]) -> list[tuple[str, int, float]]:
    """The cases of ``peak_deviation_ratio_above_1`` by (motor, LOE, delta A): (text, number of
    cases, largest ratio), the worst first."""
    groups: dict = {}
    for c in cases:
        key = (c["motor"], c["loe"], c["delta_a"])
        n, worst = groups.get(key, (0, 0.0))
        groups[key] = (n + 1, max(worst, c["ratio"]))
    out = [(f"motor {m} LOE {loe:g} delta A {da:g}", n, w) for (m, loe, da), (n, w) in groups.items()]
    return sorted(out, key=lambda g: -g[2])


def format_summary(summary: dict) -> str:
    """The one-screen summary: a table per regime (the yaw-balanced one first), then all
    flights, then the cases where a controller deviates more than mrac."""
    head = (f"{'controller':<24}{'flights':>8}{'errors':>7}{'survival':>9}{'delay p50':>10}"
            f"{'delay p95':>10}{'isolation':>10}{'FD/h':>8}{'worst est':>10}{'dev ratio':>10}")
    ctrls = summary["controllers"]
    limit = summary.get("yaw_balanced_loe_limit")
    lines = []
    sections = []
    if limit is not None:
        for g in (YAW_BALANCED, BEYOND):
            part = {c: s["by_regime"][g] for c, s in ctrls.items() if "by_regime" in s}
            if any(p["flights"] for p in part.values()):
                sections.append((regime_title(g, limit, summary.get("yaw_balanced_per_case", False)),
                                 part))
    if len(sections) != 1:
        sections.append(("all flights" if sections else "", ctrls))
    for title, part in sections:
        if title:
            lines.append(title)
        lines += [head, "-" * len(head)]
        lines += [_table_line(c, s) for c, s in part.items()]
        lines.append("")
    for c, s in ctrls.items():
        above = s.get("peak_deviation_ratio_above_1")
        if above is None:
            continue
        if not above:
            lines.append(f"{c}: peak deviation at most mrac's in every case both survived")
            continue
        lines.append(f"{c}: peak deviation above mrac's in {len(above)} cases both survived "
                     f"(summary.json peak_deviation_ratio_above_1):")
        for g in (YAW_BALANCED, BEYOND):
            part = [a for a in above if a.get("regime", g) == g]
            if not part:
                continue
            groups = above_1_groups(part)
            where = (regime_short(g, limit, summary.get("yaw_balanced_per_case", False))
                     if limit is not None else "all")
            lines.append(f"  {where}: {len(part)} cases, up to {groups[0][2]:.2f}x")
            for text, n, worst in groups[:4]:
                lines.append(f"    {text}: {n} cases, up to {worst:.2f}x")
            if len(groups) > 4:
                lines.append(f"    and {len(groups) - 4} more (motor, LOE, delta A) groups")
            if limit is None:
                break
    return "\n".join(lines).rstrip()


# ------------------------------------------------------------------ plots
AXIS_LABEL = {"loe": "LOE of the faulted motor", "onset_s": "fault onset (s)",
              "motor": "faulted motor(s)", "delta_a": "delta A (model uncertainty)",
              "seed": "seed", "mass_scale": "mass scale", "thrust_gain_scale": "thrust gain scale",
              "inertia_scale": "inertia scale", "plant": "plant model"}
OVER_COLOR = "tab:red"          # heat-map cells above a clipped colour scale
CLIP_PERCENTILE = 100          # of the yaw-balanced cells: the largest


def axis_label(key: str) -> str:
    return AXIS_LABEL.get(key, key)


def axis_sort_key(v):
    """Numbers (and numeric strings) by value; motor sets ("1", "1+3") by their motors, single
    motors first; anything else as text, last."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (0, (float(v),), "")
    s = str(v)
    try:
        return (0, (float(s),), "")
    except ValueError:
        pass
    try:
        return (1, tuple(float(x) for x in s.split("+")), "")
    except ValueError:
        return (2, (), s)


def _tick(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _decimals(vals: np.ndarray) -> int:
    """Decimals that tell the cells apart: one more than the order of their spread (2..4)."""
    spread = float(np.ptp(vals)) if vals.size else 0.0
    if spread <= 0:
        return 3
    return int(np.clip(math.ceil(-math.log10(spread)) + 1, 2, 4))


def _cell_text(v: float, nd: int) -> str:
    return f"{v:.1f}" if abs(v) >= 10 else f"{v:.{nd}f}"


def _grid(rows, ykey, xkey, value, agg):
    ys = sorted({r[ykey] for r in rows}, key=axis_sort_key)
    xs = sorted({r[xkey] for r in rows}, key=axis_sort_key)
    grid = np.full((len(ys), len(xs)), np.nan)
    for i, y in enumerate(ys):
        for j, x in enumerate(xs):
            vals = [value(r) for r in rows if r[ykey] == y and r[xkey] == x]
            vals = [v for v in vals if v is not None]
            if vals:
                grid[i, j] = agg(vals)
    return ys, xs, grid


def error_scale(cells: np.ndarray, regime_cells: np.ndarray, regime: str
                ) -> tuple[float, str]:
    """(vmax, the clipping as the colour bar says it) of a non-negative figure's heat maps: from
    0 to the largest cell or, when that is more than 1.5 times the CLIP_PERCENTILE-th
    percentile of the yaw-balanced regime's cells (``regime_cells``: the largest), clipped
    there, so that the diverged regime does not flatten the range that matters."""
    cells = cells[np.isfinite(cells)]
    regime_cells = regime_cells[np.isfinite(regime_cells)]
    top = float(cells.max()) if cells.size else 1.0
    ref = regime_cells if regime_cells.size else cells
    clip = float(np.percentile(ref, CLIP_PERCENTILE)) if ref.size else top
    if clip > 0 and top > 1.5 * clip:
        which = ("the largest" if CLIP_PERCENTILE == 100 else f"p{CLIP_PERCENTILE}")
        return clip, f"clipped at {clip:.3g}: {which} of the\n{regime} cells; red: above"
    return (top if top > 0 else 1.0), "scale from 0"


def _heat(ax, rows, ykey, xkey, value, agg, title, cbar_label, vmax=1.0, note="",
          empty="all crashed", digits: int | None = None):
    """A heat map of ``agg(value(row))`` over (ykey, xkey), every cell's value written in it
    (``empty`` in a cell whose rows all have no value), the colour scale from 0 to ``vmax``
    (cells above it in OVER_COLOR)."""
    import matplotlib
    ys, xs, grid = _grid(rows, ykey, xkey, value, agg)
    cmap = matplotlib.colormaps["viridis"].with_extremes(over=OVER_COLOR, bad="0.85")
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap=cmap, vmin=0.0, vmax=vmax)
    finite = grid[np.isfinite(grid)]
    nd = digits if digits is not None else _decimals(np.clip(finite, 0.0, vmax))
    if grid.size <= 200:
        for i in range(len(ys)):
            for j in range(len(xs)):
                v = grid[i, j]
                if np.isfinite(v):
                    dark = v > vmax or v < 0.6 * vmax
                    ax.text(j, i, _cell_text(v, nd), ha="center", va="center", fontsize=7,
                            color="w" if dark else "k")
                else:
                    ax.text(j, i, empty, ha="center", va="center", fontsize=6, color="0.35")
    ax.set_xticks(range(len(xs)), [_tick(x) for x in xs])
    ax.set_yticks(range(len(ys)), [_tick(y) for y in ys])
    ax.set_xlabel(axis_label(xkey))
    ax.set_ylabel(axis_label(ykey))
    ax.set_title(title, fontsize=9)
    over = bool(finite.size and finite.max() > vmax)
    cb = ax.figure.colorbar(im, ax=ax, extend="max" if over else "neither")
    cb.set_label(cbar_label + (f"\n({note})" if note else ""), fontsize=8)
    return grid


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _survived(r) -> bool:
    return not r["crashed"]


Y_AXES = ("loe", "delta_a", "mass_scale", "thrust_gain_scale")
X_AXES = ("motor", "onset_s", "mass_scale", "thrust_gain_scale", "delta_a", "plant", "loe")


def heat_axes(rows: list[dict]) -> tuple[str, tuple[str, str]]:
    """(y, (x1, x2)) of the heat maps: LOE against motor and onset where they vary (the
    envelope); else the axes the campaign varies (an uncertainty campaign: delta A against
    mass and thrust gain), first in Y_AXES and X_AXES order."""
    varied = {k for k in X_AXES if len({r.get(k) for r in rows}) > 1}
    y = next((k for k in Y_AXES if k in varied), "loe")
    xs = [k for k in X_AXES if k in varied and k != y]
    xs += [k for k in ("motor", "onset_s") if k not in xs and k != y]
    return y, (xs[0], xs[1])


def plot_envelope(path: Path, rows: list[dict], controller: str, limit: float):
    """envelope-<controller>.png: survival rate over LOE x motor and LOE x onset (heat_axes);
    for a controller with an FDD, the worst estimate error after 2 s over the same axes
    (flights that survived). Returns the figure (closed, saved)."""
    import matplotlib.pyplot as plt
    est = [r["worst_estimate_error_after_2s"] for r in rows
           if _survived(r) and r["worst_estimate_error_after_2s"] is not None]
    ykey, xkeys = heat_axes(rows)
    nrows = 2 if est else 1
    fig, axes = plt.subplots(nrows, 2, figsize=(11, 4.2 * nrows), squeeze=False)
    surv = lambda r: 0.0 if r["crashed"] else 1.0  # noqa: E731
    for ax, xkey in zip(axes[0], xkeys):
        _heat(ax, rows, ykey, xkey, surv, np.mean, f"{controller}: survival rate",
              "share of flights that did not crash", digits=2)
    if est:
        value = lambda r: None if r["crashed"] else r["worst_estimate_error_after_2s"]  # noqa: E731
        balanced = [r for r in rows if row_regime(r, limit) == YAW_BALANCED]
        cells = np.concatenate([_grid(rows, ykey, x, value, max)[2].ravel() for x in xkeys])
        regime = np.concatenate([_grid(balanced, ykey, x, value, max)[2].ravel() for x in xkeys]) \
            if balanced else np.array([])
        vmax, note = error_scale(cells, regime, f"LOE <= {limit:.2f}")
        for ax, xkey in zip(axes[1], xkeys):
            _heat(ax, rows, ykey, xkey, value, max,
                  f"{controller}: worst estimate error after 2 s (flights that survived)",
                  r"largest $|\hat\gamma - \gamma|$ in the cell", vmax=vmax, note=note)
    _save(fig, path)
    return fig


def _loe_groups(rows: list[dict]) -> list[tuple[str, list[dict]]]:
    """Rows by LOE: one group per value when there are at most 10 (a grid), else by 0.1 bin."""
    values = sorted({r["loe"] for r in rows})
    if len(values) <= 10:
        return [(f"LOE {v:g}", [r for r in rows if r["loe"] == v]) for v in values]
    bins = sorted({_loe_bin(r["loe"]) for r in rows})
    return [(f"LOE {b / 10:.1f}-{(b + 1) / 10:.1f}", [r for r in rows if _loe_bin(r["loe"]) == b])
            for b in bins]


def plot_detection_delay(path: Path, rows: list[dict], controllers):
    """detection_delay.png: per controller with an FDD, the distribution of the detection delay
    stacked by the LOE of the faulted motor."""
    import matplotlib
    import matplotlib.pyplot as plt
    with_d = [(c, [r for r in rows if r["controller"] == c and r["detection_delay_s"] is not None])
              for c in controllers]
    with_d = [(c, rs) for c, rs in with_d if rs]
    fig, axes = plt.subplots(max(len(with_d), 1), 1, figsize=(8, 1.2 + 3.2 * max(len(with_d), 1)),
                             squeeze=False)
    if not with_d:
        ax = axes[0, 0]
        ax.text(0.5, 0.5, "no detections", ha="center", transform=ax.transAxes)
        ax.set_title("detection delay")
    for ax, (c, rs) in zip(axes[:, 0], with_d):
        groups = _loe_groups(rs)
        edges = np.histogram_bin_edges([r["detection_delay_s"] for r in rs], bins=30)
        cmap = matplotlib.colormaps["viridis"]
        colors = [cmap(k / max(len(groups) - 1, 1)) for k in range(len(groups))]
        data = [[r["detection_delay_s"] for r in g] for _, g in groups]
        labels = [f"{name} (n={len(d)}, p50 {np.median(d):.2f} s)" for (name, _), d in zip(groups, data)]
        ax.hist(data, bins=edges, stacked=True, color=colors, label=labels, edgecolor="none")
        ax.set_xlabel("detection delay: fault onset to the last faulted motor detected (s)")
        ax.set_ylabel("flights")
        ax.set_title(f"{c}: detection delay by {axis_label('loe')} ({len(rs)} flights detected)",
                     fontsize=10)
        ax.legend(fontsize=7, title=axis_label("loe"), title_fontsize=7)
    _save(fig, path)
    return fig


_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")


def plot_peak_ratio(path: Path, rows: list[dict], controller: str, limit: float):
    """peak_deviation_ratio.png: per case both flew without crashing, the controller's peak
    deviation over mrac's against LOE; colour: the motor set, marker: delta A (the points of a
    LOE spread sideways by motor set)."""
    import matplotlib
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    mrac = {r["case_id"]: r for r in rows if r["controller"] == "mrac" and r["error"] is None}
    ratios = peak_ratios(rows, controller, mrac)
    if not ratios:
        return None
    by_id = {r["case_id"]: r for r in rows if r["controller"] == controller}
    motors = sorted({by_id[k]["motor"] for k in ratios}, key=axis_sort_key)
    deltas = sorted({by_id[k]["delta_a"] for k in ratios})
    colors = matplotlib.colormaps["tab10"]
    loes = sorted({by_id[k]["loe"] for k in ratios})
    step = min(np.diff(loes)) if len(loes) > 1 else 0.1
    dodge = min(0.6 * step, 0.04) / max(len(motors), 1)
    fig, ax = plt.subplots(figsize=(9, 4.8))
    for i, m in enumerate(motors):
        for j, da in enumerate(deltas):
            ks = [k for k in ratios if by_id[k]["motor"] == m and by_id[k]["delta_a"] == da]
            if not ks:
                continue
            x = [by_id[k]["loe"] + (i - (len(motors) - 1) / 2) * dodge for k in ks]
            ax.scatter(x, [ratios[k] for k in ks], s=18, color=colors(i % 10),
                       marker=_MARKERS[j % len(_MARKERS)], alpha=0.8, linewidths=0)
    ax.axhline(1.0, color="k", lw=0.8)
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, max(hi, 1.0) + 0.12 * (max(hi, 1.0) - lo))      # room for the notes
    ax.axvline(limit, color="0.4", lw=0.8, ls=":")
    ax.text(limit, 0.02, f"yaw-balanced limit {limit:.2f} ", transform=ax.get_xaxis_transform(),
            fontsize=7, va="bottom", ha="right", color="0.3")
    n_above = sum(v > 1.0 for v in ratios.values())
    n_balanced = sum(v > 1.0 and row_regime(by_id[k], limit) == YAW_BALANCED
                     for k, v in ratios.items())
    ax.text(0.01, 0.98, f"{n_above} of {len(ratios)} cases above 1, {n_balanced} of them yaw "
            f"balanced (LOE <= {limit:.2f} nominal)\n(listed in summary.json, "
            "peak_deviation_ratio_above_1)",
            transform=ax.transAxes, fontsize=7, va="top")
    ax.set_xlabel(axis_label("loe"))
    ax.set_ylabel(f"peak deviation {controller} / mrac")
    ax.set_title(f"fault effect against the baseline, per case both survived ({controller} "
                 "better below 1)", fontsize=10)
    h_m = [Line2D([], [], ls="none", marker="o", color=colors(i % 10), label=f"motor {m}")
           for i, m in enumerate(motors)]
    h_d = [Line2D([], [], ls="none", marker=_MARKERS[j % len(_MARKERS)], color="0.4",
                  label=f"delta A {da:g}") for j, da in enumerate(deltas)]
    leg = ax.legend(handles=h_m, fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0),
                    title="motor set (colour)", title_fontsize=7)
    ax.add_artist(leg)
    ax.legend(handles=h_d, fontsize=7, loc="lower left", bbox_to_anchor=(1.0, 0.0),
              title="delta A (marker)", title_fontsize=7)
    _save(fig, path)
    return fig


def write_plots(out: Path, rows: list[dict], controllers, loe_limit: float | None = None
                ) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    limit = nominal_loe_limit() if loe_limit is None else loe_limit
    pdir = out / "plots"
    pdir.mkdir(exist_ok=True)
    made = []
    ok = [r for r in rows if r["error"] is None]
    for c in controllers:
        rs = [r for r in ok if r["controller"] == c]
        if rs:
            plot_envelope(pdir / f"envelope-{c}.png", rs, c, limit)
            made.append(pdir / f"envelope-{c}.png")
    plot_detection_delay(pdir / "detection_delay.png", ok, controllers)
    made.append(pdir / "detection_delay.png")
    if "afttcs" in controllers and plot_peak_ratio(pdir / "peak_deviation_ratio.png", ok,
                                                   "afttcs", limit) is not None:
        made.append(pdir / "peak_deviation_ratio.png")
    return made


def write_results(out: Path, campaign, rows: list[dict], run_info: dict) -> dict:
    rows = sorted(rows, key=lambda r: (r["case_id"], campaign.controllers.index(r["controller"])))
    write_parquet(out / "results.parquet", rows)
    limit = nominal_loe_limit()
    summary = rounded({"campaign": campaign.name, "scenario": campaign.spec["scenario"],
                       "cases": len({r["case_id"] for r in rows}), "rows": len(rows),
                       "yaw_balanced_loe_limit": limit,
                       "yaw_balanced_per_case": varies_thrust_or_mass(rows),
                       "controllers": summarize(rows, campaign.controllers, limit),
                       "run": run_info})
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
    write_plots(out, rows, campaign.controllers, limit)
    return summary


__all__ = ["write_results", "summarize", "format_summary", "write_parquet", "rounded",
           "yaw_balanced_loe_limit", "axis_sort_key", "axis_label", "write_plots", "math"]
