"""The navigator: arming, land detection, flight modes and missions -> the AFTTCS's set-point.

It lives on the vehicle, as PX4's commander and navigator live on the autopilot: ground tools
address modes, missions and commands to the autopilot (component 1), the vehicle is the one that
knows whether it is armed, landed or in failsafe, and the companion stays what the paper makes
it, a tracking controller of a position and yaw reference. Every mode only sets that reference
(``Navigator.target``, NED metres and yaw in rad); the AFTTCS flies the motors in all of them.

Pure logic on simulated time: no sockets, no MAVLink frames, no truth model (it is given the
vehicle's position estimate). The MAVLink services (mavlink/commands.py, missions.py) call it.

Landed states (MAVLink's MAV_LANDED_STATE): ON_GROUND (motors idle when armed, the companion's
commands are not applied), TAKEOFF (from a take-off until the take-off altitude is reached, or
the vehicle is 0.3 m up), IN_AIR, LANDING (LAND, the last leg of RTL, a mission's NAV_LAND).
A vehicle on the ground (contact, |vz| < 0.3 m/s for 0.5 s) while landing or descending is
ON_GROUND; COM_DISARM_LAND s later it disarms itself.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

from .modes import Mode

log = logging.getLogger(__name__)


class Landed(enum.IntEnum):       # MAV_LANDED_STATE values
    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class ItemKind(enum.Enum):
    WAYPOINT = "waypoint"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"
    LOITER_TIME = "loiter_time"


@dataclass(frozen=True)
class NavItem:
    """A mission item in local terms. ``pos`` is NED (m) or None (keep the current position);
    ``alt`` is the height above home (m) or None."""

    seq: int
    kind: ItemKind
    north: float | None = None
    east: float | None = None
    alt: float | None = None
    hold_s: float = 0.0
    radius_m: float = 0.0       # 0: NAV_ACC_RAD
    yaw: float | None = None    # rad (NED), None: keep


@dataclass
class NavSettings:
    """Tunable by parameters (names in brackets, see mavlink/params_service.py)."""

    takeoff_alt_m: float = 1.0           # MIS_TAKEOFF_ALT
    rtl_alt_m: float = 1.5               # RTL_RETURN_ALT
    acceptance_radius_m: float = 0.2     # NAV_ACC_RAD
    offboard_loss_s: float = 1.0         # COM_OF_LOSS_T: set-point stream lost -> HOLD
    disarm_land_s: float = 2.0           # COM_DISARM_LAND: disarm this long after touch-down
    disarm_preflight_s: float = 10.0     # COM_DISARM_PRFLT: armed on the ground without take-off
    xy_max_m: float = 5.0                # geofence of commanded targets (the companion's
    alt_min_m: float = 0.3               #   envelope by default)
    alt_max_m: float = 3.0
    land_depth_m: float = 0.3            # LAND aims this far below the ground (the AFTTCS's
    #                                      shaping gives a 0.5 m/s descent)
    stream_fresh_s: float = 0.5          # OFFBOARD needs a set-point younger than this to start


@dataclass
class VehicleView:
    """What the navigator is told of the vehicle each step (the autopilot's estimate)."""

    t: float
    north: float
    east: float
    down: float
    vz_down: float
    yaw: float
    contact: bool              # touching the ground
    crashed: bool = False


class Refused(Exception):
    """A command the navigator does not accept now; the text says why (sent as STATUSTEXT)."""


def wrap_yaw(yaw: float) -> float:
    return math.atan2(math.sin(yaw), math.cos(yaw))          # to [-pi, pi]


def check_yaw(yaw: float | None) -> None:
    """A commanded yaw (rad, None: keep) is finite and within +/-2 pi (beyond: degrees?)."""
    if yaw is not None and not (math.isfinite(yaw) and abs(yaw) <= 2 * math.pi):
        raise Refused(f"yaw {yaw:g} rad beyond +/-2 pi (yaw is in radians)")


@dataclass
class Navigator:
    settings: NavSettings = field(default_factory=NavSettings)
    armed: bool = False
    mode: Mode = Mode.HOLD
    landed: Landed = Landed.ON_GROUND
    _target: tuple[float, float, float, float] | None = None    # see ``target``
    mission: list[NavItem] = field(default_factory=list)
    mission_current: int = 0
    mission_complete: bool = False
    events: list[str] = field(default_factory=list)          # texts for the GCS, drained by the caller
    reached: list[int] = field(default_factory=list)         # MISSION_ITEM_REACHED seqs to send
    _view: VehicleView | None = None
    _ground_since: float | None = None
    _armed_since: float | None = None
    _last_setpoint_t: float | None = None
    _offboard_sp: tuple[float, float, float, float] | None = None
    _item_reached_t: float | None = None
    _rtl_phase: str = ""
    _takeoff_alt: float = 0.0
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

    # ------------------------------------------------------------------ start
    def start_in_air(self, view: VehicleView) -> None:
        """Scripted runs: armed, flying, in GUIDED at the start position."""
        self._view = view
        self.armed, self.landed, self.mode = True, Landed.IN_AIR, Mode.GUIDED
        self.target = (view.north, view.east, view.down, view.yaw)

    def start_landed(self, view: VehicleView) -> None:
        self._view = view
        self.armed, self.landed, self.mode = False, Landed.ON_GROUND, Mode.HOLD
        self.target = None

    # ------------------------------------------------------------------ helpers
    def _say(self, text: str) -> None:
        log.info("navigator: %s", text)
        self.events.append(text)

    def here(self, down: float | None = None, yaw: float | None = None):
        """(north, east, down, yaw) where the vehicle is (down and yaw replaceable)."""
        v = self._view
        return (v.north, v.east, v.down if down is None else down, v.yaw if yaw is None else yaw)

    def _yaw(self) -> float:
        return self.target[3] if self.target is not None else self._view.yaw

    def check_target(self, north: float, east: float, alt: float, yaw: float | None = None):
        s = self.settings
        if not all(math.isfinite(v) for v in (north, east, alt)):
            raise Refused("target not finite")
        check_yaw(yaw)
        if abs(north) > s.xy_max_m or abs(east) > s.xy_max_m:
            raise Refused(f"target beyond the {s.xy_max_m:g} m geofence")
        if not s.alt_min_m <= alt <= s.alt_max_m:
            raise Refused(f"altitude {alt:.2f} m outside [{s.alt_min_m:g}, {s.alt_max_m:g}] m")

    @property
    def flying(self) -> bool:
        return self.armed and self.landed != Landed.ON_GROUND

    @property
    def offboard_stream(self) -> bool:
        v = self._view
        return (self._last_setpoint_t is not None and v is not None and
                v.t - self._last_setpoint_t <= self.settings.stream_fresh_s)

    # ------------------------------------------------------------------ arming
    def prearm_failures(self, companion_ok: bool, battery_ok: bool) -> list[str]:
        v = self._view
        out = []
        if v is None or v.crashed:
            out.append("vehicle crashed")
        if not companion_ok:
            out.append("no AFTTCS companion")
        if not battery_ok:
            out.append("battery low")
        if v is not None and not v.contact:
            out.append("not on the ground")
        return out

    def arm(self, failures: list[str], force: bool = False) -> None:
        if self.armed:
            return
        if failures and not force:
            raise Refused("Arming denied: " + ", ".join(failures))
        self.armed = True
        self._armed_since = self._view.t
        self._say("Armed")

    def disarm(self, force: bool = False) -> None:
        if not self.armed:
            return
        if self.landed != Landed.ON_GROUND and not force:
            raise Refused("Disarming denied: in the air (force with 21196)")
        self._disarm("Disarmed" + (" (forced)" if force else ""))

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.target = None
        self._offboard_sp = None
        if self._view is not None and self._view.contact:
            self.landed = Landed.ON_GROUND
        self._say(text)

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode: Mode) -> None:
        if mode == self.mode and mode not in (Mode.MISSION,):
            return
        if mode == Mode.OFFBOARD and not self.offboard_stream:
            raise Refused("OFFBOARD denied: no set-point stream")
        if mode == Mode.MISSION and not self.mission:
            raise Refused("MISSION denied: no mission")
        if mode == Mode.TAKEOFF:
            self.takeoff(None)
            return
        if mode in (Mode.RTL, Mode.LAND) and not self.flying:
            raise Refused(f"{mode.value} denied: not flying")
        self._enter(mode)

    def _enter(self, mode: Mode) -> None:
        self.mode = mode
        self._say(f"Mode {mode.value}")
        if mode == Mode.HOLD:
            if self.flying:
                self.target = self.here(yaw=self._yaw())
        elif mode == Mode.LAND:
            self._land_here()
        elif mode == Mode.RTL:
            self._rtl_phase = "climb"
            alt = max(-self._view.down, self.settings.rtl_alt_m)
            self.target = self.here(down=-alt, yaw=self._yaw())
        elif mode == Mode.OFFBOARD:
            if self._offboard_sp is not None:
                self.target = self._offboard_sp
        elif mode == Mode.GUIDED:
            if self.flying:
                self.target = self.here(yaw=self._yaw())
        elif mode == Mode.MISSION:
            if self.mission_complete or self.mission_current >= len(self.mission):
                self.mission_current = self.mission[0].seq if self.mission else 0
                self.mission_complete = False
            self._item_reached_t = None
            self._start_item()

    def _land_here(self) -> None:
        self.landed = Landed.LANDING if self.flying else self.landed
        self.target = self.here(down=self.settings.land_depth_m, yaw=self._yaw())

    # ------------------------------------------------------------------ failsafe
    def failsafe_land(self, hold: bool = False):
        """The vehicle's failsafe takes over (companion lost): LAND, or first HOLD (``hold``:
        the delay before the failsafe action, PX4's COM_FAIL_ACT_T), remembering what it
        interrupted. Returns that (mode, target, landed) for :meth:`resume_after_failsafe`."""
        saved = (self.mode, self.target, self.landed)
        want = Mode.HOLD if hold else Mode.LAND
        if self.flying and self.mode != want:
            self._enter(want)
        return saved

    def resume_after_failsafe(self, saved) -> Mode | None:
        """The companion is back. Still in the air: back to the interrupted mode and target
        (returned). Landed meanwhile: it stays landed (and disarms) until commanded (None)."""
        if saved is None or not self.flying:
            return None
        mode, target, landed = saved
        self.mode, self.target = mode, target
        self.landed = Landed.IN_AIR if landed == Landed.LANDING and mode != Mode.LAND else (
            landed if landed != Landed.ON_GROUND else Landed.IN_AIR)
        self._say(f"Mode {mode.value} (resumed)")
        return mode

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
        v = self._view
        self.check_target(v.north, v.east, alt)
        self._takeoff_alt = alt
        self._next_mode = Mode.HOLD
        self.mode = Mode.TAKEOFF
        self._say(f"Mode TAKEOFF to {alt:.2f} m")
        self.landed = Landed.TAKEOFF
        self.target = self.here(down=-alt, yaw=self._yaw())

    def reposition(self, north: float, east: float, alt: float, yaw: float | None) -> None:
        """MAV_CMD_DO_REPOSITION / goto: HOLD at the new point."""
        if not self.flying:
            raise Refused("Reposition denied: not flying")
        self.check_target(north, east, alt, yaw)
        if self.mode != Mode.HOLD:
            self.mode = Mode.HOLD
            self._say("Mode HOLD")
        self.target = (north, east, -alt, self._yaw() if yaw is None else yaw)

    def setpoint(self, north: float, east: float, down: float, yaw: float | None,
                 position: bool = True) -> None:
        """An external (offboard / guided) set-point. Counts towards the OFFBOARD stream
        always; moves the target only in OFFBOARD and GUIDED."""
        v = self._view
        self._last_setpoint_t = v.t
        base = self._offboard_sp or self.target or self.here()
        n, e, d = (north, east, down) if position else base[:3]
        y = base[3] if yaw is None else yaw
        sp = (n, e, d, y)
        check_yaw(yaw)
        if position:
            self.check_target(n, e, -d)
        self._offboard_sp = sp
        if self.mode in (Mode.OFFBOARD, Mode.GUIDED) and self.armed:
            self.target = sp
            if self.landed == Landed.ON_GROUND and -d > 0.2:
                self.landed = Landed.TAKEOFF
                self._takeoff_alt = -d

    # ------------------------------------------------------------------ missions
    def set_mission(self, items: list[NavItem]) -> None:
        if self.mode == Mode.MISSION:
            self._enter(Mode.HOLD)
        self.mission = list(items)
        self.mission_current = items[0].seq if items else 0
        self.mission_complete = False

    def set_current(self, seq: int) -> None:
        if not any(it.seq == seq for it in self.mission):
            raise Refused(f"no mission item {seq}")
        self.mission_current = seq
        self.mission_complete = False
        if self.mode == Mode.MISSION:
            self._item_reached_t = None
            self._start_item()

    def _item(self) -> NavItem | None:
        for it in self.mission:
            if it.seq == self.mission_current:
                return it
        return None

    def _start_item(self) -> None:
        it = self._item()
        if it is None:
            self._mission_done()
            return
        v = self._view
        cur = self.target or self.here()
        yaw = cur[3] if it.yaw is None else it.yaw
        n = v.north if it.north is None else it.north
        e = v.east if it.east is None else it.east
        if it.kind == ItemKind.TAKEOFF:
            alt = self.settings.takeoff_alt_m if it.alt is None else it.alt
            if self.landed in (Landed.ON_GROUND, Landed.TAKEOFF):
                if not self.armed:
                    return
                self.landed = Landed.TAKEOFF
                self._takeoff_alt = alt
                self.target = (v.north, v.east, -alt, yaw)
            else:
                self.target = (cur[0], cur[1], -alt, yaw)
        elif it.kind in (ItemKind.WAYPOINT, ItemKind.LOITER_TIME):
            alt = -cur[2] if it.alt is None else it.alt
            if self.landed in (Landed.ON_GROUND, Landed.TAKEOFF):
                # take off vertically to the item's altitude first
                self.landed = Landed.TAKEOFF
                self._takeoff_alt = alt
                self.target = (v.north, v.east, -alt, yaw)
            else:
                self.target = (n, e, -alt, yaw)
        elif it.kind == ItemKind.LAND:
            self._rtl_phase = "approach" if (it.north is not None) else "descend"
            if self._rtl_phase == "approach":
                self.target = (n, e, cur[2], yaw)
            else:
                self._land_here()
        elif it.kind == ItemKind.RTL:
            self._rtl_phase = "climb"
            alt = max(-v.down, self.settings.rtl_alt_m)
            self.target = (v.north, v.east, -alt, yaw)

    def _mission_done(self) -> None:
        if not self.mission_complete:
            self.mission_complete = True
            self._say("Mission complete")

    def _advance_item(self) -> None:
        seqs = [it.seq for it in self.mission]
        i = seqs.index(self.mission_current)
        self._item_reached_t = None
        if i + 1 < len(seqs):
            self.mission_current = seqs[i + 1]
            self._start_item()
        else:
            self._mission_done()

    def _near(self, radius: float, horizontal_only: bool = False) -> bool:
        v, tg = self._view, self.target
        d2 = (v.north - tg[0]) ** 2 + (v.east - tg[1]) ** 2
        if not horizontal_only:
            d2 += (v.down - tg[2]) ** 2
        return d2 <= radius * radius

    def _mission_step(self) -> None:
        it = self._item()
        if it is None or self.mission_complete or self.target is None:
            return
        v = self._view
        radius = it.radius_m if it.radius_m > 0 else self.settings.acceptance_radius_m
        if it.kind in (ItemKind.WAYPOINT, ItemKind.LOITER_TIME, ItemKind.TAKEOFF):
            if self.landed == Landed.TAKEOFF:
                return                     # _takeoff_progress moves it on
            if self._item_reached_t is None:
                if self._near(radius):
                    self._item_reached_t = v.t
                    self.reached.append(it.seq)
                return
            if v.t - self._item_reached_t + 1e-9 >= it.hold_s:
                self._advance_item()
        elif it.kind in (ItemKind.LAND, ItemKind.RTL):
            self._return_step(it)

    def _return_step(self, it: NavItem | None) -> None:
        """RTL (mode or item) and a mission NAV_LAND: climb, fly, descend."""
        v, tg = self._view, self.target
        if self._rtl_phase == "climb" and abs(v.down - tg[2]) < 0.1:
            self._rtl_phase = "approach"
            self.target = (0.0, 0.0, tg[2], tg[3])
        elif self._rtl_phase == "approach" and self._near(self.settings.acceptance_radius_m, True):
            self._rtl_phase = "descend"
            self._land_here()

    # ------------------------------------------------------------------ the step
    def step(self, view: VehicleView) -> None:
        """Advance with the vehicle's estimate at time ``view.t`` (call once per control step)."""
        self._view = view
        s = self.settings
        if view.crashed:
            if self.armed:
                self._disarm("Disarmed: crash")
            return
        self._detect_landing(view)
        if not self.armed:
            return
        if self.landed == Landed.TAKEOFF:
            self._takeoff_progress(view)
        if self.landed == Landed.ON_GROUND and self._armed_since is not None and \
                view.t - self._armed_since > s.disarm_preflight_s and self.target is None:
            self._disarm(f"Disarmed: no take-off within {s.disarm_preflight_s:g} s")
            return
        if self.mode == Mode.OFFBOARD and self._last_setpoint_t is not None and \
                view.t - self._last_setpoint_t > s.offboard_loss_s and self.flying:
            self._say("Failsafe: offboard set-points lost, HOLD")
            self._enter(Mode.HOLD)
        if self.mode == Mode.MISSION:
            self._mission_step()
        elif self.mode == Mode.RTL:
            self._return_step(None)

    def _takeoff_progress(self, v: VehicleView) -> None:
        if -v.down >= self._takeoff_alt - 0.1:
            self.landed = Landed.IN_AIR
            if self.mode == Mode.TAKEOFF:
                self._enter(self._next_mode)
            elif self.mode == Mode.MISSION:
                it = self._item()
                if it is not None and it.kind == ItemKind.TAKEOFF:
                    self.reached.append(it.seq)
                    self._advance_item()
                else:
                    self._start_item()      # now fly to the waypoint itself
        elif -v.down > 0.3 and self.mode not in (Mode.TAKEOFF, Mode.MISSION):
            self.landed = Landed.IN_AIR

    def _detect_landing(self, v: VehicleView) -> None:
        s = self.settings
        resting = v.contact and abs(v.vz_down) < 0.3
        if not resting:
            self._ground_since = None
            if not v.contact and self.landed == Landed.ON_GROUND and self.armed:
                self.landed = Landed.TAKEOFF
            return
        if self._ground_since is None:
            self._ground_since = v.t
        descending = self.landed == Landed.LANDING or (
            self.landed == Landed.IN_AIR and self.target is not None and self.target[2] >= -0.05)
        if self.landed != Landed.ON_GROUND and descending and v.t - self._ground_since >= 0.5:
            self.landed = Landed.ON_GROUND
            self._say("Landed")
            if self.mode == Mode.MISSION:
                it = self._item()
                if it is not None:
                    self.reached.append(it.seq)
                self._advance_item()
        if self.landed == Landed.ON_GROUND and self.armed and self.target is not None and self.target[2] >= 0.0 \
                and v.t - self._ground_since >= 0.5 + s.disarm_land_s:
            self._disarm("Disarmed: landed")
