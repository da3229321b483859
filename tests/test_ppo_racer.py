"""The PPO racer in the autopilot (autopilot/navigator/ppo_racer.py), on the committed
weights (policy/weights/): policy lookup by race, a race flown by the policy through the real
estimator and controller, a swap by parameter in flight, and the fallback for a race no
policy was trained on. These check the wiring (the policy flies, from the right observation,
through the rate loop); how well it races through the autopilot is measured by the
evaluation recorded in docs/results.md, not asserted here."""
from __future__ import annotations

import numpy as np
import pytest

from autopilot.control.airframes import airframe_params
from autopilot.mission import race_mission_from_course
from autopilot.navigator.ppo_racer import WEIGHTS_DIR, PpoRacer, find_policy
from autopilot.params import ParamStore
from autopilot.racing import RaceSequencer
from autopilot.runner import InProcessRunner
from missions.course import load_course
from sitl.airframe import load_airframe
from sitl.sim import SimConfig

COURSE = "circle8"


def test_committed_weights_are_found_by_their_race():
    assert (WEIGHTS_DIR / f"{COURSE}.pt").exists()
    pol = find_policy(race_mission_from_course(load_course(COURSE)).race)
    assert pol is not None and pol.meta["course"]["name"] == COURSE
    assert pol.config.action.mode == "rates"
    # a race no policy was trained on: nothing
    assert find_policy(race_mission_from_course(load_course("circle4")).race) is None


def _race(course_name: str, seed: int, nav: int) -> tuple[dict, list[str], set, str]:
    """One in-process race: the referee's result, the status texts, the racers that flew
    while the race clock ran, and how the sequence ended."""
    params = ParamStore(airframe_params("racer5"))
    params.set("NAV_RACER", nav)
    r = InProcessRunner(load_course(course_name), load_airframe("racer5"), SimConfig(seed=seed),
                        params=params)
    seq = RaceSequencer(r.autopilot)
    texts, flying = [], set()
    try:
        while not seq.done and r.time_s < 60.0:
            r.step()
            seq.update(r.sim.time_us)
            texts += [m.text for m in r.autopilot.messages]
            r.autopilot.messages.clear()
            if r.autopilot.racers.active is not None and r.sim.referee.started:
                flying.add(r.autopilot.racers.active.name)
        return r.sim.referee.result().to_json_dict(), texts, flying, seq.phase.name
    finally:
        r.close()


def test_ppo_racer_flies_a_race_through_the_autopilot():
    res, texts, flying, _phase = _race(COURSE, 0, 1)
    print(f"\n{COURSE} with the PPO racer, seed 0: {res['gates_passed']}/{res['gates_total']} "
          f"gates, {res['collisions']} collisions, race {res['race_time_s']} s")
    assert flying == {"ppo"}  # it flew the race, no fallback
    assert not any("cannot fly" in t for t in texts), texts
    # a wrong observation or action mapping does not get through the first gate
    assert res["gates_passed"] >= 2


def test_policy_swap_by_parameter_in_flight():
    """A waypoint race; after the first gate NAV_RACER becomes 1: the PPO racer flies from
    the next outer-loop cycle on, from where the waypoint racer was, and the race ends."""
    course = load_course(COURSE)
    r = InProcessRunner(course, load_airframe("racer5"), SimConfig(seed=1))
    seq = RaceSequencer(r.autopilot)
    switched_at = active_at = None
    try:
        while not seq.done and r.time_s < 60.0:
            r.step()
            seq.update(r.sim.time_us)
            sw = r.autopilot.racers
            if switched_at is None and r.sim.referee.result().gates_passed >= 1:
                r.params.set("NAV_RACER", 1)
                switched_at = r.autopilot._cycle
            if switched_at is not None and active_at is None and isinstance(sw.active, PpoRacer):
                active_at = r.autopilot._cycle
                progress = sw.active.progress()
                assert progress.item_index == 1 and progress.items_reached == (0,)
        res = r.sim.referee.result()
    finally:
        r.close()
    assert switched_at is not None and active_at is not None
    assert active_at - switched_at <= 10  # within one outer cycle (CTRL_POS_DIV 10)
    assert res.gates_passed >= 2  # the policy took over and flew on


def test_race_without_a_policy_falls_back_to_the_waypoint_racer():
    res, texts, flying, _phase = _race("circle4", 0, 1)
    assert any("ppo racer cannot fly this race" in t for t in texts), texts[-5:]
    assert flying == {"waypoint"}
    assert res["finished"] and res["collisions"] == 0


def test_observation_matches_the_training_environment():
    """The navigator's observation is the environment's own for the same state."""
    from policy.env.observation import build_observation, race_gates
    course = load_course(COURSE)
    nav = PpoRacer()
    nav._bind(race_mission_from_course(course).race)
    pos, vel = np.array([1.0, 2.0, -2.5]), np.array([3.0, -1.0, 0.2])
    q = np.array([0.99, 0.02, -0.03, 0.1])
    q /= np.linalg.norm(q)
    a = build_observation(pos, vel, q, nav._gates, 2, spec=nav._policy.config.obs)
    b = build_observation(pos, vel, q, race_gates(course), 2, spec=nav._policy.config.obs)
    np.testing.assert_allclose(a, b, atol=1e-5)
    with pytest.raises(ValueError):
        build_observation(pos, vel, q, nav._gates, len(nav._gates))
