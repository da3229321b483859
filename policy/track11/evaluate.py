"""Seed 004's test protocol (section 3.1.2) and its result table (Tables 4, 6-10).

Eleven tests per track: test ``i`` starts the drone at rest at the centre of gate ``i``,
facing gate ``i + 1``, and flies the deterministic policy through the next 11 gates in course
order (``i + 1`` ... ``i + 11``, the last being gate ``i`` again: one circuit). A test ends
when all 11 are traversed (a *circuit*), on a *collision* (a gate's bars or the ground), or
with the target *untraversed*: its plane crossed beside the opening or backward, the fence
(the invisible walls) left, or 40 decisions spent on it (the training time limit of
Tables 3-7). Totals: traversals (of 121, and the rate), collisions, untraversed, circuits;
collisions + untraversed + circuits = 11.

Approach tests (ours, ``run_tests(..., approach=True)``): the same protocol from starts in front of
each gate, off its axis, instead of at the previous gate's centre; model selection of runs
trained with approach starts adds them (:class:`policy.track11.common.BestKeeper`).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from missions.course import Course
from policy.env.geometry import compile_course, fence_inside
from policy.track11.env import EnvConfig, Track11Env

ROWS = ("traversal", "collision", "untraversed", "circuit")


APPROACH_TEST_M = 9.0  # approach tests: the start's distance from its gate
APPROACH_TEST_DEG = (-45.0, 45.0)  # ... and its angles off the gate's axis


def run_tests(act: Callable[[np.ndarray], np.ndarray], course: Course,
              config: EnvConfig, record: bool = False, approach: bool = False) -> dict:
    """Fly the protocol with ``act`` (obs batch -> actions); returns the totals, one outcome
    per test and, with ``record``, the flown positions (steps, tests, 3). With ``approach``
    the tests start in front of their first gate instead (:func:`approach_poses`)."""
    n = course_gate_count(course)
    starts = None
    if approach:
        starts = approach_poses(compile_course(course))
        n = len(starts[0])
    env = Track11Env(course, config, n, mode="test")
    g = env.geom.n_gates
    if starts is None:
        obs = env.reset(start_gates=np.arange(g))
    else:  # at the gate before the first one, then moved to the pose in front of it
        first, pos = starts
        env.reset(start_gates=(first - 1) % g)
        delta = env.geom.center[first] - pos
        env.pos[:], env.yaw[:] = pos, np.arctan2(delta[:, 1], delta[:, 0])
        env.d_prev[:] = np.linalg.norm(delta, axis=1)
        obs = env.observe()
    passed = np.zeros(n, int)
    outcome = [""] * n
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
    total = n * g
    res = {"course": course.name, "tests": n, "gates_per_test": g,
           "traversal": int(passed.sum()), "traversal_total": total,
           "traversal_rate": float(passed.sum()) / total,
           "collision": outcome.count("collision"),
           "untraversed": outcome.count("untraversed"),
           "circuit": outcome.count("circuit"),
           "per_test": [{"start_gate": i, "traversed": int(passed[i]), "outcome": outcome[i]}
                        if starts is None else
                        {"first_gate": int(starts[0][i]), "traversed": int(passed[i]),
                         "outcome": outcome[i]} for i in range(n)]}
    if record:
        res["track_ned_m"] = np.array(track)
    return res


def course_gate_count(course: Course) -> int:
    return len(course.gates)


def format_cell(res: dict) -> str:
    return f"{res['traversal']} ({res['traversal_rate'] * 100:.1f}%)"


def approach_poses(geom, distance_m: float = APPROACH_TEST_M,
                   angles_deg: tuple[float, ...] = APPROACH_TEST_DEG) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    """Approach-test starts: for every gate and angle, the point ``distance_m`` in front of
    the gate, that far off its axis, at its centre's height, kept when inside the fence.
    Returns (first gates (n,), positions (n, 3))."""
    gates, pos = [], []
    for i in range(geom.n_gates):
        for a in np.radians(angles_deg):
            gates.append(i)
            pos.append(geom.center[i] - geom.normal[i] * distance_m * np.cos(a)
                       + geom.right[i] * distance_m * np.sin(a))
    gates, pos = np.array(gates), np.array(pos)
    ok = fence_inside(geom, pos.T, np.ones(len(gates), bool))
    return gates[ok], pos[ok]
