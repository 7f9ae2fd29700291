"""COMMAND_LONG and COMMAND_INT: one dispatch, every command answered by a truthful COMMAND_ACK.

Both forms are read into one :class:`Cmd` (COMMAND_INT's x/y are lat/lon 1e7 in a global frame;
COMMAND_LONG's param5/6 are degrees). A handler returns a MAV_RESULT; a
:class:`~qafttc_mav.autopilot.navigator.Refused` from the navigator is DENIED, with its reason as
STATUSTEXT. A command the vehicle does not implement is UNSUPPORTED. Only the parameters a
command uses must be finite (MAVSDK sends NaN in the others).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from ..autopilot.mission import ItemKind
from ..autopilot.modes import Mode, decode_do_set_mode
from ..autopilot.navigator import Refused
from ..scenario import PLANTS
from .mission_items import ABS, REL, BadItem, RawItem
from .streams import global_to_ned

log = logging.getLogger(__name__)
FORCE = 21196
# command -> how many leading parameters must be finite
USED = {M.MAV_CMD_REQUEST_MESSAGE: 1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: 1,
        M.MAV_CMD_SET_MESSAGE_INTERVAL: 2, M.MAV_CMD_INJECT_FAILURE: 3,
        M.MAV_CMD_COMPONENT_ARM_DISARM: 1, M.MAV_CMD_USER_1: 1, M.MAV_CMD_DO_SET_MODE: 2,
        M.MAV_CMD_DO_SET_MISSION_CURRENT: 1, M.MAV_CMD_USER_2: 6,
        M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: 1}


@dataclass(frozen=True)
class Cmd:
    command: int
    params: tuple                 # param1..param4
    lat: float | None             # degrees, or None (NaN / not given)
    lon: float | None
    alt: float                    # param7 / z (NaN: not given)
    frame: int | None             # COMMAND_INT's frame; None for COMMAND_LONG
    src: tuple[int, int]

    @classmethod
    def of(cls, msg) -> "Cmd":
        p = (msg.param1, msg.param2, msg.param3, msg.param4)
        if msg.get_type() == "COMMAND_INT":
            lat = msg.x * 1e-7 if msg.frame in ABS + REL else None
            lon = msg.y * 1e-7 if msg.frame in ABS + REL else None
            return cls(msg.command, p, lat, lon, float(msg.z), int(msg.frame),
                       (msg.get_srcSystem(), msg.get_srcComponent()))
        lat = msg.param5 if math.isfinite(msg.param5) else None
        lon = msg.param6 if math.isfinite(msg.param6) else None
        return cls(msg.command, p, lat, lon,
                   float(msg.param7), None, (msg.get_srcSystem(), msg.get_srcComponent()))


def ack_cmd(link, c: Cmd, result, progress=0) -> None:
    link.send(link.tx.command_ack_encode(c.command, result, progress, 0, *c.src))


class CommandService:
    def __init__(self, vehicle):
        self.v = vehicle
        self.handlers = {
            M.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._request_message,
            M.MAV_CMD_GET_HOME_POSITION: self._request_message,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_interval,
            M.MAV_CMD_INJECT_FAILURE: self._inject_failure,
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._arm,
            M.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            M.MAV_CMD_NAV_LAND: lambda link, c: self._mode(Mode.LAND),
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda link, c: self._mode(Mode.RTL),
            M.MAV_CMD_NAV_LOITER_UNLIM: lambda link, c: self._mode(Mode.HOLD),
            M.MAV_CMD_DO_SET_MODE: self._do_set_mode,
            M.MAV_CMD_DO_REPOSITION: self._reposition,
            M.MAV_CMD_MISSION_START: self._mission_start,
            M.MAV_CMD_DO_SET_MISSION_CURRENT: self._mission_current,
            M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._reboot,
            M.MAV_CMD_DO_CHANGE_SPEED: self._as_item,
            M.MAV_CMD_DO_SET_HOME: self._as_item,
            M.MAV_CMD_USER_1: self._hold_clock,
            M.MAV_CMD_USER_2: self._reset_flight,
        }

    def handle(self, link, msg) -> None:
        c = Cmd.of(msg)
        vals = list(c.params) if msg.get_type() == "COMMAND_INT" else [
            msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        used = USED.get(c.command, 0)
        if not all(math.isfinite(x) for x in vals[:used]):
            link.counters.count("rejected", "non-finite command parameter")
            link.quiet.warning("non-finite command parameter", "rejected command %d with non-finite "
                               "parameters %s", c.command, vals[:used])
            self.ack(link, msg, M.MAV_RESULT_DENIED)
            return
        handler = self.handlers.get(c.command)
        if handler is None:
            self.ack(link, msg, M.MAV_RESULT_UNSUPPORTED)
            return
        try:
            result = handler(link, c)
        except Refused as exc:
            log.info("command %d denied: %s", c.command, exc)
            self.v.say(str(exc)[:50], M.MAV_SEVERITY_WARNING)
            result = M.MAV_RESULT_DENIED
        if result is not None:
            self.ack(link, msg, result)

    def ack(self, link, msg, result, progress=0) -> None:
        link.send(link.tx.command_ack_encode(msg.command, result, progress, 0,
                                             msg.get_srcSystem(), msg.get_srcComponent()))


    # ------------------------------------------------------------------ telemetry requests
    def _request_message(self, link, c: Cmd):
        mid = {M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
               M.MAV_CMD_GET_HOME_POSITION: M.MAVLINK_MSG_ID_HOME_POSITION}.get(c.command)
        if mid is None:                   # REQUEST_MESSAGE: param1 is the id (checked finite)
            mid = int(c.params[0])
        out = self.v.streams.message(mid, link.tx)
        if out is None:
            return M.MAV_RESULT_UNSUPPORTED
        ack_cmd(link, c, M.MAV_RESULT_ACCEPTED)      # the ACK first, then the message
        link.send(out)
        return None

    def _set_interval(self, link, c: Cmd):
        ok = self.v.streams.set_interval(int(c.params[0]), c.params[1])
        return M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_UNSUPPORTED

    # ------------------------------------------------------------------ faults
    def _inject_failure(self, link, c: Cmd):
        if not all(float(x).is_integer() for x in c.params[:3]):
            raise Refused("INJECT_FAILURE: non-integer unit, type or motor")
        unit, ftype, inst = (int(x) for x in c.params[:3])
        if unit != M.FAILURE_UNIT_SYSTEM_MOTOR or ftype not in (M.FAILURE_TYPE_OK, M.FAILURE_TYPE_OFF) \
                or not 0 <= inst <= 4:
            return M.MAV_RESULT_UNSUPPORTED
        loe = 1.0 if ftype == M.FAILURE_TYPE_OFF else 0.0
        for m in (range(1, 5) if inst == 0 else (inst,)):
            self.v.set_loe(m, loe)
        return M.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ commander
    def _arm(self, link, c: Cmd):
        force = math.isfinite(c.params[1]) and int(c.params[1]) == FORCE
        nav = self.v.nav
        if c.params[0] >= 0.5:
            nav.arm(self.v.prearm_failures(), force)
        else:
            nav.disarm(force)
        return M.MAV_RESULT_ACCEPTED

    def _mode(self, mode: Mode):
        self.v.nav.set_mode(mode)
        return M.MAV_RESULT_ACCEPTED

    def _do_set_mode(self, link, c: Cmd):
        p3 = c.params[2] if math.isfinite(c.params[2]) else 0.0
        mode = decode_do_set_mode(c.params[0], c.params[1], p3, self.v.nav.offboard_stream)
        if mode is None:
            raise Refused(f"mode {int(c.params[1])}/{int(p3)} not supported")
        return self._mode(mode)

    def _takeoff(self, link, c: Cmd):
        alt = c.alt                       # NaN: the default altitude (MIS_TAKEOFF_ALT)
        if c.frame in ABS and math.isfinite(alt):
            alt -= self.v.vcfg.home.alt_m
        self.v.nav.takeoff(None if math.isnan(alt) else alt)
        return M.MAV_RESULT_ACCEPTED

    def _reposition(self, link, c: Cmd):
        nav = self.v.nav
        here = nav.target or nav.here()
        if c.lat is not None and c.lon is not None:
            north, east = global_to_ned(self.v.vcfg.home, c.lat, c.lon)
        else:
            north, east = here[0], here[1]
        if math.isfinite(c.alt):
            alt = c.alt if c.frame in REL else c.alt - self.v.vcfg.home.alt_m
        else:
            alt = -here[2]
        yaw = None if math.isnan(c.params[3]) else c.params[3]   # NaN: keep the heading
        nav.reposition(north, east, alt, yaw)
        return M.MAV_RESULT_ACCEPTED

    def _as_item(self, link, c: Cmd):
        """DO_CHANGE_SPEED (MAVSDK's Action.set_current_speed) and DO_SET_HOME as commands: read
        as the mission item of the same parameters would be (MissionService.nav_item; a bad one
        is DENIED with the item's reason) and applied at once, as PX4 does."""
        frame = c.frame if c.frame is not None else M.MAV_FRAME_GLOBAL
        lat, lon = (c.lat or 0.0), (c.lon or 0.0)
        raw = RawItem(0, frame, c.command, 0, 1, tuple(c.params), int(round(lat * 1e7)),
                      int(round(lon * 1e7)), c.alt)
        try:
            it = self.v.missions.nav_item(raw)
        except BadItem as exc:
            raise Refused(str(exc).replace("mission item 0: ", "")) from exc
        nav = self.v.nav
        if it.kind == ItemKind.CHANGE_SPEED:
            nav.mission.change_speed(nav, it)
        elif it.kind == ItemKind.SET_HOME:
            nav.mission.set_home(nav, it)
        return M.MAV_RESULT_ACCEPTED            # SKIP: a speed of -1, "no change"

    def _mission_start(self, link, c: Cmd):
        first = c.params[0]
        if math.isfinite(first) and first > 0 and not self.v.missions.set_current(int(first)):
            return M.MAV_RESULT_DENIED
        return self._mode(Mode.MISSION)

    def _mission_current(self, link, c: Cmd):
        return M.MAV_RESULT_ACCEPTED if self.v.missions.set_current(int(c.params[0])) else M.MAV_RESULT_DENIED

    def _reboot(self, link, c: Cmd):
        """PREFLIGHT_REBOOT_SHUTDOWN: param1 = 1 reboots the vehicle (``Sitl.reboot``
        in vehicle.py), disarmed only (DENIED with the reason otherwise); ACCEPTED is sent (at
        once) before the restart, so it is the old boot's last word. param2..4 (onboard
        computer, camera, gimbal: MAVSDK sets them) are ignored: the companion re-synchronises
        by itself. Shutdown (2) and bootloader (3) are UNSUPPORTED."""
        if int(c.params[0]) != 1:
            return M.MAV_RESULT_UNSUPPORTED
        self.v.nav.commander.check_reboot(self.v.nav.flying)       # Refused: DENIED
        ack_cmd(link, c, M.MAV_RESULT_ACCEPTED)
        log.info("reboot requested by %d/%d", *c.src)
        self.v.reboot()
        self.v.say("Rebooted: disarmed on the ground", M.MAV_SEVERITY_NOTICE)
        return None

    # ------------------------------------------------------------------ lockstep clock
    def _reset_flight(self, link, c: Cmd):
        """MAV_CMD_USER_2 (lockstep, while the clock is held): a new flight in the same
        processes. param1 seed, param2 delta A, param3..5 start position x, y, z (model frame,
        z up, m), param6 plant kind (its index in scenario.PLANTS: 0 nonlinear, 1 linear,
        2 rigid_body); sitl.py ``reset_flight``."""
        p1, p2, p3, p4 = c.params
        if c.frame is not None:
            return M.MAV_RESULT_UNSUPPORTED
        z, kind = c.lat, c.lon                  # param5, param6 (Cmd names them lat/lon)
        if kind is None or int(kind) not in range(len(PLANTS)):
            return M.MAV_RESULT_DENIED
        return self.v.reset_flight(int(p1), float(p2), (float(p3), float(p4), float(z)),
                                   PLANTS[int(kind)])

    def _hold_clock(self, link, c: Cmd):
        return self.v.clock.request_hold(link, c)


__all__ = ["CommandService", "Cmd"]
