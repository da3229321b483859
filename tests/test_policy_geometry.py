"""The training environment's batched geometry judges as the referee does (sitl/referee.py).

Every case of tests/referee_cases.py is checked in float64 and in float32 (what training
uses), then random steps and points near a gate and a fence are compared with the referee's
own functions.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from missions.course import Gate, parse_course
from policy.env import geometry as geo
from sitl.referee import ground_impact, segment_crosses_gate, sphere_hits
from sitl.world import World

try:
    from tests.referee_cases import REFEREE_CASES, SPHERE_CASES, SPHERE_COURSE
except ImportError:  # tests/ is not a package: pytest put it on sys.path
    from referee_cases import REFEREE_CASES, SPHERE_CASES, SPHERE_COURSE


def one_gate_course(gate: Gate, **extra):
    data = {"schema": "mavrace-course/1", "name": "one-gate",
            "origin": {"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 400.0},
            "start": {"north_m": 0.0, "east_m": 0.0},
            "gates": [{"north_m": gate.north_m, "east_m": gate.east_m, "down_m": gate.down_m,
                       "yaw_deg": gate.yaw_deg, "width_m": gate.width_m,
                       "height_m": gate.height_m, "thickness_m": gate.thickness_m}]}
    data.update(extra)
    return parse_course(data)


def verdicts(geom, p0, p1, radius, dtype):
    """Verdict names for segments p0 -> p1 ((3, N) each) against gate 0."""
    g = geom.as_dtype(dtype)
    c0 = geo.gate_coordinates(g, np.asarray(p0, dtype))
    c1 = geo.gate_coordinates(g, np.asarray(p1, dtype))
    codes, frac = geo.crossing_codes(g, c0, c1, dtype(radius))
    assert np.all((frac >= 0) & (frac <= 1))
    return [geo.VERDICT_NAMES[int(c)] for c in codes[0]]


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("case", REFEREE_CASES, ids=lambda c: c.name)
def test_crossing_verdict_matches_the_shared_case(case, dtype):
    geom = geo.compile_course(one_gate_course(case.gate))
    got = verdicts(geom, np.reshape(case.p0_ned_m, (3, 1)), np.reshape(case.p1_ned_m, (3, 1)),
                   case.radius_m, dtype)[0]
    assert got == case.verdict
    assert segment_crosses_gate(case.p0_ned_m, case.p1_ned_m, case.gate, case.radius_m) \
        == case.verdict


def test_random_steps_near_gates_match_the_referee():
    rng = np.random.default_rng(7)
    for gate in {c.gate for c in REFEREE_CASES}:
        geom = geo.compile_course(one_gate_course(gate))
        c = np.array(gate.center_ned_m)
        p0 = c[:, None] + rng.uniform(-1.5, 1.5, size=(3, 3000))
        p1 = p0 + rng.normal(scale=0.4, size=(3, 3000))
        r = 0.15
        ref = [segment_crosses_gate(p0[:, i], p1[:, i], gate, r) for i in range(3000)]
        assert verdicts(geom, p0, p1, r, np.float64) == ref
        got32 = verdicts(geom, p0, p1, r, np.float32)
        assert sum(a != b for a, b in zip(got32, ref)) <= 3  # float32 rounding at borders
        assert sum(v is not None for v in ref) > 300  # the test crosses the plane often


def hits(geom, p, radius, dtype=np.float64):
    g = geom.as_dtype(dtype)
    pos = np.asarray(p, dtype).reshape(3, -1)
    gate = geo.bar_hits(g, geo.gate_coordinates(g, pos), dtype(radius)).any(axis=0)
    return gate, geo.obstacle_hits(g, pos, radius)


@pytest.mark.parametrize("case", SPHERE_CASES, ids=lambda c: c[0])
def test_sphere_hits_match_the_shared_case(case):
    name, point, radius, labels = case
    course = parse_course(SPHERE_COURSE)
    geom = geo.compile_course(course)
    for dtype in (np.float64, np.float32):
        gate, obstacle = hits(geom, point, radius, dtype)
        assert bool(gate[0]) == ("gate 0" in labels)
        assert bool(obstacle[0]) == any(not lab.startswith("gate") for lab in labels)
    assert sphere_hits(World(course), point, radius) == labels


def test_random_points_hit_what_the_referee_hits():
    course = parse_course(SPHERE_COURSE)
    world, geom = World(course), geo.compile_course(course)
    rng = np.random.default_rng(3)
    centres = [((10.0, 0.0, -2.0), 1.2), ((0.0, 20.0, -3.0), 5.0), ((20.0, 0.0, -4.0), 5.0),
               ((-10.0, -10.0, -5.0), 2.0)]
    pts = np.concatenate([np.array(c)[None] + rng.uniform(-s, s, size=(1500, 3))
                          for c, s in centres])
    gate, obstacle = hits(geom, pts.T, 0.2)
    for i, p in enumerate(pts):
        labels = sphere_hits(world, p, 0.2)
        assert gate[i] == ("gate 0" in labels), p
        assert obstacle[i] == any(not lab.startswith("gate") for lab in labels), p
    assert gate.sum() > 50 and obstacle.sum() > 200


def test_fence_matches_the_course_fence():
    course = one_gate_course(REFEREE_CASES[0].gate, fence={
        "polygon_ne_m": [[-10, -10], [-10, 10], [5, 14], [12, 0], [5, -12]],
        "min_alt_m": 1.0, "max_alt_m": 8.0})
    geom = geo.compile_course(course)
    rng = np.random.default_rng(5)
    pts = rng.uniform([-15, -15, -10], [15, 15, 0.5], size=(5000, 3))
    armed = rng.uniform(size=5000) < 0.5
    got = geo.fence_inside(geom, pts.T.astype(np.float32), armed)
    for i, (n, e, d) in enumerate(pts):
        alt = -d
        inside = course.fence.contains(n, e, alt) if armed[i] else \
            (alt <= course.fence.max_alt_m and course.fence.contains(n, e, max(alt, 1.0)))
        assert got[i] == inside


def test_random_drones_are_refused():
    course = parse_course({**SPHERE_COURSE, "random_drones": {
        "count": 2, "regions": [{"north_min_m": 0, "north_max_m": 5, "east_min_m": 0,
                                 "east_max_m": 5}]}})
    with pytest.raises(geo.GeometryError, match="random drones"):
        geo.compile_course(course)


def test_ground_impact_limits_are_the_referees():
    from policy.env.dynamics import GROUND_MAX_HORIZONTAL_MPS, GROUND_MAX_VERTICAL_MPS
    p = (0.0, 0.0, -0.05)
    assert ground_impact(p, (0.0, 0.0, GROUND_MAX_VERTICAL_MPS + 0.01), 0.15)
    assert not ground_impact(p, (0.0, 0.0, GROUND_MAX_VERTICAL_MPS - 0.01), 0.15)
    assert ground_impact(p, (GROUND_MAX_HORIZONTAL_MPS + 0.01, 0.0, 0.0), 0.15)
    assert not math.isnan(GROUND_MAX_HORIZONTAL_MPS)
