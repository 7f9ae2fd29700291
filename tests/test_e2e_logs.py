"""End to end, lockstep run logs (issue #8 item 6): one tlog per flight, stamped in simulated
time (the flight's wall-clock start plus the vehicle's time), so MAVProxy's tools show the
simulated duration, not the (much shorter) wall time the lockstep flight took."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from e2e_helpers import REPO, read_tlog, run_cli

DURATION_S = 8.0


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    """configs/scenarios/hover.yaml (the shortest), cut to 8 s: the step at 2 s and the fault at
    6 s stay; flown with afttcs and its fault-free twin."""
    tmp = tmp_path_factory.mktemp("logs")
    data = yaml.safe_load((REPO / "configs" / "scenarios" / "hover.yaml").read_text())
    data["duration_s"] = DURATION_S
    assert all(f["t_s"] < DURATION_S for f in data["faults"])
    path = tmp / "hover8.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp / "out"
    t0 = time.time()
    r = run_cli(["run", path, "--controller", "afttcs", "--out", out], timeout=150)
    t1 = time.time()
    assert r.returncode == 0, r.stderr[-2000:]
    return out, t0, t1


def _stamps(path: Path) -> list[float]:
    return [m._timestamp for m in read_tlog(path)]


@pytest.mark.parametrize("name", ["telemetry-afttcs.tlog", "telemetry-afttcs-twin.tlog"])
def test_one_tlog_per_flight_stamped_in_simulated_time(lockstep_run, name):
    out, t0, t1 = lockstep_run
    assert not (out / "telemetry.tlog").exists()
    stamps = _stamps(out / name)
    assert len(stamps) > 1000, name
    assert all(b >= a for a, b in zip(stamps, stamps[1:])), f"{name}: stamps go back in time"
    span = stamps[-1] - stamps[0]
    assert span == pytest.approx(DURATION_S, abs=1.0), f"{name}: spans {span:.2f} s"
    # anchored at the flight's wall-clock start (an epoch, as MAVProxy expects)
    assert t0 - 1.0 <= stamps[0] <= t1, name


def test_tlog_shows_the_simulated_duration_in_mavsummarize(lockstep_run):
    out = lockstep_run[0]
    tool = Path(sys.executable).parent / "mavsummarize.py"
    if not tool.exists():
        pytest.skip("MAVProxy's mavsummarize.py is not installed")
    r = subprocess.run([sys.executable, str(tool), str(out / "telemetry-afttcs.tlog")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    m = re.search(r"Total time \(mm:ss\):\s*(\d+):(\d+)", r.stdout)
    assert m, r.stdout
    total = 60 * int(m.group(1)) + int(m.group(2))
    # mavsummarize times HEARTBEATs only (1 Hz) and rounds to whole seconds
    assert DURATION_S - 2 <= total <= DURATION_S, r.stdout
