"""The whole seed 004 comparison on track11: train every (algorithm, reward, state) run in
:data:`RUNS` one after another (skipping those whose weights exist, unless ``--retrain``),
fly the test protocol on both tracks and write the tables in the layout of seed 004's
Tables 4 and 6-10, beside the paper's numbers::

    python -m policy.track11.compare [--only ppo:crm:mstm ...] [--retrain] \
        [--out docs/track11_results.md] [--total-timesteps 150000]

Weights go to ``policy/weights/track11/track11_ALGO_REWARD_STATE.pt`` and each run's results to
``policy/weights/track11/ALGO_REWARD_STATE.json``. One process, one torch thread.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from policy.track11.cli import TRACKS, evaluate_both, train_cmd
from policy.track11.common import load_policy

WEIGHTS = Path(__file__).resolve().parent.parent / "weights"
RESULTS = WEIGHTS / "track11"
# (algorithm, reward, state, augment). PPO + CRM first (the acceptance runs), then the
# reward comparison, then DQN's state runs; the mirror-augmented PPO runs are an addition.
RUNS = [("ppo", "crm", "mstm", "none"), ("ppo", "crm", "mttm", "none"),
        ("ppo", "crm", "mstm", "mirror"),
        ("ppo", "rim", "mstm", "none"), ("ppo", "rcm", "mstm", "none"),
        ("a2c", "rim", "mstm", "none"), ("a2c", "rcm", "mstm", "none"),
        ("a2c", "crm", "mstm", "none"), ("dqn", "rim", "mstm", "none"),
        ("dqn", "rcm", "mstm", "none"), ("dqn", "crm", "mstm", "none"),
        ("dqn", "crm", "mttm", "none")]
# Seed 004's test results: (traversals, rate %, collisions, untraversed, circuits).
PAPER = {
    ("rim", "image"): {"dqn": (17, 14.0, 4, 7, 0), "a2c": (17, 14.0, 9, 2, 0),
                       "ppo": (26, 21.4, 4, 7, 0)},
    ("rcm", "image"): {"dqn": (19, 15.7, 3, 8, 0), "a2c": (0, 0.0, 0, 11, 0),
                       "ppo": (33, 27.3, 2, 9, 0)},
    ("crm", "image"): {"dqn": (48, 39.7, 1, 9, 1), "a2c": (0, 0.0, 0, 11, 0),
                       "ppo": (86, 71.1, 3, 3, 5)},
    ("crm", "mstm"): {"dqn": (27, 22.3, 3, 8, 0), "ppo": (47, 38.8, 1, 9, 1)},
    ("crm", "mttm"): {"dqn": (10, 8.2, 3, 8, 0), "ppo": (63, 52.1, 6, 3, 2)},
}
PAPER_TABLE = {("rim", "image"): 4, ("rcm", "image"): 6, ("crm", "image"): 8,
               ("crm", "mstm"): 9, ("crm", "mttm"): 10}
ITEMS = ("Target traversal number (rate)", "Target collision number",
         "Target untraversed number", "Target circuit number")


def run_name(algo: str, reward: str, state: str, augment: str = "none") -> str:
    return f"{algo}_{reward}_{state}" + ("" if augment == "none" else f"_{augment}")


def weights_path(algo: str, reward: str, state: str, augment: str = "none") -> Path:
    return RESULTS / f"track11_{run_name(algo, reward, state, augment)}.pt"


def ensure_run(algo: str, reward: str, state: str, augment: str, retrain: bool,
               extra: list[str]) -> dict:
    """Train (unless the weights exist) and evaluate one run; returns its results."""
    w = weights_path(algo, reward, state, augment)
    out = RESULTS / f"{run_name(algo, reward, state, augment)}.json"
    if retrain or not w.exists():
        code = train_cmd(["--algo", algo, "--reward", reward, "--state", state,
                          "--augment", augment, "--save", str(w), "--json", str(out),
                          *extra])
        if code:
            raise SystemExit(code)
    pol = load_policy(w)
    res = evaluate_both(pol)
    data = {"algo": algo, "reward": reward, "state": state, "augment": augment,
            "checkpoint": str(w),
            "training": pol.meta["train"], **res}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=2) + "\n")
    return data


def _cells(res: dict) -> list[str]:
    return [f"{res['traversal']} ({res['traversal_rate'] * 100:.1f}%)", str(res["collision"]),
            str(res["untraversed"]), str(res["circuit"])]


def _paper_cells(p: tuple) -> list[str]:
    return [f"{p[0]} ({p[1]:.1f}%)", str(p[2]), str(p[3]), str(p[4])]


def table(reward: str, state: str, runs: dict, track: str) -> str:
    """One result table: our algorithms on ``track`` and the paper's matching test table."""
    algos = [(a, g) for a in ("dqn", "a2c", "ppo") for g in ("none", "mirror")
             if (a, reward, state, g) in runs]
    key = (reward, state) if (reward, state) in PAPER else (reward, "image")
    paper = PAPER.get(key, {}) if track == "test" else {}  # the paper reports test results
    p_algos = [a for a in ("dqn", "a2c", "ppo") if a in paper]
    head = ["Items"] + [f"{a.upper()} (ours{'' if g == 'none' else ', ' + g})"
                        for a, g in algos] + \
        [f"{a.upper()} (paper T{PAPER_TABLE[key]})" for a in p_algos]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    cols = [_cells(runs[(a, reward, state, g)][track]) for a, g in algos] + \
        [_paper_cells(paper[a]) for a in p_algos]
    for i, item in enumerate(ITEMS):
        lines.append("| " + " | ".join([item] + [c[i] for c in cols]) + " |")
    return "\n".join(lines)


def markdown(runs: dict) -> str:
    parts = []
    pairs = sorted({(r, s) for (_, r, s, _) in runs}, key=lambda rs: (rs[1], rs[0]))
    for reward, state in pairs:
        key = (reward, state) if (reward, state) in PAPER else (reward, "image")
        for track in TRACKS:
            note = ("" if key[1] == state or track == "train" else
                    f" (the paper's Table {PAPER_TABLE[key]} used the raw camera image; "
                    f"ours the {state.upper()} image)")
            parts.append(f"**{reward.upper()} + {state.upper()}, {TRACKS[track]}**{note}\n\n"
                         + table(reward, state, runs, track))
    return "\n\n".join(parts) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m policy.track11.compare")
    ap.add_argument("--only", nargs="*", default=None,
                    help="runs ALGO:REWARD:STATE[:AUGMENT]")
    ap.add_argument("--retrain", action="store_true")
    ap.add_argument("--out", type=Path, default=RESULTS / "tables.md")
    ap.add_argument("--no-train", action="store_true",
                    help="tabulate only the runs whose weights exist")
    ns, extra = ap.parse_known_args(argv)
    todo = [tuple((x + ":none").split(":")[:4]) for x in ns.only] if ns.only else RUNS
    runs = {}
    for run in todo:
        if ns.no_train and not weights_path(*run).exists():
            continue
        print(f"== {run_name(*run)}", file=sys.stderr, flush=True)
        runs[run] = ensure_run(*run, retrain=ns.retrain, extra=extra)
    if ns.no_train or not ns.only:
        for run in RUNS:  # tabulate every run that exists
            if run not in runs and weights_path(*run).exists():
                runs[run] = ensure_run(*run, retrain=False, extra=extra)
    ns.out.parent.mkdir(parents=True, exist_ok=True)
    ns.out.write_text(markdown(runs))
    print(markdown(runs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
