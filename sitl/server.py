"""The SITL process: PX4's simulator protocol on TCP, in lockstep, plus camera and referee feeds.

Ports for instance N (``--port`` moves the first):

=====================  ============  ==================================================
simulator link         TCP 4560+N    MAVLink 2, PX4 HIL messages, one flyer at a time
camera frames          TCP 4600+N    binary frames (see :mod:`sitl.camera`), one reader
referee events         TCP 4640+N    JSON lines to every connected listener
=====================  ============  ==================================================

Lockstep: the world advances only when the flyer answers an HIL_SENSOR with an
HIL_ACTUATOR_CONTROLS, so the loop runs as fast as both sides allow (``speed = 0``). With
``speed = K`` the loop is paced so that sim time runs K times wall-clock. While no flyer is
connected, sim time stands still; a flyer may disconnect and reconnect at any time.

Only the physics and the sensors stand between an actuator message and the next HIL_SENSOR:
the referee judges that output after it is sent, while the flyer works on it (the referee only
reads the state). Camera frames stamped ``t`` are rendered and written just after the
HIL_SENSOR stamped ``t`` and its judging, before the SITL reads the answer. A camera reader
first receives one JSON line describing the streams (kinds, rates, sizes, field of view and
mount); only while a reader is connected are frames rendered, and only those of the chosen
streams (both until a choice). The flyer chooses in band: a NAMED_VALUE_INT ``CAM_STRM``
(mask: 1 rgb, 2 depth) before its actuator message applies from the next output on, the same
in every run. Another reader may send a JSON line ``{"streams": ["rgb"]}`` on the camera
socket instead (read after each actuator message, not ordered with the lockstep).
"""
from __future__ import annotations

import json
import logging
import os
import selectors
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from sitl.link import MAV_MODE_FLAG_SAFETY_ARMED, HilEncoder
from sitl.protocol import (CAMERA_STREAM_BITS, CAMERA_STREAMS_NAME, HEARTBEAT,
                           HIL_ACTUATOR_CONTROLS, NAMED_VALUE_INT, FrameParser, recv_spin)
from sitl.sim import Simulation

log = logging.getLogger("mavrace.sitl")

SIM_PORT_BASE, CAMERA_PORT_BASE, REFEREE_PORT_BASE = 4560, 4600, 4640


@dataclass(frozen=True)
class ServerConfig:
    host: str = "127.0.0.1"
    sim_port: int = SIM_PORT_BASE
    camera_port: int = CAMERA_PORT_BASE
    referee_port: int = REFEREE_PORT_BASE
    speed: float = 0.0  # 0 = lockstep as fast as possible; K = K times real time
    duration_s: float | None = None  # stop after this much sim time
    exit_on_finish: bool = False
    log_dir: Path | None = None
    truth_hz: float = 50.0  # ground-truth log rate


def _listen(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind((host, port))
    s.listen(4)
    s.setblocking(False)
    return s


class SitlServer:
    def __init__(self, sim: Simulation, cfg: ServerConfig):
        self.sim, self.cfg = sim, cfg
        self.encoder = HilEncoder(sim.course.origin)
        self.parser = FrameParser([HIL_ACTUATOR_CONTROLS, HEARTBEAT, NAMED_VALUE_INT])
        self.sel = selectors.DefaultSelector()
        self.sim_sock = _listen(cfg.host, cfg.sim_port)
        self.cam_sock = _listen(cfg.host, cfg.camera_port)
        self.ref_sock = _listen(cfg.host, cfg.referee_port)
        for s in (self.sim_sock, self.cam_sock, self.ref_sock):
            self.sel.register(s, selectors.EVENT_READ)
        self.flyer: socket.socket | None = None
        self.camera: socket.socket | None = None
        self.camera_streams: frozenset[str] = frozenset(("rgb", "depth"))
        self._camera_buf = b""
        self.listeners: list[socket.socket] = []
        self.stop_requested = False
        self.exchanges = 0
        self.reconnects = 0
        self._pending_out = None  # the StepOutput whose HIL_SENSOR awaits an answer
        self._truth_file = self._events_file = None
        self._next_truth_us = 0
        self._reported = (0, 0, 0)
        self._next_report_us = 0
        if cfg.log_dir is not None:
            cfg.log_dir.mkdir(parents=True, exist_ok=True)
            self._truth_file = open(cfg.log_dir / "truth.csv", "w", buffering=1 << 16)
            self._truth_file.write("time_s,north_m,east_m,down_m,vn_mps,ve_mps,vd_mps,"
                                   "qw,qx,qy,qz,p_radps,q_radps,r_radps,m1,m2,m3,m4\n")
            self._events_file = open(cfg.log_dir / "events.jsonl", "w", buffering=1)

    # ------------------------------------------------------------------ sockets
    def _accept(self, lsock: socket.socket) -> None:
        conn, _ = lsock.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if lsock is self.sim_sock:
            if self.flyer is not None:
                log.warning("a second flyer connected; dropping the first")
                self._drop_flyer()
            conn.setblocking(True)
            self.flyer = conn
            self.parser.buf.clear()
            self.reconnects += 1
            log.info("flyer connected")
            if self.camera is not None:  # a reader that chose its streams before the flyer
                self._read_camera_requests()
            out = self._pending_out or self.sim.first_output()
            self._send_sensor(out)
            self._send_frames(out)
        elif lsock is self.cam_sock:
            if self.camera is not None:
                self.camera.close()
            conn.setblocking(True)
            self.camera = conn
            self.camera_streams = frozenset(("rgb", "depth"))
            self._camera_buf = b""
            streams = []
            for kind, hz, enc in (("rgb", self.sim.config.rgb_hz, "bgr8"),
                                  ("depth", self.sim.config.depth_hz, "float32_m")):
                m = self.sim.camera_model(kind)
                streams.append({"kind": kind, "rate_hz": hz, "width_px": m.width_px,
                                "height_px": m.height_px, "encoding": enc,
                                "hfov_deg": m.hfov_deg,
                                "mount_pos_frd_m": list(m.mount_pos_frd_m),
                                "mount_pitch_deg": m.mount_pitch_deg,
                                "max_range_m": m.max_range_m})
            self._safe_send(conn, (json.dumps({"streams": streams}) + "\n").encode())
        else:
            conn.setblocking(False)
            self.listeners.append(conn)
            self._send_json(conn, {"event": "hello", "course": self.sim.course.name,
                                   "time_s": self.sim.time_us / 1e6,
                                   "gates_total": len(self.sim.course.gates) * self.sim.course.laps})

    def _drop_flyer(self) -> None:
        if self.flyer is not None:
            try:
                self.flyer.close()
            except OSError:
                pass
        self.flyer = None

    @staticmethod
    def _safe_send(conn: socket.socket, data: bytes) -> bool:
        try:
            conn.sendall(data)
            return True
        except OSError:
            return False

    def _send_json(self, conn: socket.socket, obj: dict) -> bool:
        try:
            conn.send((json.dumps(obj) + "\n").encode())
            return True
        except (BlockingIOError, OSError):
            return False

    def _broadcast(self, obj: dict) -> None:
        if self._events_file is not None:
            self._events_file.write(json.dumps(obj) + "\n")
        self.listeners = [c for c in self.listeners if self._send_json(c, obj)]

    def _poll_accepts(self, timeout: float | None) -> None:
        for key, _ in self.sel.select(timeout):
            self._accept(key.fileobj)

    # ------------------------------------------------------------------ lockstep
    def _read_camera_requests(self) -> None:
        """The camera reader may choose its streams with a JSON line ``{"streams": [...]}``
        (any subset of ``rgb``, ``depth``; all until it does). Read after each actuator
        message, so a request sent before the flyer's answer applies from the next frame on
        (the same frame in every run)."""
        try:
            data = self.camera.recv(4096, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self.camera.close()
            self.camera = None
            return
        self._camera_buf += data
        while b"\n" in self._camera_buf:
            line, self._camera_buf = self._camera_buf.split(b"\n", 1)
            try:
                req = json.loads(line)
                kinds = frozenset(req["streams"])
                if not kinds <= {"rgb", "depth"}:
                    raise ValueError(f"unknown stream in {sorted(kinds)}")
            except (ValueError, KeyError, TypeError) as e:
                log.warning("camera reader: bad stream request %r: %s", line[:80], e)
                continue
            self.camera_streams = kinds

    def _send_sensor(self, out) -> None:
        """The output's sensor messages (HIL_SENSOR and those due with it)."""
        self._pending_out = out
        if self.flyer is not None and not self._safe_send(self.flyer, self.encoder.encode(out)):
            log.info("flyer disconnected")
            self._drop_flyer()

    def _send_frames(self, out) -> None:
        """The output's camera frames, after its HIL_SENSOR: the flyer works on the cycle
        while they render (its camera link knows which frames each HIL_SENSOR has)."""
        if self.camera is not None:
            frames = []
            if out.rgb_due and "rgb" in self.camera_streams:
                frames.append(self.sim.render("rgb"))
            if out.depth_due and "depth" in self.camera_streams:
                frames.append(self.sim.render("depth"))
            if frames:
                from sitl.camera import encode_frame
                if not self._safe_send(self.camera, b"".join(encode_frame(f) for f in frames)):
                    self.camera.close()
                    self.camera = None

    def _await_actuators(self) -> list[float] | None:
        """Block until the flyer answers; None if it went away."""
        while self.flyer is not None:
            data = recv_spin(self.flyer)
            if not data:
                log.info("flyer disconnected")
                self._drop_flyer()
                return None
            cmd = None
            for spec, _sys, _comp, values in self.parser.feed(data):
                if spec is NAMED_VALUE_INT and values[2].rstrip(b"\x00") == CAMERA_STREAMS_NAME:
                    self.camera_streams = frozenset(k for k, bit in CAMERA_STREAM_BITS.items()
                                                    if values[1] & bit)
                elif spec is HIL_ACTUATOR_CONTROLS:
                    controls, mode = values[2:18], values[18]
                    armed = bool(mode & MAV_MODE_FLAG_SAFETY_ARMED)
                    cmd = list(controls[:4]) if armed else [0.0, 0.0, 0.0, 0.0]
            if cmd is not None:
                return cmd
        return None

    def run(self) -> dict:
        """Serve until the duration ends, the race finishes (if asked) or stop() is called."""
        wall0, sim0 = time.monotonic(), self.sim.time_us
        self._broadcast({"event": "start", "course": self.sim.course.name, "time_s": 0.0})
        finished = False
        while not self.stop_requested:
            if self.flyer is None:
                self._poll_accepts(0.2)
                continue
            self._poll_accepts(0)
            cmd = self._await_actuators()
            if cmd is None:
                continue
            out = self.sim.advance_unjudged(cmd)
            self.exchanges += 1
            if self.cfg.speed > 0:
                ahead = (self.sim.time_us - sim0) / 1e6 / self.cfg.speed - (time.monotonic()
                                                                           - wall0)
                if ahead > 0:
                    time.sleep(ahead)
            last = self.cfg.duration_s is not None and \
                self.sim.time_us >= self.cfg.duration_s * 1e6
            if not last:  # the HIL_SENSOR first: the flyer works on it meanwhile
                self._send_sensor(out)
            for ev in self.sim.judge(out):
                d = ev.to_json_dict()
                self._broadcast(d)
                if d.get("event") == "finished":
                    finished = True
            self._report_bad_input()
            self._log_truth(out)
            if self.camera is not None:
                self._read_camera_requests()
            if not last:
                self._send_frames(out)
            if last or (finished and self.cfg.exit_on_finish):
                break
        return self.finish()

    def _report_bad_input(self) -> None:
        """Log clamped actuator values and dropped frames, at most once per sim second."""
        if self.sim.time_us < self._next_report_us:
            return
        c = self.parser.counters
        now = (self.sim.clamped_commands, c.bad_crc, c.garbage_bytes)
        if now != self._reported:
            d = [a - b for a, b in zip(now, self._reported)]
            log.warning("t=%.1f s: %d actuator values clamped (NaN, Inf or outside [0, 1]), "
                        "%d frames with a bad CRC and %d junk bytes dropped", self.sim.time_us
                        / 1e6, *d)
            self._reported = now
            self._next_report_us = self.sim.time_us + 1_000_000

    def _log_truth(self, out) -> None:
        if self._truth_file is None or out.time_us < self._next_truth_us:
            return
        self._next_truth_us = out.time_us + int(1e6 / self.cfg.truth_hz)
        st = out.state
        vals = [st.time_us / 1e6, *st.position_ned_m, *st.velocity_ned_mps, *st.quat_wxyz,
                *st.rates_frd_radps, *self.sim.vehicle._cmd]
        self._truth_file.write(",".join(f"{v:.6g}" for v in vals) + "\n")

    def finish(self) -> dict:
        result = self.sim.referee.result().to_json_dict()
        result["sim_time_s"] = self.sim.time_us / 1e6
        result["link"] = {"exchanges": self.exchanges, "connections": self.reconnects,
                          "bad_crc": self.parser.counters.bad_crc,
                          "garbage_bytes": self.parser.counters.garbage_bytes,
                          "unknown_id": self.parser.counters.unknown_id,
                          "clamped_commands": self.sim.clamped_commands}
        self._broadcast({"event": "result", **result})
        if self.cfg.log_dir is not None:
            path = self.cfg.log_dir / "result.json"
            tmp = path.with_suffix(".json.tmp")
            tmp.write_text(json.dumps(result, indent=2))
            os.replace(tmp, path)
        self.close()
        return result

    def close(self) -> None:
        for c in [self.flyer, self.camera, *self.listeners, self.sim_sock, self.cam_sock,
                  self.ref_sock]:
            if c is not None:
                try:
                    c.close()
                except OSError:
                    pass
        self.flyer = self.camera = None
        self.listeners = []
        for f in (self._truth_file, self._events_file):
            if f is not None:
                f.close()
        self._truth_file = self._events_file = None
