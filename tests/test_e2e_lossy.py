"""End to end over a lossy offboard link (issue 7, "Packet loss" and its Must-show line).

The real-time SITL and the companion talk through tests/lossy_proxy.py, which drops datagrams in
each direction with a probability and delays the rest by a uniform 0..J ms (so they can be
reordered):

    SITL offboard (bind) --> proxy A --[loss, jitter]--> proxy B --> companion (bind)
    SITL offboard (bind) <-- proxy A <--[loss, jitter]-- proxy B <-- companion (remote = proxy B)

The GCS link is not touched: the test watches the flight there (LOCAL_POSITION_NED, STATUSTEXT,
the companion's LOE NAMED_VALUE_FLOAT routed by the SITL). The companion's FDD STATUSTEXTs cross
the lossy link on their way to the GCS, so detections are also counted in the companion's own
log (``-v``), which loss cannot hide.

Run alone:  .venv/bin/python -m pytest tests/test_e2e_lossy.py -s
(``-s`` prints the figures; they are also written as JSON next to the logs in tmp_path).
QAFTTC_LOSSY_SEEDS=0,1 flies every case once per seed (default: seed 0 only);
QAFTTC_LOSSY_REPORT=path.jsonl appends each flight's figures to that file.
"""

from __future__ import annotations

import json
import os
import re
import select
import socket
import struct
import time

import numpy as np
import pytest

from e2e_helpers import (LOCAL, START_TIMEOUT_S, MavClient, ProcessGroup, free_udp_port,
                         pid_str, read_log, start_companion, start_proxy, start_sitl, stop_proxy,
                         wait_sitl_heartbeat)
from lossy_proxy import LossyProxy, parse_addr

# run after the parallel part of the suite, alone (hover accuracy through a link that delays in real time): README, "Quick start"
pytestmark = pytest.mark.alone

SEEDS = [int(s) for s in os.environ.get("QAFTTC_LOSSY_SEEDS", "0").split(",") if s.strip()]
HOVER_NED = np.array([0.0, 0.0, -1.0])        # no scenario: the SITL starts hovering at 1 m
FLIGHT_S = 30.0
SETTLE_S = 2.0
LIMIT_M = 0.25
JITTER_MS = 5.0
FDD_RE = re.compile(r"FDD: motor \d")


# ====================================================================== the proxy on its own
def _pump(proxy: LossyProxy, socks: list, out: dict, until: float) -> None:
    """Drive the proxy and read the endpoints until ``until`` (monotonic)."""
    while True:
        proxy.poll(0.0)
        r, _, _ = select.select(socks, [], [], 0.0005)
        for s in r:
            while True:
                try:
                    data, peer = s.recvfrom(65535)
                except BlockingIOError:
                    break
                out.setdefault(s, []).append((data, peer))
        if time.monotonic() >= until and not proxy.heap:
            return


def _endpoint() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    s.bind((LOCAL, 0))
    s.setblocking(False)
    return s


def test_proxy_drops_at_the_configured_rate_per_direction_and_keeps_order_without_jitter():
    a, b = _endpoint(), _endpoint()
    n = 2000
    try:
        with LossyProxy((LOCAL, 0), (LOCAL, 0), to_a=a.getsockname(), to_b=b.getsockname(),
                        loss_ab=0.4, loss_ba=0.0, seed=0) as proxy:
            got: dict = {}
            for i in range(n):
                a.sendto(struct.pack("<I", i), proxy.address_a)
                if i % 50 == 49:
                    _pump(proxy, [a, b], got, 0.0)
            for i in range(300):                       # B answers: this direction is lossless
                b.sendto(struct.pack("<I", i), proxy.address_b)
            _pump(proxy, [a, b], got, time.monotonic() + 0.05)
            st = proxy.close()
        ab = st["a_to_b"]
        assert ab["received"] == n
        assert ab["dropped"] + ab["forwarded"] == n and ab["overflow"] == 0
        assert abs(ab["dropped"] / n - 0.4) < 0.035, ab
        at_b = [struct.unpack("<I", d)[0] for d, _ in got[b]]
        assert len(at_b) == ab["forwarded"]
        assert at_b == sorted(at_b) and len(set(at_b)) == len(at_b), "reordered without jitter"
        assert ab["reordered"] == 0
        # B hears the proxy's B socket (so a program that answers its first peer answers through
        # the proxy), A hears the proxy's A socket
        assert {p for _, p in got[b]} == {tuple(st["config"]["listen_b"])}
        assert {p for _, p in got[a]} == {tuple(st["config"]["listen_a"])}
        ba = st["b_to_a"]
        assert ba["received"] == ba["forwarded"] == len(got[a]) == 300
        assert [struct.unpack("<I", d)[0] for d, _ in got[a]] == list(range(300))
    finally:
        a.close()
        b.close()


def test_proxy_drop_pattern_is_a_function_of_the_seed():
    def pattern(seed):
        p = LossyProxy((LOCAL, 0), (LOCAL, 0), loss_ab=0.4, seed=seed)
        try:
            return [p.dirs["a_to_b"].admit() is None for _ in range(500)]
        finally:
            p.close()
    assert pattern(0) == pattern(0)
    assert pattern(0) != pattern(1)
    assert 0.3 < np.mean(pattern(1)) < 0.5


def test_proxy_queue_is_bounded_and_loopback_only():
    a, b = _endpoint(), _endpoint()
    try:
        proxy = LossyProxy((LOCAL, 0), (LOCAL, 0), to_a=a.getsockname(), to_b=b.getsockname(),
                           jitter_ms=60_000.0, max_queue=10)
        for i in range(50):
            a.sendto(b"x", proxy.address_a)
        time.sleep(0.02)
        proxy.poll(0.0)
        assert proxy.dirs["a_to_b"].overflow == 40 and len(proxy.heap) == 10
        st = proxy.close()
        assert st["a_to_b"]["discarded_at_exit"] == 10 and st["a_to_b"]["forwarded"] == 0
    finally:
        a.close()
        b.close()
    for bad in ("10.0.0.1:5000", "0.0.0.0:5000", "example.com:1", "[::1]:5000"):
        with pytest.raises(ValueError):
            parse_addr(bad)
    assert parse_addr("5000") == ("127.0.0.1", 5000)
    assert parse_addr("127.0.0.2:7") == ("127.0.0.2", 7)


def test_proxy_script_jitters_within_bounds_reorders_and_writes_stats_on_sigterm(tmp_path):
    """The standalone script, in real time: 0..5 ms jitter, 40 % loss each way."""
    a, b = _endpoint(), _endpoint()
    procs = ProcessGroup()
    try:
        px = start_proxy(procs, tmp_path / "proxy.json", to_a=a.getsockname(),
                         to_b=b.getsockname(), loss_ab=0.4, loss_ba=0.4, jitter_ms=JITTER_MS,
                         seed=3, log_path=tmp_path / "proxy.log")
        n, period = 600, 0.001
        delays, order = {a: [], b: []}, {a: [], b: []}
        start = time.monotonic()
        for i in range(n):
            t_next = start + (i + 1) * period
            a.sendto(struct.pack("<Id", i, time.monotonic()), px.a)
            b.sendto(struct.pack("<Id", i, time.monotonic()), px.b)
            end = t_next if i < n - 1 else time.monotonic() + 0.1
            while (left := end - time.monotonic()) > 0:
                for s in select.select([a, b], [], [], left)[0]:
                    data, _ = s.recvfrom(64)
                    j, t = struct.unpack("<Id", data)
                    delays[s].append(time.monotonic() - t)
                    order[s].append(j)
        st = stop_proxy(px)
        assert px.proc.returncode == 0
        for name, rx in (("a_to_b", b), ("b_to_a", a)):
            d = st[name]
            assert d["received"] == n, d
            assert d["dropped"] + d["forwarded"] + d["overflow"] + d["discarded_at_exit"] == n
            assert abs(d["dropped"] / n - 0.4) < 0.08, d
            assert d["forwarded"] == len(order[rx]), (d, len(order[rx]))
            ms = np.array(delays[rx]) * 1e3
            # uniform 0..5 ms, measured by a Python receiver on a shared machine: the spread must
            # be the jitter's, the tail allows for scheduling
            assert ms.min() >= 0.0
            assert np.percentile(ms, 90) <= JITTER_MS + 2.0, np.percentile(ms, [10, 50, 90, 100])
            assert np.percentile(ms, 90) - np.percentile(ms, 10) >= 0.5 * JITTER_MS
            assert d["max_lateness_ms"] < 50.0
            # 1 ms between datagrams, up to 5 ms of delay: some overtake others
            assert d["reordered"] > 0
            assert order[rx] != sorted(order[rx])
    finally:
        procs.stop()
        a.close()
        b.close()


# ====================================================================== the flight
def fly_through_proxy(tmp_path, loss: float, seed: int, jitter_ms: float = JITTER_MS,
                      flight_s: float = FLIGHT_S, after_crash_s: float = 1.5) -> dict:
    """A real-time hover (SITL --speed 1) with the proxy on the offboard link. Returns the
    figures; stops ``after_crash_s`` after a CRASH STATUSTEXT."""
    procs = ProcessGroup()
    gcs = MavClient()
    proxy = None
    fig: dict = {"loss_each_way": loss, "jitter_ms": jitter_ms, "seed": seed,
                 "flight_s": flight_s}
    try:
        ports = set()
        while len(ports) < 2:
            ports.add(free_udp_port())
        proxy_a, comp_port = sorted(ports)
        s = start_sitl(procs, gcs.port, offboard_remote_port=proxy_a,
                       args=("--speed", 1, "--seed", seed, "--stats", tmp_path / "sitl.json"),
                       log_path=tmp_path / "sitl.log")
        proxy = start_proxy(procs, tmp_path / "proxy.json", listen_a=proxy_a, to_a=s.offboard,
                            to_b=(LOCAL, comp_port), loss_ab=loss, loss_ba=loss,
                            jitter_ms=jitter_ms, seed=seed, log_path=tmp_path / "proxy.log")
        start_companion(procs, proxy.b[1], bind_port=comp_port, verbose=True,
                        args=("--stats", tmp_path / "companion.json"),
                        log_path=tmp_path / "companion.log")
        gcs.remote = s.gcs
        wait_sitl_heartbeat(gcs, s.proc)
        first = gcs.wait(lambda m: m.get_type() == "HIL_ACTUATOR_CONTROLS", START_TIMEOUT_S,
                         "the companion's HIL_ACTUATOR_CONTROLS (through the proxy) on the GCS link")
        t0 = first._rx_time
        boot0 = None
        lp, texts, hil_t, gamma_max, states = [], [], [t0], np.zeros(4), []
        crash_t = None
        end = t0 + flight_s
        while (now := time.monotonic()) < end:
            for p_name, p in procs.procs:
                if p.poll() is not None:
                    raise AssertionError(f"{p_name} exited during the flight with {p.returncode}")
            for m in gcs.recv(min(0.2, end - now)):
                t, mt = m._rx_time - t0, m.get_type()
                if mt == "LOCAL_POSITION_NED":
                    if boot0 is None:
                        boot0 = m.time_boot_ms
                    lp.append((t, (m.time_boot_ms - boot0) / 1e3, m.x, m.y, m.z))
                elif mt == "STATUSTEXT":
                    text = pid_str(m.text)
                    texts.append((round(t, 3), m.get_srcComponent(), m.severity, text))
                    if "CRASH" in text and crash_t is None:
                        crash_t = t
                        end = min(end, m._rx_time + after_crash_s)
                elif mt == "HIL_ACTUATOR_CONTROLS":
                    hil_t.append(m._rx_time)
                elif mt == "NAMED_VALUE_FLOAT" and pid_str(m.name).startswith("LOE"):
                    i = int(pid_str(m.name)[3:]) - 1
                    if 0 <= i < 4 and np.isfinite(m.value):
                        gamma_max[i] = max(gamma_max[i], abs(m.value))
                elif mt == "HEARTBEAT" and m.get_srcComponent() == 1:
                    states.append(m.system_status)
        fig["wall_s"] = round(time.monotonic() - t0, 2)
        fig["proxy"] = stop_proxy(proxy)
        proxy = None
        procs.stop()                  # SIGTERM: the SITL and companion write --stats on exit
    finally:
        if proxy is not None and proxy.proc.poll() is None:
            proxy.proc.terminate()
        procs.stop()
        gcs.close()

    arr = np.array([(t, x, y, z) for t, _tb, x, y, z in lp]) if lp else np.zeros((0, 4))
    keep = arr[:, 0] >= SETTLE_S
    if crash_t is not None:                   # the deviation before the crash; after it, the
        keep &= arr[:, 0] <= crash_t          # vehicle lies on the ground
    judged = arr[keep]
    dev = np.linalg.norm(judged[:, 1:] - HOVER_NED, axis=1) if len(judged) else np.array([np.nan])
    whole = arr[np.ones(len(arr), bool) if crash_t is None else arr[:, 0] <= crash_t]
    fig["max_deviation_m_from_0s"] = (float(np.max(np.linalg.norm(whole[:, 1:] - HOVER_NED,
                                                                  axis=1))) if len(whole) else None)
    fig["position_samples"] = len(judged)
    fig["max_deviation_m"] = float(np.max(dev)) if len(judged) else None
    fig["rms_deviation_m"] = float(np.sqrt(np.mean(dev ** 2))) if len(judged) else None
    if len(judged):
        fig["max_abs_error_xyz_m"] = [float(v) for v in
                                      np.max(np.abs(judged[:, 1:] - HOVER_NED), axis=0)]
        over = judged[dev > LIMIT_M, 0]
        fig["first_exceed_s"] = float(over[0]) if len(over) else None
    fig["crash"] = crash_t is not None
    fig["crash_t_s"] = None if crash_t is None else round(crash_t, 2)
    fig["crash_text"] = next((t for *_x, t in texts if "CRASH" in t), None)
    gcs_fdd = [t for *_x, t in texts if FDD_RE.search(t)]
    comp_fdd = [ln.strip() for ln in read_log(tmp_path / "companion.log").splitlines()
                if FDD_RE.search(ln)]
    fig["fdd_statustext_at_gcs"] = len(gcs_fdd)
    fig["fdd_in_companion_log"] = len(comp_fdd)
    fig["fdd_detections"] = max(len([t for t in gcs_fdd if "LOE" in t]),
                                len([t for t in comp_fdd if "LOE" in t]))
    fig["fdd_texts"] = (comp_fdd or gcs_fdd)[:12]
    fig["gamma_hat_max_at_gcs"] = [round(float(g), 3) for g in gamma_max]
    fig["sitl_texts"] = [x for x in texts if x[1] == 1][:20]
    fig["failsafe_texts"] = len([x for x in texts if "Failsafe" in x[3]])
    fig["emergency_heartbeats"] = sum(1 for st in states if st == 6)      # MAV_STATE_EMERGENCY
    fig["critical_heartbeats"] = sum(1 for st in states if st == 5)       # MAV_STATE_CRITICAL
    ht = np.array(hil_t)
    fig["hil_at_gcs_per_s"] = round(len(ht) / max(fig["wall_s"], 1e-9), 1)
    fig["max_hil_gap_s"] = round(float(np.max(np.diff(ht))), 3) if len(ht) > 1 else None
    if len(lp) > 1:
        wall = np.array([r[0] for r in lp])
        sim = np.array([r[1] for r in lp])
        fig["max_telemetry_gap_s"] = round(float(np.max(np.diff(wall))), 3)
        fig["sim_minus_wall_drift_s"] = round(float((sim[-1] - sim[0]) - (wall[-1] - wall[0])), 3)
    for name in ("sitl", "companion"):
        try:
            st = json.loads((tmp_path / f"{name}.json").read_text())
        except (OSError, ValueError):
            continue
        if name == "sitl":
            fig["sitl_ticks"] = int(st.get("ticks", [0])[0])
            fig["sitl_missed_answers"] = int(st.get("missed", [0])[0])
            fig["sitl_held_ticks"] = int(st.get("held", [0])[0])   # missed, and no prediction left
            lat = st.get("latency_s") or []
            if lat:
                fig["sitl_answer_latency_ms_p50_p99_max"] = [
                    round(float(v) * 1e3, 2) for v in np.percentile(lat, [50, 99, 100])]
        else:
            fig["companion_steps"] = len(st.get("companion_step_s", []))
    px = fig.get("proxy", {})
    fig["proxy_counters"] = {d: {k: px[d][k] for k in ("received", "dropped", "forwarded",
                                                        "overflow", "reordered")}
                             for d in ("a_to_b", "b_to_a") if d in px}
    _report(tmp_path, fig)
    return fig


def _summary(fig: dict) -> dict:
    return {k: v for k, v in fig.items() if k not in ("proxy", "fdd_texts", "sitl_texts")}


def _report(tmp_path, fig: dict) -> None:
    print(f"\nLOSSY-FLIGHT {json.dumps(_summary(fig))}")
    if fig["fdd_texts"]:
        print("  FDD texts:", fig["fdd_texts"])
    if fig["sitl_texts"]:
        print("  SITL texts:", fig["sitl_texts"])
    (tmp_path / "figures.json").write_text(json.dumps(fig, indent=2))
    if path := os.environ.get("QAFTTC_LOSSY_REPORT"):
        with open(path, "a") as fh:
            fh.write(json.dumps(fig) + "\n")


@pytest.mark.parametrize("seed", SEEDS)
def test_e2e_lossy_40pct_each_way_5ms_jitter_30s_hover_no_crash_within_025m_no_detection(
        tmp_path, seed):
    fig = fly_through_proxy(tmp_path, 0.4, seed)
    # the proxy really was lossy: ~40 % each way
    for d in ("a_to_b", "b_to_a"):
        c = fig["proxy"][d]
        assert c["received"] > 50, c
        assert abs(c["dropped"] / c["received"] - 0.4) < 0.1, c
    brief = _summary(fig)
    assert not fig["crash"], f"crashed: {fig['crash_text']} ({brief})"
    # a real flow both ways: the vehicle's states at 50 Hz, and the companion answering (about)
    # every state that reached it
    pc = fig["proxy"]
    assert pc["a_to_b"]["received"] > 0.9 * 50 * FLIGHT_S, brief
    assert pc["b_to_a"]["received"] >= 0.95 * pc["a_to_b"]["forwarded"], brief
    assert fig["position_samples"] >= 0.8 * (FLIGHT_S - SETTLE_S) * 10, brief
    assert fig["max_deviation_m"] <= LIMIT_M, brief
    assert fig["fdd_detections"] == 0 and fig["fdd_statustext_at_gcs"] == 0 and \
        fig["fdd_in_companion_log"] == 0, (fig["fdd_texts"], brief)


@pytest.mark.parametrize("seed", SEEDS)
def test_e2e_lossy_60pct_each_way_records_what_happens(tmp_path, seed):
    """Report only: at 60 % loss the flight has no pass/fail, it must only end in time."""
    fig = fly_through_proxy(tmp_path, 0.6, seed)
    assert fig["proxy"]["a_to_b"]["received"] > 0
    assert fig["wall_s"] <= FLIGHT_S + 2.0
