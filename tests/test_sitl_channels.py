"""The SITL's other channels: camera frames in lockstep and the referee's JSON lines."""
from __future__ import annotations

import json
import socket
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO, read_json_lines, sitl_process
from sitl.camera import FrameDecoder
from sitl.testflyer import TestFlyerClient


def _read_hello(sock: socket.socket) -> tuple[dict, bytes]:
    buf = b""
    while b"\n" not in buf:
        buf += sock.recv(4096)
    line, rest = buf.split(b"\n", 1)
    return json.loads(line), rest


def test_camera_frames_arrive_in_lockstep_stamped_with_sim_time():
    with sitl_process("--duration", "2") as (proc, port):
        cam = socket.create_connection(("127.0.0.1", port + 40), timeout=10)
        hello, rest = _read_hello(cam)
        kinds = {s["kind"]: s for s in hello["streams"]}
        assert kinds["rgb"]["width_px"] == 320 and kinds["depth"]["width_px"] == 256
        dec = FrameDecoder()
        frames = dec.feed(rest)
        flyer = TestFlyerClient("127.0.0.1", port)
        sensor_times = []
        while flyer.wait_sensor():
            sensor_times.append(flyer.st.time_us)
            # Lockstep: every frame stamped up to this sensor time is already on the wire.
            cam.settimeout(0.5)
            due_rgb = int(flyer.st.time_us // (1e6 / 30)) + 1
            while sum(f.kind == "rgb" for f in frames) < due_rgb:
                frames += dec.feed(cam.recv(1 << 20))
            flyer.send_motors([0.0] * 4)
        proc.wait(timeout=20)
    rgb = [f for f in frames if f.kind == "rgb"]
    depth = [f for f in frames if f.kind == "depth"]
    assert rgb[0].data.shape == (240, 320, 3) and rgb[0].data.dtype == np.uint8
    assert depth[0].data.shape == (144, 256) and depth[0].data.dtype == np.float32
    rgb_dt = np.diff([f.time_us for f in rgb]) / 1e6
    assert np.allclose(rgb_dt, 1 / 30, atol=0.004)  # 30 Hz of sim time
    assert 13 <= len(depth) / 2.0 <= 17  # 15 Hz over 2 s
    assert set(f.time_us for f in frames) <= set([0] + sensor_times)
    # The racer starts on the ground looking at gate 0: orange gate pixels are in view.
    img = rgb[0].data.astype(int)
    orange = (img[..., 2] > 180) & (img[..., 1] > 60) & (img[..., 1] < 170) & (img[..., 0] < 80)
    assert orange.sum() > 50


def test_referee_channel_streams_events_and_result(tmp_path):
    with sitl_process("--duration", "3", log_dir=tmp_path) as (proc, port):
        ref = socket.create_connection(("127.0.0.1", port + 80), timeout=10)
        flyer = TestFlyerClient("127.0.0.1", port)
        while flyer.wait_sensor():
            # Full throttle straight up: lift-off starts the race clock.
            flyer.send_motors([0.6] * 4)
        events = read_json_lines(ref, "result")
        proc.wait(timeout=20)
    kinds = [e["event"] for e in events]
    assert kinds[0] == "hello" and "race_start" in kinds and kinds[-1] == "result"
    result = events[-1]
    for key in ("course", "completed", "gates_passed", "gates_total", "gates_missed",
                "collisions", "lap_times_s", "race_time_s"):
        assert key in result
    saved = json.loads((tmp_path / "result.json").read_text())
    assert saved["gates_total"] == result["gates_total"]
    lines = (tmp_path / "events.jsonl").read_text().splitlines()
    assert any(json.loads(x)["event"] == "race_start" for x in lines)
    truth = (tmp_path / "truth.csv").read_text().splitlines()
    assert truth[0].startswith("time_s,north_m") and len(truth) > 100


@pytest.mark.parametrize("flyer", ["autopilot", "test"])
def test_demo_exits_zero_and_leaves_no_process(flyer):
    r = subprocess.run([sys.executable, "-m", "sitl.cli", "--demo", "--demo-flyer", flyer],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "referee verdict" in r.stdout and "gates_passed" in r.stdout
    assert "completed        True" in r.stdout and "collisions       0" in r.stdout
    assert "Traceback" not in r.stderr
    for pattern in ("sitl.cli --course", "autopilot.cli --sim"):
        ps = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True)
        assert ps.stdout.strip() == "", pattern


def test_bad_inputs_give_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "sensors.yaml"
    bad.write_text("gyro_noise_density: -1\n")
    cases = [["--airframe", "nope"], ["--course", "no-such-course"],
             ["--sensors", str(bad)], ["--physics-hz", "300"], ["--imu-hz", "300"]]
    for args in cases:
        r = subprocess.run([sys.executable, "-m", "sitl.cli", *args], cwd=REPO,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)
        assert "Traceback" not in r.stderr


def _fly_gates_over_tcp(log_dir, seed: str) -> str:
    """The built-in test flyer through circle8 for 12 s of sim time; returns truth.csv."""
    from missions.course import load_course
    from sitl.demo import gate_plan
    from sitl.testflyer import TestController
    course = load_course("circle8")
    plan = gate_plan(course)
    o = course.origin
    with sitl_process("--duration", "12", "--seed", seed, log_dir=log_dir) as (proc, port):
        flyer = TestFlyerClient("127.0.0.1", port, origin=(o.lat_deg, o.lon_deg, o.alt_m))
        ctl, i = TestController(max_speed_mps=5.0), 0
        while flyer.wait_sensor():
            if not flyer.have_state:
                flyer.send_motors([0.0] * 4, armed=False)
                continue
            if np.linalg.norm(plan[i] - flyer.st.position_ned_m) < 0.7:
                i = min(i + 1, len(plan) - 1)
            flyer.send_motors(ctl.update(flyer.st, plan[i], 0.0, 1 / 250))
        proc.wait(timeout=20)
    return (log_dir / "truth.csv").read_text()


def test_same_seed_same_trajectory_over_tcp(tmp_path):
    a = _fly_gates_over_tcp(tmp_path / "a", "7")
    b = _fly_gates_over_tcp(tmp_path / "b", "7")
    assert len(a.splitlines()) > 500
    assert a == b


def test_instance_n_serves_on_4560_plus_n():
    import time
    proc = subprocess.Popen([sys.executable, "-m", "sitl.cli", "--instance", "7", "--duration",
                             "1"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        t0 = time.monotonic()
        while True:
            try:
                flyer = TestFlyerClient("127.0.0.1", 4567, timeout_s=1.0)
                break
            except OSError:
                assert time.monotonic() - t0 < 20 and proc.poll() is None
                time.sleep(0.1)
        while flyer.wait_sensor():
            flyer.send_motors([0.0] * 4)
        assert proc.wait(timeout=20) == 0
        assert b"tcp:127.0.0.1:4567" in proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()


def test_demo_keeps_a_result_that_arrives_while_the_flight_is_pumped():
    """The referee may send its result before the flight loop sees the end of the sensor
    stream; the demo must not print it away and then wait for a second one."""
    from sitl import demo
    ours, sitl_side = socket.socketpair()
    seen: list[dict] = []
    sitl_side.sendall(b'{"event": "gate", "index": 0}\n{"event": "result", "completed": true}'
                      b'\n{"event": "bye"')
    rest = demo._take_lines(ours.recv(65536), seen)
    assert seen == [{"event": "result", "completed": True}] and rest == b'{"event": "bye"'
    sitl_side.close()  # nothing more comes: the result already read is the answer
    assert demo._read_result(ours, rest, seen) == {"event": "result", "completed": True}
    ours.close()
    # and a result that comes later, split across two reads, is read off the socket
    ours, sitl_side = socket.socketpair()
    seen = []
    sitl_side.sendall(b'{"event": "res')
    sitl_side.sendall(b'ult", "completed": false}\n')
    assert demo._read_result(ours, b"", seen) == {"event": "result", "completed": False}
    ours.close()
    sitl_side.close()
