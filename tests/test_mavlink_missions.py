"""Pure tests of the mission micro-service, the race encoding and the offboard setpoints
(autopilot/mavlink/missions.py, race_encoding.py, offboard.py). No sockets, injected time."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from autopilot.mavlink.missions import (FENCE, MISSION, RALLY, MissionItem, MissionProtocol,
                                        MissionRejected)
from autopilot.mavlink.offboard import (OffboardError, OffboardStream,
                                        setpoint_from_attitude_target,
                                        setpoint_from_position_target_global,
                                        setpoint_from_position_target_local)
from autopilot.mavlink.race_encoding import (MissionEncodingError, fence_from_items,
                                             items_to_mission, race_to_items,
                                             validate_fence_upload)
from autopilot.mission import Mission, RaceGate, RaceMission, Waypoint, race_mission_from_course
from missions.course import Fence, load_course, shipped_courses
from missions.frames import ned_to_geodetic

GCS = (255, 0)
ORIGIN = (47.397742, 8.545594, 488.0)
RACE_COURSES = [p.stem for p in shipped_courses() if p.stem != "neighborhood"]


def wp_item(seq: int, t: int = MISSION, command: int = mav.MAV_CMD_NAV_WAYPOINT) -> MissionItem:
    return MissionItem(seq=seq, frame=mav.MAV_FRAME_GLOBAL_INT, command=command,
                       current=int(seq == 0), param2=1.0, x=473977420 + 100 * seq,
                       y=85455940 + 100 * seq, z=490.0 + seq, mission_type=t)


def names(out) -> list[str]:
    return [o.msg_name for o in out]


def upload(proto: MissionProtocol, items, t: int, now_s: float = 0.0):
    """Drive a complete upload as MAVSDK does; returns the final replies."""
    out = proto.handle("MISSION_COUNT", {"count": len(items), "mission_type": t}, now_s, *GCS)
    for it in items:
        assert names(out) == ["MISSION_REQUEST_INT"]
        assert out[0].fields["seq"] == it.seq and out[0].fields["mission_type"] == t
        assert out[0].fields["target_system"] == GCS[0]
        out = proto.handle("MISSION_ITEM_INT", it.int_fields(), now_s, *GCS)
    return out


def download(proto: MissionProtocol, t: int, as_int: bool = True) -> list[MissionItem]:
    out = proto.handle("MISSION_REQUEST_LIST", {"mission_type": t}, 0.0, *GCS)
    assert names(out) == ["MISSION_COUNT"] and out[0].fields["mission_type"] == t
    items = []
    for seq in range(out[0].fields["count"]):
        req = "MISSION_REQUEST_INT" if as_int else "MISSION_REQUEST"
        (reply,) = proto.handle(req, {"seq": seq, "mission_type": t}, 0.0, *GCS)
        assert reply.msg_name == ("MISSION_ITEM_INT" if as_int else "MISSION_ITEM")
        items.append(MissionItem.from_fields(reply.fields, float_xy=not as_int))
    assert proto.handle("MISSION_ACK", {"type": 0, "mission_type": t}, 0.0, *GCS) == []
    return items


# --------------------------------------------------------------------------- upload / download
@pytest.mark.parametrize("t", [MISSION, FENCE, RALLY])
def test_upload_then_download_round_trips_each_type(t):
    proto = MissionProtocol()
    items = [wp_item(i, t) for i in range(4)]
    out = upload(proto, items, t)
    assert names(out) == ["MISSION_ACK"]
    assert out[0].fields["type"] == mav.MAV_MISSION_ACCEPTED
    assert out[0].fields["mission_type"] == t
    assert proto.items(t) == tuple(items)
    assert download(proto, t) == items
    assert download(proto, t, as_int=False) == items  # MISSION_REQUEST / MISSION_ITEM
    others = [o for o in (MISSION, FENCE, RALLY) if o != t]
    assert all(proto.items(o) == () for o in others)


def test_no_ack_before_the_last_item():
    proto = MissionProtocol()
    proto.handle("MISSION_COUNT", {"count": 3, "mission_type": MISSION}, 0.0, *GCS)
    for seq in range(2):
        out = proto.handle("MISSION_ITEM_INT", wp_item(seq).int_fields(), 0.0, *GCS)
        assert names(out) == ["MISSION_REQUEST_INT"]
    assert proto.items() == ()  # nothing committed mid-upload


def test_float_mission_item_is_accepted():
    proto = MissionProtocol()
    items = [wp_item(i) for i in range(2)]
    proto.handle("MISSION_COUNT", {"count": 2, "mission_type": MISSION}, 0.0, *GCS)
    for it in items:
        out = proto.handle("MISSION_ITEM", it.float_fields(), 0.0, *GCS)
    assert out[0].fields["type"] == mav.MAV_MISSION_ACCEPTED
    assert proto.items() == tuple(items)


def test_download_of_an_empty_list_is_count_zero():
    proto = MissionProtocol()
    out = proto.handle("MISSION_REQUEST_LIST", {"mission_type": FENCE}, 0.0, *GCS)
    assert out[0].msg_name == "MISSION_COUNT" and out[0].fields["count"] == 0
    out = proto.handle("MISSION_REQUEST_INT", {"seq": 0, "mission_type": FENCE}, 0.0, *GCS)
    assert out[0].fields["type"] == mav.MAV_MISSION_INVALID_SEQUENCE


def test_retry_after_a_dropped_request_then_cancel():
    proto = MissionProtocol()
    proto.handle("MISSION_COUNT", {"count": 2, "mission_type": MISSION}, 0.0, *GCS)
    assert proto.poll(0.4) == []  # not yet timed out
    out = proto.poll(0.5)  # the request (or the item) was lost: ask again
    assert names(out) == ["MISSION_REQUEST_INT"] and out[0].fields["seq"] == 0
    proto.handle("MISSION_ITEM_INT", wp_item(0).int_fields(), 0.6, *GCS)
    now = 0.6
    for _ in range(5):
        now += 0.5
        out = proto.poll(now)
        assert names(out) == ["MISSION_REQUEST_INT"] and out[0].fields["seq"] == 1
    out = proto.poll(now + 0.5)  # retries spent
    assert names(out) == ["MISSION_ACK"]
    assert out[0].fields["type"] == mav.MAV_MISSION_OPERATION_CANCELLED
    assert not proto.upload_in_progress and proto.items() == ()


def test_recovery_after_a_retry_completes_the_upload():
    proto = MissionProtocol()
    items = [wp_item(i) for i in range(3)]
    proto.handle("MISSION_COUNT", {"count": 3, "mission_type": MISSION}, 0.0, *GCS)
    proto.handle("MISSION_ITEM_INT", items[0].int_fields(), 0.1, *GCS)
    assert proto.poll(0.7)[0].fields["seq"] == 1  # item 1 was dropped
    proto.handle("MISSION_ITEM_INT", items[1].int_fields(), 0.8, *GCS)
    out = proto.handle("MISSION_ITEM_INT", items[2].int_fields(), 0.9, *GCS)
    assert out[-1].fields["type"] == mav.MAV_MISSION_ACCEPTED
    assert proto.items() == tuple(items)


def test_out_of_order_and_repeated_items_re_request_the_expected_one():
    proto = MissionProtocol()
    items = [wp_item(i) for i in range(3)]
    proto.handle("MISSION_COUNT", {"count": 3, "mission_type": MISSION}, 0.0, *GCS)
    out = proto.handle("MISSION_ITEM_INT", items[2].int_fields(), 0.0, *GCS)  # from the future
    assert names(out) == ["MISSION_REQUEST_INT"] and out[0].fields["seq"] == 0
    proto.handle("MISSION_ITEM_INT", items[0].int_fields(), 0.0, *GCS)
    out = proto.handle("MISSION_ITEM_INT", items[0].int_fields(), 0.0, *GCS)  # a repeat
    assert out[0].fields["seq"] == 1
    other_type = {**items[1].int_fields(), "mission_type": FENCE}
    out = proto.handle("MISSION_ITEM_INT", other_type, 0.0, *GCS)  # wrong list: re-request
    assert names(out) == ["MISSION_REQUEST_INT"] and out[0].fields["seq"] == 1
    out = proto.handle("MISSION_ITEM_INT", items[1].int_fields(), 0.0, 246, 1)  # another GCS
    assert names(out) == ["MISSION_ACK"] and out[0].fields["type"] == mav.MAV_MISSION_DENIED
    proto.handle("MISSION_ITEM_INT", items[1].int_fields(), 0.0, *GCS)
    out = proto.handle("MISSION_ITEM_INT", items[2].int_fields(), 0.0, *GCS)
    assert out[-1].fields["type"] == mav.MAV_MISSION_ACCEPTED
    assert proto.items() == tuple(items)
    # the ACK was lost and the client repeats the last item: the same ACK again
    out = proto.handle("MISSION_ITEM_INT", items[2].int_fields(), 1.0, *GCS)
    assert names(out) == ["MISSION_ACK"] and out[0].fields["type"] == mav.MAV_MISSION_ACCEPTED
    out = proto.handle("MISSION_ITEM_INT", items[1].int_fields(), 1.0, *GCS)  # no upload now
    assert names(out) == ["MISSION_ACK"]
    assert out[0].fields["type"] == mav.MAV_MISSION_INVALID_SEQUENCE


def test_count_zero_clears_and_too_many_is_no_space():
    proto = MissionProtocol(max_items=1000)
    upload(proto, [wp_item(i) for i in range(2)], MISSION)
    out = proto.handle("MISSION_COUNT", {"count": 0, "mission_type": MISSION}, 0.0, *GCS)
    assert names(out) == ["MISSION_ACK"] and out[0].fields["type"] == mav.MAV_MISSION_ACCEPTED
    assert proto.items() == ()
    for count in (65535, 1001):
        out = proto.handle("MISSION_COUNT", {"count": count, "mission_type": MISSION}, 0.0, *GCS)
        assert names(out) == ["MISSION_ACK"]
        assert out[0].fields["type"] == mav.MAV_MISSION_NO_SPACE
        assert not proto.upload_in_progress


def test_clear_all_one_type_and_all_types():
    proto = MissionProtocol()
    for t in (MISSION, FENCE, RALLY):
        upload(proto, [wp_item(i, t) for i in range(3)], t)
    out = proto.handle("MISSION_CLEAR_ALL", {"mission_type": FENCE}, 0.0, *GCS)
    assert out[0].msg_name == "MISSION_ACK" and out[0].fields["type"] == 0
    assert out[0].fields["mission_type"] == FENCE
    assert proto.items(FENCE) == () and len(proto.items(MISSION)) == 3
    out = proto.handle("MISSION_CLEAR_ALL", {"mission_type": mav.MAV_MISSION_TYPE_ALL}, 0, *GCS)
    assert out[0].fields["type"] == 0
    assert all(proto.items(t) == () for t in (MISSION, FENCE, RALLY))


def test_set_current_answers_mission_current():
    told = []
    proto = MissionProtocol(on_set_current=told.append)
    upload(proto, [wp_item(i) for i in range(4)], MISSION)
    out = proto.handle("MISSION_SET_CURRENT", {"seq": 2}, 0.0, *GCS)
    assert names(out) == ["MISSION_CURRENT"]
    assert out[0].fields["seq"] == 2 and out[0].fields["total"] == 4
    assert out[0].fields["mission_state"] == mav.MISSION_STATE_NOT_STARTED
    assert told == [2] and proto.current_seq == 2
    out = proto.handle("MISSION_SET_CURRENT", {"seq": 9}, 0.0, *GCS)
    assert names(out) == ["STATUSTEXT", "MISSION_CURRENT"] and out[1].fields["seq"] == 2
    mav.MAVLink_mission_current_message(**out[1].fields).pack(mav.MAVLink(None))


def test_second_gcs_is_denied_while_an_upload_runs():
    proto = MissionProtocol()
    proto.handle("MISSION_COUNT", {"count": 2, "mission_type": MISSION}, 0.0, *GCS)
    out = proto.handle("MISSION_COUNT", {"count": 2, "mission_type": MISSION}, 0.0, 246, 1)
    assert out[0].fields["type"] == mav.MAV_MISSION_DENIED and out[0].fields["target_system"] == 246


def test_malformed_item_aborts_the_upload():
    proto = MissionProtocol()
    proto.handle("MISSION_COUNT", {"count": 1, "mission_type": MISSION}, 0.0, *GCS)
    bad = {**wp_item(0).float_fields(), "x": 1e9}  # latitude of 1e9 degrees
    out = proto.handle("MISSION_ITEM", bad, 0.0, *GCS)
    assert out[-1].msg_name == "MISSION_ACK"
    assert out[-1].fields["type"] == mav.MAV_MISSION_INVALID_PARAM5_X
    assert not proto.upload_in_progress


def test_fence_must_contain_home_through_the_validator_hook():
    course = load_course("circle4")
    fence_items = race_to_items(race_mission_from_course(course), course.origin)[1]
    home_ned = [np.zeros(3)]

    def on_upload(t, items):
        if t == FENCE:
            validate_fence_upload(items, course.origin, home_ned[0])
        return mav.MAV_MISSION_ACCEPTED

    proto = MissionProtocol(on_upload=on_upload)
    assert upload(proto, fence_items, FENCE)[-1].fields["type"] == mav.MAV_MISSION_ACCEPTED
    assert proto.items(FENCE) == fence_items
    home_ned[0] = np.array([100.0, 100.0, 0.0])  # home outside the polygon
    proto.handle("MISSION_CLEAR_ALL", {"mission_type": FENCE}, 0.0, *GCS)
    out = upload(proto, fence_items, FENCE)
    assert names(out) == ["STATUSTEXT", "MISSION_ACK"]
    assert out[-1].fields["type"] == mav.MAV_MISSION_ERROR
    assert out[-1].fields["mission_type"] == FENCE
    assert b"home" in out[0].fields["text"]
    assert proto.items(FENCE) == ()  # not committed


def test_validator_rejection_keeps_the_old_list():
    def on_upload(t, items):
        if len(items) > 2:
            raise MissionRejected(mav.MAV_MISSION_INVALID_PARAM1, "too long")
        return 0

    proto = MissionProtocol(on_upload=on_upload)
    old = [wp_item(i) for i in range(2)]
    upload(proto, old, MISSION)
    out = upload(proto, [wp_item(i) for i in range(3)], MISSION)
    assert out[-1].fields["type"] == mav.MAV_MISSION_INVALID_PARAM1
    assert proto.items() == tuple(old)


# --------------------------------------------------------------------------- race encoding
def _course_mission(name: str):
    course = load_course(name)
    return course, race_mission_from_course(course)


def assert_missions_close(a: Mission, b: Mission, origin):
    """Equal within 1e-7 deg horizontally, 1 mm vertically and in sizes, 1e-4 rad."""
    o = (origin.lat_deg, origin.lon_deg, origin.alt_m) if hasattr(origin, "lat_deg") else origin

    def close_pos(p, q):
        la, lo, al = ned_to_geodetic(p, *o)
        lb, mb, bl = ned_to_geodetic(q, *o)
        assert abs(la - lb) <= 1e-7 and abs(lo - mb) <= 1e-7 and abs(al - bl) <= 1e-3

    assert (a.race is None) == (b.race is None)
    if a.race is not None:
        assert a.race.laps == b.race.laps
        assert (a.race.takeoff_alt_m is None) == (b.race.takeoff_alt_m is None)
        if a.race.takeoff_alt_m is not None:
            assert abs(a.race.takeoff_alt_m - b.race.takeoff_alt_m) <= 1e-3
        assert len(a.race.gates) == len(b.race.gates)
        for g, h in zip(a.race.gates, b.race.gates):
            close_pos(g.position_ned_m, h.position_ned_m)
            assert abs(g.yaw_rad - h.yaw_rad) <= 1e-4
            assert abs(g.width_m - h.width_m) <= 1e-3 and abs(g.height_m - h.height_m) <= 1e-3
    assert len(a.waypoints) == len(b.waypoints)
    for w, v in zip(a.waypoints, b.waypoints):
        close_pos(w.position_ned_m, v.position_ned_m)
        assert (w.yaw_rad is None) == (v.yaw_rad is None)
        if w.yaw_rad is not None:
            assert abs(w.yaw_rad - v.yaw_rad) <= 1e-4
        assert abs(w.acceptance_radius_m - v.acceptance_radius_m) <= 1e-3
    assert (a.fence is None) == (b.fence is None)
    if a.fence is not None:
        assert len(a.fence.polygon_ne_m) == len(b.fence.polygon_ne_m)
        for p, q in zip(a.fence.polygon_ne_m, b.fence.polygon_ne_m):
            close_pos((*p, 0.0), (*q, 0.0))
        assert abs(a.fence.min_alt_m - b.fence.min_alt_m) <= 1e-3
        assert abs(a.fence.max_alt_m - b.fence.max_alt_m) <= 1e-3


def pack_parse(items) -> list[MissionItem]:
    """Through pymavlink's real MISSION_ITEM_INT packing and parsing."""
    sender, receiver = mav.MAVLink(None, srcSystem=255, srcComponent=190), mav.MAVLink(None)
    out = []
    for it in items:
        buf = mav.MAVLink_mission_item_int_message(1, 1, **it.int_fields()).pack(sender)
        msg = receiver.parse_char(bytearray(buf))
        assert msg.get_type() == "MISSION_ITEM_INT"
        out.append(MissionItem.from_fields(msg.to_dict()))
    return out


@pytest.mark.parametrize("name", RACE_COURSES)
def test_race_course_round_trips_through_items(name):
    course, mission = _course_mission(name)
    mi, fi = race_to_items(mission, course.origin)
    gates = [it for it in mi if it.command == mav.MAV_CMD_NAV_WAYPOINT]
    assert len(gates) == len(course.gates)
    assert all(it.frame == mav.MAV_FRAME_GLOBAL_INT for it in gates)
    assert [it.seq for it in mi] == list(range(len(mi))) and sum(it.current for it in mi) == 1
    jumps = [it for it in mi if it.command == mav.MAV_CMD_DO_JUMP]
    assert len(jumps) == (1 if course.laps > 1 else 0)
    assert all(it.param1 == len(fi) for it in fi) and len(fi) >= 3
    assert_missions_close(mission, items_to_mission(mi, fi, course.origin), course.origin)


@pytest.mark.parametrize("name", RACE_COURSES)
def test_race_items_survive_pymavlink_and_the_protocol(name):
    course, mission = _course_mission(name)
    mi, fi = race_to_items(mission, course.origin)
    assert tuple(pack_parse(mi)) == mi and tuple(pack_parse(fi)) == fi
    proto = MissionProtocol()
    upload(proto, mi, MISSION)
    upload(proto, fi, FENCE)
    back = items_to_mission(download(proto, MISSION), download(proto, FENCE), course.origin)
    assert_missions_close(mission, back, course.origin)
    # the decoded mission encodes to the very same items (a second round trip is exact)
    assert race_to_items(back, course.origin) == (mi, fi)


def test_takeoff_laps_and_waypoints_round_trip():
    gates = (RaceGate(np.array([3.0, -2.0, -2.5]), math.radians(-135.0), 1.2, 0.9),
             RaceGate(np.array([10.0, 4.0, -4.0]), 0.3, 2.0, 2.0))
    fence = Fence(((-20.0, -20.0), (-20.0, 20.0), (20.0, 20.0)), 0.5, 12.0)
    race = Mission(race=RaceMission(gates, laps=5, takeoff_alt_m=2.0), fence=fence)
    mi, fi = race_to_items(race, ORIGIN)
    assert mi[0].command == mav.MAV_CMD_NAV_TAKEOFF and mi[-1].param2 == 4.0
    back = items_to_mission(mi, fi, ORIGIN)
    assert back.race.laps == 5 and back.race.takeoff_alt_m == pytest.approx(2.0, abs=1e-3)
    assert_missions_close(race, back, ORIGIN)

    wps = Mission(waypoints=(Waypoint(np.array([1.0, 2.0, -3.0])),
                             Waypoint(np.array([-5.0, 7.0, -1.0]), math.radians(90.0), 2.5)))
    mi, fi = race_to_items(wps, ORIGIN)
    assert fi == () and math.isnan(mi[0].param4)
    assert tuple(pack_parse(mi)) == mi  # NaN yaw survives
    back = items_to_mission(mi, fi, ORIGIN)
    assert back.race is None and back.fence is None
    assert_missions_close(wps, back, ORIGIN)


def test_relative_altitude_frame_and_unbanded_fence_decode():
    it = MissionItem(seq=0, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                     command=mav.MAV_CMD_NAV_WAYPOINT, x=round(ORIGIN[0] * 1e7),
                     y=round(ORIGIN[1] * 1e7), z=5.0)
    m = items_to_mission([it], [], ORIGIN, home_alt_amsl_m=ORIGIN[2] + 1.0)
    assert m.waypoints[0].position_ned_m[2] == pytest.approx(-6.0, abs=1e-6)
    qgc_fence = [MissionItem(seq=k, frame=mav.MAV_FRAME_GLOBAL_INT, command=5001, param1=3,
                             x=473977420 + dx, y=85455940 + dy, mission_type=FENCE)
                 for k, (dx, dy) in enumerate([(0, 0), (1000, 0), (0, 1000)])]
    f = fence_from_items(qgc_fence, ORIGIN)
    assert f.min_alt_m == 0.0 and f.max_alt_m == math.inf


@pytest.mark.parametrize("items, result", [
    ([wp_item(0, command=mav.MAV_CMD_NAV_LOITER_TIME)], mav.MAV_MISSION_UNSUPPORTED),
    ([MissionItem(seq=0, frame=mav.MAV_FRAME_LOCAL_NED, command=16)],
     mav.MAV_MISSION_UNSUPPORTED_FRAME),
    ([MissionItem(seq=0, frame=5, command=16, param1=1.0, param3=1.0, param4=0.0),
      MissionItem(seq=1, frame=5, command=16)], mav.MAV_MISSION_INVALID_PARAM1),
    ([MissionItem(seq=0, frame=5, command=16, x=10 ** 9)], mav.MAV_MISSION_INVALID_PARAM5_X),
])
def test_undecodable_missions_are_rejected_with_a_result(items, result):
    with pytest.raises(MissionEncodingError) as e:
        items_to_mission(items, [], ORIGIN)
    assert e.value.result == result


def test_bad_fences_are_rejected():
    course, mission = _course_mission("circle4")
    fi = list(race_to_items(mission, course.origin)[1])
    with pytest.raises(MissionEncodingError) as e:
        fence_from_items(fi[:2], course.origin)  # param1 says 4
    assert e.value.result == mav.MAV_MISSION_INVALID_PARAM1
    tri = [MissionItem(**{**it.int_fields(), "param1": 2.0}) for it in fi[:2]]
    with pytest.raises(MissionEncodingError):
        fence_from_items(tri, course.origin)  # fewer than 3 vertices
    with pytest.raises(MissionEncodingError):
        fence_from_items([fi[0], fi[1], fi[2], MissionItem(**{**fi[3].int_fields(),
                                                             "param4": 1.0})], course.origin)


# --------------------------------------------------------------------------- offboard
LOCAL = mav.MAV_FRAME_LOCAL_NED
BODY = mav.MAV_FRAME_BODY_NED
P, V, A = 0b111, 0b111 << 3, 0b111 << 6
YAW, YAW_RATE = 1024, 2048
ALL_PVA = P | V | A


def target(mask: int, frame: int = LOCAL, **kw) -> dict:
    f = {"coordinate_frame": frame, "type_mask": mask, "x": 1.0, "y": 2.0, "z": -3.0,
         "vx": 4.0, "vy": 5.0, "vz": -6.0, "afx": 0.1, "afy": 0.2, "afz": 0.3,
         "yaw": 0.7, "yaw_rate": 0.2}
    f.update(kw)
    return f


@pytest.mark.parametrize("mask, pos, vel, acc, yaw, yawrate", [
    (V | A | YAW_RATE, True, False, False, True, False),  # position + yaw (MAVSDK set_position)
    (V | A | YAW | YAW_RATE, True, False, False, False, False),  # position only
    (P | A | YAW_RATE, False, True, False, True, False),  # velocity + yaw
    (P | A | YAW, False, True, False, False, True),  # velocity + yaw rate (body velocity)
    (A | YAW_RATE, True, True, False, True, False),  # position + velocity
    (0 | YAW_RATE, True, True, True, True, False),  # everything
    (P | V | YAW | YAW_RATE, False, False, True, False, False),  # acceleration only
    (P | V, False, False, True, True, True),  # acceleration + yaw + yaw rate
    (A, True, True, False, True, True),
])
@pytest.mark.parametrize("frame", [LOCAL, BODY])
def test_local_mask_table(mask, pos, vel, acc, yaw, yawrate, frame):
    t = setpoint_from_position_target_local(target(mask, frame), current_yaw_rad=0.0).trajectory
    assert (t.position_ned_m is not None) == pos
    assert (t.velocity_ned_mps is not None) == vel
    assert (t.acceleration_ned_mps2 is not None) == acc
    assert (t.yaw_rad is not None) == yaw and (t.yawspeed_radps is not None) == yawrate
    if pos:
        np.testing.assert_allclose(t.position_ned_m, [1.0, 2.0, -3.0])
    if yaw:
        assert t.yaw_rad == pytest.approx(0.7)


def test_ignored_fields_may_be_nan():
    f = target(P | A | YAW_RATE, x=math.nan, y=math.nan, z=math.nan, afx=math.nan,
               yaw_rate=math.nan)
    t = setpoint_from_position_target_local(f, 0.0).trajectory
    np.testing.assert_allclose(t.velocity_ned_mps, [4.0, 5.0, -6.0])


def test_body_frame_rotates_velocity_and_acceleration_by_yaw():
    yaw = math.radians(90.0)
    t = setpoint_from_position_target_local(target(YAW_RATE, BODY), yaw).trajectory
    np.testing.assert_allclose(t.velocity_ned_mps, [-5.0, 4.0, -6.0], atol=1e-12)
    np.testing.assert_allclose(t.acceleration_ned_mps2, [-0.2, 0.1, 0.3], atol=1e-12)
    np.testing.assert_allclose(t.position_ned_m, [1.0, 2.0, -3.0])  # BODY_NED: position is NED
    assert t.yaw_rad == pytest.approx(0.7)


def test_body_offset_frame_offsets_position_and_yaw():
    f = target(V | A | YAW_RATE, mav.MAV_FRAME_BODY_OFFSET_NED)
    t = setpoint_from_position_target_local(f, math.pi / 2, [10.0, 20.0, -5.0]).trajectory
    np.testing.assert_allclose(t.position_ned_m, [8.0, 21.0, -8.0], atol=1e-12)
    assert t.yaw_rad == pytest.approx(math.pi / 2 + 0.7)
    with pytest.raises(OffboardError, match="current position"):
        setpoint_from_position_target_local(f, 0.0)
    f = target(V | A | YAW_RATE, mav.MAV_FRAME_LOCAL_OFFSET_NED)
    t = setpoint_from_position_target_local(f, 1.0, [10.0, 20.0, -5.0]).trajectory
    np.testing.assert_allclose(t.position_ned_m, [11.0, 22.0, -8.0])


@pytest.mark.parametrize("f, match", [
    (target(V | A | YAW_RATE, x=math.nan), "finite"),
    (target(P | A | YAW_RATE, vz=math.inf), "finite"),
    (target(ALL_PVA | YAW | YAW_RATE), "ignores position, velocity and acceleration"),
    (target(ALL_PVA | YAW_RATE), "ignores position"),  # yaw alone
    (target(0b011 | V | A), "all three axes"),  # partial position
    (target(V | A | 512), "FORCE_SET"),
    (target(V | A, frame=mav.MAV_FRAME_GLOBAL_INT), "unsupported"),
    (target(V | A, frame=mav.MAV_FRAME_BODY_FRD), "unsupported"),
    (target(V | A | YAW_RATE, yaw=math.nan), "yaw must be finite"),
])
def test_local_refusals(f, match):
    with pytest.raises(OffboardError, match=match):
        setpoint_from_position_target_local(f, 0.0)
    assert issubclass(OffboardError, ValueError)


def test_global_position_target():
    lat, lon, alt = ned_to_geodetic(np.array([30.0, -40.0, -10.0]), *ORIGIN)
    f = {"coordinate_frame": mav.MAV_FRAME_GLOBAL_INT, "type_mask": V | A | YAW_RATE,
         "lat_int": round(lat * 1e7), "lon_int": round(lon * 1e7), "alt": alt,
         "vx": 0, "vy": 0, "vz": 0, "afx": 0, "afy": 0, "afz": 0, "yaw": 1.0, "yaw_rate": 0}
    t = setpoint_from_position_target_global(f, ORIGIN).trajectory
    np.testing.assert_allclose(t.position_ned_m, [30.0, -40.0, -10.0], atol=0.02)
    rel = {**f, "coordinate_frame": mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, "alt": 10.0}
    t = setpoint_from_position_target_global(rel, ORIGIN, home_alt_amsl_m=ORIGIN[2] + 2).trajectory
    assert t.position_ned_m[2] == pytest.approx(-12.0, abs=1e-6)
    vel = {**f, "type_mask": P | A | YAW, "vx": 1.0, "vy": 2.0, "vz": 3.0, "lat_int": 0}
    np.testing.assert_allclose(
        setpoint_from_position_target_global(vel, ORIGIN).trajectory.velocity_ned_mps, [1, 2, 3])
    with pytest.raises(OffboardError, match="unsupported"):
        setpoint_from_position_target_global({**f, "coordinate_frame": 11}, ORIGIN)
    with pytest.raises(OffboardError, match="out of range"):
        setpoint_from_position_target_global({**f, "lat_int": 10 ** 10}, ORIGIN)


Q_LEVEL = [1.0, 0.0, 0.0, 0.0]


def att(mask: int, **kw) -> dict:
    f = {"type_mask": mask, "q": Q_LEVEL, "body_roll_rate": 0.1, "body_pitch_rate": -0.2,
         "body_yaw_rate": 0.3, "thrust": 0.6}
    f.update(kw)
    return f


@pytest.mark.parametrize("mask, kind, rates, yaw_ff", [
    (0b111, "attitude", None, 0.0),  # attitude + thrust (MAVSDK set_attitude)
    (0b011, "attitude", None, 0.3),  # with yaw-rate feed-forward
    (128, "rates", [0.1, -0.2, 0.3], None),  # body rates + thrust
    (128 | 1, "rates", [0.0, -0.2, 0.3], None),
    (128 | 2 | 4, "rates", [0.1, 0.0, 0.0], None),
])
def test_attitude_mask_table(mask, kind, rates, yaw_ff):
    sp = setpoint_from_attitude_target(att(mask))
    assert sp.kind == kind
    if kind == "attitude":
        np.testing.assert_allclose(sp.attitude.quat_wxyz, Q_LEVEL)
        assert sp.attitude.thrust_norm == pytest.approx(0.6)
        assert sp.attitude.yawspeed_ff_radps == pytest.approx(yaw_ff)
    else:
        np.testing.assert_allclose(sp.rates.rates_frd_radps, rates)
        assert sp.rates.thrust_norm == pytest.approx(0.6)


@pytest.mark.parametrize("f, match", [
    (att(128 | 7), "all body rates"),
    (att(7, q=[math.nan, 0, 0, 0]), "finite"),
    (att(7, q=[0.0, 0.0, 0.0, 0.0]), "unit quaternion"),
    (att(7, thrust=math.nan), "finite"),
    (att(7, thrust=1.5), "0..1"),
    (att(7 | 64), "throttle"),
    (att(128, body_roll_rate=math.inf), "finite"),
])
def test_attitude_refusals(f, match):
    with pytest.raises(OffboardError, match=match):
        setpoint_from_attitude_target(f)


def test_offboard_stream_rate_and_age():
    s = OffboardStream()
    assert s.rate_hz(0.0) == 0.0 and s.age_s(0.0) == math.inf and not s.ready(0.0)
    for k in range(21):  # 20 Hz for a second
        s.record(k * 0.05)
    assert s.rate_hz(1.0) == pytest.approx(20.0, abs=1.0) and s.ready(1.0)
    assert not s.lost(1.9) and s.lost(2.01)
    assert s.age_s(1.5) == pytest.approx(0.5)
    assert not s.ready(2.5)  # the stream stopped
    slow = OffboardStream()
    for k in range(5):
        slow.record(10.0 + k * 0.5)  # exactly 2 Hz
    assert slow.ready(12.0) and slow.ready(12.2)
    one = OffboardStream()
    one.record(0.0)
    assert not one.ready(0.0)  # one setpoint is not a stream
    one.record(-5.0)  # a restarted clock
    assert one.rate_hz(-5.0) == 1.0


def test_every_outgoing_message_packs_with_pymavlink():
    def on_upload(t, items):
        raise MissionRejected(mav.MAV_MISSION_DENIED, "no missions today")

    proto = MissionProtocol()
    proto.set_items(MISSION, [wp_item(i) for i in range(2)])
    outs = []
    outs += proto.handle("MISSION_REQUEST_LIST", {"mission_type": MISSION}, 0.0, *GCS)
    outs += proto.handle("MISSION_REQUEST_INT", {"seq": 1, "mission_type": MISSION}, 0.0, *GCS)
    outs += proto.handle("MISSION_REQUEST", {"seq": 1, "mission_type": MISSION}, 0.0, *GCS)
    outs += proto.handle("MISSION_SET_CURRENT", {"seq": 7}, 0.0, *GCS)
    outs += proto.handle("MISSION_CLEAR_ALL", {"mission_type": RALLY}, 0.0, *GCS)
    proto.on_upload = on_upload
    outs += upload(proto, [wp_item(0)], MISSION)
    kinds = set(names(outs))
    assert kinds == {"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "STATUSTEXT",
                     "MISSION_CURRENT", "MISSION_ACK"}
    link, rx = mav.MAVLink(None, srcSystem=1, srcComponent=1), mav.MAVLink(None)
    for o in outs:
        buf = getattr(link, o.msg_name.lower() + "_encode")(**o.fields).pack(link)
        msg = rx.parse_char(bytearray(buf))
        assert msg.get_type() == o.msg_name
    assert proto.items() == tuple(wp_item(i) for i in range(2))  # the denied upload left it


@pytest.mark.parametrize("msg, fields", [
    ("MISSION_COUNT", {"count": "many", "mission_type": 0}),
    ("MISSION_COUNT", {"count": 2, "mission_type": 9}),
    ("MISSION_REQUEST_INT", {"seq": None}),
    ("MISSION_ITEM_INT", {"seq": 0, "x": "north"}),
    ("MISSION_SET_CURRENT", {"seq": float("nan")}),
])
def test_malformed_messages_never_raise(msg, fields):
    out = MissionProtocol().handle(msg, fields, 0.0, *GCS)
    assert all(o.msg_name in ("MISSION_ACK", "STATUSTEXT") for o in out)
