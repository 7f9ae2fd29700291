"""Issue 9 item 4, end to end: SIGTERM/SIGINT stop every command within 1 s whatever its speed,
and a ``run`` that fails says why (from the failing child's log) and leaves its directory
marked partial (status.json)."""

from __future__ import annotations

import functools
import json
import signal
import subprocess
import time

import pytest

from e2e_helpers import (PY, MavClient, ProcessGroup, proc_alive, proc_children,
                         start_companion, start_sitl, wait_for, wait_sitl_heartbeat, write_scenario)
from qafttc_mav import cli

# run after the parallel part of the suite, alone (every command stops within 1 s): README, "Quick start"
pytestmark = pytest.mark.alone

STOP_WITHIN_S = 1.0


def _stop_time(proc, sig=signal.SIGTERM, limit: float = 10.0) -> float:
    t0 = time.monotonic()
    proc.send_signal(sig)
    try:
        proc.wait(limit)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return float("inf")
    return time.monotonic() - t0


def _wait_for_line(proc, text: str, timeout: float = 30.0) -> None:
    """Read the process's stderr until a line contains ``text``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            raise AssertionError(f"exited ({proc.wait()}) before printing {text!r}")
        if text in line:
            return
    raise AssertionError(f"no {text!r} within {timeout:g} s")


@pytest.fixture
def procs():
    g = ProcessGroup()
    yield g
    g.stop()


def test_companion_stops_within_1s(procs):
    veh = MavClient(sysid=1, compid=1)
    try:
        c = start_companion(procs, veh.port)
        veh.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191, 20.0,
                 "the companion's HEARTBEAT")
        time.sleep(1.0)
        dt = _stop_time(c.proc)
        assert c.proc.returncode == 0
        assert dt <= STOP_WITHIN_S, f"companion took {dt:.2f} s to stop"
    finally:
        veh.close()


# DEPENDS ON sitl.py (the other engineer's change, not this one): at --speed 0.01 a real-time
# period is 2 s of wall time, and the real-time loop used to sleep through it (exit after up to
# 2 s); it now polls at most 0.2 s at a time. Without that cap this test fails about half the time.
def test_sitl_at_speed_0_01_stops_within_1s(procs):
    gcs = MavClient()
    try:
        s = start_sitl(procs, gcs.port, args=("--speed", "0.01"), start=None)
        wait_sitl_heartbeat(gcs, s.proc)
        time.sleep(1.0)
        dt = _stop_time(s.proc)
        assert s.proc.returncode == 0
        assert dt <= STOP_WITHIN_S, f"sitl --speed 0.01 took {dt:.2f} s to stop"
    finally:
        gcs.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_run_stops_within_1s_and_is_partial(tmp_path, sig):
    out = tmp_path / "out"
    proc = subprocess.Popen(PY + ["run", "scenario2", "--controller", "afttcs", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL)
    try:
        _wait_for_line(proc, "over MAVLink")
        time.sleep(1.5)                       # flying
        dt = _stop_time(proc, sig)
        assert proc.returncode == 130, proc.stderr.read()
        assert dt <= STOP_WITHIN_S, f"run took {dt:.2f} s to stop"
        st = json.loads((out / "status.json").read_text())
        assert st["status"] == "partial" and st["reason"] == "interrupted"
        assert st["command"].startswith("qafttc-mav run scenario2")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_simulate_stops_within_1s(tmp_path):
    scen = write_scenario(tmp_path / "long.yaml", duration_s=3000.0)
    out = tmp_path / "out"
    proc = subprocess.Popen(PY + ["simulate", str(scen), "--controller", "afttcs", "--out",
                                  str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, stdin=subprocess.DEVNULL)
    try:
        _wait_for_line(proc, "afttcs")        # the progress line of the first flight
        time.sleep(0.5)
        dt = _stop_time(proc)
        assert proc.returncode == 130
        assert dt <= STOP_WITHIN_S, f"simulate took {dt:.2f} s to stop"
        assert json.loads((out / "status.json").read_text())["status"] == "partial"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_simulate_jobs_stops_within_1s(tmp_path):
    """Worker processes too: the parent terminates them instead of waiting for their seeds."""
    scen = write_scenario(tmp_path / "long.yaml", duration_s=3000.0)
    proc = subprocess.Popen(PY + ["simulate", str(scen), "--controller", "afttcs", "--seeds", "2",
                                  "--jobs", "2", "--out", str(tmp_path / "out")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        _wait_for_line(proc, "seed 1: ", timeout=60.0)
        kids = proc_children(proc.pid)
        assert kids, "no worker processes"
        dt = _stop_time(proc, signal.SIGINT)
        assert proc.returncode == 130
        assert dt <= STOP_WITHIN_S, f"simulate --jobs 2 took {dt:.2f} s to stop"
        assert "Traceback" not in proc.stderr.read()
        wait_for(lambda: not any(proc_alive(k) for k in kids), 2.0,
                 "the workers to end (a worker outlived simulate)")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_inject_waiting_for_an_answer_stops_within_1s():
    nobody = MavClient()                      # a port where no vehicle answers
    try:
        proc = subprocess.Popen(PY + ["inject", "--motor", "1", "--loe", "0.2", "--connect",
                                      f"127.0.0.1:{nobody.port}"], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
        nobody.wait(lambda m: m.get_type() == "PARAM_SET", 20.0, "inject's PARAM_SET")
        dt = _stop_time(proc)
        assert proc.returncode == 130 and dt <= STOP_WITHIN_S, dt
        assert "Traceback" not in proc.stderr.read()
    finally:
        nobody.close()


@pytest.mark.parametrize("child,bad", [("sitl", ("--max-time", "-1")),
                                       ("companion", ("--loe-interval", "0"))])
def test_failed_run_names_the_cause_and_is_partial(tmp_path, monkeypatch, capsys, child, bad):
    """A lockstep run whose SITL or companion cannot start (a bad argument): the error line
    carries the child's own error from its log, and status.json stays partial with it."""
    from qafttc_mav.orchestration import driver
    monkeypatch.setattr(driver, "fly", functools.partial(
        driver.fly, step_timeout_s=5.0, **{f"{child}_args": bad}))
    scen = write_scenario(tmp_path / "short.yaml", duration_s=2.0)
    out = tmp_path / "out"
    rc = cli.main(["run", str(scen), "--controller", "afttcs", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    line = err[-1]
    assert line.startswith(f"qafttc-mav: error: {child} exited early with code 2: "), line
    assert f"argument {bad[0]}: must be a finite" in line, line
    assert f"{child}-afttcs.log" in line, line
    st = json.loads((out / "status.json").read_text())
    assert st["status"] == "partial"
    assert f"argument {bad[0]}" in st["reason"] and st["command"].startswith("qafttc-mav run")


# ------------------------------------------------------------------ /proc helpers
