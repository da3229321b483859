"""Seed 004's reward methods: RIM (Table 3), RCM (Table 5) and CRM (Table 7).

All three share the per-step terms and the ending conditions:

* difference in distance from the target centre, ``+d`` with ``d = D_abs_before - D_abs``
  (eq. 16-17: ``D_abs`` is the distance from the drone to the centre of the target gate).
  Eq. 17 as printed reads ``D_abs - D_abs_before``, which would pay for flying away; the text
  says ``d`` tells "whether the drone's current action is moving it closer", and the table
  adds ``+d``, so the sign here rewards getting closer;
* time deduction ``-T_m`` (eq. 18), ``T_m`` = the episode's time: ``tm_per_step`` (0.005)
  per decision, so that it reaches 0.2 after 40 decisions as the paper states;
* hitting an obstacle (a gate's bars, the fence - the paper's invisible walls - or the
  ground): ``-100``, and the episode ends.

The episode ends when the target is crossed, on a hit, or when ``T_m`` reaches 0.2.

Crossing the target: RIM pays ``+100``. RCM and CRM pay 0 to +100 from the angle ``theta``
between the gate's normal and the vector from the drone to the centre (eq. 19-20): the
closer to the centre, the smaller ``theta``, the larger the reward. The paper judges the
crossing by a 40 cm sphere around the centre and takes ``V_d`` where the drone touches it;
here the crossing is the referee's (a clean pass through the opening, sitl/referee.py), so
``V_d`` is taken from the point ``theta_ref_m`` before the gate on the line of flight
through the crossing point: ``theta = atan(offset / theta_ref_m)`` with ``offset`` the
crossing point's distance from the centre in the gate plane. It maps linearly to the
reward: 100 at the centre, 0 at the corner of the clean opening (the opening shrunk by the
collision radius), the largest ``theta`` a pass can have.

RIM and RCM start every episode at the centre of a random gate, facing the next one; CRM
(Table 7) starts there only after a hit or a time-out and otherwise continues from where the
drone crossed, with the next gate as its target. That difference lives in the environment
(:mod:`policy.track11.env`); the reward tables are :func:`step_reward`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RIM, RCM, CRM = "rim", "rcm", "crm"
REWARD_METHODS = (RIM, RCM, CRM)


class RewardError(ValueError):
    """An unknown reward method or an invalid reward setting."""


@dataclass(frozen=True)
class RewardSpec:
    """One of seed 004's reward methods and its constants (Tables 3, 5, 7)."""
    method: str = CRM
    cross_reward: float = 100.0  # RIM's crossing reward, and the top of RCM's / CRM's scale
    hit_reward: float = -100.0  # hitting an obstacle
    tm_per_step: float = 0.005  # T_m added per decision (eq. 18)
    tm_limit: float = 0.2  # the episode ends when T_m reaches this (40 decisions)
    theta_ref_m: float = 1.0  # where V_d starts before the gate plane, m

    def __post_init__(self):
        if self.method not in REWARD_METHODS:
            raise RewardError(f"unknown reward {self.method!r} (expected rim, rcm or crm)")
        if self.tm_per_step <= 0 or self.tm_limit <= 0 or self.theta_ref_m <= 0:
            raise RewardError("tm_per_step, tm_limit and theta_ref_m must be > 0")

    @property
    def max_decisions(self) -> int:
        """Decisions after which T_m has reached tm_limit."""
        return int(math.ceil(self.tm_limit / self.tm_per_step - 1e-9))

    @property
    def continuous(self) -> bool:
        """CRM: a crossing does not re-spawn the drone."""
        return self.method == CRM


def time_deduction(spec: RewardSpec, decisions: np.ndarray) -> np.ndarray:
    """T_m (eq. 18) after ``decisions`` decisions of the episode."""
    return spec.tm_per_step * np.asarray(decisions, dtype=np.float64)


def crossing_theta(offset_m: np.ndarray, theta_ref_m: float) -> np.ndarray:
    """theta (eq. 20), rad, of a crossing ``offset_m`` from the centre in the gate plane:
    ``V_d`` (eq. 19) runs from ``theta_ref_m`` before the crossing point to the centre."""
    return np.arctan2(np.asarray(offset_m, dtype=np.float64), theta_ref_m)


def crossing_reward(spec: RewardSpec, offset_m: np.ndarray, clean_half_w_m: np.ndarray,
                    clean_half_h_m: np.ndarray) -> np.ndarray:
    """The reward for crossing the target at ``offset_m`` from its centre.

    RIM: ``cross_reward``. RCM / CRM: ``cross_reward * (1 - theta / theta_max)`` clipped to
    [0, cross_reward], ``theta_max`` the theta of the clean opening's corner."""
    offset_m = np.asarray(offset_m, dtype=np.float64)
    if spec.method == RIM:
        return np.full(offset_m.shape, spec.cross_reward)
    theta = crossing_theta(offset_m, spec.theta_ref_m)
    theta_max = crossing_theta(np.hypot(clean_half_w_m, clean_half_h_m), spec.theta_ref_m)
    return spec.cross_reward * np.clip(1.0 - theta / theta_max, 0.0, 1.0)


def step_reward(spec: RewardSpec, d_before_m: np.ndarray, d_now_m: np.ndarray,
                decisions: np.ndarray, crossed: np.ndarray, hit: np.ndarray,
                cross_value: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One decision's reward for N drones, and whether the episode ended and how.

    ``decisions`` counts this decision (1 for the first of an episode). ``crossed`` and
    ``hit`` (bool, N) say what happened during it (a hit wins over a crossing in the same
    decision); ``cross_value`` the crossing reward (:func:`crossing_reward`).
    Returns ``(reward, done, timed_out)``."""
    d = np.asarray(d_before_m, np.float64) - np.asarray(d_now_m, np.float64)  # eq. 17
    t_m = time_deduction(spec, decisions)  # eq. 18
    crossed = np.asarray(crossed, bool) & ~np.asarray(hit, bool)
    reward = d - t_m
    reward = reward + np.where(crossed, cross_value, 0.0) + np.where(hit, spec.hit_reward, 0.0)
    timed_out = ~crossed & ~hit & (t_m >= spec.tm_limit - 1e-9)
    done = crossed | hit | timed_out
    return reward, done, timed_out
