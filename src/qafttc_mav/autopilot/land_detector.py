"""The land detector (as PX4's): lift-off and touch-down from ground contact and vertical
speed, thresholds in :class:`~.common.NavSettings`. A vehicle in contact with |vz| below
``rest_speed_mps`` is resting; resting ``rest_s`` while landing or descending, it is
ON_GROUND; armed and out of contact while ON_GROUND, it is taking off."""

from __future__ import annotations

from dataclasses import dataclass

from .common import Landed, NavSettings, VehicleView


@dataclass
class LandDetector:
    ground_since: float | None = None     # start of the current rest on the ground

    def update(self, s: NavSettings, view: VehicleView, landed: Landed, armed: bool,
               descending: bool) -> Landed:
        """The landed state after ``view`` (``descending``: landing, or in the air with a
        target on the ground)."""
        if not (view.contact and abs(view.vz_down) < s.rest_speed_mps):
            self.ground_since = None
            if not view.contact and landed == Landed.ON_GROUND and armed:
                return Landed.TAKEOFF
            return landed
        if self.ground_since is None:
            self.ground_since = view.t
        if landed != Landed.ON_GROUND and descending and view.t - self.ground_since >= s.rest_s:
            return Landed.ON_GROUND
        return landed

    def rested(self, s: NavSettings, t: float, extra_s: float) -> bool:
        """Resting for ``rest_s + extra_s`` at time ``t``."""
        return self.ground_since is not None and t - self.ground_since >= s.rest_s + extra_s
