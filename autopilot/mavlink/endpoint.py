"""The ground-station endpoint: PX4 SITL's two MAVLink UDP links, wired to the autopilot.

This is the thin, wall-clock part (PX4's ``mavlink`` module): sockets, link ages and send
scheduling read ``time.monotonic()`` through the ``now_wall_s`` argument of :meth:`poll`;
everything it answers comes from the pure handlers beside it (:mod:`.telemetry`,
:mod:`.params_proto`, :mod:`.commands`).

As PX4 SITL, the vehicle transmits first: it sends from its own local ports (PX4: 14580 and
18570) to ``host:14540`` (API/offboard) and ``host:14550`` (ground station), where clients
listen (``udpin://0.0.0.0:14540``). Whoever sends to the vehicle is remembered as a client of
that link (several at once), and replies and telemetry go to every client of the link.

``poll`` never blocks and never raises on input: a datagram that fails to parse, or a message
whose handling fails, is counted in :attr:`MavlinkEndpoint.errors` and skipped.

Other handlers (missions, fence, rally, offboard) plug in with :meth:`add_handler`.
"""
from __future__ import annotations

import dataclasses
import errno
import logging
import socket
import struct
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from autopilot.commander import Severity
from autopilot.mavlink import telemetry as tm
from autopilot.mavlink.commands import CommandHandler
from autopilot.mavlink.missions import FENCE as FENCE_TYPE
from autopilot.mavlink.missions import MISSION as MISSION_TYPE
from autopilot.mavlink.missions import MissionProtocol, MissionRejected, Outgoing
from autopilot.mavlink.offboard import (OffboardError, OffboardStream,
                                        setpoint_from_attitude_target,
                                        setpoint_from_position_target_global,
                                        setpoint_from_position_target_local)
from autopilot.mavlink.params_proto import LIST_BURST, ParamProtocol
from autopilot.mavlink.race_encoding import items_to_mission, race_to_items, validate_fence_upload
from autopilot.mission import Mission
from missions.frames import quat_to_euler

log = logging.getLogger("mavrace.mavlink")

SYSTEM_ID = 1
COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
DEFAULT_LOCAL_PORTS = (14580, 18570)  # PX4 SITL's own ports for 14540 and 14550
MAX_CLIENTS_PER_LINK = 8
CLIENT_TIMEOUT_S = 10.0
MAX_DATAGRAMS_PER_POLL = 200
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF  # "1.15.0 release", PX4 style

CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mav.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
                | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
# Claimed only when a handler for them is attached (add_handler(..., capabilities=...)).
MISSION_CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
OFFBOARD_CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                         | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                         | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET)

FTP_NAK = 129
FTP_OPEN_FILE_RO = 4
FTP_ERR_FILE_NOT_FOUND = 10
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_RESET_SESSIONS = 2
FTP_TERMINATE_SESSION = 1


class Link:
    """One UDP link: our socket, the conventional destination, the clients heard from."""

    def __init__(self, name: str, sock: socket.socket, dest: tuple[str, int]):
        self.name = name
        self.sock = sock
        self.dest = dest
        self.clients: dict[tuple[str, int], float] = {}
        self.parsers: dict[tuple[str, int], mav.MAVLink] = {}
        self.encoder = mav.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.schedule = tm.StreamSchedule()
        self.param_queue: list[int] = []
        self.sent = 0

    def destinations(self, now_s: float) -> list[tuple[str, int]]:
        out = [self.dest]
        for addr, t in list(self.clients.items()):
            if now_s - t > CLIENT_TIMEOUT_S and addr != self.dest:
                del self.clients[addr]
                self.parsers.pop(addr, None)
            elif addr != self.dest:
                out.append(addr)
        return out

    def parser(self, addr) -> mav.MAVLink:
        p = self.parsers.get(addr)
        if p is None:
            if len(self.parsers) >= MAX_CLIENTS_PER_LINK:
                oldest = min(self.clients, key=self.clients.get, default=None)
                self.clients.pop(oldest, None)
                self.parsers.pop(oldest, None)
            p = mav.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
            p.robust_parsing = True
            self.parsers[addr] = p
        return p


class MavlinkEndpoint:
    def __init__(self, autopilot, host: str = "127.0.0.1", ports=(14540, 14550),
                 local_ports=DEFAULT_LOCAL_PORTS, params_file: Path | None = None):
        self.ap = autopilot
        self.params = ParamProtocol(autopilot.params, params_file)
        self.commands = CommandHandler(autopilot)
        self.links: list[Link] = []
        names = ("api", "gcs")
        for i, port in enumerate(ports):
            lp = local_ports[i] if i < len(local_ports) else 0
            self.links.append(Link(names[i] if i < 2 else f"link{i}", _bind(lp),
                                   (host, int(port))))
        self.errors = 0
        self.received = 0
        self.last_gcs_heartbeat_s: float | None = None
        self.gps = None  # the latest GpsMeasurement (note_gps)
        self._handlers: dict[str, object] = {}
        self._extra_caps = 0
        self._text_id = 0
        self._home_sent = None
        self._reached_count = 0
        self._closed = False
        self._pollers: list = []  # fn(now_wall_s) -> [(link or None, msg)]
        self.current_link: Link | None = None  # the link of the message being handled
        self.missions: "MissionService | None" = None
        self.offboard: "OffboardService | None" = None

    # ------------------------------------------------------------------ wiring
    def add_handler(self, msg_types, handler, capabilities: int = 0) -> None:
        """``handler(msg, now_wall_s) -> list of messages`` for each of ``msg_types``
        (pymavlink type names); replies go to the link the message came in on."""
        for t in msg_types:
            self._handlers[t] = handler
        self._extra_caps |= capabilities

    def add_poller(self, fn) -> None:
        """``fn(now_wall_s) -> [(link or None, msg)]`` every :meth:`poll` (None: all links)."""
        self._pollers.append(fn)

    def enable_missions(self) -> "MissionService":
        """Mission, fence and rally lists over MAVLink (claims MISSION_INT/FENCE/RALLY)."""
        if self.missions is None:
            self.missions = MissionService(self)
        return self.missions

    def enable_offboard(self) -> "OffboardService":
        """SET_POSITION_TARGET_* / SET_ATTITUDE_TARGET -> offboard setpoints."""
        if self.offboard is None:
            self.offboard = OffboardService(self)
        return self.offboard

    def note_gps(self, gps_measurements) -> None:
        """The cycle's GPS measurements (for GPS_RAW_INT)."""
        if gps_measurements:
            self.gps = gps_measurements[-1]

    @property
    def capabilities(self) -> int:
        return CAPABILITIES | self._extra_caps

    # ------------------------------------------------------------------ the loop
    def poll(self, now_wall_s: float) -> None:
        for link in self.links:
            self._receive(link, now_wall_s)
        age = None if self.last_gcs_heartbeat_s is None else now_wall_s - self.last_gcs_heartbeat_s
        self.ap.note_gcs_link_age(age)
        for fn in self._pollers:
            try:
                for link, msg in fn(now_wall_s) or []:
                    if link is None:
                        self._broadcast(msg, now_wall_s)
                    else:
                        self._send(link, msg, now_wall_s)
            except Exception:  # noqa: BLE001 - a plug-in must never stop the loop
                self.errors += 1
                log.exception("poller failed")
        self._drain_statustexts(now_wall_s)
        self._events(now_wall_s)
        for link in self.links:
            try:
                self._send_due(link, now_wall_s)
            except Exception:  # noqa: BLE001 - telemetry must never stop the loop
                self.errors += 1
                log.exception("telemetry on %s failed", link.name)
        try:
            self.params.maybe_save(now_wall_s)
        except OSError as e:
            self.errors += 1
            log.warning("cannot save parameters: %s", e)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.params.maybe_save(time.monotonic(), force=True)
        except OSError as e:
            log.warning("cannot save parameters: %s", e)
        for link in self.links:
            link.sock.close()

    # ------------------------------------------------------------------ receive
    def _receive(self, link: Link, now_s: float) -> None:
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = link.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable surfacing as ECONNREFUSED
                continue
            link.clients[addr] = now_s
            try:
                msgs = link.parser(addr).parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - hostile bytes
                self.errors += 1
                link.parsers.pop(addr, None)
                continue
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    self.errors += 1
                    continue
                self.received += 1
                try:
                    self._handle(link, addr, msg, now_s)
                except Exception:  # noqa: BLE001 - a bad message must not stop the loop
                    self.errors += 1
                    log.debug("handling %s failed", msg.get_type(), exc_info=True)

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, SYSTEM_ID) and tc in (0, COMPONENT_ID)

    def _handle(self, link: Link, addr, msg, now_s: float) -> None:
        t = msg.get_type()
        if msg.get_srcSystem() == SYSTEM_ID and msg.get_srcComponent() == COMPONENT_ID:
            return  # our own echo
        if t == "HEARTBEAT":
            self.last_gcs_heartbeat_s = now_s  # any other system's heartbeat
            return
        if t in self._handlers:
            self.current_link = link
            try:
                outs = self._handlers[t](msg, now_s) or []
            finally:
                self.current_link = None
            for out in outs:
                self._send(link, out, now_s)
            return
        if not self._for_us(msg) and t not in ("TIMESYNC",):
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(link, msg, now_s)
        elif t == "PARAM_REQUEST_LIST":
            link.param_queue = list(range(self.params.count))
        elif t == "PARAM_REQUEST_READ":
            for out in self.params.read(msg):
                self._send(link, out, now_s)
        elif t == "PARAM_SET":
            outs, texts = self.params.set(msg)
            for out in outs:
                self._send(link, out, now_s)
            for sev, text in texts:
                self._text(link, sev, text, now_s)
        elif t == "PING":
            if msg.target_system == 0:  # a request; a reply to our own ping is addressed
                self._send(link, mav.MAVLink_ping_message(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()), now_s)
        elif t == "TIMESYNC":
            if msg.tc1 == 0:
                self._send(link, mav.MAVLink_timesync_message(
                    time.monotonic_ns(), msg.ts1), now_s)
        elif t == "FILE_TRANSFER_PROTOCOL":
            self._ftp_nak(link, msg, now_s)

    def _command(self, link: Link, msg, now_s: float) -> None:
        def request(msg_id, p2):
            return self._requested(link, msg_id)

        def interval(msg_id, us):
            if msg_id not in tm.BUILDERS and msg_id not in (
                    mav.MAVLINK_MSG_ID_GPS_RAW_INT,):
                return False
            link.schedule.set_interval_us(msg_id, us)
            return True

        out = self.commands.handle(msg, now_s, request, interval)
        for sev, text in out.texts:
            self._text(link, sev, text, now_s)
        ack = mav.MAVLink_command_ack_message(int(msg.command), out.result, 0, 0,
                                              msg.get_srcSystem(), msg.get_srcComponent())
        self._send(link, ack, now_s)
        for m in out.send:
            self._send(link, m, now_s)

    def _requested(self, link: Link, msg_id: int):
        """The messages REQUEST_MESSAGE(msg_id) sends; None: unknown, []: not yet."""
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self.autopilot_version()]
        if msg_id == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            m = tm.gps_raw_int(self.ap, self.gps)
            return [] if m is None else [m]
        if msg_id == mav.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            return None
        builder = tm.BUILDERS.get(msg_id)
        if builder is None:
            return None
        m = builder(self.ap)
        return [] if m is None else [m]

    def autopilot_version(self):
        uid = 0x6D61767261636531  # "mavrace1"
        return mav.MAVLink_autopilot_version_message(
            self.capabilities, FLIGHT_SW_VERSION, 0, 0, 0, b"mavrace\0", b"\0" * 8, b"\0" * 8,
            0, 0, uid, [0] * 18)

    def _ftp_nak(self, link: Link, msg, now_s: float) -> None:
        """Answer every FTP request with a NAK, so MAVProxy falls back to the param list."""
        payload = bytes(bytearray(msg.payload))
        if len(payload) < 12:
            return
        seq, session, opcode = struct.unpack_from("<HBB", payload, 0)
        if opcode in (FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS):
            err = FTP_ERR_FILE_NOT_FOUND  # nothing open; still a NAK
        elif opcode == FTP_OPEN_FILE_RO:
            err = FTP_ERR_FILE_NOT_FOUND
        else:
            err = FTP_ERR_UNKNOWN_COMMAND
        reply = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, FTP_NAK, 1, opcode, 0, 0,
                            0) + bytes([err])
        reply = reply.ljust(251, b"\0")
        self._send(link, mav.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)), now_s)

    # ------------------------------------------------------------------ send
    def _send(self, link: Link, msg, now_s: float) -> None:
        if msg is None:
            return
        data = msg.pack(link.encoder)
        for dest in link.destinations(now_s):
            try:
                link.sock.sendto(data, dest)
                link.sent += 1
            except OSError as e:
                if e.errno not in (errno.ECONNREFUSED, errno.EAGAIN, errno.ENOBUFS,
                                   errno.EWOULDBLOCK):
                    log.debug("send on %s to %s failed: %s", link.name, dest, e)

    def _broadcast(self, msg, now_s: float) -> None:
        for link in self.links:
            self._send(link, msg, now_s)

    def _text(self, link: Link | None, severity, text: str, now_s: float) -> None:
        self._text_id = (self._text_id % 65535) + 1
        for m in tm.statustexts(text, int(severity), self._text_id):
            if link is None:
                self._broadcast(m, now_s)
            else:
                self._send(link, m, now_s)

    def _drain_statustexts(self, now_s: float) -> None:
        msgs, self.ap.messages[:] = list(self.ap.messages), []
        for m in msgs:
            self._text(None, getattr(m, "severity", Severity.INFO), str(m), now_s)

    def _events(self, now_s: float) -> None:
        """HOME_POSITION when home changes; MISSION_ITEM_REACHED for each new item."""
        h = self.ap.home_ned_m  # set on arming (the pre-arm home goes out with the stream)
        if h is None and self._home_sent is None and tm.home_ned(self.ap) is not None:
            h = tm.home_ned(self.ap)  # first valid position: home is known from now on
        home = None if h is None else tuple(float(x) for x in h)
        if home != self._home_sent and home is not None:
            self._home_sent = home
            self._broadcast(tm.home_position(self.ap), now_s)
        _, _, _, reached = tm.mission_progress(self.ap)
        if len(reached) < self._reached_count:
            self._reached_count = 0
        for i in range(self._reached_count, len(reached)):
            seq = i if self.missions is None else self.missions.item_seq(reached[i])
            self._broadcast(mav.MAVLink_mission_item_reached_message(seq), now_s)
        self._reached_count = len(reached)

    def _send_due(self, link: Link, now_s: float) -> None:
        for msg_id in link.schedule.due(now_s):
            if msg_id == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
                m = tm.gps_raw_int(self.ap, self.gps)
            elif msg_id == mav.MAVLINK_MSG_ID_MISSION_CURRENT and self.missions is not None:
                m = self.missions.mission_current()
            else:
                m = tm.BUILDERS[msg_id](self.ap)
            self._send(link, m, now_s)
        n = 0
        while link.param_queue and n < LIST_BURST:
            idx = link.param_queue.pop(0)
            self._send(link, self.params.value_message(self.params.list_names()[idx]), now_s)
            n += 1


def _to_message(out: Outgoing):
    """A pure handler's :class:`Outgoing` as a pymavlink message."""
    return getattr(mav, f"MAVLink_{out.msg_name.lower()}_message")(**out.fields)


class MissionService:
    """:class:`MissionProtocol` wired to the autopilot: uploads become its mission and fence,
    MISSION_CURRENT and MISSION_ITEM_REACHED carry item seqs of the stored list."""

    MESSAGES = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
                "MISSION_SET_CURRENT")

    def __init__(self, endpoint: MavlinkEndpoint):
        self.ep = endpoint
        self.ap = endpoint.ap
        self.protocol = MissionProtocol(on_upload=self._on_upload)
        self._partner_link: Link | None = None
        endpoint.add_handler(self.MESSAGES, self.handle, capabilities=MISSION_CAPABILITIES)
        endpoint.add_poller(self.poll)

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

    def __init__(self, endpoint: MavlinkEndpoint):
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


def _bind(port: int) -> socket.socket:
    """A non-blocking UDP socket on ``port`` (0.0.0.0); an ephemeral port when it is taken."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("0.0.0.0", port))
    except OSError:
        if port == 0:
            s.close()
            raise
        log.warning("UDP port %d is taken; using an ephemeral port", port)
        s.bind(("0.0.0.0", 0))
    s.setblocking(False)
    return s
