"""The navigator and the mode tables alone (pure logic, simulated time, no sockets).

A point-mass "vehicle" follows the navigator's target at a limited speed, so take-off, landing,
missions and failsafes can be checked in closed form without the plant or the companion.
"""

from __future__ import annotations

import math
import statistics

import pytest

from qafttc_mav.autopilot.modes import (Mode, decode_custom_mode, decode_do_set_mode,
                                        px4_custom_mode)
from qafttc_mav.autopilot.mission import BadMission, check_items
from qafttc_mav.autopilot.navigator import (ItemKind, Landed, NavItem, Navigator, Refused,
                                            VehicleView, wrap_yaw)
from qafttc_mav.afttcs.config import load_controller_config

DT = 0.02


class PointMass:
    """Moves towards the target at 1 m/s per axis and turns at 0.5 rad/s (the companion's
    reference shaping); rests on the ground (down >= 0). ``speed`` is the last step's
    horizontal speed."""

    def __init__(self, nav: Navigator):
        self.nav = nav
        self.t, self.n, self.e, self.d, self.vz = 0.0, 0.0, 0.0, 0.0, 0.0
        self.yaw, self.speed = 0.0, 0.0

    def view(self) -> VehicleView:
        return VehicleView(self.t, self.n, self.e, self.d, self.vz, self.yaw, self.d >= 0.0)

    def run(self, seconds: float, motors=True) -> None:
        for _ in range(int(round(seconds / DT))):
            tg = self.nav.target
            if self.nav.flying and tg is not None and motors:
                step = lambda a, b, r=1.0: a + max(-r * DT, min(r * DT, b - a))  # noqa: E731
                n, e = step(self.n, tg[0]), step(self.e, tg[1])
                self.speed = math.hypot(n - self.n, e - self.e) / DT
                self.n, self.e = n, e
                d = min(step(self.d, tg[2]), 0.0)
                self.vz, self.d = (d - self.d) / DT, d
                self.yaw = wrap_yaw(self.yaw + step(0.0, wrap_yaw(tg[3] - self.yaw), 0.5))
            else:
                self.vz = self.speed = 0.0
            self.t += DT
            self.nav.step(self.view())


@pytest.fixture
def sim():
    nav = Navigator()
    pm = PointMass(nav)
    nav.start(pm.view(), in_air=False)
    return pm


def test_starts_landed_and_disarmed(sim):
    nav = sim.nav
    assert not nav.armed and nav.landed == Landed.ON_GROUND and nav.target is None


def test_arming_is_refused_with_the_failed_checks_unless_forced(sim):
    nav = sim.nav
    with pytest.raises(Refused, match="no AFTTCS companion"):
        nav.arm(nav.commander.prearm_failures(nav.view, companion_ok=False, battery_ok=True))
    assert not nav.armed
    nav.arm(["no AFTTCS companion"], force=True)
    assert nav.armed


def test_takeoff_hold_land_and_auto_disarm(sim):
    nav = sim.nav
    nav.arm(nav.commander.prearm_failures(nav.view, True, True))
    nav.takeoff(1.5)
    assert nav.landed == Landed.TAKEOFF and nav.mode == Mode.TAKEOFF
    sim.run(2.0)
    assert nav.landed == Landed.IN_AIR and nav.mode == Mode.HOLD
    assert sim.d == pytest.approx(-1.5, abs=0.11)
    with pytest.raises(Refused, match="in the air"):
        nav.disarm()
    nav.set_mode(Mode.LAND)
    assert nav.landed == Landed.LANDING
    sim.run(2.5)
    assert nav.landed == Landed.ON_GROUND and nav.armed
    sim.run(nav.settings.disarm_land_s + 0.1)
    assert not nav.armed


def test_takeoff_hands_its_altitude_to_the_hold(sim):
    """The take-off is declared done alt_reached_m below its altitude; the HOLD after it keeps
    the take-off's set-point, so the vehicle settles at the commanded altitude, above the
    point it took off from."""
    nav = sim.nav
    sim.n, sim.e = 0.4, -0.3
    nav.step(sim.view())
    nav.arm([])
    nav.takeoff(1.5)
    while nav.mode == Mode.TAKEOFF:
        sim.run(DT)
    done_at = -sim.d
    assert done_at < 1.5 - nav.settings.alt_reached_m + 0.03     # declared done below 1.5 m
    assert nav.target[:3] == pytest.approx((0.4, -0.3, -1.5))
    sim.run(2.0)
    assert nav.mode == Mode.HOLD and -sim.d == pytest.approx(1.5, abs=0.05)
    assert (sim.n, sim.e) == pytest.approx((0.4, -0.3))


def test_forced_disarm_in_the_air(sim):
    nav = sim.nav
    nav.arm([])
    nav.takeoff(1.0)
    sim.run(1.5)
    nav.disarm(force=True)
    assert not nav.armed


def test_no_takeoff_after_arming_disarms(sim):
    nav = sim.nav
    nav.arm([])
    sim.run(nav.settings.disarm_preflight_s + 0.1)
    assert not nav.armed


def test_targets_outside_the_geofence_are_refused(sim):
    nav = sim.nav
    nav.arm([])
    with pytest.raises(Refused, match="altitude"):
        nav.takeoff(5.0)
    nav.takeoff(1.0)
    sim.run(1.5)
    with pytest.raises(Refused, match="geofence"):
        nav.reposition(6.0, 0.0, 1.0, None)
    with pytest.raises(Refused):
        nav.reposition(float("nan"), 0.0, 1.0, None)


def test_offboard_needs_a_stream_and_falls_back_to_hold(sim):
    nav = sim.nav
    nav.arm([])
    nav.takeoff(1.0)
    sim.run(1.5)
    with pytest.raises(Refused, match="stream"):
        nav.set_mode(Mode.OFFBOARD)
    for _ in range(10):
        nav.setpoint(0.0, 1.0, -1.0, 0.0)
        sim.run(0.05)
    assert nav.target != (0.0, 1.0, -1.0, 0.0)           # HOLD ignores it
    nav.set_mode(Mode.OFFBOARD)
    for _ in range(30):
        nav.setpoint(0.0, 1.0, -1.0, 0.0)
        sim.run(0.05)
    assert sim.e == pytest.approx(1.0, abs=1e-6)
    sim.run(nav.settings.offboard_loss_s + 0.1)          # the stream stops
    assert nav.mode == Mode.HOLD
    assert any("offboard set-points lost" in e for e in nav.events)


def test_guided_keeps_a_single_setpoint(sim):
    nav = sim.nav
    nav.arm([])
    nav.takeoff(1.0)
    sim.run(1.5)
    nav.set_mode(Mode.GUIDED)
    nav.setpoint(1.0, 0.0, -1.0, None)
    sim.run(3.0)
    assert nav.mode == Mode.GUIDED and sim.n == pytest.approx(1.0)


def test_mission_from_the_ground_reports_every_item_and_completes(sim):
    nav = sim.nav
    items = [NavItem(0, ItemKind.TAKEOFF, alt=1.0),
             NavItem(1, ItemKind.WAYPOINT, 1.0, 0.0, 1.0, hold_s=0.5, radius_m=0.1),
             NavItem(2, ItemKind.WAYPOINT, 1.0, 1.0, 1.0),
             NavItem(3, ItemKind.LOITER_TIME, None, None, 1.0, hold_s=1.0),
             NavItem(4, ItemKind.RTL)]
    nav.mission.load(nav, items)
    nav.arm([])
    nav.set_mode(Mode.MISSION)
    seen = []
    for _ in range(600):
        sim.run(DT)
        seen += nav.mission.reached
        nav.mission.reached.clear()
        if not nav.armed:
            break
    assert seen == [0, 1, 2, 3, 4]
    assert nav.mission.complete and not nav.armed
    assert math.hypot(sim.n, sim.e) < nav.settings.acceptance_radius_m + 1e-9 and sim.d == 0.0


def _rtl_from(sim, alt_m, north, east):
    """Take off to ``alt_m``, go to (north, east), RTL until landed: (the highest point, the
    distance from home where the descent started)."""
    nav = sim.nav
    nav.arm([])
    nav.takeoff(alt_m)
    sim.run(2.0)
    nav.reposition(north, east, alt_m, None)
    sim.run(2.5)
    nav.set_mode(Mode.RTL)
    top, started = 0.0, None
    for _ in range(500):
        sim.run(DT)
        top = max(top, -sim.d)
        if started is None and nav.mission.phase.value == "descend":
            started = math.hypot(sim.n, sim.e)
            assert nav.target[:2] == pytest.approx((0.0, 0.0))
        if nav.landed == Landed.ON_GROUND:
            break
    assert nav.landed == Landed.ON_GROUND
    return top, started


def test_rtl_climbs_returns_and_lands(sim):
    top, _ = _rtl_from(sim, 0.5, 2.0, 0.0)
    assert top == pytest.approx(sim.nav.settings.rtl_alt_m, abs=0.11)
    assert math.hypot(sim.n, sim.e) < 0.05


def test_rtl_lands_on_home_not_at_the_acceptance_radius(sim):
    """The descent starts within NAV_ACC_RAD of home and its set-point is home's position, so
    the vehicle touches down on home (PX4's RTL), not up to NAV_ACC_RAD away from it."""
    _, started = _rtl_from(sim, 1.5, 1.5, 1.0)
    assert started is not None and 0.1 < started <= sim.nav.settings.acceptance_radius_m + 1e-9
    assert math.hypot(sim.n, sim.e) < 0.05


# ------------------------------------------------------------------ mission items
def fly(sim, items, seconds, until=None):
    """Load ``items``, arm, fly the mission from the ground for at most ``seconds``; returns
    [(t, seq)] as the items were reported reached and the median horizontal speed by current
    item (the median: a leg begins with the vehicle finishing the last one)."""
    nav = sim.nav
    nav.mission.load(nav, items)
    nav.arm([])
    nav.set_mode(Mode.MISSION)
    seen, speed = [], {}
    for _ in range(int(round(seconds / DT))):
        cur = nav.mission.current                 # the item this step flies towards
        sim.run(DT)
        seen += [(round(sim.t, 2), s) for s in nav.mission.reached]
        nav.mission.reached.clear()
        speed.setdefault(cur, []).append(sim.speed)
        if nav.mission.complete or (until is not None and until()):
            break
    return seen, {cur: statistics.median(v) for cur, v in speed.items()}


def up(seq=0, alt=1.0):
    return NavItem(seq, ItemKind.TAKEOFF, alt=alt)


def wp(seq, n, e, alt=1.0, **kw):
    return NavItem(seq, ItemKind.WAYPOINT, n, e, alt, **kw)


def test_shaping_limits_are_the_companion_s():
    """The navigator's clamp is the companion's reference shaping (configs/afttcs.yaml)."""
    s = Navigator().settings
    limits = load_controller_config().reference_rate_limit
    assert (s.max_speed_xy_mps, s.max_speed_xy_mps, s.max_speed_z_mps, s.max_yaw_rate) == \
        tuple(limits)


def test_change_speed_sets_the_speed_of_the_legs_after_it(sim):
    items = [up(), wp(1, 2.0, 0.0, radius_m=0.05),
             NavItem(2, ItemKind.CHANGE_SPEED, speed_mps=0.4),
             wp(3, 2.0, 2.0, radius_m=0.05),
             NavItem(4, ItemKind.CHANGE_SPEED, speed_mps=None),      # back to the default
             wp(5, 0.0, 2.0, radius_m=0.05)]
    seen, speed = fly(sim, items, 30.0)
    assert [s for _, s in seen] == [0, 1, 2, 3, 4, 5]
    assert speed[1] == pytest.approx(1.0, abs=1e-6)       # the shaping's 1 m/s
    assert speed[3] == pytest.approx(0.4, abs=0.01)
    assert speed[5] == pytest.approx(1.0, abs=1e-6)
    t = dict((s, t) for t, s in seen)
    assert t[3] - t[2] == pytest.approx(2.0 / 0.4, abs=0.2)   # the leg took 5 s
    assert t[5] - t[4] == pytest.approx(2.0, abs=0.2)


def test_change_speed_is_clamped_to_the_shaping_and_said(sim):
    items = [up(), NavItem(1, ItemKind.CHANGE_SPEED, speed_mps=3.0),
             wp(2, 0.0, 2.0, radius_m=0.05)]
    seen, speed = fly(sim, items, 10.0)
    assert [s for _, s in seen] == [0, 1, 2]
    assert speed[2] == pytest.approx(1.0, abs=1e-6)
    assert any("clamped to 1 m/s" in e for e in sim.nav.events), sim.nav.events
    assert sim.nav.mission.cruise_mps == 1.0


def test_vertical_speed_limits_a_climbing_leg(sim):
    items = [up(alt=0.5), NavItem(1, ItemKind.CHANGE_SPEED, speed_mps=0.2, vertical=True),
             wp(2, 0.0, 0.0, alt=1.5, radius_m=0.05)]
    seen, _ = fly(sim, items, 15.0)
    t = dict((s, t) for t, s in seen)
    assert t[2] - t[1] == pytest.approx(1.0 / 0.2, abs=0.3)


def test_loiter_time_and_delay_hold_for_their_time(sim):
    items = [up(), wp(1, 1.0, 0.0, radius_m=0.05),
             NavItem(2, ItemKind.LOITER_TIME, 1.0, 1.0, 1.0, hold_s=1.5),
             NavItem(3, ItemKind.DELAY, hold_s=2.0), wp(4, 0.0, 1.0, radius_m=0.05)]
    positions = []
    nav = sim.nav
    seen, _ = fly(sim, items, 20.0, until=lambda: positions.append(
        (nav.mission.current, sim.n, sim.e)) and False)
    t = dict((s, t) for t, s in seen)
    assert [s for _, s in seen] == [0, 1, 2, 3, 4]
    # 1 m to the loiter point (at 1 m/s, reached within NAV_ACC_RAD), 1.5 s there; then 2 s
    # where it is
    assert t[2] - t[1] == pytest.approx(1.0 - nav.settings.acceptance_radius_m + 1.5, abs=0.05)
    assert t[3] - t[2] == pytest.approx(2.0, abs=0.05)
    held = [(n, e) for cur, n, e in positions if cur == 3]
    assert held and all(math.hypot(n - 1.0, e - 1.0) < 1e-6 for n, e in held)


def test_loiter_unlimited_holds_until_the_operator_moves_on(sim):
    items = [up(), NavItem(1, ItemKind.LOITER_UNLIM, 1.0, 0.0, 1.0), wp(2, 0.0, 0.0)]
    seen, _ = fly(sim, items, 10.0)
    assert [s for _, s in seen] == [0] and sim.nav.mission.current == 1
    assert math.hypot(sim.n - 1.0, sim.e) < 1e-6 and not sim.nav.mission.complete
    sim.nav.mission.select(sim.nav, 2)
    sim.run(2.0)
    assert sim.nav.mission.complete and math.hypot(sim.n, sim.e) < 0.21


def test_do_jump_repeats_exactly_n_times(sim):
    items = [up(), wp(1, 1.0, 0.0, radius_m=0.05), wp(2, 1.0, 1.0, radius_m=0.05),
             NavItem(3, ItemKind.JUMP, jump_to=1, repeat=2), wp(4, 0.0, 0.0, radius_m=0.05)]
    seen, _ = fly(sim, items, 30.0)
    order = [s for _, s in seen]
    assert order == [0, 1, 2, 1, 2, 1, 2, 4], order      # the jump itself is never reported
    assert sim.nav.mission.complete
    # flown again from the start: the counters start again
    sim.nav.set_mode(Mode.MISSION)
    seen, _ = fly(sim, items, 30.0)
    assert [s for _, s in seen].count(2) == 3


def test_a_paused_mission_keeps_its_jump_count_and_resumes_its_last_item(sim):
    items = [up(1), wp(2, 1.0, 0.0, radius_m=0.05), wp(3, 1.0, 1.0, radius_m=0.05),
             NavItem(4, ItemKind.JUMP, jump_to=2, repeat=2), NavItem(5, ItemKind.RTL)]
    nav = sim.nav
    seen, _ = fly(sim, items, 30.0, until=lambda: nav.mission._jumps.get(4) == 2)
    nav.set_mode(Mode.HOLD)                        # paused in the last pass of the loop
    sim.run(1.0)
    nav.set_mode(Mode.MISSION)
    more, _ = fly_on(sim, 30.0)
    order = [s for _, s in seen + more]
    assert order == [1, 2, 3, 2, 3, 2, 3, 5], order
    # paused in the last item (RTL, seq 5 of 5 items: no home item), it resumes, not restarts
    nav.mission.load(nav, items)
    nav.arm([])
    nav.set_mode(Mode.MISSION)
    nav.mission.select(nav, 5)
    nav.set_mode(Mode.HOLD)
    nav.set_mode(Mode.MISSION)
    assert nav.mission.current == 5


def fly_on(sim, seconds):
    """Go on flying the mission (already in MISSION mode)."""
    nav, seen = sim.nav, []
    for _ in range(int(round(seconds / DT))):
        sim.run(DT)
        seen += [(round(sim.t, 2), s) for s in nav.mission.reached]
        nav.mission.reached.clear()
        if nav.mission.complete:
            break
    return seen, None


def test_jumps_to_nowhere_or_over_no_navigation_are_refused():
    with pytest.raises(BadMission, match="DO_JUMP to 7, no such item") as exc:
        check_items([up(), NavItem(1, ItemKind.JUMP, jump_to=7, repeat=1)])
    assert (exc.value.seq, exc.value.param) == (1, 1)
    with pytest.raises(BadMission, match="no nav item in loop"):
        check_items([up(), NavItem(1, ItemKind.SKIP), NavItem(2, ItemKind.JUMP, jump_to=1,
                                                                repeat=3)])
    check_items([up(), wp(1, 1.0, 0.0), NavItem(2, ItemKind.JUMP, jump_to=1, repeat=3)])


def test_camera_and_gimbal_items_are_skipped_at_once(sim):
    items = [up(), wp(1, 1.0, 0.0, radius_m=0.05),
             NavItem(2, ItemKind.SKIP, label="IMAGE_START_CAPTURE"),
             NavItem(3, ItemKind.SKIP, label="DO_GIMBAL_MANAGER_PITCHYAW"),
             wp(4, 1.0, 1.0, radius_m=0.05)]
    seen, _ = fly(sim, items, 10.0)
    t = dict((s, t) for t, s in seen)
    assert [s for _, s in seen] == [0, 1, 2, 3, 4]
    assert t[1] == t[2] == t[3]                           # in the same step, no hold


def test_condition_yaw_turns_on_the_spot(sim):
    items = [up(), NavItem(1, ItemKind.CONDITION_YAW, yaw=math.pi / 2),
             NavItem(2, ItemKind.CONDITION_YAW, yaw=-math.pi / 4, yaw_relative=True,
                     yaw_rate=math.radians(10.0)),
             wp(3, 1.0, 0.0, radius_m=0.05)]
    nav = sim.nav
    yaws = []
    seen, _ = fly(sim, items, 20.0, until=lambda: yaws.append((nav.mission.current, sim.yaw,
                                                                sim.n)) and False)
    t = dict((s, t) for t, s in seen)
    assert [s for _, s in seen] == [0, 1, 2, 3]
    at1 = [y for cur, y, _ in yaws if cur == 2][0]       # the first turn done
    assert abs(wrap_yaw(at1 - math.pi / 2)) <= nav.settings.yaw_reached_rad
    assert t[1] - t[0] == pytest.approx((math.pi / 2) / 0.5, abs=0.1)   # the shaping's 0.5 rad/s
    assert t[2] - t[1] == pytest.approx(math.radians(45.0) / math.radians(10.0), abs=0.2)
    assert sim.yaw == pytest.approx(math.pi / 4, abs=0.01)   # kept by the waypoint after
    assert all(n == 0.0 for cur, _, n in yaws if cur in (1, 2))  # on the spot


def test_waypoint_yaw_is_reached_before_its_hold(sim):
    items = [up(), wp(1, 0.0, 0.0, yaw=math.pi, hold_s=0.5, radius_m=0.05)]
    seen, _ = fly(sim, items, 15.0)
    assert [s for _, s in seen] == [0, 1]
    assert abs(wrap_yaw(sim.yaw - math.pi)) <= sim.nav.settings.yaw_reached_rad
    t = dict((s, t) for t, s in seen)
    assert t[1] - t[0] >= (math.pi - 0.21) / 0.5 + 0.5 - 0.05


def test_set_home_moves_where_rtl_lands(sim):
    items = [up(), wp(1, 1.0, 1.0, radius_m=0.05), NavItem(2, ItemKind.SET_HOME),
             wp(3, 2.0, 0.0, radius_m=0.05), NavItem(4, ItemKind.RTL)]
    seen, _ = fly(sim, items, 30.0)
    assert [s for _, s in seen] == [0, 1, 2, 3, 4]
    assert sim.nav.mission.home == (1.0, 1.0)
    assert math.hypot(sim.n - 1.0, sim.e - 1.0) < sim.nav.settings.acceptance_radius_m + 1e-9
    assert sim.d == 0.0


def test_px4_custom_mode_round_trip():
    for mode in (Mode.HOLD, Mode.TAKEOFF, Mode.MISSION, Mode.RTL, Mode.LAND, Mode.OFFBOARD):
        assert decode_custom_mode(px4_custom_mode(mode)) == mode
    assert px4_custom_mode(Mode.HOLD) == (4 << 16) | (3 << 24)


def test_do_set_mode_tells_mavsdk_from_mavproxy():
    # MAVSDK: param1 = 1 | 128 when armed, param2 main, param3 sub
    assert decode_do_set_mode(129, 4, 4) == Mode.MISSION
    assert decode_do_set_mode(1, 4, 3) == Mode.HOLD
    assert decode_do_set_mode(129, 6, 0) == Mode.OFFBOARD
    assert decode_do_set_mode(1, 6, 0, offboard_stream=True) == Mode.OFFBOARD
    # MAVProxy: param1 = 1, ArduCopter numbers
    assert decode_do_set_mode(1, 6, 0) == Mode.RTL
    assert decode_do_set_mode(1, 4, 0) == Mode.GUIDED
    assert decode_do_set_mode(1, 9, 0) == Mode.LAND
    assert decode_do_set_mode(1, 3, 0) == Mode.MISSION
    assert decode_do_set_mode(1, 0, 0) is None            # STABILIZE: not flown
    assert decode_custom_mode(5) == Mode.HOLD              # SET_MODE LOITER
    assert decode_custom_mode((5 << 16)) is None           # PX4 ACRO
