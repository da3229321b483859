"""``mavrace train track11`` and ``mavrace eval track11`` (forwarded by :mod:`policy.cli`)::

    train track11 --algo dqn|a2c|ppo --reward rim|rcm|crm --state mstm|mttm
                  [--save FILE] [--json FILE] [...every field of the algorithm's Args]
    eval track11 --checkpoint FILE [--track train|test] [--json FILE]

``train`` ends by flying seed 004's test protocol on both tracks with the kept weights
(the best on the training track) and prints the results. Errors raise the typed exceptions
that :func:`policy.cli.main` turns into one line and exit status 2.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from dataclasses import fields
from pathlib import Path

from missions.course import load_course
from policy.track11.common import ALGOS, load_policy, save_checkpoint
from policy.track11.evaluate import run_tests

TRACKS = {"train": "track11-train", "test": "track11-test"}


class Track11UsageError(ValueError):
    """A command-line argument is invalid."""


def _algo_module(algo: str):
    if algo == "ppo":
        from policy.track11 import ppo_discrete as m
    elif algo == "a2c":
        from policy.track11 import a2c as m
    elif algo == "dqn":
        from policy.track11 import dqn_task as m
    else:
        raise Track11UsageError(f"--algo must be one of {', '.join(ALGOS)}, not {algo!r}")
    return m


def _bool(text: str) -> bool:
    from policy.cli import _bool as parse_bool  # the policy commands' own spelling of true/false
    return parse_bool(text)


def _train_parser(args_cls) -> argparse.ArgumentParser:
    from policy.cli import _field_docs
    ap = argparse.ArgumentParser(prog="mavrace train track11",
                                 description="Train a seed 004 policy on track11.")
    ap.add_argument("--algo", required=True, choices=ALGOS)
    docs = {}
    for cls in reversed(args_cls.__mro__[:-1]):
        if "__dataclass_fields__" in cls.__dict__:
            docs.update(_field_docs(cls))
    for f in fields(args_cls):
        kind = {"int": int, "float": float, "bool": _bool, "str": str}[f.type]
        ap.add_argument("--" + f.name.replace("_", "-"), dest=f.name, type=kind,
                        default=f.default, metavar=f.type.upper(),
                        help=f"{docs.get(f.name, '')} (default: {f.default})")
    ap.add_argument("--save", type=Path, default=None, help="write the checkpoint here too")
    ap.add_argument("--json", type=Path, default=None, help="write the test results here")
    return ap


def evaluate_both(pol) -> dict:
    return {track: run_tests(lambda o: pol.act(o, True), load_course(course), pol.config)
            for track, course in TRACKS.items()}


def print_result(res: dict, label: str) -> None:
    print(f"  {label} ({res['course']}): traversed {res['traversal']} of "
          f"{res['traversal_total']} ({res['traversal_rate'] * 100:.1f}%), collisions "
          f"{res['collision']}, untraversed {res['untraversed']}, circuits {res['circuit']}")


def train_cmd(argv: list[str]) -> int:
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--algo", choices=ALGOS)
    known, _ = pre.parse_known_args(argv)
    if known.algo is None:
        _train_parser(_algo_module("ppo").Args).parse_args(argv)  # prints usage, exits 2
    mod = _algo_module(known.algo)
    ns = _train_parser(mod.Args).parse_args(argv)
    algo, save, out_json = ns.algo, ns.save, ns.json
    for k in ("algo", "save", "json"):
        delattr(ns, k)
    args = mod.Args(**vars(ns))
    from policy.track11.common import env_config
    env_config(args)  # fail early on a bad reward or state
    load_course(args.course)

    def progress(row: dict) -> None:
        best = row.get("best")
        sys.stderr.write(f"{row['global_step']:>8,} steps {row['wall_s']:6.0f} s | mean return "
                         f"{_fmt(row.get('mean_return'))} | best train-track traversals "
                         f"{best['traversal'] if best else '-'}\n")

    net, keeper, folder, steps, wall = mod.train(args, on_progress=progress)
    ckpt = folder / "best.pt"
    train_info = {"global_step": steps, "wall_s": round(wall, 1), "best": keeper.best}
    save_checkpoint(ckpt, algo, args, args, keeper.best_state or net.state_dict(), train_info)
    pol = load_policy(ckpt)
    results = evaluate_both(pol)
    print(f"trained {algo} + {args.reward} + {args.state} for {steps:,} steps in {wall:.0f} s; "
          f"run folder {folder}")
    for track, res in results.items():
        print_result(res, track)
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(ckpt, save)
        print(f"saved {save}")
    if out_json is not None:
        _write_json(out_json, {"algo": algo, "reward": args.reward, "state": args.state,
                               "checkpoint": str(save or ckpt), "training": train_info,
                               **{t: _strip(r) for t, r in results.items()}})
    return 0


def eval_cmd(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="mavrace eval track11",
                                 description="Fly seed 004's test protocol (11 tests of 11 "
                                             "gates) with a track11 checkpoint.")
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--track", choices=(*TRACKS, "both"), default="test")
    ap.add_argument("--json", type=Path, default=None)
    ns = ap.parse_args(argv)
    pol = load_policy(ns.checkpoint)
    tracks = list(TRACKS) if ns.track == "both" else [ns.track]
    task = pol.meta["task"]
    print(f"{ns.checkpoint}: {pol.algo} + {task['reward']} + {task['state']}")
    out = {"algo": pol.algo, "reward": task["reward"], "state": task["state"],
           "checkpoint": str(ns.checkpoint)}
    for t in tracks:
        res = run_tests(lambda o: pol.act(o, True), load_course(TRACKS[t]), pol.config)
        print_result(res, t)
        out[t] = _strip(res)
    if ns.json is not None:
        _write_json(ns.json, out)
    return 0


def _strip(res: dict) -> dict:
    return {k: v for k, v in res.items() if k != "track_ned_m"}


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")


def _fmt(x) -> str:
    return "-" if x is None else f"{x:8.2f}"

