"""The shipped policies (policy/weights/*.pt): their metadata, and races flown in the
training environment that the referee, replaying the same trajectories, also calls complete."""
from __future__ import annotations

from pathlib import Path

import pytest

from missions.course import load_course
from policy.checkpoint import load_checkpoint
from policy.evaluate import evaluation_config
from policy.env.racing import RacingEnv
from sitl.referee import Referee
from sitl.world import World

WEIGHTS = sorted((Path(__file__).resolve().parent.parent / "policy" / "weights").glob("*.pt"))


@pytest.mark.parametrize("path", WEIGHTS, ids=lambda p: p.stem)
def test_shipped_policy_races_as_the_referee_sees_it(path):
    pol = load_checkpoint(path)
    meta = pol.meta
    assert path.stat().st_size < 1_000_000
    assert meta["course"]["name"] == path.stem and meta["git"]["commit"]
    assert meta["obs_spec"]["dim"] == pol.agent.obs_dim == pol.config.obs.dim
    course = load_course(path.stem)
    env = RacingEnv(course, pol.params, evaluation_config(pol.config), num_envs=20, seed=99)
    obs = env.reset()
    tracks = [[(env.quad.pos[:, i].copy(), env.quad.vel[:, i].copy(), True)]
              for i in range(env.n)]
    result = {}
    for _ in range(int(pol.config.max_episode_s / pol.config.dt_s) + 1):
        obs, _, _, _, info = env.step(pol.act(obs))
        ep = info["episodes"]
        ended = {} if ep is None else {int(j): m for m, j in enumerate(ep["index"])}
        for i in range(env.n):
            if i in result:
                continue
            if i in ended:
                m = ended[i]
                tracks[i].append((ep["pos"][:, m], ep["vel"][:, m], False))
                result[i] = (bool(ep["finished"][m]), float(ep["race_time_s"][m]))
            else:
                tracks[i].append((env.quad.pos[:, i].copy(), env.quad.vel[:, i].copy(),
                                  bool(env.quad.on_ground[i])))
        if len(result) == env.n:
            break
    assert len(result) == env.n
    dt_us = int(round(pol.config.dt_s * 1e6))
    completed = 0
    for i, (finished, race_time) in result.items():
        ref = Referee(course, World(course), pol.params.collision_radius_m)
        for k, (p, v, ground) in enumerate(tracks[i]):
            ref.update(k * dt_us, p.astype(float), v.astype(float), on_ground=ground)
        res = ref.result()
        assert res.completed == finished
        if finished:
            assert res.collisions == 0 and res.gates_missed == 0  # the race clocks agree to a step (lift-off is sampled per step here)
            assert abs(res.race_time_s - race_time) <= 2 * pol.config.dt_s
            completed += 1
    assert completed >= 18
