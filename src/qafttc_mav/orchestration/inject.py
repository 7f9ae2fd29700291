"""``qafttc-mav inject``: a fault injected into a running vehicle over its GCS link, as a
ground tool would (PARAM_SET SIM_MOTn_LOE or MAV_CMD_INJECT_FAILURE), with pymavlink's
mavutil connection."""

from __future__ import annotations

import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from ..errors import ProcessFailed
from ..mavlink.frames import mav_string
from ..mavlink.ids import DRIVER_COMPID, DRIVER_SYSID
from ..mavlink.signing import UNSIGNED_OK, load_key


def inject(connect: str, motor: int | None, loe: float | None, off: bool, clear: bool,
           sysid: int = 1, timeout: float = 3.0, signing_key: str | None = None) -> str:
    """``qafttc-mav inject``: PARAM_SET SIM_MOTn_LOE (``--loe``, motor 1..4) or
    MAV_CMD_INJECT_FAILURE (``--off`` / ``--clear``, motor 1..4 or 0: all motors; the motor is
    never implied); returns the vehicle's answer as text."""
    if sum((loe is not None, off, clear)) != 1:
        raise ValueError("inject: give exactly one of --loe, --off, --clear")
    if motor is None:
        raise ValueError("inject: give --motor (1..4; 0 for all motors with --off/--clear)")
    if off or clear:
        if not 0 <= motor <= 4:
            raise ValueError(f"inject: --motor must be 0..4 (0: all motors), got {motor}")
    elif not 1 <= motor <= 4 or not 0.0 <= loe <= 1.0:     # (NaN fails the comparison)
        raise ValueError("inject: --motor must be 1..4 and --loe within [0, 1]")
    url = connect if ":" in connect and not connect[0].isdigit() else f"udpout:{connect}"
    conn = mavutil.mavlink_connection(url, source_system=DRIVER_SYSID,
                                      source_component=DRIVER_COMPID, dialect="common")
    if signing_key:
        conn.setup_signing(load_key(signing_key), sign_outgoing=True,
                           allow_unsigned_callback=lambda _m, msgid: msgid in UNSIGNED_OK)
    try:
        deadline = time.monotonic() + timeout
        if off or clear:
            ftype = M.FAILURE_TYPE_OFF if off else M.FAILURE_TYPE_OK
            conn.mav.command_long_send(sysid, 1, M.MAV_CMD_INJECT_FAILURE, 0,
                                       M.FAILURE_UNIT_SYSTEM_MOTOR, ftype, motor, 0, 0, 0, 0)
            while time.monotonic() < deadline:
                m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
                if m is not None and m.command == M.MAV_CMD_INJECT_FAILURE:
                    res = M.enums["MAV_RESULT"][m.result].name
                    return f"COMMAND_ACK MAV_CMD_INJECT_FAILURE: {res}"
            raise ProcessFailed(f"no COMMAND_ACK from the vehicle at {connect} within {timeout:g} s")
        name = f"SIM_MOT{motor}_LOE"
        conn.mav.param_set_send(sysid, 1, name.encode(), loe, M.MAV_PARAM_TYPE_REAL32)
        while time.monotonic() < deadline:
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if m is not None and mav_string(m.param_id) == name:
                return f"PARAM_VALUE {name} = {m.param_value:.3f}"
        raise ProcessFailed(f"no PARAM_VALUE from the vehicle at {connect} within {timeout:g} s")
    finally:
        conn.close()
