"""QGroundControl ``.plan`` files (JSON, plan version 1) to and from MAVLink mission items.

Pure: dicts and :class:`autopilot.mavlink.missions.MissionItem` tuples in and out; only
:func:`read_plan` and :func:`write_plan` touch a file. The items are the race encoding of
``docs/mission-encoding.md`` (or any plain mission); nothing here re-encodes a course.

Mapping (QGC ``SimpleItem``):

- ``command``, ``autoContinue``, ``params[0..6]`` = param1..4, latitude (deg), longitude
  (deg), altitude. NaN is written as ``null``, as QGC does.
- Frames: an item in ``GLOBAL_INT`` (5, altitude AMSL) is written as QGC writes AMSL items,
  ``frame`` 0 with ``AltitudeMode`` 2; ``GLOBAL_RELATIVE_ALT_INT`` (6) as ``frame`` 3 with
  ``AltitudeMode`` 1. Reading maps 0 -> 5 and 3 -> 6 (the items go up as MISSION_ITEM_INT),
  so export then import gives back the very same items.
- ``doJumpId`` is the item's seq + 1 (QGC numbers from 1); a ``DO_JUMP``'s param1 names the
  target's ``doJumpId`` in the file and its seq in the items.
- Fence: one QGC ``polygons`` entry per inclusion polygon. QGC has no altitude band; this
  module stores it in an extra key of the polygon, ``mavrace_alt_band_amsl_m: [min, max]``,
  which QGC ignores (the band then comes from GF_MAX_VER_DIST, as for any QGC fence).
- ``plannedHomePosition`` is the course origin (lat, lon, AMSL altitude of the ground).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from autopilot.mavlink.missions import FENCE, MISSION, MissionItem

FENCE_INCLUSION = mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
DO_JUMP = mav.MAV_CMD_DO_JUMP
ALT_MODE_RELATIVE, ALT_MODE_AMSL = 1, 2
_TO_QGC_FRAME = {mav.MAV_FRAME_GLOBAL_INT: (mav.MAV_FRAME_GLOBAL, ALT_MODE_AMSL),
                 mav.MAV_FRAME_GLOBAL: (mav.MAV_FRAME_GLOBAL, ALT_MODE_AMSL),
                 mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                         ALT_MODE_RELATIVE),
                 mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                     ALT_MODE_RELATIVE)}
_FROM_QGC_FRAME = {mav.MAV_FRAME_GLOBAL: mav.MAV_FRAME_GLOBAL_INT,
                   mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
BAND_KEY = "mavrace_alt_band_amsl_m"


class PlanError(ValueError):
    """A .plan file that cannot be read or holds something this encoding cannot carry."""


def _num(v) -> float | None:
    return None if isinstance(v, float) and math.isnan(v) else v


def _val(v, where: str) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PlanError(f"{where}: expected a number, got {v!r}")
    return float(v)


# --------------------------------------------------------------------------- export
def plan_from_items(mission_items, fence_items, home: tuple[float, float, float]) -> dict:
    """The .plan document of a mission and its fence; ``home`` is (lat_deg, lon_deg, AMSL m)."""
    items = []
    for it in mission_items:
        if it.command == DO_JUMP:
            p1 = it.param1 + 1 if math.isfinite(it.param1) else it.param1
            entry = {"autoContinue": bool(it.autocontinue), "command": it.command,
                     "doJumpId": it.seq + 1, "frame": it.frame,
                     "params": [_num(p1), _num(it.param2), _num(it.param3), _num(it.param4),
                                0, 0, 0],
                     "type": "SimpleItem"}
        elif it.frame in _TO_QGC_FRAME:
            frame, mode = _TO_QGC_FRAME[it.frame]
            entry = {"AMSLAltAboveTerrain": None, "Altitude": _num(it.z), "AltitudeMode": mode,
                     "autoContinue": bool(it.autocontinue), "command": it.command,
                     "doJumpId": it.seq + 1, "frame": frame,
                     "params": [_num(it.param1), _num(it.param2), _num(it.param3),
                                _num(it.param4), it.x / 1e7, it.y / 1e7, _num(it.z)],
                     "type": "SimpleItem"}
        else:
            raise PlanError(f"mission item {it.seq}: frame {it.frame} has no .plan form here")
        items.append(entry)
    polygons = []
    if fence_items:
        verts = [[it.x / 1e7, it.y / 1e7] for it in fence_items]
        if any(it.command != FENCE_INCLUSION for it in fence_items):
            raise PlanError("only an inclusion polygon fence can be written to a .plan")
        poly = {"inclusion": True, "polygon": verts, "version": 1}
        lo, hi = fence_items[0].param3, fence_items[0].param4
        if (lo, hi) != (0.0, 0.0):
            poly[BAND_KEY] = [lo, hi]
        polygons.append(poly)
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": polygons, "version": 2},
        "groundStation": "QGroundControl",
        "mission": {"cruiseSpeed": 7, "firmwareType": mav.MAV_AUTOPILOT_PX4,
                    "globalPlanAltitudeMode": ALT_MODE_AMSL, "hoverSpeed": 5, "items": items,
                    "plannedHomePosition": [home[0], home[1], home[2]],
                    "vehicleType": mav.MAV_TYPE_QUADROTOR, "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


# --------------------------------------------------------------------------- import
def items_from_plan(plan: dict, source: str = "<plan>") -> tuple[tuple[MissionItem, ...],
                                                                 tuple[MissionItem, ...]]:
    """(mission items, fence items) of a .plan document; PlanError names the problem."""
    if not isinstance(plan, dict) or plan.get("fileType") != "Plan":
        raise PlanError(f"{source}: not a QGroundControl plan (fileType is not 'Plan')")
    mission = plan.get("mission") or {}
    raw = mission.get("items", [])
    if not isinstance(raw, list):
        raise PlanError(f"{source}: mission.items must be a list")
    jump_ids: dict[int, int] = {}
    for seq, e in enumerate(raw):
        if not isinstance(e, dict) or e.get("type") != "SimpleItem":
            kind = e.get("type") if isinstance(e, dict) else type(e).__name__
            raise PlanError(f"{source}: mission item {seq}: only SimpleItem is supported, "
                            f"got {kind!r} (survey and structure scans are not)")
        if "doJumpId" in e:
            jump_ids[int(e["doJumpId"])] = seq
    items = []
    for seq, e in enumerate(raw):
        where = f"{source}: mission item {seq}"
        params = e.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise PlanError(f"{where}: params must be a list of 7 values")
        p = [_val(v, f"{where} params[{i}]") for i, v in enumerate(params)]
        command, frame = int(e.get("command", -1)), int(e.get("frame", -1))
        auto = int(bool(e.get("autoContinue", True)))
        try:
            if command == DO_JUMP:
                target = jump_ids.get(int(p[0])) if math.isfinite(p[0]) else None
                if target is None:
                    raise PlanError(f"{where}: DO_JUMP to unknown doJumpId {params[0]!r}")
                items.append(MissionItem(seq, frame, command, int(seq == 0), auto, float(target),
                                         p[1], p[2], p[3], 0, 0, 0.0, MISSION))
            else:
                if frame not in _FROM_QGC_FRAME and frame not in _TO_QGC_FRAME:
                    raise PlanError(f"{where}: frame {frame} is not supported (use AMSL or "
                                    "relative altitude)")
                if not (math.isfinite(p[4]) and math.isfinite(p[5])):
                    raise PlanError(f"{where}: latitude/longitude missing")
                items.append(MissionItem(seq, _FROM_QGC_FRAME.get(frame, frame), command,
                                         int(seq == 0), auto, p[0], p[1], p[2], p[3],
                                         round(p[4] * 1e7), round(p[5] * 1e7), p[6], MISSION))
        except ValueError as err:
            if isinstance(err, PlanError):
                raise
            raise PlanError(f"{where}: {err}") from None
    return tuple(items), _fence_from_plan(plan.get("geoFence") or {}, source)


def _fence_from_plan(geofence: dict, source: str) -> tuple[MissionItem, ...]:
    if geofence.get("circles"):
        raise PlanError(f"{source}: geoFence circles are not supported (one inclusion polygon)")
    polys = geofence.get("polygons") or []
    if not polys:
        return ()
    if len(polys) > 1 or not polys[0].get("inclusion", True):
        raise PlanError(f"{source}: the fence must be one inclusion polygon")
    verts = polys[0].get("polygon") or []
    if len(verts) < 3:
        raise PlanError(f"{source}: a fence polygon needs 3 vertices, got {len(verts)}")
    lo, hi = polys[0].get(BAND_KEY, [0.0, 0.0])
    out = []
    for k, v in enumerate(verts):
        if not (isinstance(v, list) and len(v) == 2):
            raise PlanError(f"{source}: fence vertex {k} must be [lat, lon]")
        lat, lon = (_val(x, f"{source}: fence vertex {k}") for x in v)
        out.append(MissionItem(k, mav.MAV_FRAME_GLOBAL_INT, FENCE_INCLUSION, int(k == 0), 1,
                               float(len(verts)), 0.0, float(lo), float(hi), round(lat * 1e7),
                               round(lon * 1e7), 0.0, FENCE))
    return tuple(out)


# --------------------------------------------------------------------------- files
def read_plan(path: Path) -> tuple[tuple[MissionItem, ...], tuple[MissionItem, ...]]:
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as e:
        raise PlanError(f"{path}: cannot be read ({e.strerror})") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise PlanError(f"{path}: not valid JSON ({e})") from None
    return items_from_plan(doc, str(path))


def write_plan(path: Path, mission_items, fence_items, home) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(plan_from_items(mission_items, fence_items, home), indent=4,
                      allow_nan=False)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text + "\n", encoding="utf-8")
    tmp.replace(path)
