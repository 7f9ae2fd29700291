"""Helpers for the end-to-end MAVLink tests (tests/test_e2e_*.py).

Real processes (``python -m qafttc_mav sitl|companion``) on free loopback UDP ports, talked to
with pymavlink's MAVLink 2 ``common`` dialect over plain UDP sockets. Every wait has a deadline
and raises ``AssertionError`` naming what it waited for; every process is started through a
``ProcessGroup`` that a fixture stops (SIGTERM, then SIGKILL) even when a test fails.
"""

from __future__ import annotations

import contextlib
import select
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml
from pymavlink.dialects.v20 import common as mavlink2

from qafttc_mav.orchestration.supervision import ProcessGroup, free_udp_port

M = mavlink2
REPO = Path(__file__).resolve().parents[1]
PY = [sys.executable, "-m", "qafttc_mav"]
LOCAL = "127.0.0.1"
GCS_SYSID, GCS_COMPID = 255, 190
SITL_SYSID, SITL_COMPID = 1, 1
COMPANION_COMPID = 191
START_TIMEOUT_S = 20.0        # process start-up is ~1 s; generous for a loaded 2-core machine


def pid_str(raw) -> str:
    """A PARAM_VALUE / NAMED_VALUE_FLOAT / STATUSTEXT char field as a plain str."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


class MavClient:
    """A ground-side MAVLink 2 endpoint: one UDP socket bound on loopback, its own sender and a
    parser that treats every datagram on its own (as the project's UdpLink does)."""

    def __init__(self, remote: tuple[str, int] | None = None, sysid: int = GCS_SYSID,
                 compid: int = GCS_COMPID, port: int = 0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind((LOCAL, port))
        self.sock.setblocking(False)
        self.remote = remote
        self.tx = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx = M.MAVLink(None)
        self.rx.robust_parsing = True
        self.log: list = []          # (monotonic receive time, msg) of everything received
        self._pending: list = []     # received, not yet handed out by recv()

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def close(self) -> None:
        self.sock.close()

    # -------------------------------------------------------------- sending
    def pack(self, msg) -> bytes:
        buf = msg.pack(self.tx)
        self.tx.seq = (self.tx.seq + 1) % 256
        return buf

    def send(self, msg, to: tuple[str, int] | None = None) -> None:
        self.send_raw(self.pack(msg), to)

    def send_raw(self, buf: bytes, to: tuple[str, int] | None = None) -> None:
        self.sock.sendto(buf, to or self.remote)

    # -------------------------------------------------------------- receiving
    def _parse(self, data: bytes) -> list:
        self.rx.buf = bytearray()
        self.rx.buf_index = 0
        self.rx.expected_length = M.HEADER_LEN_V1 + 2
        self.rx.have_prefix_error = False
        try:
            msgs = self.rx.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a garbled datagram is not the test's business
            return []
        return [m for m in msgs if m.get_type() != "BAD_DATA"]

    def recv(self, timeout: float) -> list:
        """Messages that arrive within ``timeout`` s (returns as soon as some arrived)."""
        if self._pending:
            out, self._pending = self._pending, []
            return out
        r, _, _ = select.select([self.sock], [], [], max(0.0, timeout))
        out = []
        if not r:
            return out
        while True:
            try:
                data, _peer = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:        # ICMP port unreachable from a peer that went away
                continue
            now = time.monotonic()
            for m in self._parse(data):
                m._rx_time = now
                self.log.append((now, m))
                out.append(m)
        return out

    def drain(self, duration: float = 0.0) -> None:
        """Throw away what has arrived (and what arrives within ``duration`` s)."""
        self._pending = []
        deadline = time.monotonic() + duration
        while True:
            self.recv(max(0.0, deadline - time.monotonic()))
            if time.monotonic() >= deadline:
                # one last non-blocking read
                if not self.recv(0.0):
                    return

    def wait(self, pred, timeout: float, what: str):
        """The first message (received from now on) for which ``pred`` holds."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
            msgs = self.recv(min(left, 0.2))
            for i, m in enumerate(msgs):
                if pred(m):
                    self._pending = msgs[i + 1:] + self._pending
                    return m

    def wait_seen(self, pred, timeout: float, what: str, since: int = 0):
        """Like ``wait``, but a match already received (``self.log[since:]``) counts too."""
        for _, m in self.log[since:]:
            if pred(m):
                return m
        return self.wait(pred, timeout, what)

    def collect(self, duration: float, pred=None) -> list:
        """Every message (matching ``pred``) received during ``duration`` s, with times."""
        out = []
        deadline = time.monotonic() + duration
        while (left := deadline - time.monotonic()) > 0:
            for m in self.recv(min(left, 0.2)):
                if pred is None or pred(m):
                    out.append((m._rx_time, m))
        return out

    # -------------------------------------------------------------- protocol helpers
    def wait_type(self, mtype: str, timeout: float = 5.0, pred=None, what: str | None = None):
        return self.wait(lambda m: m.get_type() == mtype and (pred is None or pred(m)), timeout,
                         what or mtype)

    def command(self, cmd, *params, target=(SITL_SYSID, SITL_COMPID), timeout: float = 5.0,
                final: bool = True, to=None):
        """COMMAND_LONG; returns its (final, unless ``final=False``) COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.tx.command_long_encode(target[0], target[1], cmd, 0, *p), to)
        return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd and
                         (not final or m.result != M.MAV_RESULT_IN_PROGRESS), timeout,
                         f"COMMAND_ACK for command {cmd}")

    def param_read(self, name: str | None = None, index: int = -1, timeout: float = 3.0,
                   target=(SITL_SYSID, SITL_COMPID)):
        pid = (name or "").encode()
        self.send(self.tx.param_request_read_encode(target[0], target[1], pid, index))
        def pred(m):
            if m.get_type() != "PARAM_VALUE":
                return False
            return pid_str(m.param_id) == name if name is not None else m.param_index == index
        return self.wait(pred, timeout, f"PARAM_VALUE for {name or index}")

    def param_set(self, name: str, value: float, target=(SITL_SYSID, SITL_COMPID)) -> None:
        self.send(self.tx.param_set_encode(target[0], target[1], name.encode(), value,
                                           M.MAV_PARAM_TYPE_REAL32))

    def sys_status(self, timeout: float = 3.0):
        return self.wait_type("SYS_STATUS", timeout)


# ------------------------------------------------------------------ processes
@dataclass
class Sitl:
    proc: object
    gcs: tuple[str, int]          # the SITL's GCS-link bind address (send here)
    offboard: tuple[str, int]     # the SITL's offboard-link bind address
    log_path: Path | None


@dataclass
class Companion:
    proc: object
    bind: tuple[str, int]
    log_path: Path | None


def start_sitl(procs: ProcessGroup, gcs_remote_port: int, *,
               offboard_remote_port: int | None = None, args: tuple = (),
               log_path: Path | None = None, name: str = "sitl",
               start: str | None = "hover") -> Sitl:
    """``start``: a scenario whose start the vehicle takes (armed, hovering, GUIDED; ``hover``
    is 1 m above home); None: landed and disarmed at home, as for a ground tool."""
    gcs, off = free_udp_port(), free_udp_port()        # distinct (free_udp_port)
    if offboard_remote_port is None:
        offboard_remote_port = free_udp_port()     # nobody listens there
    argv = PY + ["sitl", "--gcs-bind", f"{LOCAL}:{gcs}",
                 "--gcs-remote", f"{LOCAL}:{gcs_remote_port}", "--offboard-bind", f"{LOCAL}:{off}",
                 "--offboard-remote", f"{LOCAL}:{offboard_remote_port}", *map(str, args)]
    if start is not None:
        argv += ["--scenario", start]
    proc = procs.start(name, argv, log_path)
    return Sitl(proc, (LOCAL, gcs), (LOCAL, off), log_path)


def start_companion(procs: ProcessGroup, remote_port: int, *, controller: str = "afttcs",
                    bind_port: int | None = None, args: tuple = (), verbose: bool = False,
                    log_path: Path | None = None, name: str = "companion") -> Companion:
    port = bind_port or free_udp_port()
    argv = PY + (["-v"] if verbose else []) + [
        "companion", "--controller", controller, "--bind", f"{LOCAL}:{port}",
        "--remote", f"{LOCAL}:{remote_port}", "--max-idle", "120", *map(str, args)]
    proc = procs.start(name, argv, log_path)
    return Companion(proc, (LOCAL, port), log_path)



def ground_tool_ports() -> tuple[int, int, int, int]:
    """Free loopback ports for :func:`start_ground_tool_pair`: (SITL GCS bind, the GCS's port,
    SITL offboard bind, companion)."""
    return tuple(sorted({free_udp_port() for _ in range(8)})[:4])


def start_ground_tool_pair(procs: ProcessGroup, logs: Path, ports, plant: str | None = None,
                           host: str = "127.0.0.1") -> None:
    """A real-time SITL with no scenario (landed, disarmed at home) and its companion on
    ``ports`` (ground_tool_ports), as a ground tool flies them; ``plant``: both told, as
    sitl/run-for-gcs.sh does. The GCS listens on ``udpin://host:ports[1]``."""
    gcs_bind, gcs_remote, off_bind, comp = ports
    extra = ["--plant", plant] if plant else []
    procs.start("sitl", [sys.executable, "-m", "qafttc_mav", "sitl", "--speed", "1", *extra,
                         "--gcs-bind", f"{host}:{gcs_bind}", "--gcs-remote", f"{host}:{gcs_remote}",
                         "--offboard-bind", f"{host}:{off_bind}",
                         "--offboard-remote", f"{host}:{comp}"], logs / "sitl.log")
    procs.start("companion", [sys.executable, "-m", "qafttc_mav", "companion", *extra,
                              "--bind", f"{host}:{comp}", "--remote", f"{host}:{off_bind}"],
                logs / "companion.log")


@contextlib.contextmanager
def mavsdk_vehicle(logs: Path, plant: str | None = None, host: str = "127.0.0.1"):
    """MAVSDK-Python as a ground station on :func:`start_ground_tool_pair`'s vehicle: yields
    (its first autopilot, the ProcessGroup); everything is stopped on the way out."""
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    procs = ProcessGroup()
    sdk = None
    try:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        ports = ground_tool_ports()
        assert sdk.add_any_connection(f"udpin://{host}:{ports[1]}") == ConnectionResult.SUCCESS
        start_ground_tool_pair(procs, logs, ports, plant, host)
        system = sdk.first_autopilot(20.0)
        assert system is not None, "MAVSDK found no autopilot within 20 s"
        yield system, procs
    finally:
        if sdk is not None:
            sdk.destroy()
        procs.stop()

def wait_sitl_heartbeat(client: MavClient, proc, timeout: float = START_TIMEOUT_S):
    """The SITL's first HEARTBEAT (fails at once if the process died)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"SITL exited early with code {proc.returncode}")
        for m in client.recv(0.2):
            if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == SITL_SYSID and \
                    m.get_srcComponent() == SITL_COMPID:
                return m
    raise AssertionError(f"no HEARTBEAT from the SITL within {timeout:g} s")


def run_cli(args, timeout: float = 30.0) -> subprocess.CompletedProcess:
    """``python -m qafttc_mav ARGS`` to completion. On timeout it gets SIGTERM first (``run``
    then stops the SITL and companion it started), SIGKILL after 5 s, and the test fails."""
    proc = subprocess.Popen(PY + [str(a) for a in args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.terminate()
        try:
            proc.communicate(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
        cmd = " ".join(map(str, args))
        raise AssertionError(f"qafttc-mav {cmd} did not finish in {timeout:g} s") from None
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def read_log(path: Path | None) -> str:
    if path is None or not path.exists():
        return ""
    return path.read_text(errors="replace")


# ------------------------------------------------------------------ scenarios and configs
def write_scenario(path: Path, duration_s: float = 6.0, faults=(), steps=(), name: str = "e2e",
                   **extra) -> Path:
    data = {
        "name": name,
        "description": "short end-to-end test scenario",
        "duration_s": duration_s,
        "plant": "nonlinear",
        "delta_a": 0.0,
        "initial_position_m": [0.0, 0.0, 1.0],
        "reference": {"initial": [0.0, 0.0, 1.0, 0.0], "steps": [dict(s) for s in steps]},
        "faults": [dict(f) for f in faults],
        **extra,
    }
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


# ------------------------------------------------------------------ tlogs
def read_tlog(path: Path) -> list:
    """Every message of a tlog, read with pymavlink's own tlog reader."""
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection(str(path))
    out = []
    try:
        while True:
            m = conn.recv_match()
            if m is None:
                return out
            if m.get_type() != "BAD_DATA":
                out.append(m)
    finally:
        conn.close()


# ------------------------------------------------------------------ hand-made frames
def patch_msgid(frame: bytes, msgid: int) -> bytes:
    """A MAVLink 2 frame with its 24-bit message id replaced and the CRC recomputed over the new
    header (with the CRC_EXTRA of the original id, which is all a sender can do for an id it does
    not know): a well-formed frame of an unknown message."""
    assert frame[0] == M.PROTOCOL_MARKER_V2
    from pymavlink.generator.mavcrc import x25crc
    body = bytearray(frame[:-2])
    body[7:10] = struct.pack("<I", msgid)[:3]
    crc = x25crc(bytes(body[1:]))
    crc.accumulate(bytes([0]))                 # unknown id: any CRC_EXTRA byte
    return bytes(body) + struct.pack("<H", crc.crc)


def corrupt_crc(frame: bytes) -> bytes:
    b = bytearray(frame)
    b[-1] ^= 0xA5
    b[-2] ^= 0x5A
    return bytes(b)



# ------------------------------------------------------------------ lossy link (tests/lossy_proxy.py)
@dataclass
class Proxy:
    proc: object
    a: tuple[str, int]            # endpoint A sends here (e.g. the SITL's offboard remote)
    b: tuple[str, int]            # endpoint B sends here (e.g. the companion's --remote)
    stats_path: Path
    log_path: Path | None


def start_proxy(procs: ProcessGroup, stats_path: Path, *, to_a: tuple[str, int] | None = None,
                to_b: tuple[str, int] | None = None, listen_a: int = 0, listen_b: int = 0,
                loss_ab: float = 0.0, loss_ba: float = 0.0, jitter_ms: float = 0.0,
                seed: int = 0, log_path: Path | None = None, name: str = "proxy") -> Proxy:
    """tests/lossy_proxy.py as a process; returns once it is listening (its bound ports)."""
    import json
    ready = stats_path.with_name(stats_path.stem + ".ready.json")
    ready.unlink(missing_ok=True)
    argv = [sys.executable, str(REPO / "tests" / "lossy_proxy.py"),
            "--listen-a", f"{LOCAL}:{listen_a}", "--listen-b", f"{LOCAL}:{listen_b}",
            "--loss-ab", str(loss_ab), "--loss-ba", str(loss_ba), "--jitter-ms", str(jitter_ms),
            "--seed", str(seed), "--stats", str(stats_path), "--ready", str(ready)]
    if to_a is not None:
        argv += ["--to-a", f"{to_a[0]}:{to_a[1]}"]
    if to_b is not None:
        argv += ["--to-b", f"{to_b[0]}:{to_b[1]}"]
    proc = procs.start(name, argv, log_path)
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"lossy proxy exited early with code {proc.returncode}: "
                                 f"{read_log(log_path)}")
        try:
            addrs = json.loads(ready.read_text())
            return Proxy(proc, tuple(addrs["listen_a"]), tuple(addrs["listen_b"]), stats_path,
                         log_path)
        except (OSError, ValueError, KeyError):
            time.sleep(0.02)
    raise AssertionError(f"lossy proxy not listening within {START_TIMEOUT_S:g} s")


def stop_proxy(proxy: Proxy, timeout: float = 5.0) -> dict:
    """SIGTERM the proxy, wait for it, and return its JSON counters."""
    import json
    if proxy.proc.poll() is None:
        proxy.proc.terminate()
    proxy.proc.wait(timeout)
    assert proxy.proc.returncode == 0, f"lossy proxy exited with {proxy.proc.returncode}"
    return json.loads(proxy.stats_path.read_text())


# ------------------------------------------------------------------ /proc helpers
def proc_children(pid: int) -> list[int]:
    """The pids whose parent is ``pid`` (from /proc)."""
    import os
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d))
    return out


def rss_kb(pid: int) -> int:
    """The resident set size of process ``pid`` (kB, /proc)."""
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def proc_alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_for(predicate, timeout: float, what: str, period: float = 0.02):
    """Poll ``predicate`` until it returns a truthy value; fail after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(period)


def udp_sockets() -> dict:
    """{local port: (rx_queue bytes, kernel drops)} of the loopback UDP sockets."""
    out = {}
    with open("/proc/net/udp") as fh:
        next(fh)
        for line in fh:
            f = line.split()
            port = int(f[1].split(":")[1], 16)
            out[port] = (int(f[4].split(":")[1], 16), int(f[-1]))
    return out


def wait_queue_below(port: int, limit: int, timeout: float = 5.0) -> None:
    """Until the datagrams waiting at local UDP ``port`` take less than ``limit`` bytes (a
    flooding test paces itself on its receiver, so the kernel does not drop what it sends)."""
    deadline = time.monotonic() + timeout
    while udp_sockets().get(port, (0, 0))[0] >= limit and time.monotonic() < deadline:
        time.sleep(0.001)
