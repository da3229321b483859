"""The autopilot's side of PX4's simulator protocol.

:class:`HilDecoder` is pure: bytes from the simulator in, measurements out
(:mod:`autopilot.messages`), and HIL_ACTUATOR_CONTROLS bytes back. :class:`TcpSimLink` carries
it over TCP to a SITL (or to PX4-compatible tooling); the in-process runner feeds the same
decoder the same messages already unpacked (:meth:`HilDecoder.feed_messages`, values through
:func:`sitl.protocol.roundtrip`), so both paths see identical, identically quantized inputs.

HIL_STATE_QUATERNION is decoded into :class:`TruthSample` for the flight log only; it never
feeds the estimator or the controllers.
"""
from __future__ import annotations

import math
import socket
from dataclasses import dataclass

import numpy as np

from autopilot.messages import (BaroMeasurement, BatteryMeasurement, GpsMeasurement,
                                ImuMeasurement, MagMeasurement)
from sitl.protocol import (BATTERY_STATUS, CAMERA_STREAM_BITS, CAMERA_STREAMS_NAME, HEARTBEAT,
                           HIL_ACTUATOR_CONTROLS, HIL_GPS, HIL_SENSOR, HIL_STATE_QUATERNION,
                           NAMED_VALUE_INT, SENSOR_BARO, SENSOR_MAG, FastCodec, FrameParser,
                           recv_spin)

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1


class SimLinkError(ConnectionError):
    """The simulator cannot be reached or went away."""


@dataclass(frozen=True)
class TruthSample:
    """Simulator ground truth, for logging and comparing estimates only."""
    time_us: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    velocity_ned_mps: np.ndarray
    quat_wxyz: np.ndarray


@dataclass(frozen=True)
class SensorCycle:
    """Everything that arrived up to and including one HIL_SENSOR: one lockstep cycle."""
    time_us: int
    imu: ImuMeasurement
    mag: MagMeasurement | None
    baro: BaroMeasurement | None
    gps: tuple[GpsMeasurement, ...]
    battery: BatteryMeasurement | None
    truth: TruthSample | None


class HilDecoder:
    def __init__(self, sysid: int = 1, compid: int = 1):
        self.parser = FrameParser([HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION, BATTERY_STATUS,
                                   HEARTBEAT])
        self.codec = FastCodec(sysid, compid)
        self._gps: list[GpsMeasurement] = []
        self._battery: BatteryMeasurement | None = None
        self._truth: TruthSample | None = None

    def feed(self, data: bytes) -> list[SensorCycle]:
        """Bytes off the link in; the lockstep cycles they complete out."""
        return self.feed_messages([(spec, v) for spec, _sys, _comp, v in self.parser.feed(data)])

    def feed_messages(self, messages) -> list[SensorCycle]:
        """The same for messages already decoded: ``(spec, wire-order values)`` pairs (what
        :func:`sitl.protocol.roundtrip` gives the in-process runner)."""
        cycles = []
        for spec, v in messages:
            if spec is HIL_SENSOR:
                cycles.append(self._cycle(v))
            elif spec is HIL_GPS:
                # wire order: time lat lon alt eph epv vel vn ve vd cog fix sats id yaw
                self._gps.append(GpsMeasurement(
                    v[0], v[1] * 1e-7, v[2] * 1e-7, v[3] * 1e-3,
                    np.array([v[7], v[8], v[9]], dtype=float) * 0.01, v[11], v[12],
                    v[4] * 0.01 if v[4] != 65535 else math.inf,
                    v[5] * 0.01 if v[5] != 65535 else math.inf))
            elif spec is BATTERY_STATUS:
                cells = [c for c in v[3:13] if c != 65535]
                volts = sum(cells) / 1000.0 if cells else math.nan
                self._battery = BatteryMeasurement(
                    0, volts, v[13] * 0.01 if v[13] >= 0 else math.nan, float(v[0]),
                    v[17] / 100.0 if v[17] >= 0 else -1.0)
            elif spec is HIL_STATE_QUATERNION:
                self._truth = TruthSample(v[0], v[8] * 1e-7, v[9] * 1e-7, v[10] * 1e-3,
                                          np.array(v[11:14], dtype=float) * 0.01,
                                          np.array(v[1:5], dtype=float))
        return cycles

    def _cycle(self, v) -> SensorCycle:
        t = v[0]
        fields = v[14]
        imu = ImuMeasurement(t, np.array(v[1:4], dtype=float), np.array(v[4:7], dtype=float))
        mag = MagMeasurement(t, np.array(v[7:10], dtype=float)) if fields & SENSOR_MAG else None
        baro = BaroMeasurement(t, v[10], v[12], v[13]) if fields & SENSOR_BARO else None
        gps, self._gps = tuple(self._gps), []
        bat = self._battery
        if bat is not None:
            bat = BatteryMeasurement(t, bat.voltage_v, bat.current_a, bat.consumed_mah,
                                     bat.remaining_frac)
        self._battery = None
        truth, self._truth = self._truth, None
        return SensorCycle(t, imu, mag, baro, gps, bat, truth)

    def camera_request_bytes(self, time_us: int, kinds) -> bytes:
        """The flyer's camera stream choice, sent on this link before an actuator message so
        the SITL applies it from the next output on (see :mod:`autopilot.camlink`)."""
        mask = sum(CAMERA_STREAM_BITS[k] for k in kinds)
        return self.codec.encode(NAMED_VALUE_INT, ((time_us // 1000) & 0xFFFFFFFF, mask,
                                                   CAMERA_STREAMS_NAME))

    def actuator_bytes(self, time_us: int, motors, armed: bool) -> bytes:
        return self.codec.encode(HIL_ACTUATOR_CONTROLS,
                                 self.actuator_values(time_us, motors, armed))

    @staticmethod
    def actuator_values(time_us: int, motors, armed: bool) -> tuple:
        """HIL_ACTUATOR_CONTROLS in wire order: time, flags, 16 controls, mode."""
        controls = [float(m) for m in motors] + [0.0] * (16 - len(motors))
        mode = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        return (time_us, 0, *controls, mode)


class TcpSimLink:
    """TCP client to a SITL's simulator port (``tcp:HOST:PORT``)."""

    def __init__(self, host: str, port: int, connect_timeout_s: float = 10.0):
        self.address = f"tcp:{host}:{port}"
        try:
            self.sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as e:
            raise SimLinkError(f"cannot connect to the simulator at {self.address} "
                               f"({e.strerror or e})") from None
        self.sock.settimeout(None)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.decoder = HilDecoder()
        self._pending: list[SensorCycle] = []

    def next_cycle(self) -> SensorCycle | None:
        """Block until the next HIL_SENSOR; None when the simulator closed the link."""
        while not self._pending:
            data = recv_spin(self.sock)
            if not data:
                return None
            self._pending.extend(self.decoder.feed(data))
        return self._pending.pop(0)

    def send_camera_request(self, time_us: int, kinds) -> None:
        try:
            self.sock.sendall(self.decoder.camera_request_bytes(time_us, kinds))
        except OSError:
            pass

    def send_actuators(self, time_us: int, motors, armed: bool) -> None:
        try:
            self.sock.sendall(self.decoder.actuator_bytes(time_us, motors, armed))
        except OSError:
            pass  # next_cycle() reports the closed link

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


def parse_sim_address(text: str) -> tuple[str, int]:
    """``tcp:HOST:PORT`` (or ``HOST:PORT``) -> (host, port)."""
    parts = text.split(":")
    if parts[0] == "tcp":
        parts = parts[1:]
    if len(parts) != 2 or not parts[1].isdigit():
        raise ValueError(f"simulator address must look like tcp:HOST:PORT, got {text!r}")
    port = int(parts[1])
    if not 0 < port < 65536:
        raise ValueError(f"simulator port must be 1..65535, got {port}")
    return parts[0] or "127.0.0.1", port
