"""MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN on the vehicle in process (sockets bound, no loop running).

A vehicle that crashed (every motor off at 1 m: it falls and touches down at 4 m/s) refuses to
arm; the reboot is ACKed ACCEPTED before the restart, and the restarted vehicle is upright on
the ground at its start, time 0, disarmed, its parameters kept and its faults cleared. Armed
(on the ground or flying) the reboot is DENIED with the reason. The companion's side and the
real ground tools: tests/test_e2e_mavproxy.py (crash, `reboot`, arm and take off again).

The same vehicle takes DO_CHANGE_SPEED (MAVSDK's Action.set_current_speed) and DO_SET_HOME as
commands, read as the mission items of the same parameters are.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from qafttc_mav.autopilot.common import Landed
from qafttc_mav.autopilot.modes import Mode
from qafttc_mav.orchestration.supervision import free_udp_port
from qafttc_mav.params import load_vehicle_config
from qafttc_mav.sitl.streams import ned_to_global
from qafttc_mav.statevec import IX, IY, IZ

from recording_link import Recorder

START = (0.5, -0.5, 1.0)          # model frame, z up (m)


@pytest.fixture
def sitl():
    from qafttc_mav.sitl.vehicle import Sitl, SitlOptions
    opts = SitlOptions(gcs_bind=("127.0.0.1", free_udp_port()),
                       gcs_remote=("127.0.0.1", free_udp_port()),
                       offboard_bind=("127.0.0.1", free_udp_port()),
                       offboard_remote=("127.0.0.1", free_udp_port()),
                       initial_position_m=START, start_in_air=True)
    s = Sitl(load_vehicle_config(), opts)
    said = []
    real_say = s.say
    s.say = lambda text, *a, **k: (said.append(text), real_say(text, *a, **k))
    s.said = said
    yield s
    s.gcs.close()
    s.off.close()


def command(s, link, cmd, *params):
    """A COMMAND_LONG from a GCS (255/190) with param1..7 (missing ones 0); its ACK's result."""
    gcs = M.MAVLink(None, srcSystem=255, srcComponent=190)
    p = list(params) + [0.0] * (7 - len(params))
    msg = gcs.command_long_encode(1, 1, cmd, 0, *p)
    s.commands.handle(link, M.MAVLink(None).parse_buffer(msg.pack(gcs))[0])
    return link.acks()[-1]


def reboot(s, link, param1=1.0, others=0.0):
    """PREFLIGHT_REBOOT_SHUTDOWN as MAVProxy sends it (MAVSDK's ``Action.reboot`` sets
    param2-4, ``others``, to 1 too); its ACK's result."""
    return command(s, link, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, param1, others, others, others)


def crash(s):
    """Every motor off in the air: it falls and crashes on touch-down."""
    for m in range(1, 5):
        s.set_loe(m, 1.0)
    for _ in range(200):
        s._advance(np.full(4, s.plant.params.hover_input))
        if s.plant.crashed and not s.nav.armed:
            return
    pytest.fail("the vehicle did not crash")


def test_reboot_after_a_crash_restarts_the_vehicle_with_its_parameters(sitl):
    s = sitl
    s.parameters.service.params["SIM_MASS_KG"].value = 1.6
    s.parameters.apply("SIM_MASS_KG", 1.6)
    s.nav.settings.takeoff_alt_m = 1.2                  # MIS_TAKEOFF_ALT, as a PARAM_SET sets it
    crash(s)
    assert "vehicle crashed" in s.prearm_failures()
    assert s.k > 0 and s.status().crashed
    s.gcs.counters.datagrams = s.off.counters.datagrams = 7   # what the links had counted
    seen = []
    real = s.reboot
    link = Recorder()
    s.reboot = lambda: (seen.append(list(link.acks())), real())
    assert reboot(s, link) == M.MAV_RESULT_ACCEPTED
    assert seen == [[M.MAV_RESULT_ACCEPTED]]          # the ACK went before the restart
    assert link.acks() == [M.MAV_RESULT_ACCEPTED]     # and only once
    assert s.said[-1].startswith("Rebooted")
    # a new vehicle: upright on the ground at its start, time 0, disarmed in HOLD
    assert not s.plant.crashed and s.plant.on_ground and s.k == 0
    x = s.plant.x
    assert (x[IX], x[IY], x[IZ]) == pytest.approx((START[0], START[1], 0.0))
    assert not s.nav.armed and s.nav.mode == Mode.HOLD and s.nav.landed == Landed.ON_GROUND
    assert "vehicle crashed" not in s.prearm_failures()
    assert s.status().time_us == 0 and not s.status().crashed
    assert s.gcs.counters.datagrams == 0 and s.off.counters.datagrams == 0
    # parameters kept (and the new plant built with them), the fault injection cleared
    assert s.params.value("SIM_MASS_KG") == pytest.approx(1.6)
    assert s.plant.cfg.vehicle.mass_kg == pytest.approx(1.6)
    assert s.nav.settings.takeoff_alt_m == 1.2
    assert [s.params.value(f"SIM_MOT{i}_LOE") for i in range(1, 5)] == [0.0] * 4
    assert np.all(s.plant.gamma == 0.0)
    # it flies again: armed (the companion is the one check left), a take-off climbs
    s.nav.arm([])
    s.nav.takeoff(1.0)
    for _ in range(10):
        s._advance(np.full(4, 1.3 * s.plant.params.hover_input))
    assert s.nav.landed == Landed.TAKEOFF and s.plant.x[IZ] > 0.0 and not s.plant.crashed


def test_reboot_is_refused_armed_and_in_flight(sitl):
    s = sitl
    link = Recorder()
    assert s.nav.flying
    assert reboot(s, link) == M.MAV_RESULT_DENIED
    assert s.said[-1] == "Reboot denied: flying (land and disarm first)"
    k = s.k
    s._advance(np.full(4, s.plant.params.hover_input))
    assert s.k == k + 1 and s.nav.flying              # nothing restarted
    s.nav.disarm(reason="test")                       # on the ground, armed
    s.nav.landed = Landed.ON_GROUND
    s.nav.commander.armed = True
    assert reboot(s, link) == M.MAV_RESULT_DENIED
    assert s.said[-1] == "Reboot denied: armed (disarm first)"


def test_only_reboot_is_supported(sitl):
    s = sitl
    link = Recorder()
    s.nav.disarm(reason="test")
    s.nav.landed = Landed.ON_GROUND
    for param1 in (0.0, 2.0, 3.0, math.inf):
        k = s.k
        got = reboot(s, link, param1)
        assert got == (M.MAV_RESULT_DENIED if math.isinf(param1) else M.MAV_RESULT_UNSUPPORTED)
        assert s.k == k


def test_mavsdk_reboot_on_the_ground_is_accepted(sitl):
    s = sitl
    link = Recorder()
    s.nav.disarm(reason="test")
    s.nav.landed = Landed.ON_GROUND
    assert reboot(s, link, 1.0, others=1.0) == M.MAV_RESULT_ACCEPTED
    assert s.k == 0 and not s.nav.armed and s.said[-1].startswith("Rebooted")


# ------------------------------------------------------------------ DO_ commands
def test_change_speed_as_a_command_sets_the_cruise_speed(sitl):
    s, link = sitl, Recorder()
    m = s.nav.mission
    assert command(s, link, M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.6, -1) == M.MAV_RESULT_ACCEPTED
    assert m.cruise_mps == pytest.approx(0.6) and m.speed_xy(s.nav) == pytest.approx(0.6)
    assert command(s, link, M.MAV_CMD_DO_CHANGE_SPEED, 2, 0.3) == M.MAV_RESULT_ACCEPTED
    assert m.vertical_mps == pytest.approx(0.3)
    assert command(s, link, M.MAV_CMD_DO_CHANGE_SPEED, 1, 5.0) == M.MAV_RESULT_ACCEPTED
    assert m.cruise_mps == pytest.approx(s.nav.settings.max_speed_xy_mps)   # the shaping
    assert "clamped" in s.nav.events[-1]                  # the navigator's STATUSTEXT
    assert command(s, link, M.MAV_CMD_DO_CHANGE_SPEED, 1, -1.0) == M.MAV_RESULT_ACCEPTED
    assert m.cruise_mps == pytest.approx(s.nav.settings.max_speed_xy_mps)   # -1: no change
    assert command(s, link, M.MAV_CMD_DO_CHANGE_SPEED, 1, -2.0) == M.MAV_RESULT_ACCEPTED
    assert m.cruise_mps is None                                            # -2: the default
    for bad in ((7, 0.5), (1, -3.0), (1, math.nan)):
        assert command(s, link, M.MAV_CMD_DO_CHANGE_SPEED, *bad) == M.MAV_RESULT_DENIED
    assert m.cruise_mps is None and "speed" in s.said[-1]


def test_set_home_as_a_command_moves_rtl_s_home(sitl):
    s, link = sitl, Recorder()
    here = s.nav.view
    assert command(s, link, M.MAV_CMD_DO_SET_HOME, 1) == M.MAV_RESULT_ACCEPTED
    assert s.nav.mission.home == pytest.approx((here.north, here.east))
    lat, lon, _ = ned_to_global(s.vcfg.home, 2.0, -1.0, 0.0)
    assert command(s, link, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, 30.0) == \
        M.MAV_RESULT_ACCEPTED
    assert s.nav.mission.home == pytest.approx((2.0, -1.0), abs=0.5)   # float32 degrees
    far = ned_to_global(s.vcfg.home, 5000.0, 0.0, 0.0)
    assert command(s, link, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, far[0], far[1], 30.0) == \
        M.MAV_RESULT_DENIED                                   # outside the geofence
    assert s.nav.mission.home == pytest.approx((2.0, -1.0), abs=0.5)   # float32 degrees
