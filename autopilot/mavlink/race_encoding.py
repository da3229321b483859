"""A race course (or a plain waypoint mission) as MAVLink mission and fence items, and back.

The encoding uses only standard commands and fields that every ground station (QGroundControl,
MAVProxy, MAVSDK's MissionRaw) stores and returns unchanged, so a race mission round-trips
through any of them. Positions are converted with :func:`missions.frames.geodetic_to_ned` /
:func:`~missions.frames.ned_to_geodetic` about the vehicle's NED origin (``origin``: a
:class:`missions.course.GeoOrigin` or a ``(lat_deg, lon_deg, alt_m)`` tuple; ``alt_m`` is the
AMSL altitude of the origin, the course's ground level).

Mission items (mission_type MISSION), in this order:

| item | command | frame | param1 | param2 | param3 | param4 | x, y | z |
|---|---|---|---|---|---|---|---|---|
| takeoff (only if ``takeoff_alt_m`` is set) | NAV_TAKEOFF 22 | GLOBAL_INT 5 | 0 | 0 | 0 | NaN | origin lat, lon (degE7) | origin alt + takeoff_alt_m (AMSL) |
| gate *i* (one per gate, flight order) | NAV_WAYPOINT 16 | GLOBAL_INT 5 | gate width_m (> 0) | acceptance radius: min(width, height) / 2 | gate height_m (> 0) | gate yaw, deg (direction of flight, not wrapped) | gate centre lat, lon (degE7) | gate centre AMSL = origin alt - down_m |
| laps (only if laps > 1) | DO_JUMP 177 | MISSION 2 | seq of gate 0 | repeat = laps - 1 | 0 | 0 | 0 | 0 |
| plain waypoint | NAV_WAYPOINT 16 | GLOBAL_INT 5 | 0 (no hold) | acceptance_radius_m | 0 | yaw deg, NaN = keep heading | lat, lon | AMSL |

The first item has ``current = 1``, all have ``autocontinue = 1``; ``seq`` counts from 0.
A gate is a NAV_WAYPOINT whose param1 (PX4: hold time) and param3 (pass radius, ignored by
multicopters) are both > 0: a racer never holds at a gate, so param1 is free to carry the gate
width, and param3 carries its height. A mission whose waypoints all have param1 = param3 = 0 is
a plain waypoint mission; mixing the two is refused. Decoding also accepts z relative to home
(GLOBAL_RELATIVE_ALT_INT 6, home at ``home_alt_amsl_m``, by default the origin's altitude) and
the float frames GLOBAL 0 / GLOBAL_RELATIVE_ALT 3; a plain mission's NAV_TAKEOFF is accepted and
dropped (a waypoint :class:`~autopilot.mission.Mission` has no place for it).

Fence items (mission_type FENCE): one inclusion polygon.

| item | command | frame | param1 | param2 | param3 | param4 | x, y | z |
|---|---|---|---|---|---|---|---|---|
| vertex *k* | NAV_FENCE_POLYGON_VERTEX_INCLUSION 5001 | GLOBAL_INT 5 | vertex count (every vertex) | 0 (inclusion group) | min_alt_m + origin alt (AMSL) | max_alt_m + origin alt (AMSL) | vertex lat, lon (degE7) | 0 |

The altitude band rides on every vertex in param3/param4 (empty in the MAVLink definition of
5001; param2 is the inclusion group and stays 0), in AMSL metres like the frame's z, so it
survives download/upload unchanged. All vertices must agree. A fence whose vertices carry
param3 = param4 = 0 (as QGroundControl writes them) has no band: it decodes with
``min_alt_m = 0``, ``max_alt_m = inf`` (GF_MAX_VER_DIST then limits the altitude).

Precision: x/y are int32 degE7 (about 1.1 cm); z and params are float32 (about 0.03 mm at
500 m AMSL), so a round trip keeps lat/lon to 1e-7 deg, altitudes and sizes to 1 mm, yaw to
1e-4 rad.

Files: :func:`qgc_wpl` writes mission items as a QGroundControl ``QGC WPL 110`` waypoint file
(what MAVProxy's ``wp load`` / ``wp save`` and QGroundControl's plain export read and write),
:func:`items_from_qgc_wpl` reads one back; x/y are float degrees there, so a round trip
through a file keeps positions to 1e-7 deg (MAVProxy truncates instead of rounding when it
converts them back to degE7: about 1 cm).

Errors are :class:`MissionEncodingError`, a :class:`~autopilot.mavlink.missions.MissionRejected`
with the MAV_MISSION_RESULT for the MISSION_ACK, so the upload validator can simply call
:func:`items_to_mission` / :func:`validate_fence_upload`.
"""
from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from autopilot.mavlink.missions import FENCE, MISSION, MissionItem, MissionRejected
from autopilot.mission import Mission, RaceGate, RaceMission, Waypoint
from missions.course import Fence, point_in_polygon
from missions.frames import geodetic_to_ned, ned_to_geodetic

NAV_WAYPOINT = mav.MAV_CMD_NAV_WAYPOINT  # 16
NAV_TAKEOFF = mav.MAV_CMD_NAV_TAKEOFF  # 22
DO_JUMP = mav.MAV_CMD_DO_JUMP  # 177
FENCE_VERTEX_INCLUSION = mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION  # 5001
FRAME = mav.MAV_FRAME_GLOBAL_INT  # what we write
AMSL_FRAMES = frozenset({mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})


class MissionEncodingError(MissionRejected):
    """Items that are not a mission of this encoding (or a mission that cannot be encoded)."""


def _origin(origin) -> tuple[float, float, float]:
    if hasattr(origin, "lat_deg"):
        return float(origin.lat_deg), float(origin.lon_deg), float(origin.alt_m)
    lat, lon, alt = origin
    return float(lat), float(lon), float(alt)


def _latlon_e7(ned_m, o) -> tuple[int, int, float]:
    lat, lon, alt = ned_to_geodetic(ned_m, *o)
    return round(lat * 1e7), round(lon * 1e7), alt


def _item(seq: int, command: int, frame: int = FRAME, p1=0.0, p2=0.0, p3=0.0, p4=0.0,
          x: int = 0, y: int = 0, z=0.0, mission_type: int = MISSION) -> MissionItem:
    return MissionItem(seq=seq, frame=frame, command=command, current=int(seq == 0),
                       autocontinue=1, param1=p1, param2=p2, param3=p3, param4=p4, x=x, y=y,
                       z=z, mission_type=mission_type)


def _finite(*values: float) -> bool:
    return all(math.isfinite(float(v)) for v in values)


# --------------------------------------------------------------------------- encode
def race_to_items(mission: Mission, origin) -> tuple[tuple[MissionItem, ...],
                                                     tuple[MissionItem, ...]]:
    """(mission items, fence items) for a race or waypoint :class:`Mission`."""
    o = _origin(origin)
    items: list[MissionItem] = []
    if mission.race is not None and mission.waypoints:
        raise MissionEncodingError(mav.MAV_MISSION_INVALID, "a mission is a race or waypoints")
    if mission.race is not None:
        race = mission.race
        if race.laps < 1 or race.laps > 65536:
            raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM2,
                                       f"laps must be in 1..65536, got {race.laps}")
        if race.takeoff_alt_m is not None:
            items.append(_item(0, NAV_TAKEOFF, p4=math.nan, x=round(o[0] * 1e7),
                               y=round(o[1] * 1e7), z=o[2] + race.takeoff_alt_m))
        first_gate = len(items)
        for i, g in enumerate(race.gates):
            if not (g.width_m > 0 and g.height_m > 0):
                raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM1,
                                           f"gate {i} needs a positive width and height")
            lat, lon, alt = _latlon_e7(g.position_ned_m, o)
            items.append(_item(len(items), NAV_WAYPOINT, p1=g.width_m,
                               p2=min(g.width_m, g.height_m) / 2, p3=g.height_m,
                               p4=math.degrees(g.yaw_rad), x=lat, y=lon, z=alt))
        if race.laps > 1:
            items.append(_item(len(items), DO_JUMP, frame=mav.MAV_FRAME_MISSION,
                               p1=first_gate, p2=race.laps - 1))
    for wp in mission.waypoints:
        lat, lon, alt = _latlon_e7(wp.position_ned_m, o)
        yaw = math.nan if wp.yaw_rad is None else math.degrees(wp.yaw_rad)
        items.append(_item(len(items), NAV_WAYPOINT, p2=wp.acceptance_radius_m, p4=yaw,
                           x=lat, y=lon, z=alt))
    return tuple(items), fence_to_items(mission.fence, o)


def fence_to_items(fence: Fence | None, origin) -> tuple[MissionItem, ...]:
    if fence is None:
        return ()
    o = _origin(origin)
    n = len(fence.polygon_ne_m)
    if n < 3:
        raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM1,
                                   f"a fence polygon needs 3 vertices, got {n}")
    lo, hi = o[2] + fence.min_alt_m, o[2] + fence.max_alt_m
    if not math.isfinite(fence.max_alt_m):
        lo = hi = 0.0  # no band
    out = []
    for k, (north, east) in enumerate(fence.polygon_ne_m):
        lat, lon, _ = _latlon_e7((north, east, 0.0), o)
        out.append(_item(k, FENCE_VERTEX_INCLUSION, p1=n, p3=lo, p4=hi, x=lat, y=lon,
                         mission_type=FENCE))
    return tuple(out)


# --------------------------------------------------------------------------- decode
def _position_ned(it: MissionItem, o, home_alt_amsl_m: float) -> np.ndarray:
    if it.frame in AMSL_FRAMES:
        alt = it.z
    elif it.frame in RELATIVE_FRAMES:
        alt = home_alt_amsl_m + it.z
    else:
        raise MissionEncodingError(mav.MAV_MISSION_UNSUPPORTED_FRAME,
                                   f"frame {it.frame} is not supported (use GLOBAL_INT)", it.seq)
    lat, lon = _latlon(it)
    if not math.isfinite(alt):
        raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM7, "altitude not finite",
                                   it.seq)
    return geodetic_to_ned(lat, lon, alt, *o)


def _latlon(it: MissionItem) -> tuple[float, float]:
    lat, lon = it.x / 1e7, it.y / 1e7
    if not (-90 <= lat <= 90):
        raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM5_X, f"latitude {lat}", it.seq)
    if not (-180 <= lon <= 180):
        raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {lon}", it.seq)
    return lat, lon


def _is_gate(it: MissionItem) -> bool:
    return _finite(it.param1, it.param3) and it.param1 > 0 and it.param3 > 0


def items_to_mission(mission_items, fence_items, origin,
                     home_alt_amsl_m: float | None = None) -> Mission:
    """The :class:`Mission` that :func:`race_to_items` encoded (or a ground station's plain
    waypoint mission). Raises :class:`MissionEncodingError`."""
    o = _origin(origin)
    home_alt = o[2] if home_alt_amsl_m is None else float(home_alt_amsl_m)
    items = tuple(mission_items)
    takeoff_alt = None
    nav, jump = [], None
    for it in items:
        if it.command == NAV_TAKEOFF:
            if nav or takeoff_alt is not None:
                raise MissionEncodingError(mav.MAV_MISSION_INVALID_SEQUENCE,
                                           "NAV_TAKEOFF must be the first item", it.seq)
            if it.frame in AMSL_FRAMES:
                takeoff_alt = it.z - o[2]
            elif it.frame in RELATIVE_FRAMES:
                takeoff_alt = home_alt + it.z - o[2]
            else:
                raise MissionEncodingError(mav.MAV_MISSION_UNSUPPORTED_FRAME,
                                           f"takeoff frame {it.frame}", it.seq)
            if not math.isfinite(takeoff_alt):
                raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM7,
                                           "takeoff altitude not finite", it.seq)
        elif it.command == NAV_WAYPOINT:
            if jump is not None:
                raise MissionEncodingError(mav.MAV_MISSION_INVALID_SEQUENCE,
                                           "waypoint after the DO_JUMP", it.seq)
            nav.append(it)
        elif it.command == DO_JUMP:
            if jump is not None:
                raise MissionEncodingError(mav.MAV_MISSION_INVALID_SEQUENCE,
                                           "only one DO_JUMP (the laps) is supported", it.seq)
            jump = it
        else:
            raise MissionEncodingError(mav.MAV_MISSION_UNSUPPORTED,
                                       f"command {it.command} is not supported", it.seq)
    fence = fence_from_items(fence_items, o)
    gates = [_is_gate(it) for it in nav]
    if nav and all(gates):
        laps = 1
        if jump is not None:
            if not (_finite(jump.param1, jump.param2) and jump.param1 == nav[0].seq
                    and jump.param2 >= 0 and float(jump.param2).is_integer()):
                raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM1,
                                           "DO_JUMP must go to the first gate with an integer "
                                           "repeat count", jump.seq)
            laps = int(jump.param2) + 1
        race_gates = []
        for it in nav:
            if not _finite(it.param4):
                raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM4,
                                           "a gate needs a yaw (param4)", it.seq)
            race_gates.append(RaceGate(_position_ned(it, o, home_alt), math.radians(it.param4),
                                       float(it.param1), float(it.param3)))
        return Mission(race=RaceMission(tuple(race_gates), laps, takeoff_alt), fence=fence)
    if any(gates):
        bad = nav[gates.index(False)].seq
        raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM1,
                                   "gates (param1 width, param3 height) mixed with plain "
                                   "waypoints", bad)
    if jump is not None:
        raise MissionEncodingError(mav.MAV_MISSION_UNSUPPORTED,
                                   "DO_JUMP is only supported in a race", jump.seq)
    wps = []
    for it in nav:
        radius = float(it.param2) if _finite(it.param2) and it.param2 > 0 else 1.0
        yaw = math.radians(it.param4) if _finite(it.param4) else None
        wps.append(Waypoint(_position_ned(it, o, home_alt), yaw, radius))
    return Mission(waypoints=tuple(wps), fence=fence)


def fence_from_items(fence_items, origin) -> Fence | None:
    """The inclusion :class:`Fence` of fence items (None for an empty list)."""
    o = _origin(origin)
    items = tuple(fence_items)
    if not items:
        return None
    n = len(items)
    for it in items:
        if it.command != FENCE_VERTEX_INCLUSION:
            raise MissionEncodingError(mav.MAV_MISSION_UNSUPPORTED,
                                       f"fence command {it.command}: only one inclusion "
                                       "polygon (5001) is supported", it.seq)
        if it.frame not in AMSL_FRAMES | RELATIVE_FRAMES:
            raise MissionEncodingError(mav.MAV_MISSION_UNSUPPORTED_FRAME,
                                       f"fence frame {it.frame}", it.seq)
        if it.param1 != n:
            raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM1,
                                       f"vertex count {it.param1:g}, the polygon has {n}",
                                       it.seq)
        if (it.param3, it.param4) != (items[0].param3, items[0].param4):
            raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM3,
                                       "vertices disagree on the altitude band", it.seq)
    if n < 3:
        raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM1,
                                   f"a fence polygon needs 3 vertices, got {n}")
    lo, hi = float(items[0].param3), float(items[0].param4)
    if not _finite(lo, hi):
        raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM3, "altitude band not finite")
    if lo == 0.0 and hi == 0.0:
        min_alt, max_alt = 0.0, math.inf
    else:
        min_alt, max_alt = lo - o[2], hi - o[2]
        if min_alt >= max_alt:
            raise MissionEncodingError(mav.MAV_MISSION_INVALID_PARAM4,
                                       f"fence max alt {hi:g} not above min alt {lo:g}")
    poly = []
    for it in items:
        ned = geodetic_to_ned(*_latlon(it), o[2], *o)
        poly.append((float(ned[0]), float(ned[1])))
    return Fence(tuple(poly), min_alt_m=min_alt, max_alt_m=max_alt)


def validate_fence_upload(fence_items, origin, home_ned_m) -> Fence | None:
    """The upload check PX4 makes: a well-formed fence that contains home (horizontally).
    Raises MissionEncodingError (MAV_MISSION_ERROR when home lies outside)."""
    fence = fence_from_items(fence_items, origin)
    if fence is not None and home_ned_m is not None:
        if not point_in_polygon(float(home_ned_m[0]), float(home_ned_m[1]), fence.polygon_ne_m):
            raise MissionEncodingError(mav.MAV_MISSION_ERROR,
                                       "geofence does not contain home")
    return fence


# --------------------------------------------------------------------------- QGC WPL 110 files
QGC_WPL_HEADER = "QGC WPL 110"


def qgc_wpl(items) -> str:
    """Mission items as a ``QGC WPL 110`` file: one tab-separated line per item,
    ``seq current frame command param1..4 x y z autocontinue`` with x/y in degrees (global
    frames) and NaN written as ``nan``."""
    lines = [QGC_WPL_HEADER]
    for it in items:
        f = it.float_fields()
        vals = [it.seq, it.current, it.frame, it.command, f["param1"], f["param2"],
                f["param3"], f["param4"], f["x"], f["y"], f["z"], it.autocontinue]
        lines.append("\t".join(_wpl_field(v) for v in vals))
    return "\n".join(lines) + "\n"


def _wpl_field(v) -> str:
    if isinstance(v, int):
        return str(v)
    return "nan" if math.isnan(v) else f"{v:.10g}" if abs(v) < 1e4 else repr(float(v))


def items_from_qgc_wpl(text: str, mission_type: int = MISSION) -> tuple[MissionItem, ...]:
    """The items of a ``QGC WPL 110`` file (raises MissionEncodingError naming the line)."""
    lines = [ln.strip() for ln in text.splitlines()]
    if not lines or lines[0] != QGC_WPL_HEADER:
        raise MissionEncodingError(mav.MAV_MISSION_ERROR,
                                   f"not a {QGC_WPL_HEADER} file (first line {lines[:1]!r})")
    out = []
    for n, line in enumerate(lines[1:], 2):
        if not line or line.startswith("#"):
            continue
        a = line.split()
        if len(a) != 12:
            raise MissionEncodingError(mav.MAV_MISSION_ERROR,
                                       f"line {n}: 12 fields expected, got {len(a)}")
        try:
            fields = {"seq": int(a[0]), "current": int(a[1]), "frame": int(a[2]),
                      "command": int(a[3]), "param1": float(a[4]), "param2": float(a[5]),
                      "param3": float(a[6]), "param4": float(a[7]), "x": float(a[8]),
                      "y": float(a[9]), "z": float(a[10]), "autocontinue": int(a[11]),
                      "mission_type": mission_type}
        except ValueError as e:
            raise MissionEncodingError(mav.MAV_MISSION_ERROR, f"line {n}: {e}") from None
        out.append(MissionItem.from_fields(fields, float_xy=True))
    return tuple(out)
