"""``mavrace status|param|policy|mission|race`` against one real vehicle: a ``mavrace-sitl`` and
a ``mavrace-autopilot`` process (started by :mod:`gcs.stack`, circle8, free loopback ports).

The commands run in this process through ``gcs.cli.main`` (the real CLI code, MAVSDK over
real UDP) or, where a second ground station must run beside them, as processes. The tests
run in file order: the race at the end is the one flight this SITL's referee judges.
"""
from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys

import pytest

pytest.importorskip("mavsdk.asyncio")

from conftest import REPO  # noqa: E402
from gcs import mission as gm  # noqa: E402
from gcs.cli import main  # noqa: E402
from gcs.link import Vehicle  # noqa: E402
from gcs.qgc_plan import read_plan  # noqa: E402
from gcs.stack import Ports, Stack, StackConfig  # noqa: E402
from gcs_helpers import LineReader, link_args  # noqa: E402
from missions.course import load_course  # noqa: E402


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    """(stack, link arguments)."""
    log_dir = tmp_path_factory.mktemp("gcs-vehicle")
    stack = Stack(StackConfig(course="circle8", ports=Ports.free(), log_dir=log_dir), cwd=REPO)
    stack.start()
    try:
        try:
            _with_vehicle(stack, _healthy)
        except Exception as e:  # say why, with what the children wrote
            stack.check_alive()
            raise AssertionError(f"the vehicle did not come up: {e}") from e
        # Heartbeats at 10 Hz on both links, so that each command below discovers the vehicle
        # in 0.1 s instead of up to 1 s (only the wait shrinks; nothing else changes).
        for port in (stack.ports.api, stack.ports.gcs):
            _with_vehicle(stack, lambda v: v.set_message_rate(0, 10.0), port)
        yield stack, link_args(stack.ports)
    finally:
        stack.stop()


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


async def _healthy(v) -> bool:
    from gcs.status import wait_healthy
    await wait_healthy(v, 60.0)
    return True


def _one_line_error(err: str) -> None:
    assert err.startswith("mavrace: ") and err.count("\n") == 1 and "Traceback" not in err, err


def _events_tail(stack: Stack, n: int = 40) -> str:
    """The autopilot's last mode, landed-state and failsafe events (its flight log's
    events.csv), for a failure message: the log directory rotates away with pytest's."""
    files = sorted(stack.config.log_dir.glob("autopilot/**/events.csv"))
    if not files:
        return f"\n(no events.csv under {stack.config.log_dir})"
    lines = files[-1].read_text().splitlines()
    return f"\nlast autopilot events ({files[-1]}):\n" + "\n".join(lines[-n:])


def _with_vehicle(stack: Stack, fn, port: int | None = None):
    async def go():
        async with Vehicle(f"udpin://0.0.0.0:{port or stack.ports.gcs}", 10.0) as v:
            return await fn(v)
    return asyncio.run(go())


def test_status(vehicle, capsys):
    stack, link = vehicle
    code, out, _ = run(capsys, "status", *link, "--timeout", "20")
    assert code == 0
    assert "mode       AUTO.LOITER" in out
    assert "armed      no (on_ground)" in out
    assert "navigator  waypoint (NAV_RACER 0)" in out
    assert "47.39" in out and " V, " in out  # position and battery from telemetry
    assert "health     armable; ok: gyro, accel, mag, local position, global position, " \
           "home" in out




def test_param_get_set_list(vehicle, capsys):
    _, link = vehicle
    code, out, _ = run(capsys, "param", "get", "MPC_XY_P", *link)
    assert code == 0 and out.startswith("MPC_XY_P ")
    old = float(out.split()[1])
    code, out, _ = run(capsys, "param", "set", "MPC_XY_P", "1.2", *link)
    assert code == 0 and out.strip() == f"MPC_XY_P {old:g} -> 1.2"
    assert run(capsys, "param", "get", "MPC_XY_P", *link)[1].strip() == "MPC_XY_P 1.2"
    code, out, _ = run(capsys, "param", "list", *link)
    lines = out.strip().splitlines()
    total = int(lines[-1].split(" of ")[1].split()[0])
    assert code == 0 and total >= 100 and len(lines) == total + 1
    assert any(x.split()[:3] == ["NAV_RACER", "0", "int"] for x in lines)
    code, out, _ = run(capsys, "param", "list", "MPC_XY", *link)
    assert all(x.startswith("MPC_XY") for x in out.strip().splitlines()[:-1])
    code, out, _ = run(capsys, "param", "set", "MPC_XY_P", str(old), *link)
    assert code == 0


def test_param_refusals_carry_the_reason(vehicle, capsys):
    _, link = vehicle
    code, _, err = run(capsys, "param", "set", "MPC_XY_P", "99", *link)
    assert code == 1 and "outside [0, 2]" in err  # the autopilot's STATUSTEXT
    _one_line_error(err)
    code, _, err = run(capsys, "param", "get", "NO_SUCH_PARAM", *link)
    assert code == 1 and "no parameter 'NO_SUCH_PARAM'" in err
    code, _, err = run(capsys, "param", "set", "NAV_RACER", "1.5", *link)
    assert code == 1 and "integer" in err


def test_param_save_and_load(vehicle, capsys, tmp_path):
    _, link = vehicle
    saved = tmp_path / "all.params"
    code, out, _ = run(capsys, "param", "save", str(saved), *link)
    assert code == 0 and out.startswith("saved ")
    values = dict(line.split() for line in saved.read_text().splitlines()
                  if not line.startswith("#"))
    assert values["BAT_LOW_THR"] == "0.15" and values["NAV_RACER"] == "0"
    change = tmp_path / "change.params"
    change.write_text("# two changes and one unchanged value\nBAT_LOW_THR 0.2\n"
                      "MPC_XY_VEL_MAX 9\nNAV_RACER 0\n")
    old_vel = values["MPC_XY_VEL_MAX"]
    code, out, _ = run(capsys, "param", "load", str(change), *link)
    assert code == 0 and "loaded" in out and "2 changed" in out, out
    assert run(capsys, "param", "get", "BAT_LOW_THR", *link)[1].strip() == "BAT_LOW_THR 0.2"
    # Loading the saved file restores everything.
    code, out, _ = run(capsys, "param", "load", str(saved), *link)
    assert code == 0 and "2 changed" in out
    assert run(capsys, "param", "get", "MPC_XY_VEL_MAX", *link)[1].split()[1] == old_vel
    bad = tmp_path / "bad.params"
    bad.write_text("BAT_LOW_THR 0.2\nthis line is wrong\n")
    code, _, err = run(capsys, "param", "load", str(bad), *link)
    assert code == 2 and f"{bad}:2" in err
    _one_line_error(err)


def test_policy_list_and_set(vehicle, capsys):
    _, link = vehicle
    code, out, _ = run(capsys, "policy", "list", *link)
    assert code == 0 and "*          0  waypoint" in out
    code, out, _ = run(capsys, "policy", "set", "5", *link)
    assert code == 0 and "NAV_RACER 0 -> 5" in out
    code, out, _ = run(capsys, "policy", "list", *link)
    assert "*          5  not registered: the autopilot flies waypoint" in out
    code, out, _ = run(capsys, "policy", "set", "waypoint", *link)
    assert code == 0 and "NAV_RACER 5 -> 0: waypoint" in out
    code, _, err = run(capsys, "policy", "set", "no-such-racer", *link)
    assert code == 2 and "known: waypoint (0)" in err


def test_mission_upload_download_clear(vehicle, capsys):
    stack, link = vehicle
    code, out, _ = run(capsys, "mission", "upload", "circle8", *link)
    assert code == 0 and "uploaded 8 mission items and 4 fence vertices from circle8" in out
    assert "race mission: 8 gates, 1 lap(s)" in out
    items, fence = _with_vehicle(stack, gm.download)
    want = gm.course_items(load_course("circle8"))
    assert items == want.items and fence == want.fence
    code, out, _ = run(capsys, "mission", "download", *link)
    assert code == 0 and "race mission: 8 gates" in out and "fence: inclusion polygon, 4 " \
                                                             "vertices" in out
    code, out, _ = run(capsys, "mission", "clear", *link)
    assert code == 0
    assert _with_vehicle(stack, gm.download) == ((), ())
    code, out, _ = run(capsys, "mission", "download", *link)
    assert "no mission and no fence" in out


def test_plan_export_import_round_trip(vehicle, capsys, tmp_path):
    """A course exported as .plan, read back by MAVSDK's own QGC importer (an independent
    reader of the format), uploaded from the file and downloaded again: the same items."""
    stack, link = vehicle
    plan = tmp_path / "circle4.plan"
    code, out, _ = run(capsys, "mission", "export", "circle4", str(plan))
    assert code == 0 and "5 mission items, 4 fence vertices" in out
    want = gm.course_items(load_course("circle4"))

    async def mavsdk_import(v):
        return await v.mission_raw.import_qgroundcontrol_mission(str(plan))
    imported = _with_vehicle(stack, mavsdk_import)
    theirs = gm.from_mavsdk(imported.mission_items)
    assert len(theirs) == len(want.items)
    for a, b in zip(theirs, want.items):  # QGC keeps AMSL items in frame 0, jumps by doJumpId
        assert (a.command, a.x, a.y, a.param1 if a.command != 177 else a.param1 - 1,
                a.param2, a.param3, a.param4, a.z) == \
            (b.command, b.x, b.y, b.param1, b.param2, b.param3, b.param4, b.z)
    fence_ll = [(it.x, it.y) for it in gm.from_mavsdk(imported.geofence_items)]
    assert fence_ll == [(it.x, it.y) for it in want.fence]
    code, out, _ = run(capsys, "mission", "upload", str(plan), *link)
    assert code == 0 and "race mission: 4 gates, 2 lap(s)" in out
    assert _with_vehicle(stack, gm.download) == (want.items, want.fence)
    again = tmp_path / "downloaded.plan"
    code, out, _ = run(capsys, "mission", "download", "--plan", str(again), *link)
    assert code == 0 and read_plan(again) == (want.items, want.fence)
    assert json.loads(again.read_text())["fileType"] == "Plan"
    bad = tmp_path / "survey.plan"
    bad.write_text(json.dumps({"fileType": "Plan", "mission": {"items": [
        {"type": "ComplexItem", "complexItemType": "survey"}]}}))
    code, _, err = run(capsys, "mission", "upload", str(bad), *link)
    assert code == 2 and "only SimpleItem" in err
    _one_line_error(err)


def test_race_refuses_a_course_the_running_sitl_does_not_simulate(vehicle, capsys):
    stack, link = vehicle
    code, _, err = run(capsys, "race", "circle4", *link)
    assert code == 1 and f"tcp:127.0.0.1:{stack.ports.referee} simulates 'circle8', not " \
                         "'circle4'" in err
    _one_line_error(err)
    code, _, err = run(capsys, "race", "circle8", "--laps", "3", *link)
    assert code == 1 and "judges the course's own 1 lap(s)" in err


def test_denied_arm_shows_the_autopilots_reason(vehicle, capsys):
    """A race on a vehicle that may not arm fails with the autopilot's own STATUSTEXT."""
    stack, link = vehicle
    assert run(capsys, "param", "set", "COM_POS_FS_EPH", "0.01", *link)[0] == 0
    try:
        code, _, err = run(capsys, "race", "circle8", *link, "--ready-timeout", "2")
        assert code == 1
        assert "arm refused by the autopilot: Arming denied: position estimate inaccurate" \
               in err, err
        _one_line_error(err)
    finally:
        assert run(capsys, "param", "set", "COM_POS_FS_EPH", "5", *link)[0] == 0
    assert _with_vehicle(stack, _healthy)


def test_race_asks_again_for_its_fast_landed_state_once_mavsdk_action_starts(vehicle):
    """MAVSDK's action plugin, when it starts (at the race's arming), asks for
    EXTENDED_SYS_STATE at 1 Hz on its link. A lockstep race can be over within that second,
    and `mavrace race` then read the ground's landed state after the finish, did not send
    the landing and timed out waiting for the disarm. The race asks for its fast rate again
    after arming; this is that order, on a real link, with the messages counted."""
    from gcs.race import FAST_RATE_HZ, fast_streams
    stack, _ = vehicle

    async def per_second(v, seconds: float) -> float:
        gen = v.direct.subscribe_message("EXTENDED_SYS_STATE")
        n = 0

        async def count():
            nonlocal n
            async for _m in gen:
                n += 1
        try:
            await asyncio.wait_for(count(), seconds)
        except asyncio.TimeoutError:
            pass
        return n / seconds

    async def go(v):
        try:
            await fast_streams(v)
            await v.action.get_takeoff_altitude()  # the plugin starts
            await asyncio.sleep(0.5)
            after_action = await per_second(v, 2.0)
            await fast_streams(v)
            await asyncio.sleep(0.2)
            return after_action, await per_second(v, 1.0)
        finally:
            await v.set_message_rate(245, 0.0, default=True)
    after_action, asked_again = _with_vehicle(stack, go, stack.ports.api)
    print(f"\nEXTENDED_SYS_STATE per second: {after_action:.1f} once MAVSDK's action plugin "
          f"started, {asked_again:.1f} after asking again for {FAST_RATE_HZ:g} Hz")
    assert asked_again >= 0.5 * FAST_RATE_HZ


def test_race_on_running_stack_with_policy_set_in_flight(vehicle, capsys, tmp_path):
    """``mavrace race`` on the running vehicle (the verdict from the referee's events, the
    path from telemetry) while a second ``mavrace`` changes NAV_RACER mid-race: the
    autopilot takes the new value at once (an id it does not have: it says so and keeps the
    waypoint racer) and the race goes on to the finish."""
    stack, link = vehicle
    report, plot = tmp_path / "race.json", tmp_path / "race.png"
    proc = subprocess.Popen([sys.executable, "-m", "gcs.cli", "race", "circle8", *link,
                             "--report", str(report), "--plot", str(plot)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    reader = LineReader(proc)
    try:
        reader.wait_for("race: racing", 90)
        reader.wait_for("gate 2 passed", 60)
        code, out, err = run(capsys, "policy", "set", "7", *link)
        assert code == 0 and "NAV_RACER 0 -> 7" in out, err
        assert proc.wait(timeout=120) == 0, proc.stderr.read() + _events_tail(stack)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = reader.text()
    assert "gate 7 passed" in text and "referee verdict" in text
    data = json.loads(report.read_text())
    assert data["completed"] is True and data["collisions"] == 0
    assert data["gates_passed"] == 8 and data["verdict_source"] == "referee events"
    assert data["trajectory_source"] == "telemetry estimate"
    assert data["mean_speed_mps"] > 1.0 and math.isfinite(data["max_speed_mps"])
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    stack.autopilot.stderr_file.seek(0)
    assert "NAV_RACER 7 is not available" in stack.autopilot.stderr_file.read()
    assert run(capsys, "policy", "set", "waypoint", *link)[0] == 0
