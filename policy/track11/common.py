"""What the three algorithms share: the task settings every run records, the environment
they train in, the periodic test on the training track that keeps the best weights, and the
checkpoint format (``mavrace-track11/1``: a ``torch.save`` of a plain dict, loadable with
``weights_only=True``).

Model selection looks at the TRAINING courses only (the protocol of
:mod:`policy.track11.evaluate` flown on ``track11-train``, and on its mirror image when
augmented); the test track is never seen before the final evaluation.
"""
from __future__ import annotations

import csv
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from missions.course import load_course
from policy.checkpoint import course_meta, git_state
from policy.track11.env import N_ACTIONS, EnvConfig, EnvError, Track11Env
from policy.track11.evaluate import run_tests
from policy.track11.nets import ActorCritic, QNetwork
from policy.track11.rewards import RewardSpec
from policy.track11.state import StateSpec

FORMAT = "mavrace-track11/1"
ALGOS = ("dqn", "a2c", "ppo")


class Track11CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or not a track11 policy."""


@dataclass
class TaskArgs:
    """The settings of the task, shared by every algorithm's Args."""
    course: str = "track11-train"
    """course to train on"""
    reward: str = "crm"
    """seed 004's reward method: rim, rcm or crm"""
    state: str = "mstm"
    """state image: mstm (largest detection) or mttm (two largest)"""
    state_rank: str = "area"
    """what 'largest' means: 'area' (the paper's) or 'height' (ours: the box height, which
    an upright gate seen at an angle keeps)"""
    state_draw: str = "box"
    """what is drawn: 'box' (the paper's) or 'quad' (ours: the gate's four outer corners,
    whose taper shows which way the gate faces)"""
    airframe: str = "camquad"
    """airframe (collision radius, camera mount)"""
    augment: str = "none"
    """'none' (seed 004), 'mirror' (half the drones fly the mirrored course with jittered
    gate heights), 'jitter' (a fresh variant of the course, every gate moved, turned and
    raised at random, every rollout) or 'loops' (a fresh random loop of the course's gates
    every rollout; policy/track11/augment.py)"""
    height_jitter_m: float = 0.5
    """gate height jitter of the mirrored, jittered or random-loop courses, m"""
    spawn_yaw_deg: float = 0.0
    """training starts turned from the next gate by a uniform angle up to this, deg (ours;
    0: facing it, as the paper)"""
    spawn_approach_deg: float = 0.0
    """approach starts (ours; 0: none): a share of the training starts in front of the next
    gate, off its axis by up to this, deg, facing it"""
    spawn_approach_prob: float = 0.5
    """share of the training starts that are approach starts"""
    spawn_approach_max_m: float = 12.0
    """farthest an approach start lies from its gate, m"""
    spawn_approach_early: bool = False
    """approach starts from the first step, 3 m straight in front of the gate at first (ours,
    against the hover trap); otherwise they begin with the turned starts' curriculum"""
    seed: int = 1
    """seed of torch, numpy and the environments (Table 1: 1)"""
    total_timesteps: int = 150_000
    """environment steps (Table 1: 150,000)"""
    time_budget_s: float = 0.0
    """stop after this much wall-clock time (0: no limit)"""
    threads: int = 1
    """torch intra-op threads"""
    eval_every_steps: int = 10_000
    """environment steps between tests on the training track (best weights kept)"""
    out_dir: str = "runs/track11"
    """where run folders go"""


def env_config(a: TaskArgs) -> EnvConfig:
    return EnvConfig(airframe=a.airframe, reward=RewardSpec(method=a.reward),
                     state=StateSpec(method=a.state, rank=a.state_rank, draw=a.state_draw),
                     spawn_yaw_deg=a.spawn_yaw_deg,
                     spawn_approach_deg=a.spawn_approach_deg,
                     spawn_approach_prob=a.spawn_approach_prob,
                     spawn_approach_max_m=a.spawn_approach_max_m,
                     spawn_approach_early=a.spawn_approach_early)


def training_courses(a: TaskArgs) -> list:
    """The courses trained on (and used for model selection)."""
    course = load_course(a.course)
    if a.augment == "none":
        return [course]
    from policy.track11.augment import jitter_courses, loop_courses, mirrored
    if a.augment == "jitter":
        return jitter_courses(course, a.height_jitter_m, a.seed)
    if a.augment == "loops":
        return loop_courses(course, a.height_jitter_m, a.seed)
    if a.augment != "mirror":
        raise EnvError(f"unknown augment {a.augment!r} (expected none, mirror, jitter or "
                       "loops)")
    return [course, mirrored(course, a.height_jitter_m, a.seed)]


def make_env(a: TaskArgs, num_envs: int):
    """The training environment (a :class:`MultiCourseEnv` when augmented)."""
    courses = training_courses(a)
    if a.augment in ("jitter", "loops"):
        from policy.track11.augment import JitteredCourseEnv
        return JitteredCourseEnv(courses[0], env_config(a), num_envs, seed=a.seed,
                                 height_jitter_m=a.height_jitter_m, variant=a.augment)
    if len(courses) == 1:
        return Track11Env(courses[0], env_config(a), num_envs, seed=a.seed)
    from policy.track11.augment import MultiCourseEnv
    return MultiCourseEnv(courses, env_config(a), num_envs, seed=a.seed)


def make_network(algo: str, shape: tuple[int, int, int]) -> nn.Module:
    return QNetwork(shape, N_ACTIONS) if algo == "dqn" else ActorCritic(shape, N_ACTIONS)


def run_dir(a: TaskArgs, algo: str) -> Path:
    aug = "" if a.augment == "none" else f"_{a.augment}"
    aug += "" if a.state_rank == "area" else f"_{a.state_rank}"
    aug += "" if a.state_draw == "box" else f"_{a.state_draw}"
    d = Path(a.out_dir) / f"{algo}_{a.reward}_{a.state}{aug}__{a.seed}__{int(time.time())}"
    d.mkdir(parents=True, exist_ok=True)
    return d


class BestKeeper:
    """Tests the policy on the training course every ``every`` steps; keeps the best state
    (most traversals, then circuits; with approach starts, the traversals of the approach
    tests are added) and logs the learning curve to ``progress.csv``."""

    def __init__(self, a: TaskArgs, net: nn.Module, folder: Path):
        self.a, self.net, self.folder = a, net, folder
        self.courses = training_courses(a)
        self.config = env_config(a)
        self.next_at = a.eval_every_steps
        self.best: dict | None = None
        self.best_state: dict | None = None
        self._best_key: tuple = ()
        self.rows: list[dict] = []
        self.t0 = time.perf_counter()

    def maybe(self, step: int, extra: dict[str, Any], force: bool = False) -> None:
        if not force and step < self.next_at:
            return
        self.next_at = step + self.a.eval_every_steps
        self.net.eval()
        act = lambda o: self.net.act(o, True)  # noqa: E731
        runs = [run_tests(act, c, self.config) for c in self.courses]
        # trained with approach starts: the approach tests of the training courses count too
        approach = [run_tests(act, c, self.config, approach=True) for c in self.courses] \
            if self.config.spawn_approach_deg > 0 else []
        self.net.train()
        res = {k: sum(r[k] for r in runs) for k in ("traversal", "collision", "untraversed",
                                                     "circuit", "traversal_total")}
        res["traversal_rate"] = res["traversal"] / res["traversal_total"]
        res["approach_traversal"] = sum(r["traversal"] for r in approach)
        key = (res["traversal"] + res["approach_traversal"], res["circuit"])
        if self.best is None or key > self._best_key:
            self.best = {k: res[k] for k in ("traversal", "traversal_rate", "collision",
                                             "untraversed", "circuit")} | {"step": step}
            if approach:
                self.best["approach_traversal"] = res["approach_traversal"]
            self._best_key = key
            self.best_state = {k: v.detach().clone() for k, v in self.net.state_dict().items()}
        row = {"global_step": step, "wall_s": round(time.perf_counter() - self.t0, 1),
               "train_traversal": res["traversal"], "train_circuits": res["circuit"], **extra}
        if approach:
            row["approach_traversal"] = res["approach_traversal"]
        self.rows.append(row)
        with open(self.folder / "progress.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, list({k: 0 for r in self.rows for k in r}))
            w.writeheader()
            w.writerows(self.rows)


def save_checkpoint(path: Path, algo: str, a: TaskArgs, args: Any, state_dict: dict,
                    train: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": FORMAT, "algo": algo, "state_dict": state_dict,
                "task": asdict(a) if isinstance(a, TaskArgs) else dict(a),
                "args": asdict(args), "course": course_meta(load_course(a.course)),
                "git": git_state(), "train": train}, path)


@dataclass(frozen=True)
class LoadedPolicy:
    algo: str
    net: nn.Module
    config: EnvConfig
    meta: dict

    def act(self, obs, deterministic: bool = True):
        return self.net.act(obs, deterministic)


def load_policy(path: str | Path) -> LoadedPolicy:
    path = Path(path)
    if not path.exists():
        raise Track11CheckpointError(f"{path}: no such checkpoint")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many kinds on a bad file
        raise Track11CheckpointError(f"{path}: not a checkpoint ({e})") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise Track11CheckpointError(f"{path}: not a track11 policy (format {FORMAT})")
    task = ck["task"]
    a = TaskArgs(**{k: task[k] for k in TaskArgs.__dataclass_fields__ if k in task})
    cfg = env_config(a)
    net = make_network(ck["algo"], cfg.state.shape)
    net.load_state_dict(ck["state_dict"])
    net.eval()
    return LoadedPolicy(ck["algo"], net, cfg, ck)

