"""``mavrace-sitl --demo``: a SITL process, the built-in test flyer over TCP, the referee's view.

The SITL runs as its own process, exactly as a user would start it; the test flyer connects to
its simulator port, takes off, flies through the course's gates at a gentle speed and lands.
Referee events stream in over the referee port and are printed as they come.
"""
from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time

import numpy as np

from gcs.stack import Ports, Stack, StackConfig, free_port_block, free_udp_port
from missions.course import Course
from sitl.airframe import Airframe
from sitl.sim import SimConfig
from sitl.testflyer import TestController, TestFlyerClient


def gate_plan(course: Course, lead_m: float = 2.0) -> list[np.ndarray]:
    """Waypoints: straight up, then a point before and after each gate along its normal."""
    s = course.start
    first = course.gates[0] if course.gates else None
    alt = first.down_m if first else -3.0
    pts = [np.array([s.north_m, s.east_m, alt])]
    for _lap in range(course.laps):
        for g in course.gates:
            n = np.array([math.cos(math.radians(g.yaw_deg)), math.sin(math.radians(g.yaw_deg)),
                          0.0])
            c = np.array(g.center_ned_m)
            pts += [c - lead_m * n, c + lead_m * n]
    return pts


def connect_retry(host: str, port: int, timeout_s: float = 20.0, **kw) -> TestFlyerClient:
    t0 = time.monotonic()
    while True:
        try:
            return TestFlyerClient(host, port, **kw)
        except OSError:
            if time.monotonic() - t0 > timeout_s:
                raise
            time.sleep(0.1)


def run_demo(course: Course, airframe: Airframe, cfg: SimConfig, max_sim_s: float = 300.0,
             flyer: str = "autopilot") -> int:
    """Start a SITL process, fly it with ``flyer`` ("autopilot": the real flight stack as its
    own process; "test": the built-in test flyer) and print what the referee saw. The
    processes are launched and stopped by :mod:`gcs.stack`, as ``mavrace`` does."""
    ports = Ports(free_port_block(), free_udp_port(), free_udp_port(), (0, 0))
    name = course.source or course.name
    extra = ("--mission", name, "--auto-race", "--exit-after-race")
    stack = Stack(StackConfig(course=name, airframe=airframe.name, seed=cfg.seed, ports=ports,
                              duration_s=max_sim_s, autopilot_args=extra))
    print(f"demo: starting mavrace-sitl {' '.join(stack.config.sitl_command()[3:])}",
          flush=True)
    result = None
    seen: list[dict] = []  # the referee's result, wherever it is read
    buf = b""
    try:
        stack.start_sitl()
        ref = _connect_referee(ports.sim)
        if flyer == "autopilot":
            print(f"demo: starting mavrace-autopilot "
                  f"{' '.join(stack.config.autopilot_command()[3:])}", flush=True)
            stack.start_autopilot(stdout=subprocess.PIPE)
            pilot = stack.autopilot
            while pilot.poll() is None:
                buf = _pump_events(ref, buf, 0.2, seen)
            said = pilot.stdout.read().strip()
            if said:
                print(f"  autopilot: {said}")
            stack.sitl.terminate()  # the race is over: stop the simulator, it reports the result
        else:
            o = course.origin
            client = connect_retry("127.0.0.1", ports.sim, origin=(o.lat_deg, o.lon_deg,
                                                                   o.alt_m))
            ref.setblocking(False)
            buf = _fly(client, ref, course, seen)
        result = _read_result(ref, buf, seen)
        stack.sitl.wait(timeout=20)
    finally:
        stack.stop()
    pilot = stack.autopilot
    if result is None:
        print("demo: the SITL gave no result", file=sys.stderr)
        return 1
    print("\nreferee verdict")
    for key in ("course", "completed", "gates_passed", "gates_total", "gates_missed",
                "collisions", "lap_times_s", "race_time_s", "max_speed_mps", "sim_time_s"):
        if key in result:
            v = result[key]
            if isinstance(v, float):
                v = round(v, 2)
            elif isinstance(v, list):
                v = [round(x, 2) for x in v]
            print(f"  {key:<16} {v}")
    print(f"  {'exchanges':<16} {result.get('link', {}).get('exchanges')}")
    return 0 if pilot is None or pilot.returncode == 0 else 1


def _connect_referee(port: int, timeout_s: float = 20.0) -> socket.socket:
    t0 = time.monotonic()
    while True:
        try:
            return socket.create_connection(("127.0.0.1", port + 80), timeout=10)
        except OSError:
            if time.monotonic() - t0 > timeout_s:
                raise
            time.sleep(0.1)


def _pump_events(ref: socket.socket, buf: bytes, timeout_s: float,
                 seen: list[dict]) -> bytes:
    ref.settimeout(timeout_s)
    try:
        chunk = ref.recv(65536)
    except (TimeoutError, BlockingIOError):
        return buf
    return _take_lines(buf + chunk, seen)


def _take_lines(buf: bytes, seen: list[dict]) -> bytes:
    """Print the complete event lines in ``buf``; a result event goes to ``seen`` (it can
    arrive while the flight is still being pumped). Returns the incomplete rest."""
    while b"\n" in buf:
        line, buf = buf.split(b"\n", 1)
        ev = json.loads(line)
        if ev.get("event") == "result":
            seen.append(ev)
        else:
            _print_event(ev)
    return buf


def _read_result(ref: socket.socket, buf: bytes, seen: list[dict]) -> dict | None:
    """The referee's result: the one already seen, or the next one on ``ref``."""
    ref.setblocking(True)
    ref.settimeout(20)
    while not seen:
        chunk = ref.recv(65536)
        if not chunk:
            return None
        buf = _take_lines(buf + chunk, seen)
    return seen[0]


def _print_event(ev: dict) -> None:
    kind = ev.get("event")
    if kind in ("hello", "start", "progress"):
        return
    parts = []
    for k, v in ev.items():
        if k in ("event", "position_ned_m"):
            continue
        parts.append(f"{k}={round(v, 2) if isinstance(v, float) else v}")
    print(f"  referee: {kind}: {', '.join(parts)}", flush=True)


def _fly(flyer: TestFlyerClient, ref: socket.socket, course: Course,
         seen: list[dict]) -> bytes:
    """Fly the gate plan and land; events are printed, a result goes to ``seen``. Returns
    the unread rest of the referee stream."""
    ctl = TestController(max_speed_mps=4.0)
    plan = gate_plan(course)
    home = np.array([course.start.north_m, course.start.east_m, 0.3])
    i = 0
    landing = False
    buf = b""
    dt = 1 / 250.0
    while flyer.wait_sensor():
        st = flyer.st
        if not flyer.have_state:
            flyer.send_motors([0.0] * 4, armed=False)
            continue
        if landing:
            target = home.copy()
            target[2] = min(0.5, st.position_ned_m[2] + 0.8)  # descend at a gentle rate
        else:
            target = plan[i]
            if np.linalg.norm(target - st.position_ned_m) < 0.7:
                i += 1
                if i >= len(plan):
                    landing = True
                    home = np.array([st.position_ned_m[0], st.position_ned_m[1], 0.3])
        d = (target - st.position_ned_m)
        yaw = math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) > 1.0 else _yaw(st.quat_wxyz)
        motors = ctl.update(st, target, yaw, dt)
        landed = landing and st.position_ned_m[2] > -0.08 and abs(st.velocity_ned_mps[2]) < 0.1
        flyer.send_motors(motors if not landed else [0.0] * 4, armed=not landed)
        try:
            buf = _take_lines(buf + ref.recv(65536), seen)
        except BlockingIOError:
            pass
    flyer.close()
    return buf


def _yaw(q) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
