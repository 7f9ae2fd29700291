"""Every handler of wire input is total (issue "Trust, round two"): whatever field values a frame
carries -- NaN, infinities, 1e30, negative, out-of-range integers, junk text -- the vehicle's
services and the companion answer with the protocol's error or ignore it; none raises.

The frames are built from pymavlink's own message definitions (every field of every message the
vehicle or the companion reads), packed and parsed by pymavlink as the real links do, and handed
to the real Router and Companion handlers in process (sockets bound, no loop running). A handler
that raises is counted as "handler error" by the router's guard: that count must stay 0.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from qafttc_mav.orchestration.supervision import free_udp_port
from qafttc_mav.params import load_vehicle_config

# messages a ground tool may send the vehicle (router.py and its services read these)
GROUND = ("COMMAND_LONG", "COMMAND_INT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
          "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
          "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
          "MISSION_ACK", "SET_MODE", "FILE_TRANSFER_PROTOCOL", "TIMESYNC",
          "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "ODOMETRY",
          "EXTENDED_SYS_STATE", "ACTUATOR_OUTPUT_STATUS", "HEARTBEAT", "STATUSTEXT",
          "RADIO_STATUS")
# messages the vehicle's offboard link reads from the companion
COMPANION = ("HIL_ACTUATOR_CONTROLS", "STATUSTEXT", "NAMED_VALUE_INT", "HEARTBEAT",
             "COMMAND_LONG")
# what the companion reads from the vehicle
VEHICLE = ("ODOMETRY", "ACTUATOR_OUTPUT_STATUS", "EXTENDED_SYS_STATE", "HEARTBEAT",
           "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG")
COMMANDS = (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_INJECT_FAILURE,
            M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_DO_SET_MODE,
            M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_MISSION_START, M.MAV_CMD_DO_SET_MISSION_CURRENT,
            M.MAV_CMD_USER_1, M.MAV_CMD_USER_2, M.MAV_CMD_GET_HOME_POSITION,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0,
            65535)
FLOATS = (math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0, 1.0, -1.0, 0.5, 1.7, 90.0, 1e-45,
          3.4e38, 21196.0, 420.0)
INT_RANGE = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
             "int16_t": (-32768, 32767), "uint32_t": (0, 2 ** 32 - 1),
             "int32_t": (-2 ** 31, 2 ** 31 - 1), "uint64_t": (0, 2 ** 64 - 1),
             "int64_t": (-2 ** 63, 2 ** 63 - 1)}


def _value(rng: random.Random, ftype: str, name: str):
    if ftype in ("float", "double"):
        return rng.choice(FLOATS) if rng.random() < 0.7 else rng.uniform(-1e4, 1e4)
    if ftype == "char":
        return bytes(rng.randrange(256) for _ in range(rng.randrange(0, 60)))
    lo, hi = INT_RANGE[ftype]
    if name == "command":
        return rng.choice(COMMANDS)
    return rng.choice((lo, hi, 0, 1, 2, rng.randint(lo, hi)))


def random_frame(rng: random.Random, mtype: str, tx: M.MAVLink, target=(1, 1)):
    """A frame of ``mtype`` with random, often hostile, field values (targets mostly ours)."""
    cls = M.mavlink_map[getattr(M, f"MAVLINK_MSG_ID_{mtype}")]
    args = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))    # (wire order)
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths[name]
        if name == "target_system" and rng.random() < 0.9:
            args.append(target[0])
        elif name == "target_component" and rng.random() < 0.9:
            args.append(rng.choice((target[1], 0)))
        elif n and ftype != "char":
            args.append([_value(rng, ftype, name) for _ in range(n)])
        else:
            args.append(_value(rng, ftype, name))
    msg = cls(*args)
    buf = msg.pack(tx)
    tx.seq = (tx.seq + 1) % 256
    out = M.MAVLink(None)
    out.robust_parsing = True
    msgs = [m for m in (out.parse_buffer(buf) or []) if m.get_type() == mtype]
    return (msgs[0], buf) if msgs else (None, buf)


@pytest.fixture(scope="module")
def sitl():
    from qafttc_mav.sitl.vehicle import Sitl, SitlOptions
    vcfg = load_vehicle_config()
    opts = SitlOptions(gcs_bind=("127.0.0.1", free_udp_port()),
                       gcs_remote=("127.0.0.1", free_udp_port()),
                       offboard_bind=("127.0.0.1", free_udp_port()),
                       offboard_remote=("127.0.0.1", free_udp_port()), start_in_air=True)
    s = Sitl(vcfg, opts)
    yield s
    s.gcs.close()
    s.off.close()


def test_no_frame_makes_a_vehicle_handler_raise(sitl):
    rng = random.Random(0)
    gcs_tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
    comp_tx = M.MAVLink(None, srcSystem=1, srcComponent=191)
    n = 0
    for i in range(6000):
        from_companion = i % 5 == 0
        link = sitl.off if from_companion else sitl.gcs
        other = sitl.gcs if from_companion else sitl.off
        mtype = rng.choice(COMPANION if from_companion else GROUND)
        msg, raw = random_frame(rng, mtype, comp_tx if from_companion else gcs_tx)
        if msg is None:
            continue
        try:
            sitl.router.handle(link, other, msg, raw)
        except Exception as exc:      # what the router's guard would count as "handler error"
            pytest.fail(f"{mtype} {msg.to_dict()} raised {type(exc).__name__}: {exc}")
        n += 1
        if i % 50 == 0:                  # let the navigator and missions see time pass
            sitl._advance(np.full(4, sitl.plant.params.hover_input))
            for ln in (sitl.gcs, sitl.off):
                ln._pending.clear()
                ln._pending_bytes = 0
    print(f"TOTALITY vehicle: {n} hostile frames handled, none raised")
    assert n > 5000
    tg = sitl.nav.target
    assert tg is None or all(math.isfinite(v) for v in tg) and abs(tg[3]) <= math.pi


def test_no_frame_makes_the_companion_handler_raise():
    from qafttc_mav.afttcs.controller import load_controller_config
    from qafttc_mav.companion import Companion, CompanionOptions
    rng = random.Random(1)
    c = Companion(load_vehicle_config(), load_controller_config(),
                  CompanionOptions(bind=("127.0.0.1", free_udp_port()),
                                   remote=("127.0.0.1", free_udp_port()), predicted_blocks=0))
    tx = M.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        n = 0
        for i in range(3000):
            mtype = rng.choice(VEHICLE)
            msg, _ = random_frame(rng, mtype, tx, target=(1, 191))
            if msg is None:
                continue
            try:
                c._handle(msg)
            except Exception as exc:
                pytest.fail(f"{mtype} {msg.to_dict()} raised {type(exc).__name__}: {exc}")
            n += 1
        print(f"TOTALITY companion: {n} hostile frames handled, none raised")
        assert n > 2500
        r = c.reference
        assert r is None or np.all(np.isfinite(r))
    finally:
        c.link.close()
