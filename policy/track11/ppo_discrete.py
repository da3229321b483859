"""PPO with a categorical policy on seed 004's track11 task, CleanRL style
(``cleanrl/ppo_atari.py``): :class:`Args`, the loop in :func:`train`.

The maths is :mod:`policy.ppo`'s: :func:`policy.ppo.compute_gae` (GAE, Schulman et al.
2016) and :func:`policy.ppo.ppo_loss` (the clipped surrogate, value loss and entropy bonus,
Schulman et al. 2017 eq. 7 and 9; seed 004 eq. 13-15 describes the KL-penalty form, SB3 and
this file use the clipped one). Hyper-parameters: seed 004 Table 1 (SB3's PPO defaults): lr
3e-4, gamma 0.99, seed 1, 150,000 steps, minibatch 64, 2048 steps per rollout (here
``num_envs`` x ``num_steps`` = 8 x 256), GAE lambda 0.95, value coefficient 0.5; Table 1
lists RMSProp under "policy kwargs" for PPO, the ``optimizer`` default. A time-out
(truncation) bootstraps from the value of the final observation, as SB3 does.
"""
from __future__ import annotations

import random
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn

from policy.ppo import compute_gae, ppo_loss
from policy.track11.common import BestKeeper, TaskArgs, make_env, make_network, run_dir


@dataclass
class Args(TaskArgs):
    learning_rate: float = 3e-4
    """step size (Table 1)"""
    optimizer: str = "rmsprop"
    """'rmsprop' (Table 1's policy kwargs for PPO; alpha 0.99, eps 1e-5) or 'adam'"""
    anneal_lr: bool = False
    """linearly anneal the learning rate to 0 (SB3's default: constant)"""
    gamma: float = 0.99
    """discount (Table 1)"""
    gae_lambda: float = 0.95
    """GAE lambda (Table 1)"""
    num_envs: int = 8
    """parallel drones"""
    num_steps: int = 256
    """steps per drone per rollout (8 x 256 = Table 1's 2048)"""
    batch_size: int = 64
    """minibatch size (Table 1)"""
    update_epochs: int = 10
    """passes over each rollout (SB3 default)"""
    clip_coef: float = 0.2
    """surrogate clipping (SB3 default)"""
    ent_coef: float = 0.0
    """entropy bonus (SB3 default)"""
    vf_coef: float = 0.5
    """value loss weight (Table 1)"""
    max_grad_norm: float = 0.5
    """gradient clipping (SB3 default)"""


def make_optimizer(name: str, params, lr: float) -> torch.optim.Optimizer:
    if name == "rmsprop":
        return torch.optim.RMSprop(params, lr=lr, alpha=0.99, eps=1e-5)
    if name == "adam":
        return torch.optim.Adam(params, lr=lr, eps=1e-5)
    raise ValueError(f"optimizer must be rmsprop or adam, not {name!r}")


def train(args: Args, on_progress: Callable[[dict], None] | None = None):
    """Train; returns ``(net, keeper, folder, global_step, wall_s)``."""
    torch.set_num_threads(args.threads)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    env = make_env(args, args.num_envs)
    shape = env.cfg.state.shape
    agent = make_network("ppo", shape)
    optimizer = make_optimizer(args.optimizer, agent.parameters(), args.learning_rate)
    folder = run_dir(args, "ppo")
    keeper = BestKeeper(args, agent, folder)
    n, t_len = args.num_envs, args.num_steps
    obs_buf = torch.zeros((t_len, n, *shape), dtype=torch.uint8)
    actions = torch.zeros((t_len, n), dtype=torch.long)
    logprobs, rewards, dones, values = (torch.zeros((t_len, n)) for _ in range(4))
    ep_returns, ep_lengths = [], []
    t0 = time.perf_counter()
    next_obs = torch.as_tensor(env.reset(seed=args.seed))
    next_done = torch.zeros(n)
    global_step = 0
    batch = n * t_len
    num_iterations = max(1, args.total_timesteps // batch)
    for it in range(num_iterations):
        if args.time_budget_s and time.perf_counter() - t0 > args.time_budget_s:
            break
        if args.anneal_lr:
            optimizer.param_groups[0]["lr"] = args.learning_rate * (1 - it / num_iterations)
        for step in range(t_len):
            global_step += n
            obs_buf[step], dones[step] = next_obs, next_done
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(next_obs)
            actions[step], logprobs[step], values[step] = action, logprob, value
            o, r, term, trunc, info = env.step(action.numpy())
            r = torch.as_tensor(r)
            if trunc.any():  # bootstrap the time limit from the final observation
                idx = np.flatnonzero(trunc)
                with torch.no_grad():
                    v_final = agent.get_value(torch.as_tensor(info["final_obs"][idx]))
                r[idx] += args.gamma * v_final
            rewards[step] = r
            next_obs = torch.as_tensor(o)
            next_done = torch.as_tensor(term | trunc, dtype=torch.float32)
            for ep in info["episodes"]:
                ep_returns.append(ep["return"])
                ep_lengths.append(ep["length"])
        with torch.no_grad():
            next_value = agent.get_value(next_obs)
        advantages, returns = compute_gae(rewards, values, dones, next_value, next_done,
                                          args.gamma, args.gae_lambda)
        b_obs = obs_buf.reshape(-1, *shape)
        b_logprobs, b_actions = logprobs.reshape(-1), actions.reshape(-1)
        b_adv, b_ret, b_val = advantages.reshape(-1), returns.reshape(-1), values.reshape(-1)
        stats = {}
        for _ in range(args.update_epochs):
            perm = np.random.permutation(batch)
            for start in range(0, batch, args.batch_size):
                mb = perm[start:start + args.batch_size]
                _, newlogprob, entropy, newvalue = agent.get_action_and_value(
                    b_obs[mb], b_actions[mb])
                loss, stats = ppo_loss(newlogprob, b_logprobs[mb], b_adv[mb], newvalue,
                                       b_val[mb], b_ret[mb], entropy, args.clip_coef,
                                       args.vf_coef, args.ent_coef)
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()
        row = {"mean_return": float(np.mean(ep_returns[-100:])) if ep_returns else None,
               "mean_length": float(np.mean(ep_lengths[-100:])) if ep_lengths else None,
               **{k: round(v, 5) for k, v in stats.items()}}
        keeper.maybe(global_step, row, force=(it == num_iterations - 1))
        if on_progress is not None:
            on_progress({"global_step": global_step, "wall_s": time.perf_counter() - t0,
                         "best": keeper.best, **row})
    if not keeper.rows or keeper.rows[-1]["global_step"] != global_step:
        keeper.maybe(global_step, {}, force=True)
    return agent, keeper, folder, global_step, time.perf_counter() - t0
