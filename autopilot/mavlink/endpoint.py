"""The ground-station endpoint: PX4 SITL's two MAVLink UDP links, wired to the autopilot.

This is the thin, wall-clock part (PX4's ``mavlink`` module): sockets, link ages, signing
timestamps and send scheduling run on the wall-clock times passed into :meth:`poll`;
everything it answers comes from the pure handlers beside it (:mod:`.telemetry`,
:mod:`.params_proto`, :mod:`.commands`, :mod:`.services`, :mod:`.signing`).

As PX4 SITL, the vehicle transmits first: it sends from its own local ports (PX4: 14580 and
18570) to ``host:14540`` (API/offboard) and ``host:14550`` (ground station), where clients
listen (``udpin://0.0.0.0:14540``). Whoever sends a valid frame to the vehicle is remembered
as a client of that link (at most :data:`MAX_CLIENTS_PER_LINK`), and replies and telemetry go
to every client of the link (:mod:`.link`).

Input is parsed one datagram at a time (:mod:`.framing`), with bounded work per datagram and
per poll. ``poll`` never blocks and never raises on input: a piece of a datagram that fails to
parse, or a message whose handling fails, is counted in :attr:`MavlinkEndpoint.errors` and
skipped.

Clocks: the ground-station heartbeat age (COM_DL_LOSS_T), the offboard stream (COM_OF_LOSS_T),
the mission protocol's retries, command de-duplication and the parameter save interval all run
on the monotonic wall clock (``now_wall_s``), because the clients live on it; the signing
timestamp on the Unix clock (``unix_s``). Everything the vehicle does runs on sim time.
"""
from __future__ import annotations

import errno
import logging
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from autopilot.commander import Severity
from autopilot.mavlink import telemetry as tm
from autopilot.mavlink.commands import CommandHandler
from autopilot.mavlink.framing import decode_datagram
from autopilot.mavlink.link import COMPONENT_ID, SYSTEM_ID, Link, bind_udp
from autopilot.mavlink.missions import ALL_TYPES, MISSION_TYPES
from autopilot.mavlink.params_proto import LIST_BURST, ParamProtocol, ftp_nak
from autopilot.mavlink.services import MissionService, OffboardService
from autopilot.mavlink.signing import SigningPolicy

log = logging.getLogger("mavrace.mavlink")

DEFAULT_LOCAL_PORTS = (14580, 18570)  # PX4 SITL's own ports for 14540 and 14550
MAX_DATAGRAMS_PER_POLL = 200  # per link; with the byte and time budgets it bounds a poll
MAX_BYTES_PER_POLL = 256 * 1024
RECEIVE_BUDGET_S = 0.002  # per poll, all links: a flood delays the links, never the control
REFUSAL_TEXT_PERIOD_S = 1.0
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF  # "1.15.0 release", PX4 style

CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mav.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
                | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2)

_BUILTIN_MESSAGES = ("HEARTBEAT", "SETUP_SIGNING", "COMMAND_LONG", "COMMAND_INT",
                     "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "PING", "TIMESYNC",
                     "FILE_TRANSFER_PROTOCOL")
_MISSION_REQUESTS = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_CLEAR_ALL",
                     "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST")


class MavlinkEndpoint:
    def __init__(self, autopilot, host: str = "127.0.0.1", ports=(14540, 14550),
                 local_ports=DEFAULT_LOCAL_PORTS, params_file: Path | None = None,
                 signing_key_file: Path | None = None):
        self.ap = autopilot
        self.params = ParamProtocol(autopilot.params, params_file)
        self.commands = CommandHandler(autopilot)
        # Raises SigningKeyError for an unreadable key file (before any socket is opened).
        self.signing = SigningPolicy(autopilot.params, signing_key_file)
        self.decoder = mav.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.decoder.signing = self.signing.state
        self.links: list[Link] = []
        names = ("api", "gcs")
        for i, port in enumerate(ports):
            lp = local_ports[i] if i < len(local_ports) else 0
            link = Link(names[i] if i < 2 else f"link{i}", bind_udp(lp), (host, int(port)))
            link.encoder.signing = self.signing.state  # one timestamp counter for all links
            self.links.append(link)
        self.errors = 0
        self.received = 0
        self.ignored = 0  # good frames of messages nobody here handles
        self.texts_dropped = 0
        self.budget_hits = 0  # polls that stopped receiving at RECEIVE_BUDGET_S
        self.last_gcs_heartbeat_s: float | None = None
        self.gps = None  # the latest GpsMeasurement (note_gps)
        self._handlers: dict[str, object] = {}
        self._extra_caps = 0
        self._text_id = 0
        self._home_sent = None
        self._reached_count = 0
        self._closed = False
        self._last_refusal_text_s: float | None = None
        self._pollers: list = []  # fn(now_wall_s) -> [(link or None, msg)]
        self.current_link: Link | None = None  # the link of the message being handled
        self.current_addr = None  # and the address it came from
        self.missions: MissionService | None = None
        self.offboard: OffboardService | None = None
        self._wanted: frozenset | None = None

    # ------------------------------------------------------------------ wiring
    def add_handler(self, msg_types, handler, capabilities: int = 0) -> None:
        """``handler(msg, now_wall_s) -> list of messages`` for each of ``msg_types``
        (pymavlink type names); replies go to the link the message came in on."""
        for t in msg_types:
            self._handlers[t] = handler
        self._extra_caps |= capabilities
        self._wanted = None

    def add_poller(self, fn) -> None:
        """``fn(now_wall_s) -> [(link or None, msg)]`` every :meth:`poll` (None: all links)."""
        self._pollers.append(fn)

    def enable_missions(self) -> MissionService:
        """Mission, fence and rally lists over MAVLink (claims MISSION_INT/FENCE/RALLY)."""
        if self.missions is None:
            self.missions = MissionService(self)
        return self.missions

    def enable_offboard(self) -> OffboardService:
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

    @property
    def wanted_ids(self) -> frozenset:
        """The message ids anything here handles; other frames are skipped undecoded."""
        if self._wanted is None:
            names = set(_BUILTIN_MESSAGES) | set(self._handlers)
            self._wanted = frozenset(i for i, cls in mav.mavlink_map.items()
                                     if cls.msgname in names)
        return self._wanted

    # ------------------------------------------------------------------ the loop
    def poll(self, now_wall_s: float, unix_s: float | None = None) -> None:
        """Receive, answer and send what is due. ``now_wall_s``: monotonic seconds;
        ``unix_s``: the Unix time for signing timestamps (None: read here)."""
        self.signing.tick(time.time() if unix_s is None else unix_s, now_wall_s)
        deadline = time.perf_counter() + RECEIVE_BUDGET_S
        for link in self.links:
            self._receive(link, now_wall_s, deadline)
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
        try:
            self.signing.save()
        except OSError as e:
            log.warning("cannot save the signing timestamp: %s", e)
        for link in self.links:
            link.sock.close()

    # ------------------------------------------------------------------ receive
    def _receive(self, link: Link, now_s: float, deadline: float) -> None:
        budget = MAX_BYTES_PER_POLL
        wanted = self.wanted_ids
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            if budget <= 0:
                return
            if time.perf_counter() > deadline:
                self.budget_hits += 1
                return  # the rest waits in the socket buffer for the next poll
            try:
                data, addr = link.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable surfacing as ECONNREFUSED
                continue
            budget -= len(data)
            msgs, rejected, ignored = decode_datagram(self.decoder, data, wanted)
            self.errors += rejected
            self.ignored += ignored
            if msgs:
                link.note_client(addr, now_s)
            for msg in msgs:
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
        self.current_addr = addr
        t = msg.get_type()
        if msg.get_srcSystem() == SYSTEM_ID and msg.get_srcComponent() == COMPONENT_ID:
            return  # our own echo
        if t == "SETUP_SIGNING":  # checks its own signature, answers every refusal
            if self._for_us(msg):
                self._setup_signing(link, msg, now_s)
            return
        if not self.signing.accepts(msg):
            self.signing.rejected += 1
            self._refuse_unsigned(link, msg, now_s)
            return
        if t == "HEARTBEAT":
            if msg.type == mav.MAV_TYPE_GCS:  # PX4 counts ground stations only
                self.last_gcs_heartbeat_s = now_s
            return
        if t in self._handlers:
            self.current_link = link
            try:
                outs = self._handlers[t](msg, now_s) or []
            finally:
                self.current_link = None
            for out in outs:
                self._reply(link, out, now_s)
            return
        if not self._for_us(msg) and t not in ("TIMESYNC",):
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(link, msg, now_s)
        elif t == "PARAM_REQUEST_LIST":
            link.param_queue = list(range(self.params.count))
        elif t == "PARAM_REQUEST_READ":
            for out in self.params.read(msg):
                self._reply(link, out, now_s)
        elif t == "PARAM_SET":
            outs, texts = self.params.set(msg)
            for out in outs:  # a changed value goes to every client (PX4), a refusal back
                if texts:
                    self._reply(link, out, now_s)
                else:
                    self._send(link, out, now_s)
            for sev, text in texts:
                self._reply_text(link, sev, text, now_s)
        elif t == "PING":
            if msg.target_system == 0:  # a request; a reply to our own ping is addressed
                self._reply(link, mav.MAVLink_ping_message(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()), now_s)
        elif t == "TIMESYNC":
            if msg.tc1 == 0:
                self._reply(link, mav.MAVLink_timesync_message(
                    time.monotonic_ns(), msg.ts1), now_s)
        elif t == "FILE_TRANSFER_PROTOCOL":
            self._ftp_nak(link, msg, now_s)

    # ------------------------------------------------------------------ signing
    def _setup_signing(self, link: Link, msg, now_s: float) -> None:
        armed = self.ap.status is not None and self.ap.status.armed
        ok, text = self.signing.setup(msg, armed, time.time())
        self._reply_text(link, Severity.NOTICE if ok else Severity.WARNING, text, now_s)

    def _refuse_unsigned(self, link: Link, msg, now_s: float) -> None:
        """Answer a request that lacks a good signature, so the client does not wait for a
        timeout: COMMAND_ACK DENIED, PARAM_ERROR PERMISSION_DENIED, MISSION_ACK DENIED (and a
        STATUSTEXT, at most once a second)."""
        t = msg.get_type()
        if not self._for_us(msg):
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        outs = []
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            outs.append(mav.MAVLink_command_ack_message(int(msg.command), mav.MAV_RESULT_DENIED,
                                                        0, 0, *src))
        elif t in ("PARAM_SET", "PARAM_REQUEST_READ"):
            outs.extend(self.params.refuse(msg, mav.MAV_PARAM_ERROR_PERMISSION_DENIED,
                                           with_value=t == "PARAM_SET"))
        elif t in _MISSION_REQUESTS:
            mtype = int(getattr(msg, "mission_type", 0))
            outs.append(mav.MAVLink_mission_ack_message(
                *src, mav.MAV_MISSION_DENIED,
                mtype if mtype in MISSION_TYPES or mtype == ALL_TYPES else 0))
        elif t == "MISSION_SET_CURRENT" and self.missions is not None:
            outs.append(self.missions.mission_current())
        for out in outs:
            self._reply(link, out, now_s)
        last = self._last_refusal_text_s
        if last is None or now_s - last >= REFUSAL_TEXT_PERIOD_S:
            self._last_refusal_text_s = now_s
            self._reply_text(link, Severity.WARNING,
                             f"Unsigned {t} rejected: MAVLink signing is on", now_s)

    # ------------------------------------------------------------------ commands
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
            self._reply_text(link, sev, text, now_s)
        ack = mav.MAVLink_command_ack_message(int(msg.command), out.result, 0, 0,
                                              msg.get_srcSystem(), msg.get_srcComponent())
        self._reply(link, ack, now_s)
        for m in out.send:
            self._reply(link, m, now_s)

    def _requested(self, link: Link, msg_id: int):
        """The messages REQUEST_MESSAGE(msg_id) sends; None: unknown, []: not yet."""
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self.autopilot_version()]
        if msg_id == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            m = tm.gps_raw_int(self.ap, self.gps)
            return [] if m is None else [m]
        if msg_id == mav.MAVLINK_MSG_ID_MISSION_CURRENT and self.missions is not None:
            return [self.missions.mission_current()]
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
        reply = ftp_nak(msg.payload)
        if reply is not None:
            self._reply(link, mav.MAVLink_file_transfer_protocol_message(
                0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)), now_s)

    # ------------------------------------------------------------------ send
    def _send(self, link: Link, msg, now_s: float, to=None) -> None:
        """Pack and send ``msg`` on ``link``: to ``to`` only, or to every destination."""
        if msg is None:
            return
        data = msg.pack(link.encoder)
        link.encoder.seq = (link.encoder.seq + 1) % 256
        for dest in ([to] if to is not None else link.destinations(now_s)):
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

    def _text(self, link: Link | None, severity, text: str, now_s: float, to=None) -> None:
        """A STATUSTEXT on ``link`` (an answer, rate-limited; to ``to`` only if given) or on
        every link (None)."""
        if link is not None and not link.text_allowed(now_s):
            self.texts_dropped += 1
            return
        self._text_id = (self._text_id % 65535) + 1
        for m in tm.statustexts(text, int(severity), self._text_id):
            if link is None:
                self._broadcast(m, now_s)
            else:
                self._send(link, m, now_s, to)

    def _reply(self, link: Link, msg, now_s: float) -> None:
        """An answer goes to the address the request came from only (a flood of requests
        is not multiplied by the number of clients)."""
        self._send(link, msg, now_s, self.current_addr)

    def _reply_text(self, link: Link, severity, text: str, now_s: float) -> None:
        self._text(link, severity, text, now_s, self.current_addr)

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
