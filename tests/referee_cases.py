"""Shared test cases for the referee's geometry (:mod:`sitl.referee`).

The training environment's tests reuse these so that the reward and the referee judge
the same way. ``REFEREE_CASES``: one step ``p0 -> p1`` (NED metres) of a sphere of
``radius_m`` against one gate and the verdict of ``segment_crosses_gate``.
``SPHERE_CASES``: a point and radius in the world of ``SPHERE_COURSE`` and the labels that
``sphere_hits`` returns.
"""
from __future__ import annotations

from dataclasses import dataclass

from missions.course import Gate


@dataclass(frozen=True)
class GateCase:
    name: str
    p0_ned_m: tuple[float, float, float]
    p1_ned_m: tuple[float, float, float]
    gate: Gate
    radius_m: float
    verdict: str | None  # 'pass', 'backward', 'beside', 'frame' or None


# Opening 1.5 x 1.5 m, bars 0.1 m: inner half size 0.75, outer half size 0.85.
NORTH = Gate(north_m=10.0, east_m=0.0, down_m=-2.0, yaw_deg=0.0, width_m=1.5, height_m=1.5,
             thickness_m=0.1)
EAST = Gate(north_m=0.0, east_m=10.0, down_m=-3.0, yaw_deg=90.0, width_m=1.5, height_m=1.5,
            thickness_m=0.1)
SOUTH = Gate(north_m=-5.0, east_m=-5.0, down_m=-2.0, yaw_deg=180.0, width_m=2.0, height_m=1.0,
             thickness_m=0.2)
DIAG = Gate(north_m=0.0, east_m=0.0, down_m=-2.0, yaw_deg=45.0, width_m=1.5, height_m=1.5,
            thickness_m=0.1)


def _n(name, e, d, verdict, r=0.2, n0=9.99, n1=10.01):
    """A step along north through gate NORTH at east offset ``e`` and down ``d``."""
    return GateCase(name, (n0, e, d), (n1, e, d), NORTH, r, verdict)


REFEREE_CASES: list[GateCase] = [
    # straight through NORTH
    _n("centre", 0.0, -2.0, "pass"),
    _n("long step through the centre", 0.0, -2.0, "pass", n0=5.0, n1=15.0),
    _n("ends on the plane counts", 0.0, -2.0, "pass", n1=10.0),
    _n("starts on the plane: already counted", 0.0, -2.0, None, n0=10.0),
    _n("stays before the plane", 0.0, -2.0, None, n0=8.0, n1=9.0),
    _n("stays after the plane", 0.0, -2.0, None, n0=11.0, n1=12.0),
    _n("backward through the centre", 0.0, -2.0, "backward", n0=10.01, n1=9.99),
    # the opening shrunk by the radius (0.75 - 0.2 = 0.55 clean)
    _n("clean near the right bar", 0.54, -2.0, "pass"),
    _n("clean near the left bar", -0.54, -2.0, "pass"),
    _n("clean near the top bar", 0.0, -2.54, "pass"),
    _n("clean near the bottom bar", 0.0, -1.46, "pass"),
    _n("touching at exactly r is clean", 0.5, -2.0, "pass", r=0.25),
    _n("sphere overlaps the right bar", 0.6, -2.0, "frame"),
    _n("sphere overlaps the bottom bar", 0.0, -1.4, "frame"),
    _n("sphere overlaps a corner", 0.6, -2.6, "frame"),
    _n("centre on the bar", 0.8, -2.0, "frame"),
    _n("centre on the top bar", 0.0, -2.8, "frame"),
    _n("outside, within r of the outer edge", 0.95, -2.0, "frame"),
    _n("outside, clear of the outer edge", 1.1, -2.0, "beside"),
    _n("outside corner within r", 0.95, -2.95, "frame"),
    _n("outside corner clear (rounded)", 1.0, -3.0, "beside"),
    _n("far beside", 3.0, -2.0, "beside"),
    _n("far above", 0.0, -5.0, "beside"),
    _n("backward through a bar", 0.8, -2.0, "frame", n0=10.01, n1=9.99),
    _n("backward beside", 3.0, -2.0, "beside", n0=10.01, n1=9.99),
    _n("radius larger than the opening", 0.0, -2.0, "frame", r=0.8),
    _n("tiny radius near the bar", 0.74, -2.0, "pass", r=0.005),
    GateCase("diagonal through the centre", (9.0, -1.0, -2.0), (11.0, 1.0, -2.0), NORTH, 0.2,
             "pass"),
    GateCase("diagonal, crossing on the bar", (9.0, -0.2, -2.0), (11.0, 1.8, -2.0), NORTH,
             0.2, "frame"),
    GateCase("climbing through", (9.9, 0.0, -1.8), (10.1, 0.0, -2.2), NORTH, 0.2, "pass"),
    GateCase("parallel to the plane", (9.5, -1.0, -2.0), (9.5, 1.0, -2.0), NORTH, 0.2, None),
    # yaw 90: flight direction east, right is south
    GateCase("east gate, through", (0.0, 9.9, -3.0), (0.0, 10.1, -3.0), EAST, 0.2, "pass"),
    GateCase("east gate, backward", (0.0, 10.1, -3.0), (0.0, 9.9, -3.0), EAST, 0.2,
             "backward"),
    GateCase("east gate, south bar", (-0.8, 9.9, -3.0), (-0.8, 10.1, -3.0), EAST, 0.2,
             "frame"),
    GateCase("east gate, beside north", (2.0, 9.9, -3.0), (2.0, 10.1, -3.0), EAST, 0.2,
             "beside"),
    GateCase("east gate, flying north is no crossing", (-0.1, 9.5, -3.0), (0.1, 9.5, -3.0),
             EAST, 0.2, None),
    # yaw 180: flight direction south; wide and low opening, thick bars
    GateCase("south gate, through", (-4.9, -5.0, -2.0), (-5.1, -5.0, -2.0), SOUTH, 0.2,
             "pass"),
    GateCase("south gate, flown north", (-5.1, -5.0, -2.0), (-4.9, -5.0, -2.0), SOUTH, 0.2,
             "backward"),
    GateCase("south gate, wide side clean", (-4.9, -4.3, -2.0), (-5.1, -4.3, -2.0), SOUTH,
             0.2, "pass"),
    GateCase("south gate, low side touches", (-4.9, -5.0, -1.6), (-5.1, -5.0, -1.6), SOUTH,
             0.2, "frame"),
    GateCase("south gate, on the thick bar", (-4.9, -6.1, -2.0), (-5.1, -6.1, -2.0), SOUTH,
             0.2, "frame"),
    # yaw 45
    GateCase("diagonal gate, through", (-0.1, -0.1, -2.0), (0.1, 0.1, -2.0), DIAG, 0.2,
             "pass"),
    GateCase("diagonal gate, backward", (0.1, 0.1, -2.0), (-0.1, -0.1, -2.0), DIAG, 0.2,
             "backward"),
    GateCase("diagonal gate, offset right onto the bar", (-0.666, 0.466, -2.0),
             (-0.466, 0.666, -2.0), DIAG, 0.2, "frame"),
    GateCase("diagonal gate, north-only step", (-0.1, 0.0, -2.0), (0.1, 0.0, -2.0), DIAG, 0.2,
             "pass"),
]


# A world with one gate and one obstacle of each kind, for sphere_hits.
SPHERE_COURSE = {
    "schema": "mavrace-course/1",
    "name": "sphere-cases",
    "origin": {"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 400.0},
    "start": {"north_m": 0.0, "east_m": 0.0},
    "gates": [{"north_m": 10.0, "east_m": 0.0, "down_m": -2.0, "yaw_deg": 0.0,
               "width_m": 1.5, "height_m": 1.5, "thickness_m": 0.1}],
    "obstacles": [
        {"type": "box", "name": "house 0", "center_ned_m": [0.0, 20.0, -3.0],
         "size_m": [8.0, 4.0, 6.0], "yaw_deg": 30.0},
        {"type": "cylinder", "name": "tree 0", "center_ned_m": [20.0, 0.0, -4.0],
         "radius_m": 0.5, "height_m": 8.0},
        {"type": "sphere", "name": "ball 0", "center_ned_m": [-10.0, -10.0, -5.0],
         "radius_m": 1.0},
    ],
}

# (name, point NED m, radius m, labels hit)
SPHERE_CASES: list[tuple[str, tuple[float, float, float], float, list[str]]] = [
    ("open air", (5.0, 5.0, -5.0), 0.2, []),
    ("gate centre", (10.0, 0.0, -2.0), 0.2, []),
    ("gate opening, touching the right bar", (10.0, 0.6, -2.0), 0.2, ["gate 0"]),
    ("gate bar, inside", (10.0, 0.8, -2.0), 0.2, ["gate 0"]),
    ("gate bar, just in front of it", (9.9, 0.8, -2.0), 0.2, ["gate 0"]),
    ("gate bar, well in front of it", (9.7, 0.8, -2.0), 0.2, []),
    ("gate top bar from above", (10.0, 0.0, -2.95), 0.2, ["gate 0"]),
    ("house, inside", (0.0, 20.0, -3.0), 0.2, ["house 0"]),
    # the house's long axis points 30 deg east of north: its end is ~4 m along it
    ("house, near its yawed end", (3.7 * 0.866, 20.0 + 3.7 * 0.5, -3.0), 0.2, ["house 0"]),
    ("house, past its yawed end", (4.5 * 0.866, 20.0 + 4.5 * 0.5, -3.0), 0.2, []),
    ("house, beside its side wall", (0.0, 23.0, -3.0), 0.2, []),
    ("house, roof from above", (0.0, 20.0, -6.1), 0.2, ["house 0"]),
    ("tree, touching the trunk", (20.0, 0.65, -4.0), 0.2, ["tree 0"]),
    ("tree, clear of the trunk", (20.0, 0.75, -4.0), 0.2, []),
    ("tree, above its top", (20.0, 0.0, -8.3), 0.2, []),
    ("tree, touching its top", (20.0, 0.0, -8.1), 0.2, ["tree 0"]),
    ("ball, touching", (-10.0, -10.0, -6.15), 0.2, ["ball 0"]),
    ("ball, clear", (-10.0, -10.0, -6.25), 0.2, []),
    ("big sphere touches gate and nothing else", (10.0, 0.0, -2.0), 0.8, ["gate 0"]),
]
