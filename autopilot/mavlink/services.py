"""The mission and offboard services of the endpoint: pure protocol cores wired to the autopilot.

:class:`MissionService` puts :class:`~autopilot.mavlink.missions.MissionProtocol` in front of
the autopilot: uploads become its mission and fence (decoded with the race encoding), and
MISSION_CURRENT / MISSION_ITEM_REACHED carry item seqs of the stored list. MISSION_SET_CURRENT
(and MAV_CMD_DO_SET_MISSION_CURRENT) moves the race to a gate, or a plain mission to a waypoint
(:meth:`~autopilot.vehicle.Autopilot.set_mission_item`).

:class:`OffboardService` turns SET_POSITION_TARGET_* / SET_ATTITUDE_TARGET into offboard
setpoints and measures the stream's rate and age on the wall clock.
"""
from __future__ import annotations

import dataclasses
import math

from pymavlink.dialects.v20 import common as mav

from autopilot.mavlink import telemetry as tm
from autopilot.mavlink.missions import FENCE as FENCE_TYPE
from autopilot.mavlink.missions import MISSION as MISSION_TYPE
from autopilot.mavlink.missions import MissionProtocol, MissionRejected, Outgoing
from autopilot.mavlink.offboard import (OffboardError, OffboardStream,
                                        setpoint_from_attitude_target,
                                        setpoint_from_position_target_global,
                                        setpoint_from_position_target_local)
from autopilot.mavlink.race_encoding import items_to_mission, race_to_items, validate_fence_upload
from autopilot.mission import Mission
from missions.frames import quat_to_euler

# Claimed only when the service is attached.
MISSION_CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
OFFBOARD_CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                         | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                         | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET)


def _to_message(out: Outgoing):
    """A pure handler's :class:`Outgoing` as a pymavlink message."""
    return getattr(mav, f"MAVLink_{out.msg_name.lower()}_message")(**out.fields)


class MissionService:
    """:class:`MissionProtocol` wired to the autopilot: uploads become its mission and fence,
    MISSION_CURRENT and MISSION_ITEM_REACHED carry item seqs of the stored list."""

    MESSAGES = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
                "MISSION_SET_CURRENT")

    def __init__(self, endpoint):
        self.ep = endpoint
        self.ap = endpoint.ap
        self.protocol = MissionProtocol(on_upload=self._on_upload,
                                        on_set_current=self._on_set_current)
        self._partner_link = None
        endpoint.add_handler(self.MESSAGES, self.handle, capabilities=MISSION_CAPABILITIES)
        endpoint.add_poller(self.poll)
        endpoint.commands.set_mission_current = self.set_current_command

    # ---------------------------------------------------------------- wiring
    def handle(self, msg, now_s: float):
        if not self.ep._for_us(msg):
            return []
        self._partner_link = self.ep.current_link
        outs = self.protocol.handle(msg.get_type(), msg.to_dict(), now_s, msg.get_srcSystem(),
                                    msg.get_srcComponent())
        if msg.get_type() == "MISSION_SET_CURRENT":
            outs = [o if o.msg_name != "MISSION_CURRENT" else self._current_outgoing()
                    for o in outs]
        return [_to_message(o) for o in outs]

    def poll(self, now_s: float):
        return [(self._partner_link, _to_message(o)) for o in self.protocol.poll(now_s)]

    def load_mission(self, mission) -> None:
        """Store the encoding of the autopilot's own mission (e.g. ``--mission``), so that a
        download returns it."""
        origin = self.ap.estimator.origin
        if origin is None:
            raise ValueError("the mission needs the NED origin")
        items, fence = race_to_items(mission, origin)
        self.protocol.set_items(MISSION_TYPE, items)
        self.protocol.set_items(FENCE_TYPE, fence)

    # ---------------------------------------------------------------- validation
    def _origin(self):
        origin = self.ap.estimator.origin
        if origin is None:
            raise MissionRejected(mav.MAV_MISSION_ERROR, "no position origin yet")
        return origin

    def _home_alt_amsl(self, origin) -> float | None:
        h = self.ap.home_ned_m
        return None if h is None else float(origin[2]) - float(h[2])

    def _on_upload(self, mission_type: int, items: tuple) -> int:
        if mission_type == MISSION_TYPE:
            if not items:
                self.ap.set_mission(Mission(fence=self.ap.mission.fence))
                return mav.MAV_MISSION_ACCEPTED
            origin = self._origin()
            # the fence comes from the stored FENCE list (decoded with the mission)
            self.ap.set_mission(items_to_mission(items, self.protocol.items(FENCE_TYPE), origin,
                                                 self._home_alt_amsl(origin)))
        elif mission_type == FENCE_TYPE:
            fence = None
            if items:
                origin = self._origin()
                home = self.ap.home_ned_m
                if home is None and self.ap.estimate is not None:
                    home = self.ap.estimate.position_ned_m
                fence = validate_fence_upload(items, origin, home)
            self.ap.set_mission(dataclasses.replace(self.ap.mission, fence=fence))
        return mav.MAV_MISSION_ACCEPTED  # RALLY: stored only

    # ---------------------------------------------------------------- set current
    def _on_set_current(self, seq: int) -> None:
        """MISSION_SET_CURRENT(seq): a gate or waypoint item moves the mission there; an item
        before the first (the take-off) means the first; anything after the last (the laps'
        DO_JUMP) is refused. Raises MissionRejected (answered with the unchanged
        MISSION_CURRENT and a STATUSTEXT)."""
        nav = self._nav_seqs()
        if not nav:
            raise MissionRejected(mav.MAV_MISSION_INVALID_SEQUENCE, "no mission")
        if seq in nav:
            index = nav.index(seq)
        elif seq < nav[0]:
            index = 0
        else:
            raise MissionRejected(mav.MAV_MISSION_INVALID_SEQUENCE,
                                  f"item {seq} is not a gate or waypoint")
        r = self.ap.set_mission_item(index)
        if not r:
            raise MissionRejected(mav.MAV_MISSION_INVALID_SEQUENCE, r.reason)

    def set_current_command(self, p1: float, p2: float) -> tuple[int, str, list]:
        """MAV_CMD_DO_SET_MISSION_CURRENT: param1 the item seq (-1 or NaN: the current one),
        param2 1 = reset (a finished race starts over). Returns (MAV_RESULT, reason,
        messages to send)."""
        if math.isnan(p1):
            p1 = -1.0
        if not math.isfinite(p1) or p1 != int(p1) or not -1 <= p1 < 65536:
            return mav.MAV_RESULT_DENIED, f"Set mission current: bad item {p1!r}", []
        reset = math.isfinite(p2) and p2 == 1.0
        if p1 == -1 and not reset:
            return mav.MAV_RESULT_ACCEPTED, "", [self.mission_current()]
        seq = self.protocol.current_seq if p1 == -1 else int(p1)
        total = len(self.protocol.items(MISSION_TYPE))
        if not 0 <= seq < total:
            return mav.MAV_RESULT_DENIED, f"Set mission current: no item {seq}", []
        try:
            self._on_set_current(seq)
        except MissionRejected as e:
            return mav.MAV_RESULT_DENIED, f"Set mission current: {e}", []
        self.protocol.current_seq = seq
        return mav.MAV_RESULT_ACCEPTED, "", [self.mission_current()]

    # ---------------------------------------------------------------- progress
    def _nav_seqs(self) -> list[int]:
        return [it.seq for it in self.protocol.items(MISSION_TYPE)
                if it.command == mav.MAV_CMD_NAV_WAYPOINT]

    def item_seq(self, index: int) -> int:
        """The stored item seq of mission item (gate or waypoint) ``index``."""
        nav = self._nav_seqs()
        if not nav:
            return int(index)
        return nav[min(max(int(index), 0), len(nav) - 1)]

    def _progress(self):
        task = getattr(self.ap, "_task", None)
        if task is not None and task is not self.ap.racers and hasattr(task, "progress"):
            return task.progress()
        return self.ap.racers.progress()

    def _current_outgoing(self) -> Outgoing:
        p = self.protocol
        total = len(p.items(MISSION_TYPE))
        if total == 0:
            p.mission_state = None
        else:
            _, _, state, _ = tm.mission_progress(self.ap)
            prog = self._progress()
            started = bool(prog.items_reached) or state == mav.MISSION_STATE_ACTIVE
            if state != mav.MISSION_STATE_NO_MISSION and (started or prog.finished):
                p.current_seq = self.item_seq(prog.item_index)
            p.mission_state = (mav.MISSION_STATE_NOT_STARTED
                               if state == mav.MISSION_STATE_NO_MISSION else state)
        return p.mission_current()

    def mission_current(self):
        return _to_message(self._current_outgoing())


class OffboardService:
    """Offboard setpoint messages -> :meth:`Autopilot.set_offboard_setpoint`. A refused
    message is counted in :attr:`errors` and reported by STATUSTEXT at most once a second."""

    MESSAGES = ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
                "SET_ATTITUDE_TARGET")
    TEXT_PERIOD_S = 1.0

    def __init__(self, endpoint):
        self.ep = endpoint
        self.ap = endpoint.ap
        self.errors = 0
        self.accepted = 0
        self._last_text_s: float | None = None
        # The stream's rate and age are wall-clock: the ground station sends on its own clock,
        # so a fast simulation must neither refuse OFFBOARD nor fire COM_OF_LOSS_T early.
        self.stream = OffboardStream()
        endpoint.add_handler(self.MESSAGES, self.handle, capabilities=OFFBOARD_CAPABILITIES)
        endpoint.add_poller(self.poll)

    def poll(self, now_s: float):
        if self.stream.last_setpoint is not None:
            self.ap.note_offboard_stream(self.stream.age_s(now_s), self.stream.rate_hz(now_s))
        return []

    def handle(self, msg, now_s: float):
        if not self.ep._for_us(msg):
            return []
        t, f = msg.get_type(), msg.to_dict()
        try:
            if t == "SET_POSITION_TARGET_LOCAL_NED":
                est = self.ap.estimate
                yaw = 0.0 if est is None else float(quat_to_euler(est.quat_wxyz)[2])
                pos = None if est is None else est.position_ned_m
                sp = setpoint_from_position_target_local(f, yaw, pos)
            elif t == "SET_POSITION_TARGET_GLOBAL_INT":
                origin = self.ap.estimator.origin
                if origin is None:
                    raise OffboardError("no position origin yet")
                h = self.ap.home_ned_m
                home_alt = None if h is None else float(origin[2]) - float(h[2])
                sp = setpoint_from_position_target_global(f, origin, home_alt)
            else:
                sp = setpoint_from_attitude_target(f)
        except OffboardError as e:
            self.errors += 1
            if self._last_text_s is None or now_s - self._last_text_s >= self.TEXT_PERIOD_S:
                self._last_text_s = now_s
                return tm.statustexts(f"Offboard setpoint refused: {e}",
                                      mav.MAV_SEVERITY_WARNING, 0)[:1]
            return []
        self.accepted += 1
        self.stream.record(now_s, sp)
        self.ap.set_offboard_setpoint(sp)
        self.ap.note_offboard_stream(0.0, self.stream.rate_hz(now_s))
        return []
