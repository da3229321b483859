"""Geofence tests: the course's inclusion fence and PX4's distance-from-home limits.

Positions are in the estimator's local NED frame (metres), the frame of the fence polygon.
Fence altitudes are metres above the ground; the commander takes the ground to be level with
home, so a position's altitude is ``-down - home_alt_m`` where ``home_alt_m`` is home's height
in the local frame (``-home_down``; 0 when home is at the local origin's ground level, as on
every shipped course).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.params import declare
from missions.course import Fence, point_in_polygon

GF_ACTION = declare("GF_ACTION", 2, min=0, max=5, is_int=True,
                    description="Geofence violation action: 0 none, 1 warning, 2 hold, "
                                "3 return, 4 terminate, 5 land")
GF_MAX_HOR_DIST = declare("GF_MAX_HOR_DIST", 0.0, unit="m", min=0.0, max=10000.0,
                          description="Max horizontal distance from home before the geofence "
                                      "action (0: disabled)")
GF_MAX_VER_DIST = declare("GF_MAX_VER_DIST", 0.0, unit="m", min=0.0, max=10000.0,
                          description="Max height above home before the geofence action "
                                      "(0: disabled)")


class GeofenceError(ValueError):
    """A fence or position that cannot be tested (too few vertices, non-finite position)."""


@dataclass(frozen=True)
class FenceStatus:
    """``distance_m`` > 0: outside by that much (straight-line distance to the allowed volume);
    <= 0: inside, with ``-distance_m`` the margin to the nearest boundary. ``reason`` names
    every violated boundary ("" when inside)."""
    breached: bool
    distance_m: float
    reason: str = ""


NO_FENCE = FenceStatus(False, -math.inf, "")


def _position(position_ned_m) -> np.ndarray:
    p = np.asarray(position_ned_m, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise GeofenceError(f"position must be 3 finite NED metres, got {position_ned_m!r}")
    return p


def distance_to_polygon_edge(north_m: float, east_m: float,
                             polygon: tuple[tuple[float, float], ...]) -> float:
    """Shortest horizontal distance from the point to the polygon's boundary (metres)."""
    best = math.inf
    n = len(polygon)
    for i in range(n):
        (n1, e1), (n2, e2) = polygon[i], polygon[(i + 1) % n]
        dn, de = n2 - n1, e2 - e1
        len2 = dn * dn + de * de
        # Closest point on the segment: the projection parameter t clipped to [0, 1].
        t = 0.0 if len2 == 0 else ((north_m - n1) * dn + (east_m - e1) * de) / len2
        t = min(1.0, max(0.0, t))
        best = min(best, math.hypot(north_m - (n1 + t * dn), east_m - (e1 + t * de)))
    return best


def fence_breach(fence: Fence | None, position_ned_m, home_alt_m: float = 0.0, *,
                 apply_floor: bool = True) -> FenceStatus:
    """Is ``position_ned_m`` outside ``fence``? ``apply_floor`` False ignores the floor (on the
    ground, and during the climb-out until the vehicle has first been above it). A floor of 0 m
    or less is never enforced: it is the ground."""
    if fence is None:
        return NO_FENCE
    if len(fence.polygon_ne_m) < 3:
        raise GeofenceError("fence polygon needs at least 3 vertices, "
                            f"has {len(fence.polygon_ne_m)}")
    n, e, d = _position(position_ned_m)
    alt = -d - float(home_alt_m)
    inside_h = point_in_polygon(n, e, fence.polygon_ne_m)
    edge_m = distance_to_polygon_edge(n, e, fence.polygon_ne_m)
    above_m = alt - fence.max_alt_m
    # A floor at or below ground level is the ground itself: landing is not a breach.
    below_m = fence.min_alt_m - alt if apply_floor and fence.min_alt_m > 0 else -math.inf
    reasons = []
    if not inside_h:
        reasons.append(f"{edge_m:.1f} m outside the fence polygon")
    if above_m > 0:
        reasons.append(f"{above_m:.1f} m above the fence ceiling ({fence.max_alt_m:g} m)")
    if below_m > 0:
        reasons.append(f"{below_m:.1f} m below the fence floor ({fence.min_alt_m:g} m)")
    if reasons:
        out_h = 0.0 if inside_h else edge_m
        return FenceStatus(True, math.hypot(out_h, max(above_m, below_m, 0.0)), "; ".join(reasons))
    return FenceStatus(False, -min(edge_m, -above_m, -below_m))


def home_distance_breach(position_ned_m, home_ned_m, max_hor_dist_m: float,
                         max_ver_dist_m: float) -> FenceStatus:
    """PX4's GF_MAX_HOR_DIST / GF_MAX_VER_DIST: a cylinder around home (0 disables a limit)."""
    if home_ned_m is None or (max_hor_dist_m <= 0 and max_ver_dist_m <= 0):
        return NO_FENCE
    p, h = _position(position_ned_m), _position(home_ned_m)
    hor_m, ver_m = math.hypot(p[0] - h[0], p[1] - h[1]), h[2] - p[2]
    margins, reasons = [], []
    if max_hor_dist_m > 0:
        margins.append(max_hor_dist_m - hor_m)
        if hor_m > max_hor_dist_m:
            reasons.append(f"{hor_m - max_hor_dist_m:.1f} m beyond GF_MAX_HOR_DIST "
                           f"({max_hor_dist_m:g} m from home)")
    if max_ver_dist_m > 0:
        margins.append(max_ver_dist_m - ver_m)
        if ver_m > max_ver_dist_m:
            reasons.append(f"{ver_m - max_ver_dist_m:.1f} m above GF_MAX_VER_DIST "
                           f"({max_ver_dist_m:g} m above home)")
    if reasons:
        return FenceStatus(True, math.hypot(*(max(0.0, -m) for m in margins)), "; ".join(reasons))
    return FenceStatus(False, -min(margins))


def combine(*statuses: FenceStatus) -> FenceStatus:
    """One status for several fences: breached if any is; the worst distance."""
    breached = [s for s in statuses if s.breached]
    if breached:
        return FenceStatus(True, max(s.distance_m for s in breached),
                           "; ".join(s.reason for s in breached))
    return FenceStatus(False, max((s.distance_m for s in statuses), default=-math.inf))



def _nearest_on_edge(north_m: float, east_m: float, a, b) -> tuple[float, float]:
    (n1, e1), (n2, e2) = a, b
    dn, de = n2 - n1, e2 - e1
    len2 = dn * dn + de * de
    t = 0.0 if len2 == 0 else ((north_m - n1) * dn + (east_m - e1) * de) / len2
    t = min(1.0, max(0.0, t))
    return n1 + t * dn - north_m, e1 + t * de - east_m


def fence_velocity_limit(north_m: float, east_m: float, v_ne_mps, fence: Fence | None,
                         margin_m: float, decel_mps2: float) -> np.ndarray:
    """A horizontal velocity setpoint that can still stop ``margin_m`` inside the fence
    (a predictive geofence, as PX4's GF_PREDICT, for navigators that command velocities).

    For every edge of the polygon, with ``d`` the distance to its nearest point and ``u`` the
    unit vector towards that point, the speed towards it is capped so that braking at
    ``decel_mps2`` stops the vehicle ``margin_m`` short:

        v . u <= sqrt(2 decel max(d - margin, 0))

    The excess is removed along ``u`` only, so the vehicle still slides along the fence.
    Outside the polygon only the motion further out (away from the nearest edge) is removed;
    the commander's fence failsafe deals with the breach. Returns (2,)."""
    v = np.array(v_ne_mps, dtype=float).reshape(2)
    if fence is None or margin_m <= 0.0:
        return v
    poly = fence.polygon_ne_m
    edges = [(poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly))]
    if not point_in_polygon(north_m, east_m, poly):
        u = np.array(min((_nearest_on_edge(north_m, east_m, a, b) for a, b in edges),
                         key=lambda w: math.hypot(*w)))
        d = float(np.linalg.norm(u))
        if d > 1e-9 and float(v @ u) < 0.0:  # u points back in
            v -= float(v @ u) / (d * d) * u
        return v
    for a, b in edges:
        u = np.array(_nearest_on_edge(north_m, east_m, a, b))
        d = float(np.linalg.norm(u))
        if d < 1e-9:  # on the edge: towards the outside is the normal that leaves the polygon
            nrm = np.array([b[1] - a[1], a[0] - b[0]], dtype=float)
            nrm /= float(np.linalg.norm(nrm)) or 1.0
            probe = 1e-6 * nrm
            u = nrm if not point_in_polygon(north_m + probe[0], east_m + probe[1], poly) else -nrm
        else:
            u /= d
        cap = math.sqrt(2.0 * decel_mps2 * max(d - margin_m, 0.0))  # Torricelli: v^2 = 2 a s
        toward = float(v @ u)
        if toward > cap:
            v -= (toward - cap) * u
    return v
