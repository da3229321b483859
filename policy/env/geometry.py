"""The referee's geometry, vectorized over many drones: gate crossings, collisions, fence.

The definitions are :mod:`sitl.referee`'s (its module docstring is the rule book); this
module evaluates them for ``N`` positions at once, in the dtype of its inputs (the training
env uses float32). ``tests/test_policy_geometry.py`` checks every verdict against the referee
on the shared cases of ``tests/referee_cases.py``.

Positions are component-major ``(3, N)`` NED metres. Per-gate arrays are ``(G, N)``: the gate
frame coordinates ``s`` (along the normal, the direction of flight), ``u`` (right) and
``v`` (down) of every drone relative to every gate centre, from one matrix product.

Verdict codes of :func:`crossing_codes`: ``NONE`` (plane not crossed), ``PASS``,
``BACKWARD``, ``BESIDE``, ``FRAME`` (the sphere strikes the bars where it crosses).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from missions.course import Course, RandomDrones
from sitl.referee import StaticGeometry
from sitl.world import World, gate_corners

NONE, PASS, BACKWARD, BESIDE, FRAME = 0, 1, 2, 3, 4
VERDICT_NAMES = {NONE: None, PASS: "pass", BACKWARD: "backward", BESIDE: "beside",
                 FRAME: "frame"}


class GeometryError(ValueError):
    """The course holds something the batched geometry does not model."""


@dataclass(frozen=True)
class CourseGeometry:
    """A course compiled into arrays. Gate ``i``: centre ``center[i]``, axes ``normal``,
    ``right`` (horizontal) and world down; inner half sizes ``half_w``, ``half_h``; bar
    thickness ``thickness``; inner corners ``corners[i]`` (4, 3): top-left, top-right,
    bottom-right, bottom-left as seen flying through."""
    name: str
    center: np.ndarray  # (G, 3)
    normal: np.ndarray  # (G, 3)
    right: np.ndarray  # (G, 3)
    half_w: np.ndarray  # (G, 1)
    half_h: np.ndarray  # (G, 1)
    thickness: np.ndarray  # (G, 1)
    corners: np.ndarray  # (G, 4, 3)
    local_a: np.ndarray  # (3G, 3): rows n_i, e_i, d for gate i
    local_o: np.ndarray  # (3G, 1)
    fence_polygon: np.ndarray | None  # (E, 2) north, east
    fence_min_alt_m: float
    fence_max_alt_m: float
    static: StaticGeometry | None  # obstacles (not the gates), the referee's compilation

    @property
    def n_gates(self) -> int:
        return len(self.center)

    def as_dtype(self, dtype) -> "CourseGeometry":
        """The same geometry with the gate arrays in ``dtype`` (float32 for training)."""
        cast = {k: getattr(self, k).astype(dtype) for k in (
            "center", "normal", "right", "half_w", "half_h", "thickness", "corners",
            "local_a", "local_o")}
        return replace(self, **cast)


def compile_course(course: Course) -> CourseGeometry:
    """Compile a course; raises :class:`GeometryError` for random drones (moving obstacles
    are not modelled by the training environment)."""
    if course.random_drones.count:
        raise GeometryError(f"{course.source or course.name}: random drones are not modelled "
                            "by the training environment")
    g = len(course.gates)
    yaw = np.radians([gt.yaw_deg for gt in course.gates]).reshape(g)
    normal = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(g)], axis=1)
    right = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros(g)], axis=1)
    down = np.tile([0.0, 0.0, 1.0], (g, 1))
    center = np.array([gt.center_ned_m for gt in course.gates], dtype=float).reshape(g, 3)
    local_a = np.stack([normal, right, down], axis=1).reshape(3 * g, 3)
    local_o = np.einsum("gij,gj->gi", local_a.reshape(g, 3, 3), center).reshape(3 * g, 1)
    col = lambda xs: np.array(xs, dtype=float).reshape(g, 1)  # noqa: E731
    obstacles_only = World(replace(course, gates=(), random_drones=RandomDrones()))
    static = StaticGeometry(obstacles_only)
    fence = course.fence
    return CourseGeometry(
        name=course.name, center=center, normal=normal, right=right,
        half_w=col([gt.width_m / 2 for gt in course.gates]),
        half_h=col([gt.height_m / 2 for gt in course.gates]),
        thickness=col([gt.thickness_m for gt in course.gates]),
        corners=np.array([gate_corners(gt) for gt in course.gates]).reshape(g, 4, 3),
        local_a=local_a, local_o=local_o,
        fence_polygon=None if fence is None else np.array(fence.polygon_ne_m, dtype=float),
        fence_min_alt_m=-math.inf if fence is None else float(fence.min_alt_m),
        fence_max_alt_m=math.inf if fence is None else float(fence.max_alt_m),
        static=static if static.count else None)


# --------------------------------------------------------------------------- gates
def gate_coordinates(geom: CourseGeometry, pos: np.ndarray):
    """(s, u, v), each (G, N): every position in every gate's frame."""
    local = geom.local_a @ pos - geom.local_o
    g = geom.n_gates
    return local[0::3] if g else local[:0], local[1::3], local[2::3]


def crossing_codes(geom: CourseGeometry, c0, c1, radius_m: float):
    """Verdicts (G, N) int8 of the steps from gate coordinates ``c0 = (s0, u0, v0)`` to
    ``c1``, and the crossing fraction (G, N) in [0, 1] (0 where not crossed).

    As the referee: forward when ``s0 < 0 <= s1``, backward when ``s1 < 0 <= s0``; at the
    linearly interpolated crossing point the distance to the bars is the inner margin inside
    the opening and the distance to the outer rectangle outside it; < r is ``FRAME``.
    Only the (few) crossed pairs are evaluated."""
    s0, u0, v0 = c0
    s1, u1, v1 = c1
    codes = np.zeros(s0.shape, np.int8)
    frac = np.zeros(s0.shape, s0.dtype)
    gi, ni = np.nonzero((s0 < 0) != (s1 < 0))
    if len(gi) == 0:
        return codes, frac
    a0, a1 = s0[gi, ni], s1[gi, ni]
    fwd = a0 < 0
    f = a0 / (a0 - a1)
    au = np.abs(u0[gi, ni] + f * (u1[gi, ni] - u0[gi, ni]))
    av = np.abs(v0[gi, ni] + f * (v1[gi, ni] - v0[gi, ni]))
    hw, hh, t = geom.half_w[gi, 0], geom.half_h[gi, 0], geom.thickness[gi, 0]
    inside = (au < hw) & (av < hh)
    inner = np.minimum(hw - au, hh - av)
    outer = np.hypot(np.maximum(au - hw - t, 0), np.maximum(av - hh - t, 0))
    frame = np.where(inside, inner, outer) < radius_m
    codes[gi, ni] = np.where(frame, FRAME, np.where(inside, np.where(fwd, PASS, BACKWARD),
                                                    BESIDE))
    frac[gi, ni] = f
    return codes, frac


def bar_hits(geom: CourseGeometry, c, radius_m: float) -> np.ndarray:
    """(G, N) bool: the sphere at gate coordinates ``c`` touches the gate's bars
    (distance < r). The bars fill the ring between the opening and the outer rectangle,
    ``t`` deep: the distance is ``hypot(ring distance in the plane, slab distance)``. Only
    the pairs within ``t / 2 + r`` of a gate's plane are evaluated."""
    s, u, v = c
    hit = np.zeros(s.shape, bool)
    gi, ni = np.nonzero(np.abs(s) < 0.5 * geom.thickness + radius_m)
    if len(gi) == 0:
        return hit
    au, av = np.abs(u[gi, ni]), np.abs(v[gi, ni])
    hw, hh, t = geom.half_w[gi, 0], geom.half_h[gi, 0], geom.thickness[gi, 0]
    inner = np.maximum(np.minimum(hw - au, hh - av), 0)  # > 0 only inside the opening
    outer_u = np.maximum(au - hw - t, 0)
    outer_v = np.maximum(av - hh - t, 0)
    ring2 = (inner + np.sqrt(outer_u * outer_u + outer_v * outer_v)) ** 2
    ds = np.maximum(np.abs(s[gi, ni]) - 0.5 * t, 0)
    hit[gi, ni] = ring2 + ds * ds < radius_m * radius_m
    return hit


# --------------------------------------------------------------------------- obstacles
def obstacle_hits(geom: CourseGeometry, pos: np.ndarray, radius_m: float) -> np.ndarray:
    """(N,) bool: the sphere touches a static obstacle (the referee's distance functions)."""
    n = pos.shape[1]
    sg = geom.static
    if sg is None:
        return np.zeros(n, bool)
    hit = np.zeros(n, bool)
    if sg.n_batch:
        local = (sg.a @ pos - sg.o[:, None]).reshape(sg.n_batch, 3, n)
        q = np.maximum(np.abs(local) - sg.half[:, :, None], 0.0)
        d = np.sqrt(np.einsum("pin,pin->pn", q, q)) - sg.rounding[:, None]
        hit |= (np.maximum(d, 0.0) < radius_m).any(axis=0)
    if len(sg.cyl_radius):
        dd = pos[None, :, :] - sg.cyl_center[:, :, None]
        radial = np.maximum(np.hypot(dd[:, 0], dd[:, 1]) - sg.cyl_radius[:, None], 0.0)
        axial = np.maximum(np.abs(dd[:, 2]) - sg.cyl_half_height[:, None], 0.0)
        hit |= (np.hypot(radial, axial) < radius_m).any(axis=0)
    return hit


# --------------------------------------------------------------------------- fence
def fence_inside(geom: CourseGeometry, pos: np.ndarray, floor_armed: np.ndarray) -> np.ndarray:
    """(N,) bool, as :meth:`missions.course.Fence.contains` with altitude ``-down``; the
    floor applies only where ``floor_armed`` (the vehicle has been above it)."""
    n = pos.shape[1]
    poly = geom.fence_polygon
    if poly is None:
        return np.ones(n, bool)
    alt = -pos[2]
    inside = (alt <= geom.fence_max_alt_m) & (~floor_armed | (alt >= geom.fence_min_alt_m))
    # even-odd rule, one edge at a time (a fence has a handful of edges)
    x, y = pos[0], pos[1]
    odd = np.zeros(n, bool)
    for i in range(len(poly)):
        n1, e1 = poly[i]
        n2, e2 = poly[(i + 1) % len(poly)]
        if e1 == e2:
            continue
        straddle = (e1 > y) != (e2 > y)
        t = (y - e1) / (e2 - e1)
        odd ^= straddle & (x < n1 + t * (n2 - n1))
    return inside & odd
