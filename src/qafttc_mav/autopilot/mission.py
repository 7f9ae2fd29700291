"""The mission (as PX4's navigator runs one) and the return legs RTL shares with it.

Items are in local terms (:class:`NavItem`); the mission turns the current one into the
navigator's target and moves on when it is reached (within its radius or NAV_ACC_RAD, then held
for its hold time), taken off (TAKEOFF) or landed (LAND). A return (RTL, the mode or an item, and
a NAV_LAND with a position) flies :class:`ReturnPhase` CLIMB (to RTL_RETURN_ALT, or stays
higher), APPROACH (horizontally, until within NAV_ACC_RAD) and DESCEND (onto the landing
point's horizontal position: the set-point keeps it while the vehicle descends). Every method is
given the navigator whose target it sets."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol

from .common import Landed, NavSettings, Refused, VehicleView
from .modes import Mode


class ItemKind(enum.Enum):
    WAYPOINT = "waypoint"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"
    LOITER_TIME = "loiter_time"


class ReturnPhase(enum.Enum):
    NONE = "none"
    CLIMB = "climb"
    APPROACH = "approach"
    DESCEND = "descend"


@dataclass(frozen=True)
class NavItem:
    """A mission item in local terms. ``north``/``east`` NED (m) or None (keep the current
    position); ``alt`` is the height above home (m) or None."""

    seq: int
    kind: ItemKind
    north: float | None = None
    east: float | None = None
    alt: float | None = None
    hold_s: float = 0.0
    radius_m: float = 0.0       # 0: NAV_ACC_RAD
    yaw: float | None = None    # rad (NED), None: keep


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


def _near(nav: Navigator, radius: float, horizontal_only: bool = False) -> bool:
    v, tg = nav.view, nav.target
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
    _reached_t: float | None = None                     # when the current item was reached

    def load(self, nav: Navigator, items: list[NavItem]) -> None:
        """A new mission (an upload or a clear); flying one, the vehicle holds first."""
        if nav.mode == Mode.MISSION:
            nav.enter(Mode.HOLD)
        self.items = list(items)
        self.current = items[0].seq if items else 0
        self.complete = False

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
        """MISSION mode entered: resume the current item (a completed mission restarts)."""
        if self.complete or self.current >= len(self.items):
            self.current = self.items[0].seq if self.items else 0
            self.complete = False
        self._reached_t = None
        self.start(nav)

    def item(self) -> NavItem | None:
        for it in self.items:
            if it.seq == self.current:
                return it
        return None

    def start(self, nav: Navigator) -> None:
        """The current item's target."""
        it = self.item()
        if it is None:
            self._done(nav)
            return
        v = nav.view
        cur = nav.target or nav.here()
        yaw = cur[3] if it.yaw is None else it.yaw
        n = v.north if it.north is None else it.north
        e = v.east if it.east is None else it.east
        if it.kind in (ItemKind.TAKEOFF, ItemKind.WAYPOINT, ItemKind.LOITER_TIME):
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
                nav.target = (n, e, -alt, yaw)
        elif it.kind == ItemKind.LAND:
            self.phase = ReturnPhase.APPROACH if it.north is not None else ReturnPhase.DESCEND
            if self.phase == ReturnPhase.APPROACH:
                nav.target = (n, e, cur[2], yaw)
            else:
                nav.land_here()
        elif it.kind == ItemKind.RTL:
            self.climb(nav, yaw)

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
        seqs = [it.seq for it in self.items]
        i = seqs.index(self.current)
        self._reached_t = None
        if i + 1 < len(seqs):
            self.current = seqs[i + 1]
            self.start(nav)
        else:
            self._done(nav)

    def step(self, nav: Navigator) -> None:
        """A control period in MISSION mode."""
        it = self.item()
        if it is None or self.complete or nav.target is None:
            return
        radius = it.radius_m if it.radius_m > 0 else nav.settings.acceptance_radius_m
        if it.kind in (ItemKind.WAYPOINT, ItemKind.LOITER_TIME, ItemKind.TAKEOFF):
            if nav.landed == Landed.TAKEOFF:
                return                     # the navigator's take-off moves it on
            if self._reached_t is None:
                if _near(nav, radius):
                    self._reached_t = nav.view.t
                    self.reached.append(it.seq)
                return
            if nav.view.t - self._reached_t + 1e-9 >= it.hold_s:
                self.advance(nav)
        elif it.kind in (ItemKind.LAND, ItemKind.RTL):
            self.return_step(nav)

    def return_step(self, nav: Navigator) -> None:
        """A control period of a return (RTL, the mode or an item, and a NAV_LAND)."""
        v, tg = nav.view, nav.target
        if self.phase == ReturnPhase.CLIMB and abs(v.down - tg[2]) < nav.settings.alt_reached_m:
            self.phase = ReturnPhase.APPROACH
            nav.target = (0.0, 0.0, tg[2], tg[3])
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
