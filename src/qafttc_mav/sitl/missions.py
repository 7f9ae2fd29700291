"""The MISSION_INT protocol (mission type MISSION only): upload, download, clear, set current.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT 0..n-1 (re-requested after 0.5 s, 5 times) ->
MISSION_ITEM_INT (or the legacy MISSION_ITEM) -> MISSION_ACK. Every item is checked before the
mission replaces the old one; the first bad item ends the transfer with the MISSION_ACK that
names the problem (UNSUPPORTED command, UNSUPPORTED_FRAME, INVALID_PARAM5_X/6_Y/7 for a target
outside the geofence) and a STATUSTEXT, and the old mission stays.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT / MISSION_REQUEST n ->
MISSION_ITEM_INT / MISSION_ITEM n, as uploaded. Fence and rally types: count 0, uploads refused.

Items (mission_items in this package, the table in docs/mavlink.md): NAV_WAYPOINT, NAV_TAKEOFF,
NAV_LAND, NAV_RETURN_TO_LAUNCH, NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_DELAY, CONDITION_YAW,
DO_CHANGE_SPEED, DO_JUMP, DO_SET_HOME are flown; camera, gimbal, ROI and servo items are
accepted and skipped (no such hardware, as PX4 does); any other command is UNSUPPORTED. A bad
parameter is INVALID_PARAMn, a DO_JUMP to a missing item INVALID_PARAM1 (checked when the last
item has come). Frames GLOBAL(_INT) (altitude AMSL), GLOBAL_RELATIVE_ALT(_INT), LOCAL_NED,
MISSION (no position). Item 0 as a NAV_WAYPOINT in an absolute GLOBAL frame is the home position
in ArduPilot's convention (QGC WPL files, MAVProxy's ``wp load``): it is stored and read back but
not flown. Progress, as PX4 sends it: MISSION_CURRENT (seq, total, mission_state, mission_mode)
at 1 Hz and on change, MISSION_ITEM_REACHED for every item when it is done (after its hold; a
DO_JUMP never).
"""

from __future__ import annotations

import logging
import math
import time
from functools import partial

from pymavlink.dialects.v20 import common as M

from ..autopilot.modes import Mode
from ..autopilot.common import Refused, check_target
from ..autopilot.mission import BadMission, check_items
from .mission_items import PARAM_CODES, BadItem, RawItem, to_nav_item

__all__ = ["BadItem", "MissionService", "RawItem", "to_nav_item"]

log = logging.getLogger(__name__)
MAX_ITEMS = 200
RETRY_S, RETRIES = 0.5, 5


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
            nav = self.nav_item(raw)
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

    def nav_item(self, raw: RawItem):
        """The NavItem of an item as uploaded, checked against this vehicle's home and geofence
        (mission_items.to_nav_item; raises BadItem). Commands read as items use it too."""
        return to_nav_item(raw, self.v.vcfg.home, partial(check_target, self.v.nav.settings))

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
