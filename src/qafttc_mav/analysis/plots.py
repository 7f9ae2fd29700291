"""Figures of a run, as the paper's Figs. 2-9 show them: tracking per axis (Figs. 2, 4, 7),
control inputs (Figs. 3, 5, 8) and fault estimates (Figs. 6, 9), plus an ablation bar chart.

Every figure has one legend (above the panels), a labelled vertical line at each fault onset on
every panel ("m1 LOE 0.25"), and a row of zoom panels under the full-length panels: one window of
``ZOOM_BEFORE_S`` before to ``ZOOM_AFTER_S`` after each onset, on the channel that fault affects
most (tracking: the position axis that deviates most; inputs and estimates: the faulted motor).
The zoomed window is shaded on the full-length panel it comes from.

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot state); each ``plot_*``
function saves its figure and returns it, so that tests can inspect its artists.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from ..sim.runlog import RunLog
from ..statevec import IPSI, IX, IY, IZ

# Line style and legend label per controller; unknown names get a fallback (see style(), label()).
STYLE = {
    "afttcs": dict(color="tab:blue", lw=1.3, ls="-"),
    "mrac": dict(color="tab:red", lw=1.1, ls="--"),
    "afttcs-no-integral": dict(color="tab:green", lw=1.1, ls="-."),
    "afttcs-no-rbfnn": dict(color="tab:orange", lw=1.1, ls=(0, (5, 1.5, 1, 1.5))),
    "afttcs-no-compensation": dict(color="tab:purple", lw=1.1, ls=(0, (1.5, 1.5))),
}
LABEL = {
    "afttcs": "AFTTCS",
    "mrac": "normal controller (MRAC)",
    "afttcs-no-integral": "AFTTCS without integral action",
    "afttcs-no-rbfnn": "AFTTCS without RBFNN",
    "afttcs-no-compensation": "AFTTCS without compensation",
}
_FALLBACK_COLORS = ("tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")

ZOOM_BEFORE_S = 1.0
ZOOM_AFTER_S = 6.0
ZOOM_COLS = 3

ONSET_GID = "fault-onset"
ONSET_LABEL_GID = "fault-onset-label"
ZOOM_SPAN_GID = "zoom-window"

_REF_STYLE = dict(color="k", lw=0.9, ls="-", zorder=1.5)
_TRUE_STYLE = dict(color="k", lw=1.0, ls="--", zorder=3)
_ONSET_STYLE = dict(color="0.35", lw=0.9, ls=":")
_TRACK_ROWS = (("x (m)", IX, 0), ("y (m)", IY, 1), ("z (m)", IZ, 2), (r"$\psi$ (rad)", IPSI, 3))


def style(kind: str) -> dict:
    """Line style of a controller (a stable fallback colour for an unknown name)."""
    if kind in STYLE:
        return dict(STYLE[kind])
    color = _FALLBACK_COLORS[zlib.crc32(kind.encode()) % len(_FALLBACK_COLORS)]
    return dict(color=color, lw=1.1, ls="-")


def label(kind: str) -> str:
    return LABEL.get(kind, kind)


# ---------------------------------------------------------------------------------------------
# fault onsets


@dataclass(frozen=True)
class Onset:
    """Faults that start at the same step: (motor 1-based, loe) each."""
    t: float
    faults: tuple[tuple[int, float], ...]

    @property
    def text(self) -> str:
        return ", ".join(f"m{m} LOE {loe:.2f}" for m, loe in self.faults)


def onset_groups(fault_onsets, tol_s: float = 1e-6) -> list[Onset]:
    """The run's fault onsets grouped by time (simultaneous faults share one line and label)."""
    groups: list[list] = []
    for t0, motor, loe in sorted(fault_onsets, key=lambda f: (f[0], f[1])):
        if groups and abs(t0 - groups[-1][0]) <= tol_s:
            groups[-1][1].append((int(motor), float(loe)))
        else:
            groups.append([float(t0), [(int(motor), float(loe))]])
    return [Onset(t, tuple(f)) for t, f in groups]


_LABEL_FONTSIZE = 7


def _label_slots(onsets: list[Onset], xlim: tuple[float, float], axes_width_in: float
                 ) -> list[tuple[int, bool]]:
    """(stacking level, placed left of its line) per onset label: a label goes to the right of
    its line unless it would run past the right edge, and to the lowest level where it overlaps
    no other label (widths estimated from the text length and the axes width)."""
    span = max(xlim[1] - xlim[0], 1e-9)
    taken: dict[int, list[tuple[float, float]]] = {}
    out = []
    for o in onsets:
        x = (o.t - xlim[0]) / span
        w = len(o.text) * _LABEL_FONTSIZE * 0.6 / 72.0 / max(axes_width_in, 0.5) + 0.02
        left = x + w > 0.99
        iv = (x - w, x) if left else (x, x + w)
        lvl = 0
        while any(iv[0] < b and a < iv[1] for a, b in taken.get(lvl, [])):
            lvl += 1
        taken.setdefault(lvl, []).append(iv)
        out.append((lvl, left))
    return out


def _mark_onsets(ax, onsets: list[Onset]) -> None:
    """A dotted vertical line and its "mM LOE g" label at each onset inside the x-range; makes
    headroom above the data for the labels. Call after the x-limits and the data are set."""
    xlim = ax.get_xlim()
    visible = [o for o in onsets if xlim[0] <= o.t <= xlim[1]]
    if not visible:
        return
    width_in = ax.get_position().width * ax.figure.get_figwidth()
    slots = _label_slots(visible, xlim, width_in)
    top = max(lvl for lvl, _ in slots)
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + (hi - lo) * (0.16 + 0.16 * top))
    span = xlim[1] - xlim[0]
    for o, (lvl, left) in zip(visible, slots):
        ax.axvline(o.t, gid=ONSET_GID, label="fault onset", **_ONSET_STYLE)
        dx = -0.006 * span if left else 0.006 * span
        ax.text(o.t + dx, 0.97 - 0.12 * lvl, o.text, transform=ax.get_xaxis_transform(),
                ha="right" if left else "left", va="top", fontsize=_LABEL_FONTSIZE, color="0.2",
                gid=ONSET_LABEL_GID)


# ---------------------------------------------------------------------------------------------
# layout and helpers


def _layout(n_main: int, n_zoom: int, main_height: float = 1.75, zoom_height: float = 2.1,
            width: float = 10.0):
    """A figure with ``n_main`` full-length panels (shared t axis) and a grid of ``n_zoom`` zoom
    panels under them."""
    zrows = math.ceil(n_zoom / ZOOM_COLS) if n_zoom else 0
    zcols = min(n_zoom, ZOOM_COLS) if n_zoom else 1
    fig = Figure(figsize=(width, 1.1 + n_main * main_height + zrows * zoom_height),
                 layout="constrained")
    gs = fig.add_gridspec(n_main + zrows, zcols,
                          height_ratios=[1.0] * n_main + [zoom_height / main_height] * zrows)
    main = []
    for i in range(n_main):
        main.append(fig.add_subplot(gs[i, :], sharex=main[0] if main else None))
    zoom = [fig.add_subplot(gs[n_main + k // zcols, k % zcols]) for k in range(n_zoom)]
    return fig, main, zoom


def _until_crash(run: RunLog) -> int:
    """Number of samples to plot: a crashed run is drawn up to its crash."""
    if run.crashed and run.crash_time_s is not None:
        return max(1, int(np.searchsorted(run.t, run.crash_time_s, side="right")))
    return len(run.t)


def _flown(run: RunLog, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) up to the crash."""
    n = _until_crash(run)
    return run.t[:n], y[:n]


def _plot_run(ax, run: RunLog, y: np.ndarray, kind: str, **over) -> None:
    """One controller's curve, up to its crash (marked with an X); ``over`` overrides its
    style (draw order, alpha)."""
    n = _until_crash(run)
    ax.plot(run.t[:n], y[:n], label=label(kind), **{**style(kind), **over})
    if run.crashed:
        ax.plot(run.t[n - 1], y[n - 1], ls="none", marker="X", ms=8, color=style(kind)["color"],
                mec="k", mew=0.6, label=f"{label(kind)}: crash", zorder=5)


def _zoom_window(t0: float, t: np.ndarray) -> tuple[float, float]:
    lo = max(float(t[0]), t0 - ZOOM_BEFORE_S)
    hi = min(float(t[-1]), t0 + ZOOM_AFTER_S)
    return (lo, hi) if hi > lo else (t0 - ZOOM_BEFORE_S, t0 + ZOOM_AFTER_S)


def _fit_y(ax, series, lo: float, hi: float, min_span: float) -> None:
    """y-limits from the data inside [lo, hi] only (the zoom would otherwise keep the whole
    run's range)."""
    vals = []
    for t, y in series:
        sel = (t >= lo) & (t <= hi)
        v = np.asarray(y)[sel]
        v = v[np.isfinite(v)]
        if v.size:
            vals.append((v.min(), v.max()))
    if not vals:
        return
    ymin, ymax = min(v[0] for v in vals), max(v[1] for v in vals)
    mid, half = 0.5 * (ymin + ymax), 0.58 * max(ymax - ymin, min_span)
    ax.set_ylim(mid - half, mid + half)


def _shade(ax, lo: float, hi: float) -> None:
    ax.axvspan(lo, hi, color="tab:olive", alpha=0.12, lw=0, gid=ZOOM_SPAN_GID,
               label="zoomed window")


def _finish(fig, main, zoom, path: Path, title: str) -> Figure:
    for ax in main + zoom:
        ax.grid(alpha=0.3)
    for ax in main[:-1]:
        ax.tick_params(labelbottom=False)
    main[-1].set_xlabel("t (s)")
    for ax in zoom:
        ax.set_xlabel("t (s)")
        ax.tick_params(labelsize=8)
    handles, labels = {}, []
    for ax in main + zoom:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in handles:
                handles[lab] = h
                labels.append(lab)
    # data first, then the fault-onset and zoom annotations
    labels.sort(key=lambda lab: lab in ("fault onset", "zoomed window"))
    main[0].set_title(title)
    fig.legend([handles[lab] for lab in labels], labels, loc="outside upper center",
               ncol=min(len(labels), 6), fontsize=8, frameon=False)
    fig.savefig(path, dpi=110)
    return fig


# ---------------------------------------------------------------------------------------------
# figures


def most_affected_axis(runs: dict, t0: float, t1: float) -> int:
    """Row (0 x, 1 y, 2 z) of the position axis whose tracking error changes most in [t0, t1],
    over all runs."""
    best, best_dev = 0, -1.0
    for row, (_, idx, col) in enumerate(_TRACK_ROWS[:3]):
        for run in runs.values():
            n = _until_crash(run)
            sel = (run.t[:n] >= t0) & (run.t[:n] <= t1)
            if not sel.any():
                continue
            e = run.x[:n, idx][sel] - run.r[:n, col][sel]
            dev = float(np.nanmax(np.abs(e - e[0])))
            if dev > best_dev:
                best, best_dev = row, dev
    return best


def plot_tracking(runs: dict, path: Path, title: str) -> Figure:
    """Figs. 2, 4, 7: reference and output per axis; a zoom on the most affected position axis
    around each fault onset."""
    first = next(iter(runs.values()))
    onsets = onset_groups(first.fault_onsets)
    fig, main, zoom = _layout(4, len(onsets))
    for ax, (name, idx, col) in zip(main, _TRACK_ROWS):
        ax.plot(first.t, first.r[:, col], label="reference", **_REF_STYLE)
        for kind, run in runs.items():
            _plot_run(ax, run, run.x[:, idx], kind)
        ax.set_ylabel(name)
    main[0].set_xlim(first.t[0], first.t[-1])
    for ax, o in zip(zoom, onsets):
        lo, hi = _zoom_window(o.t, first.t)
        row = most_affected_axis(runs, o.t, hi)
        name, idx, col = _TRACK_ROWS[row]
        ax.plot(first.t, first.r[:, col], label="reference", **_REF_STYLE)
        for kind, run in runs.items():
            _plot_run(ax, run, run.x[:, idx], kind)
        ax.set_xlim(lo, hi)
        _fit_y(ax, [(first.t, first.r[:, col])] + [_flown(r, r.x[:, idx]) for r in runs.values()],
               lo, hi, 0.02)
        ax.set_ylabel(name)
        ax.set_title(f"zoom at t = {o.t:g} s: {name.split()[0]}, the most affected axis",
                     fontsize=9)
        _shade(main[row], lo, hi)
    for ax in main + zoom:
        _mark_onsets(ax, onsets)
    return _finish(fig, main, zoom, path, title)


def _zoom_on_motors(zoom, main, faults, t, draw, series, ylabel, pad: float) -> None:
    """One zoom panel per fault (t0, motor, loe): ``draw(ax, motor)`` in onset - 1 s .. onset +
    6 s, the y range fitted to ``series(motor)`` in that window, and the window shaded on the
    motor's main panel."""
    for ax, (t0, motor, loe) in zip(zoom, faults):
        lo, hi = _zoom_window(t0, t)
        draw(ax, motor)
        ax.set_xlim(lo, hi)
        _fit_y(ax, series(motor), lo, hi, pad)
        ax.set_ylabel(ylabel(motor))
        ax.set_title(f"zoom at t = {t0:g} s: motor {motor} (LOE {loe:.2f})", fontsize=9)
        _shade(main[motor - 1], lo, hi)


SATURATION_LABEL = "saturation u_max (2000 µs)"
TRIM_LABEL = "hover trim (m g / 4 at the true LOE)"
_SAT_STYLE = dict(color="0.25", lw=1.6, ls="-", alpha=0.55, zorder=1.2)
_TRIM_STYLE = dict(color="k", lw=0.8, ls=(0, (7, 3)), alpha=0.8, zorder=2.4)   # between the traces


def input_style(kind: str) -> dict:
    """Draw order and alpha of an input trace: AFTTCS on top but translucent, so that the
    other controllers' traces under it show through and neither hides the other."""
    return dict(zorder=2.6, alpha=0.6) if kind == "afttcs" else dict(zorder=2.2, alpha=0.9)


def hover_trim_us(run: RunLog, hover_input: float) -> np.ndarray:
    """(N, 4) PWM in microseconds at which each motor gives a quarter of the weight, with its
    true LOE at each step (saturated at u_max)."""
    u = hover_input / np.clip(1.0 - run.gamma, 1e-6, None)
    return 1000.0 + 1000.0 * np.clip(u / run.pwm_max, 0.0, 1.0)


def plot_inputs(runs: dict, path: Path, title: str, hover_input: float | None = None) -> Figure:
    """Figs. 3, 5, 8: the PWM inputs of the four motors in microseconds (1000-2000 us), with
    the saturation (u_max) and, given the hover input m g / (4 K), each motor's hover trim at
    its true LOE; a zoom on the faulted motor's input around each fault onset. AFTTCS is drawn
    on top, the other controllers faded under it."""
    first = next(iter(runs.values()))
    onsets = onset_groups(first.fault_onsets)
    faults = sorted(first.fault_onsets, key=lambda f: (f[0], f[1]))
    fig, main, zoom = _layout(4, len(faults))
    pwm = {kind: run.pwm_us for kind, run in runs.items()}
    trim = hover_trim_us(first, hover_input) if hover_input else None

    def draw(ax, motor: int) -> None:
        for kind, run in runs.items():
            _plot_run(ax, run, pwm[kind][:, motor - 1], kind, **input_style(kind))
        if trim is not None:
            ax.plot(first.t, trim[:, motor - 1], label=TRIM_LABEL, **_TRIM_STYLE)

    for i, ax in enumerate(main):
        draw(ax, i + 1)
        ax.axhline(2000.0, label=SATURATION_LABEL, **_SAT_STYLE)
        ax.set_ylabel(f"motor {i + 1}\nPWM (µs)")
    main[0].set_xlim(first.t[0], first.t[-1])

    def series(m):
        out = [_flown(r, pwm[k][:, m - 1]) for k, r in runs.items()]
        return out + ([(first.t, trim[:, m - 1])] if trim is not None else [])

    _zoom_on_motors(zoom, main, faults, first.t, draw, series,
                    lambda m: f"motor {m} PWM (µs)", 10.0)
    for ax in zoom:                    # the saturation where the zoom reaches it
        if ax.get_ylim()[1] >= 2000.0:
            ax.axhline(2000.0, label=SATURATION_LABEL, **_SAT_STYLE)
    for ax in main + zoom:
        _mark_onsets(ax, onsets)
    return _finish(fig, main, zoom, path, title)


DETECTION_LABEL = "FDD detection (repeated ▼ on a motor: the estimate re-announced as it grows)"


def _detections(ax, run: RunLog, motor: int) -> None:
    """FDD events naming ``motor`` as markers on the estimate."""
    for t, m, what, _ in run.detections:
        if m != motor:
            continue
        k = min(int(np.searchsorted(run.t, t - 1e-9)), len(run.t) - 1)
        y = run.gamma_hat[k, motor - 1]
        y = 0.0 if not np.isfinite(y) else y
        if what == "detect":
            ax.plot(t, y, ls="none", marker="v", ms=7, color="k", mec="w", mew=0.6,
                    zorder=5, label=DETECTION_LABEL)
        else:
            ax.plot(t, y, ls="none", marker="o", ms=7, mfc="none", mec="k", mew=1.2,
                    zorder=5, label="FDD fault cleared")


def _gamma_ylim(run: RunLog) -> tuple[float, float]:
    """Common y-limits of the four estimate panels: the truth, and the estimate up to 1.5."""
    g, gh = run.gamma, run.gamma_hat
    ghmax = float(np.nanmax(gh)) if np.isfinite(gh).any() else 0.0
    ghmin = float(np.nanmin(gh)) if np.isfinite(gh).any() else 0.0
    hi = max(0.5, float(np.max(g)) + 0.1, min(ghmax + 0.05, 1.5))
    lo = min(-0.1, max(ghmin - 0.05, -0.5))
    return lo, hi


def plot_fault_estimates(run: RunLog, path: Path, title: str, kind: str | None = None) -> Figure:
    """Figs. 6, 9: true LOE and the ATSKF's estimate per motor, with the FDD's detection events;
    a zoom on the faulted motor around each fault onset."""
    kind = kind or run.controller
    est_style = dict(color=style(kind)["color"], lw=1.2)
    onsets = onset_groups(run.fault_onsets)
    faults = sorted(run.fault_onsets, key=lambda f: (f[0], f[1]))
    fig, main, zoom = _layout(4, len(faults), main_height=1.6)
    n = _until_crash(run)
    def draw(ax, motor: int) -> None:        # truth, estimate and FDD events of one motor
        ax.plot(run.t, run.gamma[:, motor - 1], label="true LOE", **_TRUE_STYLE)
        ax.plot(run.t[:n], run.gamma_hat[:n, motor - 1], label="ATSKF estimate", **est_style)
        _detections(ax, run, motor)

    for i, ax in enumerate(main):
        draw(ax, i + 1)
        ax.set_ylabel(rf"motor {i + 1} LOE $\gamma_{i + 1}$")
        ax.set_ylim(*_gamma_ylim(run))
    main[0].set_xlim(run.t[0], run.t[-1])
    _zoom_on_motors(zoom, main, faults, run.t, draw,
                    lambda m: [(run.t, run.gamma[:, m - 1]), (run.t[:n], run.gamma_hat[:n, m - 1])],
                    lambda m: rf"$\gamma_{m}$", 0.1)
    for ax in main + zoom:
        _mark_onsets(ax, onsets)
    return _finish(fig, main, zoom, path, title)


# ---------------------------------------------------------------------------------------------
# ablation


def _mean_std(v) -> tuple[float, float]:
    """(mean, std) from a (mean, std[, ...]) pair, a {"mean", "std"} dict or a bare number."""
    if v is None:
        return math.nan, 0.0
    if isinstance(v, dict):
        mean, std = v.get("mean"), v.get("std", 0.0)
    elif isinstance(v, (tuple, list)):
        mean, std = (v[0], v[1] if len(v) > 1 else 0.0)
    else:
        mean, std = v, 0.0
    mean = math.nan if mean is None else float(mean)
    std = 0.0 if std is None or not math.isfinite(float(std)) else float(std)
    return mean, std


def plot_ablation(summary: dict, path: Path,
                  title: str = "ablation: mean ± std over seeds") -> Figure:
    """Grouped bar chart of ``summary[scenario][controller][metric] = (mean, std)``: one panel per
    metric, bars grouped by scenario, one colour per controller, error bars one std."""
    scenarios = list(summary)
    controllers: list[str] = []
    metrics: list[str] = []
    for per_ctrl in summary.values():
        for kind, per_metric in per_ctrl.items():
            if kind not in controllers:
                controllers.append(kind)
            for name in per_metric:
                if name not in metrics:
                    metrics.append(name)
    if not scenarios or not controllers or not metrics:
        raise ValueError("plot_ablation: empty summary")
    known = [k for k in STYLE if k in controllers]
    controllers = known + [k for k in controllers if k not in known]

    ncols = min(len(metrics), 3)
    nrows = math.ceil(len(metrics) / ncols)
    width = max(7.0, ncols * (1.0 + 0.2 * len(scenarios) * len(controllers)))
    fig = Figure(figsize=(min(width, 15.0), 1.2 + 2.7 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    x = np.arange(len(scenarios))
    bw = 0.8 / len(controllers)
    for ax, name in zip(axes, metrics):
        for j, kind in enumerate(controllers):
            ms = [_mean_std(summary[s].get(kind, {}).get(name)) for s in scenarios]
            mean = np.array([v[0] for v in ms])
            std = np.array([v[1] for v in ms])
            ax.bar(x - 0.4 + bw * (j + 0.5), mean, bw, yerr=std, capsize=2.5,
                   color=style(kind)["color"], edgecolor="k", linewidth=0.4,
                   error_kw=dict(lw=0.8), label=label(kind))
        ax.set_title(name, fontsize=10)
        ax.set_xticks(x, scenarios, fontsize=8)
        ax.tick_params(axis="y", labelsize=8)
        ax.grid(axis="y", alpha=0.3)
        ax.set_axisbelow(True)
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    fig.suptitle(title)
    fig.legend([Patch(facecolor=style(k)["color"], edgecolor="k", lw=0.4) for k in controllers],
               [label(k) for k in controllers], loc="outside lower center",
               ncol=min(len(controllers), 3), fontsize=8, frameon=False)
    fig.savefig(path, dpi=110)
    return fig


# ---------------------------------------------------------------------------------------------


def write_plots(runs: dict, out_dir: Path, scenario: str,
                hover_input: float | None = None) -> list[Path]:
    """tracking.png, control_inputs.png (with the hover trim given ``hover_input``, the
    vehicle's m g / (4 K)) and fault_estimates_<controller>.png for every run that has
    estimates; the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / "tracking.png", out_dir / "control_inputs.png"]
    plot_tracking(runs, paths[0], f"{scenario}: tracking performance")
    plot_inputs(runs, paths[1], f"{scenario}: control inputs", hover_input)
    for kind, run in runs.items():
        if not np.all(np.isnan(run.gamma_hat)):
            p = out_dir / f"fault_estimates_{kind}.png"
            plot_fault_estimates(run, p, f"{scenario}: fault estimation, {label(kind)}", kind)
            paths.append(p)
    return paths


__all__ = ["STYLE", "LABEL", "style", "label", "Onset", "onset_groups", "most_affected_axis",
           "hover_trim_us", "input_style", "SATURATION_LABEL", "TRIM_LABEL", "DETECTION_LABEL",
           "plot_tracking", "plot_inputs", "plot_fault_estimates", "plot_ablation", "write_plots"]

