"""DQN on seed 004's track11 task: :mod:`policy.dqn` (the generic loop: replay memory, target
network, epsilon-greedy) with :class:`policy.track11.nets.QNetwork` on the state images.

Hyper-parameters: seed 004 Table 1 (SB3's DQN defaults): lr 2.5e-4, gamma 0.99, seed 1,
150,000 steps, batch 32; from SB3's defaults the plain DQN target (``algorithm='dqn'``),
Huber loss, gradient clip 10, train frequency 4, target update every 10,000 steps,
exploration from 1.0 to 0.05 over the first 10 % of the steps, learning from step 100. The
replay memory holds 50,000 transitions (SB3: 1,000,000; the uint8 images make 50,000 cost
about 150 MB for MTTM). With ``num_envs`` copies, :func:`policy.dqn.train` counts the train
frequency in transitions over all copies, so 8 copies take one gradient step per 8 (SB3: 4).
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, fields
from typing import Callable

import torch

from policy import dqn
from policy.track11.common import BestKeeper, TaskArgs, make_env, make_network, run_dir


@dataclass
class Args(TaskArgs):
    learning_rate: float = 2.5e-4
    """Adam step size (Table 1)"""
    gamma: float = 0.99
    """discount (Table 1)"""
    batch_size: int = 32
    """transitions per gradient step (Table 1)"""
    buffer_size: int = 50_000
    """replay memory"""
    num_envs: int = 8
    """parallel drones"""
    algorithm: str = "dqn"
    """'dqn' (SB3's target) or 'double'"""
    learning_starts: int = 100
    """steps of pure exploration (SB3 default)"""
    train_frequency: int = 4
    """transitions between gradient steps (SB3 default)"""
    target_update_every: int = 10_000
    """steps between target network copies (SB3 default)"""
    exploration_fraction: float = 0.1
    """share of the steps over which epsilon anneals (SB3 default)"""
    eps_end: float = 0.05
    """final epsilon (SB3 default)"""
    max_grad_norm: float = 10.0
    """gradient clipping (SB3 default)"""


def dqn_args(args: Args) -> dqn.Args:
    """The generic loop's arguments for this run."""
    known = {f.name for f in fields(dqn.Args)}
    shared = {k: v for k, v in asdict(args).items() if k in known}
    return dqn.Args(**{**shared, "total_steps": args.total_timesteps,
                       "time_budget_s": args.time_budget_s,
                       "eps_start": 1.0,
                       "eps_decay_steps": int(args.exploration_fraction * args.total_timesteps),
                       "huber": True})


def train(args: Args, on_progress: Callable[[dict], None] | None = None):
    """Train; returns ``(net, keeper, folder, global_step, wall_s)``."""
    torch.set_num_threads(args.threads)
    env = make_env(args, args.num_envs)
    shape = env.cfg.state.shape
    nets: list = []

    def factory(_env):
        nets.append(make_network("dqn", shape))
        return nets[-1]

    folder = run_dir(args, "dqn")
    keeper: list[BestKeeper] = []
    t0 = time.perf_counter()

    def progress(row: dict) -> None:
        if not keeper:
            keeper.append(BestKeeper(args, nets[0], folder))  # nets[0]: the online network
        extra = {"mean_return": row["mean_return_100"], "epsilon": row["epsilon"],
                 "loss": row["loss"]}
        keeper[0].maybe(row["global_step"], extra)
        if on_progress is not None:
            on_progress({"global_step": row["global_step"], "wall_s": time.perf_counter() - t0,
                         "best": keeper[0].best, **extra})

    result = dqn.train(env, factory, dqn_args(args), on_progress=progress,
                       log_csv=folder / "episodes.csv")
    if not keeper:
        keeper.append(BestKeeper(args, result.q_network, folder))
    keeper[0].maybe(result.global_step, {}, force=True)
    return result.q_network, keeper[0], folder, result.global_step, result.wall_s
