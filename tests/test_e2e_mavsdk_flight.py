"""End to end: MAVSDK-Python (>= 4, libcmavsdk) flies the vehicle, as a drone engineer would.

``qafttc-mav sitl`` and ``qafttc-mav companion`` run as real processes in real time with no
scenario (the vehicle starts landed and disarmed at home) on free loopback ports; MAVSDK is the
ground station on the SITL's GCS link. One flight, in the order of the issue's "Must show";
each test checks one step and relies on the ones before it (definition order). After the
landing it takes off again, flies 1.4 m away and returns (RTL), to measure where RTL lands.

Time bounds: MAVSDK's blocking calls end on their own (commands 4 x 0.5 s, missions 5 x 0.5 s,
parameters 6 x 0.5 s); every other wait has a deadline.
"""

from __future__ import annotations

import collections
import math
import time

import pytest

pytest.importorskip("mavsdk", minversion="4")

from mavsdk.plugins.action.action import Action  # noqa: E402
from mavsdk.plugins.mission.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.offboard.offboard import Offboard, PositionNedYaw  # noqa: E402
from mavsdk.plugins.param.param import Param  # noqa: E402
from mavsdk.plugins.telemetry.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402

from e2e_helpers import mavsdk_vehicle, wait_for  # noqa: E402

HOST = "127.0.0.1"
EARTH_R = 6378137.0
FIGURES: dict = {}             # what the flight measured, printed at the end (pytest -s)


class Flight:
    def __init__(self, system, home, texts):
        self.system = system
        self.home = home
        self.texts = texts
        self.tel = Telemetry(system)
        self.action = Action(system)
        self.param = Param(system)
        self.offboard = Offboard(system)
        self.mission = Mission(system)

    def ned(self):
        return self.tel.position_velocity_ned().position

    def latlon(self, north: float, east: float):
        h = self.home
        return (h.lat_deg + math.degrees(north / EARTH_R),
                h.lon_deg + math.degrees(east / (EARTH_R * math.cos(math.radians(h.lat_deg)))))

    def dist(self, north, east, down=None):
        p = self.ned()
        d2 = (p.north_m - north) ** 2 + (p.east_m - east) ** 2
        if down is not None:
            d2 += (p.down_m - down) ** 2
        return math.sqrt(d2)


@pytest.fixture(scope="module")
def flight(tmp_path_factory, vcfg):
    texts: collections.deque = collections.deque(maxlen=200)
    with mavsdk_vehicle(tmp_path_factory.mktemp("mavsdk_flight"), host=HOST) as (system, procs):
        f = Flight(system, vcfg.home, texts)
        sub = f.tel.subscribe_status_text(lambda st, _ud: texts.append(st.text))
        yield f
        f.tel.unsubscribe_status_text(sub)
        procs.check()


def test_ready_vehicle_is_healthy_armable_landed_and_disarmed(flight):
    tel = flight.tel
    health = wait_for(lambda: tel.health_all_ok() and tel.health().is_armable and tel.health(),
                      10.0, f"health all ok and armable (last: {tel.health()})")
    assert health.is_global_position_ok and health.is_home_position_ok
    assert not tel.armed()
    wait_for(lambda: tel.landed_state() == LandedState.ON_GROUND, 5.0, "landed_state ON_GROUND")
    assert not tel.in_air()
    assert tel.gps_info().fix_type.name == "FIX_3D"
    assert tel.battery().remaining_percent > 90


def test_arm_and_take_off_to_1p5_m(flight):
    flight.action.arm()
    wait_for(flight.tel.armed, 3.0, "armed")
    flight.action.set_takeoff_altitude(1.5)
    flight.action.takeoff()
    wait_for(flight.tel.in_air, 5.0, "in_air")
    wait_for(lambda: abs(flight.ned().down_m + 1.5) < 0.1, 15.0, "1.5 m altitude")
    wait_for(lambda: flight.tel.flight_mode() == FlightMode.HOLD, 5.0, "HOLD after take-off")
    lo, hi = _hold_altitude(flight)
    FIGURES["takeoff_hold_alt_m"] = (lo, hi)
    print("MAVSDK-FLIGHT take-off hold altitude", lo, hi)
    assert 1.45 <= lo and hi <= 1.55, f"HOLD after take-off at {lo:.3f}-{hi:.3f} m, not 1.5 m"


def _hold_altitude(flight, settle_s: float = 2.0, sample_s: float = 1.0):
    """The altitude's range (m) over ``sample_s`` after ``settle_s`` in HOLD."""
    time.sleep(settle_s)
    alts = []
    end = time.monotonic() + sample_s
    while time.monotonic() < end:
        alts.append(-flight.ned().down_m)
        time.sleep(0.05)
    return round(min(alts), 3), round(max(alts), 3)


def test_goto_location_2_m_north(flight):
    lat, lon = flight.latlon(2.0, 0.0)
    flight.action.goto_location(lat, lon, flight.home.alt_m + 1.5, 0.0)
    t0 = time.monotonic()
    wait_for(lambda: flight.dist(2.0, 0.0, -1.5) < 0.3, 15.0,
             f"arrival within 0.3 m of 2 m north (at {flight.ned()})")
    FIGURES["goto_arrival_s"] = round(time.monotonic() - t0, 2)
    time.sleep(2.0)
    FIGURES["goto_settled_error_m"] = round(flight.dist(2.0, 0.0, -1.5), 3)


def test_motor_fault_while_holding_stays_within_0p4_m(flight):
    flight.param.set_param_float("SIM_MOT3_LOE", 0.3)
    worst = 0.0
    end = time.monotonic() + 6.0
    while time.monotonic() < end:
        worst = max(worst, flight.dist(2.0, 0.0, -1.5))
        time.sleep(0.05)
    FIGURES["fault_worst_deviation_m"] = round(worst, 3)
    assert worst < 0.4, f"deviation {worst:.3f} m during the 6 s after the fault"
    wait_for(lambda: any("FDD: motor 3" in t for t in flight.texts), 2.0,
             f"the FDD's detection in MAVSDK's status texts; got {list(flight.texts)[-8:]}")
    assert flight.dist(2.0, 0.0, -1.5) < 0.4


def test_offboard_moves_1_m_east(flight):
    p = flight.ned()
    flight.offboard.set_position_ned(PositionNedYaw(2.0, 1.0, -1.5, 0.0))
    flight.offboard.start()
    wait_for(lambda: flight.tel.flight_mode() == FlightMode.OFFBOARD, 3.0, "flight mode OFFBOARD")
    wait_for(lambda: flight.dist(2.0, 1.0, -1.5) < 0.2, 10.0,
             f"1 m east of {p.north_m:.2f}, {p.east_m:.2f} (at {flight.ned()})")
    flight.offboard.stop()
    wait_for(lambda: flight.tel.flight_mode() == FlightMode.HOLD, 3.0, "HOLD after offboard")


def square_mission(flight) -> MissionPlan:
    """The square as MAVSDK's own examples write a mission (every field, NaN for "not set"):
    1.0 m/s on the leg after the first corner, 0.4 m/s after the second (with a photo and the
    gimbal pitched down 45 deg: skipped, no such hardware), a 90 deg yaw and a 1 s loiter at the
    third, 1.0 m/s again to the last."""
    nan = float("nan")
    cam, act = MissionItem.CameraAction, MissionItem.VehicleAction
    corners = [((1.0, 0.0), 1.0, cam.NONE, nan, nan), ((1.0, 1.0), 0.4, cam.TAKE_PHOTO, nan, nan),
               ((0.0, 1.0), 1.0, cam.NONE, 1.0, 90.0), ((0.0, 0.0), nan, cam.NONE, nan, nan)]
    items = []
    for (north, east), speed, camera, loiter, yaw in corners:
        lat, lon = flight.latlon(north, east)
        pitch = -45.0 if camera == cam.TAKE_PHOTO else nan
        items.append(MissionItem(lat, lon, 1.5, speed, False, pitch, nan, camera, loiter, nan, 0.3,
                                 yaw, nan, act.NONE))
    return MissionPlan(items)


def test_square_mission_with_speeds_loiter_yaw_and_photo_flies_and_finishes(flight):
    plan = square_mission(flight)
    flight.mission.upload_mission(plan)
    downloaded = flight.mission.download_mission().mission_items
    assert len(downloaded) == 4
    assert [round(it.speed_m_s, 3) for it in downloaded[:3]] == [1.0, 0.4, 1.0]
    assert downloaded[1].camera_action == MissionItem.CameraAction.TAKE_PHOTO
    assert downloaded[1].gimbal_pitch_deg == -45.0
    assert downloaded[2].loiter_time_s == 1.0 and downloaded[2].yaw_deg == 90.0
    flight.mission.start_mission()
    wait_for(lambda: flight.tel.flight_mode() == FlightMode.MISSION, 3.0, "flight mode MISSION")
    t0 = time.monotonic()
    # peak horizontal speed on the two legs in the middle of the square, told apart by where
    # the vehicle is (MAVSDK's progress index shifts after a download that skips gimbal items)
    peak = {"1.0 m/s leg": 0.0, "0.4 m/s leg": 0.0}
    while not flight.mission.is_mission_finished():
        assert time.monotonic() - t0 < 45.0, f"mission not finished ({flight.mission.mission_progress()})"
        pv = flight.tel.position_velocity_ned()
        p, v = pv.position, pv.velocity
        speed = math.hypot(v.north_m_s, v.east_m_s)
        if abs(p.north_m - 1.0) < 0.2 and 0.2 < p.east_m < 0.8:
            peak["1.0 m/s leg"] = max(peak["1.0 m/s leg"], speed)
        elif abs(p.east_m - 1.0) < 0.2 and 0.2 < p.north_m < 0.8:
            peak["0.4 m/s leg"] = max(peak["0.4 m/s leg"], speed)
        time.sleep(0.05)
    FIGURES["mission_s"] = round(time.monotonic() - t0, 1)
    FIGURES["mission_peak_speed"] = {k: round(x, 2) for k, x in peak.items()}
    fast, slow = peak["1.0 m/s leg"], peak["0.4 m/s leg"]
    assert fast > 0.65 and 0.2 < slow < 0.5 and fast > 1.6 * slow, peak
    assert flight.dist(0.0, 0.0, -1.5) < 0.35
    yaw = flight.tel.attitude_euler().yaw_deg
    FIGURES["mission_end_yaw_deg"] = round(yaw, 1)
    assert abs(yaw - 90.0) < 15.0, yaw          # the third corner's yaw, kept to the end
    # DO_CHANGE_SPEED as a command (Action.set_current_speed): ACCEPTED, else MAVSDK raises
    flight.action.set_current_speed(0.8)


def test_land_and_stay_disarmed(flight):
    flight.action.land()
    wait_for(lambda: flight.tel.landed_state() == LandedState.ON_GROUND, 15.0, "ON_GROUND")
    flight.action.disarm()
    wait_for(lambda: not flight.tel.armed(), 3.0, "disarmed")
    time.sleep(2.0)
    assert not flight.tel.armed()
    assert abs(flight.ned().down_m) < 0.05
    FIGURES["fdd_texts"] = [t for t in flight.texts if t.startswith("FDD")]


def test_rtl_from_1_m_away_lands_within_0p05_m_of_home(flight):
    """Up again, 1 m north and 1 m east, RTL: it descends onto home's position (PX4's RTL),
    not where it was when it came within NAV_ACC_RAD (0.2 m) of it; then it disarms itself.
    The hover test's fault is cleared on the ground first: this measures where the navigator
    lands the vehicle. (With SIM_MOT3_LOE 0.3 left in, the companion, restarted on the ground,
    re-estimates it during this short flight, and the vehicle descended 0.036 m off its
    set-point, home, all the way down.)"""
    flight.param.set_param_float("SIM_MOT3_LOE", 0.0)
    flight.action.arm()
    wait_for(flight.tel.armed, 3.0, "armed")
    flight.action.takeoff()
    wait_for(flight.tel.in_air, 5.0, "in the air again")     # and on to 1 m N, 1 m E at once
    lat, lon = flight.latlon(1.0, 1.0)
    flight.action.goto_location(lat, lon, flight.home.alt_m + 1.5, 0.0)
    wait_for(lambda: flight.dist(1.0, 1.0, -1.5) < 0.2, 15.0,
             f"within 0.2 m of 1 m north, 1 m east (at {flight.ned()})")
    flight.action.return_to_launch()
    wait_for(lambda: flight.tel.flight_mode() == FlightMode.RETURN_TO_LAUNCH, 3.0, "mode RTL")
    trace = []                       # (s, distance from home m, altitude m) while returning
    t0 = time.monotonic()

    def landed():
        p = flight.ned()
        trace.append((round(time.monotonic() - t0, 1), round(math.hypot(p.north_m, p.east_m), 3),
                      round(-p.down_m, 3)))
        time.sleep(0.1)
        return flight.tel.landed_state() == LandedState.ON_GROUND

    wait_for(landed, 25.0, f"RTL landed (at {flight.ned()})")
    wait_for(lambda: not flight.tel.armed(), 5.0, "disarmed by itself after the RTL landing")
    d = flight.dist(0.0, 0.0)
    FIGURES["rtl_landing_from_home_m"] = round(d, 3)
    print("MAVSDK-FLIGHT", FIGURES, "RTL trace", trace[::5])
    assert d < 0.05, f"RTL landed {d:.3f} m from home (at {flight.ned()}); trace {trace[::5]}"
    assert abs(flight.ned().down_m) < 0.05
