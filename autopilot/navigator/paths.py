"""Paths the navigator tracks: sampled 3-D curves, their speed profiles and a path follower.

Pure geometry, no clock and no parameters. Everything is in the world NED frame of
:mod:`missions.frames` (metres, m/s, m/s^2).

A :class:`SampledPath` is a curve sampled densely enough to be treated as a polyline: points
``(N, 3)``, unit tangents ``(N, 3)``, arc length ``s`` ``(N,)`` from 0 to ``length_m`` and the
curvature ``(N,)`` (1/m). :func:`speed_profile` gives the fastest speed at every sample that
respects a maximum speed, a lateral acceleration limit (``v^2 kappa <= a_max``) and braking at
``a_max`` down to a given end speed. :class:`PathFollower` turns a path, a profile and the
vehicle's position into a setpoint: the position is the vehicle's projection onto the path (so
the along-track error is zero and the cross-track error is what the position loop corrects),
the velocity feed-forward is the tangent times the profile speed (slew-limited upward at
``a_max`` so it never steps; in a turn only what the friction circle
``sqrt(a_max^2 - a_lat^2)`` leaves is used to speed up or brake) and the acceleration
feed-forward is the centripetal ``v^2 kappa`` toward the centre of curvature plus the
tangential ``v dv/ds``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class PathError(ValueError):
    """A path that cannot be built (fewer than two distinct points, non-finite input)."""


# --------------------------------------------------------------------------- curves
def hermite_points(p0: np.ndarray, m0: np.ndarray, p1: np.ndarray, m1: np.ndarray,
                   n: int) -> np.ndarray:
    """(n, 3) points of the cubic Hermite curve from ``p0`` (tangent ``m0``) to ``p1``
    (tangent ``m1``), at n evenly spaced parameters t in [0, 1]:
    p(t) = h00 p0 + h10 m0 + h01 p1 + h11 m1."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    t2, t3 = t * t, t * t * t
    h00 = 2 * t3 - 3 * t2 + 1
    h10 = t3 - 2 * t2 + t
    h01 = -2 * t3 + 3 * t2
    h11 = t3 - t2
    return h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1


class SampledPath:
    """A curve as a dense polyline with arc length, unit tangents and curvature."""

    def __init__(self, points_ned_m: np.ndarray):
        pts = np.asarray(points_ned_m, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
            raise PathError(f"points must be a finite (N, 3) array, got shape {pts.shape}")
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-9])  # drop repeated points
        pts = pts[keep]
        if len(pts) < 2:
            raise PathError("a path needs two distinct points")
        d = np.diff(pts, axis=0)
        seg = np.linalg.norm(d, axis=1)
        self.points = pts
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self.length_m = float(self.s[-1])
        seg_t = d / seg[:, None]
        # Vertex tangents: the mean of the adjacent segment directions.
        tan = np.empty_like(pts)
        tan[0], tan[-1] = seg_t[0], seg_t[-1]
        if len(pts) > 2:
            mid = seg_t[:-1] + seg_t[1:]
            tan[1:-1] = mid / np.maximum(np.linalg.norm(mid, axis=1), 1e-12)[:, None]
        self.tangents = tan
        # Curvature vector d(tangent)/ds (points toward the centre of curvature).
        kvec = np.zeros_like(pts)
        if len(pts) > 2:
            ds = (seg[:-1] + seg[1:]) / 2
            kvec[1:-1] = (seg_t[1:] - seg_t[:-1]) / ds[:, None]
            kvec[0], kvec[-1] = kvec[1], kvec[-2]
        self.curvature_vec = kvec
        self.curvature = np.linalg.norm(kvec, axis=1)

    @classmethod
    def line(cls, a_ned_m, b_ned_m, spacing_m: float = 0.25) -> "SampledPath":
        """A straight line, sampled every ``spacing_m`` so that a speed profile on it can
        change between cruise and braking where it should."""
        a, b = np.asarray(a_ned_m, float), np.asarray(b_ned_m, float)
        n = max(int(math.ceil(float(np.linalg.norm(b - a)) / spacing_m)) + 1, 2)
        return cls(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))

    @classmethod
    def hermite(cls, p0, m0, p1, m1, n: int = 160) -> "SampledPath":
        return cls(hermite_points(np.asarray(p0, float), np.asarray(m0, float),
                                  np.asarray(p1, float), np.asarray(m1, float), n))

    def _index(self, s_m: float) -> tuple[int, float]:
        """Segment index i and fraction f with s_i + f (s_{i+1} - s_i) = s (clamped)."""
        s_m = min(max(s_m, 0.0), self.length_m)
        i = int(np.searchsorted(self.s, s_m, side="right")) - 1
        i = min(max(i, 0), len(self.s) - 2)
        f = (s_m - self.s[i]) / (self.s[i + 1] - self.s[i])
        return i, min(max(f, 0.0), 1.0)

    def point(self, s_m: float) -> np.ndarray:
        i, f = self._index(s_m)
        return self.points[i] + f * (self.points[i + 1] - self.points[i])

    def tangent(self, s_m: float) -> np.ndarray:
        i, f = self._index(s_m)
        t = (1 - f) * self.tangents[i] + f * self.tangents[i + 1]
        n = float(np.linalg.norm(t))
        return t / n if n > 1e-12 else self.tangents[i]

    def curvature_vector(self, s_m: float) -> np.ndarray:
        i, f = self._index(s_m)
        return (1 - f) * self.curvature_vec[i] + f * self.curvature_vec[i + 1]

    def project(self, p_ned_m: np.ndarray, s_hint_m: float = 0.0, back_m: float = 1.0,
                ahead_m: float = 4.0) -> float:
        """Arc length of the point of the path nearest to ``p`` among the segments within
        ``[s_hint - back, s_hint + ahead]`` (a local search keeps the progress monotone on
        a path that comes back near itself). When that point is more than ``ahead_m / 4``
        away (the vehicle jumped: an estimator reset), the rest of the path is searched too
        and a point at least that much nearer wins."""
        p = np.asarray(p_ned_m, float)
        lo = max(int(np.searchsorted(self.s, s_hint_m - back_m, side="right")) - 1, 0)
        hi = min(int(np.searchsorted(self.s, s_hint_m + ahead_m, side="left")) + 1,
                 len(self.s) - 1)
        s_loc, d_loc = self._nearest(p, lo, max(hi, lo + 1))
        if d_loc > ahead_m / 4 and hi < len(self.s) - 1:
            s_far, d_far = self._nearest(p, hi, len(self.s) - 1)
            if d_far < d_loc - ahead_m / 4:
                return s_far
        return s_loc

    def _nearest(self, p: np.ndarray, lo: int, hi: int) -> tuple[float, float]:
        """Nearest point to ``p`` on segments lo..hi-1: (arc length, distance)."""
        a = self.points[lo:hi]
        d = self.points[lo + 1:hi + 1] - a
        seg2 = np.einsum("ij,ij->i", d, d)
        f = np.clip(np.einsum("ij,ij->i", p - a, d) / seg2, 0.0, 1.0)
        r = a + f[:, None] * d - p
        dist2 = np.einsum("ij,ij->i", r, r)
        k = int(np.argmin(dist2))
        return (float(self.s[lo + k] + f[k] * (self.s[lo + k + 1] - self.s[lo + k])),
                math.sqrt(float(dist2[k])))


# --------------------------------------------------------------------------- speeds
def speed_profile(path: SampledPath, v_max_mps: float, a_max_mps2: float,
                  v_end_mps: float) -> np.ndarray:
    """(N,) the fastest speed at each sample of ``path``: at most ``v_max``, at most
    ``sqrt(a_max / kappa)`` (lateral acceleration ``v^2 kappa <= a_max``), and able to brake
    at ``a_max`` to every later limit and to ``v_end`` at the end (``v_i^2 <= v_j^2 +
    2 a_max (s_j - s_i)``, a backward pass)."""
    a = max(a_max_mps2, 1e-3)
    kappa = path.curvature
    v = np.minimum(np.sqrt(a / np.maximum(kappa, 1e-9)), v_max_mps)
    v[-1] = min(v[-1], max(v_end_mps, 0.0))
    ds = np.diff(path.s)
    for i in range(len(v) - 2, -1, -1):
        v2 = v[i + 1] * v[i + 1]
        a_t = tangential_budget(a, v2 * kappa[i])
        v[i] = min(v[i], math.sqrt(v2 + 2 * a_t * ds[i]))
    return v


MIN_TANGENTIAL_FRAC = 0.25  # in a turn at the lateral limit, speed still changes at this x a_max


def tangential_budget(a_max_mps2: float, a_lateral_mps2: float) -> float:
    """What the acceleration limit leaves for speeding up or braking while turning: the
    friction circle ``sqrt(a_max^2 - a_lat^2)``, never below ``MIN_TANGENTIAL_FRAC a_max``."""
    rest = a_max_mps2 * a_max_mps2 - a_lateral_mps2 * a_lateral_mps2
    return max(math.sqrt(max(rest, 0.0)), MIN_TANGENTIAL_FRAC * a_max_mps2)


@dataclass(frozen=True)
class FollowOutput:
    """One setpoint along a path (NED): where to be, how fast to move, what to feed forward."""
    s_m: float  # progress along the path
    position_ned_m: np.ndarray  # (3,) the vehicle's projection onto the path
    velocity_ned_mps: np.ndarray  # (3,) feed-forward, along the tangent
    acceleration_ned_mps2: np.ndarray  # (3,) feed-forward: centripetal plus tangential
    tangent_ned: np.ndarray  # (3,) unit tangent at s
    speed_mps: float  # the commanded speed along the path
    remaining_m: float  # path length left after s


class PathFollower:
    """Tracks a :class:`SampledPath` at its speed profile. Pure: ``dt_s`` is passed in.

    ``speed0_mps`` is the speed to start from (the vehicle's speed along the path when the
    follower takes over), so that a new path does not step the velocity feed-forward.
    """

    def __init__(self, path: SampledPath, v_max_mps: float, a_max_mps2: float,
                 v_end_mps: float = 0.0, speed0_mps: float = 0.0, s0_m: float = 0.0,
                 ff_lead_s: float = 0.0, ff_gain: float = 1.0):
        self.path = path
        # The centripetal feed-forward is ff_gain x that of the path ff_lead_s ahead (at the
        # commanded speed): what the vehicle needs now, given the lag of its attitude loops.
        self.ff_lead_s, self.ff_gain = float(ff_lead_s), float(ff_gain)
        self.v_max_mps, self.a_max_mps2 = float(v_max_mps), float(a_max_mps2)
        self.profile = speed_profile(path, v_max_mps, a_max_mps2, v_end_mps)
        self.s_m = float(s0_m)
        self.speed_mps = max(float(speed0_mps), 0.0)

    def set_limits(self, v_max_mps: float, a_max_mps2: float, v_end_mps: float) -> None:
        """New limits from now on (the per-section parameters changed)."""
        self.v_max_mps, self.a_max_mps2 = float(v_max_mps), float(a_max_mps2)
        self.profile = speed_profile(self.path, v_max_mps, a_max_mps2, v_end_mps)

    def profile_speed(self, s_m: float) -> float:
        """The profile at ``s``, interpolated in v^2 (exact for constant braking)."""
        return math.sqrt(float(np.interp(s_m, self.path.s, self.profile ** 2)))

    def update(self, p_ned_m: np.ndarray, dt_s: float) -> FollowOutput:
        path = self.path
        self.s_m = path.project(p_ned_m, self.s_m)
        s = self.s_m
        # Speed: the profile, reached from the current command at no more than a_max.
        v_prof = self.profile_speed(s)
        kvec = path.curvature_vector(s)
        a_lat = float(np.linalg.norm(kvec)) * self.speed_mps ** 2
        a_up = tangential_budget(self.a_max_mps2, a_lat)
        speed = min(v_prof, self.speed_mps + a_up * max(dt_s, 0.0))
        self.speed_mps = speed
        tan = path.tangent(s)
        # Tangential acceleration: v dv/ds of the profile when on it (braking ahead shows up
        # here), the speed-up rate when below it.
        ds = 0.25
        dv_ds = (self.profile_speed(s + ds) - v_prof) / ds if s + ds <= path.length_m else 0.0
        a_tan = speed * dv_ds if speed >= v_prof - 1e-6 else a_up
        if self.ff_lead_s > 0.0:
            kvec = path.curvature_vector(min(s + speed * self.ff_lead_s, path.length_m))
        acc = kvec * (self.ff_gain * speed * speed) + tan * a_tan
        return FollowOutput(s, path.point(s), tan * speed, acc, tan, speed,
                            path.length_m - s)


# --------------------------------------------------------------------- stopping in a fence
FENCE_MARGIN_M = 1.5  # a racer's stop after the finish ends this far inside the fence
FENCE_LAG_S = 0.3  # ... less the speed times this: the cascade takes ~0.3 s to tilt back
FENCE_BRAKE_MAX_MPS2 = 12.0  # 51 deg of tilt: the hardest stop asked for it


def ray_exit_m(p_ne, dir_ne, polygon_ne) -> float:
    """How far from ``p_ne`` along the horizontal direction ``dir_ne`` (unit) the ray
    first crosses an edge of ``polygon_ne`` ((north, east) vertices); inf if it crosses none.
    Edge ``a -> b`` is crossed where ``p + t d = a + u (b - a)``, ``t >= 0``, ``0 <= u <= 1``:
    with ``w = a - p`` and ``x × y = x_n y_e - x_e y_n``, ``t = (w × e) / (d × e)`` and
    ``u = (w × d) / (d × e)``."""
    px, py = float(p_ne[0]), float(p_ne[1])
    dx, dy = float(dir_ne[0]), float(dir_ne[1])
    best = math.inf
    n = len(polygon_ne)
    for i in range(n):
        ax, ay = polygon_ne[i]
        bx, by = polygon_ne[(i + 1) % n]
        ex, ey = bx - ax, by - ay
        den = dx * ey - dy * ex
        if abs(den) < 1e-12:  # parallel to the edge
            continue
        wx, wy = ax - px, ay - py
        t = (wx * ey - wy * ex) / den
        u = (wx * dy - wy * dx) / den
        if t >= 0.0 and 0.0 <= u <= 1.0:
            best = min(best, t)
    return best


def stopping_decel_mps2(speed_mps: float, room_m: float, at_least_mps2: float,
                        at_most_mps2: float) -> float:
    """The constant deceleration that stops from ``speed_mps`` within ``room_m``
    (``v^2 / 2 d``), kept between ``at_least_mps2`` and ``at_most_mps2``."""
    if room_m <= 0.0:
        return at_most_mps2
    return min(max(at_least_mps2, speed_mps * speed_mps / (2.0 * room_m)), at_most_mps2)


def fence_braking_mps2(fence, p_ned_m, v_ned_mps, at_least_mps2: float) -> float:
    """The braking that stops a vehicle at ``p`` moving at ``v`` (horizontally) at least
    ``FENCE_MARGIN_M`` inside the inclusion ``fence`` (None: ``at_least_mps2``), at most
    ``FENCE_BRAKE_MAX_MPS2``. The room is counted from where the braking takes hold,
    ``FENCE_LAG_S`` of travel on: the vehicle follows a braking profile that late."""
    vn, ve = float(v_ned_mps[0]), float(v_ned_mps[1])
    speed = math.hypot(vn, ve)
    if fence is None or speed < 0.1:
        return at_least_mps2
    room = (ray_exit_m(p_ned_m, (vn / speed, ve / speed), fence.polygon_ne_m)
            - FENCE_MARGIN_M - speed * FENCE_LAG_S)
    return stopping_decel_mps2(speed, room, at_least_mps2, max(FENCE_BRAKE_MAX_MPS2,
                                                                at_least_mps2))
