"""The scenario driver's record (issue #8 items 5-6, no processes): only the vehicle's frames that
are broadcast or addressed to the driver go into the Recorder and the tlog, and a lockstep tlog is
stamped in simulated time (flight start + the vehicle's latest time), a real-time one in wall time.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from qafttc_mav.mavlink.ids import DRIVER_COMPID, DRIVER_SYSID
from qafttc_mav.orchestration.driver import Driver
from qafttc_mav.orchestration.recorder import Recorder, frame_sim_time, keep_for_record
from qafttc_mav.mavlink.link import TlogWriter

VEHICLE = 38                 # instance 37
OTHER_GCS = (246, 1)         # another ground tool on the same GCS link
T0 = 1_800_000_000.0


def _tx(sysid, compid):
    return M.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _frame(tx, msg) -> bytes:
    buf = bytes(msg.pack(tx))
    tx.seq = (tx.seq + 1) % 256
    return buf


def _decoded(frame: bytes):
    p = M.MAVLink(None)
    (m,) = p.parse_buffer(frame)
    return m


def _flight():
    """(frame, keep?) of a short stretch of a shared GCS link, as the driver receives it."""
    veh, comp, other, old = _tx(VEHICLE, 1), _tx(VEHICLE, 191), _tx(*OTHER_GCS), _tx(1, 1)
    ack = M.MAV_CMD_SET_MESSAGE_INTERVAL
    hb = (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_GENERIC, 0, 0, 4)
    sent = [
        (veh, veh.heartbeat_encode(*hb), True),
        (veh, veh.sys_status_encode(0, 0, 0, 0, 12600, -1, -1, 0, 0, 0, 0, 0, 0), True),
        (veh, veh.local_position_ned_encode(1000, 0.1, 0.2, -1.0, 0, 0, 0), True),
        # answers to the driver, and broadcast ones: kept
        (veh, veh.command_ack_encode(ack, 0, 0, 0, DRIVER_SYSID, DRIVER_COMPID), True),
        (veh, veh.command_ack_encode(ack, 0, 0, 0, 0, 0), True),
        (veh, veh.param_value_encode(b"SIM_MOT1_LOE", 0.25, M.MAV_PARAM_TYPE_REAL32, 9, 0), True),
        (comp, comp.named_value_float_encode(1020, b"LOE1", 0.01), True),
        # answers to another tool: dropped
        (veh, veh.command_ack_encode(ack, 0, 0, 0, *OTHER_GCS), False),
        (veh, veh.command_ack_encode(ack, 0, 0, 0, DRIVER_SYSID, 5), False),
        (veh, veh.mission_count_encode(*OTHER_GCS, 0, 0), False),
        (veh, veh.mission_count_encode(0, 7, 0, 0), False),
        # not the vehicle's system: dropped
        (other, other.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4), False),
        (old, old.local_position_ned_encode(5000, 9.0, 9.0, -9.0, 0, 0, 0), False),
        (other, other.statustext_encode(M.MAV_SEVERITY_INFO, b"FAULT m1 LOE 0.90 t=0.500"), False),
        # the vehicle again, later; a frame with no time keeps the latest
        (veh, veh.attitude_encode(1040, 0, 0, 0, 0, 0, 0), True),
        (veh, veh.statustext_encode(M.MAV_SEVERITY_WARNING, b"FAULT m2 LOE 0.30 t=1.040"), True),
        (comp, comp.hil_actuator_controls_encode(1060000, [0.5] * 16, 129, 1), True),
        (veh, veh.heartbeat_encode(*hb), True),
    ]
    return [(_frame(tx, msg), keep) for tx, msg, keep in sent]


def test_keep_for_record_by_source_and_target():
    for frame, keep in _flight():
        msg = _decoded(frame)
        assert keep_for_record(msg, VEHICLE) is keep, (msg.get_type(), msg.get_srcSystem())


def test_frame_sim_time():
    veh = _tx(VEHICLE, 1)
    assert frame_sim_time(veh.attitude_encode(1500, 0, 0, 0, 0, 0, 0)) == pytest.approx(1.5)
    assert frame_sim_time(veh.hil_actuator_controls_encode(2_000_000, [0] * 16, 0, 1)) == \
        pytest.approx(2.0)
    assert frame_sim_time(veh.heartbeat_encode(2, 0, 0, 0, 4)) is None
    # an epoch time_usec is wall-clock time, not the vehicle's
    assert frame_sim_time(veh.system_time_encode(int(T0 * 1e6), 0)) == 0.0    # its time_boot_ms
    assert frame_sim_time(veh.gps_raw_int_encode(int(T0 * 1e6), 3, 0, 0, 0, 0, 0, 0, 0, 8)) is None


def _finish(tmp_path, realtime: bool):
    rec = Recorder(300, 0.02, 1.0)
    tlog = TlogWriter(tmp_path / "t.tlog")
    drv = Driver(None, rec, None, None, True, 0.02, 1.0, realtime=realtime, tlog=tlog,
                  sysid=VEHICLE)
    drv.t0_wall = T0
    flight = _flight()
    for j, (frame, _) in enumerate(flight):
        drv.raw.append(frame)
        drv.raw_wall.append(T0 + 100.0 + j)        # wall-clock receive times (real time)
    drv.finish()
    tlog.close()
    conn = mavutil.mavlink_connection(str(tmp_path / "t.tlog"), dialect="common")
    got = []
    while (m := conn.recv_match()) is not None:
        got.append(m)
    conn.close()
    return rec, drv, flight, got


def test_finish_records_only_the_vehicles_frames_for_the_driver(tmp_path):
    rec, drv, flight, got = _finish(tmp_path, realtime=False)
    want = [_decoded(frame) for frame, keep in flight if keep]
    assert [(m.get_type(), m.get_srcSystem(), m.get_srcComponent()) for m in got] == \
        [(m.get_type(), m.get_srcSystem(), m.get_srcComponent()) for m in want]
    assert drv.dropped == len(flight) - len(want)
    assert not [m for m in got if getattr(m, "target_system", 0) not in (0, DRIVER_SYSID)]
    # the Recorder saw the same: the other system's position and fault text are not in the run
    assert rec.onsets == [(1.04, 2, 0.30)]
    assert rec.last_boot_ms == 1000
    assert rec.x[50, 0] == pytest.approx(0.1) and np.isnan(rec.x[250, 0])
    assert rec.actuator_msgs == 1


def test_lockstep_tlog_is_stamped_in_simulated_time(tmp_path):
    _, _, _, got = _finish(tmp_path, realtime=False)
    stamps = [m._timestamp - T0 for m in got]
    # HEARTBEAT, SYS_STATUS before any time: 0; then the latest vehicle time at each frame
    assert stamps == pytest.approx([0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.02, 1.04, 1.04, 1.06, 1.06],
                                   abs=1e-6)
    assert all(b >= a for a, b in zip(stamps, stamps[1:]))


def test_realtime_tlog_keeps_wall_clock_stamps(tmp_path):
    _, _, flight, got = _finish(tmp_path, realtime=True)
    kept = [j for j, (_, keep) in enumerate(flight) if keep]
    assert [m._timestamp - T0 for m in got] == pytest.approx([100.0 + j for j in kept], abs=1e-6)
