"""A2C (synchronous advantage actor-critic) on seed 004's track11 task, CleanRL style:
:class:`Args`, the loss in :func:`a2c_loss`, the loop in :func:`train`.

Seed 004 section 2.2.2: roll out ``n_steps``, compute returns ``R <- r_i + gamma R``
bootstrapped from ``V(s_t)`` (or 0 at an episode's end), accumulate the policy gradient
``grad log pi(a_i|s_i) (R - V(s_i))`` (eq. 11) and the value gradient of ``(R - V(s_i))^2``
(eq. 12), update with RMSProp. Advantages: :func:`policy.ppo.compute_gae` with Table 1's
``gae_lambda`` = 1.0, which is exactly those n-step returns. Hyper-parameters: Table 1 (SB3's
A2C defaults): lr 0.007 (Table 1's value; SB3's own default is 7e-4), gamma 0.99, seed 1,
150,000 steps, 5 steps per rollout, GAE lambda 1.0, value coefficient 0.5, RMSProp (alpha
0.99, eps 1e-5), entropy coefficient 0 and gradient clip 0.5 (SB3 defaults). A time-out
bootstraps from the value of the final observation.
"""
from __future__ import annotations

import random
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn

from policy.ppo import compute_gae
from policy.track11.common import BestKeeper, TaskArgs, make_env, make_network, run_dir


@dataclass
class Args(TaskArgs):
    learning_rate: float = 0.007
    """RMSProp step size (Table 1)"""
    gamma: float = 0.99
    """discount (Table 1)"""
    gae_lambda: float = 1.0
    """GAE lambda (Table 1: plain n-step returns)"""
    num_envs: int = 8
    """parallel drones"""
    num_steps: int = 5
    """steps per drone per update (Table 1)"""
    ent_coef: float = 0.0
    """entropy bonus (SB3 default)"""
    vf_coef: float = 0.5
    """value loss weight (Table 1)"""
    max_grad_norm: float = 0.5
    """gradient clipping (SB3 default)"""


def a2c_loss(logprob: torch.Tensor, entropy: torch.Tensor, value: torch.Tensor,
             advantages: torch.Tensor, returns: torch.Tensor, vf_coef: float,
             ent_coef: float):
    """``-mean(log pi(a|s) A)`` (eq. 11, ascended) ``+ vf_coef mean((R - V)^2)`` (eq. 12)
    ``- ent_coef mean(H)``; and its parts."""
    pg_loss = -(advantages.detach() * logprob).mean()
    v_loss = ((returns.detach() - value) ** 2).mean()
    ent = entropy.mean()
    loss = pg_loss + vf_coef * v_loss - ent_coef * ent
    return loss, {"pg_loss": pg_loss.item(), "v_loss": v_loss.item(), "entropy": ent.item()}


def train(args: Args, on_progress: Callable[[dict], None] | None = None):
    """Train; returns ``(net, keeper, folder, global_step, wall_s)``."""
    torch.set_num_threads(args.threads)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    env = make_env(args, args.num_envs)
    shape = env.cfg.state.shape
    agent = make_network("a2c", shape)
    optimizer = torch.optim.RMSprop(agent.parameters(), lr=args.learning_rate, alpha=0.99,
                                    eps=1e-5)
    folder = run_dir(args, "a2c")
    keeper = BestKeeper(args, agent, folder)
    n, t_len = args.num_envs, args.num_steps
    obs_buf = torch.zeros((t_len, n, *shape), dtype=torch.uint8)
    actions = torch.zeros((t_len, n), dtype=torch.long)
    rewards, dones = torch.zeros((t_len, n)), torch.zeros((t_len, n))
    ep_returns, ep_lengths = [], []
    t0 = time.perf_counter()
    next_obs = torch.as_tensor(env.reset(seed=args.seed))
    next_done = torch.zeros(n)
    global_step, stats = 0, {}
    report_every = 2048
    while global_step < args.total_timesteps:
        if args.time_budget_s and time.perf_counter() - t0 > args.time_budget_s:
            break
        for step in range(t_len):
            global_step += n
            obs_buf[step], dones[step] = next_obs, next_done
            with torch.no_grad():
                action, _, _, _ = agent.get_action_and_value(next_obs)
            actions[step] = action
            o, r, term, trunc, info = env.step(action.numpy())
            r = torch.as_tensor(r)
            if trunc.any():
                idx = np.flatnonzero(trunc)
                with torch.no_grad():
                    r[idx] += args.gamma * agent.get_value(
                        torch.as_tensor(info["final_obs"][idx]))
            rewards[step] = r
            next_obs = torch.as_tensor(o)
            next_done = torch.as_tensor(term | trunc, dtype=torch.float32)
            for ep in info["episodes"]:
                ep_returns.append(ep["return"])
                ep_lengths.append(ep["length"])
        # one gradient step on the whole rollout, with the values the update differentiates
        _, logprob, entropy, value = agent.get_action_and_value(
            obs_buf.reshape(-1, *shape), actions.reshape(-1))
        with torch.no_grad():
            next_value = agent.get_value(next_obs)
        advantages, returns = compute_gae(rewards, value.detach().reshape(t_len, n), dones,
                                          next_value, next_done, args.gamma, args.gae_lambda)
        loss, stats = a2c_loss(logprob, entropy, value, advantages.reshape(-1),
                               returns.reshape(-1), args.vf_coef, args.ent_coef)
        optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
        optimizer.step()
        if global_step % report_every < n * t_len or global_step >= args.total_timesteps:
            row = {"mean_return": float(np.mean(ep_returns[-100:])) if ep_returns else None,
                   "mean_length": float(np.mean(ep_lengths[-100:])) if ep_lengths else None,
                   **{k: round(v, 5) for k, v in stats.items()}}
            keeper.maybe(global_step, row)
            if on_progress is not None:
                on_progress({"global_step": global_step, "wall_s": time.perf_counter() - t0,
                             "best": keeper.best, **row})
    keeper.maybe(global_step, {}, force=True)
    return agent, keeper, folder, global_step, time.perf_counter() - t0
