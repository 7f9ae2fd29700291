"""The SITL's LAND failsafe controller (``sitl.land_controller``) taking over from a dead
companion, in process: the AFTTCS hovers at 1.5 m, its last command is flown open loop for
SIM_FS_TMO = 0.5 s (what the vehicle does while it waits for the link to come back), then the
failsafe lands. The end-to-end version (real processes, SIGKILL) is in tests/test_e2e_restart.py;
this one covers many more take-over states, seeded, in a few seconds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from qafttc_mav.afttcs.controller import TrackingController, design, load_controller_config
from qafttc_mav.autopilot.failsafe import land_controller
from qafttc_mav.params import load_vehicle_config
from qafttc_mav.statevec import IX, IY, IZ, VehicleState
from qafttc_mav.vehicle.plant import Plant

VCFG = load_vehicle_config()
CCFG = load_controller_config()
P = VCFG.vehicle
FS_TMO_S = 0.5


@pytest.fixture(scope="module")
def afttcs_design():
    return design(P, CCFG, "afttcs")


def _take_over(seed: int, kill_step: int, d, loe: float = 0.0):
    """Hover with the AFTTCS, kill it at ``kill_step``, fly its last command for SIM_FS_TMO,
    then the failsafe for 6 s. Returns (worst and final horizontal distance from the kill
    point, the plant)."""
    plant = Plant(VCFG, seed=seed, initial=VehicleState.hover((0.0, 0.0, 1.5), P.hover_thrust_n))
    ctrl, ref, u = None, np.array([0.0, 0.0, 1.5, 0.0]), None
    for k in range(kill_step):
        if loe and k == 100:
            plant.set_loe(1, loe)                           # a fault the AFTTCS compensated
        y = plant.measure()
        if ctrl is None:
            ctrl = TrackingController(P, CCFG, "afttcs", y, d=d)
        u = ctrl.step(y, ref, [plant.u_applied] if k else None).u
        plant.step(u)
    kill = (plant.x[IX], plant.x[IY])
    worst, hold = 0.0, None
    for k in range(int(6.0 / P.dt_s)):
        if k < int(FS_TMO_S / P.dt_s):
            plant.step(u)                                   # the stale last command
        else:
            hold = hold or (float(plant.x[IX]), float(plant.x[IY]))
            plant.step(land_controller(plant.measure(), plant.params, plant.on_ground, hold))
        worst = max(worst, math.hypot(plant.x[IX] - kill[0], plant.x[IY] - kill[1]))
    return worst, math.hypot(plant.x[IX] - kill[0], plant.x[IY] - kill[1]), plant


def test_failsafe_catches_the_stale_command_within_0p2_m(afttcs_design):
    """12 seeded take-overs (tilts up to 0.14 rad, roll rates up to 0.6 rad/s at the take-over):
    issue 9's bar is 0.2 m of horizontal drift. Measured 0.14 m (0.33 m with the former gains)."""
    worst_all = []
    for seed in range(12):
        worst, end, plant = _take_over(seed, 500 + 37 * seed, afttcs_design)
        assert not plant.crashed, (seed, plant.crash_reason)
        assert plant.on_ground, f"seed {seed}: not landed after 6 s"
        assert end < 0.05, (seed, end)
        worst_all.append(worst)
    assert max(worst_all) < 0.2, worst_all


def test_failsafe_lands_near_its_start_with_a_motor_at_loe_0p3(afttcs_design):
    """Motor 1 at LOE 0.3 from 2 s on, compensated by the AFTTCS, then the kill at 10 s. The
    failsafe has no integrator and does not know the fault: the lost torque becomes a tilt,
    which its stiff attitude loop keeps small (measured 0.15 m; 1.43 m with the former gains)."""
    worst, end, plant = _take_over(0, 500, afttcs_design, loe=0.3)
    assert not plant.crashed and plant.on_ground
    assert worst < 0.3, worst


def test_failsafe_hold_keeps_the_altitude_then_lands():
    """COM_FAIL_ACT_T: the failsafe first holds (``hold_z``), then lands where it held."""
    plant = Plant(VCFG, seed=3, initial=VehicleState.hover((0.0, 0.0, 1.5), P.hover_thrust_n))
    zs = []
    for _ in range(int(3.0 / P.dt_s)):
        plant.step(land_controller(plant.measure(), plant.params, plant.on_ground, (0.0, 0.0),
                                   hold_z=1.5))
        zs.append(plant.x[IZ])
    assert max(abs(z - 1.5) for z in zs) < 0.05, (min(zs), max(zs))
    for _ in range(int(5.0 / P.dt_s)):
        plant.step(land_controller(plant.measure(), plant.params, plant.on_ground, (0.0, 0.0)))
    assert plant.on_ground and not plant.crashed
    assert math.hypot(plant.x[IX], plant.x[IY]) < 0.05


def test_failsafe_output_is_within_the_actuator_range_and_off_on_the_ground():
    y = np.zeros(12)
    y[4] = 1.0
    y[6], y[7] = 0.6, -5.0                 # a hard roll and roll rate: saturates, stays in range
    u = land_controller(y, P, False, (0.0, 0.0))
    assert np.all(u >= 0.0) and np.all(u <= P.pwm_input_max)
    assert np.array_equal(land_controller(y, P, True, (0.0, 0.0)), np.zeros(4))
    level = np.zeros(12)
    level[4] = 1.0
    # level, at rest, on the hold point: collective for a 0.5 m/s descent, all motors equal
    u = land_controller(level, P, False, (0.0, 0.0))
    expected = P.mass_kg * (P.gravity_mps2 - 1.0) / 4 / P.thrust_gain_n
    assert u == pytest.approx(np.full(4, expected), rel=1e-12)
