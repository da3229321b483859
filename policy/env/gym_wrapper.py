"""A Gymnasium single-drone view of the racing environment, for Stable-Baselines3 and other
Gymnasium users.

``RacingGymEnv(course="circle8")`` is a ``gymnasium.Env`` with a ``Box`` observation
(``ObsSpec.dim`` float32) and a ``Box(-1, 1, (4,))`` action (:mod:`policy.env.spec`). It
runs one :class:`~policy.env.racing.RacingEnv` drone and turns the batched environment's
automatic reset into Gymnasium's ``terminated`` / ``truncated`` and ``reset`` protocol.
``info`` carries ``progress`` (gates done) and, at the end of an episode, ``episode``
statistics (``finished``, ``crashed``, ``race_time_s``...).
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from missions.course import Course, load_course
from policy.env.params import QuadParams, load_params
from policy.env.racing import EnvConfig, RacingEnv

OBS_BOUND = 1.0e4


class RacingGymEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, course: str | Course = "circle8", params: str | QuadParams = "racer5",
                 config: EnvConfig = EnvConfig()):
        super().__init__()
        self.course = load_course(course) if isinstance(course, str) else course
        self.params = load_params(params) if isinstance(params, str) else params
        self.config = config
        # Finite bounds far beyond any course (metres, m/s, rad/s): checkers want them.
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, (config.obs.dim,),
                                            np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._env = RacingEnv(self.course, self.params, config, num_envs=1, seed=0)
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        env_seed = int(self.np_random.integers(0, 2 ** 31 - 1))
        obs = self._env.reset(seed=env_seed)[0]
        self._needs_reset = False
        return obs.astype(np.float32), {"progress": int(self._env.progress[0])}

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("call reset() before step() (the episode has ended)")
        a = np.asarray(action, dtype=np.float32).reshape(1, 4)
        obs, reward, terminated, truncated, info = self._env.step(a)
        out: dict[str, Any] = {"progress": int(self._env.progress[0])}
        if info["episodes"] is not None:  # the batched env already began the next episode
            obs = info["final_obs"]
            ep = info["episodes"]
            out["episode"] = {k: (v[0].item() if hasattr(v[0], "item") else v[0])
                              for k, v in ep.items() if k != "index"}
            out["progress"] = int(ep["start_progress"][0] + ep["gates"][0])
            self._needs_reset = True
        return (obs[0].astype(np.float32), float(reward[0]), bool(terminated[0]),
                bool(truncated[0]), out)
