"""The vehicle's telemetry: what each message says, and the streams at their intervals.

Everything is stamped with simulated time (time_boot_ms = k dt). ``MESSAGES`` are the messages
the vehicle can send; ``DEFAULT_INTERVALS_S`` those it streams unasked (changeable with
MAV_CMD_SET_MESSAGE_INTERVAL; 0 restores the default, -1 stops a stream).

Health (SYS_STATUS): gyro, accelerometer, magnetometer and GPS are simulated and always healthy;
the geofence (the navigator refuses targets outside it) is present, enabled and never breached;
the motor-outputs bit is cleared while the companion's FDD reports a motor fault (its FDD_MASK,
see companion.py) or the vehicle has crashed; the yaw-position bit (MAV_SYS_STATUS_SENSOR_YAW_
POSITION) is cleared while the companion flies with yaw given up after a motor loss (bit 4 of its
FDD mask); MAV_SYS_STATUS_PREARM_CHECK is healthy when the pre-arm checks pass (sitl/README.md
lists them).
"""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as M

from ..autopilot.modes import px4_custom_mode
from ..mavlink.frames import FDD_MASK_YAW_FREE
from ..autopilot.navigator import Landed
from .status import VehicleStatus

EARTH_RADIUS_M = 6378137.0
DEFAULT_INTERVALS_S = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 0.2,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.2,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.05,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 0.2,
    M.MAVLINK_MSG_ID_VFR_HUD: 0.2,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 0.1,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
}
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL |
           M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_GPS |
           M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_SENSOR_BATTERY |
           M.MAV_SYS_STATUS_GEOFENCE | M.MAV_SYS_STATUS_PREARM_CHECK |
           M.MAV_SYS_STATUS_SENSOR_YAW_POSITION)
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT |
                M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE |
                M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT |
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED |
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)


def ned_to_global(home, north: float, east: float, down: float):
    """Flat-earth NED around home -> (lat deg, lon deg, alt AMSL m)."""
    lat = home.lat_deg + math.degrees(north / EARTH_RADIUS_M)
    lon = home.lon_deg + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))))
    return lat, lon, home.alt_m - down


def global_to_ned(home, lat_deg: float, lon_deg: float):
    """(lat, lon) -> (north, east) m around home (the inverse of ned_to_global)."""
    north = math.radians(lat_deg - home.lat_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - home.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))
    return north, east


def _i16(v: float) -> int:
    return int(round(max(-32767, min(32767, v))))


class Streams:
    """The vehicle's telemetry: ``vehicle`` (sitl/vehicle.Sitl) gives its status
    (``vehicle.status()``, status.py), the links' counters and the missions' progress."""

    def __init__(self, vehicle, dt: float):
        self.v = vehicle
        self.dt = dt
        self.intervals = dict(DEFAULT_INTERVALS_S)
        self.next_send = {mid: 0.0 for mid in self.intervals}
        self._idle_hb = 0.0

    def restart(self) -> None:
        """A new flight: every stream due at time 0."""
        self.next_send = {mid: 0.0 for mid in self.intervals}

    def send_due(self, link, status: VehicleStatus | None = None) -> bool:
        """Queue the messages due now on ``link`` (made from ``status``, now if not given); True
        when the heartbeat was among them (the vehicle's counters go with it, once a second)."""
        beat = False
        due = self.due()
        if not due:
            return False
        status = status or self.v.status()
        for mid in due:
            link.queue(self.message(mid, link.tx, status))
            if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
                for m in self.counters(link.tx):
                    link.queue(m)
                beat = True
        return beat

    def idle_heartbeat(self, link) -> None:
        """While the clock is held, the heartbeat goes on on the wall clock (a GCS must not
        time out)."""
        now = time.monotonic()
        if now - self._idle_hb >= 1.0:
            self._idle_hb = now
            link.send(self.heartbeat(link.tx))

    # ------------------------------------------------------------------ intervals
    def set_interval(self, mid: int, us: float) -> bool:
        if mid not in DEFAULT_INTERVALS_S:
            return False
        if us == 0:
            self.intervals[mid] = DEFAULT_INTERVALS_S[mid]
        elif us < 0:
            self.intervals[mid] = None
        else:
            self.intervals[mid] = max(us * 1e-6, self.dt)
        self.next_send[mid] = self.v.k * self.dt
        return True

    def due(self):
        """Messages due at this step (their next time moved on)."""
        t = self.v.k * self.dt
        out = []
        for mid, interval in self.intervals.items():
            if interval is None or interval <= 0:
                continue
            if t + 1e-9 >= self.next_send[mid]:
                out.append(mid)
                self.next_send[mid] += interval
                if self.next_send[mid] <= t + 1e-9:
                    self.next_send[mid] = t + interval
        return out

    def counters(self, tx) -> list:
        """The vehicle's full link counters (both links), 1 Hz with the heartbeat, as
        NAMED_VALUE_INT: V_RX datagrams received, V_DROP everything refused, V_BAD bad data
        and truncated frames, V_REJ decoded but refused, V_WRONG for another system, V_SIG
        refused by signing (unsigned, badly signed, timestamp too old), V_UNBOUND from a
        sender that is not the bound companion."""
        v = self.v
        c = [v.gcs.counters, v.off.counters]
        tb = int(round(v.k * self.dt * 1000)) & 0xFFFFFFFF
        vals = (("V_RX", sum(x.datagrams for x in c)), ("V_DROP", sum(x.dropped for x in c)),
                ("V_BAD", sum(x.bad_data + x.truncated for x in c)),
                ("V_REJ", sum(x.rejected for x in c)), ("V_WRONG", sum(x.wrong_target for x in c)),
                ("V_SIG", sum(x.signing_refused for x in c)),
                ("V_UNBOUND", sum(x.unbound for x in c)))
        return [tx.named_value_int_encode(tb, n.encode(), min(val, 2 ** 31 - 1)) for n, val in vals]

    # ------------------------------------------------------------------ messages
    @staticmethod
    def system_status(st: VehicleStatus) -> int:
        if st.crashed:
            return M.MAV_STATE_EMERGENCY
        if st.fdd_mask or st.failsafe:
            return M.MAV_STATE_CRITICAL
        return M.MAV_STATE_ACTIVE if st.armed else M.MAV_STATE_STANDBY

    @staticmethod
    def base_mode(st: VehicleStatus) -> int:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED | \
            M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if st.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def heartbeat(self, tx, st: VehicleStatus | None = None):
        st = st or self.v.status()
        return tx.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_GENERIC,
                                   self.base_mode(st), px4_custom_mode(st.mode),
                                   self.system_status(st))

    def extended_sys_state(self, tx, st: VehicleStatus | None = None):
        st = st or self.v.status()
        return tx.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, int(st.landed))

    @staticmethod
    def health(st: VehicleStatus) -> int:
        h = SENSORS
        if st.fdd_mask or st.crashed:
            h &= ~M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        if st.fdd_mask & FDD_MASK_YAW_FREE:
            h &= ~M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
        if st.prearm_failures:
            h &= ~M.MAV_SYS_STATUS_PREARM_CHECK
        if st.battery_low:
            h &= ~M.MAV_SYS_STATUS_SENSOR_BATTERY
        return h

    def message(self, mid: int, tx, st: VehicleStatus | None = None):
        """The message ``mid`` for the vehicle's status ``st`` (now, if not given), or None if
        the vehicle does not produce it."""
        st = st or self.v.status()
        tb = int(round(st.k * self.dt * 1000))
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat(tx, st)
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return self.extended_sys_state(tx, st)
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            v = self.v
            c = [v.gcs.counters, v.off.counters]
            # drop_rate_comm: datagrams dropped over the last 10 s (either link, the worse);
            # errors_comm: dropped datagrams; errors_count1..4: bad data (incl. signatures),
            # truncated, wrong target, refused (rejected, unbound sender). They saturate at
            # 65535 (uint16); the full counts are the V_* NAMED_VALUE_INTs (counters()).
            drop_rate = int(round(10000 * max(x.drop_rate() for x in c)))
            b, bp = st.battery, st.battery_params
            sat = lambda n: min(65535, n)  # noqa: E731
            return tx.sys_status_encode(
                SENSORS, SENSORS, self.health(st), 0, int(round(b.voltage_v * 1000)),
                int(round(b.current_a * 100)), int(round(100 * b.remaining(bp))), drop_rate,
                sat(sum(x.dropped_datagrams + x.rejected + x.wrong_target + x.unbound for x in c)),
                sat(sum(x.bad_data + x.signing_refused for x in c)),
                sat(sum(x.truncated for x in c)), sat(sum(x.wrong_target for x in c)),
                sat(sum(x.rejected + x.unbound for x in c)))
        ned = st.ned
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            return tx.attitude_encode(tb, *ned.euler, *ned.rates)
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return tx.local_position_ned_encode(tb, *ned.pos, *ned.vel)
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = ned_to_global(st.home, *ned.pos)
            hdg = int(round(math.degrees(ned.euler[2]) % 360 * 100)) % 36000
            return tx.global_position_int_encode(
                tb, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                int(round(-ned.pos[2] * 1000)), *(_i16(x * 100) for x in ned.vel), hdg)
        if mid == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            lat, lon, alt = ned_to_global(st.home, *ned.pos)
            gs = math.hypot(ned.vel[0], ned.vel[1])
            cog = int(round(math.degrees(math.atan2(ned.vel[1], ned.vel[0])) % 360 * 100)) % 36000
            return tx.gps_raw_int_encode(st.time_us, M.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)),
                                         int(round(lon * 1e7)), int(round(alt * 1000)), 50, 80,
                                         int(round(gs * 100)), cog if gs > 0.05 else 65535, 14)
        if mid == M.MAVLINK_MSG_ID_VFR_HUD:
            hdg = int(round(math.degrees(ned.euler[2]))) % 360
            thr = int(round(100 * min(max(sum(st.u_applied) / (4 * st.u_max), 0.0), 1.0)))
            gs = math.hypot(ned.vel[0], ned.vel[1])
            return tx.vfr_hud_encode(gs, gs, hdg, thr, st.home.alt_m - ned.pos[2], -ned.vel[2])
        if mid == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            b, bp = st.battery, st.battery_params
            cell_mv = int(round(1000 * b.voltage_v / bp.cells))
            cells = [cell_mv] * bp.cells + [65535] * (10 - bp.cells)
            return tx.battery_status_encode(
                0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, cells,
                int(round(b.current_a * 100)), int(round(b.consumed_mah)), -1,
                int(round(100 * b.remaining(bp))))
        if mid == M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            pwm = [int(round(1000 + 1000 * min(max(x / st.u_max, 0.0), 1.0))) for x in st.u_applied]
            return tx.servo_output_raw_encode(st.time_us & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0)
        if mid == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self.v.missions.current_message(tx)
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return tx.autopilot_version_encode(CAPABILITIES, 0x00020000, 0, 0, 0, [0] * 8, [0] * 8,
                                               [0] * 8, 0, 0, 0x51BA11 + st.instance)
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            n, e = self.v.nav.mission.home            # moved by a mission's DO_SET_HOME
            lat, lon, alt = ned_to_global(st.home, n, e, 0.0)
            return tx.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                           int(round(alt * 1000)), n, e, 0.0,
                                           [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, st.time_us)
        return None


__all__ = ["Streams", "DEFAULT_INTERVALS_S", "ned_to_global", "global_to_ned", "Landed"]
