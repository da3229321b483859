"""Race control from MAVSDK 4 against real processes: MISSION_SET_CURRENT during a race, and a
geofence uploaded with the Geofence plugin whose breach makes the vehicle hold.

One ``mavrace-sitl`` (circle8, the referee judging on ground truth) and one
``mavrace-autopilot`` for the module. The race mission has a take-off item, so item seq and
gate index differ by one.
"""
from __future__ import annotations

import asyncio
import dataclasses
import math
import time

import pytest

from mavsdk_helpers import Gcs, connect, run, until, vehicle
from test_mavlink_mission_flow import _Referee, _ready, _to_mavsdk
from autopilot.mavlink.race_encoding import race_to_items
from autopilot.mission import race_mission_from_course
from missions.course import load_course
from missions.frames import ned_to_geodetic

mavsdk = pytest.importorskip("mavsdk.asyncio")

COURSE = load_course("circle8")


@pytest.fixture(scope="module")
def race_vehicle():
    # --speed 4: the skip must land within the 1.8 s of sim time from gate 1 to gate 2; as
    # fast as the lockstep runs, that is a fraction of a second of wall clock for MAVSDK
    with vehicle(sitl_args=("--course", "circle8", "--speed", "4")) as v:
        referee = _Referee(v.sim_port + 80)
        try:
            yield v, referee
        finally:
            referee.close()


def _items():
    m = race_mission_from_course(COURSE)
    m = dataclasses.replace(m, race=dataclasses.replace(m.race, takeoff_alt_m=2.5))
    items, _ = race_to_items(m, COURSE.origin)
    return items


def _events(referee, name):
    return [e.get("gate_index") for e in list(referee.events) if e.get("event") == name]


def test_set_current_mission_item_skips_to_a_gate_mid_race(race_vehicle):
    v, referee = race_vehicle
    items = _items()
    skip_from, skip_to = 1, 4  # after gate 1 is passed, go on at gate 4

    async def main():
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
        m, system = await connect(v.api)
        try:
            tel = await _ready(system)
            mr, act = MissionRawAsync(system), ActionAsync(system)
            await mr.upload_mission(_to_mavsdk(items))
            await act.arm()
            await _armed(tel)
            await act.takeoff()
            await until(tel.in_air, 20.0, "in air")
            await mr.start_mission()

            async def passed_skip_from():
                return skip_from in _events(referee, "gate_passed")
            await until(passed_skip_from, 60.0, f"gate {skip_from} passed", 0.05)
            await mr.set_current_mission_item(skip_to + 1)  # seq = gate + 1 (take-off item)

            async def progress_at_skip_to():
                return (await mr.mission_progress()).current == skip_to + 1
            await until(progress_at_skip_to, 5.0, "MISSION_CURRENT at the new gate")
            await until(mr.is_mission_finished, 60.0, "the mission finished (COMPLETE)")
            await act.hold()
            return await tel.flight_mode()
        finally:
            await m.__aexit__(None, None, None)
    mode = run(main(), 120.0)
    passed = _events(referee, "gate_passed")
    missed = _events(referee, "gate_missed")
    assert passed == [0, 1, 4, 5, 6, 7], (passed, missed)
    assert missed == [2, 3], (passed, missed)
    assert not [e for e in referee.events if e.get("event") == "collision"]
    assert mode.name == "HOLD"
    assert v.alive()


async def _armed(tel):
    await until(tel.armed, 5.0, "armed")


def test_geofence_from_the_geofence_plugin_breach_holds(race_vehicle):
    """A square fence around home (GF_ACTION default 2: hold). Fly east out of it in OFFBOARD;
    MAVSDK's flight_mode turns HOLD and the vehicle stops beyond the edge."""
    v, _ = race_vehicle
    origin = (COURSE.origin.lat_deg, COURSE.origin.lon_deg, COURSE.origin.alt_m)
    texts = Gcs(v.gcs)  # the vehicle's STATUSTEXTs go out on the ground-station link too
    edge_e = 12.0
    corners = [(-8.0, -25.0), (-8.0, edge_e), (35.0, edge_e), (35.0, -25.0)]

    async def main():
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.geofence import GeofenceAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
        from mavsdk.plugins.geofence import (Circle, FenceType, GeofenceData, GeofenceError,
                                             Point, Polygon)
        m, system = await connect(v.api)
        try:
            tel = await _ready(system)
            act, off, geo = ActionAsync(system), OffboardAsync(system), GeofenceAsync(system)
            pts = [Point(*ned_to_geodetic((n, e, 0.0), *origin)[:2]) for n, e in corners]
            await geo.upload_geofence(GeofenceData(polygons=[Polygon(pts, FenceType.INCLUSION)]))
            down = await geo.download_geofence()
            assert len(down.polygons) == 1 and len(down.polygons[0].points) == 4
            with pytest.raises(GeofenceError):  # circles are not supported: refused, kept
                await geo.upload_geofence(GeofenceData(circles=[Circle(pts[0], 10.0,
                                                                       FenceType.INCLUSION)]))
            assert len((await geo.download_geofence()).polygons) == 1

            if not await tel.armed():
                await act.arm()
                await _armed(tel)
            if not await tel.in_air():
                await act.takeoff()
                await until(tel.in_air, 20.0, "in air")
            # from wherever the race ended, go to the middle of the fence first
            mid = ned_to_geodetic((10.0, 0.0, -3.0), *origin)
            await act.goto_location(mid[0], mid[1], mid[2], 90.0)

            async def near_mid():
                p = await tel.position_velocity_ned()
                return math.hypot(p.position.north_m - 10.0, p.position.east_m) < 1.0
            await until(near_mid, 30.0, "at the fence's middle")
            await off.set_velocity_ned(VelocityNedYaw(0.0, 3.0, 0.0, 90.0))
            await asyncio.sleep(0.6)  # >= 2 Hz of setpoints before OFFBOARD (MAVSDK: 20 Hz)
            await off.start()

            # at lockstep the breach comes within a second of wall time: HEARTBEAT (1 Hz)
            # may never show OFFBOARD, so wait for HOLD *at the edge* (hold before the start
            # was at the middle)
            async def holding_at_the_edge():
                p = await tel.position_velocity_ned()
                return ((await tel.flight_mode()).name == "HOLD"
                        and p.position.east_m > edge_e - 0.5)
            await until(holding_at_the_edge, 20.0, "HOLD after the breach", 0.05)
            p = await tel.position_velocity_ned()
            at_switch_e = p.position.east_m

            async def stopped():
                q = await tel.position_velocity_ned()
                return math.hypot(q.velocity.north_m_s, q.velocity.east_m_s) < 0.3
            await until(stopped, 15.0, "stopped in HOLD")
            q = await tel.position_velocity_ned()
            mode = (await tel.flight_mode()).name
            await act.land()
            return at_switch_e, q.position.east_m, mode
        finally:
            await m.__aexit__(None, None, None)
    try:
        at_switch_e, stop_e, mode = run(main(), 120.0)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and not any("Geofence breached" in t
                                                       for t in texts.texts()):
            texts.poll(0.05)
    finally:
        texts.close()
    print(f"\ngeofence: HOLD seen at east {at_switch_e:.2f} m, stopped at {stop_e:.2f} m "
          f"(edge {edge_e} m)")
    assert any("Geofence breached" in t for t in texts.texts()), texts.texts()[-8:]
    assert edge_e < stop_e < edge_e + 5.0, stop_e  # stopped beyond the edge, not far
    assert mode == "HOLD"
    assert v.alive()
