"""Issue 9 item 4: every numeric option is checked where argparse reads it, config numbers in
exponent form are numbers, scenario sizes are bounded at load, inject's options go together
only as documented, and no bad input reaches the user as a traceback."""

from __future__ import annotations

import json
import math

import pytest

from conftest import CONFIGS, scenario_dict, write_yaml
from qafttc_mav import cli
from qafttc_mav.config import load_yaml
from qafttc_mav.errors import ConfigError
from qafttc_mav.orchestration.supervision import ProcessGroup, failure_cause
from qafttc_mav.params import load_vehicle_config
from qafttc_mav.scenario import MAX_DURATION_S, check_run_size, load_scenario


def _parse_error(capsys, argv) -> str:
    with pytest.raises(SystemExit) as ei:
        cli.build_parser().parse_args(argv)
    assert ei.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


# -- numeric options: (argv prefix, option, bad values, a good value) --------------------------
NUMERIC = [
    (["sitl"], "--speed", ["nan", "inf", "-inf", "0", "1e-9", "0.009", "101", "x", ""], "0.01"),
    (["run", "--realtime"], "--speed", ["0", "nan", "1e3"], "100"),
    (["sitl"], "--failsafe-timeout", ["-1", "0", "0.04", "11", "nan"], "0.05"),
    (["sitl"], "--max-time", ["-1", "0", "nan", "inf", "1e7"], "1e6"),
    (["sitl"], "--seed", ["-1", "4294967296", "1.5", "nan"], "4294967295"),
    (["sitl"], "--instance", ["-1", "100", "50000", "x"], "99"),
    (["companion"], "--loe-interval", ["0", "0.01", "11", "nan"], "0.02"),
    (["companion"], "--max-idle", ["0", "-5", "inf", "nan"], "0.5"),
    (["companion"], "--predict", ["-1", "4", "1.5", "nan"], "3"),
    (["run"], "--seeds", ["0", "1001", "2.0"], "1000"),
    (["run"], "--seed", ["-1", "4294967296"], "0"),
    (["simulate", "scenario2"], "--seeds", ["0", "1001"], "1"),
    (["simulate", "scenario2"], "--jobs", ["0", "65", "nan"], "64"),
    (["bench"], "--realtime-seconds", ["0", "1", "3601", "nan", "-inf"], "2"),
    (["inject", "--off"], "--motor", ["-1", "5", "1.0", "nan"], "0"),
    (["inject", "--motor", "1"], "--loe", ["-0.1", "1.1", "nan", "inf"], "1"),
]
UNITS = {"--speed": "times real time", "--failsafe-timeout": "seconds", "--max-time": "seconds",
         "--loe-interval": "seconds", "--max-idle": "seconds", "--realtime-seconds": "seconds",
         "--seeds": "seeds", "--jobs": "worker processes", "--seed": "seed", "--motor": "motor",
         "--loe": "loss-of-effectiveness", "--instance": "instance", "--predict": "periods"}


@pytest.mark.parametrize("prefix,opt,bad,good", NUMERIC, ids=lambda v: v if isinstance(v, str) else None)
def test_numeric_options_are_checked_by_argparse(capsys, prefix, opt, bad, good):
    args = cli.build_parser().parse_args(prefix + [f"{opt}={good}"])
    assert math.isfinite(getattr(args, opt.lstrip("-").replace("-", "_")))
    for value in bad:
        line = _parse_error(capsys, prefix + [f"{opt}={value}"])
        assert line.startswith(f"qafttc-mav {prefix[0]}: error: argument {opt}"), line
        assert UNITS[opt] in line and "got" in line, line


def test_speed_message_names_option_value_unit_and_range(capsys):
    line = _parse_error(capsys, ["sitl", "--speed", "nan"])
    assert line == ("qafttc-mav sitl: error: argument --speed: must be a finite number of "
                    "times real time in [0.01, 100], got nan")


def test_run_realtime_speed_zero_fails_before_anything_starts(capsys, tmp_path):
    with pytest.raises(SystemExit):
        cli.main(["run", "--realtime", "--speed", "0", "--out", str(tmp_path / "out")])
    assert "argument --speed" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_seed_range_of_seeds_is_checked(capsys, tmp_path):
    rc = cli.main(["simulate", "scenario2", "--seed", str(2 ** 32 - 1), "--seeds", "2",
                   "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--seeds" in err[0], err
    assert not (tmp_path / "out").exists()


# -- inject --------------------------------------------------------------------------------------
@pytest.mark.parametrize("argv,text", [
    (["inject", "--off"], "required: --motor"),
    (["inject", "--clear"], "required: --motor"),
    (["inject", "--loe", "0.3"], "required: --motor"),
    (["inject", "--motor", "1"], "one of the arguments --loe --off --clear is required"),
    (["inject", "--motor", "1", "--off", "--clear"], "not allowed with"),
    (["inject", "--motor", "1", "--loe", "0.3", "--off"], "not allowed with"),
    (["inject", "--motor", "1", "--loe", "0.3", "--clear"], "not allowed with"),
    (["inject", "--motor", "1", "--off", "--connect", "udpout:127.0.0.1:abc"], "--connect"),
])
def test_inject_option_combinations_are_one_line_errors(capsys, argv, text):
    line = _parse_error(capsys, argv)
    assert line.startswith("qafttc-mav inject: error:") and text in line, line


def test_inject_loe_needs_motor_1_to_4(capsys):
    rc = cli.main(["inject", "--motor", "0", "--loe", "0.5", "--connect", "127.0.0.1:9"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert err[0] == "qafttc-mav: error: argument --motor: --loe needs a motor in [1, 4], got 0"


def test_inject_motor_0_is_all_motors_only_when_typed(capsys):
    args = cli.build_parser().parse_args(["inject", "--motor", "0", "--off"])
    assert args.motor == 0 and args.off
    from qafttc_mav.orchestration.inject import inject
    for call in [("127.0.0.1:9", None, None, True, False), ("127.0.0.1:9", 1, 0.5, True, False),
                 ("127.0.0.1:9", 0, 0.5, False, False), ("127.0.0.1:9", 5, None, False, True)]:
        with pytest.raises(ValueError):
            inject(*call)


# -- YAML numbers --------------------------------------------------------------------------------
def test_exponent_numbers_are_numbers(tmp_path):
    path = tmp_path / "n.yaml"
    path.write_text("a: 1e9\nb: 1E-3\nc: -2e5\nd: 1.0e9\ne: 1.0e+9\nf: .5e1\ng: '1e9'\nh: 10\n"
                    "i: 1.5\nj: 0x1f\n")
    d = load_yaml(path)
    assert d == {"a": 1e9, "b": 1e-3, "c": -2e5, "d": 1e9, "e": 1e9, "f": 5.0, "g": "1e9",
                 "h": 10, "i": 1.5, "j": 31}
    assert all(isinstance(d[k], float) for k in "abcdef")


def test_scenario_with_exponent_numbers_loads(tmp_path):
    data = scenario_dict(duration_s=8.0)
    text = write_yaml(tmp_path / "s.yaml", data).read_text()
    path = tmp_path / "e.yaml"
    path.write_text(text.replace("duration_s: 8.0", "duration_s: 8e0").replace(
        "delta_a: 0.0", "delta_a: 1E-3"))
    sc = load_scenario(path)
    assert sc.duration_s == 8.0 and sc.delta_a == 1e-3


def test_vehicle_config_with_exponent_numbers_loads(tmp_path):
    text = (CONFIGS / "qballx4.yaml").read_text().replace("mass_kg: 1.4", "mass_kg: 14e-1")
    path = tmp_path / "v.yaml"
    path.write_text(text)
    assert load_vehicle_config(path).vehicle.mass_kg == pytest.approx(1.4)


# -- scenario sizes ------------------------------------------------------------------------------
@pytest.mark.parametrize("key,value,text", [
    ("duration_s", "1e9", "<= 36000 s"),
    ("duration_s", "1.0e+9", "<= 36000 s"),
    ("duration_s", "36000.1", "<= 36000 s"),
    ("duration_s", "0", "must be > 0"),
    ("duration_s", "-2e5", "must be > 0"),
    ("duration_s", "1e999", "finite"),
])
def test_scenario_duration_is_bounded_at_load(tmp_path, key, value, text):
    base = write_yaml(tmp_path / "s.yaml", scenario_dict()).read_text()
    path = tmp_path / "bad.yaml"
    path.write_text(base.replace("duration_s: 8.0", f"duration_s: {value}"))
    with pytest.raises(ConfigError) as ei:
        load_scenario(path)
    msg = str(ei.value)
    assert str(path) in msg and "'duration_s'" in msg and text in msg, msg
    assert len(msg.splitlines()) == 1


def test_scenario_counts_are_bounded_at_load(tmp_path):
    steps = [{"t_s": 0.001 * i, "x": 0.0} for i in range(1001)]
    path = write_yaml(tmp_path / "steps.yaml", scenario_dict(steps=steps))
    with pytest.raises(ConfigError, match=r"key 'reference.steps': at most 1000"):
        load_scenario(path)
    faults = [{"t_s": 1.0, "motor": 1, "loe": 0.1}] * 101
    path = write_yaml(tmp_path / "faults.yaml", scenario_dict(faults=faults))
    with pytest.raises(ConfigError, match=r"key 'faults': at most 100"):
        load_scenario(path)


def test_run_size_combines_duration_and_control_rate(tmp_path):
    path = write_yaml(tmp_path / "long.yaml", scenario_dict(duration_s=MAX_DURATION_S))
    sc = load_scenario(path)
    check_run_size(sc, 1 / 50.0, path)              # 10 h at 50 Hz: fits
    with pytest.raises(ConfigError, match=r"long.yaml: key 'duration_s': .* control steps"):
        check_run_size(sc, 1 / 1000.0, path)        # 10 h at 1 kHz: does not


def test_cli_big_duration_is_one_line(tmp_path, capsys):
    base = write_yaml(tmp_path / "s.yaml", scenario_dict()).read_text()
    path = tmp_path / "big.yaml"
    path.write_text(base.replace("duration_s: 8.0", "duration_s: 1.0e+9"))
    for argv in (["simulate", str(path)], ["run", str(path)], ["sitl", "--scenario", str(path)]):
        rc = cli.main(argv + (["--out", str(tmp_path / "out")] if argv[0] != "sitl" else []))
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, err
        assert str(path) in err[0] and "duration_s" in err[0], err
    assert not (tmp_path / "out").exists()


# -- the top-level handler -----------------------------------------------------------------------
def _boom(exc):
    def f(args):
        raise exc
    return f


@pytest.mark.parametrize("exc,rc,text", [
    (ValueError("bad value"), 2, "qafttc-mav: error: bad value"),
    (OSError(98, "Address already in use"), 2, "Address already in use"),
    (MemoryError(), 2, "out of memory"),
    (ConfigError("f.yaml", "k", "bad"), 2, "f.yaml: key 'k': bad"),
    (ZeroDivisionError("x"), 1, "internal error: ZeroDivisionError: x (run with -v"),
])
def test_main_turns_errors_into_one_line(monkeypatch, capsys, exc, rc, text):
    monkeypatch.delenv("QAFTTC_DEBUG", raising=False)
    monkeypatch.setattr(cli.bench, "cmd_bench", _boom(exc))
    assert cli.main(["bench"]) == rc
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and text in err, err


@pytest.mark.parametrize("how", ["-v", "env"])
def test_debug_shows_the_traceback(monkeypatch, capsys, how):
    monkeypatch.setattr(cli.bench, "cmd_bench", _boom(ZeroDivisionError("x")))
    if how == "env":
        monkeypatch.setenv("QAFTTC_DEBUG", "1")
    else:
        monkeypatch.delenv("QAFTTC_DEBUG", raising=False)
    assert cli.main((["-v"] if how == "-v" else []) + ["bench"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "internal error: ZeroDivisionError: x" in err


def test_main_restores_signal_handlers(monkeypatch):
    import signal
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    monkeypatch.setattr(cli.bench, "cmd_bench", lambda args: 0)
    assert cli.main(["bench"]) == 0
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


# -- run status and failure causes ---------------------------------------------------------------
def test_run_status_partial_then_complete(tmp_path):
    st = cli.options.RunStatus(tmp_path / "out", ["run", "x y"])
    with st:
        d = json.loads((tmp_path / "out" / "status.json").read_text())
        assert d["status"] == "partial" and d["command"] == "qafttc-mav run 'x y'"
        st.reason = "2 flights flown"
    d = json.loads((tmp_path / "out" / "status.json").read_text())
    assert d == {"status": "complete", "reason": "2 flights flown", "command": "qafttc-mav run 'x y'"}
    with pytest.raises(KeyboardInterrupt):
        with cli.options.RunStatus(tmp_path / "out", ["run"]):
            raise KeyboardInterrupt
    assert json.loads((tmp_path / "out" / "status.json").read_text())["reason"] == "interrupted"


@pytest.mark.parametrize("log,cause", [
    ("INFO x: start\nqafttc-mav: error: lockstep: no HIL_ACTUATOR_CONTROLS for t=0.020 s within "
     "30 s (is the companion running?)\n",
     "lockstep: no HIL_ACTUATOR_CONTROLS for t=0.020 s within 30 s (is the companion running?)"),
    ("usage: qafttc-mav companion [-h]\nqafttc-mav companion: error: argument --loe-interval: "
     "must be ...\n", "qafttc-mav companion: error: argument --loe-interval: must be ..."),
    ("ERROR qafttc_mav.x: first\nWARNING y: later\nTraceback (most recent call last):\n  File "
     "\"x.py\", line 1, in <module>\n    f()\nZeroDivisionError: division by zero\n",
     "ZeroDivisionError: division by zero"),
    ("ERROR qafttc_mav.sitl: it broke\nINFO z: bye\n", "ERROR qafttc_mav.sitl: it broke"),
    ("INFO all: fine\n", None),
])
def test_failure_cause_from_log(tmp_path, log, cause):
    p = tmp_path / "child.log"
    p.write_text(log)
    assert failure_cause(p) == cause
    assert failure_cause(tmp_path / "missing.log") is None


def test_process_failed_names_the_cause(tmp_path):
    import sys
    from qafttc_mav.errors import ProcessFailed
    log = tmp_path / "sitl-x.log"
    with ProcessGroup() as procs:
        p = procs.start("sitl", [sys.executable, "-c", "raise SystemExit('qafttc-mav: error: "
                                 "lockstep: the driver holding the clock went silent')"], log)
        p.wait(10)
        with pytest.raises(ProcessFailed) as ei:
            procs.check()
    msg = str(ei.value)
    assert msg.startswith("sitl exited early with code 1: lockstep: the driver holding the "
                          "clock went silent"), msg
    assert str(log) in msg


def test_stop_all_groups_stops_children_of_other_threads(monkeypatch):
    """bench flies in threads: an interrupt of the main thread stops their processes, and no
    new ones start, so the threads end at once instead of flying on."""
    import sys
    import threading
    from qafttc_mav.errors import ProcessFailed
    from qafttc_mav.orchestration import supervision
    monkeypatch.setattr(supervision, "SHUTTING_DOWN", threading.Event())
    groups, started = [], threading.Barrier(3)

    def child():
        g = ProcessGroup()
        groups.append(g)
        g.start("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"])
        started.wait(10)

    threads = [threading.Thread(target=child) for _ in range(2)]
    for t in threads:
        t.start()
    started.wait(10)
    procs = [p for g in groups for _, p in g.procs]
    assert len(procs) == 2
    supervision.stop_all_groups(0.5)
    assert all(p.poll() is not None for p in procs)
    with pytest.raises(ProcessFailed, match="interrupted"):
        ProcessGroup().start("late", [sys.executable, "-c", "pass"])
    supervision.allow_new_groups()
    for t in threads:
        t.join(5)


def test_only_a_command_run_as_its_own_process_freezes_the_collector(tmp_path):
    """main() as the process's command line freezes the cyclic collector before exit (a fast
    stop); called with arguments, as from a test or a library, it leaves it alone."""
    import gc
    import subprocess
    import sys
    assert cli.main(["keygen", str(tmp_path / "a.key")]) == 0
    assert gc.get_freeze_count() == 0
    code = ("import gc, sys; from qafttc_mav.cli import main; "
            "sys.argv = ['qafttc-mav', 'keygen', sys.argv[1]]; rc = main(); "
            "print(rc, gc.get_freeze_count() > 0)")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "b.key")], check=True,
                         capture_output=True, text=True).stdout.split()
    assert out[-2:] == ["0", "True"], out
