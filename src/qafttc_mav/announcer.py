"""Which of the fault monitor's events a person reads (docs/mavlink.md).

The monitor (afttcs/period.monitor) announces a detection when a motor's loss crosses the
threshold and again whenever a detected loss moves by more than the threshold, so a 0.3 fault
whose estimate converges makes three detections (0.10, 0.20, 0.30) and its clearing one more on
the way down. Those stay in the data (every event goes to the record, the log and the wire as
NAMED_VALUE_FLOAT, mavlink/frames.fdd_event_value); the GCS's message window gets, per fault:

- one text once the estimate has settled (it moved less than ``SETTLED_BAND`` over the last
  ``SETTLE_S``, or ``MAX_WAIT_S`` after the detection at the latest), with the settled value;
- one more each time the settled estimate has grown by more than the detection threshold over
  the last one texted (a fault that worsens); a loss that shrinks is not texted;
- one when the fault clears, if it was texted (a detection that cleared before it settled was
  never shown, and its clearing is not either).

The common thrust deficit's event (kind "thrust") is already settled (THRUST_SETTLE_S) and is
texted as it comes, as are the hand-over to the relaxed hover and back ("yaw_free",
"yaw_held": afttcs/controller.YawFree). Pure logic: no MAVLink, no clock of its own (the control period's time).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from .events import Detection

SETTLE_S = 0.5          # the window over which a settled estimate moves less than SETTLED_BAND
SETTLED_BAND = 0.02     # (loss, 0..1)
MAX_WAIT_S = 2.0        # a detection is texted at the latest this long after it


@dataclass
class _Motor:
    active: bool = False            # detected and not cleared
    since: float = 0.0              # the detection's time
    texted: float | None = None     # the last loss texted (None: not texted yet)
    window: deque = field(default_factory=deque)    # (t, loss) over the last SETTLE_S


class FddAnnouncer:
    """Call :meth:`step` once per control period with its time, the monitor's per-motor loss
    and the period's events; it returns the events to text, detections with the settled loss."""

    def __init__(self, grow_threshold: float):
        self.grow = grow_threshold
        self.motors = [_Motor() for _ in range(4)]

    def step(self, t_s: float, loss, events) -> list[Detection]:
        out: list[Detection] = []
        for ev in events:
            if ev.kind in ("thrust", "yaw_free", "yaw_held"):
                out.append(ev)          # already a settled decision: texted as it comes
                continue
            m = self.motors[ev.motor - 1]
            if ev.kind == "clear":
                if m.active and m.texted is not None:
                    out.append(ev)
                self.motors[ev.motor - 1] = _Motor()
            elif not m.active:
                m.active, m.since = True, t_s
                m.window.clear()
        for i, m in enumerate(self.motors):
            if not m.active:
                continue
            g = float(loss[i])
            m.window.append((t_s, g))
            while m.window and m.window[0][0] < t_s - SETTLE_S - 1e-9:
                m.window.popleft()
            values = [v for _, v in m.window]
            full = t_s - m.since >= SETTLE_S - 1e-9
            settled = (full and max(values) - min(values) <= SETTLED_BAND) or \
                t_s - m.since >= MAX_WAIT_S - 1e-9
            if not settled:
                continue
            if m.texted is None or g - m.texted > self.grow:
                m.texted = g
                out.append(Detection(i + 1, "detect", g))
        return out
