"""Training environment speed: the batched racing env (policy/env), 4096 drones on circle8,
one process, one thread. Counts what a training step costs without the network: action
mapping, dynamics (4 sub-steps), referee geometry, rewards, observations and resets.

    .venv/bin/python -m bench.bench_policy_env [--envs 4096] [--steps 300] [--repeats 3]

Two action streams: near hover (noise 0.1: drones drift, few episodes end) and wild (noise
0.5: most drones crash within a second or two, so resets are frequent). Best of the
repeats; also the dynamics step alone.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from missions.course import load_course
from policy.env.params import load_params
from policy.env.racing import EnvConfig, RacingEnv


def run(envs: int = 4096, steps: int = 300, repeats: int = 3, course: str = "circle8") -> dict:
    env = RacingEnv(load_course(course), load_params("racer5"), EnvConfig(), num_envs=envs,
                    seed=0)
    rng = np.random.default_rng(0)
    out = {"envs": envs, "course": course, "steps": steps}
    for name, noise in (("hover", 0.1), ("wild", 0.5)):
        acts = (rng.normal(size=(steps, envs, 4)) * noise).astype(np.float32)
        best, ended = float("inf"), 0
        for _ in range(repeats):
            env.reset(seed=1)
            n_end = 0
            t0 = time.perf_counter()
            for k in range(steps):
                _, _, term, trunc, _ = env.step(acts[k])
                n_end += int((term | trunc).sum())
            wall = time.perf_counter() - t0
            if wall < best:
                best, ended = wall, n_end
        out[name] = {"steps_per_s": envs * steps / best, "ms_per_step": best / steps * 1e3,
                     "episodes_ended_per_step": ended / steps}
    cmd = env.cfg.action.commands(np.zeros((4, envs), np.float32))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            env.quad.step(cmd)
        best = min(best, time.perf_counter() - t0)
    out["dynamics_ms_per_step"] = best / steps * 1e3
    return out


def main() -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--course", default="circle8")
    a = ap.parse_args()
    r = run(a.envs, a.steps, a.repeats, a.course)
    for name in ("hover", "wild"):
        x = r[name]
        print(f"policy env, {r['envs']} drones on {r['course']}, {name} actions: "
              f"{x['steps_per_s']:,.0f} env steps/s ({x['ms_per_step']:.2f} ms per batched "
              f"step, {x['episodes_ended_per_step']:.1f} resets per step)")
    print(f"  dynamics alone (4 sub-steps): {r['dynamics_ms_per_step']:.2f} ms per batched step")
    return r


if __name__ == "__main__":
    main()
