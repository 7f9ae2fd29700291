"""The navigator: flight modes and their targets -> the AFTTCS's set-point.

It lives on the vehicle, as PX4's commander and navigator live on the autopilot: ground tools
address modes, missions and commands to the autopilot (component 1), the vehicle is the one that
knows whether it is armed, landed or in failsafe, and the companion stays what the paper makes
it, a tracking controller of a position and yaw reference. Every mode only sets that reference
(``Navigator.target``, NED metres and yaw in rad); the AFTTCS flies the motors in all of them.
The navigator asks the commander (commander.py) to arm and disarm, the land detector
(land_detector.py) whether it has lifted off or landed, and runs the mission (mission.py).

Pure logic on simulated time: no sockets, no MAVLink frames, no truth model (it is given the
vehicle's position estimate). The vehicle's MAVLink services call it.

Landed states (MAVLink's MAV_LANDED_STATE): ON_GROUND (motors idle when armed, the companion's
commands are not applied), TAKEOFF (from a take-off until the take-off altitude is reached, or
the vehicle is ``takeoff_detect_m`` up), IN_AIR, LANDING (LAND, the last leg of RTL, a
mission's NAV_LAND). A vehicle that rests on the ground while landing or descending is
ON_GROUND; COM_DISARM_LAND s later it disarms itself.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from .commander import Commander
from .common import (Landed, NavSettings, Refused, VehicleView, check_target, check_yaw,
                     wrap_yaw)
from .land_detector import LandDetector
from .mission import ItemKind, Mission, NavItem, ReturnPhase
from .modes import Mode

log = logging.getLogger(__name__)


@dataclass
class Navigator:
    settings: NavSettings = field(default_factory=NavSettings)
    mode: Mode = Mode.HOLD
    landed: Landed = Landed.ON_GROUND
    commander: Commander = field(default_factory=Commander)
    mission: Mission = field(default_factory=Mission)
    land_detector: LandDetector = field(default_factory=LandDetector)
    events: list[str] = field(default_factory=list)   # texts for the GCS, drained by the caller
    view: VehicleView | None = None                    # the vehicle at the last step
    takeoff_alt: float = 0.0                           # of the take-off being flown (m)
    _target: tuple[float, float, float, float] | None = None    # see ``target``
    _last_setpoint_t: float | None = None
    _offboard_sp: tuple[float, float, float, float] | None = None
    _next_mode: Mode = Mode.HOLD

    @property
    def target(self) -> tuple[float, float, float, float] | None:
        """North, east, down (m), yaw (rad, wrapped to [-pi, pi]), or None. Commands are
        validated before; a target that is not finite is a bug, raised, never flown."""
        return self._target

    @target.setter
    def target(self, value) -> None:
        if value is not None and not all(math.isfinite(x) for x in value):
            raise ValueError(f"navigator target not finite: {value}")
        self._target = None if value is None else (*map(float, value[:3]), wrap_yaw(value[3]))

    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def flying(self) -> bool:
        return self.armed and self.landed != Landed.ON_GROUND

    @property
    def offboard_stream(self) -> bool:
        v = self.view
        return (self._last_setpoint_t is not None and v is not None and
                v.t - self._last_setpoint_t <= self.settings.stream_fresh_s)

    # ------------------------------------------------------------------ start
    def start(self, view: VehicleView, in_air: bool) -> None:
        """In the air: scripted runs, armed and flying in GUIDED at the start position. On
        the ground: disarmed, in HOLD, no target."""
        self.view = view
        self.commander.armed = in_air
        if in_air:
            self.landed, self.mode = Landed.IN_AIR, Mode.GUIDED
            self.target = (view.north, view.east, view.down, view.yaw)
        else:
            self.landed, self.mode = Landed.ON_GROUND, Mode.HOLD
            self.target = None

    # ------------------------------------------------------------------ helpers
    def say(self, text: str) -> None:
        log.info("navigator: %s", text)
        self.events.append(text)

    @property
    def held_yaw(self) -> float:
        """The yaw a new target keeps: the target's, or the vehicle's without one."""
        return self.target[3] if self.target is not None else self.view.yaw

    def here(self, down: float | None = None, yaw: float | None = None):
        """(north, east, down, yaw) where the vehicle is (down and yaw replaceable)."""
        v = self.view
        return (v.north, v.east, v.down if down is None else down, v.yaw if yaw is None else yaw)

    # ------------------------------------------------------------------ arming
    def arm(self, failures: list[str], force: bool = False) -> None:
        if self.commander.arm(self.view.t, failures, force):
            self.say("Armed")

    def disarm(self, force: bool = False, reason: str | None = None) -> None:
        """Commanded (``reason`` None: refused in the air unless ``force``) or the
        autopilot's own (``reason`` says why)."""
        if reason is None:
            if not self.commander.may_disarm(self.landed == Landed.ON_GROUND, force):
                return
            reason = "Disarmed" + (" (forced)" if force else "")
        self.commander.armed = False
        self.target = None
        self._offboard_sp = None
        if self.view is not None and self.view.contact:
            self.landed = Landed.ON_GROUND
        self.say(reason)

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode: Mode) -> None:
        if mode == self.mode and mode not in (Mode.MISSION,):
            return
        if mode == Mode.OFFBOARD and not self.offboard_stream:
            raise Refused("OFFBOARD denied: no set-point stream")
        if mode == Mode.MISSION and not self.mission.items:
            raise Refused("MISSION denied: no mission")
        if mode == Mode.TAKEOFF:
            self.takeoff(None)
            return
        if mode in (Mode.RTL, Mode.LAND) and not self.flying:
            raise Refused(f"{mode.value} denied: not flying")
        self.enter(mode)

    def enter(self, mode: Mode, hold_at=None) -> None:
        """Switch to ``mode`` (checked by the caller) and set its target. HOLD and GUIDED
        hold where the vehicle is, or at ``hold_at`` (north, east, down, yaw) when given: a
        take-off hands over its own set-point, as PX4's takeoff loiters at the take-off
        point and altitude rather than where the vehicle was when it was declared done."""
        self.mode = mode
        self.say(f"Mode {mode.value}")
        if mode in (Mode.HOLD, Mode.GUIDED):
            if self.flying:
                self.target = hold_at if hold_at is not None else self.here(yaw=self.held_yaw)
        elif mode == Mode.LAND:
            self.land_here()
        elif mode == Mode.RTL:
            self.mission.climb(self, self.held_yaw)
        elif mode == Mode.OFFBOARD:
            if self._offboard_sp is not None:
                self.target = self._offboard_sp
        elif mode == Mode.MISSION:
            self.mission.begin(self)

    def land_here(self) -> None:
        """LAND: descend where the vehicle is."""
        self.land_at(self.view.north, self.view.east)

    def land_at(self, north: float, east: float) -> None:
        """Descend onto (north, east) (NED, m): the target is that point ``land_depth_m``
        below the ground, so the descent also closes what horizontal error is left."""
        self.landed = Landed.LANDING if self.flying else self.landed
        self.target = (north, east, self.settings.land_depth_m, self.held_yaw)

    # ------------------------------------------------------------------ commands
    def takeoff(self, alt: float | None) -> None:       # alt above home (None: MIS_TAKEOFF_ALT)
        if alt is None:
            alt = self.settings.takeoff_alt_m
        elif not math.isfinite(alt):
            raise Refused(f"Takeoff denied: altitude {alt} not finite")
        if not self.armed:
            raise Refused("Takeoff denied: disarmed")
        if self.landed not in (Landed.ON_GROUND, Landed.TAKEOFF):
            raise Refused("Takeoff denied: already flying")
        v = self.view
        check_target(self.settings, v.north, v.east, alt)
        self.takeoff_alt = alt
        self._next_mode = Mode.HOLD
        self.mode = Mode.TAKEOFF
        self.say(f"Mode TAKEOFF to {alt:.2f} m")
        self.landed = Landed.TAKEOFF
        self.target = self.here(down=-alt, yaw=self.held_yaw)

    def reposition(self, north: float, east: float, alt: float, yaw: float | None) -> None:
        """MAV_CMD_DO_REPOSITION / goto: HOLD at the new point."""
        if not self.flying:
            raise Refused("Reposition denied: not flying")
        check_target(self.settings, north, east, alt, yaw)
        if self.mode != Mode.HOLD:
            self.mode = Mode.HOLD
            self.say("Mode HOLD")
        self.target = (north, east, -alt, self.held_yaw if yaw is None else yaw)

    def setpoint(self, north: float, east: float, down: float, yaw: float | None,
                 position: bool = True) -> None:
        """An external (offboard / guided) set-point. Counts towards the OFFBOARD stream
        always; moves the target only in OFFBOARD and GUIDED."""
        v = self.view
        self._last_setpoint_t = v.t
        base = self._offboard_sp or self.target or self.here()
        n, e, d = (north, east, down) if position else base[:3]
        y = base[3] if yaw is None else yaw
        sp = (n, e, d, y)
        check_yaw(yaw)
        if position:
            check_target(self.settings, n, e, -d)
        self._offboard_sp = sp
        if self.mode in (Mode.OFFBOARD, Mode.GUIDED) and self.armed:
            self.target = sp
            if self.landed == Landed.ON_GROUND and -d > self.settings.setpoint_takeoff_m:
                self.landed = Landed.TAKEOFF
                self.takeoff_alt = -d

    # ------------------------------------------------------------------ the step
    def step(self, view: VehicleView) -> None:
        """Advance with the vehicle's estimate at time ``view.t`` (call once per control step)."""
        self.view = view
        s = self.settings
        if view.crashed:
            if self.armed:
                self.disarm(reason="Disarmed: crash")
            return
        self._land_detection(view)
        if not self.armed:
            return
        if self.landed == Landed.TAKEOFF:
            self._takeoff_progress(view)
        if self.landed == Landed.ON_GROUND and self.target is None and \
                self.commander.preflight_expired(view.t, s.disarm_preflight_s):
            self.disarm(reason=f"Disarmed: no take-off within {s.disarm_preflight_s:g} s")
            return
        if self.mode == Mode.OFFBOARD and self._last_setpoint_t is not None and \
                view.t - self._last_setpoint_t > s.offboard_loss_s and self.flying:
            self.say("Failsafe: offboard set-points lost, HOLD")
            self.enter(Mode.HOLD)
        if self.mode == Mode.MISSION:
            self.mission.step(self)
        elif self.mode == Mode.RTL:
            self.mission.return_step(self)

    def _takeoff_progress(self, v: VehicleView) -> None:
        s = self.settings
        if -v.down >= self.takeoff_alt - s.alt_reached_m:
            self.landed = Landed.IN_AIR
            if self.mode == Mode.TAKEOFF:
                # the take-off is done within alt_reached_m of its altitude; the hold that
                # follows keeps the take-off's set-point (its altitude), not the vehicle's
                # position at that moment (which would settle alt_reached_m low)
                self.enter(self._next_mode, hold_at=self.target)
            elif self.mode == Mode.MISSION:
                self.mission.at_takeoff_altitude(self)
        elif -v.down > s.takeoff_detect_m and self.mode not in (Mode.TAKEOFF, Mode.MISSION):
            self.landed = Landed.IN_AIR

    def _land_detection(self, v: VehicleView) -> None:
        """Lift-off and touch-down (land_detector.py); a mission's landing item is reached;
        COM_DISARM_LAND after touch-down with the target on the ground, the vehicle disarms."""
        tg, before = self.target, self.landed
        descending = before == Landed.LANDING or (
            before == Landed.IN_AIR and tg is not None and
            tg[2] >= self.settings.descend_target_down_m)
        self.landed = self.land_detector.update(self.settings, v, before, self.armed, descending)
        if self.landed == Landed.ON_GROUND and before != Landed.ON_GROUND:
            self.say("Landed")
            if self.mode == Mode.MISSION:
                self.mission.at_touchdown(self)
        if self.landed == Landed.ON_GROUND and self.armed and self.target is not None and \
                self.target[2] >= 0.0 and self.land_detector.rested(
                    self.settings, v.t, self.settings.disarm_land_s):
            self.disarm(reason="Disarmed: landed")


__all__ = ["ItemKind", "Landed", "Mission", "NavItem", "NavSettings", "Navigator", "Refused",
           "ReturnPhase", "VehicleView", "check_target", "check_yaw", "wrap_yaw"]
