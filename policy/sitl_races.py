"""The shipped policies raced through the real autopilot and SITL, judged up to the finish.

    mavrace eval ppo --course circle8 --sitl --episodes 20 [--checkpoint F] [--json F]
    python -m policy.sitl_races [--courses circle8 s5 figure8] [--seeds 20] [--workers 2]

Each race is :func:`autopilot.runner.fly_race` with ``NAV_RACER`` 1: the autopilot's PPO
racer flies the policy from its estimate (sensor noise, biases, GPS latency and wander, gusts
all at the simulator's defaults; seed ``k`` of ``k = 0 .. episodes - 1`` changes every random
source), the referee judges on ground truth. The flight is stopped the moment the referee has
seen the last gate, so that what follows the finish (braking, landing) is not counted; the
full sequence with landing is what ``mavrace race`` flies. A race is clean when every gate was
passed in order with no collision. Race time: lift-off to the last gate (the referee's).

A ``checkpoint`` other than the committed ones is raced by pointing the racer's
``PPO_WEIGHTS_DIR`` at a folder holding only that file.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path


def race(course_name: str, seed: int, weights_dir: str | None = None,
         overrides: dict[str, float] | None = None) -> dict:
    """One race of the PPO racer on ``course_name`` with ``seed`` (``overrides``: autopilot
    parameters); the referee's verdict."""
    if weights_dir is not None:
        os.environ["PPO_WEIGHTS_DIR"] = weights_dir
    from autopilot.control.airframes import airframe_params
    from autopilot.params import ParamStore
    from autopilot.runner import fly_race
    from missions.course import load_course
    from sitl.airframe import load_airframe
    params = ParamStore(airframe_params("racer5"))
    params.set("NAV_RACER", 1)
    for name, value in (overrides or {}).items():
        params.set(name, value)

    def finished(runner) -> bool:
        ref = runner.sim.referee
        return ref.progress >= ref.gates_total
    course = load_course(course_name)
    out = fly_race(course, load_airframe("racer5"), seed=seed, params=params,
                   runner_hook=finished)
    r = out.result
    return {"course": course.name, "seed": seed, "gates_passed": r["gates_passed"],
            "gates_total": r["gates_total"], "gates_missed": r["gates_missed"],
            "collisions": r["collisions"], "race_time_s": r["race_time_s"],
            "clean": bool(r["completed"]) and r["collisions"] == 0,
            "collision_list": r["collision_list"]}


def run(courses: list[str], episodes: int, workers: int = 1,
        checkpoint: Path | None = None, overrides: dict[str, float] | None = None) -> list[dict]:
    """Races ``episodes`` seeds on every course, on a process pool of ``workers``."""
    tmp = None
    weights_dir = None
    if checkpoint is not None:
        tmp = tempfile.mkdtemp(prefix="mavrace-ppo-")
        shutil.copy(checkpoint, Path(tmp) / Path(checkpoint).name)
        weights_dir = tmp
    jobs = [(c, s, weights_dir, overrides) for c in courses for s in range(episodes)]
    try:
        if workers <= 1:
            return [race(*j) for j in jobs]
        with ProcessPoolExecutor(max_workers=workers) as pool:
            return list(pool.map(race, *zip(*jobs)))
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def summarize(rows: list[dict]) -> dict:
    """Seed 002's measures over one course's races (the keys ``mavrace eval ppo`` writes)."""
    clean = [r for r in rows if r["clean"]]
    times = [r["race_time_s"] for r in clean]
    return {"course": rows[0]["course"] if rows else None, "episodes": len(rows),
            "completion_rate": len(clean) / max(len(rows), 1),
            "mean_gates_passed": statistics.mean(r["gates_passed"] for r in rows) if rows else 0,
            "mean_race_time_s": statistics.mean(times) if times else None,
            "best_race_time_s": min(times) if times else None,
            "all_gates_passed": sum(r["gates_passed"] == r["gates_total"] for r in rows),
            "collisions": sum(r["collisions"] for r in rows), "races": rows}


def table(summaries: list[dict]) -> str:
    lines = ["| course | clean (all gates, no collision) | mean gates passed | collisions "
             "| mean race time, clean (s) |", "|---|---|---|---|---|"]
    for s in summaries:
        t = "-" if s["mean_race_time_s"] is None else f"{s['mean_race_time_s']:.2f}"
        lines.append(f"| {s['course']} | {round(s['completion_rate'] * s['episodes'])}/"
                     f"{s['episodes']} | {s['mean_gates_passed']:.2f} | {s['collisions']} "
                     f"| {t} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m policy.sitl_races", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--courses", nargs="+", default=["circle8", "s5", "figure8"])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="set an autopilot parameter for every race (repeatable)")
    a = ap.parse_args(argv)
    from autopilot.params import ParamError, parse_assignments
    try:
        overrides = parse_assignments(a.param)
    except ParamError as e:
        ap.error(str(e))
    rows = run(a.courses, a.seeds, a.workers, overrides=overrides)
    sums = [summarize([r for r in rows if r["course"] == c]) for c in a.courses]
    print(table(sums))
    if a.json is not None:
        a.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
