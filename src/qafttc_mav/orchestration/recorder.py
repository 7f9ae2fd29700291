"""The run rebuilt from the telemetry: which frames belong in a flight's record, and the
per-step arrays (state, inputs, estimates), the fault onsets and the crash (the vehicle's
STATUSTEXT) and the FDD events (the companion's FDD_* NAMED_VALUE_FLOAT), read back at the
MAVLink edge.
"""

from __future__ import annotations

import numpy as np

from ..events import CrashEvent, FaultEvent, FddEvent
from ..mavlink.frames import (FDD_EVENT_NAMES, FDD_YAW_NAMES, THRUST_MARGIN_NAME,
                              attitude_to_model, mav_string, parse_fdd_value,
                              parse_vehicle_event)
from ..mavlink.ids import DRIVER_COMPID, DRIVER_SYSID
from ..scenario import Scenario
from ..sim.runlog import RunLog
from ..statevec import NA


def keep_for_record(msg, vehicle_sysid: int) -> bool:
    """Whether a frame the driver received belongs in its run's record (tlog and Recorder): sent
    by the vehicle's system (the SITL or its companion) and, when it has target fields, addressed
    to the driver (DRIVER_SYSID / DRIVER_COMPID) or broadcast (0). Ground tools sharing the
    vehicle's GCS link get answers (COMMAND_ACK, MISSION_*, ...) the driver also receives."""
    if msg.get_srcSystem() != vehicle_sysid:
        return False
    ts = getattr(msg, "target_system", None)
    if ts is not None and ts not in (0, DRIVER_SYSID):
        return False
    tc = getattr(msg, "target_component", None)
    return tc is None or tc in (0, DRIVER_COMPID)


# the vehicle's own clock in a frame: (field, seconds per unit); time_usec above ~11 days is an
# epoch (wall-clock) time, not the vehicle's
_SIM_TIME_FIELDS = (("time_boot_ms", 1e-3), ("time_usec", 1e-6))
_MAX_SIM_TIME_S = 1e6


def frame_sim_time(msg) -> float | None:
    """The vehicle time (s) a decoded frame carries, or None."""
    for name, scale in _SIM_TIME_FIELDS:
        v = getattr(msg, name, None)
        if v is not None:
            t = v * scale
            return t if 0.0 <= t < _MAX_SIM_TIME_S else None
    return None


class Recorder:
    """Rebuilds per-step arrays from the telemetry stream."""


    def __init__(self, n_steps: int, dt: float, u_max: float):
        self.n, self.dt, self.u_max = n_steps, dt, u_max
        self.x = np.full((n_steps, NA), np.nan)
        self.u = np.full((n_steps, 4), np.nan)
        self.gh = np.full((n_steps, 4), np.nan)
        self.margin = np.full(n_steps, np.nan)
        self.onsets: list[FaultEvent] = []
        self.crash: CrashEvent | None = None
        self.statustexts: list[str] = []
        # FDD events of the companion (NAMED_VALUE_FLOAT FDD_M1..FDD_M4, FDD_THR, FDD_YAW1..4)
        self.detections: list[FddEvent] = []
        self.actuator_msgs = 0
        self.last_boot_ms = -1

    def _k(self, ms: float) -> int | None:
        k = int(round(ms / (self.dt * 1000)))
        return k if 0 <= k < self.n else None

    def add(self, msg) -> None:
        t = msg.get_type()
        if t == "LOCAL_POSITION_NED":
            self.last_boot_ms = max(self.last_boot_ms, msg.time_boot_ms)
            k = self._k(msg.time_boot_ms)
            if k is not None:
                self.x[k, [0, 2, 4]] = (msg.x, -msg.y, -msg.z)
                self.x[k, [1, 3, 5]] = (msg.vx, -msg.vy, -msg.vz)
        elif t == "ATTITUDE":
            k = self._k(msg.time_boot_ms)
            if k is not None:
                self.x[k, 6:12] = attitude_to_model(msg.roll, msg.pitch, msg.yaw, msg.rollspeed,
                                                    msg.pitchspeed, msg.yawspeed)
        elif t == "HIL_ACTUATOR_CONTROLS":
            self.actuator_msgs += 1
            k = self._k(msg.time_usec / 1000.0)
            if k is not None:
                self.u[k] = np.array(msg.controls[:4]) * self.u_max
        elif t == "NAMED_VALUE_FLOAT":
            name = mav_string(msg.name)
            if name in ("LOE1", "LOE2", "LOE3", "LOE4"):
                k = self._k(msg.time_boot_ms)
                if k is not None:
                    self.gh[k, int(name[3]) - 1] = msg.value
            elif name in FDD_EVENT_NAMES or name in FDD_YAW_NAMES:
                self._add_detection(parse_fdd_value(name, msg.value, msg.time_boot_ms))
            elif name == THRUST_MARGIN_NAME:
                k = self._k(msg.time_boot_ms)
                if k is not None:
                    self.margin[k] = msg.value
        elif t == "STATUSTEXT":
            text = mav_string(msg.text)
            self.statustexts.append(text)
            ev = parse_vehicle_event(text)
            if isinstance(ev, FaultEvent):
                self.onsets.append(ev)
            elif isinstance(ev, CrashEvent) and self.crash is None:
                self.crash = ev

    def _add_detection(self, ev: FddEvent | None) -> None:
        """An FDD event (frames.parse_fdd_value) at its control period's time, put on the step
        grid (k dt, the same float as ``simulate``'s t). A repeated frame is kept once."""
        if ev is None:
            return
        det = ev._replace(t_s=int(round(ev.t_s / self.dt)) * self.dt)
        if det not in self.detections:
            self.detections.append(det)

    def runlog(self, scenario: Scenario, controller: str) -> RunLog:
        t = np.arange(self.n) * self.dt
        r = np.array([scenario.reference_at(tk) for tk in t])
        gamma = np.zeros((self.n, 4))
        for t0, motor, loe in sorted(self.onsets):
            gamma[t >= t0 - 1e-9, motor - 1] = loe
        x = _ffill(self.x)
        u = _ffill(self.u)
        # estimates whenever the companion sent any LOEi (mrac sends none: all NaN)
        gh = _ffill(self.gh) if not np.all(np.isnan(self.gh)) else self.gh.copy()
        margin = _ffill(self.margin[:, None])[:, 0] if not np.all(np.isnan(self.margin)) \
            else self.margin.copy()
        crashed = self.crash is not None
        return RunLog(controller, t, r, x, u, gamma, gh, crashed,
                      self.crash.t_s if crashed else None, self.crash.reason if crashed else "",
                      sorted(self.onsets), self.u_max,
                      detections=sorted(self.detections, key=lambda d: d[0]),
                      thrust_margin=margin)


def _ffill(a: np.ndarray) -> np.ndarray:
    """Fill steps whose frame was not received with the previous value (leading gaps, as at the
    start of a real-time run, with the first received one)."""
    a = a.copy()
    for k in range(1, len(a)):
        bad = np.isnan(a[k])
        a[k, bad] = a[k - 1, bad]
    for j in range(a.shape[1]):
        col = a[:, j]
        ok = np.flatnonzero(~np.isnan(col))
        if len(ok) and ok[0] > 0:
            col[:ok[0]] = col[ok[0]]
    return a
