"""Seed 003's test episodes flown through the SITL and the autopilot (``mavrace eval dqn
--sitl``).

Each episode is one :func:`autopilot.runner.fly_race` of the neighbourhood with ``N`` random
drones, on the camquad, with ``NAV_RACER`` 2 (the :mod:`~autopilot.navigator.dqn_racer`) and
``NAV_DQN_SCEN`` N: arm, take off to the goal's altitude, AUTO.MISSION with the policy flying
from the depth camera stream, the estimate and the fence, the commander's geofence failsafe
underneath. Episode ``k`` uses simulator seed ``seed0 + k`` (sensor noise and the random
drones' paths).

The referee judges the truth, as in the environment: the episode ends at the first
``goal_reached`` (success), ``collision`` (crash; "innocent" when the random drone hit was
outside the camera's view at the navigator's last decision) or ``fence_exit``; without one
within ``max_sim_s`` (or when the race sequence fails) it is a timeout. The reward is Table
II's, summed over the navigator's decisions from the true positions: -1 + delta d_goal per
decision (d_goal as the checkpoint's environment measures it) plus the terminal reward.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from policy.neighborhood.env import CRASH, FENCE, GOAL, INNOCENT, REWARDS, TIMEOUT

AIRFRAME = "camquad"


class _Judge:
    """A ``runner_hook`` that scores one flight as an episode and ends it at its outcome."""

    def __init__(self, goal_ned_m: np.ndarray, model, goal_distance):
        self.goal, self.model, self.goal_distance = goal_ned_m, model, goal_distance
        self.outcome: str | None = None
        self.ret = 0.0
        self.decisions = 0
        self._d_prev: float | None = None
        self._seen_pose = None  # (position, quaternion, drone positions) at the last decision
        self.what = ""

    def __call__(self, r) -> bool:
        st = r.sim.state
        p = np.asarray(st.position_ned_m, float)
        nav = r.autopilot.racers.active
        n = getattr(nav, "actions_taken", 0)
        if n > self.decisions:  # the navigator decided: one environment step
            d = self.goal_distance(p)
            if self._d_prev is not None:
                self.ret += -1.0 + (self._d_prev - d)
            self._d_prev = d
            self.decisions = n
            self._seen_pose = (p.copy(), np.asarray(st.quat_wxyz, float).copy(),
                               r.sim.world.drones.positions_ned_m.copy())
        for ev in r.out.events:
            if ev.kind == "goal_reached":
                self.outcome = GOAL
            elif ev.kind == "collision":
                self.outcome, self.what = self._collision(ev.what or ""), ev.what or ""
            elif ev.kind == "fence_exit":
                self.outcome = FENCE
            if self.outcome is not None:
                if self._d_prev is not None:  # the partial last step
                    self.ret += -1.0 + (self._d_prev - self.goal_distance(p))
                self.ret += REWARDS[self.outcome]
                return True
        return False

    def _collision(self, what: str) -> str:
        if not what.startswith("drone ") or self._seen_pose is None:
            return CRASH
        from sitl.camera import project_points
        pos, quat, drones = self._seen_pose
        i = int(what.split()[1])
        uv, z = project_points(self.model, drones[i:i + 1], pos, quat)
        m = self.model
        seen = bool(z[0] > 0 and z[0] <= m.max_range_m and 0 <= uv[0, 0] < m.width_px
                    and 0 <= uv[0, 1] < m.height_px)
        return CRASH if seen else INNOCENT


def fly_episode(checkpoint: Path, scenario: int, seed: int, max_sim_s: float = 150.0) -> dict:
    """One SITL episode; a dict like the environment's episode records plus flight details."""
    from autopilot.control.airframes import airframe_params
    from autopilot.navigator.base import NAV_RACER
    from autopilot.navigator.dqn_racer import DQN_RACER_ID, NAV_DQN_SCEN
    from autopilot.params import ParamStore
    from autopilot.runner import fly_race
    from missions.course import load_course
    from sitl.airframe import load_airframe
    course = load_course("neighborhood").with_drones(scenario)
    params = ParamStore(airframe_params(AIRFRAME))
    params.set(NAV_RACER, DQN_RACER_ID)
    params.set(NAV_DQN_SCEN, scenario)
    os.environ["DQN_WEIGHTS"] = str(Path(checkpoint).resolve())
    af = load_airframe(AIRFRAME)
    from policy.neighborhood.agent import load_checkpoint
    from policy.neighborhood.env import NeighborhoodEnv
    _, cfg, _ = load_checkpoint(checkpoint)
    env = NeighborhoodEnv(course, 1, cfg)  # its goal distance (the reward's shaping term)
    judge = _Judge(env.goal, cfg.camera(), env.goal_distance)
    out = fly_race(course, af, seed=seed, params=params, max_sim_s=max_sim_s,
                   runner_hook=judge)
    return {"seed": seed, "outcome": judge.outcome or TIMEOUT, "return": round(judge.ret, 3),
            "length": judge.decisions, "what": judge.what, "sim_time_s": round(out.sim_time_s, 2),
            "wall_time_s": round(out.wall_time_s, 2), "sequence": out.sequence}


def evaluate_sitl(checkpoint: Path, scenario: int, episodes: int, seed0: int,
                  max_sim_s: float = 150.0, on_episode=None, partial_json=None) -> dict:
    """``episodes`` SITL episodes; Table III's summary with the episode list. With
    ``partial_json`` the summary so far is rewritten there after every episode (a long
    evaluation stopped early keeps what it flew)."""
    import json
    from policy.neighborhood.agent import load_checkpoint
    from policy.neighborhood.train import summarize
    load_checkpoint(checkpoint)  # fail early on a bad file
    eps = []
    for k in range(episodes):
        ep = fly_episode(checkpoint, scenario, seed0 + k, max_sim_s)
        eps.append(ep)
        if on_episode is not None:
            on_episode(ep)
        if partial_json is not None:
            part = summarize(eps)
            part.update({"scenario": scenario, "checkpoint": str(checkpoint), "mode": "sitl",
                         "partial": len(eps) < episodes, "episode_list": eps})
            Path(partial_json).write_text(json.dumps(part, indent=2) + "\n")
    res = summarize(eps)
    res["episode_list"] = eps
    return res
