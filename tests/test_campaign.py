"""Fault-injection campaigns (issue 10): the file, the table, the engines, resume and faults.

Flights are in-process and short (the smoke campaign's hover cut with --limit), so that the
whole module takes well under a minute on 2 cores; Ray runs for real (a local ray.init()).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from qafttc_mav.campaign import results as R
from qafttc_mav.campaign.flights import COLUMNS, ResultKind, Task, run_task
from qafttc_mav.campaign.runner import CampaignError, LocalEngine, run_campaign
from qafttc_mav.campaign.spec import Case, load_campaign
from qafttc_mav.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "campaigns" / "smoke.yaml"
ENVELOPE = REPO / "configs" / "campaigns" / "envelope.yaml"


def write(tmp_path, text: str, name="c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


BASE = """name: t
scenario: hover
duration_s: 10.0
controllers: [afttcs, mrac]
sampling: grid
axes:
  motor: [1, [2, 4]]
  loe: [0.3]
  onset_s: [4.0]
  delta_a: [0.0]
  seed: [0, 1]
"""


# ------------------------------------------------------------------ the file
def test_shipped_campaigns_load():
    smoke, env = load_campaign(SMOKE), load_campaign(ENVELOPE)
    assert len(smoke.cases) == 16 <= 20
    assert len(env.cases) == 6 * 9 * 3 * 3 * 3
    assert {c.motors for c in env.cases} == {(1,), (2,), (3,), (4,), (1, 3), (2, 4)}
    assert {c.delta_a for c in env.cases} == {0.0, -0.2, -0.4}


def test_grid_expansion_and_case_ids(tmp_path):
    c = load_campaign(write(tmp_path, BASE))
    assert [(x.case_id, x.motors, x.seed) for x in c.cases] == [
        ("c00000", (1,), 0), ("c00001", (1,), 1), ("c00002", (2, 4), 0), ("c00003", (2, 4), 1)]
    f = c.flight(c.cases[2])
    assert [(x.t_s, x.motor, x.loe) for x in f.faults] == [(4.0, 2, 0.3), (4.0, 4, 0.3)]
    assert c.flight(c.cases[2], with_faults=False).faults == ()
    assert f.duration_s == 10.0


def test_random_sampling_is_reproducible(tmp_path):
    text = BASE.replace("sampling: grid", "sampling: random\ncases: 25\nseed: 7").replace(
        "loe: [0.3]", "loe: [0.05, 0.8]").replace("onset_s: [4.0]", "onset_s: [2.0, 6.0]")
    a, b = load_campaign(write(tmp_path, text)), load_campaign(write(tmp_path, text, "d.yaml"))
    assert a.cases == b.cases and len(a.cases) == 25
    assert all(0.05 <= x.loe <= 0.8 and 2.0 <= x.onset_s <= 6.0 for x in a.cases)
    assert len({x.loe for x in a.cases}) > 20


@pytest.mark.parametrize("change,key", [
    ("foo: 1\n", "foo"),
    ("", "axes.motor[0]"),
    ("", "axes.loe"),
    ("", "axes.onset_s"),
    ("", "controllers"),
    ("", "duration_s"),
])
def test_bad_campaign_files_name_the_key(tmp_path, change, key):
    text = BASE + change
    if key == "axes.motor[0]":
        text = text.replace("motor: [1, [2, 4]]", "motor: [5]")
    elif key == "axes.loe":
        text = text.replace("loe: [0.3]", "loe: [1.5]")
    elif key == "axes.onset_s":
        text = text.replace("onset_s: [4.0]", "onset_s: [12.0]")
    elif key == "controllers":
        text = text.replace("[afttcs, mrac]", "[afttcs, pid]")
    elif key == "duration_s":
        text = text.replace("duration_s: 10.0", "duration_s: 1e9")
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_campaign(path)
    assert key in str(exc.value) and str(path) in str(exc.value)


# ------------------------------------------------------------------ one task
def test_a_case_that_raises_is_an_error_row():
    task = Task(str(SMOKE), Case("c99999", (5,), 0.3, 1.0, 0.0, 0), "afttcs", (0.0, 0))
    kind, key, row = run_task(task)
    assert kind == ResultKind.ROW and key == "c99999:afttcs"
    assert "ValueError" in row["error"] and row["crashed"] is None
    assert set(row) == set(COLUMNS)


# ------------------------------------------------------------------ the table
def _table(out: Path):
    import pyarrow.parquet as pq
    return pq.read_table(out / "results.parquet")


@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("campaign")
    one = run_campaign(SMOKE, base / "w1", workers=1, limit=6)
    two = run_campaign(SMOKE, base / "w2", workers=2, limit=6)
    return base, one, two


def test_same_table_whatever_the_worker_count(smoke_runs):
    base, one, two = smoke_runs
    a, b = _table(base / "w1"), _table(base / "w2")
    assert a.num_rows == 12 and a.column_names == list(COLUMNS)
    assert a.equals(b)
    assert one["controllers"] == two["controllers"]


def test_results_readable_by_pandas_duckdb_and_polars(smoke_runs):
    base = smoke_runs[0]
    path = base / "w2" / "results.parquet"
    pd = pytest.importorskip("pandas")
    df = pd.read_parquet(path)
    assert len(df) == 12 and set(df["controller"]) == {"afttcs", "mrac"}
    assert not df["crashed"].any() and df["error"].isna().all()
    duckdb = pytest.importorskip("duckdb")
    (n,), = duckdb.sql(f"select count(*) from read_parquet('{path}') where controller = "
                       f"'afttcs' and isolated").fetchall()
    assert n == 6
    pl = pytest.importorskip("polars")
    q = pl.read_parquet(path).filter(pl.col("controller") == "afttcs")
    assert q.height == 6 and q["detection_delay_s"].max() < 0.5


def test_summary_plots_and_envelope_figures(smoke_runs):
    base, one, _ = smoke_runs
    s = json.loads((base / "w1" / "summary.json").read_text())
    a, m = s["controllers"]["afttcs"], s["controllers"]["mrac"]
    assert a["survival_rate"] == 1.0 and a["isolation_rate"] == 1.0
    assert 0 < a["detection_delay_s"]["p50"] <= a["detection_delay_s"]["p95"] < 0.5
    assert a["false_detections_per_flight_hour"] == 0.0 and a["worst_estimate_error"] < 0.1
    assert set(a["by_motor"]) == {"1", "2"} and set(a["by_loe"]) == {"0.2-0.3", "0.5-0.6"}
    assert m["isolation_rate"] is None and m["detection_delay_s"]["n"] == 0
    assert a["peak_deviation_ratio_vs_mrac"]["p50"] < 1.0
    plots = {p.name for p in (base / "w1" / "plots").iterdir()}
    assert {"envelope-afttcs.png", "envelope-mrac.png", "detection_delay.png",
            "peak_deviation_ratio.png"} <= plots


# ------------------------------------------------------------------ resume and faults
def test_resume_continues_without_duplicates(tmp_path):
    out = tmp_path / "r"
    run_campaign(SMOKE, out, workers=2, limit=2)
    assert len((out / "rows.jsonl").read_text().splitlines()) == 4
    s = run_campaign(SMOKE, out, workers=2, limit=4)
    assert s["run"]["flights_flown"] == 4          # only the new cases (their twins exist)
    assert len((out / "rows.jsonl").read_text().splitlines()) == 8
    assert _table(out).num_rows == 8


def test_a_fault_free_case_is_its_own_twin(tmp_path):
    """loe 0: no twin is flown for the case (it would be the same flight), its peak deviation
    is 0 against itself; a faulted case of the same key still gets its twin."""
    camp = write(tmp_path, BASE.replace("motor: [1, [2, 4]]", "motor: [1]")
                 .replace("loe: [0.3]", "loe: [0.0, 0.3]").replace("seed: [0, 1]", "seed: [0]")
                 .replace("duration_s: 10.0", "duration_s: 5.0"))
    out = tmp_path / "o"
    s = run_campaign(camp, out, workers=1)
    assert s["run"]["flights_flown"] == 4 + 2          # 2 cases x 2 controllers, 2 twins
    t = _table(out).to_pandas()
    free = t[t.loe == 0.0]
    assert len(free) == 2 and (free.peak_deviation_m == 0.0).all()
    assert (t[t.loe == 0.3].peak_deviation_m > 0.0).all()
    assert len(list((out / "twins").glob("*.npz"))) == 2
    only_free = write(tmp_path, camp.read_text().replace("loe: [0.0, 0.3]", "loe: [0.0]"),
                      "free.yaml")
    s = run_campaign(only_free, tmp_path / "f", workers=1)
    assert s["run"]["flights_flown"] == 2 and not list((tmp_path / "f" / "twins").glob("*"))


def test_a_changed_campaign_in_the_same_out_is_an_error(tmp_path):
    out = tmp_path / "r"
    path = write(tmp_path, BASE)
    run_campaign(path, out, workers=1, limit=1)
    path.write_text(BASE.replace("loe: [0.3]", "loe: [0.4]"))
    with pytest.raises(CampaignError, match=r"axes\.loe \(was \[0\.3\], now \[0\.4\]\)"):
        run_campaign(path, out, workers=1, limit=1)


def test_raising_and_killed_cases_are_recorded_and_the_campaign_goes_on(tmp_path, monkeypatch):
    monkeypatch.setenv("QAFTTC_CAMPAIGN_CHAOS", "raise:c00001,kill:c00002")
    out = tmp_path / "r"
    run_campaign(SMOKE, out, workers=2, limit=4)
    t = _table(out).to_pylist()
    errors = {(r["case_id"], r["controller"]): r["error"] for r in t if r["error"]}
    assert set(errors) == {("c00001", "afttcs"), ("c00001", "mrac"), ("c00002", "afttcs"),
                           ("c00002", "mrac")}
    assert "raised on purpose" in errors[("c00001", "afttcs")]
    assert "died" in errors[("c00002", "afttcs")]
    assert len([r for r in t if not r["error"]]) == 4


def test_local_engine_survives_a_dead_pool():
    eng = LocalEngine(2)
    try:
        tasks = [(Task(str(SMOKE), Case(f"c0000{i}", (1,), 0.3, 1.0, 0.0, 0), "mrac", (0.0, 0)),
                  None) for i in range(3)]
        got = sorted(key for _, (_, key, _) in eng.map(tasks))
        assert got == ["c00000:mrac", "c00001:mrac", "c00002:mrac"]
    finally:
        eng.close()


def _processes_with(arg: str, wait_s: float) -> list[int]:
    """The pids whose command line has ``arg``, once none is left or after ``wait_s``."""
    deadline = time.monotonic() + wait_s
    while True:
        pids = []
        for d in Path("/proc").iterdir():
            try:
                if d.name.isdigit() and arg in (d / "cmdline").read_bytes().decode(errors="replace"):
                    pids.append(int(d.name))
            except OSError:
                continue
        if not pids or time.monotonic() > deadline:
            return pids
        time.sleep(0.05)


def test_an_interrupt_keeps_finished_rows_stops_the_workers_and_a_rerun_completes(tmp_path):
    # smoke with 240 s flights (about 6 s for the 36 on 2 cores): its 14 s ones all finish in under
    # a second, before a SIGINT "halfway" could arrive
    slow = tmp_path / "slow.yaml"
    slow.write_text(SMOKE.read_text().replace("duration_s: 14.0", "duration_s: 240.0"))
    out = tmp_path / "r"
    cmd = [sys.executable, "-m", "qafttc_mav", "campaign", str(slow), "--out", str(out),
           "--workers", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rows = out / "rows.jsonl"
    deadline = time.monotonic() + 60
    while not (rows.exists() and len(rows.read_text().splitlines()) >= 4):
        assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=15)
    assert proc.returncode != 0 and "interrupted" in err
    # no worker flies on after the campaign exited (each held a 240 s flight, about 0.4 s
    # of work; before, they flew on through their queues with SIGTERM ignored)
    assert not _processes_with(str(slow), 1.0)
    kept = len(rows.read_text().splitlines())
    assert 4 <= kept < 32
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    lines = rows.read_text().splitlines()
    keys = [(json.loads(x)["case_id"], json.loads(x)["controller"]) for x in lines]
    assert len(keys) == len(set(keys)) == 32
    assert "afttcs" in res.stdout and "survival" in res.stdout


def test_ray_engine_gives_the_same_table(smoke_runs, tmp_path):
    pytest.importorskip("ray")
    base = smoke_runs[0]
    run_campaign(SMOKE, tmp_path / "ray", workers=2, engine="ray", limit=6)
    assert _table(tmp_path / "ray").equals(_table(base / "w1"))
    import ray
    ray.shutdown()


def test_mavlink_transport_rows_equal_the_in_process_ones(smoke_runs, tmp_path):
    """Each worker keeps a SITL + companion pair and resets it on the wire between flights
    (orchestration/pair.py); lockstep determinism makes the rows the in-process ones."""
    base = smoke_runs[0]
    s = run_campaign(SMOKE, tmp_path / "mav", workers=2, limit=2, transport="mavlink")
    mav = _table(tmp_path / "mav").to_pylist()
    ref = _table(base / "w1").to_pylist()[:4]
    assert [(r["case_id"], r["controller"]) for r in mav] == [(r["case_id"], r["controller"]) for r in ref]
    for a, b in zip(mav, ref):
        assert a["error"] is None, a["error"]
        for k in ("rms_x_m", "rms_y_m", "rms_z_m", "rms_psi_rad"):
            assert a[k] == pytest.approx(b[k], rel=1e-6), (a["case_id"], k)
        assert a["crashed"] == b["crashed"] and a["isolated"] == b["isolated"]
        if b["detection_delay_s"] is not None:
            assert a["detection_delay_s"] == pytest.approx(b["detection_delay_s"], abs=1e-9)
    assert s["run"]["transport"] == "mavlink"
    # the pools' workers stop their pairs when they exit: no SITL or companion is left behind
    deadline = time.monotonic() + 10.0
    while _pair_processes():
        assert time.monotonic() < deadline, f"pair processes left: {_pair_processes()}"
        time.sleep(0.2)


def _pair_processes() -> list[int]:
    """Running companions started as a campaign pair's (their --max-idle 120 marks them)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                cmd = open(f"/proc/{d}/cmdline", "rb").read().split(b"\0")
            except OSError:
                continue
            if b"companion" in cmd and b"--max-idle" in cmd and cmd[cmd.index(b"--max-idle") + 1] == b"120":
                out.append(int(d))
    return out


def test_cli_refuses_bad_options():
    res = subprocess.run([sys.executable, "-m", "qafttc_mav", "campaign", str(SMOKE),
                          "--workers", "0"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--workers" in res.stderr
    assert os.path.exists(SMOKE)


def test_progress_redraws_on_a_terminal_and_writes_lines_to_a_log():
    import io

    from qafttc_mav.campaign.runner import Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    log, tty = io.StringIO(), Tty()
    for stream in (log, tty):
        p = Progress(5, 0, stream)
        for _ in range(5):
            p.step()
        p.finish()
    # a log gets whole lines only (no carriage returns): the first and the last, 10 s apart at most
    assert "\r" not in log.getvalue() and log.getvalue().count("\n") == 2
    assert log.getvalue().splitlines()[-1].strip().startswith("[" + "#" * 30 + "] 5/5 flights")
    assert tty.getvalue().startswith("\r") and tty.getvalue().endswith("\n")


# ------------------------------------------------------------------ summary and plots (no flights)

LIMIT = 1.0 - 1.4 * 9.81 / 4 / 7.2          # configs/qballx4.yaml: hover thrust over F-bar


def _rows(estimates=True):
    """Synthetic rows of an envelope-like grid: the estimate error small (0.02-0.05) at LOE <=
    0.5, diverged (8-11) at 0.7, every flight at 0.8 crashed; afttcs deviates more than mrac
    for the pair 1+3 at LOE 0.5, delta A -0.4 only."""
    rows, k = [], 0
    for motor in ("1", "2", "1+3"):
        for loe in (0.1, 0.5, 0.7, 0.8):
            for onset in (14.0, 20.0, 8.0):
                for da in (0.0, -0.4):
                    cid = f"c{k:05d}"
                    k += 1
                    crashed = loe == 0.8
                    for c in ("afttcs", "mrac"):
                        r = {col: None for col in COLUMNS}
                        worse = c == "afttcs" and motor == "1+3" and loe == 0.5 and da == -0.4
                        r.update(case_id=cid, controller=c, motor=motor, loe=loe, onset_s=onset,
                                 delta_a=da, seed=0, crashed=crashed, flight_s=30.0,
                                 false_detections=0 if c == "afttcs" else None,
                                 peak_deviation_m=(1.3 if worse else 0.3) if c == "afttcs" else 1.0)
                        if c == "afttcs" and estimates:
                            r["worst_estimate_error_after_2s"] = (
                                9.0 + onset / 10 if loe == 0.7 else 0.02 + 0.03 * loe + onset / 1000)
                            r["detection_delay_s"] = 0.5 if loe == 0.1 else 0.1
                            r["isolated"] = True
                        rows.append(r)
    return rows


def _heat_axes(fig):
    return [ax for ax in fig.axes if ax.images and ax.get_xlabel()]


def test_axes_sort_as_numbers_and_motor_sets_single_first():
    assert sorted(["14.0", "20.0", "8.0"], key=R.axis_sort_key) == ["8.0", "14.0", "20.0"]
    assert sorted([14.0, 20.0, 8.0], key=R.axis_sort_key) == [8.0, 14.0, 20.0]
    assert sorted(["2+4", "1+3", "10", "2", "1"], key=R.axis_sort_key) == ["1", "2", "10", "1+3", "2+4"]


def test_yaw_balanced_limit_from_the_vehicle():
    from qafttc_mav.params import load_vehicle_config
    p = load_vehicle_config().vehicle
    assert R.yaw_balanced_loe_limit(p) == pytest.approx(LIMIT)
    assert 0.5 < R.nominal_loe_limit() < 0.55


def test_envelope_heat_maps_read_right(tmp_path):
    rows = _rows()
    fig = R.plot_envelope(tmp_path / "e.png", [r for r in rows if r["controller"] == "afttcs"],
                          "afttcs", LIMIT)
    axes = _heat_axes(fig)
    assert len(axes) == 4
    for ax in axes:
        assert ax.get_ylabel() == "LOE of the faulted motor"
        assert [t.get_text() for t in ax.get_yticklabels()] == ["0.1", "0.5", "0.7", "0.8"]
        assert ax.images[0].get_clim()[0] == 0.0
    assert axes[0].get_xlabel() == "faulted motor(s)"
    assert [t.get_text() for t in axes[0].get_xticklabels()] == ["1", "2", "1+3"]
    assert axes[1].get_xlabel() == "fault onset (s)"
    assert [t.get_text() for t in axes[1].get_xticklabels()] == ["8", "14", "20"]
    # the estimate error: the diverged LOE 0.7 cells above a scale clipped at the largest
    # yaw-balanced cell, and the colour bar says so; the crashed row is marked, not coloured
    est = axes[2]
    vmax = est.images[0].get_clim()[1]
    assert vmax == pytest.approx(0.02 + 0.03 * 0.5 + 0.02)
    labels = [a.get_ylabel() for a in fig.axes if not a.images]
    assert any("clipped at 0.055" in lab and "LOE <= 0.52" in lab for lab in labels), labels
    texts = [t.get_text() for t in est.texts]
    assert "all crashed" in texts and "11.0" in texts
    _assert_png_file(tmp_path / "e.png")


def test_a_controller_without_fdd_has_no_estimate_panels(tmp_path):
    rows = [r for r in _rows() if r["controller"] == "mrac"]
    fig = R.plot_envelope(tmp_path / "m.png", rows, "mrac", LIMIT)
    assert [ax.get_title() for ax in _heat_axes(fig)] == ["mrac: survival rate"] * 2


def test_close_values_get_enough_digits_on_a_scale_from_0(tmp_path):
    rows = [r for r in _rows() if r["controller"] == "afttcs" and r["loe"] <= 0.5]
    for r, v in zip(rows, np.linspace(0.0195, 0.0225, len(rows))):
        r["worst_estimate_error_after_2s"] = float(v)
    fig = R.plot_envelope(tmp_path / "s.png", rows, "afttcs", LIMIT)
    est = _heat_axes(fig)[2]
    assert est.images[0].get_clim() == pytest.approx((0.0, 0.0225))
    texts = [t.get_text() for t in est.texts]
    assert len(set(texts)) == len(texts) > 1, texts      # no two cells read the same


def test_detection_delay_by_loe_and_ratio_scatter_by_motor_and_delta_a(tmp_path):
    rows = _rows()
    fig = R.plot_detection_delay(tmp_path / "d.png", rows, ("afttcs", "mrac"))
    ax, = fig.axes
    leg = [t.get_text() for t in ax.get_legend().get_texts()]
    assert [x.split(" (")[0] for x in leg] == ["LOE 0.1", "LOE 0.5", "LOE 0.7", "LOE 0.8"]
    fig = R.plot_peak_ratio(tmp_path / "r.png", rows, "afttcs", LIMIT)
    ax = fig.axes[0]
    colors = {tuple(np.round(c.get_facecolor()[0], 3)) for c in ax.collections}
    assert len(colors) == 3                           # one colour per motor set
    legends = [c for c in ax.get_children() if type(c).__name__ == "Legend"]
    entries = [t.get_text() for lg in legends for t in lg.get_texts()]
    assert entries == ["motor 1", "motor 2", "motor 1+3", "delta A -0.4", "delta A 0"]
    assert any("3 of them yaw balanced (LOE <= 0.52" in t.get_text() for t in ax.texts)
    _assert_png_file(tmp_path / "r.png")


def test_summary_split_by_regime_rounded_with_the_cases_above_1(tmp_path):
    from types import SimpleNamespace
    camp = SimpleNamespace(name="t", spec={"scenario": "hover"}, controllers=("afttcs", "mrac"))
    rows = _rows()
    for r in rows:
        if r["detection_delay_s"] is not None:
            r["detection_delay_s"] = 0.1 + 0.05000000000000002
    s = R.write_results(tmp_path, camp, rows, {"wall_s": 1.23456789})
    text = (tmp_path / "summary.json").read_text()
    assert "0.15000000000000002" not in text and "1.23456789" not in text
    assert json.loads(text) == s and s["run"]["wall_s"] == 1.235
    assert s["yaw_balanced_loe_limit"] == 0.5231
    a = s["controllers"]["afttcs"]
    bal, beyond = a["by_regime"][R.YAW_BALANCED], a["by_regime"][R.BEYOND]
    assert s["yaw_balanced_per_case"] is False
    assert bal["flights"] == 36 and beyond["flights"] == 36
    assert bal["survival_rate"] == 1.0 and beyond["survival_rate"] == 0.5
    assert bal["worst_estimate_error"] == pytest.approx(0.055) and beyond["worst_estimate_error"] > 9
    assert bal["detection_delay_s"]["p50"] == 0.15
    above = a["peak_deviation_ratio_above_1"]
    assert len(above) == 3 and {(c["motor"], c["loe"], c["delta_a"]) for c in above} == {("1+3", 0.5, -0.4)}
    assert above[0]["ratio"] == 1.3
    out = R.format_summary(s)
    assert "LOE <= 0.52 (yaw balanced" in out and "LOE > 0.52 (beyond yaw balance" in out
    assert out.index("LOE <= 0.52") < out.index("LOE > 0.52") < out.index("all flights")
    assert "motor 1+3 LOE 0.5 delta A -0.4: 3 cases, up to 1.30x" in out
    assert {p.name for p in (tmp_path / "plots").iterdir()} == {
        "envelope-afttcs.png", "envelope-mrac.png", "detection_delay.png", "peak_deviation_ratio.png"}


def _assert_png_file(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_the_regime_follows_a_case_s_mass_and_thrust_gain():
    heavy = {"loe": 0.3, "mass_scale": 1.3, "thrust_gain_scale": 0.8}
    assert R.case_limit(heavy, LIMIT) == pytest.approx(1 - 1.4 * 1.3 * 9.81 / 4 / (7.2 * 0.8))
    assert R.row_regime(heavy, LIMIT) == R.BEYOND
    assert R.row_regime({"loe": 0.3, "mass_scale": 1.0, "thrust_gain_scale": 1.0}, LIMIT) == R.YAW_BALANCED
    assert R.row_regime({"loe": 0.5}, LIMIT) == R.YAW_BALANCED        # no scales: nominal


def test_heat_maps_follow_the_axes_a_campaign_varies():
    env = _rows()
    assert R.heat_axes(env) == ("loe", ("motor", "onset_s"))
    unc = [dict(r, loe=0.0, motor="1", onset_s=10.0, mass_scale=m, thrust_gain_scale=g)
           for r, (m, g) in zip(env, [(0.8, 1.0), (1.3, 1.2)] * len(env))]
    assert R.heat_axes(unc) == ("delta_a", ("mass_scale", "thrust_gain_scale"))
