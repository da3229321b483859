"""``mavrace race`` on every race course, each through the real command (its own SITL and
autopilot processes, MAVSDK, the referee), and a Markdown table of the verdicts.

    .venv/bin/python -m bench.gcs_race_courses [--seed 0] [--repeat 1] [--json FILE]
                                               [--courses circle8 s5 ...] [--speed K]

``--repeat 2`` flies each course twice with the same seed and reports whether the referee's
verdicts agree (gates, collisions, completion exactly; lap and race times to the millisecond).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

COURSES = ("circle8", "circle4", "s5", "figure8", "track11-train", "track11-test", "godrones")


def race(course: str, seed: int, log_dir: Path, speed: float | None = None
         ) -> tuple[dict | None, float, int, str]:
    report = log_dir / f"{course}-{time.monotonic_ns()}.json"
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "race", course, "--seed", str(seed),
                        "--report", str(report), "--log-dir", str(log_dir), "--nav",
                        "waypoint", *(["--speed", f"{speed:g}"] if speed is not None else [])],
                       capture_output=True, text=True, timeout=600)
    wall = time.monotonic() - t0
    data = json.loads(report.read_text()) if report.exists() else None
    return data, wall, r.returncode, r.stderr.strip().splitlines()[-1] if r.stderr.strip() else ""


def _laps(d: dict) -> str:
    return ", ".join(f"{t:.2f}" for t in d["lap_times_s"]) or "-"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--courses", nargs="*", default=list(COURSES))
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--log-dir", type=Path, default=None)
    ap.add_argument("--speed", type=float, default=None,
                    help="SITL speed (default: mavrace race's own default)")
    args = ap.parse_args(argv)
    log_dir = args.log_dir or Path(tempfile.mkdtemp(prefix="mavrace-courses-"))
    rows, raw = [], []
    for course in args.courses:
        runs = []
        for k in range(args.repeat):
            data, wall, code, err = race(course, args.seed, log_dir, args.speed)
            runs.append(data)
            raw.append({"course": course, "run": k, "exit": code, "wall_s": wall,
                        "report": data, "stderr": err})
            if data is None:
                print(f"{course} run {k}: no report (exit {code}): {err}", flush=True)
                continue
            print(f"{course} run {k}: completed={data['completed']} gates "
                  f"{data['gates_passed']}/{data['gates_total']} missed {data['gates_missed']} "
                  f"collisions {data['collisions']} laps [{_laps(data)}] race "
                  f"{data['race_time_s']} s, wall {wall:.1f} s", flush=True)
        first = runs[0]
        same = "-"
        if args.repeat > 1 and all(r is not None for r in runs):
            keys = ("completed", "gates_passed", "gates_missed", "collisions")
            exact = all(all(r[k] == first[k] for k in keys) for r in runs)
            spread = max((abs(a - b) for r in runs[1:]
                          for a, b in zip(r["lap_times_s"], first["lap_times_s"])), default=0.0)
            same = f"{'yes' if exact else 'NO'} (lap times within {spread * 1000:.0f} ms)"
        rows.append((course, first, same))
    print("\n| course | completed | gates passed | missed | collisions | lap times (s) | race "
          "time (s) | max speed (m/s) |" + (" same verdict twice |" if args.repeat > 1 else ""))
    print("|---|---|---|---|---|---|---|---|" + ("---|" if args.repeat > 1 else ""))
    for course, d, same in rows:
        if d is None:
            print(f"| {course} | no report | | | | | | |")
            continue
        rt = "-" if d["race_time_s"] is None else f"{d['race_time_s']:.2f}"
        ms = "-" if d["max_speed_mps"] is None else f"{d['max_speed_mps']:.1f}"
        print(f"| {course} | {'yes' if d['completed'] else 'no'} | {d['gates_passed']}/"
              f"{d['gates_total']} | {d['gates_missed']} | {d['collisions']} | {_laps(d)} | "
              f"{rt} | {ms} |" + (f" {same} |" if args.repeat > 1 else ""))
    if args.json is not None:
        args.json.write_text(json.dumps(raw, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
