"""The "honest metrics" of docs/metrics.md on hand-built RunLogs with known
answers, the --seeds summary, the Recorder's FDD events, and ``simulate --seeds`` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from conftest import scenario_dict, write_yaml
from qafttc_mav import cli
from qafttc_mav.events import FddEvent
from qafttc_mav.analysis.metrics import (controller_metrics, detection_delay, false_detections,
                                         fault_metrics, format_table, max_overshoot,
                                         seed_summary, seeds_metrics, summarize_leaf)
from qafttc_mav.orchestration.recorder import Recorder
from qafttc_mav.sim.runlog import RunLog
from qafttc_mav.statevec import IX, IY, IZ

DT = 0.1


def make_run(duration=10.0, onsets=(), detections=(), estimates=True, controller="afttcs"):
    """A RunLog sampled every DT: reference and state all zero, gamma following ``onsets``,
    gamma-hat equal to gamma (exact estimates) unless ``estimates`` is False (all NaN)."""
    n = int(round(duration / DT))
    t = np.arange(n) * DT
    gamma = np.zeros((n, 4))
    for t0, motor, loe in sorted(onsets):
        gamma[t >= t0 - 1e-9, motor - 1] = loe
    gh = gamma.copy() if estimates else np.full((n, 4), np.nan)
    return RunLog(controller, t, np.zeros((n, 4)), np.zeros((n, 16)), np.zeros((n, 4)), gamma,
                  gh, fault_onsets=list(onsets), detections=[FddEvent(*d) for d in detections])


def k_of(t):
    return int(round(t / DT))


# ------------------------------------------------------------------ max_after_2s
def test_max_after_2s_is_the_worst_error_over_the_window():
    onsets = [(1.0, 2, 0.3), (5.0, 1, 0.2), (6.0, 2, 0.0)]
    run = make_run(onsets=onsets)
    m = 1
    run.gamma_hat[k_of(2.5), m] += 0.40      # before onset + 2 s: not counted
    run.gamma_hat[k_of(3.0), m] += 0.02      # first sample counted
    run.gamma_hat[k_of(4.0), m] -= 0.07      # the worst in the window (|-0.07|)
    run.gamma_hat[k_of(5.5), 0] += 0.30      # another motor: not this fault's error
    run.gamma_hat[k_of(6.5), m] += 0.50      # after motor 2's next event: the next fault's
    f = fault_metrics(run, None, onsets[0], onsets)
    assert f["estimate_abs_error"]["max_after_2s"] == pytest.approx(0.07)
    # the one-sample figures stay what they were
    assert f["estimate_abs_error"]["after_2s"] == pytest.approx(0.02)
    # the repair at 6 s: window 8 s .. end, exact there (the 0.5 at 6.5 s is before 8 s)
    f2 = fault_metrics(run, None, onsets[2], onsets)
    assert f2["estimate_abs_error"]["max_after_2s"] == pytest.approx(0.0)
    run.gamma_hat[-1, m] = 0.11
    f2 = fault_metrics(run, None, onsets[2], onsets)
    assert f2["estimate_abs_error"]["max_after_2s"] == pytest.approx(0.11)


def test_max_after_2s_null_when_the_window_ends_before_2s():
    onsets = [(1.0, 2, 0.3), (2.5, 2, 0.4)]           # next event on the motor 1.5 s later
    run = make_run(duration=10.0, onsets=onsets)
    assert fault_metrics(run, None, onsets[0], onsets)["estimate_abs_error"]["max_after_2s"] is None
    late = [(9.0, 3, 0.2)]                              # the run ends 1 s after onset
    run = make_run(duration=10.0, onsets=late)
    assert fault_metrics(run, None, late[0], late)["estimate_abs_error"]["max_after_2s"] is None


def test_max_after_2s_skips_steps_without_an_estimate():
    onsets = [(1.0, 2, 0.3)]
    run = make_run(onsets=onsets)
    run.gamma_hat[k_of(4.0):k_of(5.0), 1] = np.nan
    run.gamma_hat[k_of(6.0), 1] += 0.03
    assert fault_metrics(run, None, onsets[0], onsets)["estimate_abs_error"]["max_after_2s"] == \
        pytest.approx(0.03)


# ------------------------------------------------------------------ detection_delay_s
def test_detection_delay_first_detect_of_that_motor_at_or_after_onset():
    onsets = [(2.0, 3, 0.25)]
    dets = [(1.5, 3, "detect"), (1.8, 3, "clear"),     # before onset: not this fault's
            (2.1, 1, "detect"),                         # another motor
            (2.3, 3, "clear"),                          # not a detection
            (2.4, 3, "detect"), (3.0, 3, "detect")]
    run = make_run(onsets=onsets, detections=dets)
    assert detection_delay(run, onsets[0], onsets) == pytest.approx(0.4)
    assert fault_metrics(run, None, onsets[0], onsets)["detection_delay_s"] == pytest.approx(0.4)


def test_detection_at_the_onset_step_is_zero_delay():
    onsets = [(2.0, 3, 0.25)]
    run = make_run(onsets=onsets, detections=[(2.0, 3, "detect")])
    assert fault_metrics(run, None, onsets[0], onsets)["detection_delay_s"] == 0.0


def test_no_detection_is_null():
    onsets = [(2.0, 3, 0.25)]
    run = make_run(onsets=onsets, detections=[(2.5, 2, "detect")])
    assert fault_metrics(run, None, onsets[0], onsets)["detection_delay_s"] is None


def test_detection_belongs_to_the_fault_event_it_follows():
    """A detect after the motor's next fault event is that event's, not the earlier one's; a
    repair (loe 0) is "detected" by the FDD's clear event."""
    onsets = [(2.0, 1, 0.02), (5.0, 1, 0.3), (8.0, 1, 0.0)]
    dets = [(5.2, 1, "detect"), (8.3, 1, "clear")]
    run = make_run(onsets=onsets, detections=dets)
    delays = [fault_metrics(run, None, o, onsets)["detection_delay_s"] for o in onsets]
    assert delays[0] is None
    assert delays == [None, pytest.approx(0.2), pytest.approx(0.3)]


# ------------------------------------------------------------------ false_detections
def test_false_detections_count_detects_on_healthy_motors():
    onsets = [(2.0, 1, 0.3), (6.0, 1, 0.0)]
    dets = [(1.0, 2, "detect"),     # motor 2 never faulty: false
            (1.9, 1, "detect"),     # motor 1 one step before its fault: false
            (2.0, 1, "detect"),     # at the onset step, gamma is already 0.3: true detection
            (4.0, 1, "detect"),     # faulty: true
            (6.5, 1, "clear"),      # clears are not detections
            (7.0, 1, "detect"),     # after the repair, gamma 0: false
            (3.0, 4, "clear")]
    run = make_run(onsets=onsets, detections=dets)
    assert false_detections(run) == 3
    assert controller_metrics(run, None)["false_detections"] == 3
    assert false_detections(make_run(onsets=onsets)) == 0


def test_controller_without_estimates_reports_null_estimate_figures():
    onsets = [(2.0, 1, 0.3)]
    run = make_run(onsets=onsets, estimates=False, controller="mrac")
    c = controller_metrics(run, None)
    f = c["faults"][0]
    assert f["estimate_abs_error"] == {"after_2s": None, "after_5s": None, "max_after_2s": None}
    assert f["detection_delay_s"] is None and f["time_to_within_0p05_s"] is None
    assert c["false_alarm_max"] is None and c["false_detections"] is None
    assert c["max_overshoot_m"] == {"x": 0.0, "y": 0.0, "z": 0.0}


def test_estimates_of_any_controller_are_used():
    """Not only "afttcs": an ablation kind with estimates gets every estimate figure."""
    onsets = [(2.0, 1, 0.3)]
    run = make_run(onsets=onsets, detections=[(2.2, 1, "detect")],
                   controller="afttcs-no-compensation")
    f = controller_metrics(run, None)["faults"][0]
    assert f["estimate_abs_error"]["max_after_2s"] == 0.0
    assert f["detection_delay_s"] == pytest.approx(0.2)


# ------------------------------------------------------------------ max_overshoot_m
def _overshoot_run():
    n = 100                                   # 10 s at DT
    run = make_run(duration=n * DT)
    r, x = run.r, run.x
    # z: initial reference 1.0 (no step, although the state starts at 0.8), step up to 1.5 at 2 s;
    # the state rises to 1.62 at 3 s and settles at 1.5
    r[:, 2] = 1.0
    x[:, IZ] = 0.8
    r[k_of(2.0):, 2] = 1.5
    x[k_of(2.0):, IZ] = np.interp(np.arange(k_of(2.0), n) * DT, [2.0, 3.0, 4.0], [1.0, 1.62, 1.5])
    # x: step down 0 -> -1 at 1 s; the state goes to -1.25 at 2 s, back to -1
    r[k_of(1.0):, 0] = -1.0
    x[k_of(1.0):, IX] = np.interp(np.arange(k_of(1.0), n) * DT, [1.0, 2.0, 3.0], [0.0, -1.25, -1.0])
    # y: step 0 -> 1 at 1 s, then 1 -> 0.5 at 2 s before the state reached 1 (0.8);
    # after the second step it rises on to 1.05 (the wrong side of 0.5, and past step 1's
    # window), then falls to 0.4 (0.1 beyond 0.5) and settles at 0.5
    r[k_of(1.0):, 1] = 1.0
    r[k_of(2.0):, 1] = 0.5
    x[:, IY] = np.interp(np.arange(n) * DT, [0.0, 1.0, 2.0, 2.5, 4.0, 5.0],
                         [0.0, 0.0, 0.8, 1.05, 0.4, 0.5])
    return run


def test_max_overshoot_closed_form():
    run = _overshoot_run()
    ov = max_overshoot(run)
    assert ov["z"] == pytest.approx(0.12)          # positive step
    assert ov["x"] == pytest.approx(0.25)          # negative step: excursion below the target
    assert ov["y"] == pytest.approx(0.10)          # only the second step overshot


def test_max_overshoot_zero_without_a_step_or_without_passing_the_target():
    run = make_run()
    run.x[:, IX] = 0.3                              # off the (constant) reference: no step
    run.r[k_of(4.0):, 1] = 2.0                      # a step on y never reached
    run.x[:, IY] = np.linspace(0.0, 1.9, len(run.t))
    assert max_overshoot(run) == {"x": 0.0, "y": 0.0, "z": 0.0}


def test_overshoot_is_measured_from_the_step_even_when_already_past_the_target():
    """A step towards a target the vehicle is already beyond, in the step's direction, counts
    the whole excursion (it is beyond the new target)."""
    run = make_run()
    run.r[k_of(1.0):, 2] = 1.0                      # 0 -> 1 at 1 s: overshoot to 1.3
    run.r[k_of(3.0):, 2] = 1.1                      # 1 -> 1.1 at 3 s while at 1.3
    run.x[:, IZ] = np.interp(run.t, [0.0, 1.0, 2.0, 3.0, 4.0], [0.0, 0.0, 1.3, 1.3, 1.1])
    assert max_overshoot(run)["z"] == pytest.approx(0.3)
    run.r[k_of(1.5):, 2] = 1.1                      # the second step at 1.5 s (at 0.52 m)
    assert max_overshoot(run)["z"] == pytest.approx(0.2)


# ------------------------------------------------------------------ summary over seeds
def test_summarize_leaf():
    s = summarize_leaf([0.1, 0.3, 0.2])
    assert s["mean"] == pytest.approx(0.2) and s["worst"] == pytest.approx(0.3)
    assert s["std"] == pytest.approx(0.1)          # sample standard deviation (ddof 1)
    assert (s["n"], s["nulls"]) == (3, 0)
    never = summarize_leaf([0.1, None, 0.3])       # a seed never detected
    assert never["worst"] is None and never["nulls"] == 1 and never["n"] == 2
    assert never["mean"] == pytest.approx(0.2)
    assert summarize_leaf([None, None]) == {"mean": None, "std": None, "worst": None, "n": 0,
                                            "nulls": 2}
    assert summarize_leaf([0.4]) == {"mean": 0.4, "std": None, "worst": 0.4, "n": 1, "nulls": 0}
    counts = summarize_leaf([0, 2, 1])
    assert counts["worst"] == 2 and isinstance(counts["worst"], int)
    assert summarize_leaf([False, True, False]) == {"count": 1, "any": True, "n": 3}
    assert summarize_leaf([False, False]) == {"count": 0, "any": False, "n": 2}


def test_seed_summary_tree():
    onsets = [(2.0, 1, 0.3)]
    a = make_run(onsets=onsets, detections=[(2.2, 1, "detect"), (3.0, 2, "detect")])
    b = make_run(onsets=onsets)                           # never detected
    b.crashed = True
    per_seed = [{"scenario": "s", "seed": seed,
                 "controllers": {"afttcs": controller_metrics(r, None)}}
                for seed, r in ((5, a), (6, b))]
    m = seeds_metrics("s", per_seed)
    assert set(m) == {"scenario", "seeds", "per_seed", "summary"}
    assert m["seeds"] == [5, 6] and m["per_seed"] == per_seed
    s = seed_summary(per_seed)["afttcs"]
    assert set(s) == set(per_seed[0]["controllers"]["afttcs"])
    assert s["crashed"] == {"count": 1, "any": True, "n": 2}
    assert s["false_detections"]["worst"] == 1 and s["false_detections"]["mean"] == 0.5
    f = s["faults"][0]
    assert (f["t_s"], f["motor"], f["loe"]) == (2.0, 1, 0.3)
    assert f["detection_delay_s"]["worst"] is None and f["detection_delay_s"]["nulls"] == 1
    assert f["detection_delay_s"]["mean"] == pytest.approx(0.2)
    assert f["peak_deviation_m"]["x"] == {"mean": None, "std": None, "worst": None, "n": 0,
                                          "nulls": 2}
    assert set(s["max_overshoot_m"]) == {"x", "y", "z"}
    table = format_table(m)
    assert "seeds 5..6 (2)" in table and "1/2" in table and "1 null" in table
    assert "worst" in table and "detection delay (s)" in table


def test_single_seed_table_shows_the_new_figures():
    onsets = [(2.0, 1, 0.3)]
    m = {"scenario": "s", "seed": 0,
         "controllers": {"afttcs": controller_metrics(make_run(onsets=onsets), None)}}
    table = format_table(m)
    for label in ("false detections", "max overshoot z (m)", "worst estimate error after 2 s",
                  "detection delay (s)", "rms error psi (rad)"):
        assert label in table
    # the RBFNN's fit: shown when a controller has one, not as a row of "-" (MAVLink runs)
    assert m["controllers"]["afttcs"]["uncertainty_fit_ratio"] is None
    assert "RBFNN fit" not in table
    m["controllers"]["afttcs"]["uncertainty_fit_ratio"] = 0.05
    assert "RBFNN fit" in format_table(m)


# ------------------------------------------------------------------ Recorder (MAVLink runs)
def _statustext(text):
    return mavlink2.MAVLink_statustext_message(mavlink2.MAV_SEVERITY_WARNING, text.encode())


def _loe(ms, i, v):
    return mavlink2.MAVLink_named_value_float_message(ms, f"LOE{i}".encode(), v)


def _named(ms, name, v):
    return mavlink2.MAVLink_named_value_float_message(ms, name.encode(), v)


def test_recorder_rebuilds_fdd_events_and_estimates():
    dt = 0.02
    rec = Recorder(100, dt, 0.05)
    rec.add(_statustext("FAULT m1 LOE 0.250 t=0.500"))
    for ms, name, v in ((560, "FDD_M1", 0.25),
                        (560, "FDD_M1", 0.25),          # a repeated frame: kept once
                        (1200, "FDD_M3", 0.12),
                        (1500, "FDD_M3", -1.0),         # cleared
                        (1600, "FDD_M2", float("nan")),  # not an event: dropped
                        (1700, "FDD_M2", 7.0),          # no loss: dropped
                        (1800, "FDD_M9", 0.3)):         # no such motor: not an event
        rec.add(_named(ms, name, v))
    for text in ("FDD: motor 2 LOE 0.30",               # the texts are for people, not data
                 "something else t=1.000"):
        rec.add(_statustext(text))
    rec.add(_loe(40, 1, 0.2))
    sc = _scenario_stub()
    run = rec.runlog(sc, "mrac")                          # any kind: estimates when sent
    assert [d[:3] for d in run.detections] == [(28 * dt, 1, "detect"), (60 * dt, 3, "detect"),
                              (75 * dt, 3, "clear")]
    assert run.detections[0].gamma_hat == pytest.approx(0.25)
    assert run.gamma_hat[40, 0] == pytest.approx(0.2) and run.gamma_hat[99, 0] == pytest.approx(0.2)
    empty = Recorder(100, dt, 0.05).runlog(sc, "afttcs")  # no LOEi received: no estimate
    assert np.all(np.isnan(empty.gamma_hat)) and empty.detections == []


def _scenario_stub():
    class Stub:
        @staticmethod
        def reference_at(t):
            return np.array([0.0, 0.0, 1.0, 0.0])
    return Stub()


# ------------------------------------------------------------------ the CLI
def test_controller_choices_follow_controller_kinds():
    from qafttc_mav.afttcs.controller import CONTROLLER_KINDS
    sets = cli.options.controller_sets()
    assert set(sets) == set(CONTROLLER_KINDS) | {"both", "ablation"}
    assert sets["both"] == ("afttcs", "mrac") and sets["ablation"] == tuple(CONTROLLER_KINDS)
    ap = cli.build_parser()
    for name in sets:
        assert ap.parse_args(["simulate", "hover", "--controller", name]).controller == name
        assert ap.parse_args(["run", "hover", "--controller", name]).controller == name
    with pytest.raises(SystemExit):
        ap.parse_args(["simulate", "hover", "--controller", "nope"])
    with pytest.raises(SystemExit):
        ap.parse_args(["simulate", "hover", "--seeds", "0"])


def test_simulate_hover_two_seeds(tmp_path):
    out = tmp_path / "hover"
    assert cli.main(["simulate", "hover", "--seeds", "2", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert set(m) == {"scenario", "seeds", "per_seed", "summary"}
    assert m["scenario"] == "hover" and m["seeds"] == [0, 1]
    assert [s["seed"] for s in m["per_seed"]] == [0, 1]
    for s in (0, 1):
        d = out / f"seed-{s}"
        assert json.loads((d / "metrics.json").read_text()) == m["per_seed"][s]
        assert (d / "timeseries.csv").stat().st_size > 0 and list((d / "plots").glob("*.png"))
    assert set(m["summary"]) == {"afttcs", "mrac"}
    leaf = {"mean", "std", "worst", "n", "nulls"}
    for kind, s in m["summary"].items():
        assert set(s) == {"rms_error_m", "crashed", "faults", "false_alarm_max",
                          "false_detections", "max_overshoot_m", "final_error_m",
                          "thrust_margin", "gamma_hat_min", "gamma_hat_max",
                          "uncertainty_fit_ratio", "reconfigured_at_s"}
        assert set(s["final_error_m"]) == leaf and s["final_error_m"]["n"] == 2
        assert all(set(v) == leaf for v in s["rms_error_m"].values())
        assert set(s["crashed"]) == {"count", "any", "n"} and s["crashed"]["n"] == 2
        assert set(s["false_detections"]) == leaf and set(s["false_alarm_max"]) == leaf
        assert all(set(v) == leaf for v in s["max_overshoot_m"].values())
        assert len(s["faults"]) == 1
        f = s["faults"][0]
        assert (f["t_s"], f["motor"], f["loe"]) == (6.0, 2, 0.3)
        assert set(f) == {"t_s", "motor", "loe", "estimate_abs_error", "time_to_within_0p05_s",
                          "detection_delay_s", "peak_deviation_m"}
        assert set(f["estimate_abs_error"]) == {"after_2s", "after_5s", "max_after_2s"}
        assert all(set(v) == leaf for v in f["estimate_abs_error"].values())
        for axis, v in s["rms_error_m"].items():
            vals = [p["controllers"][kind]["rms_error_m"][axis] for p in m["per_seed"]]
            assert v["mean"] == pytest.approx(np.mean(vals)) and v["worst"] == max(vals)
            assert v["std"] == pytest.approx(np.std(vals, ddof=1))


def test_simulate_jobs_equal_serial(tmp_path):
    scen = write_yaml(tmp_path / "tiny.yaml", scenario_dict(
        duration_s=2.0, name="tiny", steps=[{"t_s": 0.5, "z": 1.2}],
        faults=[{"t_s": 1.0, "motor": 1, "loe": 0.3}]))
    outs = []
    for jobs in ("1", "2"):
        out = tmp_path / f"j{jobs}"
        assert cli.main(["simulate", str(scen), "--controller", "afttcs", "--seeds", "2",
                         "--jobs", jobs, "--out", str(out)]) == 0
        outs.append(out)
    assert (outs[0] / "metrics.json").read_text() == (outs[1] / "metrics.json").read_text()
    for s in (0, 1):
        assert ((outs[0] / f"seed-{s}" / "timeseries.csv").read_text() ==
                (outs[1] / f"seed-{s}" / "timeseries.csv").read_text())


def test_lockstep_run_gives_the_same_detections_as_simulate(tmp_path, vcfg, ccfg):
    """Over MAVLink the companion sends every FDD event as a NAMED_VALUE_FLOAT at its step's
    time: the Recorder rebuilds exactly simulate's detection events (the loss as float32), and
    so the same detection metrics."""
    from qafttc_mav.orchestration.driver import fly
    from qafttc_mav.scenario import load_scenario
    from qafttc_mav.sim.simulate import simulate_run
    path = write_yaml(tmp_path / "fdd.yaml", scenario_dict(
        duration_s=4.0, name="fdd", steps=[{"t_s": 0.5, "z": 1.2}],
        faults=[{"t_s": 1.5, "motor": 1, "loe": 0.3}]))
    sc = load_scenario(path)
    ref = simulate_run(sc, vcfg, ccfg, "afttcs")
    run = fly(sc, path, "afttcs")
    assert any(d[1:3] == (1, "detect") for d in ref.detections), ref.detections
    assert [d[:3] for d in run.detections] == [d[:3] for d in ref.detections]
    for a, b in zip(run.detections, ref.detections):     # the wire's value is a float32
        assert (a.gamma_hat is None) == (b.gamma_hat is None)
        assert a.gamma_hat is None or abs(a.gamma_hat - b.gamma_hat) <= 1e-6
    got, want = controller_metrics(run, None), controller_metrics(ref, None)
    assert got["false_detections"] == want["false_detections"]
    assert got["faults"][0]["detection_delay_s"] == want["faults"][0]["detection_delay_s"]


def test_a_payload_is_announced_once_as_a_thrust_deficit_over_mavlink_as_in_simulate(tmp_path,
                                                                                   vcfg, ccfg):
    """A 30 % heavier vehicle: no motor detected, one "thrust" event (the NOTICE "FDD: thrust
    low, hover at N% of max"), rebuilt from the wire at simulate's step; the companion's
    THR_MARGIN gives the record's thrust margin, the truth's within 2 %."""
    from qafttc_mav.orchestration.driver import fly
    from qafttc_mav.scenario import load_scenario
    from qafttc_mav.sim.simulate import simulate_run
    data = scenario_dict(duration_s=5.0, name="payload", steps=[{"t_s": 0.5, "z": 1.2}])
    data["uncertainty"] = {"mass_scale": 1.3}
    path = write_yaml(tmp_path / "payload.yaml", data)
    sc = load_scenario(path)
    ref = simulate_run(sc, vcfg, ccfg, "afttcs")
    run = fly(sc, path, "afttcs")
    assert [d[1:3] for d in ref.detections] == [(0, "thrust")], ref.detections
    assert [d[:3] for d in run.detections] == [d[:3] for d in ref.detections]
    assert abs(run.detections[0].gamma_hat - ref.detections[0].gamma_hat) <= 1e-6
    truth = 1.3 * vcfg.vehicle.hover_input / vcfg.vehicle.pwm_input_max
    for r in (ref, run):
        assert controller_metrics(r, None)["thrust_margin"] == pytest.approx(truth, rel=0.02)
        assert controller_metrics(r, None)["false_detections"] == 0


def test_final_error_is_the_mean_distance_over_the_last_two_seconds():
    run = make_run(10.0)
    run.x[:, IZ] = 5.0                               # before the last 2 s: does not count
    run.x[k_of(8.0):, IZ] = 0.3
    run.x[k_of(8.0):, IX] = 0.4                      # |(0.4, 0, 0.3)| = 0.5
    run.x[-1, IY] = 1.2                              # one sample at 1.3: the mean moves by 0.8/20
    assert controller_metrics(run, None)["final_error_m"] == pytest.approx(0.5 + 0.8 / 20)


def test_thrust_margin_and_the_estimate_range_after_take_off():
    """thrust_margin: the FDD's hover thrust over the maximum, mean of the last 2 s;
    gamma_hat_min / max: over all motors from the first step above AIRBORNE_M (the estimate on
    the ground before take-off does not count); the seed summary's worst of the minimum is the
    lowest seed."""
    run = make_run(duration=10.0, onsets=[(5.0, 2, 0.3)])
    run.x[:, IZ] = np.where(run.t >= 1.0, 1.0, 0.0)
    run.gamma_hat[:10, 0] = -0.4                         # on the ground: not counted
    run.gamma_hat[60, 3] = 0.07
    run.thrust_margin = np.linspace(0.5, 0.7, len(run.t))
    m = controller_metrics(run, None)
    assert m["thrust_margin"] == pytest.approx(np.mean(run.thrust_margin[-20:]))
    assert (m["gamma_hat_min"], m["gamma_hat_max"]) == (0.0, 0.3)
    none = controller_metrics(make_run(estimates=False, controller="mrac"), None)
    assert none["thrust_margin"] is None and none["gamma_hat_min"] is None
    s = seed_summary([{"controllers": {"a": {"gamma_hat_min": v, "gamma_hat_max": v}}}
                      for v in (0.1, -0.2, 0.05)])["a"]
    assert s["gamma_hat_min"]["worst"] == -0.2 and s["gamma_hat_max"]["worst"] == 0.1
