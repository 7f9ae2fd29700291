"""End to end with a real third-party MAVLink client: MAVSDK (``mavsdk`` >= 4, the native
libcmavsdk binding, synchronous API) against ``qafttc-mav sitl`` in real time over UDP on 127.0.0.1.

MAVSDK connects to the SITL's GCS link, reads position and attitude telemetry, reads and sets
parameters and injects motor failures with its failure plugin. Every effect is checked again from
the SITL side with pymavlink over the SITL's *offboard* link (PARAM_REQUEST_READ / PARAM_VALUE
and STATUSTEXT ``FAULT mN LOE x``), which MAVSDK does not see.

No companion runs, so the vehicle holds hover thrust (it lands after 30 s; the tests take ~6 s)
and a motor failure makes it crash: the telemetry test therefore comes first (definition order).

Time bounds: MAVSDK's blocking calls end on their own (command: 0.5 s x 3 tries, parameter:
0.5 s x 6 tries, ``first_autopilot``: its timeout); every other wait below has a deadline.
"""

from __future__ import annotations

import collections
import json
import math
import socket
import sys
import time
from dataclasses import dataclass, field

import pytest

pytest.importorskip("mavsdk", minversion="4")  # mavsdk < 4 is the old gRPC API

from mavsdk import (Autopilot, ComponentType, Configuration, ConnectionResult, Mavsdk,  # noqa: E402
                    Vehicle, log_subscribe, log_unsubscribe)
from mavsdk.plugins.failure.failure import (Failure, FailureError, FailureResult,  # noqa: E402
                                            FailureType, FailureUnit)
from mavsdk.plugins.info.info import Info, InfoError  # noqa: E402
from mavsdk.plugins.mavlink_direct.mavlink_direct import MavlinkDirect  # noqa: E402
from mavsdk.plugins.param.param import Param, ParamError, ParamResult  # noqa: E402
from mavsdk.plugins.telemetry.telemetry import Telemetry  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from e2e_helpers import wait_for  # noqa: E402
from qafttc_mav.orchestration.supervision import ProcessGroup, free_udp_port  # noqa: E402

HOST = "127.0.0.1"
SYSID, COMPID = 1, 1
OBSERVER_COMPID = 191           # the observer takes the companion's place on the offboard link
START_ALT_M = 1.0               # SitlOptions.initial_position_m: 1 m above home
MAV_RESULT_ACCEPTED = 0


# ---------------------------------------------------------------------------------------- helpers
def first_valid(getter, valid):
    """A predicate for wait_for: the getter's value once ``valid(value)`` holds, else None."""
    def predicate():
        value = getter()
        return value if valid(value) else None
    return predicate


def _text(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


class OffboardObserver:
    """pymavlink on the SITL's offboard link: an independent view of the vehicle's state."""

    def __init__(self, bind_port: int, sitl_port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((HOST, bind_port))
        self.sock.settimeout(0.05)
        self.sitl = (HOST, sitl_port)
        self.mav = M.MAVLink(self, srcSystem=SYSID, srcComponent=OBSERVER_COMPID)
        self.mav.robust_parsing = True
        self.statustexts: list[str] = []
        self.heard = 0

    def write(self, buf: bytes) -> None:          # pymavlink's output "file"
        self.sock.sendto(buf, self.sitl)

    def close(self) -> None:
        self.sock.close()

    def _receive(self, block: bool) -> list:
        msgs = []
        self.sock.settimeout(0.05 if block else 0.0)
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except (BlockingIOError, socket.timeout):
                break
            for msg in self.mav.parse_buffer(data) or []:
                self.heard += 1
                if msg.get_type() == "STATUSTEXT":
                    self.statustexts.append(_text(msg.text))
                msgs.append(msg)
            self.sock.settimeout(0.0)
        return msgs

    def drain(self) -> None:
        self._receive(block=False)

    def read_param(self, name: str, timeout: float = 3.0):
        """PARAM_REQUEST_READ by name (re-sent every 0.5 s) -> the SITL's PARAM_VALUE."""
        self.drain()                              # no stale PARAM_VALUE from earlier requests
        deadline = time.monotonic() + timeout
        next_send = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_send:
                self.mav.param_request_read_send(SYSID, COMPID, name.encode(), -1)
                next_send = time.monotonic() + 0.5
            for msg in self._receive(block=True):
                if msg.get_type() == "PARAM_VALUE" and _text(msg.param_id) == name:
                    return msg
        raise AssertionError(f"SITL did not answer PARAM_REQUEST_READ {name} within {timeout} s")

    def wait_statustext(self, prefix: str, timeout: float = 3.0) -> str:
        deadline = time.monotonic() + timeout
        while True:
            for text in self.statustexts:
                if text.startswith(prefix):
                    return text
            if time.monotonic() > deadline:
                raise AssertionError(f"no STATUSTEXT {prefix!r} on the offboard link within "
                                     f"{timeout} s; got {self.statustexts[-10:]}")
            self._receive(block=True)


@dataclass
class Session:
    sdk: Mavsdk
    system: object
    observer: OffboardObserver
    connected_at: float
    logs: collections.deque = field(default_factory=lambda: collections.deque(maxlen=300))

    def log_tail(self, n: int = 25) -> str:
        return "\n".join(list(self.logs)[-n:])


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """SITL process + MAVSDK on its GCS link + pymavlink observer on its offboard link."""
    ports: set[int] = set()
    while len(ports) < 4:
        ports.add(free_udp_port())
    gcs_bind, gcs_remote, off_bind, off_remote = sorted(ports)
    sitl_log = tmp_path_factory.mktemp("mavsdk") / "sitl.log"

    logs: collections.deque = collections.deque(maxlen=300)

    def on_log(level, message, _file, _line) -> bool:
        logs.append(f"{time.monotonic():.3f} {level.name} {message}")
        return True                               # keep MAVSDK quiet on stdout

    procs = ProcessGroup()
    sdk = None
    observer = None
    log_subscribe(on_log)
    try:
        # Both listeners exist before the SITL sends its first datagram.
        observer = OffboardObserver(off_remote, off_bind)
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        result = sdk.add_any_connection(f"udpin://{HOST}:{gcs_remote}")
        assert result == ConnectionResult.SUCCESS, result
        procs.start("sitl", [sys.executable, "-m", "qafttc_mav", "sitl", "--speed", "1",
                             "--scenario", "hover",
                             "--gcs-bind", f"{HOST}:{gcs_bind}",
                             "--gcs-remote", f"{HOST}:{gcs_remote}",
                             "--offboard-bind", f"{HOST}:{off_bind}",
                             "--offboard-remote", f"{HOST}:{off_remote}"], sitl_log)
        system = sdk.first_autopilot(15.0)
        procs.check()
        assert system is not None, (
            "MAVSDK found no autopilot within 15 s\nMAVSDK log:\n" + "\n".join(logs) +
            "\nSITL log:\n" + sitl_log.read_text(errors="replace")[-3000:])
        yield Session(sdk, system, observer, time.monotonic(), logs)
        procs.check()                             # the SITL survived everything MAVSDK sent
    finally:
        if sdk is not None:
            sdk.destroy()
        log_unsubscribe()
        procs.stop()
        if observer is not None:
            observer.close()


# ------------------------------------------------------------------------------------------ tests
def test_mavsdk_discovers_the_sitl_as_a_generic_multicopter_autopilot(session):
    s = session.system
    assert wait_for(s.is_connected, 3.0, "MAVSDK is_connected()")
    assert s.has_autopilot()
    assert s.get_system_id() == SYSID
    assert COMPID in s.component_ids()
    assert s.autopilot_type() == Autopilot.GENERIC
    assert s.vehicle_type() == Vehicle.MULTICOPTER


def test_mavsdk_reads_position_and_attitude_telemetry(session, vcfg):
    tel = Telemetry(session.system)
    home = vcfg.home

    pos = wait_for(first_valid(tel.position, lambda p: math.isfinite(p.latitude_deg)), 5.0,
                   "GLOBAL_POSITION_INT in Telemetry.position()")
    assert pos.latitude_deg == pytest.approx(home.lat_deg, abs=2e-5)      # ~2 m
    assert pos.longitude_deg == pytest.approx(home.lon_deg, abs=2e-5)
    assert pos.relative_altitude_m == pytest.approx(START_ALT_M, abs=0.3)
    assert pos.absolute_altitude_m == pytest.approx(home.alt_m + START_ALT_M, abs=0.3)

    pvn = wait_for(first_valid(tel.position_velocity_ned,
                               lambda v: math.isfinite(v.position.down_m)),
                   5.0, "LOCAL_POSITION_NED in position_velocity_ned()")
    assert pvn.position.north_m == pytest.approx(0.0, abs=0.3)
    assert pvn.position.east_m == pytest.approx(0.0, abs=0.3)
    assert pvn.position.down_m == pytest.approx(-START_ALT_M, abs=0.3)
    assert abs(pvn.velocity.down_m_s) < 0.5

    att = wait_for(first_valid(tel.attitude_euler,
                               lambda a: a.timestamp_us > 0 and math.isfinite(a.roll_deg)),
                   5.0, "ATTITUDE in attitude_euler()")
    assert abs(att.roll_deg) < 5.0 and abs(att.pitch_deg) < 5.0
    assert math.isfinite(att.yaw_deg)
    # a live stream, not one stale sample: ATTITUDE.time_boot_ms keeps advancing
    t0 = att.timestamp_us
    wait_for(lambda: tel.attitude_euler().timestamp_us >= t0 + 200_000, 3.0,
             "ATTITUDE timestamps to advance by 0.2 s")


def test_mavsdk_reads_and_sets_parameters(session, vcfg):
    param = Param(session.system)
    obs = session.observer

    assert param.get_param_float("SIM_MOT1_LOE") == 0.0
    # a value that can only come from the SITL (float32 on the wire)
    assert param.get_param_float("SIM_MASS_KG") == pytest.approx(vcfg.vehicle.mass_kg, rel=1e-6)
    # the SITL declares REAL32, and MAVSDK honours param_type
    with pytest.raises(ParamError) as exc:
        param.get_param_int("SIM_MOT1_LOE")
    assert exc.value.result == ParamResult.WRONG_TYPE

    assert param.set_param_float("SIM_MOT1_LOE", 0.25) == ParamResult.SUCCESS
    assert param.get_param_float("SIM_MOT1_LOE") == pytest.approx(0.25)
    # SITL side: the parameter and the plant's fault announcement
    pv = obs.read_param("SIM_MOT1_LOE")
    assert pv.param_value == pytest.approx(0.25) and pv.param_type == M.MAV_PARAM_TYPE_REAL32
    obs.wait_statustext("FAULT m1 LOE 0.250")

    # out of range [0, 1]: the SITL echoes the old value and MAVSDK must report a failure
    with pytest.raises(ParamError):
        param.set_param_float("SIM_MOT1_LOE", 2.0)
    assert obs.read_param("SIM_MOT1_LOE").param_value == pytest.approx(0.25)

    assert param.set_param_float("SIM_MOT1_LOE", 0.0) == ParamResult.SUCCESS
    assert obs.read_param("SIM_MOT1_LOE").param_value == 0.0


def test_mavsdk_failure_plugin_injects_a_motor_failure(session):
    system, obs = session.system, session.observer
    failure, param = Failure(system), Param(system)
    tel, direct = Telemetry(system), MavlinkDirect(system)
    acks, texts = [], []

    def on_ack(msg, _ud):
        f = json.loads(msg.fields_json)
        if f.get("command") == M.MAV_CMD_INJECT_FAILURE:
            acks.append((msg.system_id, msg.component_id, f["result"]))

    ack_sub = direct.subscribe_message("COMMAND_ACK", on_ack)
    text_sub = tel.subscribe_status_text(lambda st, _ud: texts.append(st.text))
    try:
        # a failure the SITL does not simulate: the UNSUPPORTED ack reaches the caller
        with pytest.raises(FailureError) as exc:
            failure.inject(FailureUnit.SENSOR_GPS, FailureType.OFF, 0)
        assert exc.value.result == FailureResult.UNSUPPORTED
        assert obs.read_param("SIM_MOT2_LOE").param_value == 0.0

        # MAV_CMD_INJECT_FAILURE(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_OFF, motor 2)
        assert failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 2) == FailureResult.SUCCESS
        wait_for(lambda: (SYSID, COMPID, MAV_RESULT_ACCEPTED) in acks, 2.0,
                 f"COMMAND_ACK(420, ACCEPTED) from 1/1; got {acks}")
        obs.wait_statustext("FAULT m2 LOE 1.000")
        assert obs.read_param("SIM_MOT2_LOE").param_value == 1.0
        assert param.get_param_float("SIM_MOT2_LOE") == 1.0
        wait_for(lambda: any(t.startswith("FAULT m2 LOE 1.000") for t in texts), 2.0,
                 f"STATUSTEXT in MAVSDK's status_text; got {texts}")
        for other in (1, 3, 4):
            assert obs.read_param(f"SIM_MOT{other}_LOE").param_value == 0.0

        # FAILURE_TYPE_OK clears it again
        assert failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OK, 2) == FailureResult.SUCCESS
        obs.wait_statustext("FAULT m2 LOE 0.000")
        assert obs.read_param("SIM_MOT2_LOE").param_value == 0.0
    finally:
        direct.unsubscribe_message(ack_sub)
        tel.unsubscribe_status_text(text_sub)


# MAVSDK asks for these right after discovery (and again every ~2 s) with COMMAND_LONG
# MAV_CMD_REQUEST_MESSAGE(148 / 242) and MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES(520), sending NaN
# in the parameters it does not use: the SITL must check only the parameters each command uses.


def test_mavsdk_info_gets_autopilot_version(session):
    info = Info(session.system)

    def identification():
        try:
            return info.get_identification()
        except InfoError:
            return None

    remaining = max(0.5, session.connected_at + 4.0 - time.monotonic())
    ident = wait_for(identification, remaining, "AUTOPILOT_VERSION in Info.get_identification()")
    assert ident.legacy_uid == 0x51BA11          # Sitl._msg: uid 0x51BA11 + instance 0


def test_mavsdk_telemetry_gets_home_position(session, vcfg):
    tel = Telemetry(session.system)
    remaining = max(0.5, session.connected_at + 4.0 - time.monotonic())
    home = wait_for(first_valid(tel.home, lambda h: math.isfinite(h.latitude_deg)), remaining,
                    "HOME_POSITION in Telemetry.home()")
    assert home.latitude_deg == pytest.approx(vcfg.home.lat_deg, abs=2e-5)
    assert home.longitude_deg == pytest.approx(vcfg.home.lon_deg, abs=2e-5)
    assert home.absolute_altitude_m == pytest.approx(vcfg.home.alt_m, abs=0.3)
