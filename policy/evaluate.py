"""Evaluation in the vectorized environment: seed 002's measures (section 3.2).

Every episode starts from the course's start pose on the ground (with the configured start
jitter and domain randomization, so episodes differ) and the policy acts deterministically
(its mean action) unless told otherwise. Measures over ``episodes`` episodes:
completion rate, gates passed, total reward, trajectory length (steps and metres) and race
time (lift-off to the last gate, completed episodes only), plus how the others ended.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable

import numpy as np

from missions.course import Course
from policy.env.params import QuadParams
from policy.env.racing import EPISODE_FIELDS, EnvConfig, RacingEnv


def first_episodes(act: Callable[[np.ndarray], np.ndarray], env: RacingEnv,
                   max_steps: int | None = None) -> dict[str, np.ndarray]:
    """Run ``env`` until each of its drones has ended one episode; their statistics
    (``EPISODE_FIELDS`` arrays of length ``env.n``)."""
    n = env.n
    out = {k: np.zeros(n, dtype=float) for k in EPISODE_FIELDS}
    done = np.zeros(n, bool)
    obs = env.reset()
    limit = max_steps or int(math.ceil(env.cfg.max_episode_s / env.cfg.dt_s)) + 1
    for _ in range(limit):
        obs, _, _, _, info = env.step(act(obs))
        ep = info["episodes"]
        if ep is not None:
            idx = ep["index"]
            new = ~done[idx]
            for k in EPISODE_FIELDS:
                out[k][idx[new]] = ep[k][new]
            done[idx[new]] = True
            if done.all():
                break
    if not done.all():
        raise RuntimeError("episodes did not end within the time limit")
    return out


def summarize(ep: dict[str, np.ndarray]) -> dict[str, float]:
    n = len(ep["return"])
    fin = ep["finished"].astype(bool)
    rt = ep["race_time_s"][fin]

    def stat(x):
        return (float(np.mean(x)), float(np.std(x))) if len(x) else (None, None)
    race_mean, race_std = stat(rt)
    steps_mean, steps_std = stat(ep["steps"][fin])
    len_mean, len_std = stat(ep["length_m"][fin])
    return {"episodes": n, "completion_rate": float(fin.mean()),
            "mean_gates_passed": float(ep["gates"].mean()),
            "mean_reward": float(ep["return"].mean()), "std_reward": float(ep["return"].std()),
            "mean_race_time_s": race_mean, "std_race_time_s": race_std,
            "best_race_time_s": float(rt.min()) if len(rt) else None,
            "mean_trajectory_steps": steps_mean, "std_trajectory_steps": steps_std,
            "mean_trajectory_length_m": len_mean, "std_trajectory_length_m": len_std,
            "crashed": int(ep["crashed"].sum()), "missed_gate": int(ep["missed"].sum()),
            "left_map": int(ep["out"].sum()),
            "timeouts": int(ep["timeout"].sum())}


def evaluation_config(cfg: EnvConfig, randomize: bool = True) -> EnvConfig:
    """The training config with every episode from the fixed start and no buffer."""
    init = replace(cfg.init, fixed=1.0, airborne=0.0, buffer=0.0)
    out = replace(cfg, init=init)
    if not randomize:
        from policy.env.params import Randomization
        out = replace(out, randomization=Randomization.none())
    return out


def evaluate(act: Callable[[np.ndarray], np.ndarray], course: Course, params: QuadParams,
             cfg: EnvConfig, episodes: int = 1000, seed: int = 12345, randomize: bool = True,
             batch: int = 1000) -> dict[str, float]:
    """Seed 002's measures over ``episodes`` episodes from the start (in batches of at most
    ``batch`` parallel drones)."""
    eval_cfg = evaluation_config(cfg, randomize)
    parts = []
    left, k = episodes, 0
    while left > 0:
        m = min(batch, left)
        env = RacingEnv(course, params, eval_cfg, num_envs=m, seed=seed + 7919 * k)
        parts.append(first_episodes(act, env))
        left -= m
        k += 1
    ep = {key: np.concatenate([p[key] for p in parts]) for key in EPISODE_FIELDS}
    out = summarize(ep)
    out.update({"course": course.name, "seed": seed, "randomized": randomize})
    return out


def record_tracks(act: Callable[[np.ndarray], np.ndarray], course: Course, params: QuadParams,
                  cfg: EnvConfig, races: int = 5, seed: int = 7) -> list[np.ndarray]:
    """Positions (K, 3) and speeds of ``races`` first episodes from the start, each
    ``(K, 4)``: north, east, down, speed."""
    env = RacingEnv(course, params, evaluation_config(cfg), num_envs=races, seed=seed)
    obs = env.reset()
    q = env.quad
    rows = [[np.r_[q.pos[:, i], 0.0]] for i in range(races)]
    done = np.zeros(races, bool)
    for _ in range(int(math.ceil(cfg.max_episode_s / cfg.dt_s)) + 1):
        obs, _, _, _, info = env.step(act(obs))
        ep = info["episodes"]
        ended = {} if ep is None else {int(j): m for m, j in enumerate(ep["index"])}
        for i in np.flatnonzero(~done):
            if i in ended:
                m = ended[i]
                rows[i].append(np.r_[ep["pos"][:, m], np.linalg.norm(ep["vel"][:, m])])
                done[i] = True
            else:
                rows[i].append(np.r_[q.pos[:, i], np.linalg.norm(q.vel[:, i])])
        if done.all():
            break
    return [np.array(r) for r in rows]


def plot_tracks(tracks: list[np.ndarray], course: Course, path, title: str) -> None:
    """Top view (east right, north up) of the tracks coloured by speed, with the gates."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    vmax = max(float(t[:, 3].max()) for t in tracks)
    for t in tracks:
        sc = ax.scatter(t[:, 1], t[:, 0], c=t[:, 3], s=4, cmap="viridis", vmin=0, vmax=vmax)
    for k, g in enumerate(course.gates):
        yaw = math.radians(g.yaw_deg)
        rn, re = -math.sin(yaw), math.cos(yaw)  # the gate's right axis, north and east
        hw = g.width_m / 2
        ax.plot([g.east_m - re * hw, g.east_m + re * hw], [g.north_m - rn * hw, g.north_m + rn * hw],
                "r-", lw=3)
        ax.annotate(str(k), (g.east_m, g.north_m), textcoords="offset points", xytext=(6, 6),
                    color="r")
    s = course.start
    ax.plot([s.east_m], [s.north_m], "k^", ms=8, label="start")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.colorbar(sc, ax=ax, label="speed (m/s)", shrink=0.8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
