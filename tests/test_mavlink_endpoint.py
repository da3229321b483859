"""The MAVLink endpoint against real clients: MAVSDK 4 over UDP (health, parameters, flight).

Hostile input is in test_mavlink_fuzz.py, the contract checks driven by pymavlink in
test_mavlink_contract.py.

One SITL and one autopilot process per module; the autopilot sends to free loopback ports
where the clients listen (``udpin``), exactly as PX4 SITL does with 14540/14550.
"""
from __future__ import annotations

import asyncio
import subprocess
import sys
import time

import pytest

from mavsdk_helpers import connect, free_udp_port, run, until
from conftest import REPO, sitl_process, stop_process

mavsdk = pytest.importorskip("mavsdk.asyncio")


_free_udp_port = free_udp_port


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
