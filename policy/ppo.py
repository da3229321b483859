"""PPO for the racing environment, CleanRL style: one readable file, every knob in
:class:`Args`.

The update math lives in functions that tests reach: :func:`compute_gae` (generalized
advantage estimation, Schulman et al. 2016, eq. 11-16) and :func:`ppo_loss` (the clipped
surrogate of Schulman et al. 2017, eq. 7, with the value loss and the entropy bonus, eq. 9).
:func:`train` runs the loop: roll out ``num_envs`` drones for ``num_steps`` steps, compute
advantages, ``update_epochs`` passes of minibatch updates; observations are normalized by a
running mean / variance inside the agent (updated after each update, so that a rollout
and its update see the same normalization) and rewards scaled by a running standard deviation
of the discounted return. Truncated episodes (time limit) bootstrap from the value of their
final observation. Every ``eval_interval_s`` the deterministic policy flies ``eval_envs``
races from the start; the best of these evaluations (completion, then race time) is kept.
The run writes ``progress.csv``, ``learning_curve.png``, ``best.pt`` and ``last.pt``.
"""
from __future__ import annotations

import csv
import math
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from missions.course import Course, load_course
from policy.agent import Agent
from policy.checkpoint import save_checkpoint
from policy.env.params import QuadParams, Randomization, load_params
from policy.env.racing import EPISODE_FIELDS, EnvConfig, InitSpec, RacingEnv
from policy.env.rewards import RewardSpec
from policy.env.spec import ActionSpec, ObsSpec
from policy.evaluate import evaluation_config, first_episodes, summarize


@dataclass
class Args:
    course: str = "circle8"
    """course name (missions/NAME.yaml) or path of a course file"""
    airframe: str = "racer5"
    """identified dynamics to train on (policy/identified/NAME.json) or a parameter file"""
    seed: int = 1
    """seed of torch, numpy and the environments"""
    total_timesteps: int = 200_000_000
    """stop after this many environment steps"""
    time_budget_s: float = 840.0
    """stop after this much wall-clock time (0 = no limit); the learning rate anneals
    over whichever of the two limits is nearer"""
    threads: int = 1
    """torch intra-op threads (at most 2; on a shared 2-core machine 1 is faster: two
    spinning threads lose badly to any other load)"""
    num_envs: int = 256
    """parallel drones"""
    num_steps: int = 32
    """steps per drone per rollout (a batch of num_envs * num_steps; small batches and many
    updates learned far faster per sample than 1024 x 64 here)"""
    learning_rate: float = 5e-4
    """Adam step size"""
    anneal_lr: bool = True
    """linearly anneal the learning rate to 0"""
    gamma: float = 0.99
    """discount per step"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    num_minibatches: int = 4
    """minibatches per epoch"""
    update_epochs: int = 5
    """passes over each rollout"""
    norm_adv: bool = True
    """normalize advantages per minibatch"""
    clip_coef: float = 0.2
    """surrogate clipping"""
    clip_vloss: bool = False
    """clip the value loss as the policy loss"""
    ent_coef: float = 0.0
    """entropy bonus"""
    vf_coef: float = 0.5
    """value loss weight"""
    max_grad_norm: float = 0.5
    """gradient clipping"""
    target_kl: float = 0.0
    """stop an update early past this approximate KL (0 = never)"""
    hidden: int = 64
    """units per hidden layer (actor and critic)"""
    layers: int = 2
    """hidden layers"""
    init_log_std: float = -1.0
    """initial log standard deviation of the actions"""
    # ---- environment
    dt_s: float = 0.02
    """control period, s"""
    substeps: int = 4
    """physics sub-steps per control period"""
    max_episode_s: float = 30.0
    """episode time limit, s"""
    action_mode: str = "rates"
    """'rates' (collective thrust + body rates) or 'rotor' (rotor speeds)"""
    rate_max_rp: float = 8.0
    """largest roll and pitch rate command, rad/s"""
    rate_max_yaw: float = 3.0
    """largest yaw rate command, rad/s"""
    obs_frame: str = "heading"
    """'heading' (drone's heading frame) or 'world' (NED, as in seed 002)"""
    obs_extras: bool = True
    """append body rates and the previous action to the 36 observations"""
    reward_mode: int = 0
    """0: gate progress (eq. 3); 1: with path following and safety (eq. 4)"""
    reward_gain: float = 5.0
    """gain on the progress terms (with 1 the -20 of a crash made hovering in place the
    safest policy)"""
    body_rate_penalty: float = 0.002
    """b, per rad/s per step"""
    safety_alpha: float = 0.1
    """alpha of the safety reward (mode 1)"""
    gate_reward: float = 0.0
    """bonus per gate passed (0 in seed 002)"""
    init_fixed: float = 0.3
    """share of episodes from the start pose"""
    init_airborne: float = 0.1
    """share of episodes hovering above the start (an autopilot's hand-over after take-off)"""
    init_buffer: float = 0.0
    """share of episodes from the initial-state buffer (the rest: segment hovers)"""
    randomize: bool = True
    """domain randomization around the identified dynamics"""
    # ---- bookkeeping
    eval_interval_s: float = 45.0
    """wall-clock between deterministic evaluations"""
    eval_envs: int = 200
    """races per evaluation"""
    out_dir: str = "runs/ppo"
    """where run folders go"""
    run_name: str = ""
    """run folder name (default COURSE__SEED__TIME)"""


# --------------------------------------------------------------------------- the math
def compute_gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor,
                next_value: torch.Tensor, next_done: torch.Tensor, gamma: float,
                gae_lambda: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and returns (T, N) of a rollout.

    ``rewards[t]``, ``values[t]`` belong to observation ``t``; ``dones[t]`` is 1 when
    observation ``t`` is the first of a new episode (the step before it ended one), as in
    CleanRL; ``next_value`` / ``next_done`` (N,) are those of the observation after the
    rollout. ``delta_t = r_t + gamma V_{t+1} (1 - d_{t+1}) - V_t``;
    ``A_t = delta_t + gamma lambda (1 - d_{t+1}) A_{t+1}``; returns ``= A + V``.
    """
    steps = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    lastgaelam = torch.zeros_like(next_value)
    for t in reversed(range(steps)):
        if t == steps - 1:
            nextnonterminal = 1.0 - next_done
            nextvalues = next_value
        else:
            nextnonterminal = 1.0 - dones[t + 1]
            nextvalues = values[t + 1]
        delta = rewards[t] + gamma * nextvalues * nextnonterminal - values[t]
        lastgaelam = delta + gamma * gae_lambda * nextnonterminal * lastgaelam
        advantages[t] = lastgaelam
    return advantages, advantages + values


def ppo_loss(new_logprob: torch.Tensor, old_logprob: torch.Tensor, advantages: torch.Tensor,
             new_value: torch.Tensor, old_value: torch.Tensor, returns: torch.Tensor,
             entropy: torch.Tensor, clip_coef: float, vf_coef: float, ent_coef: float,
             clip_vloss: bool = False, norm_adv: bool = True):
    """The PPO objective to minimize, and its parts.

    ``ratio = exp(logp - logp_old)``; policy loss ``mean(max(-A ratio, -A clip(ratio,
    1 - eps, 1 + eps)))`` (eq. 7, negated); value loss ``0.5 mean((V - R)^2)`` (or its
    clipped form); ``loss = pg - ent_coef * entropy + vf_coef * v``. Also returns the
    approximate KL ``mean((ratio - 1) - log ratio)`` and the clipped fraction.
    """
    logratio = new_logprob - old_logprob
    ratio = logratio.exp()
    with torch.no_grad():
        approx_kl = ((ratio - 1) - logratio).mean()
        clipfrac = ((ratio - 1.0).abs() > clip_coef).float().mean()
    if norm_adv and advantages.numel() > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    pg_loss = torch.max(-advantages * ratio,
                        -advantages * torch.clamp(ratio, 1 - clip_coef, 1 + clip_coef)).mean()
    if clip_vloss:
        v_unclipped = (new_value - returns) ** 2
        v_clipped = old_value + torch.clamp(new_value - old_value, -clip_coef, clip_coef)
        v_loss = 0.5 * torch.max(v_unclipped, (v_clipped - returns) ** 2).mean()
    else:
        v_loss = 0.5 * ((new_value - returns) ** 2).mean()
    entropy_loss = entropy.mean()
    loss = pg_loss - ent_coef * entropy_loss + vf_coef * v_loss
    return loss, {"pg_loss": pg_loss.item(), "v_loss": v_loss.item(),
                  "entropy": entropy_loss.item(), "approx_kl": approx_kl.item(),
                  "clipfrac": clipfrac.item()}


class RewardScaler:
    """Divides rewards by a running standard deviation of the discounted return
    (as gymnasium's ``NormalizeReward``)."""

    def __init__(self, num_envs: int, gamma: float, eps: float = 1e-8):
        self.ret = np.zeros(num_envs)
        self.gamma, self.eps = gamma, eps
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def __call__(self, reward: np.ndarray, done: np.ndarray) -> np.ndarray:
        self.ret = self.ret * self.gamma + reward
        x = self.ret
        bm, bv, n = float(x.mean()), float(x.var()), len(x)
        delta, total = bm - self.mean, self.count + n
        self.mean += delta * n / total
        self.var = (self.var * self.count + bv * n + delta * delta * self.count * n / total) / total
        self.count = total
        self.ret[done] = 0.0
        return reward / math.sqrt(self.var + self.eps)


# --------------------------------------------------------------------------- setup
def env_config(args: Args, params: QuadParams) -> EnvConfig:
    return EnvConfig(
        dt_s=args.dt_s, substeps=args.substeps, max_episode_s=args.max_episode_s,
        obs=ObsSpec(frame=args.obs_frame, rates=args.obs_extras, last_action=args.obs_extras),
        action=ActionSpec.for_hover(params.hover_thrust_norm, mode=args.action_mode,
                                    rate_max_radps=(args.rate_max_rp, args.rate_max_rp,
                                                    args.rate_max_yaw)),
        reward=RewardSpec(mode=args.reward_mode, gain=args.reward_gain,
                          body_rate_penalty=args.body_rate_penalty,
                          safety_alpha=args.safety_alpha, gate_reward=args.gate_reward),
        init=InitSpec(fixed=args.init_fixed, airborne=args.init_airborne,
                      buffer=args.init_buffer),
        randomization=Randomization() if args.randomize else Randomization.none())


@dataclass
class TrainResult:
    run_dir: Path
    best_checkpoint: Path
    last_checkpoint: Path
    global_step: int
    wall_s: float
    best_eval: dict = field(default_factory=dict)


CSV_FIELDS = ("update", "global_step", "wall_s", "sps", "lr", "ep_return", "ep_steps",
              "train_completion", "train_gates", "train_race_time_s", "eval_completion",
              "eval_gates", "eval_race_time_s", "pg_loss", "v_loss", "entropy", "approx_kl",
              "clipfrac", "explained_var", "action_std")


# --------------------------------------------------------------------------- the loop
def train(args: Args, on_progress: Callable[[dict], None] | None = None,
          clock: Callable[[], float] = time.perf_counter) -> TrainResult:
    """Train; ``on_progress`` gets each CSV row (plus ``fraction`` of the budget done)."""
    torch.set_num_threads(max(1, args.threads))
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    course: Course = load_course(args.course)
    params = load_params(args.airframe)
    cfg = env_config(args, params)
    envs = RacingEnv(course, params, cfg, args.num_envs, seed=args.seed)
    eval_env = RacingEnv(course, params, evaluation_config(cfg), args.eval_envs,
                         seed=args.seed + 100_003)
    run_name = args.run_name or f"{course.name}__{args.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir = Path(args.out_dir) / run_name
    run_dir.mkdir(parents=True, exist_ok=True)

    agent = Agent(cfg.obs.dim, 4, args.hidden, args.layers, args.init_log_std)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    n, t_steps, d = args.num_envs, args.num_steps, cfg.obs.dim
    batch_size = n * t_steps
    minibatch = batch_size // args.num_minibatches
    obs_buf = torch.zeros((t_steps, n, d))
    act_buf = torch.zeros((t_steps, n, 4))
    logp_buf, rew_buf = torch.zeros((t_steps, n)), torch.zeros((t_steps, n))
    done_buf, val_buf = torch.zeros((t_steps, n)), torch.zeros((t_steps, n))
    scaler = RewardScaler(n, args.gamma)

    start = clock()
    next_obs = torch.from_numpy(envs.reset(seed=args.seed))
    agent.obs_norm.update(next_obs)
    next_done = torch.zeros(n)
    global_step, update = 0, 0
    train_eps: list[dict] = []
    best_key, best_eval, last_eval_t = None, {}, -math.inf
    meta_args = asdict(args)
    rows = []
    csv_file = open(run_dir / "progress.csv", "w", newline="")
    writer = csv.DictWriter(csv_file, fieldnames=CSV_FIELDS)
    writer.writeheader()

    def budget_fraction() -> float:
        f = global_step / args.total_timesteps
        if args.time_budget_s > 0:
            f = max(f, (clock() - start) / args.time_budget_s)
        return f

    def deterministic_eval() -> dict:
        act = lambda o: agent.act(torch.from_numpy(np.ascontiguousarray(o))).numpy()  # noqa: E731
        return summarize(first_episodes(act, eval_env))

    def save(path: Path, ev: dict) -> None:
        save_checkpoint(path, agent, course, params, cfg, meta_args,
                        {"global_step": global_step, "wall_s": clock() - start,
                         "update": update, "eval": ev})

    try:
        while budget_fraction() < 1.0:
            update += 1
            if args.anneal_lr:
                optimizer.param_groups[0]["lr"] = args.learning_rate * max(
                    1.0 - budget_fraction(), 0.02)
            # ---- rollout
            for step in range(t_steps):
                obs_buf[step] = next_obs
                done_buf[step] = next_done
                with torch.no_grad():
                    action, logprob, _, value = agent.get_action_and_value(next_obs)
                act_buf[step], logp_buf[step], val_buf[step] = action, logprob, value
                o, r, term, trunc, info = envs.step(action.numpy())
                done = term | trunc
                r = scaler(r, done)
                if trunc.any():  # bootstrap the time limit from the final observation
                    fin = torch.from_numpy(np.ascontiguousarray(info["final_obs"][trunc]))
                    with torch.no_grad():
                        r[trunc] += args.gamma * agent.get_value(fin).numpy()
                rew_buf[step] = torch.from_numpy(r.astype(np.float32))
                next_obs = torch.from_numpy(np.ascontiguousarray(o))
                next_done = torch.from_numpy(done.astype(np.float32))
                if info["episodes"] is not None:
                    train_eps.append(info["episodes"])
            global_step += batch_size
            # ---- advantages
            with torch.no_grad():
                next_value = agent.get_value(next_obs)
            advantages, returns = compute_gae(rew_buf, val_buf, done_buf, next_value,
                                              next_done, args.gamma, args.gae_lambda)
            b_obs, b_act = obs_buf.reshape(-1, d), act_buf.reshape(-1, 4)
            b_logp, b_adv = logp_buf.reshape(-1), advantages.reshape(-1)
            b_ret, b_val = returns.reshape(-1), val_buf.reshape(-1)
            # ---- update
            stats = {}
            for _ in range(args.update_epochs):
                perm = torch.randperm(batch_size)
                for s in range(0, batch_size, minibatch):
                    mb = perm[s:s + minibatch]
                    _, newlogp, entropy, newval = agent.get_action_and_value(b_obs[mb],
                                                                             b_act[mb])
                    loss, stats = ppo_loss(newlogp, b_logp[mb], b_adv[mb], newval, b_val[mb],
                                           b_ret[mb], entropy, args.clip_coef, args.vf_coef,
                                           args.ent_coef, args.clip_vloss, args.norm_adv)
                    optimizer.zero_grad()
                    loss.backward()
                    nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                    optimizer.step()
                if args.target_kl > 0 and stats["approx_kl"] > args.target_kl:
                    break
            agent.obs_norm.update(b_obs)  # after the update: rollouts and updates agree
            var_y = float(b_ret.var())
            explained = float("nan") if var_y == 0 else \
                1.0 - float((b_ret - b_val).var()) / var_y
            # ---- bookkeeping
            row = {"update": update, "global_step": global_step,
                   "wall_s": round(clock() - start, 2),
                   "sps": round(global_step / max(clock() - start, 1e-9)),
                   "lr": optimizer.param_groups[0]["lr"], "explained_var": explained,
                   "action_std": float(torch.exp(agent.actor_logstd.detach()).mean()),
                   **{k: stats.get(k) for k in ("pg_loss", "v_loss", "entropy", "approx_kl",
                                                "clipfrac")}}
            if train_eps:
                ep = {k: np.concatenate([e[k] for e in train_eps]) for k in EPISODE_FIELDS}
                row["ep_return"] = float(ep["return"].mean())
                row["ep_steps"] = float(ep["steps"].mean())
                fixed = ep["fixed_start"].astype(bool)
                if fixed.any():
                    s = summarize({k: v[fixed] for k, v in ep.items()})
                    row.update(train_completion=s["completion_rate"],
                               train_gates=s["mean_gates_passed"],
                               train_race_time_s=s["mean_race_time_s"])
                train_eps = []
            if clock() - last_eval_t >= args.eval_interval_s or budget_fraction() >= 1.0:
                ev = deterministic_eval()
                last_eval_t = clock()
                row.update(eval_completion=ev["completion_rate"],
                           eval_gates=ev["mean_gates_passed"],
                           eval_race_time_s=ev["mean_race_time_s"])
                key = (ev["completion_rate"], -(ev["mean_race_time_s"] or math.inf))
                if best_key is None or key > best_key:
                    best_key, best_eval = key, ev
                    save(run_dir / "best.pt", ev)
            writer.writerow(row)
            csv_file.flush()
            rows.append(row)
            if on_progress is not None:
                on_progress({**row, "fraction": min(budget_fraction(), 1.0)})
    finally:
        csv_file.close()
    save(run_dir / "last.pt", best_eval)
    if best_key is None:
        save(run_dir / "best.pt", {})
    plot_learning_curve(rows, run_dir / "learning_curve.png", f"PPO on {course.name}")
    return TrainResult(run_dir, run_dir / "best.pt", run_dir / "last.pt", global_step,
                       clock() - start, best_eval)


def plot_learning_curve(rows: list[dict], path: Path, title: str) -> None:
    """Completion rate and return against environment steps (matplotlib, Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def series(key):
        pts = [(r["global_step"], r[key]) for r in rows if r.get(key) is not None]
        return ([p[0] / 1e6 for p in pts], [p[1] for p in pts])
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(*series("train_completion"), label="training episodes from the start")
    axes[0].plot(*series("eval_completion"), "o-", label="deterministic evaluation")
    axes[0].set_ylabel("completion rate")
    axes[0].set_ylim(-0.02, 1.02)
    axes[0].legend(fontsize=8)
    axes[1].plot(*series("ep_return"))
    axes[1].set_ylabel("mean episode return")
    axes[2].plot(*series("train_race_time_s"), label="training")
    axes[2].plot(*series("eval_race_time_s"), "o-", label="evaluation")
    axes[2].set_ylabel("race time of completed races (s)")
    axes[2].legend(fontsize=8)
    for ax in axes:
        ax.set_xlabel("environment steps (millions)")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
