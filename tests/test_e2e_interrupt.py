"""`qafttc-mav run` stops the processes it started on Ctrl-C (SIGINT) and on SIGTERM."""

import signal
import subprocess
import sys
import time

import pytest

from e2e_helpers import proc_alive, proc_children, wait_for

# run after the parallel part of the suite, alone (processes stop within bounds after a signal): README, "Quick start"
pytestmark = pytest.mark.alone



@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_run_stops_its_processes_on_signal(tmp_path, sig):
    proc = subprocess.Popen([sys.executable, "-m", "qafttc_mav", "run", "scenario2",
                             "--controller", "afttcs", "--out", str(tmp_path / "out")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        kids = []
        while len(kids) < 2 and time.monotonic() < deadline:   # SITL and companion are up
            kids = [k for k in proc_children(proc.pid) if proc_alive(k)]
            time.sleep(0.05)
        assert len(kids) == 2, "run did not start its two processes"
        proc.send_signal(sig)
        rc = proc.wait(timeout=20)
        assert rc == 130
        assert b"interrupted" in proc.stderr.read()
        wait_for(lambda: not any(proc_alive(k) for k in kids), 5.0,
                 "the children to end (a child process outlived the run)")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
