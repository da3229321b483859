"""Telemetry: the autopilot's state as PX4-shaped MAVLink messages, and their schedule.

Pure: every builder takes the autopilot (or a value of it) and returns pymavlink message
objects; time stamps are the autopilot's own clock (sim time, ``time_boot_ms``). Only
:class:`StreamSchedule` deals in wall-clock seconds, and it is handed them.

Frames: LOCAL_POSITION_NED is the estimator's NED frame; GLOBAL_POSITION_INT and
HOME_POSITION go through :func:`missions.frames.ned_to_geodetic` with the estimator origin.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mav

from autopilot.commander import FlightMode
from missions.frames import ned_to_geodetic, quat_to_euler

# PX4 SITL-like default rates (Hz); SET_MESSAGE_INTERVAL changes them per link.
DEFAULT_RATES_HZ: dict[int, float] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 20.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}

SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mav.MAV_SYS_STATUS_SENSOR_GPS)
PREARM = mav.MAV_SYS_STATUS_PREARM_CHECK
UINT16_MAX = 65535
INT16_MAX = 32767


class StreamSchedule:
    """When each stream is next due, in wall-clock seconds. Interval None: stopped."""

    def __init__(self, rates_hz: dict[int, float] | None = None):
        rates = dict(DEFAULT_RATES_HZ if rates_hz is None else rates_hz)
        self._interval: dict[int, float | None] = {k: 1.0 / v for k, v in rates.items()}
        self._next: dict[int, float] = {}

    def set_interval_us(self, msg_id: int, interval_us: float) -> None:
        """SET_MESSAGE_INTERVAL: 0 back to the default, -1 stop, > 0 that interval."""
        if interval_us == 0:
            rate = DEFAULT_RATES_HZ.get(msg_id)
            self._interval[msg_id] = None if rate is None else 1.0 / rate
        elif interval_us < 0:
            self._interval[msg_id] = None
        else:
            self._interval[msg_id] = max(float(interval_us) * 1e-6, 0.002)
        self._next.pop(msg_id, None)

    def interval_us(self, msg_id: int) -> int:
        iv = self._interval.get(msg_id)
        return -1 if iv is None else int(iv * 1e6)

    def due(self, now_s: float) -> list[int]:
        out = []
        for msg_id, iv in self._interval.items():
            if iv is None:
                continue
            nxt = self._next.get(msg_id, now_s)
            if now_s >= nxt:
                out.append(msg_id)
                # keep the phase, but never build a backlog after a stall
                self._next[msg_id] = max(nxt + iv, now_s)
        return out


def time_boot_ms(ap) -> int:
    return int(ap._now() // 1000) & 0xFFFFFFFF


def custom_mode_and_flags(ap) -> tuple[int, int, int]:
    """(base_mode, custom_mode, system_status) of the HEARTBEAT."""
    st = ap.status
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if st is None:
        return base, FlightMode.AUTO_LOITER.custom_mode, mav.MAV_STATE_BOOT
    if st.armed:
        base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
    if st.terminated:
        state = mav.MAV_STATE_FLIGHT_TERMINATION
    elif st.failsafe_mode is not None:
        state = mav.MAV_STATE_CRITICAL
    elif st.armed:
        state = mav.MAV_STATE_ACTIVE
    else:
        state = mav.MAV_STATE_STANDBY
    return base, st.custom_mode, state


def heartbeat(ap):
    base, custom, state = custom_mode_and_flags(ap)
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base,
                                         custom, state, 3)


def sys_status(ap):
    est, st = ap.estimate, ap.status
    health = 0
    if est is not None:
        health |= (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
        if est.health.gps_fix and est.health.converged and (st is None or st.position_valid):
            health |= mav.MAV_SYS_STATUS_SENSOR_GPS
    if st is not None and st.armable:
        health |= PREARM
    b = ap.battery
    volt_mv = UINT16_MAX if b is None else _u16(b.voltage_v * 1000)
    cur_ca = -1 if b is None else _i16(b.current_a * 100)
    rem = -1 if b is None or b.remaining_frac < 0 else int(round(b.remaining_frac * 100))
    return mav.MAVLink_sys_status_message(SENSORS | PREARM, SENSORS | PREARM, health, 0,
                                          volt_mv, cur_ca, rem, 0, 0, 0, 0, 0, 0)


def extended_sys_state(ap):
    st = ap.status
    landed = 0 if st is None else int(st.landed_state.value)
    return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, landed)


def attitude(ap):
    est = ap.estimate
    if est is None:
        return None
    r, p, y = quat_to_euler(est.quat_wxyz)
    w = est.rates_frd_radps
    return mav.MAVLink_attitude_message(time_boot_ms(ap), r, p, y, float(w[0]), float(w[1]),
                                        float(w[2]))


def attitude_quaternion(ap):
    est = ap.estimate
    if est is None:
        return None
    q, w = est.quat_wxyz, est.rates_frd_radps
    return mav.MAVLink_attitude_quaternion_message(
        time_boot_ms(ap), float(q[0]), float(q[1]), float(q[2]), float(q[3]),
        float(w[0]), float(w[1]), float(w[2]), [0.0, 0.0, 0.0, 0.0])


def local_position_ned(ap):
    est = ap.estimate
    if est is None:
        return None
    p, v = est.position_ned_m, est.velocity_ned_mps
    return mav.MAVLink_local_position_ned_message(time_boot_ms(ap), *(float(x) for x in p),
                                                  *(float(x) for x in v))


def _origin(ap):
    return ap.estimator.origin


def global_position_int(ap):
    est, origin = ap.estimate, _origin(ap)
    if est is None or origin is None:
        return None
    lat, lon, alt = ned_to_geodetic(est.position_ned_m, *origin)
    h = home_ned(ap)
    home_alt = origin[2] - (float(h[2]) if h is not None else 0.0)
    v = est.velocity_ned_mps
    _, _, yaw = quat_to_euler(est.quat_wxyz)
    hdg = int(round(math.degrees(yaw) % 360.0 * 100)) % 36000
    return mav.MAVLink_global_position_int_message(
        time_boot_ms(ap), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
        int(round((alt - home_alt) * 1000)), _i16(v[0] * 100), _i16(v[1] * 100),
        _i16(v[2] * 100), hdg)


def gps_raw_int(ap, gps):
    """From the latest GPS measurement (``GpsMeasurement``), or None before the first."""
    if gps is None:
        return None
    v = gps.velocity_ned_mps
    speed = math.hypot(float(v[0]), float(v[1]))
    cog = UINT16_MAX if speed < 0.2 else int(round(
        math.degrees(math.atan2(float(v[1]), float(v[0]))) % 360.0 * 100)) % 36000
    return mav.MAVLink_gps_raw_int_message(
        int(gps.time_us), int(gps.fix_type), int(round(gps.lat_deg * 1e7)),
        int(round(gps.lon_deg * 1e7)), int(round(gps.alt_amsl_m * 1000)),
        _u16(gps.eph_m * 100), _u16(gps.epv_m * 100), _u16(speed * 100), cog,
        max(0, min(255, int(gps.satellites))))


def battery_status(ap):
    b = ap.battery
    if b is None:
        return None
    volts = [UINT16_MAX] * 10
    volts[0] = _u16(b.voltage_v * 1000)
    rem = -1 if b.remaining_frac < 0 else int(round(b.remaining_frac * 100))
    return mav.MAVLink_battery_status_message(
        0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, INT16_MAX, volts,
        _i16(b.current_a * 100), int(b.consumed_mah), -1, rem)


def home_ned(ap):
    """Home: set on arming; before that, as PX4, the current position once it is valid
    (PX4 keeps updating home while disarmed)."""
    if ap.home_ned_m is not None:
        return ap.home_ned_m
    st, est = ap.status, ap.estimate
    if st is not None and st.position_valid and est is not None and not st.armed:
        return est.position_ned_m
    return None


def home_position(ap):
    origin = _origin(ap)
    h = home_ned(ap)
    if h is None or origin is None:
        return None
    lat, lon, alt = ned_to_geodetic(h, *origin)
    return mav.MAVLink_home_position_message(
        int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
        float(h[0]), float(h[1]), float(h[2]), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
        int(ap._now()))


def mission_progress(ap) -> tuple[int, int, int, tuple[int, ...]]:
    """(seq, total, mission_state, items reached) of the race or mission being flown."""
    prog = ap.racers.progress()
    total = prog.items_per_lap * max(prog.laps, 1) if prog.items_per_lap else len(
        getattr(ap.mission, "items", ()) or ())
    if prog.finished:
        state = mav.MISSION_STATE_COMPLETE
    elif total == 0:
        state = mav.MISSION_STATE_NO_MISSION
    elif ap.status is not None and ap.status.mode.name == "AUTO_MISSION":
        state = mav.MISSION_STATE_ACTIVE
    else:
        state = mav.MISSION_STATE_NOT_STARTED if not prog.items_reached else \
            mav.MISSION_STATE_PAUSED
    seq = prog.item_index + prog.lap * prog.items_per_lap
    return seq, total, state, prog.items_reached


def mission_current(ap):
    seq, total, state, _ = mission_progress(ap)
    return mav.MAVLink_mission_current_message(seq, total, state, 0)


def statustexts(text: str, severity: int, msg_id: int):
    """One STATUSTEXT, or several 50-byte chunks sharing ``msg_id`` (MAVLink 2)."""
    data = text.encode("ascii", errors="replace")
    if len(data) <= 50:
        return [mav.MAVLink_statustext_message(int(severity), data, 0, 0)]
    chunks = [data[i:i + 50] for i in range(0, len(data), 50)][:255]
    return [mav.MAVLink_statustext_message(int(severity), c, msg_id, i)
            for i, c in enumerate(chunks)]


BUILDERS = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    mav.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    mav.MAVLINK_MSG_ID_ATTITUDE: attitude,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    mav.MAVLINK_MSG_ID_HOME_POSITION: home_position,
}


def _u16(x: float) -> int:
    return UINT16_MAX if not math.isfinite(x) else max(0, min(UINT16_MAX - 1, int(round(x))))


def _i16(x) -> int:
    x = float(x)
    return 0 if not math.isfinite(x) else max(-INT16_MAX, min(INT16_MAX, int(round(x))))


__all__ = ["BUILDERS", "DEFAULT_RATES_HZ", "StreamSchedule", "gps_raw_int", "statustexts",
           "mission_progress"]
