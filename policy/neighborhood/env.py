"""Seed 003's neighbourhood task as a vectorized numpy environment for :mod:`policy.dqn`.

A learner drone flies at a fixed altitude (the goal's, 3 m) from the course's start to its
goal through ``missions/neighborhood.yaml``, inside the course's fence, among 0, 1 or 2 random
drones. ``n`` copies step together (the interface in :mod:`policy.dqn`'s docstring).

World and sensors are the SITL's own code, so what the policy sees in training is what the
navigator sees in flight:

* geometry: :class:`sitl.world.World` per copy; the random drones are its
  :class:`sitl.world.RandomDroneSwarm` (same motion rule, same road regions);
* collisions: the referee's rule (``distance < collision_radius``) through
  :class:`sitl.referee.StaticGeometry` and the drone spheres, tested every sub-step;
* depth: the airframe's depth camera (256x144, its mount) at 20x100: by default the SITL
  camera's rays at one pixel per block (:mod:`policy.neighborhood.depth`, equal to the SITL
  frame at those pixels), the nearest of ``pool_rows`` rows per block at the block's centre
  column (``pooling="rowmin"``: small obstacles stay in view), or (``pooling="min"``) the full frame of
  :class:`sitl.camera.DepthRenderer` min-pooled by :func:`sitl.camera.downsample_depth`;
* attitude: level at constant yaw plus the tilt a multirotor needs for the commanded
  horizontal acceleration (thrust along ``a - g``), so the camera pitches as in flight.

Observation (seed 003, Sec. III-B.2): ``depth`` (1, 20, 100) uint8, z-depth / max range * 255;
``scalars`` (9,) float32: vx, vy (NED, / ``v_max``), distance to the goal (/ start distance),
angle to the goal relative to the heading (track angle, / pi), elevation angle to the goal
(/ pi/2), and the distances to the fence's four limits (north min, north max, east min, east
max of the fence polygon's bounds, / the fence's extent).

Actions (Sec. III-B.3, Fig. 4): 0 +dv north, 1 -dv north, 2 +dv east, 3 -dv east, 4 keep; the
velocity setpoint changes by ``dv`` (0.5 m/s) per step, each axis clipped to +-``v_max``. The
vehicle follows its setpoint with a first-order lag ``dv/dt = (v_sp - v) / tau`` where
``tau = 1 / MPC_XY_VEL_P_ACC`` of the airframe's parameters: the proportional velocity loop of
:mod:`autopilot.control.position`, whose integral and derivative terms are small. Each episode
draws its own ``tau`` within ``tau_jitter`` of that, so the policy does not rely on the exact lag.

Exploring starts (training only, ``random_start_prob``): a share of the episodes starts at a
random clear point of the fenced area instead of the course's start, so that epsilon-greedy
exploration meets the goal early; evaluation always starts at the course's start.

Rewards (Table II): +100 goal reached (within the goal's radius); -100 collision with an
obstacle or a random drone the learner could see, or leaving the fence; -10 "innocent"
collision (a random drone that was outside the learner's camera view at the last observation);
otherwise -1 + delta d_goal (the decrease of the distance to the goal: straight-line with
``shaping="euclid"``, along free paths with ``"path"``, :mod:`policy.neighborhood.pathdist`). Any collision, the
fence or the goal ends the episode; ``max_steps`` truncates it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from missions.course import Course, point_in_polygon
from missions.frames import rotmat_to_quat
from policy.neighborhood.depth import (SampledDepthRenderer, min_rows, sample_depth,
                                       sample_pixels)
from sitl.camera import CameraModel, DepthRenderer, downsample_depth, project_points
from sitl.referee import StaticGeometry
from sitl.world import RandomDroneSwarm, World

ACTIONS = ("north+", "north-", "east+", "east-", "keep")
N_SCALARS = 9
G_MPS2 = 9.80665

# outcomes of an episode
GOAL, CRASH, INNOCENT, FENCE, TIMEOUT = "goal", "crash", "innocent", "fence", "timeout"
REWARDS = {GOAL: 100.0, CRASH: -100.0, FENCE: -100.0, INNOCENT: -10.0}  # Table II


SAMPLED = ("sample", "rowmin")  # poolings that read some of the frame's pixels only
POOLINGS = ("min", *SAMPLED)


@dataclass(frozen=True)
class EnvConfig:
    """Task constants. The airframe-derived ones (``tau_s``, camera, radius) come from
    :func:`config_for_airframe`."""
    dt_s: float = 0.5  # decision period
    substeps: int = 5  # dynamics / collision sub-steps per decision
    dv_mps: float = 0.5  # velocity change of one action (seed 003)
    v_max_mps: float = 3.0  # setpoint limit per axis
    tau_s: float = 1.0 / 3.0  # velocity response time constant
    collision_radius_m: float = 0.30
    max_steps: int = 240  # 120 s
    start_jitter_m: float = 0.5  # uniform +- jitter of the start position, north and east
    tau_jitter: float = 0.3  # per episode tau is drawn uniformly in tau * (1 +- tau_jitter)
    random_start_prob: float = 0.0  # exploring starts: this share of episodes starts anywhere
    start_clearance_m: float = 1.5  # ... at least this far from obstacles and the fence
    img_h: int = 20
    img_w: int = 100
    camera_width_px: int = 256
    camera_height_px: int = 144
    camera_hfov_deg: float = 90.0
    camera_pos_frd_m: tuple[float, float, float] = (0.12, 0.0, 0.05)
    camera_pitch_deg: float = 0.0
    camera_range_m: float = 20.0
    pooling: str = "min"  # 20x100 from the frame: "min" per block, "sample" one pixel each,
    # or "rowmin": the nearest of pool_rows rows at each block's centre column
    pool_rows: int = 3
    shaping: str = "euclid"  # d_goal of the shaping term: "euclid" (seed 003) or "path"

    def __post_init__(self):
        if self.pooling not in POOLINGS:
            raise ValueError(f"pooling must be 'min', 'sample' or 'rowmin', got {self.pooling!r}")
        if self.pool_rows < 1:
            raise ValueError(f"pool_rows must be at least 1, got {self.pool_rows}")

    def camera(self) -> CameraModel:
        return CameraModel(self.camera_width_px, self.camera_height_px, self.camera_hfov_deg,
                           tuple(self.camera_pos_frd_m), self.camera_pitch_deg,
                           max_range_m=self.camera_range_m)


def config_for_airframe(name: str = "camquad", **overrides) -> EnvConfig:
    """The task for an airframe: its depth camera mount and collision radius from
    ``sitl/airframes``, its velocity-loop gain from ``autopilot/control/airframes``."""
    from autopilot.control.airframes import airframe_params
    from autopilot.control.position import MPC_XY_VEL_P_ACC
    from sitl.airframe import load_airframe
    af = load_airframe(name)
    from autopilot.params import ParamStore
    gain = float(ParamStore(airframe_params(name))[MPC_XY_VEL_P_ACC])
    kw = dict(tau_s=1.0 / gain, pooling="sample", shaping="path", collision_radius_m=af.collision_radius_m,
              camera_pos_frd_m=tuple(float(x) for x in af.camera_position_frd_m),
              camera_pitch_deg=float(af.camera_pitch_deg))
    kw.update(overrides)
    return EnvConfig(**kw)


def tilt_quaternion(accel_ne_mps2: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Body->world quaternion (w, x, y, z) of a multirotor at ``yaw_rad`` whose thrust
    produces the horizontal acceleration ``accel_ne_mps2`` (2,) in level flight: body down
    along ``-(a - g)``, body x in the vertical plane of the heading (PX4's thrust-to-attitude
    construction)."""
    an, ae = float(accel_ne_mps2[0]), float(accel_ne_mps2[1])
    k = 1.0 / math.sqrt(an * an + ae * ae + G_MPS2 * G_MPS2)
    zb = (-an * k, -ae * k, G_MPS2 * k)  # body down = -t / |t|, t = (an, ae, -g)
    xc = (math.cos(yaw_rad), math.sin(yaw_rad), 0.0)
    yb = (zb[1] * xc[2] - zb[2] * xc[1], zb[2] * xc[0] - zb[0] * xc[2],
          zb[0] * xc[1] - zb[1] * xc[0])  # z_b x x_c
    n = math.sqrt(yb[0] ** 2 + yb[1] ** 2 + yb[2] ** 2)
    yb = (yb[0] / n, yb[1] / n, yb[2] / n)
    xb = (yb[1] * zb[2] - yb[2] * zb[1], yb[2] * zb[0] - yb[0] * zb[2],
          yb[0] * zb[1] - yb[1] * zb[0])  # y_b x z_b
    return rotmat_to_quat(np.array([xb, yb, zb]).T)


def fence_limits(course: Course) -> np.ndarray:
    """(4,) north min, north max, east min, east max of the course's fence polygon."""
    return fence_limits_of(course.fence)


def fence_limits_of(fence) -> np.ndarray:
    """(4,) north min, north max, east min, east max of a :class:`missions.course.Fence`."""
    poly = np.asarray(fence.polygon_ne_m, dtype=float)
    return np.array([poly[:, 0].min(), poly[:, 0].max(), poly[:, 1].min(), poly[:, 1].max()])


def fence_distances(p_ne_m: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Distances (..., 4) from horizontal positions (..., 2) to the four fence limits
    (positive inside): n - n_min, n_max - n, e - e_min, e_max - e."""
    n, e = p_ne_m[..., 0], p_ne_m[..., 1]
    return np.stack([n - limits[0], limits[1] - n, e - limits[2], limits[3] - e], axis=-1)


def goal_angles(p_ned_m: np.ndarray, goal_ned_m: np.ndarray, yaw_rad: float
                ) -> tuple[float, float, float]:
    """Distance to the goal (3-D), its bearing relative to the heading (track angle, wrapped
    to [-pi, pi)), and its elevation angle (positive: the goal is above)."""
    d = np.asarray(goal_ned_m, float) - np.asarray(p_ned_m, float)
    horiz = math.hypot(d[0], d[1])
    track = (math.atan2(d[1], d[0]) - yaw_rad + math.pi) % (2 * math.pi) - math.pi
    return float(np.linalg.norm(d)), track, math.atan2(-d[2], horiz)


def build_scalars(p_ned_m, v_ne_mps, goal_ned_m, yaw_rad: float, limits: np.ndarray,
                  start_distance_m: float, v_max_mps: float) -> np.ndarray:
    """The observation's scalar part (9,) float32, in the order of the module docstring. The
    navigator calls this with its estimate, so flight and training share it."""
    dist, track, elev = goal_angles(p_ned_m, goal_ned_m, yaw_rad)
    extent = max(limits[1] - limits[0], limits[3] - limits[2])
    fd = fence_distances(np.asarray(p_ned_m, float)[:2], limits) / extent
    return np.array([v_ne_mps[0] / v_max_mps, v_ne_mps[1] / v_max_mps,
                     dist / start_distance_m, track / math.pi, elev / (math.pi / 2), *fd],
                    dtype=np.float32)


_PATH_CACHE: dict = {}


def goal_distance_function(static: StaticGeometry, limits: np.ndarray, goal_ned_m: np.ndarray,
                           altitude_down_m: float, cfg: EnvConfig):
    """``d_goal(p)`` of the shaping term: straight-line, or along free paths
    (:mod:`policy.neighborhood.pathdist`)."""
    if cfg.shaping == "euclid":
        goal = np.asarray(goal_ned_m, float)
        return lambda p: float(np.linalg.norm(goal - np.asarray(p, float)))
    if cfg.shaping == "path":
        from policy.neighborhood.pathdist import PathDistance
        key = (tuple(static.scalar), tuple(limits), tuple(goal_ned_m), altitude_down_m,
               cfg.collision_radius_m)
        if key not in _PATH_CACHE:  # one grid per world, shared by every environment
            _PATH_CACHE[key] = PathDistance(static, limits, goal_ned_m, altitude_down_m,
                                            clearance_m=cfg.collision_radius_m + 0.2)
        return _PATH_CACHE[key]
    raise ValueError(f"shaping must be 'euclid' or 'path', got {cfg.shaping!r}")


def apply_actions(v_sp_ne_mps: np.ndarray, actions, cfg: EnvConfig) -> np.ndarray:
    """New velocity setpoints (n, 2) after actions (n,) (Fig. 4): +-dv north, +-dv east or
    keep, each axis clipped to +-v_max."""
    a = np.asarray(actions, int)
    delta = np.zeros((len(a), 2))
    delta[a == 0, 0], delta[a == 1, 0] = cfg.dv_mps, -cfg.dv_mps
    delta[a == 2, 1], delta[a == 3, 1] = cfg.dv_mps, -cfg.dv_mps
    return np.clip(np.asarray(v_sp_ne_mps, float) + delta, -cfg.v_max_mps, cfg.v_max_mps)


def encode_depth(depth_m: np.ndarray, range_m: float) -> np.ndarray:
    """Pooled depth (h, w) metres -> uint8 (1, h, w), 255 at the camera's range."""
    return np.round(np.clip(depth_m / range_m, 0.0, 1.0) * 255.0).astype(np.uint8)[None]


def depth_observation(frame_m: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    """A full depth frame (H, W) metres -> the observation's depth part (1, h, w) uint8, pooled
    as ``cfg.pooling`` says (:mod:`policy.neighborhood.depth`)."""
    if cfg.pooling in SAMPLED:
        k = _rows_per_block(cfg)
        small = min_rows(sample_depth(frame_m, *sample_pixels(cfg.camera(), cfg.img_h,
                                                              cfg.img_w, k)), k)
    else:  # "min" (EnvConfig checks the name)
        small = downsample_depth(frame_m, cfg.img_h, cfg.img_w)
    return encode_depth(small, cfg.camera_range_m)


def _rows_per_block(cfg: EnvConfig) -> int:
    return 1 if cfg.pooling == "sample" else int(cfg.pool_rows)


class NeighborhoodEnv:
    """``num_envs`` copies of the task on ``course`` (its random drone count decides the
    scenario). Interface of :mod:`policy.dqn`."""

    n_actions = len(ACTIONS)

    def __init__(self, course: Course, num_envs: int = 1, config: EnvConfig | None = None):
        if course.goal is None or course.fence is None:
            raise ValueError(f"course {course.name!r} needs a goal and a fence")
        self.course, self.num_envs = course, int(num_envs)
        self.cfg = cfg = config or EnvConfig()
        self.model = cfg.camera()
        self.goal = np.array([course.goal.north_m, course.goal.east_m, course.goal.down_m])
        self.alt_down = float(course.goal.down_m)
        self.start = np.array([course.start.north_m, course.start.east_m, self.alt_down])
        self.yaw = math.radians(course.start.yaw_deg)
        self.limits = fence_limits(course)
        self.start_distance = float(np.linalg.norm(self.goal - self.start))
        self.worlds = [World(course, seed=i) for i in range(self.num_envs)]
        if cfg.pooling in SAMPLED:  # only the rays of the sampled pixels
            px = sample_pixels(self.model, cfg.img_h, cfg.img_w, _rows_per_block(cfg))
            self.renderers = [SampledDepthRenderer(w, self.model, *px) for w in self.worlds]
        else:
            self.renderers = [DepthRenderer(w, self.model) for w in self.worlds]
        self.static = StaticGeometry(self.worlds[0])
        self.goal_distance = goal_distance_function(self.static, self.limits, self.goal,
                                                    self.alt_down, cfg)
        n = self.num_envs
        self.p = np.zeros((n, 3))
        self.v = np.zeros((n, 2))
        self.v_sp = np.zeros((n, 2))
        self.accel = np.zeros((n, 2))
        self.tau = np.full(n, cfg.tau_s)
        self.steps = np.zeros(n, int)
        self.returns = np.zeros(n)
        self.episode_seed = np.zeros(n, int)
        self._rng = np.random.default_rng(0)
        self._next_seed = 0

    # ------------------------------------------------------------------ interface
    def observation_spec(self) -> dict:
        return {"depth": ((1, self.cfg.img_h, self.cfg.img_w), np.uint8),
                "scalars": ((N_SCALARS,), np.float32)}

    def reset(self, seed: int = 0) -> dict:
        self._rng = np.random.default_rng(seed)
        self._next_seed = int(seed) * 100_003
        for i in range(self.num_envs):
            self._reset_one(i)
        return self._observe(range(self.num_envs))

    def step(self, actions):
        cfg, n = self.cfg, self.num_envs
        self.v_sp = apply_actions(self.v_sp, actions, cfg)
        d_prev = np.array([self.goal_distance(p) for p in self.p])
        poses_before = [(self.p[i].copy(), self.accel[i].copy()) for i in range(n)]
        drones_before = [w.drones.positions_ned_m.copy() for w in self.worlds]
        outcome = [None] * n
        h = cfg.dt_s / cfg.substeps
        k = (1.0 - np.exp(-h / self.tau))[:, None]
        for _ in range(cfg.substeps):
            v0 = self.v.copy()
            self.v += (self.v_sp - self.v) * k  # exact first-order lag over one sub-step
            self.p[:, :2] += 0.5 * (v0 + self.v) * h
            self.accel = (self.v_sp - self.v) / self.tau[:, None]
            for i in range(n):
                if outcome[i] is not None:
                    continue
                w = self.worlds[i]
                w.step(h)
                outcome[i] = self._judge(i, poses_before[i], drones_before[i])
        d_now = np.array([self.goal_distance(p) for p in self.p])
        rewards = -1.0 + (d_prev - d_now)  # Table II, "otherwise"
        self.steps += 1
        terminated = np.zeros(n, bool)
        truncated = np.zeros(n, bool)
        for i, o in enumerate(outcome):
            if o is not None:
                rewards[i] = REWARDS[o]
                terminated[i] = True
            elif self.steps[i] >= cfg.max_steps:
                truncated[i] = True
                outcome[i] = TIMEOUT
        self.returns += rewards
        done = np.flatnonzero(terminated | truncated)
        final = self._observe(range(n))
        episodes = [{"return": float(self.returns[i]), "length": int(self.steps[i]),
                     "outcome": outcome[i], "seed": int(self.episode_seed[i])} for i in done]
        if len(done):
            obs = {k: v.copy() for k, v in final.items()}
            for i in done:
                self._reset_one(i)
            fresh = self._observe(done)
            for key in obs:
                obs[key][done] = fresh[key]
        else:
            obs = final
        return obs, rewards.astype(np.float32), terminated, truncated, {
            "final_obs": final, "episodes": episodes}

    # ------------------------------------------------------------------ internals
    def _reset_one(self, i: int, episode_seed: int | None = None) -> None:
        cfg = self.cfg
        seed = self._next_seed if episode_seed is None else episode_seed
        self._next_seed += 1
        self.episode_seed[i] = seed
        rng = np.random.default_rng(seed)
        jitter = rng.uniform(-cfg.start_jitter_m, cfg.start_jitter_m, 2)
        self.p[i] = self.start + [jitter[0], jitter[1], 0.0]
        if rng.random() < cfg.random_start_prob:
            self.p[i] = self._random_start(rng)
        self.tau[i] = cfg.tau_s * (1.0 + rng.uniform(-cfg.tau_jitter, cfg.tau_jitter))
        self.v[i] = self.v_sp[i] = self.accel[i] = 0.0
        self.steps[i] = 0
        self.returns[i] = 0.0
        w = self.worlds[i]
        w.drones = RandomDroneSwarm(self.course.random_drones, seed_offset=seed)

    def _random_start(self, rng: np.random.Generator) -> np.ndarray:
        """A point of the fenced area at the flight altitude, clear of every static obstacle
        and of the fence by ``start_clearance_m``, and not within the goal's radius."""
        lim, c = self.limits, self.cfg.start_clearance_m
        while True:
            p = np.array([rng.uniform(lim[0] + c, lim[1] - c), rng.uniform(lim[2] + c, lim[3] - c),
                          self.alt_down])
            if (self.static.distances(p).min(initial=math.inf) >= c
                    and np.linalg.norm(self.goal - p) > self.course.goal.radius_m + c):
                return p

    def set_episode(self, i: int, episode_seed: int) -> dict:
        """Restart copy ``i`` as episode ``episode_seed`` (evaluation); its observation."""
        self._reset_one(i, episode_seed)
        return self._observe([i])

    def _quat(self, i: int) -> np.ndarray:
        return tilt_quaternion(self.accel[i], self.yaw)

    def _judge(self, i: int, pose_before, drones_before) -> str | None:
        p, r = self.p[i], self.cfg.collision_radius_m
        g = self.goal
        if math.sqrt((g[0] - p[0]) ** 2 + (g[1] - p[1]) ** 2 + (g[2] - p[2]) ** 2) \
                <= self.course.goal.radius_m:
            return GOAL
        if not point_in_polygon(p[0], p[1], self.course.fence.polygon_ne_m):
            return FENCE
        if float(self.static.distances(p).min(initial=math.inf)) < r:
            return CRASH
        dr = self.worlds[i].drones
        if dr.spec.count:
            dist = np.linalg.norm(dr.positions_ned_m - p, axis=1) - dr.spec.radius_m
            hit = np.flatnonzero(dist < r)
            if len(hit):
                seen = self._visible(pose_before, drones_before[hit])
                return CRASH if bool(np.any(seen)) else INNOCENT
        return None

    def _visible(self, pose, points_ned_m: np.ndarray) -> np.ndarray:
        """Whether each point projected inside the depth image, in range, from ``pose``
        (position, horizontal acceleration)."""
        uv, z = project_points(self.model, points_ned_m, pose[0],
                               tilt_quaternion(pose[1], self.yaw))
        m = self.model
        with np.errstate(invalid="ignore"):
            return ((z > 0) & (z <= m.max_range_m) & (uv[:, 0] >= 0) & (uv[:, 0] < m.width_px)
                    & (uv[:, 1] >= 0) & (uv[:, 1] < m.height_px))

    def render_depth(self, i: int) -> np.ndarray:
        """Copy ``i``'s depth image in metres at its current pose: the full frame (H, W) with
        ``pooling="min"``, the sampled pixels (h * rows, w) with ``"sample"`` and ``"rowmin"``."""
        return self.renderers[i].render(self.p[i], self._quat(i))

    def _depth(self, i: int) -> np.ndarray:
        img = self.render_depth(i)
        if self.cfg.pooling in SAMPLED:
            return encode_depth(min_rows(img, _rows_per_block(self.cfg)), self.cfg.camera_range_m)
        return depth_observation(img, self.cfg)

    def _observe(self, idx) -> dict:
        idx = list(idx)
        depth = np.stack([self._depth(i) for i in idx])
        scalars = np.stack([build_scalars(self.p[i], self.v[i], self.goal, self.yaw,
                                          self.limits, self.start_distance, self.cfg.v_max_mps)
                            for i in idx])
        return {"depth": depth, "scalars": scalars}
