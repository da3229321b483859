"""The batched racing environment: N drones racing one course, stepped together.

Per step (a template in the spirit of gym-pybullet-drones' ``step``): actions -> commands
(:class:`~policy.env.spec.ActionSpec`), dynamics (:class:`~policy.env.dynamics.QuadBatch`),
referee geometry (:mod:`policy.env.geometry`: gate passage, bars, obstacles, ground, fence),
rewards (:mod:`policy.env.rewards`), observations (:func:`policy.env.observation.observe`),
then automatic resets of the finished episodes.

Episodes (seed 002 sections 2.4-2.6): a collision (gate bars, obstacles, a hard ground
contact) or leaving the geofence gives ``collision_reward`` and ends the episode; passing the
last gate (all laps) gives ``finish_reward`` and ends it; ``max_episode_s`` truncates it.
An addition to the paper (``end_on_miss``): missing the next gate - crossing its plane
beside the opening, near the frame, or flying back through it - is treated like a
collision. Without it the gate-distance reward (eq. 1) has a trap: a drone that slipped
under a gate hovers there, as close to the centre as the bars allow, forever.
Starts are drawn per episode (:class:`InitSpec`): the course's start pose on the ground, a
hover at the centre of a random segment (start -> gate 0, gate k-1 -> gate k), or a state
from the initial-state buffer (states stored just after gate passages). Dynamics parameters
are drawn per episode (:class:`~policy.env.params.Randomization`).

Race clock as the referee's: it starts at lift-off (from a ground start) or at the start of
the episode (airborne starts) and stops at the interpolated crossing of the last gate.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from missions.course import Course
from policy.env import geometry as geo
from policy.env.dynamics import QuadBatch, quat_from_euler, quat_rows
from policy.env.observation import corner_table, observe, race_gates
from policy.env.params import QuadParams, Randomization
from policy.env.rewards import RewardSpec, step_reward
from policy.env.spec import ActionSpec, ObsSpec

F32 = np.float32


@dataclass(frozen=True)
class InitSpec:
    """Initial-state distribution: probabilities of the kinds of start (the rest of
    ``1 - fixed - airborne - buffer`` is segment hovers) and the buffer's size and filling.

    ``airborne``: above the start pose at ``airborne_alt_m`` (uniform), as an autopilot hands
    over after its take-off. Airborne and segment starts move at up to ``init_speed_mps``
    (uniform in a ball) and tilt up to ``init_tilt_deg`` in roll and pitch."""
    fixed: float = 0.3
    airborne: float = 0.1
    buffer: float = 0.0
    airborne_alt_m: tuple[float, float] = (0.5, 3.0)
    init_speed_mps: float = 1.5
    init_tilt_deg: float = 10.0
    buffer_size: int = 8192
    buffer_store_prob: float = 0.1  # chance that a gate passage is stored
    segment_jitter_m: float = 0.5  # uniform box half size around the segment centre
    segment_yaw_jitter_deg: float = 60.0  # about the direction to the next gate

    def __post_init__(self):
        shares = (self.fixed, self.airborne, self.buffer)
        if not (all(0 <= x <= 1 for x in shares) and sum(shares) <= 1):
            raise ValueError("init probabilities must be in [0, 1] and sum to at most 1")


@dataclass(frozen=True)
class EnvConfig:
    dt_s: float = 0.02  # control period (50 Hz)
    substeps: int = 4
    max_episode_s: float = 30.0
    # A miss ends the episode with the collision reward: flying past the next gate's plane
    # outside its opening but within miss_margin_m of its frame, or back through it.
    end_on_miss: bool = True
    miss_margin_m: float = 2.0
    obs: ObsSpec = field(default_factory=ObsSpec)
    action: ActionSpec = field(default_factory=ActionSpec)
    reward: RewardSpec = field(default_factory=RewardSpec)
    init: InitSpec = field(default_factory=InitSpec)
    randomization: Randomization = field(default_factory=Randomization)

    def to_json_dict(self) -> dict[str, Any]:
        return {"dt_s": self.dt_s, "substeps": self.substeps,
                "max_episode_s": self.max_episode_s, "end_on_miss": self.end_on_miss,
                "miss_margin_m": self.miss_margin_m, "obs": self.obs.to_json_dict(),
                "action": self.action.to_json_dict(), "reward": self.reward.to_json_dict(),
                "init": asdict(self.init), "randomization": self.randomization.to_json_dict()}


EPISODE_FIELDS = ("return", "gates", "finished", "crashed", "missed", "out", "timeout",
                  "race_time_s", "steps", "length_m", "fixed_start", "start_progress")


class RacingEnv:
    """``num_envs`` drones on ``course``. ``reset() -> obs`` (N, D); ``step(actions (N, 4))
    -> obs, reward, terminated, truncated, info``. ``info["final_obs"]`` (N, D) holds the
    last observation of the episodes that just ended (the returned ``obs`` of those rows is
    already the next episode's first); ``info["episodes"]`` their statistics (arrays named
    by ``EPISODE_FIELDS``, plus ``index`` of the drones and their final ``pos`` and ``vel``,
    (3, k)) or None."""

    def __init__(self, course: Course, params: QuadParams, config: EnvConfig = EnvConfig(),
                 num_envs: int = 1, seed: int = 0):
        self.course, self.params, self.cfg = course, params, config
        self.n = n = int(num_envs)
        self.geom = geo.compile_course(course).as_dtype(F32)
        gates = race_gates(course)
        self.k_total = len(gates)
        self.n_gates = len(course.gates)
        self.corners = corner_table(gates)  # (K + 1, 12)
        centers = np.array([g.center_ned_m for g in gates], F32)
        start = np.array(course.start.position_ned_m, F32)
        self.centers = np.vstack([centers, centers[-1:]])  # (K + 1, 3), last repeated
        self.seg_start = np.vstack([start[None], centers[:-1]])  # (K, 3)
        yaw = np.radians([g.yaw_deg for g in gates])
        self.normals = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], 1).astype(F32)
        self.widths = np.array([g.width_m for g in gates], F32)
        self.start = start
        self.quad = QuadBatch(n, params, config.dt_s, config.substeps, config.action.mode)
        self.rng = np.random.default_rng(seed)
        self.radius = F32(params.collision_radius_m)
        self.progress = np.zeros(n, np.int64)
        self.start_progress = np.zeros(n, np.int64)
        self.t = np.zeros(n, F32)
        self.steps = np.zeros(n, np.int64)
        self.race_start = np.full(n, np.nan, F32)
        self.floor_armed = np.zeros(n, bool)
        self.fixed_start = np.zeros(n, bool)
        self.ep_return = np.zeros(n, F32)
        self.length = np.zeros(n, F32)
        self.last_action = np.zeros((4, n), F32)
        self.obs_bias = np.zeros((3, n), F32)  # observed position - true position
        b = config.init.buffer_size
        self.buf = {"pos": np.zeros((3, b), F32), "vel": np.zeros((3, b), F32),
                    "quat": np.zeros((4, b), F32), "omega": np.zeros((3, b), F32),
                    "omega_dot": np.zeros((3, b), F32), "thrust": np.zeros(b, F32),
                    "motors": np.zeros((4, b), F32), "progress": np.zeros(b, np.int64)}
        self.buf_count = self.buf_next = 0
        self.obs_dim = config.obs.dim
        self._gc = None  # gate coordinates at the current positions

    # ------------------------------------------------------------------ resets
    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._reset(np.arange(self.n))
        return self._observe().T.copy()

    def _reset(self, idx: np.ndarray) -> None:
        k, rng, init, q = len(idx), self.rng, self.cfg.init, self.quad
        rand = self.cfg.randomization
        q.randomize(idx, rng, rand)
        u = rng.uniform(size=k)
        fixed = u < init.fixed
        air = (~fixed) & (u < init.fixed + init.airborne)
        use_buf = (~fixed) & (~air) & (u < init.fixed + init.airborne + init.buffer) \
            & (self.buf_count > 0)
        seg = ~(fixed | air | use_buf)
        pos = np.zeros((3, k), F32)
        vel = np.zeros((3, k), F32)
        yaw = np.zeros(k)
        progress = np.zeros(k, np.int64)
        hover_s = np.sqrt(self.params.hover_thrust_norm)
        thrust = np.zeros(k, F32)
        ground = np.zeros(k, bool)
        if fixed.any():
            m = int(fixed.sum())
            jit = rand.start_jitter_m * rng.uniform(-1, 1, size=(2, m))
            pos[:2, fixed] = self.start[:2, None] + jit
            pos[2, fixed] = min(self.start[2], 0.0)
            yaw[fixed] = np.radians(self.course.start.yaw_deg
                                    + rand.start_yaw_jitter_deg * rng.uniform(-1, 1, m))
            ground[fixed] = self.start[2] >= 0.0
            thrust[fixed] = np.where(ground[fixed], 0.0, hover_s)
        if seg.any():
            m = int(seg.sum())
            kk = rng.integers(0, self.k_total, size=m)
            mid = 0.5 * (self.seg_start[kk] + self.centers[kk]).T
            p = mid + init.segment_jitter_m * rng.uniform(-1, 1, size=(3, m))
            p[2] = np.minimum(p[2], -0.5)
            pos[:, seg] = p
            d = self.centers[kk].T - p
            yaw[seg] = np.arctan2(d[1], d[0]) + np.radians(init.segment_yaw_jitter_deg) * \
                rng.uniform(-1, 1, m)
            progress[seg] = kk
            thrust[seg] = hover_s
        if air.any():
            m = int(air.sum())
            pos[:2, air] = self.start[:2, None] + rand.start_jitter_m * rng.uniform(
                -1, 1, size=(2, m))
            pos[2, air] = -rng.uniform(*init.airborne_alt_m, size=m)
            yaw[air] = np.radians(self.course.start.yaw_deg
                                  + rand.start_yaw_jitter_deg * rng.uniform(-1, 1, m))
            thrust[air] = hover_s
        moving = seg | air
        tilt = np.zeros((2, k))
        if moving.any() and (init.init_speed_mps > 0 or init.init_tilt_deg > 0):
            m = int(moving.sum())
            d = rng.normal(size=(3, m))
            vel[:, moving] = d * (init.init_speed_mps * rng.uniform(0, 1, m) ** (1 / 3)
                                  / np.linalg.norm(d, axis=0))
            tilt[:, moving] = np.radians(init.init_tilt_deg) * rng.uniform(-1, 1, (2, m))
        quat = quat_from_euler(tilt[0], tilt[1], yaw)
        q.set_state(idx, pos, vel, quat, thrust=thrust, on_ground=ground)
        if use_buf.any():
            j = rng.integers(0, self.buf_count, size=int(use_buf.sum()))
            b, sub = self.buf, idx[use_buf]
            q.set_state(sub, b["pos"][:, j], b["vel"][:, j], b["quat"][:, j], b["omega"][:, j],
                        b["omega_dot"][:, j], b["thrust"][j], b["motors"][:, j],
                        np.zeros(len(j), bool))
            progress[use_buf] = b["progress"][j]
        self.progress[idx] = progress
        self.start_progress[idx] = progress
        self.t[idx] = 0.0
        self.steps[idx] = 0
        self.race_start[idx] = np.where(ground, np.nan, 0.0)
        self.floor_armed[idx] = -q.pos[2, idx] > self.geom.fence_min_alt_m
        self.fixed_start[idx] = fixed  # the ground start: what evaluation flies
        self.ep_return[idx] = 0.0
        self.length[idx] = 0.0
        self.last_action[:, idx] = 0.0
        if rand.obs_pos_bias_m > 0:
            d = rng.normal(size=(3, k))
            self.obs_bias[:, idx] = d * (rand.obs_pos_bias_m * rng.uniform(0, 1, k) ** (1 / 3)
                                         / np.linalg.norm(d, axis=0))
        else:
            self.obs_bias[:, idx] = 0.0
        self._gc = None

    def _store(self, idx: np.ndarray) -> None:
        """Put drones ``idx`` (just past a gate) into the initial-state buffer."""
        q, b, size = self.quad, self.buf, self.cfg.init.buffer_size
        for j in idx.tolist():
            s = self.buf_next
            for key, src in (("pos", q.pos), ("vel", q.vel), ("quat", q.quat),
                             ("omega", q.omega), ("omega_dot", q.omega_dot),
                             ("motors", q.motors)):
                b[key][:, s] = src[:, j]
            b["thrust"][s] = q.thrust[j]
            b["progress"][s] = self.progress[j]
            self.buf_next = (s + 1) % size
            self.buf_count = min(self.buf_count + 1, size)

    # ------------------------------------------------------------------ observation
    def _observe(self, idx: np.ndarray | None = None) -> np.ndarray:
        q = self.quad
        if idx is None:
            prog = self.progress
            pos, vel, quat, w, la = q.pos, q.vel, q.quat, q.omega, self.last_action
            bias = self.obs_bias
        else:
            prog = self.progress[idx]
            pos, vel, quat, w, la = (q.pos[:, idx], q.vel[:, idx], q.quat[:, idx],
                                     q.omega[:, idx], self.last_action[:, idx])
            bias = self.obs_bias[:, idx]
        rand = self.cfg.randomization
        if rand.obs_pos_bias_m > 0:  # what an estimator would report
            pos = pos + bias
        if rand.obs_vel_noise_mps > 0:
            vel = vel + F32(rand.obs_vel_noise_mps) * self.rng.standard_normal(vel.shape, F32)
        prog = np.minimum(prog, self.k_total - 1)
        rot = quat_rows(*quat)
        return observe(self.cfg.obs, pos, vel, rot, self.corners[prog].T,
                       self.corners[prog + 1].T, w, la)

    def _missed(self, code, tg, c0, c1, frac) -> np.ndarray:
        """(N,) the step missed the gate each drone was flying to (see ``end_on_miss``)."""
        miss = np.zeros(self.n, bool)
        if not self.cfg.end_on_miss:
            return miss
        miss |= code == geo.BACKWARD
        i = np.flatnonzero(code == geo.BESIDE)
        if len(i):
            g, f = tg[i], frac[tg[i], i]
            u = c0[1][g, i] + f * (c1[1][g, i] - c0[1][g, i])
            v = c0[2][g, i] + f * (c1[2][g, i] - c0[2][g, i])
            geom, m = self.geom, self.cfg.miss_margin_m
            reach_u = geom.half_w[g, 0] + geom.thickness[g, 0] + m
            reach_v = geom.half_h[g, 0] + geom.thickness[g, 0] + m
            miss[i] = (np.abs(u) < reach_u) & (np.abs(v) < reach_v)
        return miss

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray):
        cfg, q, geom, r = self.cfg, self.quad, self.geom, self.radius
        a = np.clip(np.asarray(actions, F32).T, -1.0, 1.0)
        if self._gc is None:
            self._gc = geo.gate_coordinates(geom, q.pos)
        c0 = self._gc
        p0 = q.pos.copy()
        q.step(cfg.action.commands(a))
        p1 = q.pos
        c1 = geo.gate_coordinates(geom, p1)
        codes, frac = geo.crossing_codes(geom, c0, c1, r)
        ar = np.arange(self.n)
        target = np.minimum(self.progress, self.k_total - 1)
        tg = target % self.n_gates
        code = codes[tg, ar]
        passed = code == geo.PASS
        crashed = (geo.bar_hits(geom, c1, r).any(axis=0) | (codes == geo.FRAME).any(axis=0)
                   | q.ground_impact | geo.obstacle_hits(geom, p1, r)
                   | ~np.isfinite(p1).all(axis=0))
        # rewards, against the gate targeted before this step
        gate = self.centers[target].T
        reward = step_reward(cfg.reward, p0, p1, gate, self.seg_start[target].T,
                             self.normals[target].T, self.widths[target], q.omega)
        # the race clock
        t0 = self.t.copy()
        lift = np.isnan(self.race_start) & ~np.isnan(q.liftoff_frac)
        self.race_start[lift] = t0[lift] + q.liftoff_frac[lift] * F32(cfg.dt_s)
        self.t += F32(cfg.dt_s)
        self.steps += 1
        self.length += np.sqrt(((p1 - p0) ** 2).sum(axis=0))
        self.progress += passed & ~crashed
        finished = (self.progress >= self.k_total) & ~crashed
        race_time = np.where(finished, t0 + frac[tg, ar] * F32(cfg.dt_s) - self.race_start,
                             np.nan)
        missed = self._missed(code, tg, c0, c1, frac) & ~crashed
        self.floor_armed |= -p1[2] > geom.fence_min_alt_m
        out = ~geo.fence_inside(geom, p1, self.floor_armed) & ~crashed & ~finished & ~missed
        rs = cfg.reward
        reward += rs.gate_reward * (passed & ~crashed)
        reward += rs.collision_reward * (crashed | out | missed) + rs.finish_reward * finished
        reward = reward.astype(F32)
        terminated = crashed | out | finished | missed
        truncated = (self.t >= F32(cfg.max_episode_s)) & ~terminated
        self.ep_return += reward
        self.last_action = a
        self._gc = c1
        store = passed & ~terminated
        if cfg.init.buffer > 0 and store.any():
            pick = np.flatnonzero(store & (self.rng.uniform(size=self.n)
                                           < cfg.init.buffer_store_prob))
            self._store(pick)
        obs = self._observe()
        done = terminated | truncated
        info: dict[str, Any] = {"final_obs": None, "episodes": None}
        if done.any():
            idx = np.flatnonzero(done)
            final = np.zeros((self.obs_dim, self.n), F32)
            final[:, idx] = obs[:, idx]
            info["final_obs"] = final.T
            info["episodes"] = {
                "return": self.ep_return[idx].copy(),
                "gates": (self.progress[idx] - self.start_progress[idx]).copy(),
                "finished": finished[idx], "crashed": crashed[idx], "missed": missed[idx],
                "out": out[idx],
                "timeout": truncated[idx], "race_time_s": race_time[idx],
                "steps": self.steps[idx].copy(), "length_m": self.length[idx].copy(),
                "fixed_start": self.fixed_start[idx].copy(),
                "start_progress": self.start_progress[idx].copy(), "index": idx,
                "pos": q.pos[:, idx].copy(), "vel": q.vel[:, idx].copy()}
            self._reset(idx)
            obs[:, idx] = self._observe(idx)
        return obs.T, reward, terminated, truncated, info
