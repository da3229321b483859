"""Autopilot speed: the full socket loop, the in-process runner, and the per-cycle cost split.

    .venv/bin/python -m bench.bench_autopilot [--sim-seconds 30] [--repeats 3]

Each loop is flown ``--repeats`` times and every run's factor is printed with the median
and the fastest: the machines are shared and one run of a second or two moves by several
per cent.
Run it under ``taskset -c 1`` for the in-process figure on one core. The JSBSim step rate
(:mod:`bench.bench_jsbsim`) is measured before and after, as a probe of the host's speed at
the time: the same tree has given 6x and 30x on different days.

1. Socket loop: ``mavrace-sitl`` and ``mavrace-autopilot --auto-race`` as two processes over
   TCP, flying circle8 (take-off, race, landing, then idle on the ground until the end).
2. In-process runner: the same flight in one process (``autopilot.runner``).
3. Per-cycle split of the in-process run: estimator, control cascade, commander+navigator
   (which includes drawing the camera frames the navigator reads: the runner defers them),
   simulator, and the MAVLink encode/decode between them.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

from sitl.demo import free_port_block


def socket_loop(sim_seconds: float) -> dict:
    port = free_port_block()
    sitl = subprocess.Popen([sys.executable, "-m", "sitl.cli", "--port", str(port),
                             "--duration", str(sim_seconds)], stdout=subprocess.DEVNULL)
    try:
        t0 = time.perf_counter()
        ap = subprocess.run([sys.executable, "-m", "autopilot.cli", "--sim",
                             f"tcp:127.0.0.1:{port}", "--mission", "circle8", "--auto-race"],
                            capture_output=True, text=True, timeout=600)
        wall = time.perf_counter() - t0
        sitl.wait(timeout=30)
    finally:
        if sitl.poll() is None:
            sitl.kill()
    # The autopilot process start-up (imports, about 1 s) is inside ``wall``; it is reported
    # separately below so the factor is the loop's own.
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import autopilot.cli"], check=True)
    startup = time.perf_counter() - t0
    return {"sim_s": sim_seconds, "wall_s": wall, "startup_s": startup,
            "real_time_factor": sim_seconds / max(wall - startup, 1e-9),
            "autopilot_said": ap.stdout.strip().splitlines()[-1:] or ap.stderr.strip()[-200:]}


def in_process(sim_seconds: float) -> dict:
    from autopilot.racing import RaceSequencer
    from autopilot.runner import InProcessRunner
    from missions.course import load_course
    from sitl.airframe import load_airframe

    r = InProcessRunner(load_course("circle8"), load_airframe("racer5"))
    ap = r.autopilot
    acc: dict[str, float] = {}

    def wrap(obj, name: str, key: str) -> None:
        f = getattr(obj, name)

        def timed(*a, **k):
            t = time.perf_counter()
            out = f(*a, **k)
            acc[key] = acc.get(key, 0.0) + time.perf_counter() - t
            return out
        setattr(obj, name, timed)

    seq = RaceSequencer(ap)
    # First the whole loop untimed inside, for the real-time factor ...
    t0 = time.perf_counter()
    n = 0
    while r.time_s < sim_seconds:
        r.step()
        seq.update(r.sim.time_us)
        n += 1
    wall = time.perf_counter() - t0
    # ... then the split, on a second identical flight with timers around each stage.
    r2 = InProcessRunner(load_course("circle8"), load_airframe("racer5"))
    ap2 = r2.autopilot
    for m in ("update_imu", "update_gps", "update_baro", "update_mag", "estimate"):
        wrap(ap2.estimator, m, "estimator")
    wrap(ap2.cascade, "update", "control cascade")
    wrap(ap2, "_outer_loop", "commander + navigator")
    wrap(ap2, "step", "autopilot total")
    wrap(r2.sim, "advance", "simulator")
    wrap(r2.encoder, "messages", "MAVLink messages + decoding")
    wrap(r2.decoder, "feed_messages", "MAVLink messages + decoding")
    seq2 = RaceSequencer(ap2)
    n2 = 0
    while r2.time_s < sim_seconds:
        r2.step()
        seq2.update(r2.sim.time_us)
        n2 += 1
    split = {k: v / n2 * 1e6 for k, v in acc.items()}
    return {"sim_s": r.time_s, "wall_s": wall, "real_time_factor": r.time_s / wall,
            "cycles": n, "split_us_per_cycle": split}


def _factors(runs: list[dict]) -> str:
    """The median (the figure the targets are held to), the fastest run (other tenants'
    load only slows a run down, so it is the nearest to the loop's cost on an idle host)
    and every run."""
    f = [r["real_time_factor"] for r in runs]
    return f"median {statistics.median(f):.1f}x real time, fastest {max(f):.1f}x (runs: " + \
        ", ".join(f"{x:.1f}" for x in f) + ")"


def main() -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sim-seconds", type=float, default=30.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    from bench.bench_jsbsim import run as jsbsim_rate
    probe = [jsbsim_rate(50_000)["steps_per_s"]]
    ips = [in_process(a.sim_seconds) for _ in range(max(a.repeats, 1))]
    ip = ips[0]
    print(f"in-process runner: {_factors(ips)}; {ip['sim_s']:.0f} s of sim in "
          f"{ip['wall_s']:.2f} s")
    for k, v in sorted(ip["split_us_per_cycle"].items(), key=lambda kv: -kv[1]):
        print(f"  {k:<26} {v:7.1f} us per 250 Hz cycle")
    sos = [socket_loop(a.sim_seconds) for _ in range(max(a.repeats, 1))]
    so = sos[0]
    print(f"socket loop (SITL process + autopilot process over TCP): {_factors(sos)}; "
          f"{so['wall_s']:.2f} s wall including {so['startup_s']:.2f} s of autopilot "
          f"start-up  [{so['autopilot_said']}]")
    probe.append(jsbsim_rate(50_000)["steps_per_s"])
    print(f"host probe: JSBSim racer5 {probe[0]:,.0f} steps/s before, {probe[1]:,.0f} after "
          f"(the 2026-12-14 reference host: 264,900)")
    return {"in_process": ips, "socket": sos, "jsbsim_steps_per_s": probe}


if __name__ == "__main__":
    main()
