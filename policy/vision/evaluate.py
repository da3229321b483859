"""Seeded races of the vision racer in process, with its perception figures (seed 000 Tables
1-2, seed 001 Tables IV-V).

    .venv/bin/python -m policy.vision.evaluate [--course godrones] [--seeds 10]
        [--param NAME=VALUE ...] [--eta 0.3 0.5 0.7 0.9] [--json F] [--markdown]

One process, races one after another (seeds 0..N-1; the simulator's sensor noise, wind and
gusts differ, the gate map's noise is the course's own). Per race: the referee's verdict
(finished: reached the finish line; completed: finished with no gate missed), gates missed,
collisions; the navigator's lag (sim time from a frame to the command made from it, seed
000's "lag") and its perception throughput (frames per wall-clock second of detection,
association, mask, grid and f). ``--eta`` repeats the whole set for each VIS_ETA value.
With ``VIS_LEARN=1`` the races learn one after another from the per-course file.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys


def race(course: str, seed: int, overrides: dict[str, float], airframe: str = "racer5") -> dict:
    import torch

    from autopilot.control.airframes import airframe_params
    from autopilot.params import ParamStore
    from autopilot.runner import fly_race
    from missions.course import load_course
    from sitl.airframe import load_airframe
    torch.set_num_threads(1)
    params = ParamStore(airframe_params(airframe))
    params.set("NAV_RACER", 3)
    for k, v in overrides.items():
        params.set(k, v)
    seen: dict = {}

    def hook(r) -> bool:
        a = r.autopilot.racers.active
        if a is not None and getattr(a, "nav_id", None) == 3:
            seen["nav"] = a
        return False

    out = fly_race(load_course(course), load_airframe(airframe), seed=seed, params=params,
                   runner_hook=hook)
    r = out.result
    st = seen["nav"].stats if "nav" in seen else {}
    lag = st.get("lag_s", [])
    return {"seed": seed, "finished": bool(r["finished"]), "completed": bool(r["completed"]),
            "gates_passed": r["gates_passed"], "gates_missed": r["gates_missed"],
            "collisions": r["collisions"], "race_time_s": r["race_time_s"],
            "lag_ms": 1e3 * statistics.mean(lag) if lag else None,
            "fps": st["frames"] / st["compute_s"] if st.get("compute_s") else None,
            "frames": st.get("frames", 0), "fixes": st.get("fixes", 0),
            "commands": st.get("commands", 0), "centring": st.get("centring", 0),
            "fallback": st.get("fallback", 0),
            "loss_mean": statistics.mean(st["loss"]) if st.get("loss") else None,
            "wall_s": out.wall_time_s}


def summarize(rows: list[dict]) -> dict:
    f = [r for r in rows if r["lag_ms"] is not None]
    done = [r["race_time_s"] for r in rows if r["completed"]]
    return {"runs": len(rows), "finished": sum(r["finished"] for r in rows),
            "completed": sum(r["completed"] for r in rows),
            "missed_mean": statistics.mean(r["gates_missed"] for r in rows),
            "collisions_mean": statistics.mean(r["collisions"] for r in rows),
            "lag_ms": statistics.mean(r["lag_ms"] for r in f) if f else None,
            "fps": statistics.mean(r["fps"] for r in rows if r["fps"]) if rows else None,
            "race_mean_s": statistics.mean(done) if done else None}


def table_detector(label: str, s: dict) -> str:
    """Seed 000 Tables 1-2's layout (one row)."""
    return (f"| {label} | {s['fps']:.0f} | {s['completed']}/{s['runs'] - s['completed']} | "
            f"{s['finished']}/{s['runs']} | {s['missed_mean']:.1f} | "
            f"{s['collisions_mean']:.1f} | {s['lag_ms']:.0f} |")


def table_eta(eta: float, s: dict) -> str:
    """Seed 001 Tables IV-V's layout (one row)."""
    return (f"| eta={eta} | {s['completed']}/{s['runs'] - s['completed']} | "
            f"{s['finished']}/{s['runs']} | {s['missed_mean']:.1f} | "
            f"{s['collisions_mean']:.1f} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m policy.vision.evaluate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--course", default="godrones")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--eta", type=float, nargs="+", default=None)
    ap.add_argument("--label", default=None,
                    help="the table's detector name (default: from VIS_DETECTOR)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    from autopilot.params import ParamError, parse_assignments
    try:
        overrides = parse_assignments(a.param)
    except ParamError as e:
        print(f"evaluate: {e}", file=sys.stderr)
        return 2
    import autopilot.navigator  # noqa: F401  (declares the racers' parameters)
    from autopilot.params import declarations
    unknown = sorted(set(overrides) - set(declarations()))
    if unknown:
        print(f"evaluate: unknown parameter(s) {', '.join(unknown)}", file=sys.stderr)
        return 2
    sets = [(None, overrides)] if a.eta is None else \
        [(e, {**overrides, "VIS_ETA": e}) for e in a.eta]
    report = []
    for eta, ov in sets:
        rows = []
        for seed in range(a.first_seed, a.first_seed + a.seeds):
            row = race(a.course, seed, ov)
            rows.append(row)
            verdict = "completed" if row["completed"] else \
                "finished" if row["finished"] else "FAIL"
            print(f"{'' if eta is None else f'eta {eta} '}seed {seed}: {verdict}"
                  f" passed {row['gates_passed']} missed {row['gates_missed']} collisions "
                  f"{row['collisions']} time {row['race_time_s']} lag {row['lag_ms']} ms "
                  f"fps {row['fps']:.0f} wall {row['wall_s']:.0f} s", flush=True)
        report.append({"eta": eta, "params": ov, "summary": summarize(rows), "runs": rows})
    print()
    if a.eta is None:
        print("| detector | FPS | complete/non-complete | reached goal | missing | collision | "
              "lag (ms) |\n|---|---|---|---|---|---|---|")
        label = a.label or ("CNN (GateNet)" if int(overrides.get("VIS_DETECTOR", 0)) == 1
                            else "classical (HSV)")
        print(table_detector(label, report[0]["summary"]))
    else:
        print("| | complete/non-complete | reached goal | avg gates missed | avg collisions |"
              "\n|---|---|---|---|---|")
        for r in report:
            print(table_eta(r["eta"], r["summary"]))
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"course": a.course, "sets": report}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
