"""Client helpers shared by the endpoint tests: MAVSDK (run a coroutine, connect, await a
condition), a pymavlink ground station on its own UDP socket, and a vehicle (one SITL plus one
autopilot process) on free loopback ports."""
from __future__ import annotations

import asyncio
import math
import socket
import struct
import subprocess
import sys
import threading
import time
from contextlib import contextmanager

from pymavlink.dialects.v20 import common as mavlink

from conftest import REPO, sitl_process, stop_process


def run(coro, timeout_s: float = 90.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def connect(port: int):
    """A MAVSDK ground station listening on ``port``; returns (mavsdk, system)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    m = Mavsdk(cfg)
    await m.__aenter__()
    await m.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await m.first_autopilot(10.0)
    assert system is not None, "MAVSDK did not discover the autopilot"
    return m, system


async def until(fn, timeout_s: float, what: str, period_s: float = 0.2):
    """Await ``fn()`` until it is truthy (a telemetry condition, not a fixed sleep)."""
    t0 = time.monotonic()
    while True:
        v = await fn()
        if v:
            return v
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(period_s)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --------------------------------------------------------------------------- the vehicle
class Vehicle:
    """A running autopilot process and its ports (``api``, ``gcs``: where it sends)."""

    def __init__(self, proc, api: int, gcs: int, sim_port: int, sitl):
        self.proc, self.api, self.gcs, self.sim_port, self.sitl = proc, api, gcs, sim_port, sitl

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stderr_text(self) -> str:
        """The stderr pipe's content (after the process ended; "" when it went to a file)."""
        return self.proc.stderr.read().decode(errors="replace") if self.proc.stderr else ""


def start_autopilot(sim_port: int, *args: str, api: int | None = None,
                    gcs: int | None = None, stderr_file=None) -> Vehicle:
    """``stderr_file``: write the process's stderr there (a verbose log would fill a pipe
    that nobody reads until the end)."""
    api = api or free_udp_port()
    gcs = gcs or free_udp_port()
    cmd = [sys.executable, "-m", "autopilot.cli", "--sim", f"tcp:127.0.0.1:{sim_port}",
           "--gcs-api-port", str(api), "--gcs-port", str(gcs), "--gcs-local-ports", "0,0",
           *args]
    err = open(stderr_file, "wb") if stderr_file is not None else subprocess.PIPE
    try:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=err)
    finally:
        if stderr_file is not None:
            err.close()
    return Vehicle(proc, api, gcs, sim_port, None)


@contextmanager
def vehicle(*ap_args: str, sitl_args: tuple[str, ...] = (), log_dir=None, stderr_file=None):
    """A SITL and an autopilot, both stopped afterwards."""
    with sitl_process(*sitl_args, log_dir=log_dir) as (sitl, port):
        v = start_autopilot(port, *ap_args, stderr_file=stderr_file)
        v.sitl = sitl
        try:
            yield v
        finally:
            stop_process(v.proc)


# --------------------------------------------------------------------------- pymavlink GCS
class Gcs:
    """A ground station on pymavlink: it listens on ``port`` (where the vehicle sends, as
    ``udpin`` clients do) and answers to the address the vehicle sends from.

    Every message received is kept in :attr:`log` (type, message, monotonic time) so that a
    test can look back for STATUSTEXTs. ``start_heartbeat()`` sends a GCS HEARTBEAT at 2 Hz
    from a thread until ``stop_heartbeat()``. System 246 / component 191: not 255/190, which
    MAVSDK takes for QGroundControl."""

    def __init__(self, port: int, sysid: int = 246, compid: int = 191):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # unread for a while
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.vehicle_addr = None
        self.log: list[tuple[str, object, float]] = []
        self.last_heartbeat_sent_s: float | None = None
        self._beat = threading.Event()
        self._closed = False
        self._lock = threading.Lock()
        self._thread = None

    # ------------------------------------------------------------ sending
    def send(self, msg) -> bytes:
        """Pack (signed if our signing is set up), send, return the bytes sent."""
        with self._lock:
            data = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
        self.send_bytes(data)
        return data

    def send_bytes(self, data: bytes) -> None:
        assert self.vehicle_addr is not None, "no vehicle heard yet"
        self.sock.sendto(data, self.vehicle_addr)

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS,
                                                    mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        self.last_heartbeat_sent_s = time.monotonic()

    def start_heartbeat(self, period_s: float = 0.5) -> None:
        self._beat.set()
        if self._thread is None:
            def beat():
                while not self._closed:
                    if self._beat.is_set():
                        try:
                            self.heartbeat()
                        except OSError:
                            pass
                    time.sleep(period_s)
            self._thread = threading.Thread(target=beat, daemon=True)
            self._thread.start()

    def stop_heartbeat(self) -> float:
        """Stop beating; returns the wall time of the last heartbeat sent."""
        self._beat.clear()
        time.sleep(0.05)  # a beat in flight completes
        with self._lock:
            return self.last_heartbeat_sent_s

    # ------------------------------------------------------------ receiving
    def poll(self, timeout_s: float = 0.1) -> list:
        self.sock.settimeout(timeout_s)
        try:
            data, addr = self.sock.recvfrom(65535)
        except (socket.timeout, BlockingIOError):
            return []
        self.vehicle_addr = self.vehicle_addr or addr
        now = time.monotonic()
        out = []
        for msg in self.mav.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                continue
            self.log.append((msg.get_type(), msg, now))
            out.append(msg)
        return out

    def recv(self, pred, timeout_s: float = 5.0, what: str = "a message"):
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            for msg in self.poll(0.05):
                if pred(msg):
                    return msg
        raise AssertionError(f"timed out waiting for {what}")

    def recv_type(self, t: str, timeout_s: float = 5.0, pred=lambda m: True):
        return self.recv(lambda m: m.get_type() == t and pred(m), timeout_s, t)

    def wait_vehicle(self, timeout_s: float = 20.0):
        return self.recv(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1,
                         timeout_s, "the vehicle's HEARTBEAT")

    def forget_vehicle(self) -> None:
        """The vehicle restarts: drop what its old process sent and learn the new address."""
        self.sock.settimeout(0.0)
        try:
            while True:
                self.sock.recvfrom(65535)
        except (BlockingIOError, socket.timeout):
            pass
        self.vehicle_addr = None

    def texts(self) -> list[str]:
        return [_bytes(m.text).decode(errors="replace") for t, m, _ in self.log
                if t == "STATUSTEXT"]

    # ------------------------------------------------------------ requests
    def command(self, command: int, *params: float, timeout_s: float = 1.0,
                tries: int = 3):
        """COMMAND_LONG, resent like a ground station (same bytes) until the ACK arrives."""
        p = list(params) + [0.0] * (7 - len(params))
        data = self.send(self.mav.command_long_encode(1, 1, command, 0, *p))
        for i in range(tries):
            if i:
                self.send_bytes(data)
            try:
                return self.recv(lambda m: m.get_type() == "COMMAND_ACK"
                                 and m.command == command, timeout_s, f"ACK of {command}")
            except AssertionError:
                continue
        raise AssertionError(f"no COMMAND_ACK for command {command} after {tries} tries")

    def param_set(self, name: str, value: float, ptype: int = mavlink.MAV_PARAM_TYPE_REAL32,
                  timeout_s: float = 1.0, tries: int = 3):
        """PARAM_SET; returns the PARAM_VALUE (or PARAM_ERROR) that answers it."""
        if ptype == mavlink.MAV_PARAM_TYPE_INT32:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        else:
            wire = float(value)
        data = self.send(self.mav.param_set_encode(1, 1, name.encode(), wire, ptype))
        for i in range(tries):
            if i:
                self.send_bytes(data)
            try:
                return self.recv(lambda m: m.get_type() in ("PARAM_VALUE", "PARAM_ERROR")
                                 and _pname(m.param_id) == name, timeout_s, f"{name} answer")
            except AssertionError:
                continue
        raise AssertionError(f"no answer to PARAM_SET {name}")

    def set_rate(self, msg_id: int, hz: float) -> None:
        ack = self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED, ack

    def wait_ready(self, timeout_s: float = 40.0, steady_s: float = 1.0) -> None:
        """Until SYS_STATUS has shown PREARM_CHECK and GPS health (a valid position, which
        AUTO.TAKEOFF needs) for ``steady_s`` of wall time without a break."""
        bits = mavlink.MAV_SYS_STATUS_PREARM_CHECK | mavlink.MAV_SYS_STATUS_SENSOR_GPS
        t0, since = time.monotonic(), None
        while time.monotonic() - t0 < timeout_s:
            for msg in self.poll(0.05):
                if msg.get_type() != "SYS_STATUS":
                    continue
                ok = msg.onboard_control_sensors_health & bits == bits
                since = (since or time.monotonic()) if ok else None
            if since is not None and time.monotonic() - since >= steady_s:
                return
        raise AssertionError("the vehicle did not become ready to arm")

    def mode(self, timeout_s: float = 3.0) -> int:
        """The custom_mode of the next HEARTBEAT from the vehicle."""
        return self.wait_vehicle(timeout_s).custom_mode

    def wait_mode(self, custom_mode: int, timeout_s: float = 20.0):
        return self.recv(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                         and m.custom_mode == custom_mode, timeout_s, f"mode {custom_mode}")

    def take_off(self, timeout_s: float = 40.0) -> None:
        """Arm, AUTO.TAKEOFF, and wait for the hold (AUTO.LOITER) that follows it."""
        ack = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED, (ack, self.texts()[-5:])
        ack = self.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED, (ack, self.texts()[-5:])
        self.recv(lambda m: m.get_type() == "STATUSTEXT" and b"Takeoff complete" in
                  _bytes(m.text), timeout_s, "Takeoff complete")

    def close(self) -> None:
        self._closed = True
        self._beat.clear()
        self.sock.close()


def _bytes(text) -> bytes:
    return text if isinstance(text, bytes) else str(text).encode()


def _pname(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\0", 1)[0]


def px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)
