"""The vehicle's parameters over the MAVLink parameter protocol.

PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE (REAL32, with index and
count). Every parameter is a REAL32; a PARAM_SET's ``param_type`` says how its value is encoded,
byte-wise as PX4 does (AUTOPILOT_VERSION advertises PARAM_ENCODE_BYTEWISE): an INT32 2 is the
float whose bits are the integer 2, and is taken as 2.0. A 64-bit type cannot be carried in the
float field and is refused as out of range. A rejected PARAM_SET (unknown name, not finite, out of range) is answered as the
protocol says: PARAM_VALUE with the unchanged value (for a known name), preceded by PARAM_ERROR
(DOES_NOT_EXIST or VALUE_OUT_OF_RANGE) so that a client such as MAVSDK can tell the reason
instead of retrying into a timeout. Each rejection is logged and announced once per name and
value: a client's retries of the same request are counted, not logged again.
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as M

from ..mavlink.frames import mav_string

log = logging.getLogger(__name__)
REPEAT_QUIET_S = 5.0      # the same rejected request within this long is a retry: not logged


@dataclass
class Param:
    name: str
    value: float
    lo: float
    hi: float
    doc: str
    safety: bool = False      # not changeable while armed and flying (unless allowed)


def param_id(raw) -> str:
    return mav_string(raw).strip()


ANNOUNCE_BURST = 5         # rejections announced at once; then one a second
# byte-wise encodings of the integer types in PARAM_SET's float field (MAVLink's parameter protocol)
INT_FORMATS = {M.MAV_PARAM_TYPE_UINT8: "<B", M.MAV_PARAM_TYPE_INT8: "<b",
               M.MAV_PARAM_TYPE_UINT16: "<H", M.MAV_PARAM_TYPE_INT16: "<h",
               M.MAV_PARAM_TYPE_UINT32: "<I", M.MAV_PARAM_TYPE_INT32: "<i"}


def decoded_value(param_value: float, param_type: int) -> float | None:
    """The value a PARAM_SET means: the float itself for REAL32 (and an unset 0), the integer
    whose bytes it carries for an integer type; None for a type the field cannot carry."""
    if param_type in (0, M.MAV_PARAM_TYPE_REAL32):
        return float(param_value)
    fmt = INT_FORMATS.get(param_type)
    if fmt is None:
        return None
    return float(struct.unpack_from(fmt, struct.pack("<f", param_value))[0])


class ParamService:
    """``params``: the table; ``on_set(name, value)`` applies an accepted value (it may raise
    ValueError: the old value is then restored); ``say(text, severity)`` sends a STATUSTEXT;
    ``links()`` the links a change is announced on."""

    def __init__(self, params: list[Param], on_set: Callable[[str, float], None],
                 say: Callable[[str, int], None], links: Callable[[], tuple], clock: Callable[[], float],
                 locked: Callable[[], bool] = lambda: False):
        self.locked = locked      # True while safety parameters may not change (flying)
        self.params = {p.name: p for p in params}
        self.names = [p.name for p in params]
        self.on_set, self.say, self.links, self.clock = on_set, say, links, clock
        self._last_rejection: tuple[str, float, float] | None = None   # (name, value, time)
        self._tokens, self._tokens_t = float(ANNOUNCE_BURST), None   # rejections announced
        self.rejections = 0

    def value(self, name: str) -> float:
        return self.params[name].value

    def encode(self, tx, name: str):
        p = self.params[name]
        return tx.param_value_encode(name.encode(), p.value, M.MAV_PARAM_TYPE_REAL32,
                                     len(self.names), self.names.index(name))

    def handle(self, link, msg) -> bool:
        t = msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            for name in self.names:
                link.queue(self.encode(link.tx, name))
            link.flush()
        elif t == "PARAM_REQUEST_READ":
            self._read(link, msg)
        elif t == "PARAM_SET":
            self._set(link, msg)
        else:
            return False
        return True

    def _read(self, link, msg) -> None:
        if msg.param_index >= 0:
            if msg.param_index >= len(self.names):
                link.counters.count("rejected", "param index out of range")
                return
            link.send(self.encode(link.tx, self.names[msg.param_index]))
            return
        name = param_id(msg.param_id)
        if name not in self.params:
            link.counters.count("rejected", "unknown parameter")
            self._reject(link, msg, name, math.nan, M.MAV_PARAM_ERROR_DOES_NOT_EXIST,
                         f"unknown parameter {name}")
            return
        link.send(self.encode(link.tx, name))

    def _set(self, link, msg) -> None:
        name = param_id(msg.param_id)
        v = decoded_value(msg.param_value, msg.param_type)
        if v is None:
            link.counters.count("rejected", "parameter type mismatch")
            self._reject(link, msg, name, float(msg.param_value),
                         M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
                         f"PARAM_SET {name}: type {msg.param_type} not supported")
            if name in self.params:
                link.send(self.encode(link.tx, name))          # the unchanged value
            return
        if name not in self.params:
            link.counters.count("rejected", "unknown parameter")
            self._reject(link, msg, name, v, M.MAV_PARAM_ERROR_DOES_NOT_EXIST,
                         f"PARAM_SET rejected: unknown {name}")
            return
        p = self.params[name]
        if not math.isfinite(v) or not p.lo <= v <= p.hi:
            link.counters.count("rejected", "parameter out of range")
            self._reject(link, msg, name, v, M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
                         f"{name} {v:g} out of [{p.lo:g},{p.hi:g}]")
            link.send(self.encode(link.tx, name))          # the unchanged value
            return
        if p.safety and v != p.value and self.locked():
            link.counters.count("rejected", "parameter locked in flight")
            self._reject(link, msg, name, v, M.MAV_PARAM_ERROR_PERMISSION_DENIED,
                         f"{name} locked while flying")
            link.send(self.encode(link.tx, name))          # the unchanged value
            return
        old = p.value
        p.value = v
        try:
            self.on_set(name, v)
        except ValueError as exc:
            p.value = old
            link.counters.count("rejected", "parameter not applicable")
            self._reject(link, msg, name, v, M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
                         f"{name} {v:g} not applicable: {exc}")
            link.send(self.encode(link.tx, name))
            return
        for out in self.links():
            out.send(self.encode(out.tx, name))

    def _reject(self, link, msg, name: str, value: float, error: int, text: str) -> None:
        self.rejections += 1
        link.send(link.tx.param_error_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                             name.encode()[:16], -1, error))
        now = self.clock()
        last = self._last_rejection
        repeat = (last is not None and last[0] == name and
                  (last[1] == value or (math.isnan(value) and math.isnan(last[1]))) and
                  now - last[2] < REPEAT_QUIET_S)
        self._last_rejection = (name, value, now)
        if repeat or not self._quiet_ok(now):
            return
        log.warning("%s", text)
        self.say(text[:50], M.MAV_SEVERITY_WARNING)

    def _quiet_ok(self, now: float) -> bool:
        """Distinct rejections are announced from a token bucket: a burst of ANNOUNCE_BURST
        (a user's few mistakes all show), then one a second (a sender cycling names or values
        must not flood the log or the GCS); all are counted."""
        if self._tokens_t is not None:
            self._tokens = min(float(ANNOUNCE_BURST), self._tokens + (now - self._tokens_t))
        self._tokens_t = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True
