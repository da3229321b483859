"""Seeded race evaluation of a navigator, in process, on a local process pool.

    .venv/bin/python -m autopilot.evaluate [--courses circle8 s5 ...] [--seeds 10]
        [--airframe racer5] [--workers 2] [--json FILE] [--markdown]

Each (course, seed) is one full race: arm, take off, race, land, disarm, judged by the referee.
Beside the race result it measures the estimator against ground truth over the race
(horizontal position, velocity and attitude RMSE from the race start to its finish).
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

RACE_COURSES = ["circle8", "circle4", "s5", "figure8", "track11-train", "track11-test",
                "godrones"]


class _EstimatorErrors:
    """Accumulates estimate-vs-truth errors while the race clock runs."""

    def __init__(self):
        self.sq_h = self.sq_z = self.sq_v = self.sq_att = 0.0
        self.n = 0
        self._prev = None  # the truth at the time of the latest estimate

    def __call__(self, runner) -> None:
        # After a step the simulator has advanced one physics step past the sensor sample
        # the estimate is for: compare with the state at that sample (a 4 ms skew is 0.6 deg
        # of attitude at 2.5 rad/s).
        st, self._prev = self._prev, runner.sim.state
        ref = runner.sim.referee
        est = runner.autopilot.estimate
        if st is None or est is None or not ref.started or ref.result().finished:
            return
        d = est.position_ned_m - st.position_ned_m
        dv = est.velocity_ned_mps - st.velocity_ned_mps
        # Attitude error angle: 2 * acos(|<q_est, q_true>|).
        dot = min(1.0, abs(float(np.dot(est.quat_wxyz, st.quat_wxyz))))
        self.sq_h += float(d[0] ** 2 + d[1] ** 2)
        self.sq_z += float(d[2] ** 2)
        self.sq_v += float(dv @ dv)
        self.sq_att += (2.0 * math.degrees(math.acos(dot))) ** 2
        self.n += 1

    def summary(self) -> dict:
        n = max(self.n, 1)
        return {"pos_h_rmse_m": math.sqrt(self.sq_h / n), "pos_v_rmse_m": math.sqrt(self.sq_z / n),
                "vel_rmse_mps": math.sqrt(self.sq_v / n),
                "att_rmse_deg": math.sqrt(self.sq_att / n), "samples": self.n}


def run_one(course_name: str, seed: int, airframe_name: str, nav: int,
            overrides: dict[str, float] | None = None) -> dict:
    from autopilot.control.airframes import airframe_params
    from autopilot.params import ParamStore
    from autopilot.runner import fly_race
    from missions.course import load_course
    from sitl.airframe import load_airframe
    params = ParamStore(airframe_params(airframe_name))
    params.set("NAV_RACER", nav)
    for name, value in (overrides or {}).items():
        params.set(name, value)
    errors = _EstimatorErrors()
    out = fly_race(load_course(course_name), load_airframe(airframe_name), seed=seed,
                   params=params, runner_hook=errors)
    r = out.result
    return {"course": course_name, "seed": seed, "airframe": airframe_name, "navigator": nav,
            "completed": bool(r["completed"]), "gates_passed": r["gates_passed"],
            "gates_total": r["gates_total"], "gates_missed": r["gates_missed"],
            "collisions": r["collisions"], "fence_exits": r["fence_exits"],
            "lap_times_s": r["lap_times_s"], "race_time_s": r["race_time_s"],
            "max_speed_mps": r["max_speed_mps"], "landed_and_disarmed": out.sequence_ok,
            "sequence": out.sequence, "sim_time_s": out.sim_time_s,
            "wall_time_s": out.wall_time_s, "estimator": errors.summary()}


def summarize(rows: list[dict]) -> list[dict]:
    out = []
    for course in dict.fromkeys(r["course"] for r in rows):
        rs = [r for r in rows if r["course"] == course]
        done = [r for r in rs if r["completed"]]
        laps = [t for r in done for t in r["lap_times_s"]]
        out.append({
            "course": course, "runs": len(rs), "completed": len(done),
            "collisions": sum(r["collisions"] for r in rs),
            "gates_missed": sum(r["gates_missed"] for r in rs),
            "landed": sum(r["landed_and_disarmed"] for r in rs),
            "lap_mean_s": statistics.mean(laps) if laps else None,
            "lap_best_s": min(laps) if laps else None,
            "race_mean_s": statistics.mean(r["race_time_s"] for r in done) if done else None,
            "pos_h_rmse_m": statistics.mean(r["estimator"]["pos_h_rmse_m"] for r in rs),
            "pos_v_rmse_m": statistics.mean(r["estimator"]["pos_v_rmse_m"] for r in rs),
            "vel_rmse_mps": statistics.mean(r["estimator"]["vel_rmse_mps"] for r in rs),
            "att_rmse_deg": statistics.mean(r["estimator"]["att_rmse_deg"] for r in rs),
        })
    return out


def markdown_table(summary: list[dict]) -> str:
    f = lambda v, fmt: "-" if v is None else format(v, fmt)  # noqa: E731
    lines = ["| course | completed | collisions | gates missed | landed | mean lap (s) | "
             "best lap (s) | est. pos RMSE (m) | height RMSE (m) | vel RMSE (m/s) | att RMSE (deg) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in summary:
        lines.append(f"| {s['course']} | {s['completed']}/{s['runs']} | {s['collisions']} | "
                     f"{s['gates_missed']} | {s['landed']}/{s['runs']} | "
                     f"{f(s['lap_mean_s'], '.2f')} | {f(s['lap_best_s'], '.2f')} | "
                     f"{s['pos_h_rmse_m']:.2f} | {s['pos_v_rmse_m']:.2f} | {s['vel_rmse_mps']:.3f} | "
                     f"{s['att_rmse_deg']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m autopilot.evaluate", description=__doc__)
    ap.add_argument("--courses", nargs="+", default=RACE_COURSES)
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 per course")
    ap.add_argument("--airframe", default="racer5")
    ap.add_argument("--nav", type=int, default=0, help="NAV_RACER value (0 waypoint racer)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="parameter override for every run (repeatable)")
    ap.add_argument("--json", default=None, help="write every run and the summary here")
    ap.add_argument("--markdown", action="store_true", help="print the summary as markdown")
    args = ap.parse_args(argv)
    from autopilot.params import ParamError, parse_assignments
    try:
        overrides = parse_assignments(args.param)
    except ParamError as e:
        ap.error(str(e))
    jobs = [(c, s) for c in args.courses for s in range(args.seeds)]
    rows = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futs = {pool.submit(run_one, c, s, args.airframe, args.nav, overrides): (c, s) for c, s in jobs}
        for i, fut in enumerate(as_completed(futs), 1):
            row = fut.result()
            rows.append(row)
            mark = "ok " if row["completed"] and not row["collisions"] else "FAIL"
            print(f"[{i:3d}/{len(jobs)}] {mark} {row['course']:<14} seed {row['seed']:<3} "
                  f"gates {row['gates_passed']}/{row['gates_total']} "
                  f"collisions {row['collisions']} race "
                  f"{row['race_time_s'] if row['race_time_s'] is None else round(row['race_time_s'], 2)} s",
                  flush=True)
    rows.sort(key=lambda r: (args.courses.index(r["course"]), r["seed"]))
    summary = summarize(rows)
    print()
    print(markdown_table(summary))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"airframe": args.airframe, "navigator": args.nav, "params": overrides,
                       "summary": summary,
                       "runs": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
