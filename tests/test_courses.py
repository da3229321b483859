"""The shipped course files: they load, they are flyable by a straight-line racer, and broken
copies of them are rejected with a one-line CourseError that names the file and the field."""
from __future__ import annotations

import math
import subprocess
import sys
from collections import deque
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from missions.course import (SCHEMA_VERSION, Course, CourseError, load_course, parse_course,
                             point_in_polygon, shipped_courses)
from sitl.world import World, gate_bars

REPO = Path(__file__).resolve().parents[1]
MISSIONS = REPO / "missions"

GATE_COURSES = ["circle8", "circle4", "s5", "figure8", "track11-train", "track11-test",
                "godrones"]
ALL_COURSES = GATE_COURSES + ["neighborhood"]

# Flyability limits for a racer that flies straight lines between gate centres.
GATE_CLEARANCE_M = 1.5  # from the bars of every gate other than the segment's two ends
OBSTACLE_CLEARANCE_M = 1.5
MAX_TURN_DEG = 100.0  # between consecutive segments
MAX_NORMAL_ERROR_DEG = 35.0  # gate normal vs the bisector of the path through it
MAX_CROSSING_DEG = 55.0  # any segment vs the normal of a gate it passes through
MAX_CLIMB_DEG = 20.0  # slope of a segment
FENCE_MARGIN_M = 3.0
OVERSHOOT_M = 3.0  # straight flight past the finish gate that must stay clear
STEP_M = 0.1


# --------------------------------------------------------------------------- geometry helpers
def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(_unit(a), _unit(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _horizontal(v: np.ndarray) -> np.ndarray:
    return np.array([v[0], v[1], 0.0])


def _heading(yaw_deg: float) -> np.ndarray:
    yaw = math.radians(yaw_deg)
    return np.array([math.cos(yaw), math.sin(yaw), 0.0])


def _normal(gate) -> np.ndarray:
    return _heading(gate.yaw_deg)


def _centre(gate) -> np.ndarray:
    return np.array(gate.center_ned_m, dtype=float)


def race_path(course: Course) -> list[tuple[np.ndarray, int | None]]:
    """The baseline racer's polyline: the start lifted to gate 0's height, then every gate
    centre, lap after lap. Each point carries its gate index (None for the start)."""
    g0 = course.gates[0]
    lifted = np.array([course.start.north_m, course.start.east_m, g0.down_m])
    pts: list[tuple[np.ndarray, int | None]] = [(lifted, None)]
    for _ in range(course.laps):
        pts += [(_centre(g), i) for i, g in enumerate(course.gates)]
    return pts


def centre_line_length_m(course: Course) -> float:
    """Length of the race path (take-off climb excluded)."""
    pts = [p for p, _ in race_path(course)]
    return float(sum(np.linalg.norm(b - a) for a, b in zip(pts, pts[1:])))


def _samples(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = max(2, int(math.ceil(np.linalg.norm(b - a) / STEP_M)) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def _edge_distance(n: float, e: float, poly) -> float:
    """Horizontal distance from a point to the nearest edge of a polygon."""
    best = math.inf
    p = np.array([n, e])
    for i in range(len(poly)):
        a, b = np.array(poly[i]), np.array(poly[(i + 1) % len(poly)])
        t = float(np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(p - (a + t * (b - a)))))
    return best


def _static_obstacles(course: Course) -> list:
    world = World(course)
    return [p for p in world.primitives() if getattr(p, "material", "") != "gate"]


def flyability_problems(course: Course) -> list[str]:
    """Every way the straight-line race path breaks the rules above, as readable lines."""
    problems: list[str] = []
    gates = course.gates
    bars = {i: gate_bars(g, i) for i, g in enumerate(gates)}
    obstacles = _static_obstacles(course)
    fence = course.fence

    def clearance(points: np.ndarray, skip: set[int], what: str) -> None:
        for i, gate_bars_i in bars.items():
            if i in skip:
                continue
            d = min(bar.distance(p) for p in points for bar in gate_bars_i)
            if d < GATE_CLEARANCE_M:
                problems.append(f"{what}: {d:.2f} m from gate {i}'s bars")
        for ob in obstacles:
            d = min(ob.distance(p) for p in points)
            if d < OBSTACLE_CLEARANCE_M:
                problems.append(f"{what}: {d:.2f} m from {ob.label}")
        if fence is not None:
            for p in points:
                if not fence.contains(p[0], p[1], -p[2]):
                    problems.append(f"{what}: leaves the fence at {np.round(p, 1).tolist()}")
                    break

    # Start: on the ground, 4-6 m before gate 0, looking at it; the climb is clear.
    s, g0 = course.start, gates[0]
    lifted = np.array([s.north_m, s.east_m, g0.down_m])
    to_g0 = _horizontal(_centre(g0) - lifted)
    if s.down_m != 0.0:
        problems.append("start is not on the ground")
    if not 4.0 <= np.linalg.norm(to_g0) <= 6.0:
        problems.append(f"start is {np.linalg.norm(to_g0):.1f} m from gate 0 (want 4-6)")
    if _angle_deg(to_g0, _heading(s.yaw_deg)) > 5.0:
        problems.append("start yaw does not point at gate 0")
    clearance(_samples(np.array(s.position_ned_m, dtype=float), lifted), set(), "take-off")

    # Segments between consecutive path points.
    pts = race_path(course)
    for (a, ia), (b, ib) in zip(pts, pts[1:]):
        name = f"segment {'start' if ia is None else ia}->{ib}"
        clearance(_samples(a, b), {ia, ib} - {None}, name)
        slope = math.degrees(math.atan2(abs(b[2] - a[2]), np.linalg.norm((b - a)[:2])))
        if slope > MAX_CLIMB_DEG:
            problems.append(f"{name}: {slope:.0f} deg slope")

    # Past the finish gate.
    (a, _), (b, ib) = pts[-2], pts[-1]
    past = b + _unit(b - a) * OVERSHOOT_M
    clearance(_samples(b, past)[1:], {ib}, "overshoot past the finish")

    # Turns and gate orientation: in and out of every gate along the path.
    for k in range(1, len(pts)):
        p, i = pts[k]
        gate = gates[i]
        d_in = pts[k][0] - pts[k - 1][0]
        d_out = pts[k + 1][0] - p if k + 1 < len(pts) else None
        if _angle_deg(d_in, _normal(gate)) > MAX_CROSSING_DEG:
            problems.append(f"gate {i}: entered {_angle_deg(d_in, _normal(gate)):.0f} deg "
                            f"off its normal")
        if d_out is None:
            # The finish: a gate also passed in earlier laps is oriented for those passes.
            want = _normal(gate) if course.laps > 1 else _horizontal(d_in)
        else:
            turn = _angle_deg(d_in, d_out)
            if turn > MAX_TURN_DEG:
                problems.append(f"gate {i}: turn of {turn:.0f} deg")
            if _angle_deg(d_out, _normal(gate)) > MAX_CROSSING_DEG:
                problems.append(f"gate {i}: left {_angle_deg(d_out, _normal(gate)):.0f} deg "
                                f"off its normal")
            want = _horizontal(_unit(d_in) + _unit(d_out))
        err = _angle_deg(want, _normal(gate))
        if err > MAX_NORMAL_ERROR_DEG:
            problems.append(f"gate {i}: normal {err:.0f} deg off the path bisector")

    # Gates stand clear of the ground and of the fence.
    for i, gate in enumerate(gates):
        lowest = max(float(c[2]) for bar in bars[i] for c in bar.corners())
        if lowest > -0.3:
            problems.append(f"gate {i}: bottom bar {-lowest:.2f} m above ground")
        if fence is not None:
            m = _edge_distance(gate.north_m, gate.east_m, fence.polygon_ne_m)
            if m < FENCE_MARGIN_M:
                problems.append(f"gate {i}: {m:.1f} m from the fence edge")
            top = -gate.down_m + gate.height_m / 2 + gate.thickness_m
            if top > fence.max_alt_m - 1.0:
                problems.append(f"gate {i}: top at {top:.1f} m, fence ceiling "
                                f"{fence.max_alt_m:.1f} m")
    if fence is None:
        problems.append("no fence")
    elif _edge_distance(s.north_m, s.east_m, fence.polygon_ne_m) < FENCE_MARGIN_M:
        problems.append("start: too close to the fence edge")
    return problems


def plan_crossing(seg1, seg2) -> tuple[np.ndarray, float] | None:
    """Where two 3-D segments cross in plan view, and their height difference there."""
    (a, b), (c, d) = seg1, seg2
    r, s = (b - a)[:2], (d - c)[:2]
    den = r[0] * s[1] - r[1] * s[0]
    if abs(den) < 1e-9:
        return None
    q = (c - a)[:2]
    t = (q[0] * s[1] - q[1] * s[0]) / den
    u = (q[0] * r[1] - q[1] * r[0]) / den
    if not (0 < t < 1 and 0 < u < 1):
        return None
    return a[:2] + t * r, abs((a[2] + t * (b - a)[2]) - (c[2] + u * (d - c)[2]))


def _heading_turns(course: Course) -> list[float]:
    """Signed horizontal turn at every gate with an outgoing leg (+ = right, yaw increasing)."""
    pts = [p for p, _ in race_path(course)]
    out = []
    for k in range(1, len(pts) - 1):
        a, b = pts[k] - pts[k - 1], pts[k + 1] - pts[k]
        turn = math.degrees(math.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1]))
        out.append(turn)
    return out


# --------------------------------------------------------------------------- loading
def test_every_expected_course_is_shipped():
    names = {p.stem for p in shipped_courses()}
    assert set(ALL_COURSES) <= names


@pytest.mark.parametrize("path", shipped_courses(), ids=lambda p: p.stem)
def test_shipped_course_loads(path):
    course = load_course(path)
    assert course.source == str(path)
    # a shipped course is found by its name too, and parse_course gives the same result
    assert replace(load_course(path.stem), source=str(path)) == course
    assert parse_course(yaml.safe_load(path.read_text()), str(path)) == course


@pytest.mark.parametrize("name", ALL_COURSES)
def test_course_header(name):
    path = MISSIONS / f"{name}.yaml"
    course = load_course(path)
    assert yaml.safe_load(path.read_text())["schema"] == SCHEMA_VERSION
    assert course.name == name
    assert course.description and "\n" not in course.description
    assert (course.origin.lat_deg, course.origin.lon_deg, course.origin.alt_m) == \
        (47.397742, 8.545594, 488.0)
    assert course.start.down_m == 0.0
    assert course.fence is not None
    assert point_in_polygon(course.start.north_m, course.start.east_m,
                            course.fence.polygon_ne_m)


@pytest.mark.parametrize("name", GATE_COURSES)
def test_gate_course_is_flyable_by_a_straight_line_racer(name):
    course = load_course(name)
    assert flyability_problems(course) == []


def test_flyability_check_catches_a_blocked_segment():
    # a copy of circle8 with gate 1 moved onto the straight line from gate 3 to gate 4
    c = load_course("circle8")
    g3, g4 = c.gates[3], c.gates[4]
    blocker = replace(g3, north_m=(g3.north_m + g4.north_m) / 2,
                      east_m=(g3.east_m + g4.east_m) / 2, yaw_deg=g3.yaw_deg + 90)
    gates = list(c.gates)
    gates[1] = blocker
    bad = replace(c, gates=tuple(gates))
    problems = flyability_problems(bad)
    assert any("gate 1's bars" in p for p in problems)
    assert any("turn of" in p for p in problems)


# --------------------------------------------------------------------------- seed 002
SEED_002 = {"circle8": (8, 1), "circle4": (4, 2), "s5": (5, 1), "figure8": (6, 1)}


@pytest.mark.parametrize("name", SEED_002)
def test_seed_002_course_shape(name):
    course = load_course(name)
    n_gates, laps = SEED_002[name]
    assert (len(course.gates), course.laps) == (n_gates, laps)
    for g in course.gates:
        assert (g.width_m, g.height_m, g.thickness_m) == (1.5, 1.5, 0.1)
        assert 2.0 <= -g.down_m <= 3.0
    # neighbouring gates 8-15 m apart; figure8's crossing leg may be longer
    pts = [_centre(g) for g in course.gates]
    legs = [float(np.linalg.norm(b - a)) for a, b in zip(pts, pts[1:])]
    longest = 18.0 if name == "figure8" else 15.0
    assert all(8.0 <= d <= longest for d in legs), legs


def test_circles_are_circles():
    for name in ("circle8", "circle4"):
        course = load_course(name)
        pts = np.array([[g.north_m, g.east_m] for g in course.gates])
        radii = np.linalg.norm(pts - pts.mean(axis=0), axis=1)
        assert np.ptp(radii) < 0.05, name
        turns = _heading_turns(course)[1:]  # after gate 0, every turn is the same right turn
        assert np.ptp(turns) < 1.0 and turns[0] > 0, name


def test_s5_turns_both_ways():
    turns = _heading_turns(load_course("s5"))
    assert max(turns) > 60 and min(turns) < -60


def test_figure8_crossing_is_clear():
    course = load_course("figure8")
    g = [_centre(x) for x in course.gates]
    legs = list(zip(g, g[1:] + g[:1]))  # 0->1 ... 5->0
    found = [(i, j, plan_crossing(legs[i], legs[j]))
             for i in range(6) for j in range(i + 2, 6) if (i, j) != (0, 5)]
    found = [(i, j, x) for i, j, x in found if x is not None]
    # the loop crosses itself once: the 2->3 leg over the closing 5->0 leg, 1 m higher
    assert [(i, j) for i, j, _ in found] == [(2, 5)]
    at, dz = found[0][2]
    assert dz == pytest.approx(1.0, abs=0.05)
    for gate in course.gates:
        assert np.hypot(gate.north_m - at[0], gate.east_m - at[1]) > 5.0
    # the first lobe turns right, the second left
    turns = _heading_turns(course)
    assert min(turns[1:3]) > 60 and max(turns[3:5]) < -60


# --------------------------------------------------------------------------- seed 004
@pytest.mark.parametrize("name", ["track11-train", "track11-test"])
def test_track11_field(name):
    course = load_course(name)
    assert len(course.gates) == 11
    for g in course.gates:
        assert (g.width_m, g.height_m) == (2.0, 2.0)
    pts = [_centre(g) for g in course.gates]
    legs = [float(np.linalg.norm(b - a)) for a, b in zip(pts, pts[1:])]
    assert all(4.5 <= d <= 5.5 for d in legs), legs
    poly = np.array(course.fence.polygon_ne_m)
    assert len(poly) == 4 and np.ptp(poly[:, 0]) == 100.0 and np.ptp(poly[:, 1]) == 100.0


def test_track11_train_and_test_layouts_differ():
    train, test = load_course("track11-train"), load_course("track11-test")
    a = np.array([_centre(g) for g in train.gates])
    b = np.array([_centre(g) for g in test.gates])
    nearest = np.min(np.linalg.norm(b[:, None, :] - a[None, :, :], axis=2), axis=1)
    assert np.sum(nearest > 1.0) >= 6  # most test gates stand where no training gate does


# --------------------------------------------------------------------------- seeds 000/001
def test_godrones_track():
    course = load_course("godrones")
    assert 10 <= len(course.gates) <= 14
    alts = [-g.down_m for g in course.gates]
    assert max(alts) - min(alts) >= 2.0
    assert len({(g.width_m, g.height_m) for g in course.gates}) >= 3
    turns = _heading_turns(course)
    assert max(turns) > 30 and min(turns) < -30
    noise = course.gate_map_noise
    assert 0.5 <= noise.position_std_m <= 1.5 and 5.0 <= noise.yaw_std_deg <= 15.0
    assert noise.seed != 0
    for name in GATE_COURSES:
        if name != "godrones":
            assert load_course(name).gate_map_noise.position_std_m == 0.0


# --------------------------------------------------------------------------- seed 003
GRID_M = 0.5
NEIGHBORHOOD_CLEARANCE_M = 1.0  # a 0.3 m drone plus margin


def _distance_field(prim, pts: np.ndarray) -> np.ndarray:
    """Vectorised ``prim.distance`` for an (N, 3) array."""
    kind = type(prim).__name__
    if kind == "Box":
        local = (pts - prim.center_ned_m) @ prim.rotation
        d = np.maximum(np.abs(local) - prim.half_extents_m, 0.0)
        return np.linalg.norm(d, axis=1)
    if kind == "Cylinder":
        d = pts - prim.center_ned_m
        radial = np.maximum(np.hypot(d[:, 0], d[:, 1]) - prim.radius_m, 0.0)
        axial = np.maximum(np.abs(d[:, 2]) - prim.half_height_m, 0.0)
        return np.hypot(radial, axial)
    return np.maximum(np.linalg.norm(pts - prim.center_ned_m, axis=1) - prim.radius_m, 0.0)


def free_space(course: Course, altitude_m: float):
    """A grid over the fence at one altitude: (north values, east values, free mask)."""
    poly = np.array(course.fence.polygon_ne_m)
    ns = np.arange(poly[:, 0].min(), poly[:, 0].max() + 1e-9, GRID_M)
    es = np.arange(poly[:, 1].min(), poly[:, 1].max() + 1e-9, GRID_M)
    nn, ee = np.meshgrid(ns, es, indexing="ij")
    pts = np.stack([nn.ravel(), ee.ravel(), np.full(nn.size, -altitude_m)], axis=1)
    clear = np.full(nn.size, np.inf)
    for prim in _static_obstacles(course):
        clear = np.minimum(clear, _distance_field(prim, pts))
    inside = np.array([point_in_polygon(n, e, course.fence.polygon_ne_m)
                       and _edge_distance(n, e, course.fence.polygon_ne_m) >= 1.0
                       for n, e in pts[:, :2]])
    free = (clear >= NEIGHBORHOOD_CLEARANCE_M) & inside
    return ns, es, free.reshape(nn.shape)


def shortest_path_m(ns, es, free, a, b) -> float | None:
    """8-connected breadth-first search on the grid; the path length, or None."""
    def cell(p):
        return int(round((p[0] - ns[0]) / GRID_M)), int(round((p[1] - es[0]) / GRID_M))
    start, goal = cell(a), cell(b)
    if not (free[start] and free[goal]):
        return None
    dist = {start: 0.0}
    queue = deque([start])
    steps = [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)]
    while queue:
        c = queue.popleft()
        if c == goal:
            return dist[c]
        for i, j in steps:
            n = (c[0] + i, c[1] + j)
            if (0 <= n[0] < free.shape[0] and 0 <= n[1] < free.shape[1] and free[n]
                    and n not in dist):
                dist[n] = dist[c] + GRID_M * math.hypot(i, j)
                queue.append(n)
    return None


def test_distance_field_matches_the_world():
    course = load_course("neighborhood")
    pts = np.random.default_rng(0).uniform([-12, -32, -8], [62, 32, 0], size=(200, 3))
    for prim in _static_obstacles(course):
        assert _distance_field(prim, pts) == pytest.approx([prim.distance(p) for p in pts])


def test_neighborhood_world():
    course = load_course("neighborhood")
    assert course.gates == () and course.goal is not None and course.obstacles
    kinds = {ob.kind for ob in course.obstacles}
    assert {"box", "cylinder", "sphere"} <= kinds
    alt = course.random_drones.altitude_m
    goal = np.array([course.goal.north_m, course.goal.east_m, course.goal.down_m])
    assert -goal[2] == pytest.approx(alt)  # the goal is at the fixed flight altitude
    start = np.array(course.start.position_ned_m, dtype=float)
    start_air = np.array([start[0], start[1], -alt])
    assert 40.0 <= np.linalg.norm((goal - start_air)[:2]) <= 60.0
    assert course.fence.contains(goal[0], goal[1], -goal[2])
    obstacles = _static_obstacles(course)
    # start, its take-off column and the goal sphere are clear
    column = _samples(start + np.array([0, 0, -0.3]), start_air)
    for prim in obstacles:
        assert min(prim.distance(p) for p in column) >= 2.0, prim.label
        assert prim.distance(goal) >= course.goal.radius_m + 1.0, prim.label
    # houses stand between start and goal: the straight line at flight altitude is blocked
    line = _samples(start_air, goal)
    assert any(min(prim.distance(p) for p in line) == 0.0 for prim in obstacles
               if prim.label.startswith("house"))
    # every roof is above the fence ceiling: houses are flown around, not over
    for ob in course.obstacles:
        if ob.name.startswith("house"):
            assert -ob.center_ned_m[2] + ob.size_m[2] / 2 > course.fence.max_alt_m > alt


def test_neighborhood_has_a_way_round_the_houses():
    course = load_course("neighborhood")
    alt = course.random_drones.altitude_m
    ns, es, free = free_space(course, alt)
    start = (course.start.north_m, course.start.east_m)
    goal = (course.goal.north_m, course.goal.east_m)
    length = shortest_path_m(ns, es, free, start, goal)
    straight = math.dist(start, goal)
    assert length is not None and straight * 1.2 < length < straight * 2.0


def test_neighborhood_random_drones_keep_to_clear_roads():
    course = load_course("neighborhood")
    spec = course.random_drones
    assert spec.count == 0 and len(spec.regions) >= 2
    assert spec.altitude_m == pytest.approx(3.0)
    ns, es, free = free_space(course, spec.altitude_m)
    for reg in spec.regions:
        assert all(course.fence.contains(n, e, spec.altitude_m)
                   for n in (reg.north_min_m, reg.north_max_m)
                   for e in (reg.east_min_m, reg.east_max_m))
        # the whole region is clear of static obstacles at the drones' altitude
        mask = ((ns[:, None] >= reg.north_min_m) & (ns[:, None] <= reg.north_max_m)
                & (es[None, :] >= reg.east_min_m) & (es[None, :] <= reg.east_max_m))
        pts = np.array([(n, e, -spec.altitude_m) for n in ns for e in es])[mask.ravel()]
        for prim in _static_obstacles(course):
            assert _distance_field(prim, pts).min() > spec.radius_m, prim.label
        # and clear of the start and the goal
        assert not reg.contains(course.start.north_m, course.start.east_m)
        assert not reg.contains(course.goal.north_m, course.goal.east_m)
    for n in (0, 1, 2):
        world = World(course.with_drones(n))
        assert len(world.drones.spheres()) == n
        assert all(s.center_ned_m[2] == -spec.altitude_m for s in world.drones.spheres())


# --------------------------------------------------------------------------- broken copies
def _load_yaml(name: str) -> dict:
    return yaml.safe_load((MISSIONS / f"{name}.yaml").read_text())


def _drop(*keys):
    def f(d):
        for k in keys[:-1]:
            d = d[k]
        del d[keys[-1]]
    return f


def _set(*keys_and_value):
    *keys, value = keys_and_value

    def f(d):
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value
    return f


def _both(*fs):
    def f(d):
        for g in fs:
            g(d)
    return f


# (id, base course, change, the field the error must name)
BROKEN = [
    ("no-width", "circle8", _drop("gate_defaults", "width_m"), "gates[0].width_m"),
    ("negative-width", "circle8", _set("gates", 2, "width_m", -1.5), "gates[2].width_m"),
    ("zero-thickness", "s5", _set("gate_defaults", "thickness_m", 0), "gate_defaults.thickness_m"),
    ("string-for-number", "circle8", _set("gates", 1, "north_m", "ten"), "gates[1].north_m"),
    ("bool-for-number", "s5", _set("gates", 0, "down_m", True), "gates[0].down_m"),
    ("huge-number", "s5", _set("gates", 0, "east_m", 10 ** 400), "gates[0].east_m"),
    ("unknown-top-field", "circle8", _set("lapz", 2), "lapz"),
    ("unknown-gate-field", "godrones", _set("gates", 4, "colour", "red"), "gates[4].colour"),
    ("schema-version", "circle8", _set("schema", "mavrace-course/2"), "schema"),
    ("no-schema", "figure8", _drop("schema"), "schema"),
    ("no-name", "figure8", _drop("name"), "name"),
    ("no-origin", "figure8", _drop("origin"), "origin"),
    ("latitude-range", "circle4", _set("origin", "lat_deg", 95.0), "origin.lat_deg"),
    ("laps-zero", "circle4", _set("laps", 0), "laps"),
    ("laps-not-integer", "circle4", _set("laps", 1.5), "laps"),
    ("gate-underground", "circle8", _set("gates", 0, "down_m", 1.0), "gates[0].down_m"),
    ("start-underground", "circle8", _set("start", "down_m", 0.5), "start.down_m"),
    ("gates-not-a-list", "circle8", _set("gates", {"north_m": 1}), "gates"),
    ("gate-not-a-mapping", "circle8", _set("gates", 3, [1, 2, 3]), "gates[3]"),
    ("fence-misses-start", "circle4", _set("start", "north_m", 500.0), "fence.polygon_ne_m"),
    ("gate-outside-fence", "track11-train", _set("gates", 3, "north_m", 80.0), "gates[3]"),
    ("gate-above-fence", "godrones", _set("gates", 0, "down_m", -40.0), "gates[0]"),
    ("fence-band", "s5", _set("fence", "min_alt_m", 20.0), "fence.max_alt_m"),
    ("fence-two-points", "s5", _set("fence", "polygon_ne_m", [[0, 0], [1, 1]]),
     "fence.polygon_ne_m"),
    ("fence-bad-point", "s5", _set("fence", "polygon_ne_m", 1, ["a", 1]),
     "fence.polygon_ne_m[1]"),
    ("bad-obstacle-type", "neighborhood", _set("obstacles", 0, "type", "pyramid"),
     "obstacles[0].type"),
    ("obstacle-short-vector", "neighborhood", _set("obstacles", 1, "center_ned_m", [1.0, 2.0]),
     "obstacles[1].center_ned_m"),
    ("obstacle-negative-size", "neighborhood", _set("obstacles", 0, "size_m", [9, -1, 7]),
     "obstacles[0].size_m"),
    ("sphere-with-size", "neighborhood", _set("obstacles", 10, "size_m", [1, 1, 1]),
     "obstacles[10].size_m"),
    ("drones-without-regions", "neighborhood",
     _both(_set("random_drones", "count", 1), _drop("random_drones", "regions")),
     "random_drones.regions"),
    ("too-many-drones", "neighborhood", _set("random_drones", "count", 65),
     "random_drones.count"),
    ("region-inverted", "neighborhood",
     _set("random_drones", "regions", 0, "north_max_m", 0.0),
     "random_drones.regions[0].north_max_m"),
    ("goal-outside-fence", "neighborhood", _set("goal", "north_m", 500.0), "goal"),
    ("goal-radius", "neighborhood", _set("goal", "radius_m", 0.0), "goal.radius_m"),
    ("no-gates-no-goal", "neighborhood", _drop("goal"), "gates"),
    ("wind-gust", "circle8", _set("wind", {"gust_std_mps": -1.0}), "wind.gust_std_mps"),
    ("wind-tau", "circle8", _set("wind", {"gust_tau_s": 0.0}), "wind.gust_tau_s"),
    ("wind-vector", "circle8", _set("wind", {"mean_ned_mps": [1.0, "x", 0.0]}),
     "wind.mean_ned_mps[1]"),
    ("noise-negative", "godrones", _set("gate_map_noise", "position_std_m", -1.0),
     "gate_map_noise.position_std_m"),
    ("noise-seed", "godrones", _set("gate_map_noise", "seed", 1.5), "gate_map_noise.seed"),
]


def assert_course_error(path: Path, field: str | None, *words: str) -> CourseError:
    with pytest.raises(CourseError) as info:
        load_course(path)
    err, msg = info.value, str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    if field:
        assert err.field == field
        assert f"'{field}'" in msg
    elif field == "":
        assert err.field == ""
    for w in words:
        assert w in msg
    return err


@pytest.mark.parametrize("case", BROKEN, ids=[c[0] for c in BROKEN])
def test_broken_copy_names_file_and_field(tmp_path, case):
    case_id, base, change, field = case
    data = _load_yaml(base)
    change(data)
    path = tmp_path / f"{case_id}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    assert_course_error(path, field)


# (id, text, words the message must contain)
BROKEN_TEXT = [
    ("invalid-yaml", "schema: mavrace-course/1\nname: x\ngates: [1, 2\n", ["valid YAML", "line"]),
    ("colon-in-plain-value", "schema: mavrace-course/1\nname: a: b\n", ["valid YAML", "line 2"]),
    ("duplicate-key", "schema: mavrace-course/1\nname: a\nname: b\n", ["duplicate key 'name'"]),
    ("not-a-mapping", "- 1\n- 2\n", ["must be a mapping"]),
    ("empty", "", ["must be a mapping"]),
]


@pytest.mark.parametrize("case", BROKEN_TEXT, ids=[c[0] for c in BROKEN_TEXT])
def test_broken_text_is_reported_in_one_line(tmp_path, case):
    case_id, text, words = case
    path = tmp_path / f"{case_id}.yaml"
    path.write_text(text)
    assert_course_error(path, None, *words)


def test_unreadable_files(tmp_path):
    missing = tmp_path / "nowhere.yaml"
    assert_course_error(missing, "", "no such file")
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00\x81 not text")
    assert_course_error(binary, "", "UTF-8")
    assert_course_error(tmp_path, "", "cannot be read")  # a directory


def test_a_duplicate_gate_list_is_not_silently_dropped(tmp_path):
    text = (MISSIONS / "circle8.yaml").read_text()
    path = tmp_path / "twice.yaml"
    path.write_text(text + "gates:\n  - {north_m: 1.0, east_m: 0.0, down_m: -2.0}\n")
    assert_course_error(path, None, "duplicate key 'gates'")


def test_with_drones_checks_its_count():
    hood = load_course("neighborhood")
    assert hood.with_drones(2).random_drones.count == 2
    assert hood.random_drones.count == 0  # a copy, the loaded course is unchanged
    with pytest.raises(CourseError) as info:
        load_course("circle8").with_drones(1)
    assert info.value.field == "random_drones.regions" and "circle8" in str(info.value)
    with pytest.raises(CourseError) as info:
        hood.with_drones(-1)
    assert info.value.field == "random_drones.count"
    assert load_course("circle8").with_drones(0).random_drones.count == 0


# --------------------------------------------------------------------------- the CLI
def _check_cli(path: Path | str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sitl.cli", "--check", str(path)],
                          capture_output=True, text=True, cwd=REPO, timeout=120)


@pytest.mark.parametrize("path", shipped_courses(), ids=lambda p: p.stem)
def test_cli_check_accepts_shipped_course(path):
    res = _check_cli(path)
    assert res.returncode == 0, res.stderr
    assert len(res.stdout.strip().splitlines()) == 1
    assert "Traceback" not in res.stdout + res.stderr


@pytest.mark.parametrize("case_id, base, change, field", [
    ("negative-width", "circle8", _set("gates", 2, "width_m", -1.5), "gates[2].width_m"),
    ("unknown-top-field", "s5", _set("lapz", 2), "lapz"),
    ("drones-without-regions", "neighborhood",
     _both(_set("random_drones", "count", 2), _drop("random_drones", "regions")),
     "random_drones.regions"),
])
def test_cli_check_rejects_broken_copy(tmp_path, case_id, base, change, field):
    data = _load_yaml(base)
    change(data)
    path = tmp_path / f"{case_id}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    res = _check_cli(path)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and path.name in lines[0] and field in lines[0]
    assert "Traceback" not in res.stdout + res.stderr


def test_cli_check_rejects_invalid_yaml_and_missing_file(tmp_path):
    bad = tmp_path / "bad-yaml.yaml"
    bad.write_text("schema: mavrace-course/1\ngates: [1, 2\n")
    for path in (bad, tmp_path / "missing.yaml"):
        res = _check_cli(path)
        assert res.returncode == 2
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and path.name in lines[0]
        assert "Traceback" not in res.stdout + res.stderr


# --------------------------------------------------------------------------- the docs
def test_docs_table_matches_the_files():
    text = (REPO / "docs" / "course-format.md").read_text()
    rows = {}
    for line in text.split("## Shipped courses", 1)[1].splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and cells[0] in ALL_COURSES:
            rows[cells[0]] = cells
    assert set(rows) == set(ALL_COURSES)
    for name, (_, _, gates, laps, path, fence) in rows.items():
        course = load_course(name)
        assert int(gates.split()[0]) == len(course.gates), name
        assert int(laps) == course.laps, name
        poly = np.array(course.fence.polygon_ne_m)
        assert fence.startswith(f"{np.ptp(poly[:, 0]):.0f} x {np.ptp(poly[:, 1]):.0f} m"), name
        assert fence.endswith(f"{course.fence.min_alt_m:g}-{course.fence.max_alt_m:g} m"), name
        if course.gates:
            assert float(path) == pytest.approx(centre_line_length_m(course), abs=0.1), name
        else:
            straight = math.dist((course.start.north_m, course.start.east_m),
                                 (course.goal.north_m, course.goal.east_m))
            assert float(path.split()[0]) == pytest.approx(straight, abs=0.1), name
