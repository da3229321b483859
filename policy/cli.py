"""Command line of the policy package: ``mavrace train ...`` and ``mavrace eval ...``.

``main(argv)`` takes the words after ``mavrace`` (the ground-control CLI forwards them)::

    train ppo --course FILE [--time-budget-s S] [--seed N] [--save FILE] [...every Args field]
    eval ppo --course FILE [--checkpoint FILE] [--episodes 1000] [--json FILE]
    eval ppo --matrix --checkpoints A.pt B.pt --courses c1 c2 [--episodes N] [--json FILE]
    eval ppo --course FILE --sitl [--episodes 20] [--workers N] [--json FILE]
    sysid [--airframe racer5] [--seconds 120] [--out FILE]
    train track11 --algo dqn|a2c|ppo --reward rim|rcm|crm --state mstm|mttm [...]
    eval track11 --checkpoint FILE --track train|test|both [--json FILE]

Also runnable as ``python -m policy.cli ...``. Errors in the input print one line and exit
with status 2; no traceback.
"""
from __future__ import annotations

import argparse
import ast
import inspect
import json
import shutil
import sys
from dataclasses import fields
from pathlib import Path

from missions.course import CourseError, load_course
from policy.checkpoint import CheckpointError, load_checkpoint
from policy.env.geometry import GeometryError
from policy.env.params import ParamsError
from policy.env.spec import SpecError

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


class UsageError(ValueError):
    """A command-line argument is invalid."""


USER_ERRORS = (CourseError, ParamsError, CheckpointError, SpecError, GeometryError,
               UsageError, OSError)


def _field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass (CleanRL's convention)."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    docs = {}
    for a, b in zip(body, body[1:]):
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and \
                isinstance(getattr(b, "value", None), ast.Constant):
            docs[a.target.id] = " ".join(str(b.value.value).split())
    return docs


def _bool(text: str) -> bool:
    t = text.lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _train_parser() -> argparse.ArgumentParser:
    from policy.ppo import Args
    ap = argparse.ArgumentParser(prog="mavrace train ppo",
                                 description="Train a PPO racing policy (policy/ppo.py).")
    docs = _field_docs(Args)
    for f in fields(Args):
        kind = {"int": int, "float": float, "bool": _bool, "str": str}[f.type]
        ap.add_argument("--" + f.name.replace("_", "-"), dest=f.name, type=kind,
                        default=f.default, metavar=f.type.upper(),
                        help=f"{docs.get(f.name, '')} (default: {f.default})")
    ap.add_argument("--save", type=Path, default=None,
                    help="copy the best checkpoint here (e.g. policy/weights/COURSE.pt)")
    return ap


class _Progress:
    """A one-line progress bar on stderr (a new line per evaluation when not a terminal)."""

    def __init__(self, stream=sys.stderr):
        self.stream, self.tty = stream, stream.isatty()
        self.last_line = ""

    def __call__(self, row: dict) -> None:
        frac = row["fraction"]
        bar = "#" * int(frac * 30)
        ev = row.get("eval_completion")
        tail = (f" eval completion {ev:.2f}, race {row['eval_race_time_s']:.2f} s"
                if ev is not None and row.get("eval_race_time_s") is not None else
                (f" eval completion {ev:.2f}" if ev is not None else ""))
        tc = row.get("train_completion")
        line = (f"[{bar:<30}] {frac * 100:5.1f}% {row['global_step'] / 1e6:7.2f}M steps "
                f"{row['sps']:>7,} steps/s {row['wall_s']:7.1f} s"
                + (f" | start completion {tc:.2f}" if tc is not None else "") + tail)
        if self.tty:
            self.stream.write("\r" + line[:160].ljust(len(self.last_line)))
            self.last_line = line[:160]
        elif ev is not None:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


def train_ppo(argv: list[str]) -> int:
    from policy.ppo import Args, train
    ns = _train_parser().parse_args(argv)
    save = ns.__dict__.pop("save")
    args = Args(**vars(ns))
    load_course(args.course)  # fail early on a bad course
    progress = _Progress()
    try:
        result = train(args, on_progress=progress)
    finally:
        progress.close()
    best = result.best_eval
    print(f"trained {args.course} for {result.global_step:,} steps in {result.wall_s:.0f} s; "
          f"run folder {result.run_dir}")
    if best:
        rt = best.get("mean_race_time_s")
        print(f"best evaluation ({best['episodes']} races): completion "
              f"{best['completion_rate']:.3f}, gates {best['mean_gates_passed']:.2f}, race time "
              + (f"{rt:.2f} s" if rt is not None else "-"))
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(result.best_checkpoint, save)
        print(f"saved {save}")
    return 0


def _eval_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mavrace eval ppo",
                                 description="Evaluate PPO racing policies in the vectorized "
                                             "environment (seed 002's measures).")
    ap.add_argument("--course", help="course name or file to race on")
    ap.add_argument("--checkpoint", type=Path, default=None,
                    help="policy checkpoint (default policy/weights/COURSE.pt)")
    ap.add_argument("--episodes", type=int, default=1000, help="races (default 1000)")
    ap.add_argument("--seed", type=int, default=12345, help="evaluation seed")
    ap.add_argument("--stochastic", action="store_true", help="sample actions (default: mean)")
    ap.add_argument("--no-randomize", action="store_true",
                    help="fly the identified dynamics exactly (no domain randomization)")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    ap.add_argument("--plot", type=Path, default=None,
                    help="write a top view of five races (PNG) here")
    ap.add_argument("--matrix", action="store_true",
                    help="generalization matrix: every --checkpoints on every --courses")
    ap.add_argument("--checkpoints", nargs="+", type=Path, default=[])
    ap.add_argument("--courses", nargs="+", default=[])
    ap.add_argument("--sitl", action="store_true",
                    help="race through the real autopilot and JSBSim SITL instead (in process, "
                         "seeds 0 .. episodes-1; use --episodes 20)")
    ap.add_argument("--workers", type=int, default=1,
                    help="--sitl: races flown at the same time (process pool)")
    return ap


def eval_ppo_sitl(ns) -> dict:
    """``--sitl``: the PPO racer in the autopilot, the policy's course, judged by the referee."""
    from policy import sitl_races
    if ns.matrix:
        raise UsageError("--sitl flies the autopilot's PPO racer, which picks the policy "
                         "trained on the race's gates: no --matrix")
    if not ns.course:
        raise UsageError("--course is required")
    course = load_course(ns.course)
    if ns.checkpoint is not None:
        load_checkpoint(ns.checkpoint)  # a clear error before any race
    print(f"{course.name}: {ns.episodes} races through the autopilot and SITL "
          f"({ns.workers} at a time)...", file=sys.stderr)
    rows = sitl_races.run([str(ns.course)], ns.episodes, max(1, ns.workers), ns.checkpoint)
    out = sitl_races.summarize(rows)
    out["mode"] = "sitl"
    print(sitl_races.table([out]))
    return out


def _evaluate_one(checkpoint: Path, course_name: str, ns) -> dict:
    from policy.evaluate import evaluate
    pol = load_checkpoint(checkpoint)
    course = load_course(course_name)
    res = evaluate(lambda o: pol.act(o, deterministic=not ns.stochastic), course, pol.params,
                   pol.config, episodes=ns.episodes, seed=ns.seed,
                   randomize=not ns.no_randomize)
    res["checkpoint"] = str(checkpoint)
    res["trained_on"] = pol.meta["course"]["name"]
    return res


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def eval_ppo(argv: list[str]) -> int:
    ns = _eval_parser().parse_args(argv)
    if ns.episodes < 1:
        raise UsageError("--episodes must be at least 1")
    if ns.sitl:
        out = eval_ppo_sitl(ns)
    elif ns.matrix:
        if not ns.checkpoints or not ns.courses:
            raise UsageError("--matrix needs --checkpoints and --courses")
        results = [_evaluate_one(c, name, ns) for c in ns.checkpoints for name in ns.courses]
        print("| trained on \\ raced on | " + " | ".join(ns.courses) + " |")
        print("|---|" + "---|" * len(ns.courses))
        for i, c in enumerate(ns.checkpoints):
            cells = results[i * len(ns.courses):(i + 1) * len(ns.courses)]
            print(f"| {cells[0]['trained_on']} | " + " | ".join(
                f"{r['completion_rate'] * 100:.1f}% ({r['mean_gates_passed']:.2f} gates, "
                f"{_fmt(r['mean_race_time_s'], '.2f')} s)" for r in cells) + " |")
        out = {"matrix": results}
    else:
        if not ns.course:
            raise UsageError("--course is required")
        ckpt = ns.checkpoint or WEIGHTS_DIR / f"{load_course(ns.course).name}.pt"
        r = _evaluate_one(ckpt, ns.course, ns)
        print(f"{r['course']}: {r['episodes']} races with {ckpt} (trained on {r['trained_on']})")
        print(f"  completion {r['completion_rate'] * 100:.1f}%, gates passed "
              f"{r['mean_gates_passed']:.2f}, reward {r['mean_reward']:.1f} +- "
              f"{r['std_reward']:.1f}")
        print(f"  race time {_fmt(r['mean_race_time_s'], '.3f')} +- "
              f"{_fmt(r['std_race_time_s'], '.3f')} s (best {_fmt(r['best_race_time_s'], '.3f')}"
              f" s), trajectory {_fmt(r['mean_trajectory_steps'], '.0f')} steps, "
              f"{_fmt(r['mean_trajectory_length_m'], '.1f')} m")
        print(f"  crashed {r['crashed']}, missed a gate {r['missed_gate']}, left the map "
              f"{r['left_map']}, timed out {r['timeouts']}")
        out = r
        if ns.plot is not None:
            from policy.evaluate import plot_tracks, record_tracks
            pol = load_checkpoint(ckpt)
            course = load_course(ns.course)
            tracks = record_tracks(lambda o: pol.act(o, not ns.stochastic), course,
                                   pol.params, pol.config)
            ns.plot.parent.mkdir(parents=True, exist_ok=True)
            plot_tracks(tracks, course, ns.plot, f"{course.name}: policy trained on "
                                                 f"{r['trained_on']}, 5 races")
    if ns.json is not None:
        ns.json.parent.mkdir(parents=True, exist_ok=True)
        ns.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


USAGE = ("usage: mavrace train ppo --course FILE [...] | mavrace eval ppo --course FILE [...] | "
         "mavrace train|eval dqn --scenario 0|1|2 [...] | sysid [...] | "
         "mavrace train detector --data DIR [...] | mavrace train rescorer [--weights F] | "
         "mavrace train|eval track11 --algo dqn|a2c|ppo [...]")


def _dqn_errors() -> tuple:
    from policy.neighborhood.agent import CheckpointError as DqnCheckpointError
    from policy.neighborhood.train import UsageError as DqnUsageError
    return (DqnCheckpointError, DqnUsageError)


def _track11_errors() -> tuple:
    from policy.track11.cli import Track11UsageError
    from policy.track11.common import Track11CheckpointError
    from policy.track11.env import EnvError
    from policy.track11.rewards import RewardError
    from policy.track11.state import StateError
    return (Track11UsageError, Track11CheckpointError, EnvError, RewardError, StateError)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["train"] and argv[1:2] == ["sysid"]:
        argv = argv[1:]
    try:
        if argv[:2] == ["train", "ppo"]:
            return train_ppo(argv[2:])
        if argv[:2] == ["eval", "ppo"]:
            return eval_ppo(argv[2:])
        if argv[:2] == ["train", "dqn"]:
            from policy.neighborhood.train import train_main
            return train_main(argv[2:])
        if argv[:2] == ["eval", "dqn"]:
            from policy.neighborhood.train import eval_main
            return eval_main(argv[2:])
        if argv[:1] == ["sysid"]:
            from policy import sysid
            return sysid.main(argv[1:])
        if argv[:2] == ["train", "detector"]:  # the CNN gate detector (policy/detector/)
            from policy.detector.train import main as train_detector
            return train_detector(argv[2:])
        if argv[:2] == ["train", "rescorer"]:  # the detector's box rescorer (same folder)
            from policy.detector.rescore import main as train_rescorer
            return train_rescorer(argv[2:])
        if argv[:2] in (["train", "track11"], ["eval", "track11"]):  # seed 004 (track11/)
            from policy.track11.cli import eval_cmd, train_cmd
            return (train_cmd if argv[0] == "train" else eval_cmd)(argv[2:])
    except USER_ERRORS + _dqn_errors() + _track11_errors() as e:
        print(f"mavrace {' '.join(argv[:2])}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    print(USAGE, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
