"""Training-course augmentation (an addition to seed 004, off by default).

track11-train is flown clockwise: every bend turns right, and every gate centre is 2.5 m
up. track11-test has left-hand kinks and centres between 2.0 m and 3.0 m. With
``augment='mirror'`` half of the training drones fly a mirror image of the training course
(east -> -east, yaw -> -yaw: the same gates in the same order, every bend turning left) whose
gate heights are jittered by up to ``height_jitter_m`` (one draw per run, seeded). With
``augment='jitter'`` (:class:`JitteredCourseEnv`) the drones fly a new variant of the course
every ``JITTER_EVERY_STEPS`` decisions: every gate moved by up to ``JITTER_POS_M`` north and
east, turned by up to ``JITTER_YAW_DEG`` and raised or lowered by up to ``height_jitter_m``
(the course itself one time in ``JITTER_BASE_EVERY``; the jitter grows from nothing as
:func:`policy.track11.env.curriculum`): the same loop with irregular spacing, bends and
heights. With ``augment='loops'`` the variant is a new random loop instead
(:func:`random_loop`): as many gates on a closed curve of random shape, stretched into an oval
with tight ends and flown the same way round, each gap between consecutive gates the course's
own stretched or shrunk at random (``LOOP_GAP_RANGE``), each gate turned at random between its
incoming and outgoing legs, so the drone meets sharp bends, kinks of the other sign, gates seen
from the side, and near and far next gates. The test course is never used.
:class:`MultiCourseEnv` steps one :class:`~policy.track11.env.Track11Env` per course behind
:mod:`policy.dqn`'s vectorized API.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from missions.course import Course, Fence
from policy.track11.env import (CURRICULUM_RAMP_STEPS, CURRICULUM_START_STEPS, EnvConfig,
                                Track11Env, curriculum)

AUGMENTS = ("none", "mirror", "jitter", "loops")
JITTER_VARIANTS = 3  # fixed variants that model selection flies beside the course
JITTER_POS_M, JITTER_YAW_DEG = 1.0, 15.0
JITTER_EVERY_STEPS = 256  # one PPO rollout
JITTER_BASE_EVERY = 4
# random loops: r(phi) = R (1 + a2 cos(2 phi + p2) + a3 cos(3 phi + p3)), a_k up to these (a2 =
# 0.3 already pinches a waist whose sides curve the other way); the gate's yaw lies a uniform
# fraction w of the way from its incoming leg's bearing to its outgoing one's (w = 1/2 at
# curriculum 0, anywhere in [0, 1] at full size)
LOOP_A2, LOOP_A3 = 0.3, 0.15
LOOP_ASPECT = 2.5  # the loop's length over its width before the harmonics, up to
LOOP_MIN_GAP_M = 3.5  # every two gate centres at least this far apart (else drawn again)
LOOP_GAP_RANGE = (0.8, 1.3)  # each gap between consecutive gates: the course's times this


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


def jittered(course: Course, seed: int, pos_m: float = JITTER_POS_M,
             yaw_deg: float = JITTER_YAW_DEG, height_m: float = 0.5) -> Course:
    """The course with every gate moved, turned and raised at random (uniform, seeded)."""
    rng = np.random.default_rng(seed)
    gates = tuple(replace(g, north_m=g.north_m + float(rng.uniform(-pos_m, pos_m)),
                          east_m=g.east_m + float(rng.uniform(-pos_m, pos_m)),
                          yaw_deg=g.yaw_deg + float(rng.uniform(-yaw_deg, yaw_deg)),
                          down_m=g.down_m + float(rng.uniform(-height_m, height_m)))
                  for g in course.gates)
    return replace(course, name=f"{course.name}-jitter{seed}", gates=gates)


def jitter_courses(course: Course, height_jitter_m: float, seed: int) -> list[Course]:
    """The course and the ``JITTER_VARIANTS`` jittered variants a run of ``seed`` is
    selected on (drawn apart from the ones it trains on)."""
    return [course] + [jittered(course, 1000 * seed + k, height_m=height_jitter_m)
                       for k in range(1, JITTER_VARIANTS + 1)]


def _bearing_deg(d_ne: np.ndarray) -> float:
    return math.degrees(math.atan2(d_ne[1], d_ne[0]))


def _wrap_deg(a: float) -> float:
    # missions.frames.wrap_pi in degrees, kept in degrees so the loops of the recorded runs
    # come out bit for bit
    return (a + 180.0) % 360.0 - 180.0


def _turn_sign(course: Course) -> float:
    """+1 when the course is flown clockwise seen from above (the heading grows), else -1."""
    p = np.array([(g.north_m, g.east_m) for g in course.gates])
    q = np.roll(p, -1, axis=0)
    # shoelace area in (north, east) axes: positive for a clockwise loop seen from above
    return 1.0 if float(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1])) > 0 else -1.0


def random_loop(course: Course, seed: int, scale: float = 1.0,
                height_m: float = 0.5) -> Course:
    """A random closed loop with ``course``'s gates (sizes, count, turning direction, centre),
    of random shape, orientation, spacing and gate heights; at ``scale`` 0 a circle with the
    course's spacing and tangent gates, at 1 the full randomness (module docstring)."""
    rng = np.random.default_rng(seed)
    g0 = course.gates
    n = len(g0)
    ne = np.array([(g.north_m, g.east_m) for g in g0])
    gaps = np.linalg.norm(np.roll(ne, -1, axis=0) - ne, axis=1)  # gate i -> i + 1
    lo, hi = (1.0 + scale * (b - 1.0) for b in LOOP_GAP_RANGE)
    sign = _turn_sign(course)
    phi = np.linspace(0.0, 2 * math.pi, 721)
    for _ in range(100):
        gap = gaps * rng.uniform(lo, hi, n)
        a2, a3 = rng.uniform(0, scale * LOOP_A2), rng.uniform(0, scale * LOOP_A3)
        p2, p3, rot = rng.uniform(0, 2 * math.pi, 3)
        r = 1.0 + a2 * np.cos(2 * phi + p2) + a3 * np.cos(3 * phi + p3)
        # the angle from north towards east grows along a clockwise loop (seen from above)
        ang = sign * phi
        # stretched along one axis by up to LOOP_ASPECT (an oval with tight ends), then turned
        e = math.sqrt(rng.uniform(1.0, 1.0 + scale * (LOOP_ASPECT - 1.0)))
        x, y = r * np.cos(ang) * e, r * np.sin(ang) / e
        curve = np.stack([x * math.cos(rot) - y * math.sin(rot),
                          x * math.sin(rot) + y * math.cos(rot)], axis=1)
        seg = np.linalg.norm(np.diff(curve, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        # unit-radius curve scaled so its length is the sum of the gaps
        k = float(gap.sum()) / arc[-1]
        s_at = np.concatenate([[0.0], np.cumsum(gap[:-1])]) / k
        pts = np.stack([np.interp(s_at, arc, curve[:, 0]), np.interp(s_at, arc, curve[:, 1])],
                       axis=1) * k + ne.mean(axis=0)
        d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(n) * 1e9
        if d.min() >= LOOP_MIN_GAP_M:
            break
    else:  # a course too crowded for its gaps (never for track11's: tests)
        raise ValueError(f"{course.name}: no random loop with gates {LOOP_MIN_GAP_M} m apart "
                         "in 100 draws")
    gates = []
    for i, g in enumerate(g0):
        b_in = _bearing_deg(pts[i] - pts[i - 1])
        b_out = _bearing_deg(pts[(i + 1) % n] - pts[i])
        w = 0.5 + scale * float(rng.uniform(-0.5, 0.5))
        yaw = b_in + w * _wrap_deg(b_out - b_in)
        gates.append(replace(g, north_m=float(pts[i, 0]), east_m=float(pts[i, 1]),
                             yaw_deg=float(_wrap_deg(yaw)),
                             down_m=g.down_m + scale * float(rng.uniform(-height_m, height_m))))
    mid = (pts[-1] + pts[0]) / 2.0
    start = replace(course.start, north_m=float(mid[0]), east_m=float(mid[1]),
                    yaw_deg=_bearing_deg(pts[0] - pts[-1]))
    return replace(course, name=f"{course.name}-loop{seed}", gates=tuple(gates), start=start)


def loop_courses(course: Course, height_jitter_m: float, seed: int) -> list[Course]:
    """The course and the ``JITTER_VARIANTS`` random loops a run of ``seed`` is selected on."""
    return [course] + [random_loop(course, 1000 * seed + k, height_m=height_jitter_m)
                       for k in range(1, JITTER_VARIANTS + 1)]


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


class JitteredCourseEnv:
    """``num_envs`` drones on one course that is swapped for a fresh jittered variant (or,
    ``variant='loops'``, a fresh random loop) every ``every`` decisions. At a swap every
    drone still flying is cut off as a time limit (``truncated``, its last observation in
    ``info["final_obs"]``, so the learner bootstraps it) and re-spawned on the new course."""

    def __init__(self, course: Course, config: EnvConfig, num_envs: int, seed: int = 0,
                 height_jitter_m: float = 0.5, every: int = JITTER_EVERY_STEPS,
                 start_steps: int = CURRICULUM_START_STEPS,
                 ramp_steps: int = CURRICULUM_RAMP_STEPS, variant: str = "jitter"):
        if variant not in ("jitter", "loops"):
            raise ValueError(f"unknown variant {variant!r} (expected jitter or loops)")
        self.variant = variant
        self.base, self.cfg, self.n, self.every = course, config, num_envs, every
        self.start_steps, self.ramp_steps = start_steps, ramp_steps
        self.height_jitter_m = height_jitter_m
        self.rng = np.random.default_rng([seed, 2])
        self.env = Track11Env(course, config, num_envs, seed=seed)
        self._steps = 0
        self.swaps = 0

    @property
    def num_envs(self) -> int:
        return self.n

    @property
    def n_actions(self) -> int:
        return self.env.n_actions

    def observation_spec(self):
        return self.env.observation_spec()

    def reset(self, seed: int | None = None) -> np.ndarray:
        return self.env.reset(seed=seed)

    def scale(self) -> float:
        """The jitter's size now, 0 .. 1 of full (the curriculum)."""
        return curriculum(self.env.env_steps, self.start_steps, self.ramp_steps)

    def _next_course(self) -> Course:
        k = self.scale()
        if k == 0.0 or self.rng.integers(JITTER_BASE_EVERY) == 0:
            return self.base
        if self.variant == "loops":
            return random_loop(self.base, int(self.rng.integers(2 ** 31)), scale=k,
                               height_m=self.height_jitter_m)
        return jittered(self.base, int(self.rng.integers(2 ** 31)), pos_m=k * JITTER_POS_M,
                        yaw_deg=k * JITTER_YAW_DEG, height_m=k * self.height_jitter_m)

    def step(self, action: np.ndarray):
        obs, reward, term, trunc, info = self.env.step(action)
        self._steps += 1
        if self._steps % self.every == 0:
            self.swaps += 1
            steps = self.env.env_steps  # the start-turn curriculum goes on where it was
            self.env = Track11Env(self._next_course(), self.cfg, self.n,
                                  seed=int(self.rng.integers(2 ** 31)))
            self.env.env_steps = steps
            trunc = trunc | ~term
            obs = self.env.reset()
        return obs, reward, term, trunc, info
