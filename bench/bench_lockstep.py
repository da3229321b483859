"""Lockstep real-time factor: a SITL process and a minimal PX4-protocol client over TCP.

The client answers every HIL_SENSOR with HIL_ACTUATOR_CONTROLS at once (a hover-throttle
constant, so the vehicle sits on the ground or climbs; the physics cost is the same). The SITL
runs at its defaults: 500 Hz JSBSim, 250 Hz HIL_SENSOR, 10 Hz HIL_GPS, 50 Hz
HIL_STATE_QUATERNION.

    .venv/bin/python -m bench.bench_lockstep [--sim-seconds 60] [--physics-hz 500]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import time

from sitl.demo import connect_retry, free_port_block


def run(sim_seconds: float = 60.0, physics_hz: float = 500.0, imu_hz: float = 250.0,
        pin_cpu: int | None = None) -> dict:
    port = free_port_block()
    cmd = [sys.executable, "-m", "sitl.cli", "--port", str(port), "--duration", str(sim_seconds),
           "--physics-hz", str(physics_hz), "--imu-hz", str(imu_hz)]
    if pin_cpu is not None:
        cmd = ["taskset", "-c", str(pin_cpu)] + cmd
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    try:
        client = connect_retry("127.0.0.1", port)
        n = 0
        first_us = None
        t0 = None
        while client.wait_sensor():
            if first_us is None:
                first_us, t0 = client.st.time_us, time.perf_counter()
            client.send_motors([0.3, 0.3, 0.3, 0.3])
            n += 1
        wall = time.perf_counter() - t0
        sim = (client.st.time_us - first_us) / 1e6
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    return {"physics_hz": physics_hz, "imu_hz": imu_hz, "sim_s": sim, "wall_s": wall,
            "real_time_factor": sim / wall, "hil_sensor_per_s_wall": n / wall,
            "hil_sensor_hz_sim": n / sim}


def main() -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sim-seconds", type=float, default=60.0)
    ap.add_argument("--physics-hz", type=float, default=500.0)
    ap.add_argument("--imu-hz", type=float, default=250.0)
    args = ap.parse_args()
    r = run(args.sim_seconds, args.physics_hz, args.imu_hz)
    print(f"lockstep over TCP: {r['real_time_factor']:.1f}x real time "
          f"({r['physics_hz']:g} Hz physics, {r['hil_sensor_hz_sim']:.0f} Hz HIL_SENSOR sim time, "
          f"{r['hil_sensor_per_s_wall']:.0f} exchanges/s wall)")
    return r


if __name__ == "__main__":
    main()
