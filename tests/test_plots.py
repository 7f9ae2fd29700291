"""The figures (issue 7, item 7): a labelled fault-onset line on every panel, a legend on every
figure, a zoom around each fault, PWM in microseconds, and the ablation bar chart. Synthetic
RunLogs built by hand, so that no simulation runs."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from qafttc_mav.events import FddEvent
from qafttc_mav.analysis import plots
from qafttc_mav.analysis.plots import (LABEL, ONSET_GID, ONSET_LABEL_GID, STYLE, ZOOM_AFTER_S,
                                       ZOOM_BEFORE_S, ZOOM_SPAN_GID, label, onset_groups,
                                       plot_ablation, plot_fault_estimates, plot_inputs,
                                       plot_tracking, style, write_plots)
from qafttc_mav.sim.runlog import RunLog
from qafttc_mav.statevec import IPSI, IX, IY, IZ

DT = 0.02
DURATION = 20.0
PWM_MAX = 0.06
# two simultaneous faults at 8 s, then motor 2 worsens at 13 s
ONSETS = [(8.0, 2, 0.30), (8.0, 4, 0.20), (13.0, 2, 0.35)]


@pytest.fixture(scope="session")
def compiled_kernels():
    """Overrides conftest's autouse warm-up: plotting needs no numba kernel."""


def _run(kind: str, estimates: bool, seed: int = 0, z_dip: float = 0.1,
         crash_at: float | None = None, onsets=ONSETS) -> RunLog:
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, DURATION, DT)
    n = len(t)
    r = np.zeros((n, 4))
    r[:, 2] = 1.0
    r[t >= 2.0, 0] = 1.0
    r[t >= 4.0, 1] = -0.5
    x = np.zeros((n, 16))
    lag = 1.0 - np.exp(-np.clip(t - 2.0, 0.0, None) / 0.5)
    x[:, IX] = r[:, 0] * lag + 0.005 * rng.standard_normal(n)
    x[:, IY] = r[:, 1] * (1.0 - np.exp(-np.clip(t - 4.0, 0.0, None) / 0.5))
    x[:, IZ] = r[:, 2] + 0.002 * rng.standard_normal(n)
    x[:, IPSI] = 0.002 * rng.standard_normal(n)
    gamma = np.zeros((n, 4))
    for t0, motor, loe in onsets:
        gamma[t >= t0, motor - 1] = loe
        # a fault dips the altitude, then the controller recovers (z is the most affected axis)
        x[:, IZ] -= z_dip * np.where(t >= t0, (t - t0) * np.exp(-(t - t0) / 0.7), 0.0)
    u = np.full((n, 4), 0.5 * PWM_MAX) + 0.001 * rng.standard_normal((n, 4))
    u = u / (1.0 - gamma)
    if estimates:
        gamma_hat = np.zeros((n, 4))
        for i in range(4):        # first-order lag behind the truth
            for k in range(1, n):
                gamma_hat[k, i] = gamma_hat[k - 1, i] + 0.1 * (gamma[k, i] - gamma_hat[k - 1, i])
        gamma_hat += 0.003 * rng.standard_normal((n, 4))
        detections = [(t0 + 0.1, motor, "detect") for t0, motor, _ in onsets]
        detections.append((18.0, 4, "clear"))
    else:
        gamma_hat = np.full((n, 4), np.nan)
        detections = []
    crashed = crash_at is not None
    return RunLog(kind, t, r, x, u, gamma, gamma_hat, crashed=crashed, crash_time_s=crash_at,
                  crash_reason="tilt" if crashed else "", fault_onsets=list(onsets),
                  pwm_max=PWM_MAX, detections=[FddEvent(*d) for d in detections])


@pytest.fixture(scope="module")
def runs():
    return {"afttcs": _run("afttcs", True, seed=1, z_dip=0.05),
            "mrac": _run("mrac", False, seed=2, z_dip=0.2)}


def _png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def _assert_png(path, min_bytes=20_000):
    assert path.exists(), path
    assert path.stat().st_size > min_bytes, (path, path.stat().st_size)
    w, h = _png_size(path)
    assert w >= 600 and h >= 400, (path, w, h)


def _onset_lines(ax):
    return [ln for ln in ax.get_lines() if ln.get_gid() == ONSET_GID]


def _onset_labels(ax):
    return [tx.get_text() for tx in ax.texts if tx.get_gid() == ONSET_LABEL_GID]


def _legend_labels(fig) -> list[str]:
    assert len(fig.legends) == 1, "one figure legend"
    return [tx.get_text() for tx in fig.legends[0].get_texts()]


def _assert_onsets_on_every_panel(fig, onsets):
    groups = onset_groups(onsets)
    for ax in fig.axes:
        lo, hi = ax.get_xlim()
        visible = [g for g in groups if lo <= g.t <= hi]
        assert visible, f"panel {ax.get_ylabel()!r} shows no fault onset"
        xs = sorted(float(ln.get_xdata()[0]) for ln in _onset_lines(ax))
        assert xs == pytest.approx([g.t for g in visible]), ax.get_ylabel()
        assert _onset_labels(ax) == [g.text for g in visible], ax.get_ylabel()


# --- helpers ----------------------------------------------------------------------------------


def test_onset_groups_merge_simultaneous_faults():
    groups = onset_groups(ONSETS)
    assert [g.t for g in groups] == [8.0, 13.0]
    assert groups[0].text == "m2 LOE 0.30, m4 LOE 0.20"
    assert groups[1].text == "m2 LOE 0.35"
    assert onset_groups([]) == []


def test_every_controller_has_a_distinct_style_and_a_label():
    kinds = ["afttcs", "mrac", "afttcs-no-integral", "afttcs-no-rbfnn", "afttcs-no-compensation"]
    assert set(kinds) <= set(STYLE) and set(kinds) <= set(LABEL)
    assert len({STYLE[k]["color"] for k in kinds}) == len(kinds)
    assert len({label(k) for k in kinds}) == len(kinds)
    # unknown names: a stable fallback, the name as label
    assert style("my-controller") == style("my-controller")
    assert "color" in style("my-controller")
    assert label("my-controller") == "my-controller"


# --- write_plots ------------------------------------------------------------------------------


def test_write_plots_writes_nontrivial_pngs(runs, tmp_path):
    paths = write_plots(runs, tmp_path / "plots", "synthetic")
    names = [p.name for p in paths]
    assert names == ["tracking.png", "control_inputs.png", "fault_estimates_afttcs.png"]
    for p in paths:
        _assert_png(p)


def test_write_plots_estimates_for_every_run_with_estimates(tmp_path):
    runs = {"afttcs": _run("afttcs", True), "afttcs-no-rbfnn": _run("afttcs-no-rbfnn", True),
            "mrac": _run("mrac", False), "custom": _run("custom", True)}
    paths = write_plots(runs, tmp_path, "synthetic")
    assert {p.name for p in paths} == {"tracking.png", "control_inputs.png",
                                       "fault_estimates_afttcs.png",
                                       "fault_estimates_afttcs-no-rbfnn.png",
                                       "fault_estimates_custom.png"}
    for p in paths:
        _assert_png(p)


# --- tracking ---------------------------------------------------------------------------------


def test_tracking_has_onsets_legend_and_a_zoom_per_onset(runs, tmp_path):
    fig = plot_tracking(runs, tmp_path / "t.png", "synthetic")
    _assert_png(tmp_path / "t.png")
    groups = onset_groups(ONSETS)
    assert len(fig.axes) == 4 + len(groups)
    _assert_onsets_on_every_panel(fig, ONSETS)
    labels = _legend_labels(fig)
    for want in ("reference", LABEL["afttcs"], LABEL["mrac"], "fault onset", "zoomed window"):
        assert want in labels
    main, zoom = fig.axes[:4], fig.axes[4:]
    assert [ax.get_ylabel() for ax in main] == ["x (m)", "y (m)", "z (m)", r"$\psi$ (rad)"]
    for ax, g in zip(zoom, groups):
        assert ax.get_xlim() == pytest.approx((g.t - ZOOM_BEFORE_S, g.t + ZOOM_AFTER_S))
        assert ax.get_ylabel() == "z (m)"          # the synthetic faults dip z only
        # the zoom's y-range follows the data in the window, not the whole run
        lo, hi = ax.get_ylim()
        assert hi - lo < 0.6
    # the zoomed window is shaded on the z panel
    spans = [p for p in main[2].patches if p.get_gid() == ZOOM_SPAN_GID]
    assert len(spans) == len(groups)


def test_most_affected_axis_picks_the_axis_that_deviates(runs):
    assert plots.most_affected_axis(runs, 8.0, 14.0) == 2
    shifted = {k: _run(k, False, z_dip=0.0) for k in ("mrac",)}
    run = shifted["mrac"]
    run.x[(run.t >= 8.0) & (run.t < 12.0), IY] += 0.3
    assert plots.most_affected_axis(shifted, 8.0, 14.0) == 1


def test_tracking_without_faults_has_no_zoom_but_a_legend(tmp_path):
    runs = {"afttcs": _run("afttcs", True, onsets=[])}
    fig = plot_tracking(runs, tmp_path / "t.png", "no fault")
    assert len(fig.axes) == 4
    assert all(not _onset_lines(ax) for ax in fig.axes)
    assert "reference" in _legend_labels(fig)


def test_a_crashed_run_is_drawn_up_to_its_crash(tmp_path):
    runs = {"afttcs": _run("afttcs", True), "mrac": _run("mrac", False, crash_at=12.0)}
    fig = plot_tracking(runs, tmp_path / "t.png", "crash")
    assert f"{LABEL['mrac']}: crash" in _legend_labels(fig)
    mrac_lines = [ln for ln in fig.axes[0].get_lines() if ln.get_label() == LABEL["mrac"]]
    assert len(mrac_lines) == 1 and mrac_lines[0].get_xdata()[-1] == pytest.approx(12.0)


# --- inputs -----------------------------------------------------------------------------------


def test_inputs_in_microseconds_with_a_zoom_on_each_faulted_motor(runs, tmp_path):
    fig = plot_inputs(runs, tmp_path / "u.png", "synthetic")
    _assert_png(tmp_path / "u.png")
    assert len(fig.axes) == 4 + len(ONSETS)
    _assert_onsets_on_every_panel(fig, ONSETS)
    labels = _legend_labels(fig)
    assert LABEL["afttcs"] in labels and LABEL["mrac"] in labels and "fault onset" in labels
    # without the vehicle's hover input: no trim line, the saturation still drawn
    assert plots.TRIM_LABEL not in labels and plots.SATURATION_LABEL in labels
    main, zoom = fig.axes[:4], fig.axes[4:]
    for i, ax in enumerate(main):
        assert "PWM (µs)" in ax.get_ylabel()
        line = next(ln for ln in ax.get_lines() if ln.get_label() == LABEL["afttcs"])
        assert np.allclose(line.get_ydata(), runs["afttcs"].pwm_us[:, i])
        assert 1000.0 <= np.min(line.get_ydata()) and np.max(line.get_ydata()) <= 2000.0
    for ax, (t0, motor, _) in zip(zoom, sorted(ONSETS)):
        assert ax.get_ylabel() == f"motor {motor} PWM (µs)"
        assert ax.get_xlim() == pytest.approx((t0 - ZOOM_BEFORE_S, t0 + ZOOM_AFTER_S))
        line = next(ln for ln in ax.get_lines() if ln.get_label() == LABEL["afttcs"])
        assert np.allclose(line.get_ydata(), runs["afttcs"].pwm_us[:, motor - 1])


def test_inputs_show_saturation_and_hover_trim_and_afttcs_on_top(runs, tmp_path):
    hover = 0.5 * PWM_MAX                       # the synthetic runs hover at half scale
    fig = plot_inputs(runs, tmp_path / "u.png", "synthetic", hover_input=hover)
    labels = _legend_labels(fig)
    assert plots.SATURATION_LABEL in labels and plots.TRIM_LABEL in labels
    main = fig.axes[:4]
    gamma = runs["afttcs"].gamma
    for i, ax in enumerate(main):
        sat = [ln for ln in ax.get_lines() if ln.get_label() == plots.SATURATION_LABEL]
        assert len(sat) == 1 and np.allclose(sat[0].get_ydata(), 2000.0)
        assert ax.get_ylim()[1] >= 2000.0
        trim, = [ln for ln in ax.get_lines() if ln.get_label() == plots.TRIM_LABEL]
        # 1500 us before a fault, hover / (1 - LOE) after it
        assert np.allclose(trim.get_ydata(), 1000.0 + 1000.0 * np.clip(0.5 / (1.0 - gamma[:, i]), 0, 1))
        a = next(ln for ln in ax.get_lines() if ln.get_label() == LABEL["afttcs"])
        m = next(ln for ln in ax.get_lines() if ln.get_label() == LABEL["mrac"])
        assert a.get_zorder() > m.get_zorder() and a.get_alpha() < 1.0   # on top, see-through


# --- fault estimates --------------------------------------------------------------------------


def test_estimates_zoom_on_the_faulted_motor_and_mark_detections(runs, tmp_path):
    run = runs["afttcs"]
    fig = plot_fault_estimates(run, tmp_path / "g.png", "synthetic", "afttcs")
    _assert_png(tmp_path / "g.png")
    assert len(fig.axes) == 4 + len(ONSETS)
    _assert_onsets_on_every_panel(fig, ONSETS)
    labels = _legend_labels(fig)
    for want in ("true LOE", "ATSKF estimate", plots.DETECTION_LABEL,
                 "FDD fault cleared", "fault onset"):
        assert want in labels
    # repeated triangles on one motor are the estimate announced again, and the legend says so
    assert "re-announced" in plots.DETECTION_LABEL
    main, zoom = fig.axes[:4], fig.axes[4:]
    for ax, (t0, motor, _) in zip(zoom, sorted(ONSETS)):
        assert ax.get_ylabel() == rf"$\gamma_{motor}$"
        assert ax.get_xlim() == pytest.approx((t0 - ZOOM_BEFORE_S, t0 + ZOOM_AFTER_S))
        est = next(ln for ln in ax.get_lines() if ln.get_label().startswith("ATSKF"))
        assert np.allclose(est.get_ydata(), run.gamma_hat[:, motor - 1])
    # detection markers on the named motor's panel only
    det = {i: [ln for ln in ax.get_lines() if ln.get_label() == plots.DETECTION_LABEL]
           for i, ax in enumerate(main)}
    assert len(det[1]) == 2 and len(det[3]) == 1 and not det[0] and not det[2]


# --- ablation ---------------------------------------------------------------------------------


def _summary():
    kinds = ["mrac", "afttcs", "afttcs-no-integral", "afttcs-no-rbfnn", "afttcs-no-compensation"]
    out = {}
    for i, scen in enumerate(("scenario1", "scenario2", "scenario3")):
        out[scen] = {k: {"rms x": (0.1 + 0.01 * i + 0.02 * j, 0.005),
                         "rms z": (0.05 + 0.01 * j, 0.002),
                         "peak deviation": (0.2 - 0.03 * j, 0.01)} for j, k in enumerate(kinds)}
    return out


def test_ablation_bar_chart(tmp_path):
    summary = _summary()
    fig = plot_ablation(summary, tmp_path / "ablation.png")
    _assert_png(tmp_path / "ablation.png")
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == ["rms x", "rms z", "peak deviation"]
    labels = _legend_labels(fig)
    # known controllers in STYLE order
    assert labels == [LABEL[k] for k in ("afttcs", "mrac", "afttcs-no-integral",
                                         "afttcs-no-rbfnn", "afttcs-no-compensation")]
    ax = axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["scenario1", "scenario2", "scenario3"]
    from matplotlib.container import BarContainer
    bars = [c for c in ax.containers if isinstance(c, BarContainer)]
    assert len(bars) == 5                    # one bar series per controller
    for container, kind in zip(bars, ("afttcs", "mrac", "afttcs-no-integral",
                                               "afttcs-no-rbfnn", "afttcs-no-compensation")):
        heights = [b.get_height() for b in container.patches]
        assert heights == pytest.approx([summary[s][kind]["rms x"][0] for s in summary])
        assert container.errorbar is not None
        assert container.get_label() == LABEL[kind]


def test_ablation_tolerates_missing_entries_and_unknown_controllers(tmp_path):
    summary = {"scenario1": {"afttcs": {"rms x": (0.1, 0.01)}, "mine": {"rms x": 0.2}},
               "scenario2": {"afttcs": {"rms x": {"mean": 0.3, "std": 0.02, "worst": 0.4},
                                        "delay": (None, None)}}}
    fig = plot_ablation(summary, tmp_path / "a.png")
    _assert_png(tmp_path / "a.png", min_bytes=5_000)
    assert _legend_labels(fig) == [LABEL["afttcs"], "mine"]
    with pytest.raises(ValueError):
        plot_ablation({}, tmp_path / "b.png")
