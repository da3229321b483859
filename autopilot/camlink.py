"""Client of the SITL's camera stream (TCP 4600+N, :mod:`sitl.server`).

The autopilot connects at start-up and reads the stream description (sizes, field of view,
mount: a :class:`sitl.camera.CameraModel` per stream). It then chooses the streams its
navigator looks at (none outside a race), whenever that changes, *in band on the simulator
link*: :meth:`CameraLink.request` gives the kinds to send with
:meth:`autopilot.simlink.TcpSimLink.send_camera_request` before the cycle's actuator
message, so the SITL applies the choice from the next output on, exactly as the in-process
runner does (:mod:`autopilot.runner`), whatever the load on the machine.

Frames travel on their own socket, and nothing orders them against the HIL_SENSOR of the
same time (the SITL sends the HIL_SENSOR first and renders the frame after it, while the
flyer works on the cycle). :meth:`CameraLink.frames_for` therefore knows from the SITL's
schedule (:func:`sitl.sim.periodic_due`, with the rates of the description) which frames of
the streams in force belong to each HIL_SENSOR, and drops frames of streams not in force (the
SITL renders every stream for a new reader until the flyer chooses). A due frame that has not
arrived yet is either waited for there, or (``wait=False``) handed out as a
:class:`sitl.camera.DeferredFrame` that waits only when its pixels are read: a navigator
that looks at the camera every few cycles then never waits for the SITL's renderer, and the
flight is the same.
"""
from __future__ import annotations

import json
import socket
import time

from sitl.camera import CameraFrame, CameraModel, DeferredFrame, FrameDecoder, FrameFormatError
from sitl.sim import periodic_due

RCVBUF_BYTES = 4 << 20  # a few RGB frames: the SITL never blocks on a full buffer
FRAME_TIMEOUT_S = 10.0  # a due frame that has not come by then: the stream is broken


class CameraLinkError(ConnectionError):
    """The camera stream could not be reached or sent something malformed."""


class CameraLink:
    def __init__(self, host: str, port: int, connect_timeout_s: float = 10.0):
        self.address = f"tcp:{host}:{port}"
        deadline = time.monotonic() + connect_timeout_s
        while True:
            try:
                sock = socket.create_connection((host, port), timeout=2.0)
                break
            except OSError as e:
                if time.monotonic() >= deadline:
                    raise CameraLinkError(f"camera stream {self.address}: {e}") from None
                time.sleep(0.1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        self.sock = sock
        self.models = self._read_hello(deadline)
        sock.setblocking(False)
        self.decoder = FrameDecoder()
        self.requested: tuple[str, ...] | None = None
        self._in_force: tuple[str, ...] = ()  # what the SITL renders for the next output
        self._pending: tuple[str, ...] | None = None
        self._next_due = {k: [0] for k in self.periods_us}
        self._received: list[CameraFrame] = []
        self._waiting: dict[tuple[str, int], DeferredFrame] = {}  # handed out, not yet come

    def _read_hello(self, deadline: float) -> dict[str, CameraModel]:
        buf = b""
        while b"\n" not in buf:
            self.sock.settimeout(max(deadline - time.monotonic(), 0.1))
            try:
                chunk = self.sock.recv(4096)
            except OSError as e:
                raise CameraLinkError(f"camera stream {self.address}: no description ({e})") \
                    from None
            if not chunk:
                raise CameraLinkError(f"camera stream {self.address}: closed before its "
                                      f"description")
            buf += chunk
        line, rest = buf.split(b"\n", 1)
        self._early = rest  # frames cannot come before a request, but keep anything
        try:
            streams = json.loads(line)["streams"]
            self.periods_us = {s["kind"]: int(round(1e6 / float(s["rate_hz"])))
                               for s in streams}
            return {s["kind"]: CameraModel(
                int(s["width_px"]), int(s["height_px"]), float(s.get("hfov_deg", 90.0)),
                tuple(float(x) for x in s.get("mount_pos_frd_m", (0.0, 0.0, 0.0))),
                float(s.get("mount_pitch_deg", 0.0)), float(s.get("max_range_m", 20.0)))
                for s in streams}
        except (ValueError, KeyError, TypeError) as e:
            raise CameraLinkError(f"camera stream {self.address}: bad description: {e}") \
                from None

    def request(self, kinds: tuple[str, ...]) -> tuple[str, ...] | None:
        """Choose these streams from the next output on. Returns the kinds to send on the
        simulator link now, or None when nothing changed."""
        kinds = tuple(k for k in kinds if k in self.models)
        if kinds == self.requested:
            return None
        self.requested = self._pending = kinds
        return kinds

    def frames_for(self, time_us: int, wait: bool = True) -> list:
        """The frames of the HIL_SENSOR stamped ``time_us`` and before (call once for every
        HIL_SENSOR, from the first), oldest first: those that have arrived, and any still
        due, waited for here or (``wait=False``) handed out as deferred frames."""
        if self._pending is not None:  # requested after the previous HIL_SENSOR: in force now
            self._in_force, self._pending = self._pending, None
        due, any_due = [], False
        for k, nxt in self._next_due.items():
            if periodic_due(time_us, nxt, 0, self.periods_us[k]):
                any_due = True
                if k in self._in_force:
                    due.append(k)
        if not any_due and not self._received:
            # The SITL writes frames only at times a stream is due, and every frame of an
            # earlier time was handed out then (or deferred: reading it reads the stream), so
            # nothing can be owed now: no read of the socket, most cycles of the lockstep.
            return []
        frames = self._sort(self._received + self.poll())
        self._received = []
        missing = [k for k in due if not any(f.kind == k and f.time_us == time_us
                                             for f in frames)]
        if wait:
            deadline = time.monotonic() + FRAME_TIMEOUT_S
            while missing:
                frames += self._sort(self._recv_blocking(deadline, f"frames {due}", time_us))
                missing = [k for k in due if not any(f.kind == k and f.time_us == time_us
                                                     for f in frames)]
        else:
            for k in missing:
                m, key = self.models[k], (k, time_us)
                p = self._waiting[key] = DeferredFrame(time_us, k, m.width_px, m.height_px,
                                                       lambda key=key: self._fetch(key))
                frames.append(p)
        self._received = [f for f in frames if f.time_us > time_us]
        return [f for f in frames if f.time_us <= time_us and f.kind in self._in_force]

    def _sort(self, frames: list) -> list:
        """Frames that a handed-out deferred frame waits for fill it and are not handed out
        again; the others are returned."""
        out = []
        for f in frames:
            p = self._waiting.pop((f.kind, f.time_us), None)
            if p is None:
                out.append(f)
            else:
                p.fill(f.data)
        return out

    def _recv_blocking(self, deadline: float, what: str, time_us: int) -> list[CameraFrame]:
        """Frames decoded from the next chunk, waiting up to ``deadline`` for it."""
        if time.monotonic() > deadline:
            raise CameraLinkError(f"camera stream {self.address}: {what} due at t={time_us} "
                                  f"us did not come")
        self.sock.setblocking(True)
        self.sock.settimeout(0.5)
        try:
            chunk = self.sock.recv(1 << 20)
        except TimeoutError:
            chunk = None
        finally:
            self.sock.setblocking(False)
        if chunk == b"":
            raise CameraLinkError(f"camera stream {self.address}: closed")
        return self._decode(chunk) if chunk else []

    def _fetch(self, key: tuple[str, int]):
        """Read the stream until the handed-out frame ``(kind, time_us)`` has come, and give
        its pixels (frames of later times are kept for :meth:`frames_for`)."""
        p = self._waiting[key]
        deadline = time.monotonic() + FRAME_TIMEOUT_S
        while not p.ready:
            self._received += self._sort(self._recv_blocking(
                deadline, f"the {key[0]} frame", key[1]))
        return p.data

    def _decode(self, chunk: bytes) -> list[CameraFrame]:
        try:
            return self.decoder.feed(chunk)
        except FrameFormatError as e:
            raise CameraLinkError(f"camera stream {self.address}: {e}") from None

    def poll(self) -> list[CameraFrame]:
        """The frames that have arrived, oldest first (never blocks)."""
        chunks = [self._early] if self._early else []
        self._early = b""
        while True:
            try:
                chunk = self.sock.recv(1 << 20)
            except (BlockingIOError, InterruptedError):
                break
            if not chunk:
                break
            chunks.append(chunk)
        return self._decode(b"".join(chunks)) if chunks else []

    def close(self) -> None:
        self.sock.close()

