"""End to end: MAVSDK-Python flies the rigid-body vehicle through a dead motor, as a drone
engineer would: take off, a mission with a speed, ``failure.inject(SYSTEM_MOTOR, OFF, 3)``
mid-mission (MAV_CMD_INJECT_FAILURE: motor 3 at LOE 1.0), the companion gives up yaw and says
so, the vehicle survives (it sinks to the ground and climbs back: docs/design-choices.md,
"Losing a motor: yaw given up") and flies on near where it was, and lands on ``action.land()``;
disarm. ``qafttc-mav sitl --plant rigid_body`` and ``qafttc-mav companion --plant rigid_body``
run as real processes in real time on free loopback ports."""

from __future__ import annotations

import collections
import math
import time

import pytest

pytest.importorskip("mavsdk", minversion="4")

from mavsdk.plugins.action.action import Action  # noqa: E402
from mavsdk.plugins.failure.failure import Failure, FailureResult, FailureType, FailureUnit  # noqa: E402
from mavsdk.plugins.mission.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.telemetry.telemetry import LandedState, Telemetry  # noqa: E402

from e2e_helpers import mavsdk_vehicle, wait_for  # noqa: E402

HOST = "127.0.0.1"
EARTH_R = 6378137.0
pytestmark = pytest.mark.alone          # real time: one at a time, after the parallel part


def test_mavsdk_mission_through_a_dead_motor_on_the_rigid_body(tmp_path, vcfg):
    texts: collections.deque = collections.deque(maxlen=200)
    with mavsdk_vehicle(tmp_path, plant="rigid_body", host=HOST) as (system, procs):
        tel, action, failure, mission = (Telemetry(system), Action(system), Failure(system),
                                         Mission(system))
        sub = tel.subscribe_status_text(lambda st, _ud: texts.append(st.text))
        home = vcfg.home

        def ned():
            return tel.position_velocity_ned().position

        def latlon(north, east):
            return (home.lat_deg + math.degrees(north / EARTH_R),
                    home.lon_deg + math.degrees(east / (EARTH_R * math.cos(math.radians(home.lat_deg)))))

        wait_for(lambda: tel.health_all_ok() and tel.health().is_armable, 10.0, "armable")
        action.arm()
        wait_for(tel.armed, 3.0, "armed")
        action.set_takeoff_altitude(1.5)
        action.takeoff()
        wait_for(lambda: abs(ned().down_m + 1.5) < 0.1, 15.0, "1.5 m altitude")
        nan = float("nan")
        items = []
        for north, east in ((3.0, 0.0), (3.0, 3.0)):
            lat, lon = latlon(north, east)
            items.append(MissionItem(lat, lon, 1.5, 0.5, False, nan, nan,
                                     MissionItem.CameraAction.NONE, nan, nan, 0.3, nan, nan,
                                     MissionItem.VehicleAction.NONE))
        mission.upload_mission(MissionPlan(items))
        mission.start_mission()
        wait_for(lambda: ned().north_m > 1.0, 10.0, "1 m along the first leg")
        at = ned()
        assert failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 3) == FailureResult.SUCCESS
        wait_for(lambda: any("yaw given up" in t for t in texts), 3.0,
                 f"the hand-over's text; got {list(texts)[-6:]}")
        assert any(t.startswith("FDD: motor 3") and "yaw given up" in t for t in texts), texts
        # it survives and flies on: back at the mission's height, near where it was
        lowest, far = 9.9, 0.0
        end = time.monotonic() + 15.0
        while time.monotonic() < end:
            p = ned()
            lowest = min(lowest, -p.down_m)
            far = max(far, math.hypot(p.north_m - at.north_m, p.east_m - at.east_m))
            assert not any("CRASH" in t for t in texts), "; ".join(texts)
            if time.monotonic() > end - 5.0:
                assert abs(p.down_m + 1.5) < 0.5, f"not back at 1.5 m: {p}"
            time.sleep(0.05)
        print("MAVSDK-MOTOR-OFF at", round(at.north_m, 2), round(at.east_m, 2), "lowest",
              round(lowest, 3), "farthest", round(far, 3), "now", ned())
        assert tel.in_air() and far < 5.0, far
        action.land()
        sink = 0.0                      # the descent speed in the last 0.3 m (touch-down)
        end = time.monotonic() + 20.0
        while tel.landed_state() != LandedState.ON_GROUND:
            assert time.monotonic() < end, "not ON_GROUND 20 s after action.land()"
            pv = tel.position_velocity_ned()
            if -pv.position.down_m < 0.3:
                sink = max(sink, pv.velocity.down_m_s)
            time.sleep(0.02)
        print("MAVSDK-MOTOR-LOSS touch-down speed", round(sink, 3))
        assert not any("CRASH" in t for t in texts), list(texts)
        assert sink < 1.0, sink
        action.disarm()
        wait_for(lambda: not tel.armed(), 3.0, "disarmed")
        tel.unsubscribe_status_text(sub)
        procs.check()
