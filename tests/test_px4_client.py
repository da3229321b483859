"""Acceptance: an independent client written only against PX4's simulator protocol.

The client here uses nothing from mavrace: pymavlink's generated MAVLink 2 dialect over a plain
TCP socket, and its own little controller on HIL_STATE_QUATERNION.
"""
from __future__ import annotations

import math
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from conftest import read_json_lines, sitl_process

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


class Px4ProtocolClient:
    def __init__(self, port: int):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.mav = mavlink.MAVLink(self, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.state = None
        self.sensor_times = []
        self.sensor_fields = []
        self.gps = []

    def write(self, data: bytes) -> None:  # pymavlink's file interface
        self.sock.sendall(data)

    def next_sensor(self):
        while True:
            data = self.sock.recv(65536)
            if not data:
                return None
            sensor = None
            for msg in self.mav.parse_buffer(data) or []:
                t = msg.get_type()
                if t == "HIL_SENSOR":
                    sensor = msg
                    self.sensor_times.append(msg.time_usec)
                    self.sensor_fields.append(msg.fields_updated)
                elif t == "HIL_STATE_QUATERNION":
                    self.state = msg
                elif t == "HIL_GPS":
                    self.gps.append(msg)
            if sensor is not None:
                return sensor

    def answer(self, sensor, motors, armed=True):
        controls = list(motors) + [0.0] * (16 - len(motors))
        self.mav.hil_actuator_controls_send(sensor.time_usec, controls, ARMED if armed else 0, 0)


def hover_motors(state, z0_alt_mm, target_alt_m, integ):
    """Client's own controller: altitude PID plus attitude PD, from HIL_STATE_QUATERNION."""
    w, x, y, z = state.attitude_quaternion
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1, min(1, 2 * (w * y - z * x))))
    alt = (state.alt - z0_alt_mm) / 1000.0
    vz_up = -state.vz / 100.0
    err = target_alt_m - alt
    integ[0] = max(-2, min(2, integ[0] + err * 0.004))
    collective = 0.40 + 0.08 * err - 0.06 * vz_up + 0.05 * integ[0]
    r_cmd = -0.05 * roll - 0.01 * state.rollspeed
    p_cmd = -0.05 * pitch - 0.01 * state.pitchspeed
    y_cmd = -0.02 * state.yawspeed
    m = [collective - r_cmd + p_cmd + y_cmd, collective + r_cmd - p_cmd + y_cmd,
         collective + r_cmd + p_cmd - y_cmd, collective - r_cmd - p_cmd - y_cmd]
    return [min(max(v, 0.0), 1.0) for v in m]


def test_independent_client_rests_then_holds_3m_hover():
    with sitl_process("--course", "circle8", "--duration", "40") as (proc, port):
        c = Px4ProtocolClient(port)
        z0 = None
        integ = [0.0]
        rest_alts, hover_alts = [], []
        while True:
            s = c.next_sensor()
            if s is None:
                break
            t = s.time_usec / 1e6
            st = c.state
            if st is None:
                c.answer(s, [0.0] * 4, armed=False)
                continue
            if z0 is None:
                z0 = st.alt
            if t < 5.0:  # motors off: the vehicle must rest on the ground
                rest_alts.append((st.alt - z0) / 1000.0)
                c.answer(s, [0.0] * 4)
                continue
            motors = hover_motors(st, z0, 3.0, integ)
            if t > 25.0:
                hover_alts.append((st.alt - z0) / 1000.0)
            c.answer(s, motors)
        assert proc.wait(timeout=20) == 0

    times = np.array(c.sensor_times, dtype=float) / 1e6
    # HIL_SENSOR at 250 Hz of sim time or more.
    rate = (len(times) - 1) / (times[-1] - times[0])
    assert rate >= 249.9, rate
    assert np.all(np.diff(times) > 0)
    # Motors off: still on the ground, no bounce, no sinking (alt is in mm).
    assert max(rest_alts) - min(rest_alts) <= 0.002
    # The client's own controller holds a 3 m hover.
    hover = np.array(hover_alts)
    assert abs(hover.mean() - 3.0) < 0.15, hover.mean()
    assert hover.std() < 0.1
    # GPS at 5-10 Hz with a 3D fix.
    gps_t = np.array([g.time_usec for g in c.gps]) / 1e6
    gps_rate = (len(gps_t) - 1) / (gps_t[-1] - gps_t[0])
    assert 5.0 <= gps_rate <= 10.5, gps_rate
    assert all(g.fix_type == 3 and g.satellites_visible >= 6 for g in c.gps)


def test_fields_updated_flags_follow_sensor_rates():
    with sitl_process("--duration", "4") as (proc, port):
        c = Px4ProtocolClient(port)
        while (s := c.next_sensor()) is not None:
            c.answer(s, [0.0] * 4)
    flags = np.array(c.sensor_fields[:-1], dtype=np.int64)
    imu = 0b111111
    assert np.all(flags & imu == imu)  # accel and gyro in every message
    mag = np.count_nonzero(flags & (0b111 << 6)) / len(flags)
    baro = np.count_nonzero(flags & (1 << 9)) / len(flags)
    assert mag == pytest.approx(100 / 250, abs=0.02)  # 100 Hz mag
    assert baro == pytest.approx(50 / 250, abs=0.02)  # 50 Hz baro


def test_reconnect_malformed_and_nan_do_not_crash(tmp_path):
    with sitl_process("--duration", "6", log_dir=tmp_path) as (proc, port):
        ref = socket.create_connection(("127.0.0.1", port + 80), timeout=10)
        c = Px4ProtocolClient(port)
        for _ in range(250):
            s = c.next_sensor()
            c.answer(s, [0.0] * 4)
        t_before = c.sensor_times[-1]
        c.sock.close()  # disconnect mid-run
        c = Px4ProtocolClient(port)
        s = c.next_sensor()
        assert s.time_usec >= t_before  # sim time did not jump or reset
        rng = np.random.default_rng(1)
        while s is not None:
            c.sock.sendall(rng.bytes(40))  # garbage between frames
            c.answer(s, [float("nan"), float("inf"), -3.0, 7.0])
            s = c.next_sensor()
        events = read_json_lines(ref, "result")
        assert proc.wait(timeout=20) == 0
    result = events[-1]
    assert result["link"]["garbage_bytes"] > 0
    assert result["link"]["clamped_commands"] > 0
    assert result["link"]["connections"] == 2
    assert (tmp_path / "result.json").exists()
