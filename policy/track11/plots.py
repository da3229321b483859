"""Top views of the test protocol's flights (seed 004's Figure 19), and of random training
loops (``--augment loops``)::

    python -m policy.track11.plots CHECKPOINT [--track test] --out FILE.png
    python -m policy.track11.plots --loops 6 [--seed 1] --out FILE.png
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


def _draw_gates(ax, course, arrows: bool = False) -> None:
    """The gates as bars across their openings, numbered; with ``arrows`` each one's
    direction of passage and the legs between them too."""
    for g, gate in enumerate(course.gates):
        yaw = np.radians(gate.yaw_deg)
        right = np.array([-np.sin(yaw), np.cos(yaw)]) * (gate.width_m / 2 + gate.thickness_m)
        c = np.array([gate.north_m, gate.east_m])
        ax.plot([c[1] - right[1], c[1] + right[1]], [c[0] - right[0], c[0] + right[0]],
                color="orange", lw=3)
        if arrows:
            ax.annotate("", (c[1] + 1.2 * np.sin(yaw), c[0] + 1.2 * np.cos(yaw)),
                        (c[1], c[0]), arrowprops={"arrowstyle": "->", "color": "tab:red"})
        ax.annotate(str(g), (gate.east_m, gate.north_m), textcoords="offset points",
                    xytext=(4, 4), fontsize=8)
    if arrows:
        ne = np.array([(x.north_m, x.east_m) for x in course.gates + course.gates[:1]])
        ax.plot(ne[:, 1], ne[:, 0], color="grey", lw=0.6, ls=":")


def plot_loops(n: int, seed: int, out: Path) -> None:
    """track11-train, track11-test and ``n`` random loops drawn from track11-train."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from policy.track11.augment import random_loop
    train = load_course(TRACKS["train"])
    courses = [train, load_course(TRACKS["test"])] + [random_loop(train, 1000 * seed + k)
                                                       for k in range(1, n + 1)]
    cols = 4
    rows = -(-len(courses) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.4 * rows), squeeze=False)
    for ax, c in zip(axes.flat, courses):
        _draw_gates(ax, c, arrows=True)
        ax.set_aspect("equal")
        ax.set_title(c.name, fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(courses):]:
        ax.axis("off")
    fig.suptitle("top views (east right, north up); red arrows: direction of passage; "
                 "the test track is never trained on", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)


def plot_protocol(checkpoint: Path, track: str, out: Path) -> dict:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    pol = load_policy(checkpoint)
    course = load_course(TRACKS[track])
    res = run_tests(pol.act, course, pol.config, record=True)
    tr = res["track_ned_m"]  # (steps, tests, 3)
    fig, ax = plt.subplots(figsize=(6, 6))
    _draw_gates(ax, course)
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
    ap.add_argument("checkpoint", type=Path, nargs="?")
    ap.add_argument("--track", choices=list(TRACKS), default="test")
    ap.add_argument("--loops", type=int, default=0, help="draw this many random loops instead")
    ap.add_argument("--seed", type=int, default=1, help="the run seed whose loops are drawn")
    ap.add_argument("--out", type=Path, required=True)
    ns = ap.parse_args(argv)
    if ns.loops > 0:
        plot_loops(ns.loops, ns.seed, ns.out)
        print(f"{ns.out}: {ns.loops} random loops")
        return 0
    if ns.checkpoint is None:
        ap.error("give a CHECKPOINT, or --loops N")
    res = plot_protocol(ns.checkpoint, ns.track, ns.out)
    print(f"{ns.out}: {res['traversal']}/121 traversed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
