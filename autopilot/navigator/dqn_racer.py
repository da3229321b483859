"""Seed 003's geofenced obstacle navigator as a navigator (``NAV_RACER`` 2, ``dqn``).

It flies the double-DQN policies trained by ``mavrace train dqn``
(:mod:`policy.neighborhood`) to the race mission's goal (``RaceMission.goal_ned_m``, the
course's goal) at the goal's altitude, inside the uploaded fence:

* every ``dt_s`` of the policy's environment (0.5 s) it builds the environment's observation
  with the environment's own functions: the latest frame of the depth camera stream
  (``camera_kinds`` -> ``depth``) min-pooled to 20x100 (:func:`~policy.neighborhood.env.
  depth_observation`), and the scalars (:func:`~policy.neighborhood.env.build_scalars`) from
  the estimator's position and velocity, the goal and the fence's limits;
* it takes the greedy action and changes its velocity setpoint by +-0.5 m/s north or east (or
  keeps it), each axis clipped as in training;
* it emits a :class:`~autopilot.messages.TrajectorySetpoint`: that horizontal velocity, the
  goal's altitude (position only vertically: the horizontal position part is the estimate
  itself, so it adds nothing) and the heading its environment flew, the course's start yaw
  (``RaceMission.goal_yaw_rad``; the heading at take-over when a mission has none). The
  policies are sensitive to it: held from a take-over heading up to 3 deg off the start
  yaw, 0 of 9 sample SITL episodes reached the goal, against 8 of 9 with the start yaw.

Two fence layers sit under the policy. The emitted velocity is capped so that the vehicle
can still stop ``NAV_DQN_GF_M`` inside the fence at ``GF_PREDICT_DECEL_MPS2``
(:func:`autopilot.commander.geofence.fence_velocity_limit`: the policy keeps its own
setpoint, which it observes through the estimated velocity); and the commander's geofence
failsafe stays underneath: a breach switches the vehicle to its ``GF_ACTION`` whatever the
policy asks. Within the goal's radius the policy's part is over: the navigator flies on to
the goal itself and holds there, and reports the mission finished once its estimate is within
``GOAL_SETTLE_M`` of the goal (or after ``GOAL_SETTLE_S`` of holding); the race sequence then
lands. (Reporting at the radius let the sequence land the vehicle at the radius's edge: by the
referee's truth it was then 2.0-2.3 m away, outside, in 1 of 100 SITL flights.)

Which policy: ``NAV_DQN_SCEN`` selects ``dqn_scenario{N}.pt`` in ``policy/weights/dqn``
(``DQN_WEIGHTS_DIR`` overrides the folder, ``DQN_WEIGHTS`` names the file itself).
"""
from __future__ import annotations

import logging
import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from autopilot.commander.geofence import fence_velocity_limit
from autopilot.messages import Setpoint, TrajectorySetpoint, VehicleEstimate
from autopilot.navigator.base import NavContext, Navigator, NavigatorError, NavProgress
from autopilot.params import declare

log = logging.getLogger("mavrace.navigator")

DQN_RACER_ID = 2
WEIGHTS_DIR = Path(__file__).resolve().parents[2] / "policy" / "weights" / "dqn"
NAV_DQN_SCEN = declare("NAV_DQN_SCEN", 2, min=0, max=2, is_int=True,
                       description="DQN navigator: policy trained with this many random drones "
                                   "(policy/weights/dqn/dqn_scenarioN.pt)")
NAV_DQN_GF_M = declare("NAV_DQN_GF_M", 1.0, unit="m", min=0.0, max=20.0,
                       description="DQN navigator: its velocity setpoint is capped so that the "
                                   "vehicle can stop this far inside the fence (0: no cap; the "
                                   "commander's fence failsafe acts either way)")
GF_PREDICT_DECEL_MPS2 = 1.5  # the braking the cap assumes (half MPC_ACC_HOR's 3 m/s^2)
GOAL_SETTLE_M = 0.5  # finished: this near the goal by the estimate (0.3 m off the truth) ...
GOAL_SETTLE_S = 5.0  # ... or after this long holding at it
_CACHE: dict[str, object] = {}


def weights_path(scenario: int) -> Path:
    """``DQN_WEIGHTS`` (a file) if set, else ``dqn_scenario{N}.pt`` in ``DQN_WEIGHTS_DIR`` or
    ``policy/weights``."""
    if os.environ.get("DQN_WEIGHTS"):
        return Path(os.environ["DQN_WEIGHTS"])
    return Path(os.environ.get("DQN_WEIGHTS_DIR", WEIGHTS_DIR)) / f"dqn_scenario{scenario}.pt"


def _load(path: Path):
    from policy.neighborhood.agent import load_checkpoint
    key = str(path.resolve())
    if key not in _CACHE:
        _CACHE[key] = load_checkpoint(path)
    return _CACHE[key]


class DqnRacer(Navigator):
    name = "dqn"
    nav_id = DQN_RACER_ID

    def __init__(self):
        self._net = self._cfg = None
        self.reset(0, None)

    def camera_kinds(self, params) -> tuple[str, ...]:
        return ("depth",)

    def reset(self, now_us: int, est: VehicleEstimate | None,
              progress: NavProgress | None = None) -> None:
        self._progress = progress or NavProgress()  # a mission handed over is continued
        self._finished = self._progress.finished
        self._arrived_us: int | None = None  # entered the goal's radius: the policy is done
        self._v_sp = np.zeros(2)
        self._next_us: int | None = None
        self._yaw: float | None = None
        self._hold: np.ndarray | None = None
        self.last_action: int | None = None
        self.actions_taken = 0

    def progress(self) -> NavProgress:
        return replace(self._progress, finished=self._finished)

    def _bind(self, ctx: NavContext) -> None:
        if self._net is not None:
            return
        path = weights_path(int(ctx.params[NAV_DQN_SCEN]))
        try:
            self._net, self._cfg, _ = _load(path)
        except Exception as e:  # a missing or broken file: the switcher flies the fallback
            raise NavigatorError(f"DQN navigator: {e}") from None
        import torch
        torch.set_num_threads(1)
        log.info("DQN navigator flies %s", path)

    def update(self, now_us: int, est: VehicleEstimate, ctx: NavContext) -> Setpoint:
        race = ctx.mission.race
        if race is None or race.goal_ned_m is None:
            raise NavigatorError("the DQN navigator needs a mission with a goal")
        if ctx.fence is None:
            raise NavigatorError("the DQN navigator needs a fence (its state holds the "
                                 "distances to the fence limits)")
        self._bind(ctx)
        cfg = self._cfg
        goal = np.asarray(race.goal_ned_m, float)
        p = np.asarray(est.position_ned_m, float)
        v = np.asarray(est.velocity_ned_mps, float)
        if self._yaw is None:  # the heading its environment flew: the course's start yaw
            if race.goal_yaw_rad is not None:
                self._yaw = float(race.goal_yaw_rad)
            else:  # a mission without one: the heading at take-over
                w, x, y, z = (float(c) for c in est.quat_wxyz)
                self._yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        d_goal = float(np.linalg.norm(goal - p))
        if self._arrived_us is None and (self._finished or d_goal <= race.goal_radius_m):
            self._arrived_us = now_us
        if self._arrived_us is not None:
            if self._hold is None:  # the goal itself: its radius is where it is reached,
                self._hold = goal.copy()  # and the estimate's 0.3 m offset must not leave
                # the vehicle just outside it (4 of 100 SITL flights stopped at the edge)
            if d_goal <= GOAL_SETTLE_M or now_us - self._arrived_us >= GOAL_SETTLE_S * 1e6:
                self._finished = True
            return Setpoint(trajectory=TrajectorySetpoint(
                position_ned_m=self._hold.copy(), velocity_ned_mps=np.zeros(3),
                yaw_rad=self._yaw))
        frame = (ctx.camera_frames or {}).get("depth")
        if frame is not None and (self._next_us is None or now_us >= self._next_us):
            self._next_us = (now_us if self._next_us is None else self._next_us) \
                + int(cfg.dt_s * 1e6)
            self._act(frame, p, v, goal, ctx)
        v_ne = fence_velocity_limit(p[0], p[1], self._v_sp, ctx.fence,
                                    float(ctx.params[NAV_DQN_GF_M]), GF_PREDICT_DECEL_MPS2)
        return Setpoint(trajectory=TrajectorySetpoint(
            position_ned_m=np.array([p[0], p[1], goal[2]]),
            velocity_ned_mps=np.array([v_ne[0], v_ne[1], 0.0]), yaw_rad=self._yaw))

    def _act(self, frame, p, v, goal, ctx: NavContext) -> None:
        from policy.dqn import greedy
        from policy.neighborhood.env import (apply_actions, build_scalars, depth_observation,
                                             fence_limits_of)
        cfg = self._cfg
        home = np.asarray(ctx.home_ned_m, float)
        start_distance = float(np.linalg.norm(goal[:2] - home[:2]))
        obs = {"depth": depth_observation(np.asarray(frame.data, np.float32), cfg)[None],
               "scalars": build_scalars(p, v[:2], goal, self._yaw, fence_limits_of(ctx.fence),
                                        start_distance, cfg.v_max_mps)[None]}
        a = int(greedy(self._net, obs)[0])
        self._v_sp = apply_actions(self._v_sp[None], [a], cfg)[0]
        self.last_action = a
        self.actions_taken += 1
