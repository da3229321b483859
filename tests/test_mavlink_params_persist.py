"""Parameters persist across restarts of a real autopilot process, and ``kill -9`` in the middle
of a save leaves the old file or the new one, never a torn one.

One SITL serves a sequence of autopilot processes that share a ``--params-file``. A pymavlink
ground station sets parameters; MAVSDK reads them back after a restart. In the kill loop the
ground station streams PARAM_SETs (each change schedules a save, at most every 0.5 s) and the
process is SIGKILLed either the moment a save's temporary file appears (so the kill lands
inside the save) or at a random moment; the file must then parse and hold a value that was
really set, never less than the one before.
"""
from __future__ import annotations

import os
import random
import signal
import time

from pymavlink.dialects.v20 import common as mavlink

from autopilot.paramfile import load_param_file, stale_temp_files
from conftest import sitl_process, stop_process
from mavsdk_helpers import Gcs, connect, free_udp_port, run, start_autopilot

STEP = 1.0 / 64  # exact in float32, so the file holds exactly what was sent
KILLS = 4


def _kill_during_saves(params_file, port: int, gcs: Gcs, rng: random.Random, targeted: bool,
                       start_value: float) -> tuple[float, list[float], bool]:
    """One autopilot life: stream MIS_TAKEOFF_ALT sets, SIGKILL. Returns (the last value sent,
    the values sent, whether a save was in progress at the kill)."""
    v = start_autopilot(port, "--params-file", str(params_file), gcs=gcs.sock.getsockname()[1])
    try:
        gcs.forget_vehicle()
        gcs.wait_vehicle()
        sent, value = [], start_value
        t_kill = time.monotonic() + rng.uniform(0.2, 1.2)
        next_set = 0.0
        while True:
            now = time.monotonic()
            if now >= next_set:
                value += STEP
                gcs.send(gcs.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", value,
                                                  mavlink.MAV_PARAM_TYPE_REAL32))
                sent.append(value)
                next_set = now + 0.004
            if targeted and sent and stale_temp_files(params_file):
                break
            if not targeted and now >= t_kill:
                break
            assert now < t_kill + 5.0, "no save started within 5 s of parameter sets"
        os.kill(v.proc.pid, signal.SIGKILL)
        v.proc.wait(timeout=10)
        in_save = bool(stale_temp_files(params_file))
        return value, sent, in_save
    finally:
        stop_process(v.proc)


def test_parameters_survive_restart_and_kill_9_never_tears_the_file(tmp_path):
    params_file = tmp_path / "params.txt"
    rng = random.Random(7)
    with sitl_process() as (_, port):
        g = Gcs(free_udp_port())
        try:
            # A clean restart: set, SIGTERM at once (the exit saves), read back with MAVSDK.
            v = start_autopilot(port, "--params-file", str(params_file),
                                gcs=g.sock.getsockname()[1])
            g.wait_vehicle()
            assert g.param_set("COM_DL_LOSS_T", 17, mavlink.MAV_PARAM_TYPE_INT32).get_type() \
                == "PARAM_VALUE"
            assert g.param_set("MPC_XY_CRUISE", 6.5).param_value == 6.5
            stop_process(v.proc)
            assert v.proc.returncode == 0
            v = start_autopilot(port, "--params-file", str(params_file))

            async def read_back():
                from mavsdk.asyncio.plugins.param import ParamAsync
                m, system = await connect(v.api)
                try:
                    par = ParamAsync(system)
                    return (await par.get_param_int("COM_DL_LOSS_T"),
                            await par.get_param_float("MPC_XY_CRUISE"))
                finally:
                    await m.__aexit__(None, None, None)
            assert run(read_back(), 30.0) == (17, 6.5)
            stop_process(v.proc)

            # kill -9 while saving.
            old = load_param_file(params_file).get("MIS_TAKEOFF_ALT", 2.5)
            hits, report, i = 0, [], 0
            while i < KILLS or (hits == 0 and i < KILLS + 4):  # retry until one hits a save
                targeted = i % 2 == 0 or i >= KILLS
                i += 1
                last, sent, in_save = _kill_during_saves(params_file, port, g, rng, targeted,
                                                         start_value=old)
                values = load_param_file(params_file)  # parses: raises on a torn file
                got = values.get("MIS_TAKEOFF_ALT", 2.5)
                assert got == old or got in sent, (got, old, sent[-3:])
                assert got >= old
                assert values.get("COM_DL_LOSS_T") == 17 and values.get("MPC_XY_CRUISE") == 6.5
                hits += in_save
                report.append(f"{'save' if in_save else 'idle'}:{got - old:+.3f}")
                old = got
            print(f"\n{i} kills, {hits} inside a save; value steps {report}")
            assert hits >= 1, "no kill landed inside a save: the test proved nothing about it"

            # The last file is what the next process starts with (stale temp files removed).
            v = start_autopilot(port, "--params-file", str(params_file),
                                gcs=g.sock.getsockname()[1])
            g.forget_vehicle()
            g.wait_vehicle()
            g.send(g.mav.param_request_read_encode(1, 1, b"MIS_TAKEOFF_ALT", -1))
            val = g.recv_type("PARAM_VALUE", 5.0)
            assert val.param_value == old
            assert not stale_temp_files(params_file)
            stop_process(v.proc)
        finally:
            g.close()
