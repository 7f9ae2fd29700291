"""The MISSION_INT protocol (mission type MISSION only): upload, download, clear, set current.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT 0..n-1 (re-requested after 0.5 s, 5 times) ->
MISSION_ITEM_INT (or the legacy MISSION_ITEM) -> MISSION_ACK. Every item is checked before the
mission replaces the old one; the first bad item ends the transfer with the MISSION_ACK that
names the problem (UNSUPPORTED command, UNSUPPORTED_FRAME, INVALID_PARAM5_X/6_Y/7 for a target
outside the geofence) and a STATUSTEXT, and the old mission stays.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT / MISSION_REQUEST n ->
MISSION_ITEM_INT / MISSION_ITEM n, as uploaded. Fence and rally types: count 0, uploads refused.

Items flown: NAV_WAYPOINT (param1 hold s, param2 acceptance radius m, param4 yaw deg),
NAV_TAKEOFF (altitude), NAV_LAND (lat/lon, 0, 0 = where it is, as ArduPilot reads it),
NAV_RETURN_TO_LAUNCH, NAV_LOITER_TIME (param1 s). A waypoint's lat/lon are always a position:
0, 0 is the Gulf of Guinea, outside the geofence (INVALID_PARAM5_X), never "here"; a waypoint
that keeps the position is written in the MISSION frame. A non-finite x or y is INVALID_PARAM5_X
or INVALID_PARAM6_Y. Frames GLOBAL(_INT) (altitude AMSL), GLOBAL_RELATIVE_ALT(_INT),
LOCAL_NED, MISSION (no position). Item 0 as a NAV_WAYPOINT in an absolute GLOBAL frame is the
home position in ArduPilot's convention (QGC WPL files, MAVProxy's ``wp load``): it is stored
and read back but not flown. Progress: MISSION_CURRENT (seq, total, mission_state) at 1 Hz and
on change, MISSION_ITEM_REACHED for every item reached.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from functools import partial

from pymavlink.dialects.v20 import common as M

from ..autopilot.modes import Mode
from ..autopilot.common import Refused, check_target
from ..autopilot.mission import (INSTANT_KINDS, MAX_JUMP_REPEATS, POSITION_KINDS, BadMission,
                                 ItemKind, NavItem, check_items)
from .streams import global_to_ned

log = logging.getLogger(__name__)
MAX_ITEMS = 200
RETRY_S, RETRIES = 0.5, 5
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


class MissionService:
    def __init__(self, vehicle):
        self.v = vehicle
        self.items: list[RawItem] = []
        self.started = False
        self._up = None       # upload in progress: dict(link, sys, comp, count, got, next, sent, tries)
        self._last_current = None

    # ------------------------------------------------------------------ dispatch
    def handle(self, link, msg) -> bool:
        t = msg.get_type()
        mtype = getattr(msg, "mission_type", 0)
        if t == "MISSION_COUNT":
            self._on_count(link, msg, mtype)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(link, msg)
        elif t == "MISSION_REQUEST_LIST":
            n = len(self.items) if mtype == M.MAV_MISSION_TYPE_MISSION else 0
            link.send(link.tx.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), n, mtype))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._on_request(link, msg, t == "MISSION_REQUEST_INT", mtype)
        elif t == "MISSION_CLEAR_ALL":
            if mtype in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
                self._replace([], [])
                self._ack(link, msg, M.MAV_MISSION_ACCEPTED, mtype)
            else:
                self._ack(link, msg, M.MAV_MISSION_ACCEPTED, mtype)   # nothing stored
        elif t == "MISSION_SET_CURRENT":
            self.set_current(int(msg.seq))
        elif t == "MISSION_ACK":
            pass                                   # the end of a download
        else:
            return False
        return True

    def _ack(self, link, msg, result, mtype=0) -> None:
        link.send(link.tx.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), result, mtype))

    # ------------------------------------------------------------------ upload
    def _on_count(self, link, msg, mtype) -> None:
        if mtype != M.MAV_MISSION_TYPE_MISSION:
            self._ack(link, msg, M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        n = int(msg.count)
        if n > MAX_ITEMS:
            self._ack(link, msg, M.MAV_MISSION_NO_SPACE, mtype)
            return
        if n == 0:
            self._replace([], [])
            self._ack(link, msg, M.MAV_MISSION_ACCEPTED, mtype)
            return
        self._up = dict(link=link, sys=msg.get_srcSystem(), comp=msg.get_srcComponent(), count=n,
                        got=[], nav=[], sent=0.0, tries=0)
        self._request_next()

    def _request_next(self) -> None:
        up = self._up
        up["sent"] = time.monotonic()
        up["link"].send(up["link"].tx.mission_request_int_encode(up["sys"], up["comp"], len(up["got"]),
                                                                 M.MAV_MISSION_TYPE_MISSION))

    def _on_item(self, link, msg) -> None:
        up = self._up
        if up is None or msg.get_srcSystem() != up["sys"] or msg.get_srcComponent() != up["comp"]:
            link.counters.count("rejected", "mission item outside an upload")
            return
        if getattr(msg, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION:
            return
        if msg.seq != len(up["got"]):
            return                      # a duplicate or out of order: the request is repeated
        if msg.get_type() == "MISSION_ITEM":   # float lat/lon (deg) or local metres
            scale = 1e4 if msg.frame == M.MAV_FRAME_LOCAL_NED else 1e7
            for value, code in ((msg.x, M.MAV_MISSION_INVALID_PARAM5_X),
                                (msg.y, M.MAV_MISSION_INVALID_PARAM6_Y)):
                if not (math.isfinite(value) and abs(value * scale) < 2 ** 31):
                    return self._refuse(link, msg, BadItem(code, f"mission item {msg.seq}: "
                                                           f"coordinate {value} not finite"))
            x, y = int(round(msg.x * scale)), int(round(msg.y * scale))
        else:
            x, y = int(msg.x), int(msg.y)
        raw = RawItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                      int(msg.autocontinue), (msg.param1, msg.param2, msg.param3, msg.param4),
                      x, y, float(msg.z))
        try:
            nav = to_nav_item(raw, self.v.vcfg.home, partial(check_target, self.v.nav.settings))
        except BadItem as exc:
            return self._refuse(link, msg, exc)
        up["got"].append(raw)
        up["nav"].append(nav)
        up["tries"] = 0
        if len(up["got"]) < up["count"]:
            self._request_next()
            return
        self._up = None
        try:
            check_items([n for n in up["nav"] if n is not None])
        except BadMission as exc:
            return self._refuse(link, msg, BadItem(PARAM_CODES[exc.param], exc.text))
        self._replace(up["got"], up["nav"])
        self._ack(link, msg, M.MAV_MISSION_ACCEPTED)
        self.v.say(f"Mission of {len(self.items)} items accepted", M.MAV_SEVERITY_INFO)

    def _refuse(self, link, msg, exc: BadItem) -> None:
        """The upload ends with the MISSION_ACK naming the problem; the old mission stays."""
        self._up = None
        link.quiet.warning("mission item refused", "mission upload refused: %s", exc.text)
        self.v.say(exc.text[:50], M.MAV_SEVERITY_WARNING)
        self._ack(link, msg, exc.result)

    def tick(self) -> None:
        """Re-request an item that did not come (wall clock), give up after RETRIES."""
        up = self._up
        if up is None or time.monotonic() - up["sent"] < RETRY_S:
            return
        up["tries"] += 1
        if up["tries"] > RETRIES:
            log.warning("mission upload from %d/%d timed out", up["sys"], up["comp"])
            up["link"].send(up["link"].tx.mission_ack_encode(up["sys"], up["comp"],
                                                             M.MAV_MISSION_OPERATION_CANCELLED, 0))
            self._up = None
            return
        self._request_next()

    def _replace(self, items: list[RawItem], nav: list) -> None:
        """The new mission: the items as uploaded, and as the navigator flies them (converted
        and checked on receipt; None for the ArduPilot home item)."""
        self.items = list(items)
        self.v.nav.mission.load(self.v.nav, [n for n in nav if n is not None])
        self.started = False
        self.send_current()

    # ------------------------------------------------------------------ download
    def _on_request(self, link, msg, as_int: bool, mtype) -> None:
        if mtype != M.MAV_MISSION_TYPE_MISSION or not 0 <= msg.seq < len(self.items):
            self._ack(link, msg, M.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        it = self.items[msg.seq]
        cur = 1 if it.seq == self.v.nav.mission.current else 0
        if as_int:
            out = link.tx.mission_item_int_encode(msg.get_srcSystem(), msg.get_srcComponent(), it.seq,
                                                  it.frame, it.command, cur, it.autocontinue,
                                                  *it.params, it.x, it.y, it.z, mtype)
        else:
            scale = 1e-4 if it.frame == M.MAV_FRAME_LOCAL_NED else 1e-7
            out = link.tx.mission_item_encode(msg.get_srcSystem(), msg.get_srcComponent(), it.seq,
                                              it.frame, it.command, cur, it.autocontinue,
                                              *it.params, it.x * scale, it.y * scale, it.z, mtype)
        link.send(out)

    # ------------------------------------------------------------------ progress
    def set_current(self, seq: int) -> bool:
        try:
            self.v.nav.mission.select(self.v.nav, seq)
        except Refused as exc:
            self.v.say(str(exc)[:50], M.MAV_SEVERITY_WARNING)
            return False
        self.send_current()
        return True

    def state(self) -> int:
        nav = self.v.nav
        if not nav.mission.items:
            return M.MISSION_STATE_NO_MISSION
        if nav.mission.complete:
            return M.MISSION_STATE_COMPLETE
        if nav.mode == Mode.MISSION:
            self.started = True
            return M.MISSION_STATE_ACTIVE
        return M.MISSION_STATE_PAUSED if self.started else M.MISSION_STATE_NOT_STARTED

    def current_message(self, tx):
        # mission_mode as PX4 fills it: 1 flying the mission, 2 suspended (another mode)
        mode = 0 if not self.items else 1 if self.v.nav.mode == Mode.MISSION else 2
        return tx.mission_current_encode(self.v.nav.mission.current, len(self.items), self.state(),
                                         mode)

    def send_current(self) -> None:
        msg = self.current_message(self.v.gcs.tx)
        self._last_current = (msg.seq, msg.total, msg.mission_state)
        self.v.gcs.queue(msg)

    def step(self) -> None:
        """After the navigator's step: MISSION_ITEM_REACHED, and MISSION_CURRENT on change."""
        nav = self.v.nav
        for seq in nav.mission.reached:
            self.v.gcs.queue(self.v.gcs.tx.mission_item_reached_encode(seq))
        nav.mission.reached.clear()
        now = (nav.mission.current, len(self.items), self.state())
        if now != self._last_current:
            self.send_current()
        self.tick()
