"""Vectorized ray-primitive intersection kernels for the depth camera.

Every kernel takes one ray origin ``o`` (3,) and a bundle of directions ``d`` given as three
component arrays ``(dx, dy, dz)`` of any common broadcast shape ``S`` (the depth camera passes
(h, w) pixel rectangles). Directions need not be unit length: the returned parameter ``t`` is
in units of ``d``, so the hit point is ``o + t * d``. With camera rays scaled to a unit optical-
axis component, ``t`` is the z-depth directly.

Each kernel returns ``t`` of shape ``S`` (float64): the entry distance of the first hit in front
of the origin, ``0`` where the origin is inside the primitive, and ``inf`` where the ray misses.
Primitive coordinates follow :mod:`sitl.world` (NED, ``down`` is +z, ground at ``down = 0``).
"""
from __future__ import annotations

import numpy as np

Dirs = tuple[np.ndarray, np.ndarray, np.ndarray]


def ray_box(o_local: np.ndarray, d_local: Dirs, half_extents: np.ndarray) -> np.ndarray:
    """Slab test against an axis-aligned box centred at the origin of its own frame.

    ``o_local`` (3,) and ``d_local`` are already expressed in the box frame; ``half_extents``
    (3,). Returns t of the directions' broadcast shape.
    """
    tmin = tmax = None
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for k in range(3):
            inv = 1.0 / d_local[k]
            t1 = (-half_extents[k] - o_local[k]) * inv
            t2 = (half_extents[k] - o_local[k]) * inv
            lo, hi = np.fmin(t1, t2), np.fmax(t1, t2)  # fmin/fmax skip the NaN of 0 * inf
            tmin = lo if tmin is None else np.fmax(tmin, lo)
            tmax = hi if tmax is None else np.fmin(tmax, hi)
    tmin = np.maximum(tmin, 0.0)
    return np.where(tmax >= tmin, tmin, np.inf)


def ray_vertical_cylinder(o_rel: np.ndarray, d: Dirs, radius: float,
                          half_height: float) -> np.ndarray:
    """Vertical (axis along down) capped cylinder; ``o_rel`` (3,) is the origin minus the axis
    mid-point."""
    ox, oy, oz = (float(v) for v in o_rel)
    dx, dy, dz = d
    c = ox * ox + oy * oy - radius * radius
    shape = np.broadcast_shapes(np.shape(dx), np.shape(dy), np.shape(dz))
    if c <= 0.0 and abs(oz) <= half_height:
        return np.zeros(shape)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # mantle: |(o + t d)_xy| = r, first root, hit point within the height
        a = dx * dx + dy * dy
        b = ox * dx + oy * dy
        disc = b * b - a * c
        t_side = (-b - np.sqrt(disc)) / a
        z_side = oz + t_side * dz
        side_ok = (disc >= 0.0) & (t_side >= 0.0) & (np.abs(z_side) <= half_height)
        t = np.where(side_ok, t_side, np.inf)
        # the cap facing the origin, if the origin is above or below the cylinder
        if abs(oz) > half_height:
            plane = -half_height if oz < 0.0 else half_height
            t_cap = (plane - oz) / dz
            px, py = ox + t_cap * dx, oy + t_cap * dy
            cap_ok = (t_cap >= 0.0) & (px * px + py * py <= radius * radius)
            t = np.where(cap_ok, np.fmin(t, t_cap), t)
    return np.broadcast_to(t, shape)


def ray_sphere(o_rel: np.ndarray, d: Dirs, radius: float) -> np.ndarray:
    """Sphere; ``o_rel`` (3,) is the origin minus the centre."""
    ox, oy, oz = (float(v) for v in o_rel)
    dx, dy, dz = d
    c = ox * ox + oy * oy + oz * oz - radius * radius
    shape = np.broadcast_shapes(np.shape(dx), np.shape(dy), np.shape(dz))
    if c <= 0.0:
        return np.zeros(shape)
    a = dx * dx + dy * dy + dz * dz
    b = ox * dx + oy * dy + oz * dz
    with np.errstate(invalid="ignore"):
        disc = b * b - a * c
        t = (-b - np.sqrt(disc)) / a
    return np.broadcast_to(np.where((disc >= 0.0) & (t >= 0.0), t, np.inf), shape)


def ray_ground(o_down: float, d_down: np.ndarray) -> np.ndarray:
    """The ground plane ``down = 0`` seen from height ``-o_down``; ``d_down`` is the directions'
    down component, any shape. Only the side of the plane the origin is on can be hit."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o_down / d_down
    toward = d_down > 0.0 if o_down <= 0.0 else d_down < 0.0
    return np.where(toward, t, np.inf)
