"""One UDP link of the endpoint: its socket, its conventional destination, its clients.

As PX4 SITL, the vehicle sends from its own port to the link's destination (``host:14540`` or
``host:14550``, where ``udpin`` clients listen) and also to every address it has received a
valid frame from within :data:`CLIENT_TIMEOUT_S` (at most :data:`MAX_CLIENTS_PER_LINK`; the
oldest makes room for a new one). Time is passed in (wall-clock seconds).
"""
from __future__ import annotations

import logging
import socket

from pymavlink.dialects.v20 import common as mav

from autopilot.mavlink import telemetry as tm

log = logging.getLogger("mavrace.mavlink")

SYSTEM_ID = 1
COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
MAX_CLIENTS_PER_LINK = 8
CLIENT_TIMEOUT_S = 10.0
RECEIVE_BUFFER_BYTES = 2 * 1024 * 1024  # so a burst does not overflow between polls
REPLY_TEXTS_PER_S = 10.0  # STATUSTEXTs answering one link's requests (burst as many)


class Link:
    """One UDP link: our socket, the conventional destination, the clients heard from."""

    def __init__(self, name: str, sock: socket.socket, dest: tuple[str, int]):
        self.name = name
        self.sock = sock
        self.dest = dest
        self.clients: dict[tuple[str, int], float] = {}
        self.encoder = mav.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.schedule = tm.StreamSchedule()
        self.param_queue: list[int] = []
        self.sent = 0
        self._text_tokens = REPLY_TEXTS_PER_S
        self._text_t: float | None = None

    def text_allowed(self, now_s: float) -> bool:
        """Token bucket for the STATUSTEXTs that answer this link's requests, so a flood of
        refused requests cannot turn into a flood of texts."""
        if self._text_t is not None:
            self._text_tokens = min(REPLY_TEXTS_PER_S, self._text_tokens
                                    + (now_s - self._text_t) * REPLY_TEXTS_PER_S)
        self._text_t = now_s
        if self._text_tokens < 1.0:
            return False
        self._text_tokens -= 1.0
        return True

    def note_client(self, addr, now_s: float) -> None:
        """``addr`` sent a valid frame: it gets this link's traffic (the oldest client makes
        room for a new one)."""
        if addr not in self.clients and len(self.clients) >= MAX_CLIENTS_PER_LINK:
            oldest = min(self.clients, key=self.clients.get)
            del self.clients[oldest]
        self.clients[addr] = now_s

    def destinations(self, now_s: float) -> list[tuple[str, int]]:
        out = [self.dest]
        for addr, t in list(self.clients.items()):
            if now_s - t > CLIENT_TIMEOUT_S and addr != self.dest:
                del self.clients[addr]
            elif addr != self.dest:
                out.append(addr)
        return out


def bind_udp(port: int) -> socket.socket:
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
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
    except OSError:
        pass  # the kernel's default buffer then
    s.setblocking(False)
    return s
