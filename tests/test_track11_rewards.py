"""Seed 004's reward tables (Tables 3, 5, 7) and how the environment applies them."""
import math

import numpy as np
import pytest

from missions.course import load_course
from policy.track11.env import EnvConfig, Track11Env
from policy.track11.rewards import (CRM, RCM, RIM, RewardError, RewardSpec, crossing_reward,
                                    crossing_theta, step_reward, time_deduction)

CLEAN_HW = CLEAN_HH = 0.7  # a 2 m opening shrunk by a 0.3 m sphere


def test_time_deduction_reaches_its_limit_after_40_decisions():
    spec = RewardSpec()
    assert spec.max_decisions == 40
    assert time_deduction(spec, 40) == pytest.approx(0.2)
    assert time_deduction(spec, 1) == pytest.approx(0.005)


@pytest.mark.parametrize("method", [RIM, RCM, CRM])
def test_shared_rows_of_the_tables(method):
    spec = RewardSpec(method=method)
    no = np.array([False])
    # closer by 0.5 m in the 3rd decision: +d - T_m
    r, done, timed = step_reward(spec, [5.0], [4.5], [3], no, no, [0.0])
    assert r[0] == pytest.approx(0.5 - 0.015) and not done[0] and not timed[0]
    # moving away is paid negatively (eq. 17 with the sign that rewards approach)
    r, _, _ = step_reward(spec, [4.5], [5.0], [3], no, no, [0.0])
    assert r[0] == pytest.approx(-0.5 - 0.015)
    # hitting an obstacle: -100 and the end, even when the same decision crossed
    r, done, timed = step_reward(spec, [1.0], [1.0], [5], np.array([True]), np.array([True]),
                                 [100.0])
    assert r[0] == pytest.approx(-100.0 - 0.025) and done[0] and not timed[0]
    # the 40th decision ends the episode as a time-out
    r, done, timed = step_reward(spec, [3.0], [3.0], [40], no, no, [0.0])
    assert done[0] and timed[0] and r[0] == pytest.approx(-0.2)
    r, done, _ = step_reward(spec, [3.0], [3.0], [39], no, no, [0.0])
    assert not done[0]


def test_rim_pays_a_flat_hundred_for_any_crossing():
    spec = RewardSpec(method=RIM)
    assert crossing_reward(spec, np.array([0.0, 0.5, 0.9]), CLEAN_HW, CLEAN_HH) == \
        pytest.approx([100.0] * 3)


@pytest.mark.parametrize("method", [RCM, CRM])
def test_rcm_and_crm_pay_0_to_100_by_theta(method):
    spec = RewardSpec(method=method)
    corner = math.hypot(CLEAN_HW, CLEAN_HH)
    offsets = np.array([0.0, 0.2, 0.4, 0.6, corner, corner + 0.1])
    r = crossing_reward(spec, offsets, CLEAN_HW, CLEAN_HH)
    assert r[0] == pytest.approx(100.0)
    assert r[-2] == pytest.approx(0.0, abs=1e-9) and r[-1] == 0.0
    assert np.all(np.diff(r) <= 0) and np.all((r >= 0) & (r <= 100))
    # eq. 20: theta from a point theta_ref_m before the plane
    assert crossing_theta(1.0, 1.0) == pytest.approx(math.pi / 4)
    theta_max = math.atan(corner)
    assert r[2] == pytest.approx(100 * (1 - math.atan(0.4) / theta_max))


def test_unknown_method_is_a_typed_error():
    with pytest.raises(RewardError):
        RewardSpec(method="xyz")


def _fly_forward(method: str, steps: int = 60):
    env = Track11Env(load_course("track11-train"), EnvConfig(reward=RewardSpec(method=method)),
                     1, seed=3)
    env.reset(start_gates=np.array([0]))
    for _ in range(steps):
        before = env.pos.copy()
        target = int(env.target[0])
        obs, r, term, trunc, info = env.step(np.array([0]))  # forward
        if info["crossed"][0]:
            return env, before, target, r[0]
    raise AssertionError("flying straight from gate 0 never crossed gate 1")


def test_crm_continues_from_the_crossing_and_rim_respawns():
    env, _, target, r = _fly_forward(CRM)
    assert target == 1 and env.target[0] == 2 and env.decisions[0] == 0
    assert np.linalg.norm(env.pos[0] - env.geom.center[1]) < 1.5  # still at gate 1
    assert 0.0 < r <= 100.0 + 5.0
    env, _, _, r = _fly_forward(RIM)
    c = env.geom.center
    assert np.min(np.linalg.norm(c - env.pos[0], axis=1)) < 1e-9  # at a gate centre again
    assert np.all(env.vel[0] == 0.0)
    assert r > 100.0 - 1.0  # +100, +d, -T_m
