"""End to end with the real MAVProxy (under tmux, as tests/test_e2e_mavproxy.py drives it): a
mistyped reposition (``long DO_REPOSITION -1 0 0 90 nan nan nan``: yaw 90 meant as degrees;
MAVLink's is radians) is DENIED with the reason, and ``mode land`` then lands the vehicle."""

from __future__ import annotations

import time

import pytest

pytest.importorskip("MAVProxy")

from test_e2e_mavproxy import MAVPROXY, TMUX, MavProxy, Observer, from_vehicle  # noqa: E402

if not MAVPROXY.exists() or TMUX is None:
    pytest.skip("needs mavproxy.py next to the interpreter and tmux", allow_module_level=True)

from e2e_helpers import LOCAL, PY, M, ProcessGroup, free_udp_port  # noqa: E402


def test_mavproxy_mistyped_reposition_then_mode_land_lands(tmp_path):
    g, t, o, c = (free_udp_port() for _ in range(4))
    procs = ProcessGroup()
    mp = MavProxy(tmp_path, t)
    ob = Observer((LOCAL, g))
    try:
        mp.start()
        procs.start("sitl", PY + ["sitl", "--speed", "1", "--scenario", "hover", "--gcs-bind",
                                  f"{LOCAL}:{g}", "--gcs-remote", f"{LOCAL}:{t}",
                                  "--offboard-bind", f"{LOCAL}:{o}", "--offboard-remote",
                                  f"{LOCAL}:{c}"], tmp_path / "sitl.log")
        procs.start("companion", PY + ["companion", "--bind", f"{LOCAL}:{c}", "--remote",
                                       f"{LOCAL}:{o}"], tmp_path / "companion.log")
        ob.start()
        ob.wait(lambda m: m.get_type() == "HIL_ACTUATOR_CONTROLS", 30.0, "companion commands",
                0.0)
        mp.wait(r"Detected vehicle 1:1", 30.0, 0, "MAVProxy sees the vehicle")
        t0 = ob.now()
        off = mp.send("long DO_REPOSITION -1 0 0 90 nan nan nan")
        ack = mp.wait(r"Got COMMAND_ACK: DO_REPOSITION: \w+", 8.0, off, "reposition ACK")
        assert "DENIED" in ack, ack
        ob.wait_text("yaw 90 rad beyond", 5.0, t0)
        off = mp.send("mode land")
        ob.wait_text("Mode LAND", 8.0, t0)
        ob.wait_text("Landed", 20.0, t0)
        _, pos = ob.position(lambda m: m.z > -0.05, 1.0, "on the ground", t0)
        texts = ob.texts(t0)
        print(f"MAVPROXY `long DO_REPOSITION -1 0 0 90 nan nan nan`: {ack.strip()}; then "
              f"`mode land`: landed at z {pos.z:.3f} m; vehicle texts {texts}")
        assert not [x for x in texts if "CRASH" in x]
        assert not [m for _, m in ob.since(t0, "HEARTBEAT")
                    if from_vehicle(m) and m.system_status == M.MAV_STATE_EMERGENCY]
    finally:
        mp.stop()
        ob.close()
        procs.stop()
        time.sleep(0.1)
