"""Training-course augmentation (an addition to seed 004, off by default).

track11-train is flown clockwise: every bend turns right, and every gate centre is 2.5 m
up. track11-test has left-hand kinks and centres between 2.0 m and 3.0 m. With
``augment='mirror'`` half of the training drones fly a mirror image of the training course
(east -> -east, yaw -> -yaw: the same gates in the same order, every bend turning left) whose
gate heights are jittered by up to ``height_jitter_m`` (one draw per run, seeded). The test
course is never used. :class:`MultiCourseEnv` steps one :class:`~policy.track11.env.Track11Env`
per course behind :mod:`policy.dqn`'s vectorized API.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from missions.course import Course, Fence
from policy.track11.env import EnvConfig, Track11Env

AUGMENTS = ("none", "mirror")


def mirrored(course: Course, height_jitter_m: float = 0.0, seed: int = 0) -> Course:
    """The course reflected across its north axis, gate heights jittered uniformly."""
    rng = np.random.default_rng(seed)
    gates = tuple(replace(g, east_m=-g.east_m, yaw_deg=-g.yaw_deg,
                          down_m=g.down_m + float(rng.uniform(-height_jitter_m,
                                                              height_jitter_m)))
                  for g in course.gates)
    fence = course.fence
    if fence is not None:
        fence = Fence(polygon_ne_m=tuple((n, -e) for n, e in reversed(fence.polygon_ne_m)),
                      min_alt_m=fence.min_alt_m, max_alt_m=fence.max_alt_m)
    start = replace(course.start, east_m=-course.start.east_m, yaw_deg=-course.start.yaw_deg)
    return replace(course, name=course.name + "-mirror", gates=gates, fence=fence,
                   start=start)


class MultiCourseEnv:
    """Several courses, ``num_envs`` drones split evenly among them, one vectorized API."""

    def __init__(self, courses: list[Course], config: EnvConfig, num_envs: int, seed: int = 0):
        if num_envs < len(courses):
            raise ValueError("need at least one drone per course")
        sizes = [num_envs // len(courses) + (i < num_envs % len(courses))
                 for i in range(len(courses))]
        self.envs = [Track11Env(c, config, n, seed=seed + 7919 * i)
                     for i, (c, n) in enumerate(zip(courses, sizes))]
        self.cfg = config
        self._cuts = np.cumsum([0] + sizes)

    @property
    def num_envs(self) -> int:
        return int(self._cuts[-1])

    @property
    def n_actions(self) -> int:
        return self.envs[0].n_actions

    def observation_spec(self):
        return self.envs[0].observation_spec()

    def reset(self, seed: int | None = None) -> np.ndarray:
        return np.concatenate([e.reset(seed=None if seed is None else seed + 7919 * i)
                               for i, e in enumerate(self.envs)])

    def step(self, action: np.ndarray):
        action = np.asarray(action)
        parts = [e.step(action[a:b]) for e, a, b in zip(self.envs, self._cuts, self._cuts[1:])]
        obs = np.concatenate([p[0] for p in parts])
        reward = np.concatenate([p[1] for p in parts])
        term = np.concatenate([p[2] for p in parts])
        trunc = np.concatenate([p[3] for p in parts])
        info = {k: np.concatenate([p[4][k] for p in parts])
                for k in ("crossed", "hit", "timed_out", "missed", "target", "final_obs")}
        info["episodes"] = [ep for p in parts for ep in p[4]["episodes"]]
        return obs, reward, term, trunc, info
