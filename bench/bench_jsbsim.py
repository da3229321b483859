"""JSBSim step rate alone: the racer5 model stepped in a Python loop, motors set each step.

    .venv/bin/python -m bench.bench_jsbsim [--steps 100000] [--physics-hz 500]
"""
from __future__ import annotations

import argparse
import time

from missions.course import Pose
from sitl.airframe import load_airframe
from sitl.physics import Multirotor


def run(steps: int = 100_000, physics_hz: float = 500.0, airframe: str = "racer5") -> dict:
    m = Multirotor(load_airframe(airframe), 47.397742, 8.545594, 488.0,
                   Pose(0.0, 0.0, -20.0, 0.0), physics_hz)
    m.set_motors([0.42] * 4)
    t0 = time.perf_counter()
    m.step(steps)
    wall = time.perf_counter() - t0
    m2 = Multirotor(load_airframe(airframe), 47.397742, 8.545594, 488.0,
                    Pose(0.0, 0.0, -20.0, 0.0), physics_hz)
    n_state = steps // 4
    t0 = time.perf_counter()
    for _ in range(n_state):
        m2.step(1)
        m2.state()
    wall_state = time.perf_counter() - t0
    return {"airframe": airframe, "physics_hz": physics_hz, "steps_per_s": steps / wall,
            "real_time_factor": steps / physics_hz / wall,
            "steps_per_s_with_state": n_state / wall_state}


def main() -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--physics-hz", type=float, default=500.0)
    ap.add_argument("--airframe", default="racer5")
    a = ap.parse_args()
    r = run(a.steps, a.physics_hz, a.airframe)
    print(f"JSBSim {r['airframe']} at {r['physics_hz']:g} Hz: {r['steps_per_s']:,.0f} steps/s "
          f"({r['real_time_factor']:.0f}x real time); with a full state read each step "
          f"{r['steps_per_s_with_state']:,.0f} steps/s")
    return r


if __name__ == "__main__":
    main()
