"""The vehicle's MAVLink services one at a time, without processes or sockets.

A ``Recorder`` link stands where a UdpLink would be: it encodes with pymavlink exactly as the
link does and keeps what was sent. The end-to-end tests (tests/test_e2e_*.py) run the same
services in the real process over real UDP; these check each service's own rules.
"""

from __future__ import annotations

import math
from functools import partial
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import common as M

from qafttc_mav.autopilot.common import check_target
from qafttc_mav.autopilot.navigator import ItemKind, Navigator, VehicleView
from qafttc_mav.sitl.commands import CommandService
from qafttc_mav.sitl.missions import MissionService, RawItem, to_nav_item, BadItem
from qafttc_mav.sitl.params_service import Param, ParamService
from qafttc_mav.params import HomeParams

from recording_link import Recorder

HOME = HomeParams(45.4972, -73.5789, 30.0)


def ground_msg(mtype, **fields):
    """A message as it arrives from a GCS (sysid 255, compid 190)."""
    tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
    enc = getattr(tx, f"{mtype.lower()}_encode")
    msg = enc(**fields)
    return M.MAVLink(None).parse_buffer(msg.pack(tx))[0]


# ------------------------------------------------------------------ parameters
@pytest.fixture
def params():
    said, applied = [], []
    svc = ParamService([Param("A_B", 0.5, 0.0, 1.0, "a"), Param("C_D", 2.0, 1.0, 3.0, "c")],
                       lambda n, v: applied.append((n, v)), lambda t, s: said.append(t),
                       lambda: (link,), clock=lambda: 0.0)
    link = Recorder()
    return svc, link, said, applied


def test_param_list_read_and_set(params):
    svc, link, said, applied = params
    svc.handle(link, ground_msg("PARAM_REQUEST_LIST", target_system=1, target_component=1))
    assert [(m.param_id, m.param_index, m.param_count) for m in link.of("PARAM_VALUE")] == \
        [("A_B", 0, 2), ("C_D", 1, 2)]
    svc.handle(link, ground_msg("PARAM_SET", target_system=1, target_component=1, param_id=b"A_B",
                                param_value=0.25, param_type=M.MAV_PARAM_TYPE_REAL32))
    assert applied == [("A_B", 0.25)] and svc.value("A_B") == 0.25
    assert link.of("PARAM_VALUE")[-1].param_value == 0.25


def test_rejected_param_set_answers_unchanged_value_and_logs_once(params, caplog):
    svc, link, said, applied = params
    for _ in range(6):                      # MAVSDK retries five times
        svc.handle(link, ground_msg("PARAM_SET", target_system=1, target_component=1,
                                    param_id=b"A_B", param_value=7.0,
                                    param_type=M.MAV_PARAM_TYPE_REAL32))
    assert [m.param_value for m in link.of("PARAM_VALUE")] == [0.5] * 6
    assert [m.error for m in link.of("PARAM_ERROR")] == [M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE] * 6
    assert len(said) == 1 and "out of" in said[0]
    assert svc.rejections == 6 and link.counters.rejected == 6 and applied == []


def test_unknown_param_gets_param_error(params):
    svc, link, said, applied = params
    svc.handle(link, ground_msg("PARAM_SET", target_system=1, target_component=1, param_id=b"NOPE",
                                param_value=1.0, param_type=M.MAV_PARAM_TYPE_REAL32))
    assert link.of("PARAM_VALUE") == []
    (err,) = link.of("PARAM_ERROR")
    assert err.error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST and err.target_system == 255


def test_param_not_applicable_is_restored(params):
    svc, link, said, _ = params
    svc.on_set = lambda n, v: (_ for _ in ()).throw(ValueError("no"))
    svc.handle(link, ground_msg("PARAM_SET", target_system=1, target_component=1, param_id=b"C_D",
                                param_value=2.5, param_type=M.MAV_PARAM_TYPE_REAL32))
    assert svc.value("C_D") == 2.0 and link.of("PARAM_VALUE")[-1].param_value == 2.0


# ------------------------------------------------------------------ missions
def fake_vehicle():
    nav = Navigator()
    nav.start(VehicleView(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True), in_air=False)
    gcs = Recorder()
    said = []
    v = SimpleNamespace(nav=nav, vcfg=SimpleNamespace(home=HOME), gcs=gcs,
                        say=lambda t, s=0: said.append(t), said=said)
    v.missions = MissionService(v)
    return v


def item_int(seq, command, frame, x=0, y=0, z=1.5, p=(0, 0, 0, math.nan)):
    return ground_msg("MISSION_ITEM_INT", target_system=1, target_component=1, seq=seq, frame=frame,
                      command=command, current=int(seq == 0), autocontinue=1, param1=p[0],
                      param2=p[1], param3=p[2], param4=p[3], x=x, y=y, z=z, mission_type=0)


def test_mission_upload_download_clear():
    v = fake_vehicle()
    link = v.gcs
    ms = v.missions
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    lat, lon = int(HOME.lat_deg * 1e7) + 90, int(HOME.lon_deg * 1e7)      # ~1 m north
    ms.handle(link, ground_msg("MISSION_COUNT", target_system=1, target_component=1, count=2,
                               mission_type=0))
    assert link.of("MISSION_REQUEST_INT")[-1].seq == 0
    ms.handle(link, item_int(0, M.MAV_CMD_NAV_TAKEOFF, rel))
    assert link.of("MISSION_REQUEST_INT")[-1].seq == 1
    ms.handle(link, item_int(1, M.MAV_CMD_NAV_WAYPOINT, rel, lat, lon, 1.5, (0.5, 0.3, 0, 90.0)))
    assert link.of("MISSION_ACK")[-1].type == M.MAV_MISSION_ACCEPTED
    nav = v.nav.mission.items
    assert [i.kind for i in nav] == [ItemKind.TAKEOFF, ItemKind.WAYPOINT]
    assert nav[1].north == pytest.approx(1.0, abs=0.01) and nav[1].east == pytest.approx(0, abs=1e-6)
    assert nav[1].hold_s == 0.5 and nav[1].radius_m == pytest.approx(0.3)
    assert nav[1].yaw == pytest.approx(math.pi / 2)
    # download reads back what was uploaded
    ms.handle(link, ground_msg("MISSION_REQUEST_LIST", target_system=1, target_component=1,
                               mission_type=0))
    assert link.of("MISSION_COUNT")[-1].count == 2
    ms.handle(link, ground_msg("MISSION_REQUEST_INT", target_system=1, target_component=1, seq=1,
                               mission_type=0))
    back = link.of("MISSION_ITEM_INT")[-1]
    assert (back.seq, back.command, back.x, back.y, back.z) == (1, 16, lat, lon, 1.5)
    ms.handle(link, ground_msg("MISSION_CLEAR_ALL", target_system=1, target_component=1,
                               mission_type=0))
    assert link.of("MISSION_ACK")[-1].type == M.MAV_MISSION_ACCEPTED and v.nav.mission.items == []


def test_bad_mission_item_is_refused_and_the_old_mission_kept():
    v = fake_vehicle()
    link, ms = v.gcs, v.missions
    ms.handle(link, ground_msg("MISSION_COUNT", target_system=1, target_component=1, count=1,
                               mission_type=0))
    ms.handle(link, item_int(0, M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                             int(HOME.lat_deg * 1e7), int(HOME.lon_deg * 1e7), 9.0))
    assert link.of("MISSION_ACK")[-1].type == M.MAV_MISSION_INVALID_PARAM7
    assert v.said and "altitude" in v.said[-1] and v.nav.mission.items == []
    ms.handle(link, ground_msg("MISSION_COUNT", target_system=1, target_component=1, count=1,
                               mission_type=0))
    ms.handle(link, item_int(0, M.MAV_CMD_DO_VTOL_TRANSITION, M.MAV_FRAME_MISSION))
    assert link.of("MISSION_ACK")[-1].type == M.MAV_MISSION_UNSUPPORTED
    assert "command 3000 not supported" in v.said[-1]


def upload(v, items):
    """Upload ``items`` (MISSION_ITEM_INT messages) as a GCS would; the last MISSION_ACK."""
    link, ms = v.gcs, v.missions
    ms.handle(link, ground_msg("MISSION_COUNT", target_system=1, target_component=1,
                               count=len(items), mission_type=0))
    for it in items:
        ms.handle(link, it)
    return link.of("MISSION_ACK")[-1]


REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
LAT, LON = int(HOME.lat_deg * 1e7), int(HOME.lon_deg * 1e7)


def mavsdk_items():
    """What MAVSDK 4 sends for MissionItem(1 m north, 1.5 m, speed_m_s=0.5, yaw_deg=90,
    loiter_time_s=2, camera_action=TAKE_PHOTO, gimbal pitch -45), as its mission_impl builds it."""
    nan, mis = math.nan, M.MAV_FRAME_MISSION
    return [item_int(0, M.MAV_CMD_NAV_WAYPOINT, REL, LAT + 90, LON, 1.5, (0.5, 0.3, 0.0, 90.0)),
            item_int(1, M.MAV_CMD_DO_CHANGE_SPEED, mis, 0, 0, nan, (1.0, 0.5, -1.0, 0.0)),
            item_int(2, M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, mis, 0, 0, 0, (-2, -2, -1, -1)),
            item_int(3, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, mis, 3, 0, 0, (-45, 0, nan, nan)),
            item_int(4, M.MAV_CMD_NAV_DELAY, mis, 0, 0, 0, (2.0, -1, -1, -1)),
            item_int(5, M.MAV_CMD_IMAGE_START_CAPTURE, mis, 0, 0, nan, (0, 0, 1, 0)),
            item_int(6, M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, mis, 0, 0, 0, (-3, -3, -1, -1))]


def test_mavsdk_mission_items_are_accepted_as_px4_reads_them():
    v = fake_vehicle()
    assert upload(v, mavsdk_items()).type == M.MAV_MISSION_ACCEPTED
    nav = v.nav.mission.items
    assert [i.kind for i in nav] == [ItemKind.WAYPOINT, ItemKind.CHANGE_SPEED, ItemKind.SKIP,
                                     ItemKind.SKIP, ItemKind.DELAY, ItemKind.SKIP, ItemKind.SKIP]
    assert nav[0].yaw == pytest.approx(math.pi / 2) and nav[0].hold_s == 0.5
    assert nav[1].speed_mps == 0.5 and not nav[1].vertical
    assert nav[4].hold_s == 2.0
    assert nav[5].label == "IMAGE_START_CAPTURE"


def test_mavsdk_vehicle_actions_take_off_and_land_where_the_item_is():
    """MAVSDK's VehicleAction.TAKEOFF is a NAV_TAKEOFF with NaN params at the item's position;
    LAND a NAV_LAND there with altitude 0; TRANSITION_TO_FW a DO_VTOL_TRANSITION (not a VTOL)."""
    v = fake_vehicle()
    nan = math.nan
    items = [item_int(0, M.MAV_CMD_NAV_TAKEOFF, REL, LAT, LON, 1.5, (nan, nan, nan, nan)),
             item_int(1, M.MAV_CMD_NAV_WAYPOINT, REL, LAT + 90, LON, 1.5, (0.5, 1.0, 0, nan)),
             item_int(2, M.MAV_CMD_NAV_LAND, REL, LAT + 90, LON, 0.0, (nan, nan, nan, nan))]
    assert upload(v, items).type == M.MAV_MISSION_ACCEPTED
    take, _, land = v.nav.mission.items
    assert take.kind == ItemKind.TAKEOFF and take.alt == 1.5 and take.north is None
    assert land.kind == ItemKind.LAND and land.north == pytest.approx(1.0, abs=0.01)
    ack = upload(v, [item_int(0, M.MAV_CMD_DO_VTOL_TRANSITION, M.MAV_FRAME_MISSION, 0, 0, 0,
                              (M.MAV_VTOL_STATE_FW, 0, nan, nan))])
    assert ack.type == M.MAV_MISSION_UNSUPPORTED


def test_qgc_items_loiter_yaw_jump_and_home():
    v = fake_vehicle()
    nan = math.nan
    items = [item_int(0, M.MAV_CMD_NAV_TAKEOFF, REL, 0, 0, 1.5),
             item_int(1, M.MAV_CMD_NAV_WAYPOINT, REL, LAT + 90, LON, 1.5),
             item_int(2, M.MAV_CMD_CONDITION_YAW, REL, 0, 0, 0, (30.0, 15.0, -1.0, 1.0)),
             item_int(3, M.MAV_CMD_NAV_LOITER_TIME, REL, LAT, LON + 128, 1.5, (2.0, 0, 0, nan)),
             item_int(4, M.MAV_CMD_DO_JUMP, REL, 0, 0, 0, (1.0, 2.0, 0, 0)),
             item_int(5, M.MAV_CMD_DO_SET_HOME, REL, 0, 0, 0, (1.0, 0, 0, 0)),
             item_int(6, M.MAV_CMD_DO_CHANGE_SPEED, REL, 0, 0, 0, (1.0, -2.0, -1, 0)),
             item_int(7, M.MAV_CMD_NAV_LOITER_UNLIM, REL, 0, 0, 1.0, (0, 0, 0, 45.0)),
             item_int(8, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, REL, 0, 0, 0)]
    assert upload(v, items).type == M.MAV_MISSION_ACCEPTED
    nav = v.nav.mission.items
    yaw, loiter, jump, home, speed, unlim = nav[2], nav[3], nav[4], nav[5], nav[6], nav[7]
    assert yaw.yaw == pytest.approx(-math.radians(30)) and yaw.yaw_relative
    assert yaw.yaw_rate == pytest.approx(math.radians(15))
    assert loiter.hold_s == 2.0 and loiter.east == pytest.approx(1.0, abs=0.01)
    assert (jump.jump_to, jump.repeat) == (1, 2)
    assert home.kind == ItemKind.SET_HOME and home.north is None
    assert speed.kind == ItemKind.CHANGE_SPEED and speed.speed_mps is None
    assert unlim.north is None and unlim.alt == 1.0 and unlim.yaw == pytest.approx(math.pi / 4)


@pytest.mark.parametrize("item, code, text", [
    (item_int(1, M.MAV_CMD_DO_CHANGE_SPEED, 2, 0, 0, 0, (1.0, math.nan, -1, 0)),
     M.MAV_MISSION_INVALID_PARAM2, "speed nan m/s"),
    (item_int(1, M.MAV_CMD_DO_CHANGE_SPEED, 2, 0, 0, 0, (7.0, 1.0, -1, 0)),
     M.MAV_MISSION_INVALID_PARAM1, "speed type 7"),
    (item_int(1, M.MAV_CMD_NAV_DELAY, 2, 0, 0, 0, (math.nan, -1, -1, -1)),
     M.MAV_MISSION_INVALID_PARAM1, "NAV_DELAY time not finite"),
    (item_int(1, M.MAV_CMD_NAV_DELAY, 2, 0, 0, 0, (-1, 12, 0, 0)),
     M.MAV_MISSION_UNSUPPORTED, "time of day unsupported"),
    (item_int(1, M.MAV_CMD_NAV_LOITER_TIME, REL, LAT, LON, 1.5, (math.nan, 0, 0, 0)),
     M.MAV_MISSION_INVALID_PARAM1, "LOITER_TIME time not finite"),
    (item_int(1, M.MAV_CMD_CONDITION_YAW, 2, 0, 0, 0, (math.inf, 0, 0, 0)),
     M.MAV_MISSION_INVALID_PARAM1, "angle not finite"),
    (item_int(1, M.MAV_CMD_CONDITION_YAW, 2, 0, 0, 0, (10, 0, 0, 3)),
     M.MAV_MISSION_INVALID_PARAM4, "param4 3 not 0 or 1"),
    (item_int(1, M.MAV_CMD_DO_JUMP, 2, 0, 0, 0, (0.5, 1, 0, 0)),
     M.MAV_MISSION_INVALID_PARAM1, "DO_JUMP target 0.5"),
    (item_int(1, M.MAV_CMD_DO_JUMP, 2, 0, 0, 0, (0, -1, 0, 0)),
     M.MAV_MISSION_INVALID_PARAM2, "repeats -1"),
    (item_int(1, M.MAV_CMD_DO_JUMP, 2, 0, 0, 0, (1, 1, 0, 0)),
     M.MAV_MISSION_INVALID_PARAM1, "DO_JUMP to itself"),
    (item_int(1, M.MAV_CMD_DO_JUMP, 2, 0, 0, 0, (9, 1, 0, 0)),
     M.MAV_MISSION_INVALID_PARAM1, "DO_JUMP to 9, no such item"),
    (item_int(1, M.MAV_CMD_DO_SET_HOME, REL, LAT + 9000, LON, 0, (0, 0, 0, 0)),
     M.MAV_MISSION_INVALID_PARAM5_X, "geofence"),
    (item_int(1, 31337, 2, 0, 0, 0, (0, 0, 0, 0)),
     M.MAV_MISSION_UNSUPPORTED, "command 31337 not supported"),
])
def test_bad_items_get_a_mission_ack_naming_them_and_the_old_mission_stays(item, code, text):
    v = fake_vehicle()
    assert upload(v, [item_int(0, M.MAV_CMD_NAV_TAKEOFF, REL, 0, 0, 1.5)]).type == \
        M.MAV_MISSION_ACCEPTED
    before = list(v.nav.mission.items)
    ack = upload(v, [item_int(0, M.MAV_CMD_NAV_TAKEOFF, REL, 0, 0, 1.5), item])
    assert ack.type == code, (ack, v.said)
    assert text in v.said[-1] and len(v.said[-1]) <= 50, v.said      # STATUSTEXT, read whole
    assert v.nav.mission.items == before


def test_mission_current_and_reached_as_px4_sends_them():
    v = fake_vehicle()
    upload(v, mavsdk_items())
    cur = v.missions.current_message(v.gcs.tx)
    assert (cur.seq, cur.total, cur.mission_state, cur.mission_mode) == \
        (0, 7, M.MISSION_STATE_NOT_STARTED, 2)
    v.nav.mission.reached += [1, 2]
    v.missions.step()
    assert [m.seq for m in v.gcs.of("MISSION_ITEM_REACHED")] == [1, 2]


def test_ardupilot_home_item_is_kept_but_not_flown():
    home = RawItem(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 1, 1, (0, 0, 0, 0),
                   int(HOME.lat_deg * 1e7), int(HOME.lon_deg * 1e7), HOME.alt_m)
    nav = Navigator()
    assert to_nav_item(home, HOME, partial(check_target, nav.settings)) is None
    with pytest.raises(BadItem):
        to_nav_item(RawItem(1, 99, M.MAV_CMD_NAV_WAYPOINT, 0, 1, (0, 0, 0, 0), 0, 0, 1.0), HOME,
                    partial(check_target, nav.settings))


# ------------------------------------------------------------------ commands
def test_commands_ack_truthfully():
    v = fake_vehicle()
    v.prearm_failures = lambda: ["no AFTTCS companion"]
    v.streams = SimpleNamespace(message=lambda mid, tx: None, set_interval=lambda mid, us: False)
    cs = CommandService(v)
    link = v.gcs

    def cmd(c, *p):
        p = list(p) + [math.nan] * (7 - len(p))
        cs.handle(link, ground_msg("COMMAND_LONG", target_system=1, target_component=1, command=c,
                                   confirmation=0, param1=p[0], param2=p[1], param3=p[2],
                                   param4=p[3], param5=p[4], param6=p[5], param7=p[6]))
        return link.of("COMMAND_ACK")[-1].result

    assert cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_DENIED
    assert "Arming denied: no AFTTCS companion" in v.said[-1]
    v.prearm_failures = lambda: []
    assert cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED and v.nav.armed
    assert cmd(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, 9.0) == M.MAV_RESULT_DENIED
    assert cmd(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, 1.5) == M.MAV_RESULT_ACCEPTED
    assert v.nav.target[2] == pytest.approx(-1.5)
    assert cmd(M.MAV_CMD_DO_SET_MODE, 1, 0, 0) == M.MAV_RESULT_DENIED       # STABILIZE
    assert cmd(M.MAV_CMD_DO_SET_MODE, math.nan, 4) == M.MAV_RESULT_DENIED   # NaN base mode
    assert cmd(M.MAV_CMD_DO_SET_RELAY, 1, 2) == M.MAV_RESULT_UNSUPPORTED
    assert cmd(M.MAV_CMD_REQUEST_MESSAGE, 9999) == M.MAV_RESULT_UNSUPPORTED
