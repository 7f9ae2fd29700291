"""End to end: MAVLink 2 signing with the real MAVProxy (its ``signing`` module, typed under
tmux as in tests/test_e2e_mavproxy.py) against ``qafttc-mav sitl`` + ``qafttc-mav companion``
started with ``--signing-key FILE`` (``qafttc-mav keygen FILE --passphrase RIGHT``).

MAVProxy listens on the SITL's --gcs-remote port. The independent observer is pymavlink on the
SITL's GCS link that *signs* its once-a-second HEARTBEAT with the key (so the SITL keeps it as a
peer) and reads without a key (pymavlink then accepts signed frames without checking them).

One session (module fixture) does the steps in this order, each test checks one of them:

    no_key:        `arm throttle` unsigned: no ACK, not armed, V_SIG grows
    no_key_setup:  `signing setup EVIL` unsigned: the key does not change
    wrong_key:     `signing key WRONG`, `arm throttle`: no ACK, not armed, V_SIG grows
    right_key:     `signing key RIGHT`, `arm throttle` ACCEPTED + armed, `disarm` ACCEPTED
    param:         `param fetch` with the right key; then `signing key WRONG` and
                   `param set MIS_TAKEOFF_ALT 1.7`: no PARAM_VALUE 1.7, V_SIG grows; then
                   `signing key RIGHT` and the same `param set`: the vehicle takes 1.7
    rotate:        `signing setup NEWTEXT` (MAVProxy signs the SETUP_SIGNING with its current
                   key, then switches: mavproxy_signing.cmd_signing_setup) -> "Signing key
                   changed", the key file holds SHA-256(NEWTEXT), the companion follows
                   (HIL_ACTUATOR_CONTROLS go on), `arm throttle` + `takeoff 1.5` + `mode LAND`
    remove:        `signing remove` (an all-zero key, signed): refused, the key stays

A step that fails stops the session; later steps' tests then fail naming it.
"""

from __future__ import annotations

import hashlib
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytest.importorskip("MAVProxy")

from test_e2e_mavproxy import (MAVPROXY, TMUX, MavProxy, Observer, armed,  # noqa: E402
                               StepResults, from_vehicle, run_steps)

if not MAVPROXY.exists() or TMUX is None:
    pytest.skip("needs mavproxy.py next to the interpreter and tmux", allow_module_level=True)

from e2e_helpers import (COMPANION_COMPID, LOCAL, PY, ProcessGroup,  # noqa: E402
                         free_udp_port, pid_str, run_cli)

# run after the parallel part of the suite, alone (the companion's commands through a key rotation
# without a pause of 0.25 s): README, "Quick start"
pytestmark = pytest.mark.alone

RIGHT, WRONG, EVIL, NEW = "qafttc-right", "qafttc-wrong", "qafttc-evil", "qafttc-rotated"
NO_EFFECT_S = 3.0          # how long a refused command gets to show an effect anyway


def sha(text: str) -> bytes:
    return hashlib.sha256(text.encode()).digest()


def now_ts() -> int:
    return int((time.time() - 1420070400) * 100_000)


class SignedObserver(Observer):
    """The observer of tests/test_e2e_mavproxy.py, its HEARTBEATs signed with ``key``."""

    LINK_ID = 42

    def __init__(self, sitl_gcs, key: bytes):
        super().__init__(sitl_gcs)
        self.set_key(key)

    def set_key(self, key: bytes) -> None:
        s = self.client.tx.signing
        s.secret_key, s.link_id, s.sign_outgoing = key, self.LINK_ID, True
        s.timestamp = max(s.timestamp, now_ts())

    def counter(self, name: str, t0: float, timeout: float = 3.0) -> int:
        """The first of the vehicle's NAMED_VALUE_INT ``name`` received at or after ``t0``."""
        _, m = self.wait(lambda m: from_vehicle(m) and pid_str(m.name) == name, timeout,
                         f"NAMED_VALUE_INT {name}", t0, "NAMED_VALUE_INT")
        return int(m.value)

    def count(self, mtype: str, t0: float, t1: float, pred=lambda m: True) -> int:
        return sum(1 for t, m in self.since(t0, mtype) if t <= t1 and pred(m))


@dataclass
class Session(StepResults):
    mavproxy: MavProxy
    observer: SignedObserver
    key_path: Path
    work: Path
    results: dict = field(default_factory=dict)
    failed: tuple[str, str] | None = None
    wall_s: float = 0.0

    def key(self) -> bytes:
        return bytes.fromhex(self.key_path.read_text().strip())


ACK_ARM = r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: \w+"


def _refused_arm(s: Session) -> dict:
    """`arm throttle` that must have no effect: evidence of what happened within NO_EFFECT_S."""
    mp, ob = s.mavproxy, s.observer
    t0 = ob.now()
    sig0 = ob.counter("V_SIG", t0)
    t1 = ob.now()
    off = mp.send("arm throttle")
    time.sleep(NO_EFFECT_S)
    out = mp.output()[off:]
    sig1 = ob.counter("V_SIG", ob.now())
    return {"sig0": sig0, "sig1": sig1,
            "acks": [ln for ln in out.splitlines() if "COMMAND_ACK" in ln],
            "armed_hbs": ob.count("HEARTBEAT", t1, ob.now(),
                                  lambda m: from_vehicle(m) and armed(m)),
            "hbs": ob.count("HEARTBEAT", t1, ob.now(), from_vehicle),
            "texts": ob.texts(t1), "out": out[-1500:]}


def _no_key(s: Session) -> dict:
    return _refused_arm(s)


def _no_key_setup(s: Session) -> dict:
    mp, ob = s.mavproxy, s.observer
    t0 = ob.now()
    sig0 = ob.counter("V_SIG", t0)
    off = mp.send(f"signing setup {EVIL}")
    sent = mp.wait(r"Sent secret_key", 5.0, off, "signing setup")
    time.sleep(NO_EFFECT_S)
    sig1 = ob.counter("V_SIG", ob.now())
    return {"sent": sent, "texts": ob.texts(t0), "key": s.key(), "sig0": sig0, "sig1": sig1,
            "hbs": ob.count("HEARTBEAT", t0, ob.now(), from_vehicle)}


def _wrong_key(s: Session) -> dict:
    mp = s.mavproxy
    off = mp.send(f"signing key {WRONG}")
    mp.wait(r"Setup signing key", 5.0, off, "signing key")
    return _refused_arm(s)


def _arm(s: Session) -> dict:
    mp, ob = s.mavproxy, s.observer
    t0 = ob.now()
    off = mp.send("arm throttle")
    ack = mp.wait(ACK_ARM, 8.0, off, "arm ACK")
    assert "ACCEPTED" in ack, f"MAVProxy: {ack!r}; vehicle: {ob.texts(t0)}"
    _, hb = ob.heartbeat(armed, 5.0, "an armed HEARTBEAT", t0)
    return {"ack": ack, "armed": armed(hb)}


def _disarm(s: Session) -> dict:
    mp, ob = s.mavproxy, s.observer
    t0 = ob.now()
    off = mp.send("disarm")
    ack = mp.wait(ACK_ARM, 8.0, off, "disarm ACK")
    assert "ACCEPTED" in ack, f"MAVProxy: {ack!r}; vehicle: {ob.texts(t0)}"
    _, hb = ob.heartbeat(lambda m: not armed(m), 5.0, "a disarmed HEARTBEAT", t0)
    return {"ack": ack, "armed": armed(hb)}


def _right_key(s: Session) -> dict:
    mp, ob = s.mavproxy, s.observer
    off = mp.send(f"signing key {RIGHT}")
    mp.wait(r"Setup signing key", 5.0, off, "signing key")
    t0 = ob.now()
    sig0 = ob.counter("V_SIG", t0)
    a = _arm(s)
    d = _disarm(s)
    sig1 = ob.counter("V_SIG", ob.now())
    return {"arm": a, "disarm": d, "sig0": sig0, "sig1": sig1}


PARAM, PARAM_VALUE = "MIS_TAKEOFF_ALT", 1.7


def _param_values(ob, t0: float) -> list:
    return [round(m.param_value, 3) for _, m in ob.since(t0, "PARAM_VALUE")
            if from_vehicle(m) and pid_str(m.param_id) == PARAM]


def _param(s: Session) -> dict:
    mp, ob = s.mavproxy, s.observer
    off = mp.send("param fetch")
    fetched = mp.wait(r"Received \d+ parameters", 20.0, off, "param fetch")
    off = mp.send(f"signing key {WRONG}")
    mp.wait(r"Setup signing key", 5.0, off, "signing key")
    t0 = ob.now()
    sig0 = ob.counter("V_SIG", t0)
    mp.send(f"param set {PARAM} {PARAM_VALUE}")
    time.sleep(NO_EFFECT_S)
    wrong_values = _param_values(ob, t0)
    sig1 = ob.counter("V_SIG", ob.now())
    off = mp.send(f"signing key {RIGHT}")
    mp.wait(r"Setup signing key", 5.0, off, "signing key")
    t1 = ob.now()
    mp.send(f"param set {PARAM} {PARAM_VALUE}")
    deadline = time.monotonic() + 5.0
    while PARAM_VALUE not in _param_values(ob, t1) and time.monotonic() < deadline:
        time.sleep(0.1)
    return {"fetched": fetched, "wrong_values": wrong_values, "sig0": sig0, "sig1": sig1,
            "right_values": _param_values(ob, t1), "texts": ob.texts(t0)}


def _rotate(s: Session) -> dict:
    mp, ob = s.mavproxy, s.observer
    t0 = ob.now()
    sig0 = ob.counter("V_SIG", t0)
    off = mp.send(f"signing setup {NEW}")
    sent = mp.wait(r"Sent secret_key", 5.0, off, "signing setup")
    ob.set_key(sha(NEW))                 # the observer's HEARTBEATs follow, or it loses the link
    t_changed, text = ob.wait_text("Signing key changed", 5.0, t0)
    key_mode = stat.S_IMODE(s.key_path.stat().st_mode)
    time.sleep(1.5)
    # The companion follows the key file: its HIL_ACTUATOR_CONTROLS (forwarded by the SITL, one
    # per control step) go on after the change.
    hil_after = ob.count("HIL_ACTUATOR_CONTROLS", t_changed + 0.5, t_changed + 1.5)
    hil_before = ob.count("HIL_ACTUATOR_CONTROLS", t0 - 1.0, t0)
    hil_t = [t for t, _ in ob.since(t0 - 1.0, "HIL_ACTUATOR_CONTROLS") if t <= t_changed + 1.5]
    hil_gap = max((b - a for a, b in zip(hil_t, hil_t[1:])), default=float("inf"))
    comp_hbs = ob.count("HEARTBEAT", t_changed + 0.5, ob.now(),
                        lambda m: m.get_srcComponent() == COMPANION_COMPID)
    sig1 = ob.counter("V_SIG", ob.now())
    a = _arm(s)
    t1 = ob.now()
    off = mp.send("takeoff 1.5")
    ack = mp.wait(r"Got COMMAND_ACK: NAV_TAKEOFF: \w+", 8.0, off, "takeoff ACK")
    assert "ACCEPTED" in ack, f"MAVProxy: {ack!r}; vehicle: {ob.texts(t1)}"
    t_up, pos = ob.position(lambda m: m.z <= -1.2, 10.0, "LOCAL_POSITION_NED z <= -1.2", t1)
    t2 = ob.now()
    off = mp.send("mode LAND")
    land = mp.wait(r"Got COMMAND_ACK: DO_SET_MODE: \w+", 8.0, off, "mode LAND ACK")
    assert "ACCEPTED" in land, f"MAVProxy: {land!r}; vehicle: {ob.texts(t2)}"
    t_dis, _ = ob.heartbeat(lambda m: not armed(m), 20.0, "a disarmed HEARTBEAT", t2)
    return {"sent": sent, "text": text, "key": s.key(), "key_mode": key_mode,
            "hil_before": hil_before, "hil_after": hil_after, "hil_gap_s": hil_gap,
            "comp_hbs": comp_hbs,
            "sig0": sig0, "sig1": sig1, "arm": a, "takeoff_ack": ack, "z": pos.z,
            "climb_s": t_up - t1, "land_ack": land, "land_s": t_dis - t2,
            "texts": ob.texts(t0)}


def _remove(s: Session) -> dict:
    mp, ob = s.mavproxy, s.observer
    t0 = ob.now()
    off = mp.send("signing remove")
    mp.wait(r"Removed signing", 5.0, off, "signing remove")
    _, text = ob.wait_text("SETUP_SIGNING refused", 5.0, t0)
    time.sleep(0.5)
    return {"text": text, "key": s.key(), "texts": ob.texts(t0)}


STEPS = [("no_key", _no_key), ("no_key_setup", _no_key_setup), ("wrong_key", _wrong_key),
         ("right_key", _right_key), ("param", _param), ("rotate", _rotate), ("remove", _remove)]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    work = tmp_path_factory.mktemp("mavproxy_signing")
    key_path = work / "signing.key"
    r = run_cli(["keygen", key_path, "--passphrase", RIGHT])
    assert r.returncode == 0, r.stderr
    ports: set[int] = set()
    while len(ports) < 4:
        ports.add(free_udp_port())
    g, t, o, c = sorted(ports)
    procs = ProcessGroup()
    mavproxy = MavProxy(work, t)
    observer = SignedObserver((LOCAL, g), sha(RIGHT))
    t_start = time.monotonic()
    try:
        mavproxy.start()
        procs.start("sitl", PY + ["sitl", "--speed", "1", "--gcs-bind", f"{LOCAL}:{g}",
                                  "--gcs-remote", f"{LOCAL}:{t}", "--offboard-bind",
                                  f"{LOCAL}:{o}", "--offboard-remote", f"{LOCAL}:{c}",
                                  "--signing-key", str(key_path)], work / "sitl.log")
        procs.start("companion", PY + ["companion", "--bind", f"{LOCAL}:{c}",
                                       "--remote", f"{LOCAL}:{o}",
                                       "--signing-key", str(key_path)], work / "companion.log")
        observer.start()
        s = Session(mavproxy, observer, key_path, work)
        run_steps(s, STEPS, mavproxy, observer, procs, work / "sitl.log")
        s.wall_s = time.monotonic() - t_start
        yield s
    finally:
        mavproxy.stop()
        procs.stop()
        observer.close()


# ------------------------------------------------------------------------------ tests
def test_unsigned_arm_throttle_gets_no_ack_and_does_not_arm(session):
    r = session.step("no_key")
    assert r["hbs"] >= 2, r                      # the observer does hear the vehicle
    assert r["acks"] == [] and r["armed_hbs"] == 0, r


def test_unsigned_frames_are_counted_in_v_sig(session):
    r = session.step("no_key")
    assert r["sig1"] > r["sig0"], r


def test_unsigned_setup_signing_does_not_change_the_key(session):
    r = session.step("no_key_setup")
    assert r["key"] == sha(RIGHT), r
    assert "Signing key changed" not in r["texts"], r
    assert r["sig1"] > r["sig0"], r             # dropped (with the rest) for being unsigned


def test_wrong_key_arm_throttle_gets_no_ack_and_does_not_arm(session):
    r = session.step("wrong_key")
    assert r["hbs"] >= 2, r
    assert r["acks"] == [] and r["armed_hbs"] == 0, r


def test_wrong_key_frames_are_counted_in_v_sig(session):
    r = session.step("wrong_key")
    assert r["sig1"] > r["sig0"], r


def test_right_key_arm_throttle_is_accepted_and_disarm_too(session):
    r = session.step("right_key")
    assert "COMPONENT_ARM_DISARM: ACCEPTED" in r["arm"]["ack"] and r["arm"]["armed"], r
    assert "COMPONENT_ARM_DISARM: ACCEPTED" in r["disarm"]["ack"] and not r["disarm"]["armed"]


def test_right_key_nothing_is_dropped_for_its_signature(session):
    """With MAVProxy, the observer and the companion all signing with the key, V_SIG stands."""
    r = session.step("right_key")
    assert r["sig1"] == r["sig0"], r


def test_wrong_key_param_set_has_no_effect_and_is_counted(session):
    r = session.step("param")
    print(f"MAVPROXY-PARAM wrong key: PARAM_VALUE {PARAM} seen {r['wrong_values']}, V_SIG "
          f"{r['sig0']} -> {r['sig1']}; right key: seen {r['right_values']}")
    assert PARAM_VALUE not in r["wrong_values"], r
    assert r["sig1"] > r["sig0"], r


def test_right_key_param_set_is_applied(session):
    r = session.step("param")
    assert PARAM_VALUE in r["right_values"], r


def test_rotation_the_vehicle_accepts_the_new_key_and_stores_it(session):
    r = session.step("rotate")
    assert r["text"] == "Signing key changed", r
    assert r["key"] == sha(NEW) and r["key_mode"] == 0o600, r


def test_rotation_the_companion_follows_and_keeps_flying(session):
    r = session.step("rotate")
    # one per control step (50 a second here), before and after; no pause through the change
    assert r["hil_before"] >= 40 and r["hil_after"] >= 40, r
    assert r["hil_gap_s"] < 0.25, r
    assert r["comp_hbs"] >= 1, r


def test_rotation_arm_takeoff_land_with_the_new_key(session):
    r = session.step("rotate")
    assert "COMPONENT_ARM_DISARM: ACCEPTED" in r["arm"]["ack"], r
    assert "NAV_TAKEOFF: ACCEPTED" in r["takeoff_ack"] and r["z"] <= -1.2, r
    assert "DO_SET_MODE: ACCEPTED" in r["land_ack"] and r["land_s"] <= 20.0, r


def test_signing_remove_is_refused_and_the_key_stays(session):
    r = session.step("remove")
    assert "all-zero key" in r["text"], r
    assert r["key"] == sha(NEW), r


def test_the_session_takes_under_60_s(session):
    session.step("remove")
    assert session.wall_s < 60.0, session.wall_s

