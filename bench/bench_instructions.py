"""The in-process flight's cost in machine instructions: a figure the host's speed does not move.

    .venv/bin/python -m bench.bench_instructions [--sim-seconds 30] [--tree DIR ...]

The real-time factors of :mod:`bench.bench_autopilot` move by 2x within an evening on the
shared machines, so a change of a few per cent cannot be seen in them. This benchmark counts
the instructions of the same circle8 flight (take-off, race, landing, the runner of
:mod:`autopilot.runner`) under valgrind's cachegrind without cache simulation: the flight is
seeded, so the count is the same on every run (to about 0.01 %), whatever else the machine
does. Two runs per tree, the flight and an empty one (imports and set-up only); their
difference is the flight. Needs ``valgrind`` on the PATH; about a minute per tree.

``--tree`` compares other checkouts (a ``git worktree`` of an older commit, say): each is
imported from its own directory with this interpreter; each tree's two runs go in
parallel, the trees one after the other. Instructions are not time (cache misses and branch prediction are not
counted), but for this interpreter-bound loop they follow it closely.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

FLIGHT = """
import sys
from autopilot.racing import RaceSequencer
from autopilot.runner import InProcessRunner
from missions.course import load_course
from sitl.airframe import load_airframe
T = float(sys.argv[1])
r = InProcessRunner(load_course("circle8"), load_airframe("racer5"))
seq = RaceSequencer(r.autopilot)
while r.time_s < T:
    r.step()
    seq.update(r.sim.time_us)
"""
CYCLE_HZ = 250.0


def count(tree: Path, sim_s: float) -> int:
    """Instructions of the flight script run for ``sim_s`` seconds in ``tree``."""
    cmd = ["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null",
           sys.executable, "-", str(sim_s)]
    # Idle worker threads of OpenBLAS and OpenMP spin, and their instructions vary from run to
    # run (0.4 %); with one thread each and a fixed hash seed the count repeats to 0.01 %.
    env = dict(os.environ, PYTHONHASHSEED="0", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    p = subprocess.run(cmd, input=FLIGHT, capture_output=True, text=True, cwd=tree, env=env)
    m = re.search(r"I\s+refs:\s+([\d,]+)", p.stderr)
    if p.returncode != 0 or m is None:
        raise RuntimeError(f"valgrind in {tree} failed (exit {p.returncode}): "
                           f"{p.stderr.strip()[-400:]}")
    return int(m.group(1).replace(",", ""))


def flight_instructions(tree: Path, sim_s: float) -> dict:
    with ThreadPoolExecutor(2) as pool:
        full, empty = pool.map(lambda s: count(tree, s), (sim_s, 0.0))
    flight = full - empty
    return {"tree": str(tree), "sim_s": sim_s, "setup": empty, "flight": flight,
            "per_sim_s": flight / sim_s, "per_cycle": flight / (sim_s * CYCLE_HZ)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-seconds", type=float, default=30.0)
    ap.add_argument("--tree", type=Path, action="append", default=[],
                    help="another checkout to measure (repeatable); this one is measured too")
    a = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        print("bench_instructions: valgrind is not installed here", file=sys.stderr)
        return 2
    here = Path(__file__).resolve().parents[1]
    rows = [flight_instructions(t.resolve(), a.sim_seconds) for t in [here, *a.tree]]
    base = rows[0]["flight"]
    print(f"circle8 in process, {a.sim_seconds:g} s of sim ({a.sim_seconds * CYCLE_HZ:,.0f} "
          f"cycles of the 250 Hz loop), instructions under cachegrind:")
    print("| tree | flight (G instr) | per 250 Hz cycle | vs this tree |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['tree']} | {r['flight'] / 1e9:.3f} | {r['per_cycle']:,.0f} | "
              f"{r['flight'] / base - 1:+.1%} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
