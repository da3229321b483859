"""Missions, fence and offboard over MAVLink, against real processes and real MAVSDK 4.

One ``mavrace-sitl`` (circle8) and one ``mavrace-autopilot`` (no preloaded mission) per
module; the autopilot sends to free loopback ports where MAVSDK listens (``udpin``). The race
mission is uploaded with MissionRawAsync, flown in AUTO.MISSION and checked by the SITL
referee (TCP, sim port + 80, JSON lines).
"""
from __future__ import annotations

import asyncio
import json
import math
import socket
import subprocess
import sys
import threading
import time

import pytest

from mavsdk_helpers import connect, run, until
from conftest import REPO, sitl_process, stop_process

mavsdk = pytest.importorskip("mavsdk.asyncio")

from autopilot.mavlink.race_encoding import race_to_items  # noqa: E402
from autopilot.mission import race_mission_from_course  # noqa: E402
from missions.course import load_course  # noqa: E402


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Referee:
    """Collects the referee's JSON events in a background thread."""

    def __init__(self, port: int):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        self.sock.settimeout(0.5)
        self.events: list[dict] = []
        self._stop = False
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        buf = b""
        while not self._stop:
            try:
                chunk = self.sock.recv(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                try:
                    self.events.append(json.loads(line))
                except ValueError:
                    pass

    def gates_passed(self) -> list[int]:
        return [e.get("gate_index") for e in list(self.events) if e.get("event") == "gate_passed"]

    def close(self):
        self._stop = True
        self.sock.close()


@pytest.fixture(scope="module")
def vehicle():
    """(autopilot process, api port, referee)."""
    api, gcs = _free_udp_port(), _free_udp_port()
    with sitl_process("--course", "circle8") as (_, port):
        referee = _Referee(port + 80)
        cmd = [sys.executable, "-m", "autopilot.cli", "--sim", f"tcp:127.0.0.1:{port}",
               "--gcs-api-port", str(api), "--gcs-port", str(gcs), "--gcs-local-ports", "0,0"]
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            yield proc, api, referee
        finally:
            referee.close()
            stop_process(proc)


_run, _connect, _until = run, connect, until


def _race_items():
    course = load_course("circle8")
    items, fence = race_to_items(race_mission_from_course(course), course.origin)
    return items, fence


def _to_mavsdk(items):
    from mavsdk.asyncio.plugins.mission_raw import MissionItem
    return [MissionItem(seq=it.seq, frame=it.frame, command=it.command, current=it.current,
                        autocontinue=it.autocontinue, param1=it.param1, param2=it.param2,
                        param3=it.param3, param4=it.param4, x=it.x, y=it.y, z=it.z,
                        mission_type=it.mission_type) for it in items]


def _key(it):
    def f(v):
        return "nan" if isinstance(v, float) and math.isnan(v) else round(float(v), 4)
    return (int(it.seq), int(it.frame), int(it.command), int(it.current), int(it.autocontinue),
            f(it.param1), f(it.param2), f(it.param3), f(it.param4), int(it.x), int(it.y),
            f(it.z), int(it.mission_type))


async def _ready(system):
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    tel = TelemetryAsync(system)
    await ParamAsync(system).set_param_float("COM_DISARM_PRFLT", -1.0)

    async def armable():
        if await tel.armed():
            return True  # already flying (from the previous test)
        h = await tel.health()
        return h.is_armable and h.is_global_position_ok and h.is_home_position_ok
    await _until(armable, 40.0, "is_armable")
    return tel


def test_mission_raw_upload_download_and_geofence(vehicle):
    proc, api, _ = vehicle
    items, fence = _race_items()

    async def main():
        from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
        m, system = await _connect(api)
        try:
            await _ready(system)
            mr = MissionRawAsync(system)
            await mr.upload_geofence(_to_mavsdk(fence))
            await mr.upload_mission(_to_mavsdk(items))
            down = await mr.download_mission()
            assert [_key(x) for x in down] == [_key(x) for x in _to_mavsdk(items)]
            down_fence = await mr.download_geofence()
            assert [_key(x) for x in down_fence] == [_key(x) for x in _to_mavsdk(fence)]
            # a fence far away (not containing home) is refused, the old one kept
            far = [type(x)(**{**vars_of(x), "x": x.x + 100_000_000}) for x in _to_mavsdk(fence)]
            with pytest.raises(Exception):
                await mr.upload_geofence(far)
            down_fence = await mr.download_geofence()
            assert len(down_fence) == len(fence)
        finally:
            await m.__aexit__(None, None, None)
    _run(main(), 60.0)
    assert proc.poll() is None


def vars_of(it) -> dict:
    return {k: getattr(it, k) for k in ("seq", "frame", "command", "current", "autocontinue",
                                        "param1", "param2", "param3", "param4", "x", "y", "z",
                                        "mission_type")}


def test_mission_race_flown_all_gates(vehicle):
    proc, api, referee = vehicle
    items, fence = _race_items()
    n_gates = 8

    async def main():
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
        m, system = await _connect(api)
        try:
            tel = await _ready(system)
            mr, act = MissionRawAsync(system), ActionAsync(system)
            await mr.upload_mission(_to_mavsdk(items))
            await act.arm()
            await _until(tel.armed, 5.0, "armed")
            await act.takeoff()
            await _until(tel.in_air, 20.0, "in air")
            await mr.start_mission()

            async def finished():
                p = await mr.mission_progress()
                return len(set(referee.gates_passed())) >= n_gates and p.current >= len(items) - 1
            await _until(finished, 60.0, "mission progress to the last gate and 8 gates passed")
            p = await mr.mission_progress()
            assert p.total == len(items)
            await _until(mr.is_mission_finished, 10.0, "mission finished (COMPLETE)")
            await act.hold()  # stays airborne: the offboard test goes on from here
        finally:
            await m.__aexit__(None, None, None)
    _run(main(), 100.0)
    assert sorted(set(referee.gates_passed())) == list(range(n_gates))
    assert proc.poll() is None


def test_offboard_velocity(vehicle):
    proc, api, _ = vehicle

    async def main():
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
        m, system = await _connect(api)
        try:
            tel = await _ready(system)
            act, off = ActionAsync(system), OffboardAsync(system)
            async def settled():  # not in a landing that could disarm mid-test
                return (await tel.in_air()) or not (await tel.armed())
            await _until(settled, 30.0, "airborne or disarmed")
            if not await tel.armed():
                await act.arm()
                await _until(tel.armed, 5.0, "armed")
            if not await tel.in_air():
                await act.takeoff()
                await _until(tel.in_air, 20.0, "in air")
            await asyncio.sleep(1.0)
            await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            # MAVSDK resends the setpoint at 20 Hz; OFFBOARD needs >= 2 Hz of stream first.
            await asyncio.sleep(0.8)
            await off.start()
            assert await off.is_active()
            await off.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))

            async def moving_north():
                v = await tel.velocity_ned()
                return v.north_m_s > 1.5 and abs(v.east_m_s) < 0.8
            await _until(moving_north, 15.0, "north velocity about 2 m/s", 0.1)
            await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await asyncio.sleep(1.0)
            await off.stop()
            assert not await off.is_active()
            await act.land()
        finally:
            await m.__aexit__(None, None, None)
    _run(main(), 60.0)
    assert proc.poll() is None
