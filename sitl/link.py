"""Simulator-side MAVLink encoding: a :class:`sitl.sim.StepOutput` becomes PX4 HIL messages.

Sent on every IMU period: HIL_SENSOR (``fields_updated`` says which of accel, gyro, mag, baro
are fresh). When due: HIL_GPS, HIL_STATE_QUATERNION (ground truth, only for comparing
estimates), BATTERY_STATUS (the power module; PX4's HIL has no battery field) and a 1 Hz
HEARTBEAT. Received: HIL_ACTUATOR_CONTROLS, whose ``controls[0..3]`` are the four motors in
[0, 1] (PX4 quad-X order) and whose ``mode`` must carry MAV_MODE_FLAG_SAFETY_ARMED for the motors
to turn, as PX4 sets it when armed.
"""
from __future__ import annotations

import math

from missions.course import GeoOrigin
from missions.frames import ned_to_geodetic
from sitl.protocol import (BATTERY_STATUS, HEARTBEAT, HIL_GPS, HIL_SENSOR,
                           HIL_STATE_QUATERNION, SENSOR_ACCEL, SENSOR_BARO, SENSOR_GYRO,
                           SENSOR_MAG, FastCodec)
from sitl.physics import floats
from sitl.sim import StepOutput

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
SIM_SYSID, SIM_COMPID = 1, 51  # PX4's simulator uses component 51 (MAV_COMP_ID_SIMULATOR... )


_ACCEL_GYRO = SENSOR_ACCEL | SENSOR_GYRO  # fresh in every HIL_SENSOR


class HilEncoder:
    def __init__(self, origin: GeoOrigin):
        self.origin = origin
        self.codec = FastCodec(SIM_SYSID, SIM_COMPID)
        self._last_mag = (0.0, 0.0, 0.0)
        self._last_baro = (1013.25, 0.0, 15.0)
        self._next_heartbeat_us = 0

    def encode(self, out: StepOutput) -> bytes:
        """The output's messages as MAVLink 2 frames, in the order they are sent."""
        enc = self.codec.encode
        return b"".join([enc(spec, values) for spec, values in self.messages(out)])

    def messages(self, out: StepOutput) -> list[tuple]:
        """The output's messages as ``(spec, wire-order values)``, in sending order."""
        msgs = []
        t = out.time_us
        if t >= self._next_heartbeat_us:
            msgs.append((HEARTBEAT, (0, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_INVALID, 0,
                                     MAV_STATE_ACTIVE, 3)))
            self._next_heartbeat_us = t + 1_000_000
        s = out.sensors
        gps = s.get("gps")
        if gps:
            for g in gps:
                msgs.append((HIL_GPS, self._gps(g)))
        fields = 0
        mags = s.get("mag")
        if mags:
            self._last_mag = floats(mags[-1].field_frd_gauss)
            fields |= SENSOR_MAG
        baros = s.get("baro")
        if baros:
            b = baros[-1]
            self._last_baro = (b.pressure_hpa, b.pressure_alt_m, b.temperature_degc)
            fields |= SENSOR_BARO
        p, palt, temp = self._last_baro
        for imu in s.get("imu", ()):
            # The sample's float tuples: no float() per numpy element.
            msgs.append((HIL_SENSOR, (
                imu.time_us, *imu._accel_frd_mps2, *imu._gyro_frd_radps,
                *self._last_mag, p, 0.0, palt, temp, fields | _ACCEL_GYRO, 0)))
            fields = 0
        if out.send_state:
            msgs.append((HIL_STATE_QUATERNION, self._state_values(out)))
        bats = s.get("battery")
        if bats:
            for bat in bats:
                msgs.append((BATTERY_STATUS, self._battery(bat)))
        return msgs

    def _gps(self, g) -> tuple:
        lat, lon, alt = ned_to_geodetic(g.position_ned_m, self.origin.lat_deg,
                                        self.origin.lon_deg, self.origin.alt_m)
        vn, ve, vd = floats(g.velocity_ned_mps)
        cog = (math.degrees(math.atan2(ve, vn)) % 360.0) * 100.0
        return (
            g.time_us, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            int(g.eph_m * 100), int(g.epv_m * 100), int(min(math.hypot(vn, ve) * 100, 65534)),
            _i16(vn * 100), _i16(ve * 100), _i16(vd * 100), int(cog) % 36000, g.fix_type,
            g.satellites, 0, 0)

    def _battery(self, bat) -> tuple:
        mv = int(max(0.0, min(bat.voltage_v, 65.0)) * 1000)
        cells = [min(mv // bat.cell_count, 65534)] * bat.cell_count + \
            [65535] * (10 - bat.cell_count)
        return (int(bat.consumed_mah), -1, 2000, *cells, int(bat.current_a * 100), 0, 1, 3,
                int(bat.remaining_frac * 100), 0, 0, *([0] * 4), 0, 0)

    def _state_values(self, out: StepOutput) -> tuple:
        st = out.state
        lat, lon, alt = ned_to_geodetic(st._position_ned_m, self.origin.lat_deg,
                                        self.origin.lon_deg, self.origin.alt_m)
        v = st.velocity_ned_mps
        spd = math.sqrt(float(v @ v)) * 100  # numpy's dot (BLAS rounding), as always
        vn, ve, vd = st._velocity_ned_mps
        an, ae, ad = st._specific_force_frd_mps2
        return (
            st.time_us, *st._quat_wxyz, *st._rates_frd_radps,
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            _i16(vn * 100), _i16(ve * 100), _i16(vd * 100), int(min(spd, 65535)),
            int(min(spd, 65535)), _i16(an / 9.80665 * 1000), _i16(ae / 9.80665 * 1000),
            _i16(ad / 9.80665 * 1000))


def _i16(x: float) -> int:
    r = round(x)  # an int; NaN and Inf raise, as they always did
    return r if -32768 <= r <= 32767 else (32767 if r > 0 else -32768)
