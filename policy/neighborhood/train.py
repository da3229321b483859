"""Train and evaluate seed 003's navigator: ``mavrace train dqn`` and ``mavrace eval dqn``.

Scenario ``N`` is the neighbourhood with ``N`` random drones (seed 003's three trainings:
the learner alone, with random drone 1, with random drones 1 and 2). Training runs
:func:`policy.dqn.train` on :class:`~policy.neighborhood.env.NeighborhoodEnv` with the joint
network, one process and one torch thread, and writes into the run folder the episode log
(``episodes.csv``), the learning curve (``learning_curve.png``) and the checkpoint
(``dqn_scenarioN.pt``), copied to ``--save``.

Evaluation flies the greedy policy for ``--episodes`` episodes with fixed seeds (disjoint
from the training seeds): in the vectorized environment by default, or with ``--sitl``
through the SITL and the autopilot in process (:mod:`policy.neighborhood.sitl_eval`), and
prints seed 003's Table III row plus the outcome counts.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import asdict, fields, replace
from pathlib import Path

import numpy as np
import torch

from missions.course import load_course
from policy import dqn
from policy.neighborhood.agent import JointNet, load_checkpoint, save_checkpoint
from policy.neighborhood.env import (CRASH, FENCE, GOAL, INNOCENT, TIMEOUT, EnvConfig,
                                     NeighborhoodEnv, config_for_airframe)

COURSE = "neighborhood"
AIRFRAME = "camquad"
WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights" / "dqn"  # apart from PPO .pt
EVAL_SEED0 = 10_000_000  # evaluation episode k uses seed EVAL_SEED0 + k
# seeds of the evaluations during training: apart from the final evaluation's and each other
PERIODIC_SEED0, RESELECT_SEED0 = EVAL_SEED0 // 2, EVAL_SEED0 // 2 + 1_000_000
MODEL_NAMES = {0: "1 Drone", 1: "2 Drones", 2: "3 Drones"}  # Table III: learner + random drones


class UsageError(ValueError):
    """A command-line argument is invalid."""


def scenario_course(scenario: int):
    if scenario not in (0, 1, 2):
        raise UsageError(f"--scenario must be 0, 1 or 2, got {scenario}")
    return load_course(COURSE).with_drones(scenario)


def default_weights(scenario: int) -> Path:
    return WEIGHTS_DIR / f"dqn_scenario{scenario}.pt"


# --------------------------------------------------------------------------- training
def train_scenario(scenario: int, args: dqn.Args, num_envs: int = 4, dueling: bool = False,
                   run_dir: Path | None = None, cfg: EnvConfig | None = None,
                   on_progress=None, random_start_prob: float = 0.5, eval_episodes: int = 20,
                   reselect_episodes: int = 100, threads: int = 1
                   ) -> tuple[Path, dqn.TrainResult]:
    """Train one scenario; returns the checkpoint path and the training result. Every
    ``args.eval_every`` steps the greedy network flies ``eval_episodes`` episodes from the
    start (seeds apart from the final evaluation's); the best one is kept, or with
    ``args.reselect_top`` the best of that many finalists flown again for
    ``reselect_episodes`` episodes on other seeds. ``threads``: torch's threads for the
    gradient steps (the environment steps on one)."""
    torch.set_num_threads(int(threads))
    course = scenario_course(scenario)
    cfg = cfg or config_for_airframe(AIRFRAME, random_start_prob=random_start_prob)
    env = NeighborhoodEnv(course, num_envs, cfg)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run_dir = Path(run_dir or Path("runs") / f"dqn-s{scenario}-seed{args.seed}-{stamp}")
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "args.json").write_text(json.dumps(
        {"scenario": scenario, "num_envs": num_envs, "dueling": dueling, **asdict(args),
         "env": asdict(cfg)}, indent=2) + "\n")

    def score(net, episodes: int = eval_episodes, seed0: int = PERIODIC_SEED0,
              what: str = "greedy evaluation") -> float:
        # greedy success rate, then mean return, from the start
        r = evaluate_env(net, cfg, scenario, episodes, num_envs, seed0=seed0)
        sys.stderr.write(f"{what}: {r['successes']}/{r['episodes']} goal, "
                         f"{r['crashes']} crashes, {r['fence_exits']} fence exits, "
                         f"{r['timeouts']} timeouts, mean reward {r['mean_reward']:.1f}\n")
        return r["success_rate"] * 1000.0 + r["mean_reward"]

    def rescore(net) -> float:
        return score(net, reselect_episodes, RESELECT_SEED0, "finalist")

    result = dqn.train(env, lambda e: JointNet(cfg.img_h, cfg.img_w, dueling=dueling), args,
                       on_progress=on_progress, log_csv=run_dir / "episodes.csv",
                       evaluate=score if eval_episodes else None,
                       reselect=rescore if eval_episodes and reselect_episodes else None)
    ckpt = run_dir / f"dqn_scenario{scenario}.pt"
    save_checkpoint(ckpt, result.q_network, cfg, scenario, result.args,
                    {"global_step": result.global_step, "episodes": result.episodes,
                     "wall_s": round(result.wall_s, 1), "num_envs": num_envs,
                     "evaluations": result.evaluations, "kept_step": result.best_step,
                     "reselections": result.reselections})
    dqn.plot_learning_curve(result.episode_log, run_dir / "learning_curve.png",
                            f"double DQN, neighbourhood, {scenario} random drone(s)"
                            if args.algorithm == "double" else f"DQN, {scenario} drone(s)",
                            marker_step=args.eps_decay_steps)
    return ckpt, result


# --------------------------------------------------------------------------- evaluation
def summarize(episodes: list[dict]) -> dict:
    """Table III's figures and the outcome counts of a list of episode dicts."""
    rewards = np.array([e["return"] for e in episodes], float)
    count = {o: sum(e["outcome"] == o for e in episodes)
             for o in (GOAL, CRASH, INNOCENT, FENCE, TIMEOUT)}
    n = len(episodes)
    return {"episodes": n, "successes": count[GOAL], "success_rate": count[GOAL] / max(n, 1),
            "crashes": count[CRASH] + count[INNOCENT], "innocent_crashes": count[INNOCENT],
            "fence_exits": count[FENCE], "timeouts": count[TIMEOUT],
            "mean_reward": float(rewards.mean()) if n else None,
            "max_reward": float(rewards.max()) if n else None,
            "min_reward": float(rewards.min()) if n else None}


def evaluate_env(net, cfg: EnvConfig, scenario: int, episodes: int = 100, num_envs: int = 4,
                 seed0: int = EVAL_SEED0) -> dict:
    """Greedy episodes ``seed0 .. seed0 + episodes - 1`` in the vectorized environment."""
    torch.set_num_threads(1)
    cfg = replace(cfg, random_start_prob=0.0)  # always from the course's start
    env = NeighborhoodEnv(scenario_course(scenario), min(num_envs, episodes), cfg)
    obs = env.reset(seed=0)
    nxt = 0
    active = np.zeros(env.num_envs, bool)
    for i in range(env.num_envs):
        one = env.set_episode(i, seed0 + nxt)
        for k in obs:
            obs[k][i] = one[k][0]
        active[i], nxt = True, nxt + 1
    done_eps: list[dict] = []
    while active.any():
        obs, _r, terminated, truncated, infos = env.step(dqn.greedy(net, obs))
        finished_rows = np.flatnonzero(terminated | truncated)
        for ep in infos["episodes"]:
            if ep["seed"] >= seed0:
                done_eps.append(ep)
        for i in finished_rows:
            if not active[i]:
                continue
            if nxt < episodes:
                one = env.set_episode(i, seed0 + nxt)
                for k in obs:
                    obs[k][i] = one[k][0]
                nxt += 1
            else:
                active[i] = False
    done_eps.sort(key=lambda e: e["seed"])
    res = summarize(done_eps)
    res["episode_list"] = done_eps
    return res


def table_iii(rows: list[tuple[str, dict]]) -> str:
    """Seed 003's Table III layout, plus the outcome counts."""
    out = ["| Model | Mean reward | Max reward | Min reward | Success rate | crashes (innocent) "
           "| fence exits | timeouts | episodes |", "|---|---|---|---|---|---|---|---|---|"]
    for name, r in rows:
        out.append(f"| {name} | {r['mean_reward']:.2f} | {r['max_reward']:.2f} | "
                   f"{r['min_reward']:.2f} | {r['success_rate'] * 100:.0f}% | {r['crashes']} "
                   f"({r['innocent_crashes']}) | {r['fence_exits']} | {r['timeouts']} | "
                   f"{r['episodes']} |")
    return "\n".join(out)


# --------------------------------------------------------------------------- commands
def _progress(row: dict) -> None:
    frac = row["fraction"]
    line = (f"[{'#' * int(frac * 30):<30}] {frac * 100:5.1f}% {row['global_step']:>7,} steps "
            f"{row['sps']:>4} steps/s eps {row['epsilon']:.2f} | ep {row['episode']} "
            f"{row['outcome']:<8} R {row['return']:8.1f} mean100 {row['mean_return_100']:7.1f}")
    if sys.stderr.isatty():
        sys.stderr.write("\r" + line[:150])
    elif row["episode"] % 20 == 0:
        sys.stderr.write(line + "\n")
    sys.stderr.flush()


def train_main(argv: list[str]) -> int:
    from policy.cli import _bool, _field_docs
    ap = argparse.ArgumentParser(prog="mavrace train dqn", description="Train seed 003's "
                                 "double-DQN neighbourhood navigator (policy/dqn.py).")
    ap.add_argument("--scenario", type=int, required=True, help="random drones: 0, 1 or 2")
    ap.add_argument("--num-envs", type=int, default=4, help="parallel environment copies")
    ap.add_argument("--dueling", type=_bool, default=False, help="dueling Q head")
    ap.add_argument("--random-start-prob", type=float, default=0.5,
                    help="share of training episodes started at a random clear point")
    ap.add_argument("--eval-episodes", type=int, default=20,
                    help="episodes of each greedy evaluation during training (with --eval-every)")
    ap.add_argument("--reselect-episodes", type=int, default=100,
                    help="episodes each finalist flies again at the end (with --reselect-top)")
    ap.add_argument("--pooling", choices=("sample", "rowmin", "min"), default="sample",
                    help="20x100 depth image from the 256x144 frame: one pixel per block, the "
                    "nearest of --pool-rows rows per block, or the block minimum "
                    "(policy/neighborhood/depth.py)")
    ap.add_argument("--pool-rows", type=int, default=3, help="rows per block with rowmin")
    ap.add_argument("--threads", type=int, default=1, help="torch threads of the learner")
    ap.add_argument("--run-dir", type=Path, default=None, help="run folder (default runs/...)")
    ap.add_argument("--save", type=Path, default=None,
                    help="copy the checkpoint here (e.g. policy/weights/dqn/dqn_scenario0.pt)")
    docs = _field_docs(dqn.Args)
    for f in fields(dqn.Args):
        kind = {"int": int, "float": float, "bool": _bool, "str": str}[f.type]
        ap.add_argument("--" + f.name.replace("_", "-"), dest=f.name, type=kind,
                        default=f.default, help=f"{docs.get(f.name, '')} (default: {f.default})")
    ns = ap.parse_args(argv)
    scenario_course(ns.scenario)
    if ns.num_envs < 1:
        raise UsageError("--num-envs must be at least 1")
    if ns.pool_rows < 1 or ns.threads < 1:
        raise UsageError("--pool-rows and --threads must be at least 1")
    args = dqn.Args(**{f.name: getattr(ns, f.name) for f in fields(dqn.Args)})
    cfg = config_for_airframe(AIRFRAME, random_start_prob=ns.random_start_prob,
                              pooling=ns.pooling, pool_rows=ns.pool_rows)
    ckpt, res = train_scenario(ns.scenario, args, ns.num_envs, ns.dueling, ns.run_dir,
                               cfg=cfg, on_progress=_progress, eval_episodes=ns.eval_episodes,
                               reselect_episodes=ns.reselect_episodes, threads=ns.threads)
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    tail = res.episode_log[-100:]
    print(f"trained scenario {ns.scenario} for {res.global_step:,} steps ({res.episodes} "
          f"episodes) in {res.wall_s:.0f} s; checkpoint {ckpt}")
    if tail:
        print(f"last {len(tail)} training episodes: goal {sum(e['outcome'] == GOAL for e in tail)},"
              f" mean return {np.mean([e['return'] for e in tail]):.1f}")
    if res.evaluations:
        print("greedy evaluations (step: score = 1000 x success rate + mean return): "
              + ", ".join(f"{s}: {v:.0f}" for s, v in res.evaluations)
              + f"; kept the network of step {res.best_step}")
    if res.reselections:
        print(f"finalists flown again for {ns.reselect_episodes} episodes (step: score -> "
              f"again): " + ", ".join(f"{s}: {a:.0f} -> {b:.0f}" for s, a, b in res.reselections))
    if ns.save is not None:
        ns.save.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(ckpt, ns.save)
        print(f"saved {ns.save}")
    return 0


def eval_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="mavrace eval dqn", description="Evaluate a seed 003 "
                                 "navigator: Table III (success, crashes, timeouts, rewards).")
    ap.add_argument("--scenario", type=int, required=True, help="random drones: 0, 1 or 2")
    ap.add_argument("--checkpoint", type=Path, default=None,
                    help="default policy/weights/dqn/dqn_scenarioN.pt")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--sitl", action="store_true",
                    help="fly each episode through the SITL and the autopilot (in process)")
    ap.add_argument("--seed0", type=int, default=EVAL_SEED0, help="first episode seed")
    ap.add_argument("--max-sim-s", type=float, default=150.0, help="SITL episode time limit")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    ns = ap.parse_args(argv)
    scenario_course(ns.scenario)
    if ns.episodes < 1:
        raise UsageError("--episodes must be at least 1")
    ckpt = ns.checkpoint or default_weights(ns.scenario)
    if ns.json is not None:
        ns.json.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if ns.sitl:
        from policy.neighborhood.sitl_eval import evaluate_sitl
        res = evaluate_sitl(ckpt, ns.scenario, ns.episodes, ns.seed0, ns.max_sim_s,
                            on_episode=lambda e: print(f"  episode {e['seed']}: {e['outcome']}"
                                                       f", R {e['return']:.1f}, "
                                                       f"{e['sim_time_s']:.1f} s",
                                                       file=sys.stderr, flush=True),
                            partial_json=ns.json)
    else:
        net, cfg, _ = load_checkpoint(ckpt)
        res = evaluate_env(net, cfg, ns.scenario, ns.episodes, seed0=ns.seed0)
    res.update({"scenario": ns.scenario, "checkpoint": str(ckpt),
                "mode": "sitl" if ns.sitl else "env", "wall_s": round(time.perf_counter() - t0, 1)})
    where = "SITL + autopilot" if ns.sitl else "vectorized env"
    print(f"scenario {ns.scenario} ({ns.scenario} random drone(s)), {res['episodes']} episodes "
          f"in the {where}, {ckpt}:")
    print(table_iii([(MODEL_NAMES[ns.scenario], res)]))
    if ns.json is not None:
        ns.json.parent.mkdir(parents=True, exist_ok=True)
        ns.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0
