"""Seed 004's gate-traversal task on track11, vectorized over N drones (numpy).

Per decision (a template in the spirit of gym-pybullet-drones' ``step``): the discrete action
becomes a velocity setpoint (:data:`ACTIONS`), the vehicle follows it through first-order lags
for ``substeps`` physics steps, the referee's geometry judges every physics step, the reward
method scores the decision (:mod:`policy.track11.rewards`), finished episodes are re-spawned,
and the state image is drawn (:mod:`policy.track11.state`).

Actions: nine discrete setpoints (:data:`ACTION_SETS`; see there for the two readings of
the paper's Figure 7), each ``(forward, right, down)`` m/s in the heading frame plus a yaw
rate, held for one decision of ``decision_s``. The vehicle: ``v' = (v_sp - v) / tau`` with
the time constants of the autopilot's velocity loop (``tau = 1 / MPC_XY_VEL_P_ACC``
horizontally, ``1 / MPC_Z_VEL_P_ACC`` vertically, :mod:`autopilot.control.position`), the yaw
rate likewise with ``1 / MC_YAW_P``; the vehicle is taken level (its tilt at these speeds is
a few degrees).

Judging (the definitions of :mod:`sitl.referee`, evaluated by :mod:`policy.env.geometry`,
whose tests check them against the referee): a clean pass is a forward crossing of the target
gate's opening shrunk by the collision radius; a hit is a ``'frame'`` crossing or the sphere
touching any gate's bars, leaving the fence (the paper's invisible walls), or a ground impact
(:func:`sitl.referee.ground_impact`'s limits; a gentle touch rests on the ground instead).
A *miss* (reported, and ending a test in :mod:`policy.track11.evaluate`, but not ending a
training episode: the paper's Tables 3-7 do not) is a crossing of the target's plane beside
its opening within ``miss_margin_m`` of the frame, or back through it.

Starts: the centre of a random gate, facing the centre of the next one, at rest (RIM, RCM;
CRM after a hit or a time-out); with ``spawn_yaw_deg`` (ours, 0 by default) a training start
is turned from that heading by a uniform angle of up to that many degrees, the bound growing
as :func:`curriculum`. In ``test`` mode nothing is re-spawned: a crossing moves the
target on (and restarts the decision count, as CRM), anything else freezes the drone.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from autopilot.control.attitude import MC_YAW_P
from autopilot.control.position import MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC
from autopilot.params import declarations
from missions.course import Course
from policy.env import geometry as geo
from policy.track11.rewards import RewardSpec, crossing_reward, step_reward
from policy.track11.state import StateSpec, detect_quads, draw_state, outer_corners
from sitl.airframe import load_airframe
from sitl.camera import CameraModel

# Two readings of seed 004's nine actions, each row (forward, right, down) in units of the
# configured speeds and the yaw-rate sign. "forward" (the default): the paper says its nine
# manoeuvres "encompass forward movement" (Figure 7): forward flight alone and combined with
# each sideways, vertical and rotating command, plus the two rotations in place. "commands":
# the flight commands section 3.1.1 lists (forward, backward, left, right, ascend, descend,
# rotate left, rotate right) plus hover.
ACTION_SETS = {
    "forward": (("forward", "forward_left", "forward_right", "forward_ascend",
                 "forward_descend", "forward_rotate_left", "forward_rotate_right",
                 "rotate_left", "rotate_right"),
                np.array([[1, 0, 0, 0], [1, -1, 0, 0], [1, 1, 0, 0], [1, 0, -1, 0],
                          [1, 0, 1, 0], [1, 0, 0, -1], [1, 0, 0, 1], [0, 0, 0, -1],
                          [0, 0, 0, 1]], dtype=np.float64)),
    "commands": (("hover", "forward", "backward", "left", "right", "ascend", "descend",
                  "rotate_left", "rotate_right"),
                 np.array([[0, 0, 0, 0], [1, 0, 0, 0], [-1, 0, 0, 0], [0, -1, 0, 0],
                           [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 1, 0], [0, 0, 0, -1],
                           [0, 0, 0, 1]], dtype=np.float64)),
}
ACTION_NAMES = ACTION_SETS["forward"][0]
N_ACTIONS = len(ACTION_NAMES)
_DEFAULTS = declarations()
MAX_GROUND_VERTICAL_MPS, MAX_GROUND_HORIZONTAL_MPS = 1.0, 2.0  # sitl.referee.ground_impact


# Curricula of the training options (spawn_yaw_deg here, the jittered courses of
# policy/track11/augment.py): nothing for the first CURRICULUM_START_STEPS environment steps
# (all drones together), then growing linearly to full size over CURRICULUM_RAMP_STEPS. At
# full size from the start every trial run of either option stayed in the hover trap.
CURRICULUM_START_STEPS, CURRICULUM_RAMP_STEPS = 40_000, 60_000


def curriculum(env_steps: int, start_steps: int = CURRICULUM_START_STEPS,
               ramp_steps: int = CURRICULUM_RAMP_STEPS) -> float:
    """The fraction 0 .. 1 of an option's full size after ``env_steps`` environment steps."""
    done = env_steps - start_steps
    if done < 0:
        return 0.0
    return min(1.0, done / ramp_steps) if ramp_steps > 0 else 1.0


class EnvError(ValueError):
    """An invalid environment setting."""


APPROACH_MIN_M = 3.0  # the nearest an approach start lies to its gate
APPROACH_HEIGHT_M = 0.5  # ... and its height off the gate centre's, up to


@dataclass(frozen=True)
class EnvConfig:
    """The task: vehicle, timing, action magnitudes, reward and state."""
    airframe: str = "camquad"  # collision radius and camera mount (sitl/airframes)
    action_set: str = "forward"  # a key of ACTION_SETS
    decision_s: float = 0.25  # one decision
    substeps: int = 5  # physics steps per decision, each judged
    forward_mps: float = 2.0
    backward_mps: float = 1.0
    side_mps: float = 1.0
    vertical_mps: float = 1.0
    yaw_rate_dps: float = 90.0
    tau_xy_s: float = 1.0 / _DEFAULTS[MPC_XY_VEL_P_ACC].default
    tau_z_s: float = 1.0 / _DEFAULTS[MPC_Z_VEL_P_ACC].default
    tau_yaw_s: float = 1.0 / _DEFAULTS[MC_YAW_P].default
    miss_margin_m: float = 2.0
    spawn_yaw_deg: float = 0.0  # training starts turned by up to this from the next gate
    spawn_yaw_start_steps: int = CURRICULUM_START_STEPS  # ... growing as curriculum()
    spawn_yaw_ramp_steps: int = CURRICULUM_RAMP_STEPS
    # approach starts (ours, off by default): this share of training starts lies in front of
    # the next gate, off its axis by up to spawn_approach_deg and up to spawn_approach_max_m
    # away, facing it; both bounds grow as curriculum() (with the spawn_yaw steps)
    spawn_approach_deg: float = 0.0
    spawn_approach_prob: float = 0.5
    spawn_approach_max_m: float = 12.0
    # approach starts from the first step (ours): 3 m straight in front of the gate at first,
    # the bounds growing over spawn_yaw_ramp_steps from step 0 instead of after
    # spawn_yaw_start_steps; a start a random action flies through, against the hover trap
    spawn_approach_early: bool = False
    reward: RewardSpec = field(default_factory=RewardSpec)
    state: StateSpec = field(default_factory=StateSpec)

    def __post_init__(self):
        if self.decision_s <= 0 or self.substeps < 1:
            raise EnvError("decision_s must be > 0 and substeps >= 1")
        if min(self.tau_xy_s, self.tau_z_s, self.tau_yaw_s) <= 0:
            raise EnvError("time constants must be > 0")
        if not 0.0 <= self.spawn_yaw_deg <= 180.0:
            raise EnvError(f"spawn_yaw_deg must be in [0, 180], got {self.spawn_yaw_deg:g}")
        if not 0.0 <= self.spawn_approach_deg <= 85.0:
            raise EnvError(f"spawn_approach_deg must be in [0, 85], got "
                           f"{self.spawn_approach_deg:g}")
        if not 0.0 <= self.spawn_approach_prob <= 1.0 or self.spawn_approach_max_m < \
                APPROACH_MIN_M:
            raise EnvError(f"spawn_approach_prob must be in [0, 1] and spawn_approach_max_m "
                           f">= {APPROACH_MIN_M:g} m")
        if self.action_set not in ACTION_SETS:
            raise EnvError(f"unknown action set {self.action_set!r} "
                           f"(expected {' or '.join(ACTION_SETS)})")

    def action_table(self) -> np.ndarray:
        """(9, 4): forward, right, down m/s and yaw rate rad/s of each action."""
        scale = np.array([[self.forward_mps, self.side_mps, self.vertical_mps,
                           math.radians(self.yaw_rate_dps)]])
        names, units = ACTION_SETS[self.action_set]
        table = units * scale
        table[:, 0] = np.where(units[:, 0] < 0, -self.backward_mps, table[:, 0])
        return table


def camera_for(airframe_name: str) -> tuple[CameraModel, float]:
    """The SITL's RGB camera on that airframe's mount, and its collision radius."""
    af = load_airframe(airframe_name)
    cam = CameraModel.rgb(mount_pos_frd_m=af.camera_position_frd_m,
                          mount_pitch_deg=af.camera_pitch_deg)
    return cam, af.collision_radius_m


class Track11Env:
    """N drones on one course. ``obs`` (N, C, H, W) uint8; actions (N,) ints in [0, 9)."""

    def __init__(self, course: Course, config: EnvConfig, num_envs: int, seed: int = 0,
                 mode: str = "train"):
        if mode not in ("train", "test"):
            raise EnvError(f"mode must be train or test, not {mode!r}")
        if num_envs < 1:
            raise EnvError("num_envs must be >= 1")
        self.course, self.cfg, self.n, self.mode = course, config, num_envs, mode
        self.geom = geo.compile_course(course)
        if self.geom.n_gates < 2:
            raise EnvError(f"{course.name}: the task needs at least two gates")
        self.camera, self.radius_m = camera_for(config.airframe)
        self.corners = outer_corners(self.geom.center, self.geom.right, self.geom.half_w,
                                     self.geom.half_h, self.geom.thickness)
        self.actions = config.action_table()
        self.rng = np.random.default_rng(seed)
        g = self.geom.n_gates
        self.pos = np.zeros((num_envs, 3))
        self.vel = np.zeros((num_envs, 3))
        self.yaw = np.zeros(num_envs)
        self.yaw_rate = np.zeros(num_envs)
        self.target = np.ones(num_envs, dtype=int) % g
        self.decisions = np.zeros(num_envs, dtype=int)
        self.d_prev = np.zeros(num_envs)
        self.alive = np.ones(num_envs, bool)
        self.ep_return = np.zeros(num_envs)
        self.ep_length = np.zeros(num_envs, dtype=int)
        self.env_steps = 0  # decisions flown, all drones together

    # ----------------------------------------------------------------------- vector API
    @property
    def num_envs(self) -> int:
        return self.n

    @property
    def n_actions(self) -> int:
        return N_ACTIONS

    def observation_spec(self) -> tuple[tuple[int, int, int], type]:
        return self.cfg.state.shape, np.uint8

    # ----------------------------------------------------------------------- starts
    def spawn(self, idx: np.ndarray, gates: np.ndarray) -> None:
        """Put drones ``idx`` at rest at the centre of ``gates``, facing the next gate."""
        g = self.geom.n_gates
        nxt = (gates + 1) % g
        c = self.geom.center
        self.pos[idx] = c[gates]
        self.vel[idx] = 0.0
        delta = c[nxt] - c[gates]
        self.yaw[idx] = np.arctan2(delta[:, 1], delta[:, 0])
        turn = self.spawn_yaw_now()
        if turn > 0.0:  # the next gate may start out of view
            off = np.radians(self.rng.uniform(-turn, turn, len(self.yaw[idx])))
            self.yaw[idx] = (self.yaw[idx] + off + math.pi) % (2 * math.pi) - math.pi
        self.yaw_rate[idx] = 0.0
        self.target[idx] = nxt
        self.decisions[idx] = 0
        self.d_prev[idx] = np.linalg.norm(self.pos[idx] - c[nxt], axis=1)
        self.alive[idx] = True
        self._approach_starts(np.asarray(idx).reshape(-1), nxt.reshape(-1))

    def _approach_starts(self, idx: np.ndarray, nxt: np.ndarray) -> None:
        """Move some of the drones just spawned to a start in front of their next gate:
        ``r`` from its centre (APPROACH_MIN_M .. the bound), ``phi`` off its axis, facing
        its centre. Starts outside the fence stay at the gate they were given."""
        cfg = self.cfg
        if cfg.spawn_approach_deg <= 0.0 or self.mode != "train" or not len(idx):
            return
        early = cfg.spawn_approach_early  # from step 0, at k = 0: 3 m straight ahead
        k = curriculum(self.env_steps, 0 if early else cfg.spawn_yaw_start_steps,
                       cfg.spawn_yaw_ramp_steps)
        if k <= 0.0 and not early:
            return
        pick = self.rng.random(len(idx)) < cfg.spawn_approach_prob
        idx, nxt = idx[pick], nxt[pick]
        n = len(idx)
        if not n:
            return
        r = self.rng.uniform(APPROACH_MIN_M, APPROACH_MIN_M + k * (cfg.spawn_approach_max_m
                                                                   - APPROACH_MIN_M), n)
        phi = np.radians(self.rng.uniform(-1.0, 1.0, n) * k * cfg.spawn_approach_deg)
        g = self.geom
        p = (g.center[nxt] - g.normal[nxt] * (r * np.cos(phi))[:, None]
             + g.right[nxt] * (r * np.sin(phi))[:, None])
        p[:, 2] += self.rng.uniform(-APPROACH_HEIGHT_M, APPROACH_HEIGHT_M, n)
        ok = geo.fence_inside(g, p.T, np.ones(n, bool))
        idx, nxt, p = idx[ok], nxt[ok], p[ok]
        delta = g.center[nxt] - p
        self.pos[idx] = p
        self.yaw[idx] = np.arctan2(delta[:, 1], delta[:, 0])
        self.d_prev[idx] = np.linalg.norm(delta, axis=1)

    def spawn_yaw_now(self) -> float:
        """The largest start turn now, deg (the curriculum; 0 in test mode)."""
        cfg = self.cfg
        if cfg.spawn_yaw_deg <= 0.0 or self.mode != "train":
            return 0.0
        return cfg.spawn_yaw_deg * curriculum(self.env_steps, cfg.spawn_yaw_start_steps,
                                              cfg.spawn_yaw_ramp_steps)

    def reset(self, seed: int | None = None,
              start_gates: np.ndarray | None = None) -> np.ndarray:
        """Re-spawn every drone (at random gates unless ``start_gates`` (N,) is given)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.ep_return[:], self.ep_length[:] = 0.0, 0
        gates = (self.rng.integers(0, self.geom.n_gates, self.n) if start_gates is None
                 else np.asarray(start_gates, dtype=int))
        self.spawn(np.arange(self.n), gates)
        return self.observe()

    def observe(self) -> np.ndarray:
        boxes, area, quads = detect_quads(self.camera, self.corners, self.pos, self.yaw)
        return draw_state(self.cfg.state, self.camera, boxes, area, quads)

    # ----------------------------------------------------------------------- dynamics
    def _physics_step(self, cmd: np.ndarray, h: float) -> None:
        """One physics step of ``h`` s: first-order lags to the setpoints ``cmd`` (N, 4)."""
        cfg = self.cfg
        cy, sy = np.cos(self.yaw), np.sin(self.yaw)
        v_sp = np.stack([cy * cmd[:, 0] - sy * cmd[:, 1], sy * cmd[:, 0] + cy * cmd[:, 1],
                         cmd[:, 2]], axis=1)
        a_xy, a_z = 1.0 - math.exp(-h / cfg.tau_xy_s), 1.0 - math.exp(-h / cfg.tau_z_s)
        a_yaw = 1.0 - math.exp(-h / cfg.tau_yaw_s)
        v_old = self.vel.copy()
        self.vel[:, :2] += a_xy * (v_sp[:, :2] - self.vel[:, :2])
        self.vel[:, 2] += a_z * (v_sp[:, 2] - self.vel[:, 2])
        self.pos += 0.5 * (v_old + self.vel) * h
        r_old = self.yaw_rate.copy()
        self.yaw_rate += a_yaw * (cmd[:, 3] - self.yaw_rate)
        self.yaw = (self.yaw + 0.5 * (r_old + self.yaw_rate) * h + math.pi) % (2 * math.pi) \
            - math.pi

    def _ground(self) -> np.ndarray:
        """(N,) ground impacts (the referee's rule); gentle contacts rest on the ground."""
        r = self.radius_m
        touch = self.pos[:, 2] > -r
        impact = touch & ((self.vel[:, 2] > MAX_GROUND_VERTICAL_MPS)
                          | (np.hypot(self.vel[:, 0], self.vel[:, 1])
                             > MAX_GROUND_HORIZONTAL_MPS))
        rest = touch & ~impact
        self.pos[rest, 2] = -r
        self.vel[rest, 2] = np.minimum(self.vel[rest, 2], 0.0)
        return impact

    # ----------------------------------------------------------------------- step
    def step(self, action: np.ndarray):
        """Fly one decision. Returns ``(obs, reward, terminated, truncated, info)`` as
        :mod:`policy.dqn`'s vectorized API (finished episodes already re-spawned in train mode;
        ``info["final_obs"]`` their last observations, ``info["episodes"]`` one dict each);
        ``info`` also holds (N,) bool ``crossed``, ``hit``, ``timed_out``, ``missed`` and the
        ``target`` flown at."""
        cfg, geom, r = self.cfg, self.geom, self.radius_m
        action = np.asarray(action, dtype=int).reshape(self.n)
        if action.min() < 0 or action.max() >= N_ACTIONS:
            raise EnvError(f"actions must be in [0, {N_ACTIONS})")
        cmd = self.actions[action]
        target = self.target.copy()
        rows = np.arange(self.n)
        crossed = np.zeros(self.n, bool)
        hit = np.zeros(self.n, bool)
        missed = np.zeros(self.n, bool)
        offset = np.zeros(self.n)
        h = cfg.decision_s / cfg.substeps
        c0 = geo.gate_coordinates(geom, self.pos.T)
        for _ in range(cfg.substeps):
            open_ = self.alive & ~crossed & ~hit
            self._physics_step(cmd, h)
            ground = self._ground()
            c1 = geo.gate_coordinates(geom, self.pos.T)
            codes, frac = geo.crossing_codes(geom, c0, c1, r)
            bars = geo.bar_hits(geom, c1, r).any(axis=0)
            fence_out = ~geo.fence_inside(geom, self.pos.T, np.ones(self.n, bool))
            new_hit = (codes == geo.FRAME).any(axis=0) | bars | ground | fence_out
            tc = codes[target, rows]
            f = frac[target, rows]
            u = c0[1][target, rows] + f * (c1[1][target, rows] - c0[1][target, rows])
            v = c0[2][target, rows] + f * (c1[2][target, rows] - c0[2][target, rows])
            hw, hh = geom.half_w[target, 0], geom.half_h[target, 0]
            t = geom.thickness[target, 0]
            near = (np.abs(u) < hw + t + cfg.miss_margin_m) & \
                   (np.abs(v) < hh + t + cfg.miss_margin_m)
            new_miss = (tc == geo.BACKWARD) | ((tc == geo.BESIDE) & near)
            new_pass = (tc == geo.PASS) & ~new_hit
            offset = np.where(open_ & new_pass, np.hypot(u, v), offset)
            crossed |= open_ & new_pass
            hit |= open_ & new_hit
            missed |= open_ & new_miss & ~new_hit
            c0 = c1

        self.decisions += 1
        self.env_steps += self.n
        d_now = np.linalg.norm(self.pos - geom.center[target], axis=1)
        clean_w = geom.half_w[target, 0] - r
        clean_h = geom.half_h[target, 0] - r
        value = crossing_reward(cfg.reward, offset, clean_w, clean_h)
        reward, done, timed_out = step_reward(cfg.reward, self.d_prev, d_now, self.decisions,
                                              crossed, hit, value)
        reward = np.where(self.alive, reward, 0.0)
        done &= self.alive
        timed_out &= self.alive
        crossed &= ~hit
        self.ep_return += reward
        self.ep_length += self.alive
        episodes = [{"return": float(self.ep_return[i]), "length": int(self.ep_length[i]),
                     "outcome": "crossed" if crossed[i] else ("hit" if hit[i] else "time")}
                    for i in np.flatnonzero(done)]
        self.ep_return[done], self.ep_length[done] = 0.0, 0
        info = {"crossed": crossed, "hit": hit, "timed_out": timed_out, "missed": missed,
                "target": target, "episodes": episodes}
        self.d_prev = d_now
        obs = self.observe()
        info["final_obs"] = obs
        if self._after(done, info):
            obs = self.observe()
        # the time-out is a time limit (T_m is not in the state): truncated, not terminal
        terminated = done & ~timed_out
        return obs, reward.astype(np.float32), terminated, timed_out, info

    def _after(self, done: np.ndarray, info: dict) -> bool:
        """Episode ends: move the target on after a crossing (CRM, test mode) or re-spawn.
        True when a drone was re-spawned (its observation changed)."""
        g = self.geom.n_gates
        crossed = info["crossed"] & done
        if self.mode == "test":
            cont = crossed
            self.alive &= ~(done & ~crossed) & ~info["missed"]
        elif self.cfg.reward.continuous:
            cont = crossed
        else:
            cont = np.zeros(self.n, bool)
        idx = np.flatnonzero(cont)
        if len(idx):
            self.target[idx] = (self.target[idx] + 1) % g
            self.decisions[idx] = 0
            self.d_prev[idx] = np.linalg.norm(self.pos[idx] - self.geom.center[self.target[idx]],
                                              axis=1)
        if self.mode == "train":
            again = np.flatnonzero(done & ~cont)
            if len(again):
                self.spawn(again, self.rng.integers(0, g, len(again)))
                return True
        return False
