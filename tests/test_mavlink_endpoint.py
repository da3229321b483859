"""The MAVLink endpoint against real clients: MAVSDK 4, pymavlink (fuzzing), over UDP.

One SITL and one autopilot process per module; the autopilot sends to free loopback ports
where the clients listen (``udpin``), exactly as PX4 SITL does with 14540/14550.
"""
from __future__ import annotations

import asyncio
import os
import random
import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavsdk_helpers import connect, run, until
from conftest import REPO, sitl_process, stop_process

mavsdk = pytest.importorskip("mavsdk.asyncio")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    """(autopilot process, api port, gcs port, params file)."""
    params_file = tmp_path_factory.mktemp("ap") / "params.txt"
    api, gcs = _free_udp_port(), _free_udp_port()
    with sitl_process() as (_, port):
        cmd = [sys.executable, "-m", "autopilot.cli", "--sim", f"tcp:127.0.0.1:{port}",
               "--gcs-api-port", str(api), "--gcs-port", str(gcs), "--gcs-local-ports", "0,0",
               "--params-file", str(params_file)]
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            yield proc, api, gcs, params_file
        finally:
            stop_process(proc)


_run, _connect, _until = run, connect, until


def test_mavsdk_health_and_params(vehicle):
    proc, api, _, params_file = vehicle

    async def main():
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        m, system = await _connect(api)
        try:
            tel, par = TelemetryAsync(system), ParamAsync(system)

            async def healthy():
                h = await tel.health()
                return h.is_global_position_ok and h.is_home_position_ok and h.is_armable
            await _until(healthy, 40.0, "health_all_ok and is_armable")
            assert (await tel.health_all_ok()) is True
            assert await par.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
            await par.set_param_float("MIS_TAKEOFF_ALT", 3.0)
            assert await par.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(3.0)
            assert await par.get_param_int("COM_DL_LOSS_T") == 10
            await par.set_param_int("COM_DL_LOSS_T", 12)
            assert await par.get_param_int("COM_DL_LOSS_T") == 12
            with pytest.raises(Exception):
                await par.set_param_float("MIS_TAKEOFF_ALT", 1000.0)  # outside [0.5, 80]
            allp = await par.get_all_params()
            names = {p.name for p in allp.float_params} | {p.name for p in allp.int_params}
            assert {"MIS_TAKEOFF_ALT", "COM_DL_LOSS_T", "MPC_XY_CRUISE"} <= names
        finally:
            await m.__aexit__(None, None, None)
    _run(main())
    deadline = time.monotonic() + 5
    while "COM_DL_LOSS_T 12" not in (params_file.read_text() if params_file.exists() else ""):
        assert time.monotonic() < deadline, "parameters were not persisted"
        time.sleep(0.1)
    assert "MIS_TAKEOFF_ALT 3" in params_file.read_text()
    assert proc.poll() is None


def test_mavsdk_arm_takeoff_hold_land_disarm(vehicle):
    proc, api, _, _ = vehicle

    async def main():
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        m, system = await _connect(api)
        try:
            tel, act = TelemetryAsync(system), ActionAsync(system)
            # The lockstep sim runs faster than wall time: the 10 s pre-flight auto-disarm
            # could fire between our arm and takeoff commands on a loaded machine.
            await ParamAsync(system).set_param_float("COM_DISARM_PRFLT", -1.0)

            async def armable():
                return (await tel.health()).is_armable
            await _until(armable, 40.0, "is_armable")
            await act.arm()
            await _until(tel.armed, 5.0, "armed")
            await act.takeoff()
            await _until(tel.in_air, 20.0, "in air")
            await asyncio.sleep(2.0)
            await act.hold()
            await act.land()

            async def disarmed():
                return not await tel.armed()
            await _until(disarmed, 60.0, "auto-disarm after landing")
            assert not await tel.in_air()
        finally:
            await m.__aexit__(None, None, None)
    _run(main(), 150.0)
    assert proc.poll() is None


def _gcs_socket(port: int):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(5.0)
    return s


def _recv_until(sock, parser, pred, timeout_s: float = 5.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            data, addr = sock.recvfrom(65535)
        except socket.timeout:
            continue
        for msg in parser.parse_buffer(data) or []:
            if pred(msg):
                return msg, addr
    raise AssertionError("expected message did not arrive")


def test_fuzz_keeps_autopilot_alive_and_answering_ping(vehicle):
    proc, _, gcs, _ = vehicle
    rng = random.Random(3)
    sock = _gcs_socket(gcs)
    parser = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    parser.robust_parsing = True
    try:
        hb, vehicle_addr = _recv_until(sock, parser, lambda m: m.get_type() == "HEARTBEAT")
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavlink.MAV_TYPE_QUADROTOR
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        enc = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
        good = [enc.command_long_encode(1, 1, rng.randrange(65536), 0,
                                        *(rng.uniform(-1e9, 1e9) for _ in range(7))).pack(enc),
                enc.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", float("nan"),
                                     mavlink.MAV_PARAM_TYPE_REAL32).pack(enc),
                enc.param_request_read_encode(1, 1, b"", 32767).pack(enc),
                enc.command_int_encode(1, 1, 6, 192, 0, 0, float("inf"), 0, 0, 0,
                                       2 ** 31 - 1, -2 ** 31, float("nan")).pack(enc),
                enc.file_transfer_protocol_encode(0, 1, 1, [255] * 251).pack(enc)]
        for i in range(400):
            kind = i % 4
            if kind == 0:
                data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
            elif kind == 1:
                data = bytearray(rng.choice(good))
                for _ in range(rng.randrange(1, 6)):
                    data[rng.randrange(len(data))] = rng.randrange(256)
                data = bytes(data)
            elif kind == 2:
                data = rng.choice(good)[:rng.randrange(1, 20)]
            else:
                data = b"\xfd" + bytes([255]) + bytes(rng.randrange(256) for _ in range(20))
            sock.sendto(data, vehicle_addr)
        for g in good:
            sock.sendto(g, vehicle_addr)
        time.sleep(0.5)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        # UDP may drop a datagram, so ask up to three times, as a ground station would.
        for attempt in range(3):
            sock.sendto(enc.ping_encode(123456, 77, 0, 0).pack(enc), vehicle_addr)
            try:
                pong, _ = _recv_until(sock, parser,
                                      lambda m: m.get_type() == "PING" and m.seq == 77, 3.0)
                break
            except AssertionError:
                assert attempt < 2, "no PING reply after the fuzzing"
        assert pong.time_usec == 123456 and pong.target_system == 200
        assert proc.poll() is None
    finally:
        sock.close()
