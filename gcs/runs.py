"""Run directories: where ``mavrace up``, ``race`` and ``demo`` put the logs of what they start.

``runs/<YYYYmmdd-HHMMSS>-<course>[-<n>]/`` holds ``run.json`` (what ran), ``sitl/`` (the
SITL's ``truth.csv``, ``events.jsonl``, ``result.json``) and ``autopilot/`` (the flight log of
:mod:`autopilot.flightlog`: ``flight.csv``, ``events.csv``), plus a race's report and plot.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path


def new_run_dir(root: Path, label: str, now: float | None = None) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    base = Path(root) / f"{stamp}-{label}"
    path, n = base, 1
    while True:
        try:
            path.mkdir(parents=True, exist_ok=False)
            return path
        except FileExistsError:
            n += 1
            path = base.with_name(f"{base.name}-{n}")


def write_run_info(run_dir: Path, info: dict) -> None:
    path = Path(run_dir) / "run.json"
    old = {}
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except ValueError:
            old = {}
    path.write_text(json.dumps({**old, **info}, indent=2) + "\n")


@dataclass(frozen=True)
class FlightLogInfo:
    directory: Path  # the directory holding flight.csv
    run_dir: Path
    info: dict
    rows: int
    duration_s: float | None
    navigators: tuple[str, ...]
    modes: tuple[str, ...]
    mtime: float


def find_flight_logs(root: Path) -> list[FlightLogInfo]:
    """Every autopilot flight log (``flight.csv``) under ``root``, oldest first."""
    out = []
    for f in sorted(Path(root).rglob("flight.csv")):
        out.append(describe_flight_log(f.parent))
    return sorted(out, key=lambda x: x.mtime)


def describe_flight_log(directory: Path) -> FlightLogInfo:
    import csv
    directory = Path(directory)
    rows, last_t, navs, modes = 0, None, [], []
    with open(directory / "flight.csv", newline="") as fh:
        r = csv.DictReader(fh)
        for row in r:
            rows += 1
            last_t = row.get("time_s") or last_t
            nav, mode = row.get("navigator", ""), row.get("mode", "")
            if nav and nav not in navs:
                navs.append(nav)
            if mode and (not modes or modes[-1] != mode) and mode not in modes:
                modes.append(mode)
    run_dir = directory.parent if directory.name == "autopilot" else directory
    info = {}
    if (run_dir / "run.json").exists():
        try:
            info = json.loads((run_dir / "run.json").read_text())
        except ValueError:
            info = {}
    return FlightLogInfo(directory, run_dir, info, rows,
                         float(last_t) if last_t not in (None, "") else None, tuple(navs),
                         tuple(modes), (directory / "flight.csv").stat().st_mtime)
