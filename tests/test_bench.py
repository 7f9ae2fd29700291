"""bench prints no figure whose run had an error (the figures themselves are the bench's own
output, measured in one sitting: docs/performance.md)."""

from __future__ import annotations

from types import SimpleNamespace

from qafttc_mav import bench


def _report(instances: dict) -> dict:
    stats = {"median_us": 90.0, "p99_us": 200.0, "n": 10}
    kinds = ("afttcs", "mrac")
    return {"machine": {"cpus": 2, "python": "3", "cpu": "x"},
            "inprocess": {k: {"rtf": 1000.0, "rtf_worst": 900.0} for k in kinds},
            "lockstep": {k: {"rtf": 50.0} for k in kinds},
            "companion": {k: {"step": stats, "period": stats} for k in kinds},
            "physics": {k: stats for k in kinds},
            "realtime": {"duration_s": 60, "jitter_p99_us": 1.0, "latency_p99_us": 1.0,
                         "missed_periods": 0},
            "instances": instances, "bench_wall_s": 1.0}


def test_an_instance_count_with_a_failed_flight_has_no_figure():
    ok = [SimpleNamespace(flight_wall_s=2.0)] * 2
    assert bench.instances_figure(100.0, ok, [])["aggregate_rtf"] == 100.0
    failed = bench.instances_figure(100.0, ok + [None],
                                    ["OSError(98, 'Address already in use')"])
    assert failed["aggregate_rtf"] is None and failed["errors"]
    assert bench.instances_figure(100.0, ok + [None], [])["aggregate_rtf"] is None
    text = bench.format_bench(_report({"2": bench.instances_figure(100.0, ok, []),
                                       "4": failed}))
    assert "N=2: aggregate RTF 100" in text
    assert "N=4: failed (OSError(98, 'Address already in use')), no figure" in text
