"""The race result: a table for the terminal and a JSON report. Pure: strings and dicts."""
from __future__ import annotations

import json
import math
from pathlib import Path

from gcs.race import RaceOutcome, Sample


def _speed_stats(out: RaceOutcome) -> tuple[float | None, float | None, str]:
    """(mean, max, source): the referee's when it gave them, else the telemetry estimate
    over the airborne samples."""
    v = out.verdict
    if v.max_speed_mps is not None:
        return v.mean_speed_mps, v.max_speed_mps, "referee (ground truth)"
    air = [s for s in out.samples if s.down_m < -0.3]
    if len(air) < 2:
        return None, None, "none"
    total, acc = 0.0, 0.0
    for a, b in zip(air, air[1:]):
        dt = b.time_s - a.time_s
        if 0 < dt < 2.0:
            total += dt
            acc += 0.5 * (a.speed_mps + b.speed_mps) * dt
    mean = acc / total if total > 0 else None
    return mean, max(s.speed_mps for s in air), "telemetry (estimate)"


def _average_speed(data: dict) -> str:
    """Over the race (lift-off to finish) when the referee gave it, and over the airborne
    time, which includes the flight after the finish."""
    race, air = data.get("race_mean_speed_mps"), data.get("mean_speed_mps")
    if race is None:
        return "-" if air is None else f"{air:.2f} m/s airborne"
    return f"{race:.2f} m/s over the race" + ("" if air is None else f", {air:.2f} airborne")


def report_dict(out: RaceOutcome, plot: Path | None = None) -> dict:
    v = out.verdict
    mean, peak, speed_src = _speed_stats(out)
    return {
        "course": out.course.name,
        "navigator": out.navigator,
        "nav_racer": out.nav_id,
        "completed": bool(v.completed),
        "finished": bool(v.finished),
        "gates_passed": v.gates_passed,
        "gates_total": v.gates_total,
        "gates_missed": v.gates_missed,
        "missed_gates": [list(x) for x in v.missed_gates],
        "collisions": v.collisions,
        "collision_list": list(v.collision_list),
        "lap_times_s": list(v.lap_times_s),
        "race_time_s": v.race_time_s,
        "mean_speed_mps": mean,
        "race_mean_speed_mps": v.extra.get("race_mean_speed_mps"),
        "max_speed_mps": peak,
        "speed_source": speed_src,
        "fence_exits": v.fence_exits,
        "verdict_source": "referee result" if v.source == "result" else "referee events",
        "referee_note": out.referee_note or None,
        "flight_ok": out.flight_ok,
        "flight_end": out.reason,
        "laps": out.course.laps,
        "seed": out.options.seed,
        "speed_factor": out.options.speed,
        "airframe": out.options.airframe,
        "sim_time_s": v.sim_time_s,
        "wall_time_s": round(out.wall_time_s, 2),
        "run_dir": str(out.run_dir) if out.run_dir is not None else None,
        "trajectory_source": ("SITL ground truth" if out.truth_csv is not None
                              else "telemetry estimate"),
        "plot": str(plot) if plot is not None else None,
    }


def write_report(path: Path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(data, indent=2, default=_json_default)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text + "\n")
    tmp.replace(path)


def _json_default(x):
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def result_table(data: dict) -> str:
    """The verdict as an aligned two-column table."""
    def f(x, unit=""):
        if x is None:
            return "-"
        if isinstance(x, bool):
            return "yes" if x else "no"
        if isinstance(x, float):
            return f"{x:.2f}{unit}"
        return f"{x}{unit}"
    laps = data["lap_times_s"]
    missed = ", ".join(f"gate {g} (lap {lap + 1})" for lap, g in data["missed_gates"])
    hits = ", ".join(f"{c.get('what')} at {c.get('time_s', 0):.1f} s"
                     for c in data["collision_list"]) if data["collision_list"] else ""
    rows = [
        ("course", f"{data['course']} ({data['laps']} lap(s), seed {data['seed']})"),
        ("navigator", f"{data['navigator']} (NAV_RACER {data['nav_racer']})"),
        ("completed", f(data["completed"])),
        ("gates passed", f"{data['gates_passed']} / {data['gates_total']}"),
        ("gates missed", f"{data['gates_missed']}" + (f": {missed}" if missed else "")),
        ("collisions", f"{data['collisions']}" + (f": {hits}" if hits else "")),
        ("lap times", ", ".join(f"{t:.2f} s" for t in laps) if laps else "-"),
        ("race time", f(data["race_time_s"], " s")),
        ("average speed", _average_speed(data)),
        ("max speed", f(data["max_speed_mps"], " m/s")),
    ]
    if data.get("fence_exits"):
        rows.append(("fence exits", str(data["fence_exits"])))
    rows.append(("flight", data["flight_end"]))
    width = max(len(k) for k, _ in rows)
    bar = "-" * (width + 2 + max(len(v) for _, v in rows))
    lines = ["referee verdict", bar] + [f"{k:<{width}}  {v}" for k, v in rows] + [bar]
    note = []
    if data["speed_source"] != "referee (ground truth)":
        note.append(f"speeds: {data['speed_source']}")
    if data.get("referee_note"):
        note.append(data["referee_note"])
    return "\n".join(lines + note)


def samples_to_rows(samples: list[Sample]) -> list[tuple[float, float, float, float, float]]:
    return [(s.time_s, s.north_m, s.east_m, s.down_m, s.speed_mps) for s in samples]
