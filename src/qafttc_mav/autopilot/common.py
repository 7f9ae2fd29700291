"""What the autopilot's parts share: the landed states, the view of the vehicle they are given
each step, their settings (thresholds included), the refusal they raise, and the geofence of
commanded targets. Pure logic: no MAVLink, no truth model."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class Landed(enum.IntEnum):       # MAV_LANDED_STATE values
    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass
class NavSettings:
    """Tunable by parameters (names in brackets: the vehicle's parameter table) and the thresholds of
    land detection and take-off."""

    takeoff_alt_m: float = 1.0           # MIS_TAKEOFF_ALT
    rtl_alt_m: float = 1.5               # RTL_RETURN_ALT
    acceptance_radius_m: float = 0.2     # NAV_ACC_RAD
    offboard_loss_s: float = 1.0         # COM_OF_LOSS_T: set-point stream lost -> HOLD
    disarm_land_s: float = 2.0           # COM_DISARM_LAND: disarm this long after touch-down
    disarm_preflight_s: float = 10.0     # COM_DISARM_PRFLT: armed on the ground without take-off
    xy_max_m: float = 5.0                # geofence of commanded targets (the companion's
    alt_min_m: float = 0.3               #   envelope by default)
    alt_max_m: float = 3.0
    land_depth_m: float = 0.3            # LAND aims this far below the ground (the AFTTCS's
    #                                      shaping gives a 0.5 m/s descent)
    stream_fresh_s: float = 0.5          # OFFBOARD needs a set-point younger than this to start
    rest_speed_mps: float = 0.3          # land detector: in contact and |vz| below this: resting
    rest_s: float = 0.5                  #   resting this long while descending: landed
    takeoff_detect_m: float = 0.3        # this high after lift-off (outside TAKEOFF, MISSION):
    #                                      in the air
    alt_reached_m: float = 0.1           # a take-off's or RTL climb's altitude reached within
    descend_target_down_m: float = -0.05  # in the air with a target this low: descending
    setpoint_takeoff_m: float = 0.2      # an OFFBOARD/GUIDED set-point this high lifts off
    # The companion's reference shaping (configs/afttcs.yaml reference_rate_limit): a mission's
    # DO_CHANGE_SPEED is clamped to these (faster would only be shaped back by the companion)
    max_speed_xy_mps: float = 1.0        # x and y (each axis; a leg's horizontal speed)
    max_speed_z_mps: float = 0.5
    max_yaw_rate: float = 0.5            # rad/s
    yaw_reached_rad: float = 0.21        # a mission heading reached within (PX4 MIS_YAW_ERR 12 deg)
    yaw_timeout_s: float = 10.0          # and given up after (said; PX4 MIS_YAW_TMT)


@dataclass
class VehicleView:
    """What the autopilot is told of the vehicle each step (its estimate)."""

    t: float
    north: float
    east: float
    down: float
    vz_down: float
    yaw: float
    contact: bool              # touching the ground
    crashed: bool = False


class Refused(Exception):
    """A command the autopilot does not accept now; the text says why (sent as STATUSTEXT)."""


def wrap_yaw(yaw: float) -> float:
    return math.atan2(math.sin(yaw), math.cos(yaw))          # to [-pi, pi]


def check_yaw(yaw: float | None) -> None:
    """A commanded yaw (rad, None: keep) is finite and within +/-2 pi (beyond: degrees?)."""
    if yaw is not None and not (math.isfinite(yaw) and abs(yaw) <= 2 * math.pi):
        raise Refused(f"yaw {yaw:g} rad beyond +/-2 pi (yaw is in radians)")


def check_target(s: NavSettings, north: float, east: float, alt: float,
                 yaw: float | None = None) -> None:
    """A commanded target inside the geofence (``alt`` above home, m), or Refused."""
    if not all(math.isfinite(v) for v in (north, east, alt)):
        raise Refused("target not finite")
    check_yaw(yaw)
    if abs(north) > s.xy_max_m or abs(east) > s.xy_max_m:
        raise Refused(f"target beyond the {s.xy_max_m:g} m geofence")
    if not s.alt_min_m <= alt <= s.alt_max_m:
        raise Refused(f"altitude {alt:.2f} m outside [{s.alt_min_m:g}, {s.alt_max_m:g}] m")
