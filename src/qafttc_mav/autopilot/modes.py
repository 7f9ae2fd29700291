"""Flight modes of the vehicle and how ground tools encode them (pure tables, no I/O).

The vehicle says ``MAV_AUTOPILOT_GENERIC``. Ground tools then encode a mode two ways:

- **PX4 main/sub modes** (MAVSDK, QGroundControl): ``custom_mode = main << 16 | sub << 24``
  in SET_MODE and HEARTBEAT; in MAV_CMD_DO_SET_MODE param2 = main, param3 = sub.
- **ArduCopter mode numbers** (MAVProxy and pymavlink's ``set_mode``, which map a generic
  quadrotor with ArduCopter's table): MAV_CMD_DO_SET_MODE param1 = 1 (custom mode enabled),
  param2 = number, param3 = 0, or SET_MODE custom_mode = number.

The HEARTBEAT reports the PX4 encoding (MAVSDK's ``Telemetry.flight_mode`` reads it). The two
encodings overlap in DO_SET_MODE when param3 = 0: main 3 (PX4 POSCTL, ArduCopter AUTO), 6
(OFFBOARD, RTL), 4 (AUTO with no sub mode, GUIDED), 5 (ACRO, LOITER). A request is read as PX4
when param3 != 0, or param1 carries the armed flag (MAVSDK sets it when armed; MAVProxy sends
exactly 1), or param2 is OFFBOARD (6) while an offboard set-point stream is live (MAVSDK's
``Offboard.start``); otherwise as ArduCopter's number. The mode table is in sitl/README.md.
"""

from __future__ import annotations

import enum


class Mode(enum.Enum):
    HOLD = "HOLD"            # hold the position where the mode was entered (PX4 AUTO.LOITER)
    TAKEOFF = "TAKEOFF"      # climb to the takeoff altitude above the take-off point, then HOLD
    MISSION = "MISSION"      # fly the uploaded mission
    RTL = "RTL"              # climb to RTL_RETURN_ALT, fly home, land
    LAND = "LAND"            # descend where it is and disarm on the ground
    OFFBOARD = "OFFBOARD"    # follow a stream of set-points (PX4); a lost stream -> HOLD
    GUIDED = "GUIDED"        # follow the last set-point, no stream needed (ArduPilot GUIDED);
    #                          scripted runs fly in it


PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 3, 4, 6
PX4_MAIN_ALTCTL, PX4_MAIN_MANUAL, PX4_MAIN_STABILIZED = 2, 1, 7
PX4_SUB_READY, PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_MISSION = 1, 2, 3, 4
PX4_SUB_RTL, PX4_SUB_LAND = 5, 6

# mode -> (main, sub) reported in the HEARTBEAT. GUIDED has no PX4 counterpart: it reports as
# OFFBOARD, the PX4 mode that also flies external set-points.
PX4_REPORT = {
    Mode.HOLD: (PX4_MAIN_AUTO, PX4_SUB_LOITER),
    Mode.TAKEOFF: (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF),
    Mode.MISSION: (PX4_MAIN_AUTO, PX4_SUB_MISSION),
    Mode.RTL: (PX4_MAIN_AUTO, PX4_SUB_RTL),
    Mode.LAND: (PX4_MAIN_AUTO, PX4_SUB_LAND),
    Mode.OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
    Mode.GUIDED: (PX4_MAIN_OFFBOARD, 0),
}

# PX4 (main, sub) accepted -> mode. The position-holding manual modes (no RC here) hold.
PX4_ACCEPT = {
    (PX4_MAIN_AUTO, PX4_SUB_LOITER): Mode.HOLD,
    (PX4_MAIN_AUTO, PX4_SUB_READY): Mode.HOLD,
    (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF): Mode.TAKEOFF,
    (PX4_MAIN_AUTO, PX4_SUB_MISSION): Mode.MISSION,
    (PX4_MAIN_AUTO, PX4_SUB_RTL): Mode.RTL,
    (PX4_MAIN_AUTO, PX4_SUB_LAND): Mode.LAND,
    (PX4_MAIN_OFFBOARD, 0): Mode.OFFBOARD,
    (PX4_MAIN_POSCTL, 0): Mode.HOLD,
    (PX4_MAIN_ALTCTL, 0): Mode.HOLD,
}

# ArduCopter mode numbers (pymavlink mode_mapping_acm) -> mode
ACM_ACCEPT = {
    5: Mode.HOLD,      # LOITER
    16: Mode.HOLD,     # POSHOLD
    17: Mode.HOLD,     # BRAKE
    2: Mode.HOLD,      # ALT_HOLD
    3: Mode.MISSION,   # AUTO
    4: Mode.GUIDED,    # GUIDED
    6: Mode.RTL,       # RTL
    9: Mode.LAND,      # LAND
}
MAV_MODE_FLAG_SAFETY_ARMED = 128


def px4_custom_mode(mode: Mode) -> int:
    main, sub = PX4_REPORT[mode]
    return (main << 16) | (sub << 24)


def decode_custom_mode(custom_mode: int) -> Mode | None:
    """SET_MODE's custom_mode: the PX4 layout when any of bits 16-31 is set, else ArduCopter's."""
    custom_mode = int(custom_mode)
    if custom_mode >= 1 << 16:
        if custom_mode & 0xFFFF:
            return None
        return PX4_ACCEPT.get(((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF))
    return ACM_ACCEPT.get(custom_mode)


def decode_do_set_mode(param1: float, param2: float, param3: float,
                       offboard_stream: bool = False) -> Mode | None:
    """MAV_CMD_DO_SET_MODE's parameters -> mode, or None when it names no mode we fly (see the
    module docstring for how the two encodings are told apart)."""
    base, main, sub = int(param1), int(param2), int(param3)
    if main >= 1 << 16:                       # a whole PX4 custom_mode in param2
        return decode_custom_mode(main)
    px4 = sub != 0 or bool(base & MAV_MODE_FLAG_SAFETY_ARMED) or (
        main == PX4_MAIN_OFFBOARD and offboard_stream)
    if px4:
        return PX4_ACCEPT.get((main, sub))
    return ACM_ACCEPT.get(main)
