"""Run every benchmark in bench/ once with its defaults (``make bench``).

Results are printed; docs/benchmarks.md records them with the command of each.
"""
from __future__ import annotations

import sys

from bench import bench_camera, bench_jsbsim, bench_lockstep, bench_policy_env


def main() -> int:
    for mod in (bench_jsbsim, bench_lockstep, bench_camera, bench_policy_env):
        sys.argv = [mod.__name__]
        print(f"== {mod.__name__}", flush=True)
        mod.main()
    return 0


if __name__ == "__main__":
    sys.exit(main())
