"""The vehicle's router: what arrives on the GCS and offboard links, and where it goes.

Routing follows MAVLink's rules: a message for this component (1) or for everyone is handled
here; one for another system or component is forwarded to the other link, unchanged and in
order. Exceptions, each for a reason:

- **Set-points** (SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT) for the vehicle *or* the companion
  go to the navigator, not through: the navigator is the one source of the companion's
  reference, so that a mode owns the reference (see autopilot/navigator.py).
- **The companion's STATUSTEXT** (FDD detections) is re-sent as the vehicle's own, so that a GCS
  that shows only its autopilot's messages (MAVProxy, QGC's message window) shows them too.
- **The companion's NAMED_VALUE_INT FDD** (bit i-1: motor i diagnosed faulty, bit 4: yaw
  given up after a motor loss) is read for the
  health bits, and forwarded.
- Frames from the companion that the vehicle only routes (heartbeat, NAMED_VALUE_FLOAT) are
  CRC-checked and forwarded without decoding (they are most of the traffic).
- **Vehicle state from the GCS link** (ODOMETRY, EXTENDED_SYS_STATE, ACTUATOR_OUTPUT_STATUS and
  the other messages that describe a vehicle, ``VEHICLE_STATE``) is never forwarded to the
  companion: only the vehicle tells it its state. Such frames are refused and counted.
"""

from __future__ import annotations

import logging
import math
import select
import time

from pymavlink.dialects.v20 import common as M

from ..autopilot.modes import decode_custom_mode
from ..mavlink.frames import FDD_MASK_BITS, POS_IGNORE, YAW_IGNORE, mav_string
from ..mavlink.ids import AUTOPILOT_COMPID as COMPID, COMPANION_COMPID
from ..autopilot.navigator import Refused
from .streams import global_to_ned

log = logging.getLogger(__name__)
PASSTHROUGH = frozenset({M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, M.MAVLINK_MSG_ID_HEARTBEAT})
SETPOINTS = ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT")
FTP_NAK, FTP_ERR_UNKNOWN_COMMAND = 129, 7
GLOBAL_FRAMES = (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
# messages that describe a vehicle: arriving on the GCS link they are someone else's claim
VEHICLE_STATE = frozenset({
    "ODOMETRY", "EXTENDED_SYS_STATE", "ACTUATOR_OUTPUT_STATUS", "HIL_STATE",
    "HIL_STATE_QUATERNION", "LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION",
    "GLOBAL_POSITION_INT", "SERVO_OUTPUT_RAW", "SYS_STATUS", "HIL_ACTUATOR_CONTROLS"})


class Router:
    def __init__(self, vehicle):
        self.v = vehicle
        self.systems = {"gcs": set(), "offboard": set()}     # system ids heard on each link
        self.companion_heartbeat: float | None = None        # wall time of its last HEARTBEAT
        self.quiet = vehicle.gcs.quiet          # the vehicle's one rate-limited log
        self._last_routed_hil = -1

    # ------------------------------------------------------------------ input
    def poll(self, timeout: float, spin_s: float = 0.0) -> None:
        """Wait up to ``timeout`` for input on either link and handle all of it (``spin_s``:
        first spin on the offboard link, see UdpLink.wait_readable)."""
        v = self.v
        if spin_s > 0.0 and v.off.wait_readable(spin_s, spin_s):
            ready = [v.off]
        else:
            try:
                ready, _, _ = select.select([v.gcs, v.off], [], [], max(0.0, timeout - spin_s))
            except InterruptedError:
                return
        for link in ready:
            other = v.off if link is v.gcs else v.gcs
            bound = v.off.remote
            unbound_seen = None
            for msg, raw, peer in link.receive(PASSTHROUGH if link is v.off else frozenset()):
                if link is v.off and peer != bound:
                    # the offboard link is bound to the configured companion: nothing from
                    # another sender is read, routed or obeyed (counted once per datagram)
                    if unbound_seen is not peer:
                        unbound_seen = peer
                        link.counters.count("unbound", "not the bound companion")
                        self.quiet.warning("not the bound companion", "offboard: dropped frames "
                                           "from %s, not the bound companion %s", peer, bound)
                    continue
                if msg is None:               # routed unread (see PASSTHROUGH)
                    if link is v.off and raw[7] == M.MAVLINK_MSG_ID_HEARTBEAT and raw[8] == 0 \
                            and raw[6] == COMPANION_COMPID:
                        self.companion_heartbeat = time.monotonic()
                    other.queue_raw(raw)
                    continue
                try:
                    self.handle(link, other, msg, raw)
                except Exception as exc:  # a handler bug must never stop the vehicle
                    link.counters.count("rejected", "handler error")
                    self.quiet.warning("handler error", "%s: error handling %s from %d/%d: %s: %s",
                                       link.name, msg.get_type(), msg.get_srcSystem(),
                                       msg.get_srcComponent(), type(exc).__name__, exc)

    def targets(self, link, msg) -> tuple[bool, bool]:
        """(handle here, forward) following MAVLink routing rules."""
        v = self.v
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        me = v.opts.sysid
        if ts is None:                       # broadcast message without a target
            return True, True
        if ts not in (0, me):
            other = v.off if link is v.gcs else v.gcs
            if ts in self.systems[other.name]:
                return False, True           # routed to the system on the other link
            link.counters.count("wrong_target", "wrong target system")
            self.quiet.warning("wrong target system", "%s: dropped %s for unknown system %d",
                               link.name, msg.get_type(), ts)
            return False, False
        if tc in (None, 0):
            return True, True
        if tc == COMPID:
            return True, False
        return False, True                   # e.g. the companion's component

    def handle(self, link, other, msg, raw) -> None:
        v = self.v
        mtype = msg.get_type()
        if msg.get_srcSystem() == v.opts.sysid and msg.get_srcComponent() == COMPID:
            return                            # our own echo
        self.systems[link.name].add(msg.get_srcSystem())
        from_companion = link is v.off and msg.get_srcComponent() == COMPANION_COMPID
        if mtype == "HIL_ACTUATOR_CONTROLS" and link is not v.off:
            link.counters.count("unbound", "not the bound companion")
            self.quiet.warning("not the bound companion", "%s: dropped HIL_ACTUATOR_CONTROLS from "
                               "%d/%d: actuator commands come from the companion only", link.name,
                               msg.get_srcSystem(), msg.get_srcComponent())
            return
        if mtype in VEHICLE_STATE and link is v.gcs:
            link.counters.count("rejected", "vehicle state from another system")
            self.quiet.warning("vehicle state from another system", "%s: dropped %s from %d/%d: "
                               "only the vehicle tells the companion its state", link.name, mtype,
                               msg.get_srcSystem(), msg.get_srcComponent())
            return
        if mtype == "HIL_ACTUATOR_CONTROLS" and link is v.off:
            # one per control step on the GCS link, even when a resent state was answered twice
            if msg.time_usec != self._last_routed_hil:
                self._last_routed_hil = msg.time_usec
                other.queue_raw(raw)
            v.offboard.on_controls(link, msg, v.plant.params.pwm_input_max)
            return
        if from_companion and mtype == "STATUSTEXT":
            v.say(mav_string(msg.text), msg.severity, links=(v.gcs,))
            return
        if from_companion and mtype == "NAMED_VALUE_INT" and mav_string(msg.name) == "FDD":
            v.fdd_mask = int(msg.value) & FDD_MASK_BITS
            other.queue_raw(raw)
            return
        if mtype == "SETUP_SIGNING":
            self._setup_signing(link, msg)      # never forwarded
            return
        if mtype in SETPOINTS:
            ts, tc = msg.target_system, msg.target_component
            if ts in (0, v.opts.sysid) and tc in (0, COMPID, COMPANION_COMPID) and not from_companion:
                self._setpoint(link, msg)
                return
        here, forward = self.targets(link, msg)
        if forward:
            other.queue_raw(raw)          # leaves with the next flush, in order
        if not here:
            return
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            v.commands.handle(link, msg)
        elif mtype.startswith("PARAM_"):
            v.params.handle(link, msg)
        elif mtype.startswith("MISSION_"):
            v.missions.handle(link, msg)
        elif mtype == "SET_MODE":
            self._set_mode(link, msg)
        elif mtype == "FILE_TRANSFER_PROTOCOL":
            self._refuse_ftp(link, msg)
        elif mtype == "TIMESYNC" and msg.tc1 == 0:
            link.send(link.tx.timesync_encode(int(time.monotonic() * 1e9), msg.ts1))

    # ------------------------------------------------------------------ set-points and modes
    def _setpoint(self, link, msg) -> None:
        v = self.v
        mask = msg.type_mask
        use_pos = not mask & POS_IGNORE
        use_yaw = not mask & YAW_IGNORE
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
                return self._reject(link, "set-point frame not LOCAL_NED", msg.coordinate_frame)
            north, east, down = float(msg.x), float(msg.y), float(msg.z)
        else:
            if msg.coordinate_frame not in GLOBAL_FRAMES + (M.MAV_FRAME_GLOBAL,):
                return self._reject(link, "set-point frame not global", msg.coordinate_frame)
            north, east = global_to_ned(v.vcfg.home, msg.lat_int * 1e-7, msg.lon_int * 1e-7)
            alt = float(msg.alt)
            down = -(alt if msg.coordinate_frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                     else alt - v.vcfg.home.alt_m)
        if not use_pos and not use_yaw:
            # velocity and acceleration set-points are not flown (the AFTTCS tracks positions)
            return self._reject(link, "set-point without position or yaw", mask)
        yaw = float(msg.yaw) if use_yaw else None
        if yaw is not None and not (math.isfinite(yaw) and abs(yaw) <= 2 * math.pi):
            return self._reject(link, "set-point yaw not finite or beyond 2 pi", yaw)
        try:
            v.nav.setpoint(north, east, down, yaw, position=use_pos)
        except Refused as exc:
            return self._reject(link, "set-point refused", f"{exc}: {(north, east, down)}")

    def _reject(self, link, reason: str, detail) -> None:
        link.counters.count("rejected", reason)
        self.quiet.warning(reason, "%s: %s (%s)", link.name, reason, detail)

    def _setup_signing(self, link, msg) -> None:
        """SETUP_SIGNING: a new key, accepted only from a trusted link: signing is on, the
        frame came on the GCS link and it was signed with the current key (with signing on,
        nothing unsigned but RADIO_STATUS gets this far). See signing.py."""
        v = self.v
        if msg.target_system not in (0, v.opts.sysid):
            return
        why = None
        if v.signer is None:
            why = "signing is off (start the vehicle with --signing-key)"
        elif link is not v.gcs:
            why = "only on the GCS link"
        elif not (msg.get_header().incompat_flags & 0x01):
            why = "not signed"
        if why is not None:
            link.counters.count("rejected", "SETUP_SIGNING refused")
            self.quiet.warning("SETUP_SIGNING refused", "SETUP_SIGNING from %d/%d refused: %s",
                               msg.get_srcSystem(), msg.get_srcComponent(), why)
            v.say(f"SETUP_SIGNING refused: {why}"[:50], M.MAV_SEVERITY_WARNING, links=(link,))
            return
        key = bytes(msg.secret_key)
        if key == bytes(32):
            link.counters.count("rejected", "SETUP_SIGNING refused")
            v.say("SETUP_SIGNING refused: all-zero key", M.MAV_SEVERITY_WARNING, links=(link,))
            return
        v.signer.set_key(key)
        v.say("Signing key changed", M.MAV_SEVERITY_NOTICE, links=(link,))

    def _refuse_ftp(self, link, msg) -> None:
        """MAVLink FTP is not implemented (nor advertised): every request gets a NAK with
        UnknownCommand at once, so that a tool that tries it anyway (MAVProxy fetches
        parameters by FTP first) falls back to the parameter protocol instead of timing out."""
        p = bytes(msg.payload)
        if len(p) < 12:
            return
        seq = (p[0] | p[1] << 8) + 1
        reply = bytes((seq & 0xFF, (seq >> 8) & 0xFF, p[2], FTP_NAK, 1, p[3], 0, 0, 0, 0, 0, 0,
                       FTP_ERR_UNKNOWN_COMMAND)) + bytes(251 - 13)
        link.send(link.tx.file_transfer_protocol_encode(0, msg.get_srcSystem(),
                                                        msg.get_srcComponent(), reply))

    def _set_mode(self, link, msg) -> None:
        v = self.v
        mode = decode_custom_mode(msg.custom_mode) if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None
        result = M.MAV_RESULT_DENIED
        if mode is None:
            v.say(f"mode {msg.custom_mode} not supported", M.MAV_SEVERITY_WARNING)
        else:
            try:
                v.nav.set_mode(mode)
                result = M.MAV_RESULT_ACCEPTED
            except Refused as exc:
                v.say(str(exc)[:50], M.MAV_SEVERITY_WARNING)
        # as ArduPilot does: a COMMAND_ACK whose command is SET_MODE's message id
        link.send(link.tx.command_ack_encode(M.MAVLINK_MSG_ID_SET_MODE, result, 0, 0,
                                             msg.get_srcSystem(), msg.get_srcComponent()))
