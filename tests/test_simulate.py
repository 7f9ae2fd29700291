"""Smoke test of ``qafttc-mav simulate`` on a short scenario: artefacts (docs/metrics.md),
metrics, determinism. 9 s instead of the paper's 100 s keeps the whole module at a few seconds."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from conftest import scenario_dict, write_yaml
from qafttc_mav import cli

FAULT = {"t_s": 3.0, "motor": 2, "loe": 0.3}
DURATION = 9.0
CONTROLLER_KEYS = {"rms_error_m", "crashed", "faults", "false_alarm_max", "false_detections",
                   "max_overshoot_m", "final_error_m", "thrust_margin", "gamma_hat_min",
                   "gamma_hat_max", "uncertainty_fit_ratio", "reconfigured_at_s"}
FAULT_KEYS = {"t_s", "motor", "loe", "estimate_abs_error", "time_to_within_0p05_s",
              "detection_delay_s", "peak_deviation_m"}
STATE = ("x", "vx", "y", "vy", "z", "vz", "phi", "phi_rate", "theta", "theta_rate", "psi",
         "psi_rate", "F1", "F2", "F3", "F4")


def _read_csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    data = np.array([[float(v) if v != "" else np.nan for v in r] for r in rows[1:]])
    return header, {h: data[:, i] for i, h in enumerate(header)}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    scen = write_yaml(d / "short.yaml", scenario_dict(
        duration_s=DURATION, faults=[FAULT], steps=[{"t_s": 1.0, "z": 1.3}]))
    outs = {}
    for tag, seed, ctrl in (("a", 0, "both"), ("b", 0, "both"), ("c", 1, "afttcs")):
        out = d / f"out_{tag}"
        rc = cli.main(["simulate", str(scen), "--controller", ctrl, "--out", str(out),
                       "--seed", str(seed)])
        assert rc == 0
        outs[tag] = out
    return outs


@pytest.fixture(scope="module")
def metrics(runs):
    return json.loads((runs["a"] / "metrics.json").read_text())


def test_artefacts_exist(runs):
    out = runs["a"]
    assert (out / "timeseries.csv").stat().st_size > 0
    assert (out / "metrics.json").stat().st_size > 0
    pngs = sorted((out / "plots").glob("*.png"))
    names = {p.name for p in pngs}
    assert {"tracking.png", "control_inputs.png", "fault_estimates_afttcs.png"} <= names
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 1000


def test_timeseries_columns(runs, p):
    header, cols = _read_csv(runs["a"] / "timeseries.csv")
    assert header[:5] == ["t_s", "ref_x", "ref_y", "ref_z", "ref_psi"]
    for kind in ("afttcs", "mrac"):
        expected = [f"{kind}.{c}" for c in STATE]
        expected += [f"{kind}.u{i}" for i in range(1, 5)]
        expected += [f"{kind}.pwm{i}_us" for i in range(1, 5)]
        expected += [f"{kind}.gamma{i}" for i in range(1, 5)]
        expected += [f"{kind}.gamma_hat{i}" for i in range(1, 5)]
        expected += [f"{kind}.thrust_margin"]
        assert set(expected) <= set(header)
    n = int(round(DURATION / p.dt_s))
    assert len(cols["t_s"]) == n
    np.testing.assert_allclose(cols["t_s"], np.arange(n) * p.dt_s, atol=1e-9)
    # true gamma switches at exactly the onset sample; mrac has no estimate (empty cells)
    k = int(round(FAULT["t_s"] / p.dt_s))
    for kind in ("afttcs", "mrac"):
        g = cols[f"{kind}.gamma2"]
        assert np.all(g[:k] == 0.0) and np.all(g[k:] == 0.3)
    assert np.all(np.isnan(cols["mrac.gamma_hat2"]))
    assert np.all(np.isfinite(cols["afttcs.gamma_hat2"]))
    # the FDD's hover thrust over the maximum: the nominal vehicle's (no payload here)
    assert np.all(np.isnan(cols["mrac.thrust_margin"]))
    np.testing.assert_allclose(cols["afttcs.thrust_margin"], p.hover_input / p.pwm_input_max,
                               atol=0.03)
    # PWM in microseconds within 1000..2000
    pwm = cols["afttcs.pwm1_us"]
    assert pwm.min() >= 1000.0 and pwm.max() <= 2000.0


def test_metrics_schema(metrics):
    assert metrics["scenario"] == "short" and metrics["seed"] == 0
    assert set(metrics["controllers"]) == {"afttcs", "mrac"}
    for kind, c in metrics["controllers"].items():
        assert CONTROLLER_KEYS <= set(c)
        assert set(c["rms_error_m"]) == {"x", "y", "z", "psi_rad"}
        assert isinstance(c["crashed"], bool)
        assert len(c["faults"]) == 1
        f = c["faults"][0]
        assert set(f) == FAULT_KEYS
        assert (f["t_s"], f["motor"], f["loe"]) == (3.0, 2, 0.3)
        assert set(f["estimate_abs_error"]) == {"after_2s", "after_5s", "max_after_2s"}
        assert set(f["peak_deviation_m"]) == {"x", "y", "z"}
        assert all(isinstance(v, float) for v in f["peak_deviation_m"].values())
    m = metrics["controllers"]["mrac"]
    assert m["faults"][0]["estimate_abs_error"] == {"after_2s": None, "after_5s": None,
                                                    "max_after_2s": None}
    assert m["faults"][0]["time_to_within_0p05_s"] is None
    assert m["faults"][0]["detection_delay_s"] is None
    assert m["false_alarm_max"] is None


def test_metrics_controller_keys_exactly_design(metrics):
    for c in metrics["controllers"].values():
        assert set(c) == CONTROLLER_KEYS


def test_metrics_values(metrics):
    a, m = metrics["controllers"]["afttcs"], metrics["controllers"]["mrac"]
    assert a["crashed"] is False
    fa = a["faults"][0]
    assert fa["estimate_abs_error"]["after_2s"] <= 0.05
    assert fa["estimate_abs_error"]["after_5s"] <= 0.05
    assert fa["time_to_within_0p05_s"] is not None and 0.0 <= fa["time_to_within_0p05_s"] <= 2.0
    assert 0.0 <= a["false_alarm_max"] < 0.1          # below the detection threshold
    # the fault's own effect: on mrac's most affected axis, afttcs deviates less
    dev_m = m["faults"][0]["peak_deviation_m"]
    axis = max(dev_m, key=dev_m.get)
    assert fa["peak_deviation_m"][axis] < dev_m[axis]


def test_metrics_match_timeseries(runs, metrics):
    """rms_error_m recomputed from timeseries.csv. The CSV keeps 6 significant digits (<= 5e-6
    relative per value, ~7e-6 m on z = 1.3 m): rel 1e-3 / abs 1e-5 covers that rounding only."""
    _, cols = _read_csv(runs["a"] / "timeseries.csv")
    for kind in ("afttcs", "mrac"):
        rms = metrics["controllers"][kind]["rms_error_m"]
        for axis, ref in (("x", "ref_x"), ("y", "ref_y"), ("z", "ref_z"), ("psi", "ref_psi")):
            val = np.sqrt(np.mean((cols[ref] - cols[f"{kind}.{axis}"]) ** 2))
            key = "psi_rad" if axis == "psi" else axis
            assert val == pytest.approx(rms[key], rel=1e-3, abs=1e-5)


def test_same_seed_is_deterministic(runs):
    assert (runs["a"] / "metrics.json").read_text() == (runs["b"] / "metrics.json").read_text()
    assert (runs["a"] / "timeseries.csv").read_text() == (runs["b"] / "timeseries.csv").read_text()


def test_different_seed_gives_different_noise(runs, metrics):
    other = json.loads((runs["c"] / "metrics.json").read_text())
    assert other["seed"] == 1
    assert set(other["controllers"]) == {"afttcs"}
    assert other["controllers"]["afttcs"]["rms_error_m"] != metrics["controllers"]["afttcs"]["rms_error_m"]
    _, c0 = _read_csv(runs["a"] / "timeseries.csv")
    _, c1 = _read_csv(runs["c"] / "timeseries.csv")
    # the first command already answers a (differently) noisy measurement
    assert c0["afttcs.u1"][0] != c1["afttcs.u1"][0]
    # the true initial state is the same: only the noise differs
    assert c0["afttcs.z"][0] == c1["afttcs.z"][0]


def test_false_alarm_ignores_steps_without_an_estimate():
    """Real-time MAVLink runs have no gamma-hat before the companion's first LOE frame."""
    import numpy as np
    from qafttc_mav.analysis.metrics import false_alarm_max
    from qafttc_mav.sim.runlog import RunLog
    t = np.arange(10) * 0.02
    gh = np.zeros((10, 4))
    gh[:3] = np.nan
    gh[5, 2] = 0.04
    run = RunLog("afttcs", t, np.zeros((10, 4)), np.zeros((10, 16)), np.zeros((10, 4)),
                 np.zeros((10, 4)), gh)
    assert false_alarm_max(run) == 0.04
