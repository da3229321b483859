"""MAVProxy (headless, driven with pexpect) against the endpoint: every parameter loads, a race
mission goes up with ``wp load`` (a QGC WPL 110 file written from a course by the race
encoding) and comes back with ``wp save``, mode changes by command, arm and disarm."""
from __future__ import annotations

import dataclasses
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import autopilot.cli  # noqa: F401 - declares what the autopilot process declares
import autopilot.mavlink.endpoint  # noqa: F401
from autopilot.mavlink.race_encoding import items_from_qgc_wpl, qgc_wpl, race_to_items
from autopilot.mission import race_mission_from_course
from autopilot.params import declarations
from conftest import REPO, sitl_process
from mavsdk_helpers import free_udp_port
from missions.course import load_course

pexpect = pytest.importorskip("pexpect")
MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")


def _race_file(path: Path):
    """circle8 as 2 laps with a take-off item: NAV_TAKEOFF (param4 NaN), 8 gates, DO_JUMP."""
    course = load_course("circle8")
    race = race_mission_from_course(course)
    race = dataclasses.replace(race, race=dataclasses.replace(race.race, laps=2,
                                                              takeoff_alt_m=2.5))
    items, _ = race_to_items(race, course.origin)
    path.write_text(qgc_wpl(items))
    return items


def _same_items(down, items) -> bool:
    """Equal within MAVProxy's file precision (it saves lat/lon with 6 decimals)."""
    def close(a, b, tol):
        return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol
    return len(down) == len(items) and all(
        (d.seq, d.frame, d.command, d.autocontinue) == (i.seq, i.frame, i.command,
                                                         i.autocontinue)
        and all(close(getattr(d, f), getattr(i, f), 1e-3)
                for f in ("param1", "param2", "param3", "param4", "z"))
        and abs(d.x - i.x) <= 20 and abs(d.y - i.y) <= 20  # degE7: 1e-6 deg of rounding
        for d, i in zip(down, items))


@pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="MAVProxy not installed")
def test_mavproxy_params_wp_load_mode_arm_disarm(tmp_path):
    gcs = free_udp_port()
    items = _race_file(tmp_path / "race.txt")
    with sitl_process() as (_, port):
        ap = subprocess.Popen([sys.executable, "-m", "autopilot.cli", "--sim",
                               f"tcp:127.0.0.1:{port}", "--gcs-api-port", str(free_udp_port()),
                               "--gcs-port", str(gcs), "--gcs-local-ports", "0,0"], cwd=REPO,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        child = pexpect.spawn(sys.executable, [MAVPROXY, f"--master=udpin:127.0.0.1:{gcs}",
                                               "--state-basedir", str(tmp_path)],
                              cwd=str(tmp_path), encoding="utf-8", timeout=40)
        try:
            child.expect(r"Received (\d+) parameters")
            assert int(child.match.group(1)) == len(declarations())  # every one of them
            child.sendline("param show MIS_TAKEOFF_ALT")
            child.expect(r"MIS_TAKEOFF_ALT\s+2\.5")

            child.sendline(f"wp load {tmp_path / 'race.txt'}")
            child.expect(rf"Loaded {len(items)} waypoints from")
            child.expect(rf"Sent all {len(items)} waypoints")
            child.sendline(f"wp save {tmp_path / 'down.txt'}")
            child.expect(rf"Saved {len(items)} waypoints to")
            down = items_from_qgc_wpl((tmp_path / "down.txt").read_text())
            assert _same_items(down, items), (down, items)

            # MAVProxy 1.8.75's ``mode NAME`` is broken for PX4 (it sends the px4_map tuple:
            # "required argument is not a float"), so the mode changes go as the command
            # itself, DO_SET_MODE(1, main, sub); the prompt follows the HEARTBEAT's mode.
            child.sendline("long DO_SET_MODE 1 4 4")  # AUTO.MISSION: needs the mission
            child.expect("DO_SET_MODE: ACCEPTED")
            child.expect("MISSION>")
            child.sendline("long DO_SET_MODE 1 3 0")
            child.expect("POSCTL>")
            child.sendline("long DO_SET_MODE 1 4 3")
            child.expect("LOITER>")
            for _ in range(20):  # until the estimator has converged and arming is allowed
                child.sendline("arm throttle")
                if child.expect([r"(?<!DIS)ARMED", "denied|Arming|not", pexpect.TIMEOUT],
                                timeout=3) == 0:
                    break
            child.sendline("disarm")
            child.expect("DISARMED")
            assert not re.search(r"Mission rejected", child.before or "")
        finally:
            child.terminate(force=True)
            ap.terminate()
            ap.wait(timeout=10)
