"""Top views of the test protocol's flights (seed 004's Figure 19)::

    python -m policy.track11.plots CHECKPOINT [--track test] --out FILE.png
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from missions.course import load_course
from policy.track11.cli import TRACKS
from policy.track11.common import load_policy
from policy.track11.evaluate import run_tests


def plot_protocol(checkpoint: Path, track: str, out: Path) -> dict:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    pol = load_policy(checkpoint)
    course = load_course(TRACKS[track])
    res = run_tests(pol.act, course, pol.config, record=True)
    tr = res["track_ned_m"]  # (steps, tests, 3)
    fig, ax = plt.subplots(figsize=(6, 6))
    for g, gate in enumerate(course.gates):
        yaw = np.radians(gate.yaw_deg)
        right = np.array([-np.sin(yaw), np.cos(yaw)]) * (gate.width_m / 2 + gate.thickness_m)
        c = np.array([gate.north_m, gate.east_m])
        ax.plot([c[1] - right[1], c[1] + right[1]], [c[0] - right[0], c[0] + right[0]],
                color="orange", lw=3)
        ax.annotate(str(g), (gate.east_m, gate.north_m), textcoords="offset points",
                    xytext=(4, 4), fontsize=8)
    colours = {"circuit": "tab:green", "collision": "tab:red", "untraversed": "tab:blue"}
    for i, t in enumerate(res["per_test"]):
        path = tr[:, i]
        keep = np.r_[True, np.any(np.diff(path, axis=0) != 0, axis=1)]
        ax.plot(path[keep, 1], path[keep, 0], color=colours[t["outcome"]], lw=0.8, alpha=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("east, m")
    ax.set_ylabel("north, m")
    ax.set_title(f"{course.name}: {pol.algo.upper()} + {pol.meta['task']['reward'].upper()} + "
                 f"{pol.meta['task']['state'].upper()}, {res['traversal']}/121 traversed\n"
                 "green circuit, red collision, blue untraversed", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m policy.track11.plots")
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--track", choices=list(TRACKS), default="test")
    ap.add_argument("--out", type=Path, required=True)
    ns = ap.parse_args(argv)
    res = plot_protocol(ns.checkpoint, ns.track, ns.out)
    print(f"{ns.out}: {res['traversal']}/121 traversed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
