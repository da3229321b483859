"""Deep Q-learning: DQN, double DQN and the dueling head, in one file (CleanRL's ``dqn.py``
layout: an ``Args`` dataclass, the pure maths as functions a test can call, then the loop).

Seed 003 (Cetin et al., "Drone navigation and avoidance of obstacles through deep
reinforcement learning") trains a double DQN [van Hasselt 2016] with a 50,000-transition
replay memory, a target network and an epsilon-greedy policy annealed linearly from 1.0 to
0.1 over 50,000 steps; the paper's future work proposes a logarithmic annealing instead.

Network-agnostic API (other packages import this file; it is kept stable)
-----------------------------------------------------------------------

Environment: a *vectorized* environment with ``n`` parallel copies, numpy in and out::

    env.num_envs: int                      # n
    env.n_actions: int                     # discrete actions 0 .. n_actions - 1
    env.observation_spec() -> Spec         # see below
    env.reset(seed: int) -> obs            # batch of n observations
    env.step(actions: (n,) int) -> obs, rewards (n,), terminated (n,), truncated (n,), infos

``step`` auto-resets finished copies: ``obs`` then holds the new episode's first observation
and ``infos["final_obs"]`` the batch with the finished copies' last observations in their
rows (the other rows are ``obs``'s). ``infos["episodes"]`` (optional) lists one dict per
episode that ended in this step (``{"return": R, "length": L, "outcome": "..."}``), which the
loop logs; without it the loop sums the rewards itself.

Observations are either one array per copy or a dict of named arrays. ``Spec`` is
``(shape, dtype)`` or ``{name: (shape, dtype)}``; a batch is an array ``(n, *shape)`` or a dict
of them. The replay memory stores each array in its own dtype (a uint8 depth image costs a
quarter of a float32 one).

Network: ``make_network(env) -> torch.nn.Module`` mapping a batch of observations as torch
tensors (the stored dtypes; an array or a dict, like the spec) to Q-values ``(B, n_actions)``.
:class:`QHead` is a plain or dueling output head any network can end with.

Entry points: :func:`td_target` (eq. 5), :func:`double_dqn_target`, :func:`epsilon_at`,
:class:`ReplayBuffer`, :func:`train` (returns a :class:`TrainResult`) and :func:`greedy`.
"""
from __future__ import annotations

import csv
import math
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


@dataclass
class Args:
    seed: int = 1
    """seed of numpy, torch, python's random and the environment"""
    total_steps: int = 80_000
    """environment steps (transitions, over all parallel copies) to train for"""
    time_budget_s: float = 0.0
    """stop after this much wall-clock time (0: no limit)"""
    algorithm: str = "double"
    """'double' (double DQN target) or 'dqn' (max over the target network, eq. 5)"""
    buffer_size: int = 50_000
    """replay memory size (seed 003: 50,000)"""
    batch_size: int = 32
    """transitions per gradient step"""
    gamma: float = 0.99
    """discount factor (eq. 2)"""
    learning_rate: float = 2.5e-4
    """Adam's learning rate"""
    target_update_every: int = 1000
    """environment steps between target network updates"""
    tau: float = 1.0
    """target update rate: 1 copies the online network, < 1 is a Polyak average"""
    learning_starts: int = 2000
    """environment steps of pure exploration before learning starts"""
    train_frequency: int = 4
    """environment steps between gradient steps"""
    eps_start: float = 1.0
    """initial epsilon of the epsilon-greedy policy"""
    eps_end: float = 0.1
    """final epsilon (seed 003: 0.1)"""
    eps_decay_steps: int = 50_000
    """environment steps over which epsilon is annealed (seed 003: 50,000)"""
    eps_schedule: str = "linear"
    """'linear' (seed 003) or 'log' (its proposed logarithmic annealing)"""
    max_grad_norm: float = 10.0
    """gradient norm clip (0: none)"""
    huber: bool = True
    """Huber (smooth L1) TD loss; False: squared error"""
    reward_scale: float = 1.0
    """rewards are multiplied by this before they are learnt (Q-values in those units)"""
    eval_every: int = 0
    """environment steps between greedy evaluations (0: none); the best network is kept"""
    reselect_top: int = 0
    """after training, the ``reselect_top`` best networks of those evaluations are scored
    again by ``train``'s ``reselect`` (a larger validation set) and the best of them is kept:
    a short evaluation ranks networks with a few points of noise (0: keep the best one)"""


# --------------------------------------------------------------------------- the maths
def td_target(rewards: torch.Tensor, next_q_target: torch.Tensor, terminated: torch.Tensor,
              gamma: float) -> torch.Tensor:
    """DQN target ``y = r + gamma * max_a Q(s', a; theta^-)``, no bootstrap at a terminal
    state (eq. 5 with the target network of [Mnih 2015]). ``next_q_target`` (B, A)."""
    return rewards + gamma * (1.0 - terminated.float()) * next_q_target.max(dim=1).values


def double_dqn_target(rewards: torch.Tensor, next_q_online: torch.Tensor,
                      next_q_target: torch.Tensor, terminated: torch.Tensor,
                      gamma: float) -> torch.Tensor:
    """Double DQN target [van Hasselt 2016]: the online network selects, the target network
    evaluates, ``y = r + gamma * Q(s', argmax_a Q(s', a; theta); theta^-)``."""
    best = next_q_online.argmax(dim=1, keepdim=True)
    return rewards + gamma * (1.0 - terminated.float()) * next_q_target.gather(1, best).squeeze(1)


def epsilon_at(step: int, start: float, end: float, duration: int,
               schedule: str = "linear") -> float:
    """Exploration rate after ``step`` environment steps. ``linear``: straight from ``start``
    to ``end`` over ``duration`` steps. ``log``: ``start - (start - end) * ln(1 + 9 f) / ln 10``
    with ``f = step / duration``, which leaves the nearly random phase sooner."""
    f = min(max(step / max(duration, 1), 0.0), 1.0)
    if schedule == "linear":
        return start + (end - start) * f
    if schedule == "log":
        return start - (start - end) * math.log1p(9.0 * f) / math.log(10.0)
    raise ValueError(f"eps_schedule must be 'linear' or 'log', got {schedule!r}")


class QHead(nn.Module):
    """Features (B, F) -> Q (B, A). Plain: a linear layer. Dueling [Wang 2016]:
    ``Q = V + A - mean_a A`` from two linear heads."""

    def __init__(self, in_features: int, n_actions: int, dueling: bool = False):
        super().__init__()
        self.dueling = dueling
        self.advantage = nn.Linear(in_features, n_actions)
        self.value = nn.Linear(in_features, 1) if dueling else None

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        a = self.advantage(h)
        if not self.dueling:
            return a
        return self.value(h) + a - a.mean(dim=1, keepdim=True)


# --------------------------------------------------------------------------- replay memory
def _is_dict(spec) -> bool:
    return isinstance(spec, dict)


class ReplayBuffer:
    """A ring buffer of transitions ``(s, a, r, s', terminated)``; observations as in the
    module docstring (an array or a dict of arrays per ``spec``)."""

    def __init__(self, capacity: int, spec):
        self.capacity, self.spec = int(capacity), spec
        items = spec.items() if _is_dict(spec) else [("", spec)]
        self._obs = {k: np.zeros((capacity, *s), dtype=d) for k, (s, d) in items}
        self._next = {k: np.zeros((capacity, *s), dtype=d) for k, (s, d) in items}
        self.actions = np.zeros(capacity, np.int64)
        self.rewards = np.zeros(capacity, np.float32)
        self.terminated = np.zeros(capacity, np.float32)
        self.pos, self.size = 0, 0

    def __len__(self) -> int:
        return self.size

    def _parts(self, obs) -> dict:
        return obs if _is_dict(self.spec) else {"": obs}

    def add(self, obs, actions, rewards, next_obs, terminated) -> None:
        """Add a batch of ``n`` transitions (leading axis ``n`` everywhere)."""
        actions = np.asarray(actions)
        n = len(actions)
        idx = (self.pos + np.arange(n)) % self.capacity
        for k, v in self._parts(obs).items():
            self._obs[k][idx] = v
        for k, v in self._parts(next_obs).items():
            self._next[k][idx] = v
        self.actions[idx] = actions
        self.rewards[idx] = rewards
        self.terminated[idx] = terminated
        self.pos = int((self.pos + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict:
        """A uniform batch as torch tensors: keys obs, actions, rewards, next_obs, terminated."""
        idx = rng.integers(0, self.size, batch_size)

        def pack(store):
            t = {k: torch.from_numpy(v[idx]) for k, v in store.items()}
            return t if _is_dict(self.spec) else t[""]
        return {"obs": pack(self._obs), "next_obs": pack(self._next),
                "actions": torch.from_numpy(self.actions[idx]),
                "rewards": torch.from_numpy(self.rewards[idx]),
                "terminated": torch.from_numpy(self.terminated[idx])}


def to_torch(obs):
    """A numpy observation batch (array or dict) as torch tensors (no copy where possible)."""
    if isinstance(obs, dict):
        return {k: torch.as_tensor(v) for k, v in obs.items()}
    return torch.as_tensor(obs)


@torch.no_grad()
def greedy(q_network: nn.Module, obs) -> np.ndarray:
    """argmax_a Q(s, a) for a numpy batch of observations: (n,) int."""
    return q_network(to_torch(obs)).argmax(dim=1).numpy()


# --------------------------------------------------------------------------- the loop
@dataclass
class TrainResult:
    q_network: nn.Module
    global_step: int
    episodes: int
    wall_s: float
    episode_log: list = field(default_factory=list)  # dicts: step, return, length, outcome
    args: dict = field(default_factory=dict)
    evaluations: list = field(default_factory=list)  # (global_step, score) of each evaluation
    best_step: int | None = None  # the evaluation whose network ``q_network`` is (None: last)
    reselections: list = field(default_factory=list)  # (step, score, re-score) of the finalists


def _td_loss(args: Args, q_network, target_network, batch) -> torch.Tensor:
    q = q_network(batch["obs"]).gather(1, batch["actions"][:, None]).squeeze(1)
    with torch.no_grad():
        next_target = target_network(batch["next_obs"])
        if args.algorithm == "double":
            y = double_dqn_target(batch["rewards"], q_network(batch["next_obs"]), next_target,
                                  batch["terminated"], args.gamma)
        else:
            y = td_target(batch["rewards"], next_target, batch["terminated"], args.gamma)
    # eq. 4: move Q(S_t, A_t) toward the target y along its gradient
    return F.smooth_l1_loss(q, y) if args.huber else F.mse_loss(q, y)


def train(env, make_network: Callable[[Any], nn.Module], args: Args,
          on_progress: Callable[[dict], None] | None = None,
          log_csv: str | Path | None = None,
          evaluate: Callable[[nn.Module], float] | None = None,
          reselect: Callable[[nn.Module], float] | None = None) -> TrainResult:
    """Train a Q-network on ``env``; see the module docstring for both interfaces.

    With ``evaluate`` (the greedy network -> a score, higher is better) and
    ``args.eval_every``, the network is scored every ``eval_every`` steps and at the end, and
    the best scoring one is returned (DQN's greedy policy can get worse between updates).
    With ``reselect`` too and ``args.reselect_top`` > 0, the ``reselect_top`` best of them are
    scored once more by ``reselect`` and the best of that second score is returned.

    ``on_progress(row)`` is called after each finished episode with ``global_step``,
    ``fraction`` (of the step or time budget), ``epsilon``, ``wall_s``, ``sps``, ``return``,
    ``outcome`` and ``mean_return_100``. ``log_csv`` gets the same rows, one per episode."""
    if args.algorithm not in ("double", "dqn"):
        raise ValueError(f"algorithm must be 'double' or 'dqn', got {args.algorithm!r}")
    epsilon_at(0, args.eps_start, args.eps_end, args.eps_decay_steps, args.eps_schedule)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    q_network = make_network(env)
    target_network = make_network(env)
    target_network.load_state_dict(q_network.state_dict())
    optimizer = torch.optim.Adam(q_network.parameters(), lr=args.learning_rate)
    rb = ReplayBuffer(args.buffer_size, env.observation_spec())
    n = env.num_envs
    writer, fh = None, None
    if log_csv is not None:
        Path(log_csv).parent.mkdir(parents=True, exist_ok=True)
        fh = open(log_csv, "w", newline="")
        writer = csv.DictWriter(fh, ["global_step", "episode", "return", "length", "outcome",
                                     "epsilon", "loss", "mean_return_100", "wall_s"])
        writer.writeheader()
    t0 = time.perf_counter()
    obs = env.reset(seed=args.seed)
    ep_return, ep_len = np.zeros(n), np.zeros(n, int)
    log: list[dict] = []
    last_loss = float("nan")
    global_step, since_train, since_target, since_eval = 0, 0, 0, 0
    evaluations: list = []
    keep = max(1, args.reselect_top if reselect is not None else 1)
    finalists: list[tuple] = []  # (score, step, state_dict), best first; at most ``keep``
    reselections: list = []

    def run_evaluation() -> None:
        q_network.eval()
        score = float(evaluate(q_network))
        q_network.train()
        evaluations.append((global_step, score))
        # a tie goes to the later network (it has learnt from more data)
        if len(finalists) < keep or score >= finalists[-1][0]:
            finalists.append((score, global_step, {k: v.clone() for k, v in
                                                   q_network.state_dict().items()}))
            finalists.sort(key=lambda f: (f[0], f[1]), reverse=True)
            del finalists[keep:]

    def pick() -> tuple:
        if len(finalists) < 2:  # no re-selection asked (``keep`` 1), or one evaluation only
            return finalists[0]
        scored = []
        for f in finalists:
            q_network.load_state_dict(f[2])
            q_network.eval()
            again = float(reselect(q_network))
            reselections.append((f[1], f[0], again))
            scored.append((again, f[1], f))
        return max(scored, key=lambda t: (t[0], t[1]))[2]
    try:
        while global_step < args.total_steps:
            wall = time.perf_counter() - t0
            if args.time_budget_s and wall > args.time_budget_s:
                break
            eps = epsilon_at(global_step, args.eps_start, args.eps_end, args.eps_decay_steps,
                             args.eps_schedule)
            actions = greedy(q_network, obs)
            explore = rng.random(n) < eps
            actions[explore] = rng.integers(0, env.n_actions, int(explore.sum()))
            next_obs, rewards, terminated, truncated, infos = env.step(actions)
            final = infos.get("final_obs", next_obs)
            # truncation is not a terminal state: its target still bootstraps
            rb.add(obs, actions, rewards * args.reward_scale, final, terminated)
            obs = next_obs
            global_step += n
            since_train += n
            since_target += n
            since_eval += n
            ep_return += rewards
            ep_len += 1
            done = np.logical_or(terminated, truncated)
            episodes = infos.get("episodes")
            if episodes is None:
                episodes = [{"return": float(ep_return[i]), "length": int(ep_len[i]),
                             "outcome": "terminated" if terminated[i] else "truncated"}
                            for i in np.flatnonzero(done)]
            ep_return[done], ep_len[done] = 0.0, 0
            for ep in episodes:
                row = {"global_step": global_step, "episode": len(log) + 1,
                       "return": round(float(ep["return"]), 3), "length": int(ep["length"]),
                       "outcome": ep.get("outcome", ""), "epsilon": round(eps, 4),
                       "loss": round(last_loss, 5), "wall_s": round(wall, 1)}
                log.append(row)
                row["mean_return_100"] = round(float(np.mean([r["return"]
                                                              for r in log[-100:]])), 3)
                if writer is not None:
                    writer.writerow(row)
                if on_progress is not None:
                    frac = global_step / args.total_steps
                    if args.time_budget_s:
                        frac = max(frac, wall / args.time_budget_s)
                    on_progress({**row, "fraction": min(frac, 1.0),
                                 "sps": int(global_step / max(wall, 1e-9))})
            if global_step >= args.learning_starts and since_train >= args.train_frequency:
                since_train = 0
                loss = _td_loss(args, q_network, target_network,
                                rb.sample(args.batch_size, rng))
                optimizer.zero_grad()
                loss.backward()
                if args.max_grad_norm:
                    nn.utils.clip_grad_norm_(q_network.parameters(), args.max_grad_norm)
                optimizer.step()
                last_loss = loss.item()
            if evaluate is not None and args.eval_every and since_eval >= args.eval_every:
                since_eval = 0
                run_evaluation()
            if since_target >= args.target_update_every:
                since_target = 0
                with torch.no_grad():
                    for tp, qp in zip(target_network.parameters(), q_network.parameters()):
                        tp.copy_(args.tau * qp + (1.0 - args.tau) * tp)
        best = None
        if evaluate is not None and args.eval_every:
            run_evaluation()
            best = pick()
            q_network.load_state_dict(best[2])
            q_network.train()
    finally:
        if fh is not None:
            fh.close()
    return TrainResult(q_network, global_step, len(log), time.perf_counter() - t0, log,
                       asdict(args), evaluations, best[1] if best else None, reselections)


def plot_learning_curve(episode_log: list[dict], path: str | Path, title: str = "",
                        marker_step: int | None = None) -> None:
    """Episode returns against environment steps with their 100-episode mean (seed 003's
    Figs. 6-8); ``marker_step`` draws the end of the epsilon annealing as a dotted line."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    steps = [r["global_step"] for r in episode_log]
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(steps, [r["return"] for r in episode_log], ".", ms=2, color="lightblue",
            label="episode return")
    ax.plot(steps, [r["mean_return_100"] for r in episode_log], color="navy",
            label="mean of 100 episodes")
    if marker_step:
        ax.axvline(marker_step, ls=":", color="k", label="end of annealing")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("return")
    ax.set_title(title)
    ax.legend(loc="lower right")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
