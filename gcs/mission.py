"""Race missions over MAVLink: a course (or a .plan file) becomes mission + fence items with the
autopilot's own race encoding (:mod:`autopilot.mavlink.race_encoding`), uploaded and downloaded
with MAVSDK's MissionRaw plugin.

The fence goes up first: the autopilot decodes an uploaded race mission together with the
fence list it holds.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

from autopilot.mavlink.missions import FENCE, MissionItem
from autopilot.mavlink.race_encoding import MissionEncodingError, items_to_mission, race_to_items
from autopilot.mission import race_mission_from_course
from gcs.link import LinkError, Vehicle
from gcs.qgc_plan import read_plan
from missions.course import Course, load_course

ITEM_FIELDS = ("seq", "frame", "command", "current", "autocontinue", "param1", "param2",
               "param3", "param4", "x", "y", "z", "mission_type")


class MissionError(LinkError):
    """A mission or fence transfer failed; the message carries the autopilot's reason."""


@dataclass(frozen=True)
class MissionSet:
    """What goes up: the mission and fence items, and where they came from."""
    items: tuple[MissionItem, ...]
    fence: tuple[MissionItem, ...]
    source: str
    course: Course | None = None


def course_items(course: Course, laps: int | None = None) -> MissionSet:
    """The race mission and fence of ``course`` (``laps`` overrides the course's laps)."""
    mission = race_mission_from_course(course)
    if laps is not None and mission.race is not None:
        mission = replace(mission, race=replace(mission.race, laps=int(laps)))
    items, fence = race_to_items(mission, course.origin)
    return MissionSet(items, fence, course.source or course.name, course)


def load_mission_source(path_or_name: str) -> MissionSet:
    """A course file or shipped name (YAML), or a QGroundControl .plan file. Raises
    CourseError, PlanError."""
    if str(path_or_name).lower().endswith(".plan"):
        items, fence = read_plan(Path(path_or_name))
        return MissionSet(items, fence, str(path_or_name))
    return course_items(load_course(path_or_name))


# --------------------------------------------------------------------------- MAVSDK types
def to_mavsdk(items) -> list:
    from mavsdk.asyncio.plugins.mission_raw import MissionItem as RawItem
    return [RawItem(**{k: getattr(it, k) for k in ITEM_FIELDS}) for it in items]


def from_mavsdk(raw_items) -> tuple[MissionItem, ...]:
    return tuple(MissionItem(**{k: getattr(it, k) for k in ITEM_FIELDS}) for it in raw_items)


async def _transfer(vehicle: Vehicle, what: str, coro_fn):
    from mavsdk.plugins.mission_raw import MissionRawError
    t0 = time.monotonic() - 0.05
    try:
        return await coro_fn()
    except MissionRawError as e:
        result = getattr(e.result, "name", str(e.result)).lower().replace("_", " ")
        reason = await vehicle._reason_since(t0, result)  # the MissionRejected STATUSTEXT
        raise MissionError(f"{what} failed: {reason}") from None


async def upload(vehicle: Vehicle, ms: MissionSet) -> None:
    mr = vehicle.mission_raw
    await _transfer(vehicle, "fence upload",
                    lambda: mr.upload_geofence(to_mavsdk(ms.fence)))
    await _transfer(vehicle, "mission upload",
                    lambda: mr.upload_mission(to_mavsdk(ms.items)))


async def download(vehicle: Vehicle) -> tuple[tuple[MissionItem, ...], tuple[MissionItem, ...]]:
    mr = vehicle.mission_raw
    items = await _transfer(vehicle, "mission download", mr.download_mission)
    fence = await _transfer(vehicle, "fence download", mr.download_geofence)
    return from_mavsdk(items), from_mavsdk(fence)


async def clear(vehicle: Vehicle) -> None:
    """Clear the mission (MissionRaw) and the fence. MAVSDK refuses to upload an empty fence
    and its clear covers the mission only, so the fence gets a MISSION_CLEAR_ALL of type
    FENCE through the raw-message plugin, answered by a MISSION_ACK."""
    await _transfer(vehicle, "mission clear", vehicle.mission_raw.clear_mission)
    for _ in range(3):
        ack = await vehicle.await_message(
            "MISSION_ACK", lambda: vehicle.send_message("MISSION_CLEAR_ALL", mission_type=FENCE),
            timeout_s=1.0, match=lambda f: f.get("mission_type") == FENCE)
        if ack is not None:
            if ack.get("type", 0) != 0:
                raise MissionError(f"fence clear refused (MAV_MISSION_RESULT {ack['type']})")
            return
    raise MissionError(f"fence clear: no MISSION_ACK from the vehicle at {vehicle.url}")


async def home_of(vehicle: Vehicle) -> tuple[float, float, float]:
    """(lat, lon, AMSL alt) of the vehicle's home: the origin downloads are shown about."""
    h = await vehicle.telemetry.home()
    return float(h.latitude_deg), float(h.longitude_deg), float(h.absolute_altitude_m)


# --------------------------------------------------------------------------- display
def describe(items, fence, origin) -> list[str]:
    """Readable lines of a mission and fence, decoded about ``origin`` (lat, lon, alt)."""
    lines = []
    if not items and not fence:
        return ["no mission and no fence on the vehicle"]
    try:
        m = items_to_mission(items, fence, origin)
    except MissionEncodingError as e:
        return [f"{len(items)} mission items, {len(fence)} fence items (not a race or waypoint "
                f"mission of this encoding: {e})"]
    if m.race is not None:
        r = m.race
        lines.append(f"race mission: {len(r.gates)} gates, {r.laps} lap(s), "
                     f"{len(items)} items")
        lines.append(f"  {'gate':>4} {'north_m':>8} {'east_m':>8} {'down_m':>7} {'yaw_deg':>8} "
                     f"{'w x h (m)':>10}   (NED about the vehicle's home)")
        for i, g in enumerate(r.gates):
            n, e, d = (float(x) for x in g.position_ned_m)
            lines.append(f"  {i:>4} {n:8.2f} {e:8.2f} {d:7.2f} {math.degrees(g.yaw_rad):8.1f} "
                         f"{g.width_m:>4.2f} x {g.height_m:<4.2f}")
    elif m.waypoints:
        lines.append(f"waypoint mission: {len(m.waypoints)} waypoints")
    else:
        lines.append("no mission")
    if m.fence is not None:
        f = m.fence
        band = ("no altitude band" if not math.isfinite(f.max_alt_m)
                else f"altitude {f.min_alt_m:.2f} .. {f.max_alt_m:.2f} m above home")
        lines.append(f"fence: inclusion polygon, {len(f.polygon_ne_m)} vertices, {band}")
    else:
        lines.append("fence: none")
    return lines
