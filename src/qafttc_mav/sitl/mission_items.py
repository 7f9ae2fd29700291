"""Mission items as uploaded (MISSION_ITEM_INT fields) -> the autopilot's NavItems, checked.

The table of what is flown, skipped and refused is in docs/mavlink.md. A waypoint's lat/lon are
always a position: 0, 0 is the Gulf of Guinea, outside the geofence (INVALID_PARAM5_X), never
"here"; a waypoint that keeps the position is written in the MISSION frame. NAV_LAND at 0, 0 lands
where it is (as ArduPilot reads it). Every value is checked
here, one item at a time; what only the whole mission shows (a DO_JUMP to a missing item) is
checked by ``autopilot.mission.check_items`` when the last item has come. A refusal is a
:class:`BadItem` with the MISSION_ACK result that names the problem and a text short enough for
one STATUSTEXT.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from ..autopilot.common import Refused
from ..autopilot.mission import INSTANT_KINDS, MAX_JUMP_REPEATS, POSITION_KINDS, ItemKind, NavItem
from .streams import global_to_ned

KINDS = {M.MAV_CMD_NAV_WAYPOINT: ItemKind.WAYPOINT, M.MAV_CMD_NAV_TAKEOFF: ItemKind.TAKEOFF,
         M.MAV_CMD_NAV_LAND: ItemKind.LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH: ItemKind.RTL,
         M.MAV_CMD_NAV_LOITER_TIME: ItemKind.LOITER_TIME,
         M.MAV_CMD_NAV_LOITER_UNLIM: ItemKind.LOITER_UNLIM, M.MAV_CMD_NAV_DELAY: ItemKind.DELAY,
         M.MAV_CMD_CONDITION_YAW: ItemKind.CONDITION_YAW,
         M.MAV_CMD_DO_CHANGE_SPEED: ItemKind.CHANGE_SPEED, M.MAV_CMD_DO_JUMP: ItemKind.JUMP,
         M.MAV_CMD_DO_SET_HOME: ItemKind.SET_HOME}
# Accepted and skipped, as PX4 does with no camera, gimbal, servo or parachute to drive
# (PX4's navigator reports these reached at once).
SKIPPED = {M.MAV_CMD_IMAGE_START_CAPTURE: "IMAGE_START_CAPTURE",
           M.MAV_CMD_IMAGE_STOP_CAPTURE: "IMAGE_STOP_CAPTURE",
           M.MAV_CMD_VIDEO_START_CAPTURE: "VIDEO_START_CAPTURE",
           M.MAV_CMD_VIDEO_STOP_CAPTURE: "VIDEO_STOP_CAPTURE",
           M.MAV_CMD_DO_SET_CAM_TRIGG_DIST: "DO_SET_CAM_TRIGG_DIST",
           M.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL: "DO_SET_CAM_TRIGG_INTERVAL",
           M.MAV_CMD_DO_TRIGGER_CONTROL: "DO_TRIGGER_CONTROL",
           M.MAV_CMD_DO_DIGICAM_CONTROL: "DO_DIGICAM_CONTROL",
           M.MAV_CMD_DO_CONTROL_VIDEO: "DO_CONTROL_VIDEO",
           M.MAV_CMD_SET_CAMERA_MODE: "SET_CAMERA_MODE",
           M.MAV_CMD_SET_CAMERA_ZOOM: "SET_CAMERA_ZOOM",
           M.MAV_CMD_SET_CAMERA_FOCUS: "SET_CAMERA_FOCUS",
           M.MAV_CMD_OBLIQUE_SURVEY: "OBLIQUE_SURVEY",
           M.MAV_CMD_DO_MOUNT_CONFIGURE: "DO_MOUNT_CONFIGURE",
           M.MAV_CMD_DO_MOUNT_CONTROL: "DO_MOUNT_CONTROL",
           M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: "DO_GIMBAL_MANAGER_PITCHYAW",
           M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: "DO_GIMBAL_MANAGER_CONFIGURE",
           M.MAV_CMD_DO_SET_ROI: "DO_SET_ROI", M.MAV_CMD_DO_SET_ROI_LOCATION: "DO_SET_ROI_LOCATION",
           M.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET: "DO_SET_ROI_WPNEXT_OFFSET",
           M.MAV_CMD_DO_SET_ROI_NONE: "DO_SET_ROI_NONE",
           M.MAV_CMD_DO_SET_SERVO: "DO_SET_SERVO", M.MAV_CMD_DO_SET_ACTUATOR: "DO_SET_ACTUATOR",
           M.MAV_CMD_DO_LAND_START: "DO_LAND_START"}
ABS = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
REL = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
PARAM_CODES = {1: M.MAV_MISSION_INVALID_PARAM1, 2: M.MAV_MISSION_INVALID_PARAM2,
               3: M.MAV_MISSION_INVALID_PARAM3, 4: M.MAV_MISSION_INVALID_PARAM4,
               5: M.MAV_MISSION_INVALID_PARAM5_X, 6: M.MAV_MISSION_INVALID_PARAM6_Y,
               7: M.MAV_MISSION_INVALID_PARAM7}


@dataclass(frozen=True)
class RawItem:
    """An item as uploaded (MISSION_ITEM_INT fields; x, y are lat/lon 1e7 or local 1e4 m)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float


class BadItem(Exception):
    """An item (or the mission) refused: ``result`` is the MISSION_ACK's MAV_MISSION_RESULT."""

    def __init__(self, result: int, text: str):
        super().__init__(text)
        self.result, self.text = result, text


def _bad(it: RawItem, param: int, text: str) -> BadItem:
    return BadItem(PARAM_CODES[param], f"mission item {it.seq}: {text}")


def _whole(value: float, lo: int, hi: int) -> bool:
    return math.isfinite(value) and value == int(value) and lo <= value <= hi


def _do_item(it: RawItem, kind: ItemKind, home, check) -> NavItem:
    """The items with no position of their own (param5-7 unused but DO_SET_HOME's)."""
    p1, p2, p3, p4 = it.params
    if kind == ItemKind.DELAY:
        if not math.isfinite(p1):
            raise _bad(it, 1, "NAV_DELAY time not finite")
        if p1 < 0:       # -1: wait for the time of day in param2-4
            raise BadItem(M.MAV_MISSION_UNSUPPORTED, f"mission item {it.seq}: NAV_DELAY "
                                                     "time of day unsupported")
        return NavItem(it.seq, kind, hold_s=float(p1))
    if kind == ItemKind.CHANGE_SPEED:
        if not _whole(p1, 0, 3):
            raise _bad(it, 1, f"speed type {p1:g} not 0-3")
        if not math.isfinite(p2) or (p2 <= 0 and p2 not in (-1.0, -2.0)):
            raise _bad(it, 2, f"speed {p2:g} m/s not >0, -1, -2")
        if p2 == -1.0:
            return NavItem(it.seq, kind=ItemKind.SKIP, label="DO_CHANGE_SPEED (no change)")
        return NavItem(it.seq, kind, speed_mps=None if p2 == -2.0 else float(p2),
                       vertical=int(p1) in (2, 3))
    if kind == ItemKind.CONDITION_YAW:
        if not math.isfinite(p1):
            raise _bad(it, 1, "CONDITION_YAW angle not finite")
        if math.isfinite(p2) and p2 < 0:
            raise _bad(it, 2, f"yaw rate {p2:g} deg/s negative")
        direction = 0.0 if not math.isfinite(p3) else p3
        if direction not in (-1.0, 0.0, 1.0):
            raise _bad(it, 3, f"yaw direction {p3:g} not -1, 0, 1")
        relative = 0.0 if not math.isfinite(p4) else p4
        if relative not in (0.0, 1.0):
            raise _bad(it, 4, f"CONDITION_YAW param4 {p4:g} not 0 or 1")
        rate = math.radians(p2) if math.isfinite(p2) and p2 > 0 else None
        if relative:
            yaw = math.radians(p1) * (-1.0 if direction < 0 else 1.0)
        else:
            yaw = math.atan2(math.sin(math.radians(p1)), math.cos(math.radians(p1)))
        return NavItem(it.seq, kind, yaw=yaw, yaw_rate=rate, yaw_relative=bool(relative))
    if kind == ItemKind.JUMP:
        if not _whole(p1, 0, 65535):
            raise _bad(it, 1, f"DO_JUMP target {p1:g} not an item")
        if int(p1) == it.seq:
            raise _bad(it, 1, "DO_JUMP to itself")
        if not _whole(p2, 0, MAX_JUMP_REPEATS):
            raise _bad(it, 2, f"DO_JUMP repeats {p2:g} not 0-{MAX_JUMP_REPEATS}")
        return NavItem(it.seq, kind, jump_to=int(p1), repeat=int(p2))
    # DO_SET_HOME: param1 1 = where the vehicle is, 0 = the position in x, y
    if not _whole(p1, 0, 1):
        raise _bad(it, 1, f"DO_SET_HOME param1 {p1:g} not 0 or 1")
    if p1 == 1:
        return NavItem(it.seq, kind)
    if it.frame not in ABS + REL:
        raise BadItem(M.MAV_MISSION_UNSUPPORTED_FRAME,
                      f"mission item {it.seq}: DO_SET_HOME needs a global frame")
    north, east = global_to_ned(home, it.x * 1e-7, it.y * 1e-7)
    try:
        check(north, east, 1.0)
    except Refused as exc:
        raise _bad(it, 5, str(exc)) from exc
    return NavItem(it.seq, kind, north, east)


def to_nav_item(it: RawItem, home, check) -> NavItem | None:
    """RawItem -> NavItem (None for the ArduPilot home item); raises BadItem."""
    if it.command in SKIPPED:
        return NavItem(it.seq, ItemKind.SKIP, label=SKIPPED[it.command])
    kind = KINDS.get(it.command)
    if kind is None:
        raise BadItem(M.MAV_MISSION_UNSUPPORTED, f"mission item {it.seq}: command {it.command} not supported")
    if kind in INSTANT_KINDS or kind in (ItemKind.DELAY, ItemKind.CONDITION_YAW):
        return _do_item(it, kind, home, check)
    if it.seq == 0 and kind == ItemKind.WAYPOINT and it.frame in ABS:
        return None
    p1, p2, _p3, p4 = it.params
    north = east = alt = None
    positioned = kind in (ItemKind.WAYPOINT, ItemKind.LOITER_TIME)
    if it.frame in ABS or it.frame in REL:
        if it.x != 0 or it.y != 0 or positioned:
            north, east = global_to_ned(home, it.x * 1e-7, it.y * 1e-7)
        if math.isfinite(it.z):
            alt = it.z - home.alt_m if it.frame in ABS else it.z
    elif it.frame == M.MAV_FRAME_LOCAL_NED:
        north, east = it.x * 1e-4, it.y * 1e-4
        alt = -it.z
    elif it.frame != M.MAV_FRAME_MISSION:
        raise BadItem(M.MAV_MISSION_UNSUPPORTED_FRAME, f"mission item {it.seq}: frame {it.frame} not supported")
    if kind in (ItemKind.TAKEOFF, ItemKind.RTL):
        north = east = None
    if kind in (ItemKind.LAND, ItemKind.RTL):
        alt = None
    if kind in POSITION_KINDS and alt is None:
        raise BadItem(M.MAV_MISSION_INVALID_PARAM7, f"mission item {it.seq}: no altitude")
    try:
        if north is not None or alt is not None:
            check(0.0 if north is None else north, 0.0 if east is None else east,
                  alt if alt is not None else 1.0)
    except Refused as exc:
        code = M.MAV_MISSION_INVALID_PARAM7 if "altitude" in str(exc) else M.MAV_MISSION_INVALID_PARAM5_X
        raise BadItem(code, f"mission item {it.seq}: {exc}") from exc
    if kind == ItemKind.LOITER_TIME and not math.isfinite(p1):
        raise _bad(it, 1, "NAV_LOITER_TIME time not finite")
    hold = p1 if kind in (ItemKind.WAYPOINT, ItemKind.LOITER_TIME) and math.isfinite(p1) else 0.0
    if hold < 0:
        raise BadItem(M.MAV_MISSION_INVALID_PARAM1, f"mission item {it.seq}: negative hold time")
    radius = p2 if kind == ItemKind.WAYPOINT and math.isfinite(p2) and p2 > 0 else 0.0
    yawed = kind in (ItemKind.WAYPOINT, ItemKind.LOITER_UNLIM)         # LOITER_TIME's param4 is no yaw
    yaw = math.radians(p4) if yawed and math.isfinite(p4) else None
    return NavItem(it.seq, kind, north, east, alt, hold, radius,
                   None if yaw is None else math.atan2(math.sin(yaw), math.cos(yaw)))
