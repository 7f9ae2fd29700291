"""Campaign and scenario files are bounded before they are used (issue "Trust, round two"):
``qafttc-mav campaign`` with a hostile file or ``--out`` exits 2 with one line, within bounded
memory (peak RSS of the command, measured with wait4), and leaves every byte of the user's
directory as it was.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "campaigns" / "smoke.yaml"
RSS_LIMIT_KB = 300 * 1024


# the command is spawned by a small Python of its own: the peak RSS a child reports (wait4)
# includes what it inherited at fork, and this test process may be large
WRAPPER = ("import os, sys\n"
           "pid = os.posix_spawn(sys.executable, [sys.executable, '-m', 'qafttc_mav', 'campaign',"
           " *sys.argv[1:]], os.environ)\n"
           "_, status, usage = os.wait4(pid, 0)\n"
           "sys.stderr.write(f'MAXRSS_KB {usage.ru_maxrss}\\n')\n"
           "sys.exit(os.waitstatus_to_exitcode(status))\n")


def run_measured(*args, cwd=None, timeout: float = 120.0):
    """``qafttc-mav campaign ARGS``: (exit code, stdout, stderr, its peak RSS in kB, wall s)."""
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-c", WRAPPER, *map(str, args)], capture_output=True,
                         text=True, cwd=cwd, timeout=timeout, stdin=subprocess.DEVNULL)
    err, _, rss = res.stderr.rpartition("MAXRSS_KB ")
    return res.returncode, res.stdout, err, int(rss), time.monotonic() - t0


def one_line_exit_2(res, must_say: str) -> str:
    code, out, err, rss, wall = res
    lines = err.strip().splitlines()
    print(f"  exit {code} in {wall:.1f} s, peak RSS {rss / 1024:.0f} MB: {err.strip()[:200]}")
    assert code == 2, (code, err[-2000:])
    assert len(lines) == 1 and len(lines[0]) < 400, lines[:3]
    assert must_say in lines[0], lines[0]
    assert rss < RSS_LIMIT_KB, f"peak RSS {rss} kB"
    return lines[0]


def header(name: str = "hostile") -> str:
    return (f"name: {name}\nscenario: hover\ncontrollers: [afttcs]\n")


def test_a_billion_case_grid_is_refused_before_it_is_built(tmp_path):
    loe = ", ".join(f"{0.001 * (i + 1):.3f}" for i in range(1000))
    onset = ", ".join(f"{0.01 * i:.2f}" for i in range(1000))
    delta = ", ".join(f"{-0.5 + 0.004 * i:.3f}" for i in range(250))
    f = tmp_path / "grid.yaml"
    f.write_text(header() + f"axes:\n  motor: [1, 2, 3, 4]\n  loe: [{loe}]\n"
                 f"  onset_s: [{onset}]\n  delta_a: [{delta}]\n  seed: [0]\n")
    print("GRID 4 x 1000 x 1000 x 250 = 10^9 cases:")
    line = one_line_exit_2(run_measured(f, "--out", tmp_path / "out"), "1000000000 cases")
    assert "axes" in line and not (tmp_path / "out").exists()


def _bomb(levels: int = 9) -> str:
    """YAML anchors whose last one expands to 10**levels leaves (a 'billion laughs')."""
    rows = ["  - &l0 [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]"]
    for i in range(1, levels):
        rows.append(f"  - &l{i} [" + ", ".join([f"*l{i - 1}"] * 10) + "]")
    return "description:\n" + "\n".join(rows) + "\n"


@pytest.mark.parametrize("where", ["axis", "duration_s"])
def test_a_yaml_alias_bomb_is_refused_with_a_short_line(tmp_path, where):
    f = tmp_path / "bomb.yaml"
    axes = ("axes:\n  motor: [1]\n  loe: *l8\n  onset_s: [1.0]\n  delta_a: [0.0]\n  seed: [0]\n"
            if where == "axis" else
            "duration_s: *l8\naxes:\n  motor: [1]\n  loe: [0.1]\n  onset_s: [1.0]\n"
            "  delta_a: [0.0]\n  seed: [0]\n")
    f.write_text(header() + _bomb() + axes)
    print(f"ALIAS BOMB (10^9 leaves) as {where}:")
    one_line_exit_2(run_measured(f, "--out", tmp_path / "out", timeout=60), "alias")
    assert not (tmp_path / "out").exists()


def test_a_scenario_with_an_alias_is_refused(tmp_path):
    from qafttc_mav.errors import ConfigError
    from qafttc_mav.scenario import load_scenario
    text = (REPO / "configs" / "scenarios" / "hover.yaml").read_text()
    f = tmp_path / "s.yaml"
    f.write_text(text.replace("initial_position_m: [0.0, 0.0, 1.0]",
                              "initial_position_m: &p [0.0, 0.0, 1.0]\nx_extra: *p"))
    with pytest.raises(ConfigError, match="alias"):
        load_scenario(f)


def test_a_50_mb_yaml_is_refused_unread(tmp_path):
    f = tmp_path / "big.yaml"
    with open(f, "w") as fh:
        fh.write(header() + "axes:\n  motor: [1]\n  onset_s: [1.0]\n  delta_a: [0.0]\n"
                 "  seed: [0]\n  loe: [")
        chunk = "0.5, " * 20_000
        while fh.tell() < 50 * 1024 * 1024:
            fh.write(chunk)
        fh.write("0.5]\n")
    print("50 MB YAML:")
    res = run_measured(f, "--out", tmp_path / "out")
    one_line_exit_2(res, "larger than")
    assert res[4] < 20.0


def _snapshot(d: Path) -> dict:
    return {str(p.relative_to(d)): (p.read_bytes() if p.is_file() else None, p.stat().st_mtime_ns)
            for p in sorted(d.rglob("*"))}


@pytest.mark.parametrize("content", ["user files", "user rows.jsonl", "another campaign"])
def test_out_holding_anything_else_is_refused_and_untouched(tmp_path, content):
    out = tmp_path / "mine"
    out.mkdir()
    if content == "user files":
        (out / "summary.json").write_text('{"mine": true}\n')
        (out / "results.parquet").write_bytes(b"PAR1 not really")
    elif content == "user rows.jsonl":
        (out / "rows.jsonl").write_text('{"a": 1}\n{"b": 2}\n')
    else:
        (out / "campaign.json").write_text('{"name": "other", "axes": {}}\n')
        (out / "rows.jsonl").write_text("")
    before = _snapshot(out)
    print(f"--out with {content}:")
    one_line_exit_2(run_measured(SMOKE, "--out", out, "--limit", "1"),
                    "another campaign" if content == "another campaign" else "not a campaign")
    assert _snapshot(out) == before


def test_out_empty_or_missing_is_used(tmp_path):
    """(The accepted cases: the journal of this campaign is continued; tests/test_campaign.py
    covers the resume itself.)"""
    from qafttc_mav.campaign.runner import check_out_dir
    from qafttc_mav.campaign.spec import load_campaign
    c = load_campaign(SMOKE)
    assert check_out_dir(tmp_path / "missing", c) is False
    (tmp_path / "empty").mkdir()
    assert check_out_dir(tmp_path / "empty", c) is False
