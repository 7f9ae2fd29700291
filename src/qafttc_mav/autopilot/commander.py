"""The commander (as PX4's): the arming state, the pre-arm checks, and when arming or
disarming is refused. The navigator asks it and says what happened."""

from __future__ import annotations

from dataclasses import dataclass

from .common import Refused, VehicleView


@dataclass
class Commander:
    armed: bool = False
    armed_since: float | None = None      # simulated time of the last arming

    @staticmethod
    def prearm_failures(view: VehicleView | None, companion_ok: bool,
                        battery_ok: bool) -> list[str]:
        """The autopilot's pre-arm checks that fail now (the vehicle adds its own)."""
        out = []
        if view is None or view.crashed:
            out.append("vehicle crashed")
        if not companion_ok:
            out.append("no AFTTCS companion")
        if not battery_ok:
            out.append("battery low")
        if view is not None and not view.contact:
            out.append("not on the ground")
        return out

    def arm(self, t: float, failures: list[str], force: bool = False) -> bool:
        """Arm at time ``t`` (True), unless already armed (False); Refused with the failed
        checks unless ``force``."""
        if self.armed:
            return False
        if failures and not force:
            raise Refused("Arming denied: " + ", ".join(failures))
        self.armed, self.armed_since = True, t
        return True

    def may_disarm(self, on_ground: bool, force: bool = False) -> bool:
        """Whether a commanded disarm goes ahead (False: already disarmed); Refused in the air
        unless ``force`` (MAVLink's magic 21196)."""
        if not self.armed:
            return False
        if not on_ground and not force:
            raise Refused("Disarming denied: in the air (force with 21196)")
        return True

    def check_reboot(self, flying: bool) -> None:
        """A reboot (PREFLIGHT_REBOOT_SHUTDOWN) is allowed disarmed only (on the ground, or
        after a crash, which disarms): Refused in flight, and armed on the ground (PX4's
        commander refuses it armed too)."""
        if flying:
            raise Refused("Reboot denied: flying (land and disarm first)")
        if self.armed:
            raise Refused("Reboot denied: armed (disarm first)")

    def preflight_expired(self, t: float, limit_s: float) -> bool:
        """Armed on the ground for more than ``limit_s`` (COM_DISARM_PRFLT)."""
        return self.armed_since is not None and t - self.armed_since > limit_s
