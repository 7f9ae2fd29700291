"""The companion's idea of the vehicle's time line (companion.py ``_on_state``): a restarted
vehicle whose state at t = 0 was lost on the way is taken up after three consistent states (as
a forward jump is), not refused as stale for ever; a single stray state is refused."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from qafttc_mav.afttcs.controller import load_controller_config
from qafttc_mav.companion import Companion, CompanionOptions
from qafttc_mav.orchestration.supervision import free_udp_port
from qafttc_mav.params import load_vehicle_config


@pytest.fixture
def companion():
    c = Companion(load_vehicle_config(), load_controller_config(),
                  CompanionOptions(bind=("127.0.0.1", free_udp_port()),
                                   remote=("127.0.0.1", free_udp_port()), predicted_blocks=0))
    yield c
    c.link.close()


def state(tx, t_us: int):
    msg = tx.odometry_encode(t_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 0.0, 0.0, -1.0,
                             [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0, 0, 0, [float("nan")] + [0.0] * 20,
                             [float("nan")] + [0.0] * 20, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)
    return M.MAVLink(None).parse_buffer(msg.pack(tx))[0]


def test_a_restarted_vehicle_is_taken_up_without_its_first_state(companion):
    tx = M.MAVLink(None, srcSystem=1, srcComponent=1)
    for k in range(100):                                  # 2 s of a flight
        companion._handle(state(tx, k * 20_000))
    assert companion.last_state_us == 99 * 20_000
    # one stray state from 1.5 s back: refused, the flight goes on
    companion._handle(state(tx, 500_000))
    companion._handle(state(tx, 100 * 20_000))
    assert companion.last_state_us == 100 * 20_000
    assert companion.link.counters.by_reason.get("state time jump") == 1
    # the vehicle restarted: its state at 0 is lost, 20, 40, 60 ms arrive
    for k in (1, 2, 3):
        companion._handle(state(tx, k * 20_000))
    assert companion.last_state_us == 60_000, "the restarted vehicle was not taken up"
    assert companion.link.counters.by_reason.get("stale state", 0) == 0
