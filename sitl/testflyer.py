"""A built-in test flyer: the smallest PX4-protocol client that flies.

It is not the autopilot. It flies on HIL_STATE_QUATERNION (ground truth) with a textbook
cascade (position PD -> thrust vector -> attitude P -> rate P -> quad-X mix) so that the
simulator can be shown and tested on its own. The autopilot in ``autopilot/`` flies on noisy
sensors through its estimator and never reads ground truth.
"""
from __future__ import annotations

import math
import socket
from dataclasses import dataclass

import numpy as np

from missions.frames import GRAVITY_MPS2, quat_to_rotmat
from sitl.protocol import (HIL_ACTUATOR_CONTROLS, HIL_SENSOR, HIL_STATE_QUATERNION,
                           FastCodec, FrameParser, recv_spin)

MAV_MODE_FLAG_SAFETY_ARMED = 128


@dataclass
class FlyerState:
    time_us: int = 0
    position_ned_m: np.ndarray = None
    velocity_ned_mps: np.ndarray = None
    quat_wxyz: np.ndarray = None
    gyro_frd_radps: np.ndarray = None


class TestController:
    """Position hold and waypoint following on ground truth. Pure: dt is passed in."""
    __test__ = False  # not a pytest class

    def __init__(self, hover_throttle: float = 0.42, max_tilt_deg: float = 30.0,
                 max_speed_mps: float = 4.0):
        self.hover = hover_throttle
        self.max_tilt = math.radians(max_tilt_deg)
        self.max_speed = max_speed_mps
        self.z_int = 0.0

    def update(self, st: FlyerState, target_ned_m: np.ndarray, yaw_sp_rad: float,
               dt_s: float) -> list[float]:
        p, v = st.position_ned_m, st.velocity_ned_mps
        err = target_ned_m - p
        v_sp = 1.2 * err
        hs = math.hypot(v_sp[0], v_sp[1])
        if hs > self.max_speed:
            v_sp[:2] *= self.max_speed / hs
        v_sp[2] = max(-2.0, min(2.0, v_sp[2]))
        a_sp = 2.5 * (v_sp - v)
        self.z_int = max(-3.0, min(3.0, self.z_int + (v_sp[2] - v[2]) * dt_s))
        a_sp[2] += 1.0 * self.z_int
        # Thrust vector (NED, per unit mass) and its tilt limit.
        f = np.array([a_sp[0], a_sp[1], a_sp[2] - GRAVITY_MPS2])
        horiz = math.hypot(f[0], f[1])
        max_h = -f[2] * math.tan(self.max_tilt)
        if horiz > max_h > 0:
            f[:2] *= max_h / horiz
        z_b_des = -f / np.linalg.norm(f)
        r = quat_to_rotmat(st.quat_wxyz)
        # Collective: project the needed thrust on the current body z axis.
        thrust_per_g = float(-f @ r[:, 2]) / GRAVITY_MPS2
        collective = self.hover * math.sqrt(max(thrust_per_g, 0.0))
        # Attitude error from the desired body z axis and yaw.
        x_c = np.array([math.cos(yaw_sp_rad), math.sin(yaw_sp_rad), 0.0])
        y_b = np.cross(z_b_des, x_c)
        y_b /= np.linalg.norm(y_b)
        x_b = np.cross(y_b, z_b_des)
        r_des = np.column_stack([x_b, y_b, z_b_des])
        e_r = 0.5 * _vee(r_des.T @ r - r.T @ r_des)
        rates_sp = -np.array([6.0, 6.0, 3.0]) * e_r
        rate_err = rates_sp - st.gyro_frd_radps
        u = np.array([0.04, 0.04, 0.06]) * rate_err
        return mix_quad_x(collective, u[0], u[1], u[2])


def _vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def mix_quad_x(collective: float, roll: float, pitch: float, yaw: float) -> list[float]:
    """PX4 quad-X: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.
    Positive roll = right wing down, pitch = nose up, yaw = clockwise seen from above."""
    m = [collective - roll + pitch + yaw,
         collective + roll - pitch + yaw,
         collective + roll + pitch - yaw,
         collective - roll - pitch - yaw]
    return [min(max(x, 0.0), 1.0) for x in m]


class TestFlyerClient:
    """Connects to a SITL's simulator port and answers every HIL_SENSOR in lockstep."""
    __test__ = False  # not a pytest class

    def __init__(self, host: str, port: int, origin: tuple[float, float, float] | None = None,
                 timeout_s: float = 10.0):
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.codec = FastCodec(1, 1)
        self.parser = FrameParser([HIL_SENSOR, HIL_STATE_QUATERNION])
        self.st = FlyerState(position_ned_m=np.zeros(3), velocity_ned_mps=np.zeros(3),
                             quat_wxyz=np.array([1.0, 0, 0, 0]), gyro_frd_radps=np.zeros(3))
        self.origin = origin  # (lat_deg, lon_deg, alt_m) of the map's NED origin
        self.have_state = False

    def wait_sensor(self) -> bool:
        """Read until the next HIL_SENSOR; False when the SITL closed the link."""
        while True:
            data = recv_spin(self.sock)
            if not data:
                return False
            got = False
            for spec, _s, _c, v in self.parser.feed(data):
                if spec is HIL_SENSOR:
                    self.st.time_us = v[0]
                    self.st.gyro_frd_radps = np.array(v[4:7])
                    got = True
                elif spec is HIL_STATE_QUATERNION:
                    self._on_state(v)
            if got:
                return True

    def _on_state(self, v) -> None:
        from missions.frames import geodetic_to_ned
        q = np.array(v[1:5])
        lat, lon, alt = v[8] / 1e7, v[9] / 1e7, v[10] / 1000.0
        if self.origin is None:
            self.origin = (lat, lon, alt)  # the flyer's own frame: where it woke up
        self.st.position_ned_m = geodetic_to_ned(lat, lon, alt, *self.origin)
        self.st.velocity_ned_mps = np.array(v[11:14], dtype=float) / 100.0
        self.st.quat_wxyz = q
        self.have_state = True

    def send_motors(self, motors: list[float], armed: bool = True) -> None:
        controls = list(motors) + [0.0] * (16 - len(motors))
        mode = MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        self.sock.sendall(self.codec.encode(HIL_ACTUATOR_CONTROLS,
                                            (self.st.time_us, 0, *controls, mode)))

    def close(self) -> None:
        self.sock.close()
