"""Camera throughput: RGB (320x240) and depth (256x144) frames/s on one core.

The world is a circle course of 8 gates (radius 12 m, 1.5 x 1.5 m opening, 0.1 m bars, 2 m up)
with a few houses, trees, a boulder and two random drones; the camera flies around the circle
looking along it, rolling and pitching a little, so the view changes every frame.

    python -m bench.bench_camera [--seconds 3]
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from missions.course import parse_course
from missions.frames import euler_to_quat
from sitl.camera import CameraModel, DepthRenderer, RgbRenderer
from sitl.world import World

RADIUS_M = 12.0
N_GATES = 8


def circle_course_doc() -> dict:
    gates = []
    for i in range(N_GATES):
        a = 2.0 * math.pi * i / N_GATES
        gates.append({"north_m": RADIUS_M * math.cos(a), "east_m": RADIUS_M * math.sin(a),
                      "down_m": -2.0, "yaw_deg": math.degrees(a) + 90.0})  # counter-clockwise
    obstacles = [
        {"type": "box", "center_ned_m": [0.0, 0.0, -3.0], "size_m": [5.0, 4.0, 6.0],
         "name": "house"},
        {"type": "box", "center_ned_m": [22.0, 6.0, -2.5], "size_m": [6.0, 4.0, 5.0],
         "yaw_deg": 25.0, "name": "barn"},
        {"type": "cylinder", "center_ned_m": [6.0, 17.0, -4.0], "radius_m": 0.4,
         "height_m": 8.0, "name": "tree"},
        {"type": "cylinder", "center_ned_m": [-17.0, -5.0, -3.5], "radius_m": 0.5,
         "height_m": 7.0, "name": "tree"},
        {"type": "sphere", "center_ned_m": [-8.0, 16.0, -1.0], "radius_m": 1.0,
         "name": "boulder"},
    ]
    return {"schema": "mavrace-course/1", "name": "bench-circle8",
            "origin": {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0},
            "start": {"north_m": RADIUS_M, "east_m": -4.0, "down_m": 0.0, "yaw_deg": 90.0},
            "gate_defaults": {"width_m": 1.5, "height_m": 1.5, "thickness_m": 0.1},
            "gates": gates, "obstacles": obstacles,
            "random_drones": {"count": 2, "radius_m": 0.3, "altitude_m": 2.5, "regions": [
                {"north_min_m": -15.0, "north_max_m": 15.0, "east_min_m": -15.0,
                 "east_max_m": 15.0}]}}


def pose_on_circle(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame k of a lap around the course: position (3,) NED and quaternion (4,)."""
    a = 2.0 * math.pi * (k % 720) / 720.0 - 0.3
    pos = np.array([RADIUS_M * math.cos(a), RADIUS_M * math.sin(a), -2.0 - 0.5 * math.sin(3 * a)])
    q = euler_to_quat(0.25 * math.sin(2 * a), 0.1 * math.sin(5 * a), a + math.pi / 2)
    return pos, q


def frames_per_second(render, world: World, seconds: float) -> float:
    render(*pose_on_circle(0))  # warm-up
    n, t0 = 0, time.perf_counter()
    while True:
        render(*pose_on_circle(n))
        world.step(0.01)
        n += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return n / elapsed


def main(seconds: float = 3.0) -> dict:
    world = World(parse_course(circle_course_doc(), "<bench>"))
    rgb = RgbRenderer(world, CameraModel.rgb())
    depth = DepthRenderer(world, CameraModel.depth())
    n_prims = len(world.primitives())
    rgb_fps = frames_per_second(rgb.render, world, seconds)
    print(f"rgb   320x240: {rgb_fps:8.1f} frames/s  ({n_prims} primitives)")
    depth_fps = frames_per_second(depth.render, world, seconds)
    print(f"depth 256x144: {depth_fps:8.1f} frames/s  ({n_prims} primitives)")
    return {"rgb_fps": rgb_fps, "depth_fps": depth_fps}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="duration of each run")
    main(parser.parse_args().seconds)
