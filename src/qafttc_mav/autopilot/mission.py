"""The mission (as PX4's navigator runs one) and the return legs RTL shares with it.

Items are in local terms (:class:`NavItem`); the mission turns the current one into the
navigator's target and moves on when it is done: a position item when it is reached (within its
radius or NAV_ACC_RAD, and its yaw, if it has one, within ``yaw_reached_rad``), then held for its
hold time; TAKEOFF at its altitude; LAND on the ground; DELAY after its time where the vehicle
is; CONDITION_YAW once turned on the spot; LOITER_UNLIM never (the operator moves on).
The "do" items take no time, as in PX4: CHANGE_SPEED sets the cruise speed of the legs after it
(clamped to the companion's reference shaping, ``NavSettings.max_speed_*``), JUMP goes back a
bounded number of times (its counters reset when the mission is loaded or starts again),
SET_HOME moves the home RTL returns to, SKIP (camera, gimbal and other items without hardware
here) does nothing. Every item done is put in ``reached`` (the adapter sends
MISSION_ITEM_REACHED) when it is done, as PX4 reports it: after the hold, never for a JUMP.

Without a CHANGE_SPEED the target steps to the item's position and the companion's reference
shaping sets the speed (1 m/s per axis). With one, the target is a point moving along the
straight leg at the cruise speed (horizontal) and at most the vertical speed.

A return (RTL, the mode or an item, and a NAV_LAND with a position) flies :class:`ReturnPhase`
CLIMB (to RTL_RETURN_ALT, or stays higher), APPROACH (horizontally, to ``home``, until within
NAV_ACC_RAD) and DESCEND (onto the landing point's horizontal position: the set-point keeps it
while the vehicle descends). Every method is given the navigator whose target it sets."""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field
from typing import Protocol

from .common import Landed, NavSettings, Refused, VehicleView, wrap_yaw
from .modes import Mode

log = logging.getLogger(__name__)


class ItemKind(enum.Enum):
    WAYPOINT = "waypoint"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"
    LOITER_TIME = "loiter_time"
    LOITER_UNLIM = "loiter_unlim"
    DELAY = "delay"                    # hold where it is for hold_s
    CONDITION_YAW = "condition_yaw"    # turn on the spot (yaw, yaw_rate, yaw_relative)
    CHANGE_SPEED = "change_speed"      # cruise speed of the legs after it (speed_mps)
    JUMP = "jump"                      # back to jump_to, repeat times
    SET_HOME = "set_home"              # RTL's home: north, east (None: where the vehicle is)
    SKIP = "skip"                      # accepted, nothing to do here (camera, gimbal, ...)


POSITION_KINDS = frozenset({ItemKind.WAYPOINT, ItemKind.LOITER_TIME, ItemKind.LOITER_UNLIM})
INSTANT_KINDS = frozenset({ItemKind.CHANGE_SPEED, ItemKind.JUMP, ItemKind.SET_HOME,
                           ItemKind.SKIP})
NAV_KINDS = frozenset(ItemKind) - INSTANT_KINDS
MAX_JUMP_REPEATS = 65535               # PX4 keeps the count in 16 bits


class ReturnPhase(enum.Enum):
    NONE = "none"
    CLIMB = "climb"
    APPROACH = "approach"
    DESCEND = "descend"


@dataclass(frozen=True)
class NavItem:
    """A mission item in local terms. ``north``/``east`` NED (m) or None (keep the current
    position); ``alt`` is the height above home (m) or None. The adapter checks every value
    before it builds one; :func:`check_items` checks what only the whole mission shows."""

    seq: int
    kind: ItemKind
    north: float | None = None
    east: float | None = None
    alt: float | None = None
    hold_s: float = 0.0
    radius_m: float = 0.0       # 0: NAV_ACC_RAD
    yaw: float | None = None    # rad (NED), None: keep; CONDITION_YAW: the angle (or offset)
    yaw_rate: float | None = None       # CONDITION_YAW rad/s (None: the shaping limit)
    yaw_relative: bool = False          # CONDITION_YAW: yaw is a signed offset (+ clockwise)
    speed_mps: float | None = None      # CHANGE_SPEED: m/s (None: back to the default)
    vertical: bool = False              # CHANGE_SPEED: the climb/descent speed
    jump_to: int | None = None          # JUMP: the seq it goes back to
    repeat: int = 0                     # JUMP: how many times
    label: str = ""                     # SKIP: what is skipped (for the log)


class BadMission(ValueError):
    """A mission whose items are each valid but which cannot be flown as a whole: ``seq`` is
    the item at fault, ``param`` the MAVLink parameter (1-7) that is wrong."""

    def __init__(self, seq: int, param: int, text: str):
        super().__init__(text)
        self.seq, self.param, self.text = seq, param, text


def check_items(items: list[NavItem]) -> None:
    """A JUMP to a seq that is not there, or back over no navigation item (it would spin on
    the spot): :class:`BadMission`."""
    seqs = [it.seq for it in items]
    for i, it in enumerate(items):
        if it.kind != ItemKind.JUMP:
            continue
        if it.jump_to not in seqs:
            raise BadMission(it.seq, 1, f"mission item {it.seq}: DO_JUMP to {it.jump_to}, "
                                        "no such item")
        j = seqs.index(it.jump_to)
        if j <= i and it.repeat > 0 and not any(x.kind in NAV_KINDS for x in items[j:i]):
            raise BadMission(it.seq, 1, f"mission item {it.seq}: DO_JUMP to {it.jump_to}: "
                                        "no nav item in loop")


class Navigator(Protocol):
    """What the mission reads and sets of the navigator (navigator.py) that flies it."""

    settings: NavSettings
    view: VehicleView
    mode: Mode
    landed: Landed
    takeoff_alt: float
    target: tuple[float, float, float, float] | None

    @property
    def armed(self) -> bool: ...

    def here(self) -> tuple[float, float, float, float]: ...

    def land_here(self) -> None: ...

    def land_at(self, north: float, east: float) -> None: ...

    def say(self, text: str) -> None: ...

    def enter(self, mode: Mode) -> None: ...


def _near(nav: Navigator, radius: float, horizontal_only: bool = False,
          point: tuple | None = None) -> bool:
    v, tg = nav.view, point or nav.target
    d2 = (v.north - tg[0]) ** 2 + (v.east - tg[1]) ** 2
    if not horizontal_only:
        d2 += (v.down - tg[2]) ** 2
    return d2 <= radius * radius


@dataclass
class Mission:
    items: list[NavItem] = field(default_factory=list)
    current: int = 0                    # seq of the current item
    complete: bool = False
    reached: list[int] = field(default_factory=list)    # MISSION_ITEM_REACHED seqs to send
    phase: ReturnPhase = ReturnPhase.NONE               # of the return being flown
    home: tuple[float, float] = (0.0, 0.0)              # where RTL lands (DO_SET_HOME moves it)
    cruise_mps: float | None = None     # DO_CHANGE_SPEED's horizontal speed (None: shaping)
    vertical_mps: float | None = None   # and its climb/descent speed
    _reached_t: float | None = None     # when the current item was reached (its hold started)
    _goal: tuple | None = None          # the current item's target (the leg's end)
    _yaw_left: float = 0.0              # CONDITION_YAW: the turn still to command (rad)
    _started_t: float | None = None     # when the current item started
    _last_t: float | None = None        # of the last step (the moving target's time step)
    _jumps: dict[int, int] = field(default_factory=dict)   # JUMP seq -> times jumped

    def load(self, nav: Navigator, items: list[NavItem]) -> None:
        """A new mission (an upload or a clear); flying one, the vehicle holds first."""
        if nav.mode == Mode.MISSION:
            nav.enter(Mode.HOLD)
        self.items = list(items)
        self.current = items[0].seq if items else 0
        self.complete = False
        self._restart()

    def _restart(self) -> None:
        """From the first item: no jumps made, the default speeds."""
        self._jumps.clear()
        self.cruise_mps = self.vertical_mps = None

    def select(self, nav: Navigator, seq: int) -> None:
        """MISSION_SET_CURRENT: flying the mission, the vehicle goes there at once."""
        if not any(it.seq == seq for it in self.items):
            raise Refused(f"no mission item {seq}")
        self.current = seq
        self.complete = False
        if nav.mode == Mode.MISSION:
            self._reached_t = None
            self.start(nav)

    def begin(self, nav: Navigator) -> None:
        """MISSION mode entered: resume the current item (a completed mission restarts, with
        its jump counters and speeds afresh; a paused one keeps them)."""
        if self.complete or self.item() is None:
            self.current = self.items[0].seq if self.items else 0
            self.complete = False
            self._restart()
        self._reached_t = None
        self.start(nav)

    def item(self) -> NavItem | None:
        for it in self.items:
            if it.seq == self.current:
                return it
        return None

    # ------------------------------------------------------------------ speeds
    def speed_xy(self, nav: Navigator) -> float:
        s = nav.settings.max_speed_xy_mps
        return s if self.cruise_mps is None else min(self.cruise_mps, s)

    def speed_z(self, nav: Navigator) -> float:
        s = nav.settings.max_speed_z_mps
        return s if self.vertical_mps is None else min(self.vertical_mps, s)

    def change_speed(self, nav: Navigator, it: NavItem) -> None:
        """A CHANGE_SPEED item, or the command (MAVSDK's Action.set_current_speed): the cruise
        (or vertical) speed of the legs from now on, clamped to the reference shaping."""
        limit = nav.settings.max_speed_z_mps if it.vertical else nav.settings.max_speed_xy_mps
        what = "vertical speed" if it.vertical else "cruise speed"
        v = it.speed_mps
        if v is not None and v > limit:
            nav.say(f"Mission: {what} {v:g} m/s clamped to {limit:g} m/s (reference shaping)")
            v = limit
        if it.vertical:
            self.vertical_mps = v
        else:
            self.cruise_mps = v
        log.info("mission item %d: %s %s", it.seq, what, "default" if v is None else f"{v:g} m/s")

    def set_home(self, nav: Navigator, it: NavItem) -> None:
        """A SET_HOME item, or the command: RTL's home from now on (None: where the vehicle is)."""
        v = nav.view
        self.home = (v.north if it.north is None else it.north,
                     v.east if it.east is None else it.east)
        nav.say(f"Home set to N {self.home[0]:.2f} E {self.home[1]:.2f} m")

    # ------------------------------------------------------------------ items
    def start(self, nav: Navigator) -> None:
        """The current item's target; "do" items are done at once, in order (a JUMP's
        repeats are bounded, so this ends)."""
        self._goal, self._last_t = None, nav.view.t
        self._started_t = nav.view.t
        for _ in range(len(self.items) * (MAX_JUMP_REPEATS + 1) + 1):
            it = self.item()
            if it is None:
                self._done(nav)
                return
            if it.kind not in INSTANT_KINDS:
                break
            if not self._do(nav, it):
                return
        else:                                        # unreachable: check_items forbids it
            nav.say("Mission stopped: DO_JUMP loop")
            nav.enter(Mode.HOLD)
            return
        v = nav.view
        cur = nav.target or nav.here()
        yaw = cur[3] if it.yaw is None or it.kind == ItemKind.CONDITION_YAW else it.yaw
        n = v.north if it.north is None else it.north
        e = v.east if it.east is None else it.east
        if it.kind == ItemKind.TAKEOFF or it.kind in POSITION_KINDS:
            if it.kind == ItemKind.TAKEOFF:
                alt = nav.settings.takeoff_alt_m if it.alt is None else it.alt
            else:
                alt = -cur[2] if it.alt is None else it.alt
            if nav.landed in (Landed.ON_GROUND, Landed.TAKEOFF):
                if it.kind == ItemKind.TAKEOFF and not nav.armed:
                    return
                # take off vertically to the item's altitude first
                nav.landed = Landed.TAKEOFF
                nav.takeoff_alt = alt
                nav.target = (v.north, v.east, -alt, yaw)
            elif it.kind == ItemKind.TAKEOFF:
                nav.target = (cur[0], cur[1], -alt, yaw)
            else:
                self._fly_to(nav, cur, (n, e, -alt, yaw))
        elif it.kind == ItemKind.DELAY:
            self._goal = cur
            nav.target = cur
            self._reached_t = v.t
        elif it.kind == ItemKind.CONDITION_YAW:
            self._goal = cur
            nav.target = cur
            if it.yaw_relative:
                self._yaw_left = it.yaw
            else:
                self._yaw_left = wrap_yaw(it.yaw - cur[3])
        elif it.kind == ItemKind.LAND:
            self.phase = ReturnPhase.APPROACH if it.north is not None else ReturnPhase.DESCEND
            if self.phase == ReturnPhase.APPROACH:
                nav.target = (n, e, cur[2], yaw)
            else:
                nav.land_here()
        elif it.kind == ItemKind.RTL:
            self.climb(nav, yaw)

    def _fly_to(self, nav: Navigator, cur, goal) -> None:
        """A leg: at the cruise speed, a target moving from ``cur`` to ``goal``; without
        one, the target is the goal (the reference shaping sets the speed)."""
        self._goal = goal
        if self.cruise_mps is None and self.vertical_mps is None:
            nav.target = goal
        else:
            nav.target = (cur[0], cur[1], cur[2], goal[3])

    def _do(self, nav: Navigator, it: NavItem) -> bool:
        """A "do" item, then on to the next item; False when the mission ended."""
        if it.kind == ItemKind.JUMP:
            done = self._jumps.get(it.seq, 0)
            if done < it.repeat:
                self._jumps[it.seq] = done + 1
                log.info("mission item %d: DO_JUMP to %d (%d of %d)", it.seq, it.jump_to,
                         done + 1, it.repeat)
                self.current = it.jump_to
                return True
            log.info("mission item %d: DO_JUMP repeats done", it.seq)
        else:
            if it.kind == ItemKind.CHANGE_SPEED:
                self.change_speed(nav, it)
            elif it.kind == ItemKind.SET_HOME:
                self.set_home(nav, it)
            else:
                log.info("mission item %d: %s skipped (no such hardware)", it.seq,
                         it.label or "item")
            self.reached.append(it.seq)
        if self._next():
            return True
        self._done(nav)
        return False

    def _next(self) -> bool:
        """The item after the current one becomes current; False if there is none."""
        seqs = [x.seq for x in self.items]
        i = seqs.index(self.current)
        self._reached_t = None
        if i + 1 < len(seqs):
            self.current = seqs[i + 1]
            return True
        return False

    def climb(self, nav: Navigator, yaw: float) -> None:
        """A return's first leg: up to RTL_RETURN_ALT where the vehicle is (or stay higher)."""
        v = nav.view
        self.phase = ReturnPhase.CLIMB
        alt = max(-v.down, nav.settings.rtl_alt_m)
        nav.target = (v.north, v.east, -alt, yaw)

    def _done(self, nav: Navigator) -> None:
        if not self.complete:
            self.complete = True
            nav.say("Mission complete")

    def advance(self, nav: Navigator) -> None:
        """On to the next item, or the mission is complete."""
        if self._next():
            self.start(nav)
        else:
            self._done(nav)

    def _track(self, nav: Navigator) -> None:
        """The moving target of a leg flown at the cruise speed: towards the goal along the
        straight line, horizontally at most ``speed_xy`` and vertically ``speed_z``."""
        t, g, tg = nav.view.t, self._goal, nav.target
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t
        if g is None or tg[:3] == g[:3]:
            return
        dn, de, dd = g[0] - tg[0], g[1] - tg[1], g[2] - tg[2]
        togo = max(math.hypot(dn, de) / self.speed_xy(nav), abs(dd) / self.speed_z(nav))
        if togo <= dt:
            nav.target = g
        else:
            f = dt / togo
            nav.target = (tg[0] + f * dn, tg[1] + f * de, tg[2] + f * dd, g[3])

    def _turn(self, nav: Navigator, it: NavItem) -> bool:
        """CONDITION_YAW: the target's yaw turns at the item's rate; True once the vehicle
        heads within ``yaw_reached_rad`` of it (or after ``yaw_timeout_s``, said)."""
        s, v, tg = nav.settings, nav.view, nav.target
        dt = 0.0 if self._last_t is None else max(0.0, v.t - self._last_t)
        self._last_t = v.t
        if self._yaw_left != 0.0:
            rate = s.max_yaw_rate if it.yaw_rate is None else min(it.yaw_rate, s.max_yaw_rate)
            step = math.copysign(min(abs(self._yaw_left), rate * dt), self._yaw_left)
            self._yaw_left -= step
            nav.target = (*tg[:3], tg[3] + step)
            return False
        return self._heading_reached(nav)

    def _heading_reached(self, nav: Navigator) -> bool:
        s, v = nav.settings, nav.view
        if abs(wrap_yaw(v.yaw - nav.target[3])) <= s.yaw_reached_rad:
            return True
        if v.t - self._started_t >= s.yaw_timeout_s:
            nav.say(f"Mission: heading not reached within {s.yaw_timeout_s:g} s, continuing")
            return True
        return False

    def step(self, nav: Navigator) -> None:
        """A control period in MISSION mode."""
        it = self.item()
        if it is None or self.complete or nav.target is None:
            return
        radius = it.radius_m if it.radius_m > 0 else nav.settings.acceptance_radius_m
        if it.kind == ItemKind.CONDITION_YAW:
            if self._turn(nav, it):
                self.reached.append(it.seq)
                self.advance(nav)
        elif it.kind in POSITION_KINDS or it.kind in (ItemKind.TAKEOFF, ItemKind.DELAY):
            if nav.landed == Landed.TAKEOFF:
                return                     # the navigator's take-off moves it on
            self._track(nav)
            if self._reached_t is None:
                if _near(nav, radius, point=self._goal) and \
                        (it.yaw is None or self._heading_reached(nav)):
                    self._reached_t = nav.view.t
                return
            if it.kind == ItemKind.LOITER_UNLIM:
                return                     # held until the operator moves on
            if nav.view.t - self._reached_t + 1e-9 >= it.hold_s:
                self.reached.append(it.seq)
                self.advance(nav)
        elif it.kind in (ItemKind.LAND, ItemKind.RTL):
            self.return_step(nav)

    def return_step(self, nav: Navigator) -> None:
        """A control period of a return (RTL, the mode or an item, and a NAV_LAND)."""
        v, tg = nav.view, nav.target
        if self.phase == ReturnPhase.CLIMB and abs(v.down - tg[2]) < nav.settings.alt_reached_m:
            self.phase = ReturnPhase.APPROACH
            nav.target = (*self.home, tg[2], tg[3])
        elif self.phase == ReturnPhase.APPROACH and _near(nav, nav.settings.acceptance_radius_m,
                                                           True):
            # within NAV_ACC_RAD of the landing point: descend onto it, not where the vehicle
            # is (PX4's RTL lands on home's position; landing here would touch down up to
            # NAV_ACC_RAD away)
            self.phase = ReturnPhase.DESCEND
            nav.land_at(tg[0], tg[1])

    def at_touchdown(self, nav: Navigator) -> None:
        """Landed flying the mission: the current item is reached, on to the next."""
        it = self.item()
        if it is not None:
            self.reached.append(it.seq)
        self.advance(nav)

    def at_takeoff_altitude(self, nav: Navigator) -> None:
        """The take-off altitude reached flying the mission: a TAKEOFF item is done, a
        waypoint's own position is next."""
        it = self.item()
        if it is not None and it.kind == ItemKind.TAKEOFF:
            self.reached.append(it.seq)
            self.advance(nav)
        else:
            self.start(nav)
