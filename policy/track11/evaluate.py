"""Seed 004's test protocol (section 3.1.2) and its result table (Tables 4, 6-10).

Eleven tests per track: test ``i`` starts the drone at rest at the centre of gate ``i``,
facing gate ``i + 1``, and flies the deterministic policy through the next 11 gates in course
order (``i + 1`` ... ``i + 11``, the last being gate ``i`` again: one circuit). A test ends
when all 11 are traversed (a *circuit*), on a *collision* (a gate's bars or the ground), or
with the target *untraversed*: its plane crossed beside the opening or backward, the fence
(the invisible walls) left, or 40 decisions spent on it (the training time limit of
Tables 3-7). Totals: traversals (of 121, and the rate), collisions, untraversed, circuits;
collisions + untraversed + circuits = 11.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from missions.course import Course
from policy.track11.env import EnvConfig, Track11Env

ROWS = ("traversal", "collision", "untraversed", "circuit")


def run_tests(act: Callable[[np.ndarray], np.ndarray], course: Course,
              config: EnvConfig, record: bool = False) -> dict:
    """Fly the protocol with ``act`` (obs batch -> actions); returns the totals, one outcome
    per test and, with ``record``, the flown positions (steps, tests, 3)."""
    env = Track11Env(course, config, course_gate_count(course), mode="test")
    g = env.geom.n_gates
    obs = env.reset(start_gates=np.arange(g))
    passed = np.zeros(g, int)
    outcome = [""] * g
    track = [env.pos.copy()]
    limit = g * (config.reward.max_decisions + 1) + 1
    for _ in range(limit):
        if not env.alive.any():
            break
        live = env.alive.copy()
        obs, _, _, _, info = env.step(act(obs))
        if record:
            track.append(env.pos.copy())
        passed += info["crossed"] & live
        for i in np.flatnonzero(live):
            if outcome[i]:
                continue
            if passed[i] >= g:
                outcome[i] = "circuit"
                env.alive[i] = False
            elif info["hit"][i]:
                outcome[i] = "collision"
            elif info["missed"][i] or info["timed_out"][i] or not env.alive[i]:
                outcome[i] = "untraversed"
    outcome = [o or "untraversed" for o in outcome]
    total = g * g
    res = {"course": course.name, "tests": g, "gates_per_test": g,
           "traversal": int(passed.sum()), "traversal_total": total,
           "traversal_rate": float(passed.sum()) / total,
           "collision": outcome.count("collision"),
           "untraversed": outcome.count("untraversed"),
           "circuit": outcome.count("circuit"),
           "per_test": [{"start_gate": i, "traversed": int(passed[i]), "outcome": outcome[i]}
                        for i in range(g)]}
    if record:
        res["track_ned_m"] = np.array(track)
    return res


def course_gate_count(course: Course) -> int:
    return len(course.gates)


def format_cell(res: dict) -> str:
    return f"{res['traversal']} ({res['traversal_rate'] * 100:.1f}%)"
