"""A link that keeps what is sent, decoded back as a receiver would see it: it stands where a
UdpLink would be in the in-process service tests (tests/test_services.py, tests/test_reboot.py),
encoding with pymavlink exactly as the link does."""

from __future__ import annotations

import logging

from pymavlink.dialects.v20 import common as M

from qafttc_mav.mavlink.link import LinkCounters, QuietLog


class Recorder:
    name = "gcs"

    def __init__(self):
        self.tx = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = M.MAVLink(None)
        self.counters = LinkCounters()
        self.quiet = QuietLog(logging.getLogger("test"))
        self.sent = []

    def send(self, msg):
        self.sent += self.rx.parse_buffer(msg.pack(self.tx)) or []

    queue = send

    def flush(self):
        pass

    def of(self, mtype):
        return [m for m in self.sent if m.get_type() == mtype]

    def acks(self):
        return [m.result for m in self.of("COMMAND_ACK")]
