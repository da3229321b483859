"""Learning curves of several training runs on one figure (matplotlib, Agg).

    python -m policy.plots OUT.png RUN_DIR[=LABEL] RUN_DIR[=LABEL] ...

Each run folder's ``progress.csv`` (written by :func:`policy.ppo.train`) gives the
deterministic evaluations (completion rate, race time) against environment steps.
"""
from __future__ import annotations

import csv
import sys
from pathlib import Path


def read_progress(run_dir: Path) -> list[dict]:
    with open(Path(run_dir) / "progress.csv", newline="") as f:
        return list(csv.DictReader(f))


def compare_runs(runs: list[tuple[Path, str]], out: Path, title: str = "") -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for run_dir, label in runs:
        rows = [r for r in read_progress(run_dir) if r.get("eval_completion")]
        steps = [int(r["global_step"]) / 1e6 for r in rows]
        axes[0].plot(steps, [float(r["eval_completion"]) for r in rows], "o-", ms=3,
                     label=label)
        timed = [(s, float(r["eval_race_time_s"])) for s, r in zip(steps, rows)
                 if r.get("eval_race_time_s")]
        axes[1].plot([t[0] for t in timed], [t[1] for t in timed], "o-", ms=3, label=label)
    axes[0].set_ylabel("completion rate (200 races)")
    axes[0].set_ylim(-0.02, 1.02)
    axes[1].set_ylabel("race time of completed races (s)")
    for ax in axes:
        ax.set_xlabel("environment steps (millions)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    runs = []
    for item in argv[1:]:
        path, _, label = item.partition("=")
        runs.append((Path(path), label or Path(path).name))
    try:
        compare_runs(runs, Path(argv[0]))
    except (OSError, KeyError, ValueError) as e:
        print(f"policy.plots: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
