"""End to end: MAVSDK-Python flies the rigid-body vehicle through a motor loss beyond the
yaw-balanced envelope, as a drone engineer would (issue 17): take off, a mission with a speed,
motor 3 at LOE 0.75 mid-mission (SIM_MOT3_LOE through MAVSDK's Param plugin), the companion gives
up yaw and says so, the vehicle keeps flying near where it was and lands on ``action.land()``;
disarm. ``qafttc-mav sitl --plant rigid_body`` and ``qafttc-mav companion --plant rigid_body``
run as real processes in real time on free loopback ports.

(MAVSDK's Failure plugin's SYSTEM_MOTOR OFF is LOE 1.0: docs/design-choices.md, "Losing a motor:
yaw given up", says why that is not flown yet.)"""

from __future__ import annotations

import collections
import math
import time

import pytest

pytest.importorskip("mavsdk", minversion="4")

from mavsdk.plugins.action.action import Action  # noqa: E402
from mavsdk.plugins.mission.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.param.param import Param  # noqa: E402
from mavsdk.plugins.telemetry.telemetry import LandedState, Telemetry  # noqa: E402

from e2e_helpers import mavsdk_vehicle, wait_for  # noqa: E402

HOST = "127.0.0.1"
EARTH_R = 6378137.0
pytestmark = pytest.mark.alone          # real time: one at a time, after the parallel part


def test_mavsdk_mission_through_a_motor_loss_on_the_rigid_body(tmp_path, vcfg):
    texts: collections.deque = collections.deque(maxlen=200)
    with mavsdk_vehicle(tmp_path, plant="rigid_body", host=HOST) as (system, procs):
        tel, action, param, mission = (Telemetry(system), Action(system), Param(system),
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
        param.set_param_float("SIM_MOT3_LOE", 0.75)
        wait_for(lambda: any("yaw given up" in t for t in texts), 3.0,
                 f"the hand-over's text; got {list(texts)[-6:]}")
        assert any(t.startswith("FDD: motor 3") and "yaw given up" in t for t in texts), texts
        # it keeps flying: within 0.5 m of its height, no crash, the mission goes on or holds
        worst = 0.0
        end = time.monotonic() + 8.0
        while time.monotonic() < end:
            p = ned()
            worst = max(worst, abs(p.down_m + 1.5))
            time.sleep(0.05)
        print("MAVSDK-MOTOR-LOSS at", round(at.north_m, 2), round(at.east_m, 2),
              "worst height error", round(worst, 3), "now", ned())
        assert worst < 0.5, worst
        assert tel.in_air() and not any("CRASH" in t for t in texts), list(texts)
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
