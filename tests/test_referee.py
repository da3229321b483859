"""Tests of the referee (sitl/referee.py): the race rules on synthetic trajectories."""
from __future__ import annotations

import json

import numpy as np
import pytest

from missions.course import parse_course
from sitl.referee import (COLLISION, FENCE_EXIT, FENCE_RETURN, FINISHED, GATE_MISSED,
                          GATE_PASSED, GOAL_REACHED, LAP_COMPLETED, RACE_START, Referee,
                          StaticGeometry, ground_impact, segment_crosses_gate, sphere_hits)
from sitl.world import World

try:
    from tests.referee_cases import REFEREE_CASES, SPHERE_CASES, SPHERE_COURSE
except ImportError:  # tests/ is not a package: pytest put it on sys.path
    from referee_cases import REFEREE_CASES, SPHERE_CASES, SPHERE_COURSE

RATE_HZ = 500
DT_US = 1_000_000 // RATE_HZ
R = 0.2  # collision radius in these tests


def make_course(gates=(), **extra):
    data = {
        "schema": "mavrace-course/1", "name": "test", "laps": 1,
        "origin": {"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 400.0},
        "start": {"north_m": 0.0, "east_m": 0.0},
        "gate_defaults": {"width_m": 1.5, "height_m": 1.5, "thickness_m": 0.1},
        "gates": [dict(zip(("north_m", "east_m", "down_m", "yaw_deg"), g)) for g in gates],
    }
    data.update(extra)
    return parse_course(data)


def make_referee(course, radius_m=R, **kw):
    world = World(course)
    return Referee(course, world, radius_m, **kw), world


def fly(ref, points, speed_mps, t0_us=0, on_ground=None, world=None):
    """Fly the polyline ``points`` (K, 3) at a constant speed, sampled at RATE_HZ.

    ``on_ground(p)`` gives the ground flag (default: always airborne); ``world`` is stepped
    before each update when given. Returns (events, time of the last sample in us).
    """
    pts = np.asarray(points, dtype=float)
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    n = int(round(cum[-1] / speed_mps * RATE_HZ))
    events, t_us = [], t0_us
    for i in range(n + 1):
        s = min(speed_mps * i / RATE_HZ, cum[-1])
        k = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
        p = pts[k] + seg[k] * ((s - cum[k]) / seg_len[k])
        v = seg[k] / seg_len[k] * speed_mps
        t_us = t0_us + i * DT_US
        if world is not None and i:
            world.step(DT_US * 1e-6)
        events += ref.update(t_us, p, v, bool(on_ground(p)) if on_ground else False)
    return events, t_us


def hold(ref, p, t0_us, duration_s, v=(0.0, 0.0, 0.0), on_ground=False, world=None):
    """Stay at ``p`` for ``duration_s``; returns (events, last time in us)."""
    events, t_us = [], t0_us
    for i in range(1, int(duration_s * RATE_HZ) + 1):
        t_us = t0_us + i * DT_US
        if world is not None:
            world.step(DT_US * 1e-6)
        events += ref.update(t_us, np.array(p, float), np.array(v, float), on_ground)
    return events, t_us


def kinds(events, *which):
    return [e for e in events if e.kind in which]


# --------------------------------------------------------------------------- gates
def test_straight_fly_through_counts():
    course = make_course([(10, 0, -2, 0)])
    ref, _ = make_referee(course)
    assert ref.next_gate_index == 0
    events, _ = fly(ref, [(0, 0, -2), (20, 0, -2)], 10.0)
    assert [e.kind for e in events] == [RACE_START, GATE_PASSED, LAP_COMPLETED, FINISHED]
    passed = events[1]
    assert passed.gate_index == 0 and passed.lap == 0
    assert passed.time_s == pytest.approx(1.0, abs=1e-6)
    assert passed.speed_mps == pytest.approx(10.0)
    assert events[2].lap_time_s == pytest.approx(1.0, abs=1e-6)
    assert events[3].race_time_s == pytest.approx(1.0, abs=1e-6)
    assert ref.progress == 1 and ref.next_gate_index is None
    res = ref.result()
    assert res.completed and res.gates_passed == 1 and res.collisions == 0
    assert res.distance_flown_m == pytest.approx(20.0)
    assert res.max_speed_mps == pytest.approx(10.0)
    assert res.mean_speed_mps == pytest.approx(10.0)


def test_passing_beside_the_gate_does_not_count():
    ref, _ = make_referee(make_course([(10, 0, -2, 0)]))
    events, _ = fly(ref, [(0, 3, -2), (20, 3, -2)], 10.0)
    assert kinds(events, GATE_PASSED, COLLISION) == []
    assert ref.progress == 0 and not ref.result().completed


def test_flying_through_backwards_does_not_count():
    ref, _ = make_referee(make_course([(10, 0, -2, 0)]))
    events, t = fly(ref, [(20, 0, -2), (0, 0, -2)], 10.0)
    assert kinds(events, GATE_PASSED, COLLISION) == []
    assert ref.progress == 0
    # ...and the right way afterwards does
    events, _ = fly(ref, [(0, 0, -2), (20, 0, -2)], 10.0, t0_us=t + DT_US)
    assert len(kinds(events, GATE_PASSED)) == 1


@pytest.mark.parametrize("east_m", [0.8, 0.65, -0.6])
def test_passing_through_the_frame_is_a_collision_not_a_pass(east_m):
    # 0.8: the centre goes through the bar; 0.65 and -0.6: inside the opening but the sphere
    # overlaps the bar
    ref, _ = make_referee(make_course([(10, 0, -2, 0)]))
    events, _ = fly(ref, [(0, east_m, -2), (20, east_m, -2)], 10.0)
    assert kinds(events, GATE_PASSED) == []
    hits = kinds(events, COLLISION)
    assert [e.what for e in hits] == ["gate 0"]
    assert hits[0].speed_mps == pytest.approx(10.0)
    assert ref.result().collisions == 1


def test_fast_vehicle_cannot_tunnel_through_a_bar():
    # 80 m/s at 500 Hz is 16 cm a step, more than the bar depth: the crossing test catches it
    ref, _ = make_referee(make_course([(10, 0, -2, 0)]), radius_m=0.05)
    events, _ = fly(ref, [(0.07, 0.8, -2), (20.07, 0.8, -2)], 80.0)
    assert kinds(events, GATE_PASSED) == []
    assert [e.what for e in kinds(events, COLLISION)] == ["gate 0"]


def test_frame_strike_from_the_side_is_a_collision():
    ref, _ = make_referee(make_course([(10, 0, -2, 0)]))
    # fly west along the gate plane into the right-hand bar, then stop
    events, _ = fly(ref, [(10, 4, -2), (10, 0.9, -2)], 5.0)
    assert kinds(events, GATE_PASSED) == []
    assert [e.what for e in kinds(events, COLLISION)] == ["gate 0"]


def test_skipping_a_gate_records_it_as_missed():
    course = make_course([(10, 0, -2, 0), (20, 5, -2, 0), (30, 0, -2, 0)])
    ref, _ = make_referee(course)
    events, _ = fly(ref, [(0, 0, -2), (40, 0, -2)], 10.0)
    gate_events = kinds(events, GATE_PASSED, GATE_MISSED)
    assert [(e.kind, e.gate_index) for e in gate_events] == [
        (GATE_PASSED, 0), (GATE_MISSED, 1), (GATE_PASSED, 2)]
    assert gate_events[1].time_s == pytest.approx(3.0, abs=1e-6)  # noticed at gate 2
    res = ref.result()
    assert res.finished and not res.completed
    assert (res.gates_passed, res.gates_missed, res.gates_total) == (2, 1, 3)
    assert res.missed_gates == ((0, 1),)


def test_an_earlier_gate_again_makes_no_progress():
    course = make_course([(10, 0, -2, 0), (30, 0, -2, 0)])
    ref, _ = make_referee(course)
    events, t = fly(ref, [(0, 0, -2), (15, 0, -2)], 10.0)
    assert ref.progress == 1
    events, t = fly(ref, [(15, 0, -2), (15, 3, -2), (5, 3, -2), (5, 0, -2), (15, 0, -2)],
                    10.0, t0_us=t + DT_US)
    assert kinds(events, GATE_PASSED, GATE_MISSED) == [] and ref.progress == 1


SQUARE = [(0, 0, -2), (20, 0, -2), (20, 20, -2), (0, 20, -2), (0, 0, -2)]  # 80 m around
SQUARE_GATES = [(10, 0, -2, 0), (20, 10, -2, 90), (10, 20, -2, 180)]


def test_two_laps_of_three_gates():
    course = make_course(SQUARE_GATES, laps=2)
    ref, _ = make_referee(course)
    events, _ = fly(ref, SQUARE + SQUARE[1:], 10.0)
    passed = kinds(events, GATE_PASSED)
    assert [(e.lap, e.gate_index) for e in passed] == [
        (0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    assert [e.time_s for e in passed] == pytest.approx([1, 3, 5, 9, 11, 13], abs=1e-6)
    laps = kinds(events, LAP_COMPLETED)
    assert [e.lap for e in laps] == [0, 1]
    assert [e.lap_time_s for e in laps] == pytest.approx([5.0, 8.0], abs=1e-6)
    res = ref.result()
    assert res.completed and res.gates_passed == res.gates_total == 6
    assert list(res.lap_times_s) == pytest.approx([5.0, 8.0], abs=1e-6)
    assert res.race_time_s == pytest.approx(13.0, abs=1e-6)
    assert kinds(events, FINISHED)[0].race_time_s == pytest.approx(13.0, abs=1e-6)


def test_lap_clock_starts_at_lift_off():
    course = make_course(SQUARE_GATES, laps=1)
    ref, _ = make_referee(course)
    ev, t = hold(ref, (0, 0, 0), 0, 2.0, on_ground=True)  # 2 s on the pad
    assert ev == [] and not ref.started
    ev, _ = fly(ref, [(0, 0, 0), (0, 0, -2)] + SQUARE[1:], 10.0, t0_us=t + DT_US,
                on_ground=lambda p: p[2] >= 0)
    start = kinds(ev, RACE_START)[0]
    assert start.time_s == pytest.approx(2.0 + 2 * DT_US * 1e-6)  # the first airborne sample
    lap = kinds(ev, LAP_COMPLETED)[0]
    assert lap.lap_time_s == pytest.approx(0.2 - DT_US * 1e-6 + 5.0, abs=1e-6)


def test_missing_the_last_gate_ends_the_lap_at_the_next_first_gate():
    course = make_course(SQUARE_GATES, laps=2)
    ref, _ = make_referee(course)
    # lap 0: cut the corner so that gate 2 is never flown, then lap 1 normally
    cut = [(0, 0, -2), (20, 0, -2), (20, 20, -2), (17, 23, -2), (-3, 23, -2), (-3, 0, -2),
           (0, 0, -2)]
    events, _ = fly(ref, cut + SQUARE[1:], 10.0)
    gate_events = [(e.kind, e.lap, e.gate_index) for e in kinds(events, GATE_PASSED,
                                                                 GATE_MISSED)]
    assert gate_events == [(GATE_PASSED, 0, 0), (GATE_PASSED, 0, 1), (GATE_MISSED, 0, 2),
                           (GATE_PASSED, 1, 0), (GATE_PASSED, 1, 1), (GATE_PASSED, 1, 2)]
    res = ref.result()
    assert res.finished and not res.completed and len(res.lap_times_s) == 2
    assert sum(res.lap_times_s) == pytest.approx(res.race_time_s)


# --------------------------------------------------------------------------- ground
def on_ground_flag(p):
    return p[2] >= -1e-9


def test_resting_on_the_ground_is_not_a_collision():
    ref, _ = make_referee(make_course([(10, 0, -2, 0)]))
    events, t = hold(ref, (0, 0, 0), 0, 3.0, on_ground=True)
    assert events == []
    events, _ = hold(ref, (0, 0, -0.05), t, 1.0, v=(0.3, 0.0, 0.1), on_ground=True)
    assert kinds(events, COLLISION) == []


def test_gentle_landing_is_not_a_collision():
    ref, _ = make_referee(make_course([(10, 0, -2, 0)]))
    events, t = fly(ref, [(0, 0, 0), (0, 0, -3)], 0.8, on_ground=on_ground_flag)
    assert kinds(events, RACE_START)
    events, t = fly(ref, [(0, 0, -3), (1, 0, -0.5), (1, 0, 0)], 0.9, t0_us=t + DT_US,
                    on_ground=on_ground_flag)
    events += hold(ref, (1, 0, 0), t, 2.0, on_ground=True)[0]
    assert kinds(events, COLLISION) == []


def test_fast_ground_impact_is_a_collision():
    ref, _ = make_referee(make_course([(10, 0, -2, 0)]))
    events, t = fly(ref, [(0, 0, -5), (0, 0, 0)], 5.0, on_ground=on_ground_flag)
    hits = kinds(events, COLLISION)
    assert [e.what for e in hits] == ["ground"]
    assert hits[0].speed_mps == pytest.approx(5.0)
    assert hits[0].position_ned_m[2] > -R
    # resting a while, then skidding along the ground at 3 m/s is another one
    events, t = hold(ref, (0, 0, 0), t, 1.0, on_ground=True)
    events, _ = fly(ref, [(0, 0, 0), (5, 0, 0)], 3.0, t0_us=t + DT_US,
                    on_ground=on_ground_flag)
    assert [e.what for e in kinds(events, COLLISION)] == ["ground"]
    assert ref.result().collisions == 2


def test_ground_impact_function():
    assert not ground_impact((0, 0, -0.5), (0, 0, 5), 0.2)
    assert ground_impact((0, 0, -0.1), (0, 0, 1.5), 0.2)
    assert not ground_impact((0, 0, -0.1), (1.0, 1.0, 0.5), 0.2)
    assert ground_impact((0, 0, 0), (2.5, 0, 0), 0.2)
    assert not ground_impact((0, 0, 0), (2.5, 0, 0), 0.2, max_horizontal_mps=3.0)


# --------------------------------------------------------------------------- collisions
def test_a_collision_is_reported_once_until_clear_again():
    course = make_course([], goal={"north_m": 90, "east_m": 0, "down_m": -2, "radius_m": 1},
                         obstacles=[{"type": "box", "name": "house 2",
                                     "center_ned_m": [10, 0, -3], "size_m": [2, 2, 6]}])
    ref, _ = make_referee(course)
    events, t = fly(ref, [(0, 0, -2), (9.0, 0, -2)], 5.0)
    events += hold(ref, (9.0, 0, -2), t, 2.0)[0]  # leaning on the wall for 2 s
    t += int(2.0 * RATE_HZ) * DT_US
    assert [e.what for e in kinds(events, COLLISION)] == ["house 2"]
    # back off for 0.2 s (within the re-arm time) and touch again: still the same collision
    e2, t = hold(ref, (8.0, 0, -2), t, 0.2)
    e2 += hold(ref, (9.0, 0, -2), t, 0.1)[0]
    t += int(0.1 * RATE_HZ) * DT_US
    assert kinds(e2, COLLISION) == []
    # clear for a whole second: a new one
    e3, t = hold(ref, (8.0, 0, -2), t, 1.0)
    e3 += hold(ref, (9.0, 0, -2), t, 0.1)[0]
    assert [e.what for e in kinds(e3, COLLISION)] == ["house 2"]
    assert ref.result().collisions == 2


def test_moving_drone_flying_into_the_vehicle_is_a_collision():
    course = make_course([(10, 0, -2, 0)], random_drones={
        "count": 1, "speed_mps": 3.0, "radius_m": 0.3, "altitude_m": 3.0, "seed": 4,
        "regions": [{"north_min_m": -20, "north_max_m": 20, "east_min_m": 20,
                     "east_max_m": 40}]})
    ref, world = make_referee(course)
    start = world.drones.positions_ned_m[0].copy()
    target = world.drones.targets[0].copy()
    gap = float(np.linalg.norm(target - start))
    assert gap > 4.0, "this seed must give the drone a long first leg"
    # hover on the drone's path, well ahead of it
    p = start + (target - start) * (2.5 / gap)
    events, _ = hold(ref, p, 0, 2.0, world=world)
    hits = kinds(events, COLLISION)
    assert [e.what for e in hits] == ["drone 0"]
    # contact when the centres are r + 0.3 apart, 2.5 - 0.5 = 2.0 m of drone travel at 3 m/s
    assert hits[0].time_s == pytest.approx(2.0 / 3.0, abs=3 * DT_US * 1e-6)


def test_static_geometry_matches_the_primitives():
    world = World(parse_course(SPHERE_COURSE))
    geo = StaticGeometry(world)
    static = [*world.boxes, *world.spheres, *world.cylinders]
    rng = np.random.default_rng(1)
    for p in rng.uniform([-15, -15, -10], [25, 25, 1], size=(300, 3)):
        d = geo.distances(p)
        ref_d = [prim.distance(p) for prim in static]
        assert d == pytest.approx(ref_d, abs=1e-9)
        assert [geo.distance_one(i, tuple(p)) for i in range(geo.count)] == pytest.approx(
            ref_d, abs=1e-9)
        assert [geo.labels[i] for i in geo.label_ids] == [prim.label for prim in static]


def test_referee_collisions_match_brute_force_on_a_random_walk():
    # the clearance bounds must never hide a contact: compare with sphere_hits every step
    data = dict(SPHERE_COURSE, goal={"north_m": 50, "east_m": 50, "down_m": -2,
                                     "radius_m": 1},
                random_drones={"count": 2, "speed_mps": 4.0, "radius_m": 0.5,
                               "altitude_m": 3.0, "seed": 3,
                               "regions": [{"north_min_m": -5, "north_max_m": 15,
                                            "east_min_m": 5, "east_max_m": 15}]})
    course = parse_course(data)
    # re-arm after one step: an event whenever something is touched that was not touched
    # on the step before
    ref, world = make_referee(course, radius_m=0.3, rearm_s=DT_US * 1e-6)
    rng = np.random.default_rng(7)
    # wander between points near the obstacles' surfaces, the gate bars and the drones
    anchors = np.array([(0.0, 17.5, -3.0), (3.5, 20.0, -5.0), (20.0, 0.6, -4.0),
                        (-10.0, -10.0, -6.0), (10.0, 0.8, -2.0), (10.0, 0.0, -2.8),
                        (5.0, 10.0, -3.0)])
    p = np.array([5.0, 5.0, -3.0])
    goal = anchors[0]
    expected, got, touching = [], [], set()
    for step in range(1, 40001):
        d = goal - p
        if np.linalg.norm(d) < 0.5:
            goal = anchors[rng.integers(len(anchors))] + rng.normal(0, 0.7, 3)
        v = d / max(np.linalg.norm(d), 1e-9) * 8.0 + rng.normal(0, 6.0, 3)
        p = p + v * DT_US * 1e-6
        p[2] = min(p[2], -0.5)
        world.step(DT_US * 1e-6)
        got += [e.what for e in ref.update(step * DT_US, p, v, False)
                if e.kind == COLLISION and not e.what.startswith("gate")]
        now = {x for x in sphere_hits(world, p, 0.3) if not x.startswith("gate")}
        expected += sorted(now - touching)
        touching = now
    assert len(expected) > 10 and {"house 0", "tree 0", "ball 0"} <= set(expected)
    assert got == expected


@pytest.mark.parametrize("case", SPHERE_CASES, ids=[c[0] for c in SPHERE_CASES])
def test_sphere_hits_cases(case):
    _, p, radius, labels = case
    world = World(parse_course(SPHERE_COURSE))
    assert sphere_hits(world, p, radius) == labels


# --------------------------------------------------------------------------- fence, goal
FENCE = {"polygon_ne_m": [[-50, -50], [50, -50], [50, 50], [-50, 50]],
         "min_alt_m": 1.0, "max_alt_m": 10.0}


def test_fence_exit_and_return():
    ref, _ = make_referee(make_course([(10, 0, -2, 0)], fence=FENCE))
    # climb out from the ground (below the 1 m floor is fine until first above it)
    events, t = fly(ref, [(0, 0, 0), (0, 0, -5)], 2.0, on_ground=on_ground_flag)
    assert kinds(events, FENCE_EXIT) == []
    # above the ceiling and back, then out across the east side, lingering, and back
    events, t = fly(ref, [(0, 0, -5), (0, 0, -12), (0, 0, -5), (0, 60, -5), (10, 60, -5),
                          (0, 40, -5)], 5.0, t0_us=t + DT_US)
    fence_events = kinds(events, FENCE_EXIT, FENCE_RETURN)
    assert [e.kind for e in fence_events] == [FENCE_EXIT, FENCE_RETURN] * 2
    assert -fence_events[0].position_ned_m[2] > 10.0
    assert fence_events[2].position_ned_m[1] >= 50.0
    # below the floor once airborne is an exit too
    events, _ = fly(ref, [(0, 40, -5), (0, 40, -0.5)], 2.0, t0_us=t + DT_US)
    assert [e.kind for e in kinds(events, FENCE_EXIT, FENCE_RETURN)] == [FENCE_EXIT]
    assert ref.result().fence_exits == 3


def test_goal_reached():
    course = make_course([], goal={"north_m": 30, "east_m": 0, "down_m": -5, "radius_m": 1.0})
    ref, _ = make_referee(course)
    events, _ = fly(ref, [(0, 0, -5), (40, 0, -5)], 10.0)
    goal = kinds(events, GOAL_REACHED)
    assert len(goal) == 1 and goal[0].time_s == pytest.approx(2.9, abs=DT_US * 1e-6)
    assert kinds(events, FINISHED)[0].race_time_s == pytest.approx(2.9, abs=DT_US * 1e-6)
    res = ref.result()
    assert res.goal_reached and res.completed and res.gates_total == 0


def test_goal_missed_is_not_completed():
    course = make_course([], goal={"north_m": 30, "east_m": 0, "down_m": -5, "radius_m": 1.0})
    ref, _ = make_referee(course)
    fly(ref, [(0, 0, -5), (40, 3, -5)], 10.0)
    res = ref.result()
    assert not res.goal_reached and not res.completed and res.race_time_s is None


# --------------------------------------------------------------------------- result
def test_result_json_fields():
    course = make_course([(10, 0, -2, 0), (20, 5, -2, 0)], laps=1)
    ref, _ = make_referee(course)
    events, _ = fly(ref, [(0, 0, -2), (30, 0, -2)], 10.0)
    res = ref.result()
    d = res.to_json_dict()
    assert set(d) == {
        "course", "completed", "finished", "gates_passed", "gates_total",
        "gates_missed", "missed_gates", "collisions", "collision_list", "fence_exits",
        "lap_times_s", "race_time_s", "max_speed_mps", "mean_speed_mps", "distance_flown_m",
        "airborne_time_s", "goal_reached", "race_distance_m", "race_mean_speed_mps"}
    assert d["course"] == "test" and d["completed"] is False
    assert (d["gates_passed"], d["gates_total"], d["gates_missed"]) == (1, 2, 0)
    assert d["race_time_s"] is None and d["lap_times_s"] == []
    assert d["race_distance_m"] is None and d["race_mean_speed_mps"] is None  # not finished
    assert d["distance_flown_m"] == pytest.approx(30.0)
    assert json.loads(json.dumps(d)) == d
    for e in events:
        j = e.to_json_dict()
        assert j["event"] == e.kind and json.loads(json.dumps(j)) == j
    passed = kinds(events, GATE_PASSED)[0].to_json_dict()
    assert set(passed) == {"event", "time_s", "gate_index", "lap", "speed_mps",
                           "position_ned_m"}


def test_result_lists_collisions():
    ref, _ = make_referee(make_course([(10, 0, -2, 0)]))
    fly(ref, [(0, 0.8, -2), (20, 0.8, -2)], 10.0)
    d = ref.result().to_json_dict()
    assert d["collisions"] == 1
    assert d["collision_list"][0]["what"] == "gate 0"
    assert d["collision_list"][0]["event"] == COLLISION


def test_time_must_not_go_backwards():
    ref, _ = make_referee(make_course([(10, 0, -2, 0)]))
    ref.update(1000, np.zeros(3), np.zeros(3), False)
    with pytest.raises(ValueError):
        ref.update(999, np.zeros(3), np.zeros(3), False)


# --------------------------------------------------------------------------- shared cases
@pytest.mark.parametrize("case", REFEREE_CASES, ids=[c.name for c in REFEREE_CASES])
def test_segment_crosses_gate_cases(case):
    assert segment_crosses_gate(case.p0_ned_m, case.p1_ned_m, case.gate,
                                case.radius_m) == case.verdict


@pytest.mark.parametrize("case", REFEREE_CASES, ids=[c.name for c in REFEREE_CASES])
def test_referee_agrees_with_the_cases(case):
    g = case.gate
    course = make_course([(g.north_m, g.east_m, g.down_m, g.yaw_deg)],
                         gate_defaults={"width_m": g.width_m, "height_m": g.height_m,
                                        "thickness_m": g.thickness_m})
    ref, _ = make_referee(course, radius_m=case.radius_m)
    v = np.zeros(3)
    events = ref.update(0, np.array(case.p0_ned_m), v, False)
    events += ref.update(DT_US, np.array(case.p1_ned_m), v, False)
    assert bool(kinds(events, GATE_PASSED)) == (case.verdict == "pass")
    if case.verdict == "frame":
        assert [e.what for e in kinds(events, COLLISION)] == ["gate 0"]


def test_fast_climb_away_from_the_ground_is_a_take_off_not_a_collision():
    ref, _ = make_referee(make_course([(10, 0, -2, 0)]))
    events, t = hold(ref, (0, 0, 0), 0, 1.0, on_ground=True)
    events, _ = fly(ref, [(0, 0, 0), (0, 0, -4)], 3.0, t0_us=t + DT_US,
                    on_ground=on_ground_flag)
    assert kinds(events, RACE_START) and kinds(events, COLLISION) == []
    assert not ground_impact((0, 0, -0.05), (0, 0, -3.0), 0.15)  # climbing at 3 m/s
    assert ground_impact((0, 0, -0.05), (0, 0, 3.0), 0.15)  # sinking at 3 m/s


def test_race_speed_counts_from_lift_off_to_the_finish_only():
    """Flown after the finish (braking, hovering) lowers the airborne mean, not the race's."""
    course = make_course([(10, 0, -2, 0)])
    ref, _ = make_referee(course)
    _, t_us = fly(ref, [(0, 0, -2), (20, 0, -2)], 10.0)  # finishes at 10 m, 1 s in
    fly(ref, [(20, 0, -2), (20.5, 0, -2)], 0.25, t0_us=t_us + DT_US)  # then creeps 2 s
    res = ref.result()
    assert res.race_time_s == pytest.approx(1.0, abs=1e-6)
    assert res.race_distance_m == pytest.approx(10.0, abs=0.05)
    assert res.race_mean_speed_mps == pytest.approx(10.0, rel=0.01)
    assert res.mean_speed_mps == pytest.approx(20.5 / 4.0, rel=0.01)  # 4 s airborne
