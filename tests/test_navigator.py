"""The navigator and the mode tables alone (pure logic, simulated time, no sockets).

A point-mass "vehicle" follows the navigator's target at a limited speed, so take-off, landing,
missions and failsafes can be checked in closed form without the plant or the companion.
"""

from __future__ import annotations

import math

import pytest

from qafttc_mav.autopilot.modes import (Mode, decode_custom_mode, decode_do_set_mode,
                                        px4_custom_mode)
from qafttc_mav.autopilot.navigator import (ItemKind, Landed, NavItem, Navigator, Refused,
                                            VehicleView)

DT = 0.02


class PointMass:
    """Moves towards the target at 1 m/s per axis; rests on the ground (down >= 0)."""

    def __init__(self, nav: Navigator):
        self.nav = nav
        self.t, self.n, self.e, self.d, self.vz = 0.0, 0.0, 0.0, 0.0, 0.0

    def view(self) -> VehicleView:
        return VehicleView(self.t, self.n, self.e, self.d, self.vz, 0.0, self.d >= 0.0)

    def run(self, seconds: float, motors=True) -> None:
        for _ in range(int(round(seconds / DT))):
            tg = self.nav.target
            if self.nav.flying and tg is not None and motors:
                step = lambda a, b: a + max(-DT, min(DT, b - a))  # noqa: E731
                self.n, self.e = step(self.n, tg[0]), step(self.e, tg[1])
                d = min(step(self.d, tg[2]), 0.0)
                self.vz, self.d = (d - self.d) / DT, d
            else:
                self.vz = 0.0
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


def test_rtl_climbs_returns_and_lands(sim):
    nav = sim.nav
    nav.arm([])
    nav.takeoff(0.5)
    sim.run(1.0)
    nav.reposition(2.0, 0.0, 0.5, None)
    sim.run(2.5)
    nav.set_mode(Mode.RTL)
    top = 0.0
    for _ in range(500):
        sim.run(DT)
        top = max(top, -sim.d)
        if nav.landed == Landed.ON_GROUND:
            break
    assert top == pytest.approx(nav.settings.rtl_alt_m, abs=0.11)
    assert nav.landed == Landed.ON_GROUND and math.hypot(sim.n, sim.e) < 0.21


def test_rtl_lands_on_home_not_at_the_acceptance_radius(sim):
    """The descent starts within NAV_ACC_RAD of home and its set-point is home's position, so
    the vehicle touches down on home (PX4's RTL), not up to NAV_ACC_RAD away from it."""
    nav = sim.nav
    nav.arm([])
    nav.takeoff(1.5)
    sim.run(2.0)
    nav.reposition(1.5, 1.0, 1.5, None)
    sim.run(2.0)
    nav.set_mode(Mode.RTL)
    started = None
    for _ in range(500):
        sim.run(DT)
        if started is None and nav.mission.phase.value == "descend":
            started = math.hypot(sim.n, sim.e)
            assert nav.target[:2] == pytest.approx((0.0, 0.0))
        if nav.landed == Landed.ON_GROUND:
            break
    assert started is not None and 0.1 < started <= nav.settings.acceptance_radius_m + 1e-9
    assert nav.landed == Landed.ON_GROUND and math.hypot(sim.n, sim.e) < 0.05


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
