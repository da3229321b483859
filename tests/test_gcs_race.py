"""``mavrace race`` and ``mavrace demo`` end to end: they start their own SITL and autopilot,
fly the race through MAVSDK, print the referee's verdict, write the JSON report and the PNG,
stop everything; ``mavrace log list|plot`` then read the flight log they left."""
from __future__ import annotations

import json
import re

import pytest

pytest.importorskip("mavsdk.asyncio")

from gcs.referee import verdict_from_events, verdict_from_result  # noqa: E402
from gcs.stack import Ports  # noqa: E402
from gcs_helpers import link_args, mavrace, ports_released, processes_on_port  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"
REPORT_KEYS = ("course", "navigator", "completed", "gates_passed", "gates_total",
               "gates_missed", "collisions", "lap_times_s", "race_time_s")


@pytest.fixture(scope="module")
def circle8_race(tmp_path_factory):
    """``mavrace race circle8 --seed 0 --report --plot`` on free ports: (result, report,
    paths, ports)."""
    d = tmp_path_factory.mktemp("gcs-race")
    ports = Ports.free()
    report, plot = d / "report.json", d / "race.png"
    r = mavrace("race", "circle8", "--seed", "0", "--nav", "waypoint", "--report", str(report),
                "--plot", str(plot), "--log-dir", str(d / "runs"), *link_args(ports))
    return r, report, plot, d, ports


def test_race_flies_and_reports(circle8_race):
    r, report, plot, d, ports = circle8_race
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    out = r.stdout
    for line in ("race: racing", "gate 0 passed", "gate 7 passed", "referee verdict",
                 "completed      yes", "gates passed   8 / 8", "collisions     0"):
        assert line in out, out
    data = json.loads(report.read_text())
    assert all(k in data for k in REPORT_KEYS)
    assert data["course"] == "circle8" and data["navigator"] == "waypoint"
    assert data["completed"] is True and data["collisions"] == 0
    assert data["gates_passed"] == data["gates_total"] == 8 and data["gates_missed"] == 0
    assert len(data["lap_times_s"]) == 1 and data["race_time_s"] == pytest.approx(
        sum(data["lap_times_s"]))
    assert data["verdict_source"] == "referee result"
    assert data["trajectory_source"] == "SITL ground truth"
    assert 2.0 < data["mean_speed_mps"] < data["max_speed_mps"] < 15.0
    # over the race alone: the course's length at least, in the race time
    assert data["mean_speed_mps"] < data["race_mean_speed_mps"] < data["max_speed_mps"]
    assert "m/s over the race" in out
    assert plot.read_bytes()[:8] == PNG and plot.stat().st_size > 20_000


def test_race_left_nothing_behind(circle8_race):
    _, _, _, _, ports = circle8_race
    assert processes_on_port(ports.sim) == []
    assert ports_released(ports)


def test_report_agrees_with_the_sitls_own_result(circle8_race):
    """The verdict in the report is the SITL's result.json; rebuilt from the referee's event
    log alone it is the same race (gates, misses, collisions, laps)."""
    _, report, _, d, _ = circle8_race
    data = json.loads(report.read_text())
    run_dir = next((d / "runs").glob("*-circle8"))
    res = json.loads((run_dir / "sitl" / "result.json").read_text())
    assert (res["gates_passed"], res["collisions"], res["lap_times_s"]) == \
        (data["gates_passed"], data["collisions"], data["lap_times_s"])
    events = [json.loads(x) for x in (run_dir / "sitl" / "events.jsonl").read_text()
              .splitlines()]
    events = [e for e in events if e.get("event") != "result"]
    rebuilt = verdict_from_events(events, "circle8", 8)
    official = verdict_from_result(res)
    assert rebuilt.source == "events"
    for field in ("completed", "finished", "gates_passed", "gates_missed", "missed_gates",
                  "collisions", "lap_times_s", "race_time_s"):
        assert getattr(rebuilt, field) == getattr(official, field), field


def test_log_list_and_plot(circle8_race, tmp_path):
    _, _, _, d, _ = circle8_race
    r = mavrace("log", "list", "--dir", str(d / "runs"))
    assert r.returncode == 0
    row = [x for x in r.stdout.splitlines() if "circle8" in x and "autopilot" in x]
    assert len(row) == 1 and "waypoint" in row[0] and "AUTO.MISSION" in row[0]
    out = tmp_path / "flight.png"
    r = mavrace("log", "plot", "--dir", str(d / "runs"), "--out", str(out))
    assert r.returncode == 0, r.stderr
    m = re.search(r"horizontal position RMSE ([0-9.]+) m", r.stdout)
    assert m and float(m.group(1)) < 1.0
    assert out.read_bytes()[:8] == PNG
    r = mavrace("log", "plot", str(tmp_path / "nowhere"))
    assert r.returncode == 1 and "no flight.csv" in r.stderr


def test_demo_races_the_ppo_policy_faster_than_the_waypoint_racer(circle8_race, tmp_path):
    """``mavrace demo``: circle8 with the best navigator (the PPO racer), report and plot,
    exit 0; the same course as ``race circle8 --seed 0 --nav waypoint``, all gates, no
    collision, in well under the waypoint racer's lap time (6.2 s against 16.3 s)."""
    r = mavrace("demo", "--log-dir", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "mavrace demo: racing circle8 with the ppo navigator" in r.stdout
    report = re.search(r"^report: (.+)$", r.stdout, re.M).group(1)
    plot = re.search(r"^plot:   (.+)$", r.stdout, re.M).group(1)
    assert open(plot, "rb").read(8) == PNG
    demo = json.loads(open(report).read())
    race = json.loads(circle8_race[1].read_text())
    assert demo["navigator"] == "ppo" and demo["completed"] is True
    assert demo["gates_passed"] == demo["gates_total"] == race["gates_total"] == 8
    assert demo["collisions"] == 0 and demo["gates_missed"] == 0
    assert demo["race_time_s"] < 0.6 * race["race_time_s"], (demo["race_time_s"],
                                                             race["race_time_s"])
