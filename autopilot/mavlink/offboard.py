"""Offboard setpoints from MAVLink, as PX4 interprets them, plus the stream monitor.

Pure functions from message fields (pymavlink ``to_dict()`` style) to
:class:`autopilot.messages.Setpoint`; no clock, no I/O. Fields a mask ignores may hold anything
(MAVSDK sends NaN or 0); a field that is used must be finite. Every refusal is an
:class:`OffboardError` whose message names the field or the mask bit.

SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT ``type_mask`` (bit set = ignore):

| bits | group | rule |
|---|---|---|
| 1, 2, 4 | position x, y, z | all three used or all ignored |
| 8, 16, 32 | velocity | all three used or all ignored |
| 64, 128, 256 | acceleration | all three used or all ignored |
| 512 | FORCE_SET | refused (force setpoints are not supported, as in PX4) |
| 1024 | yaw ignore | clear: ``yaw_rad`` = yaw; set: None (keep heading) |
| 2048 | yaw-rate ignore | clear: ``yawspeed_radps`` = yaw_rate |

At least one of position, velocity and acceleration must be used (a yaw-only or all-ignored mask
is refused). Local frames:

| frame | position | velocity, acceleration | yaw |
|---|---|---|---|
| LOCAL_NED 1 | NED | NED | absolute |
| LOCAL_OFFSET_NED 7 | current position + offset (NED) | NED | absolute |
| BODY_NED 8 | NED (as LOCAL_NED, per MAVLink) | rotated by the current yaw | absolute |
| BODY_OFFSET_NED 9 | current position + offset rotated by the current yaw | rotated by the current yaw | current yaw + yaw |

Global frames: GLOBAL_INT 5 / GLOBAL 0 (alt AMSL), GLOBAL_RELATIVE_ALT_INT 6 /
GLOBAL_RELATIVE_ALT 3 (alt above home); velocity and acceleration are NED.

SET_ATTITUDE_TARGET ``type_mask``: bit 128 (attitude ignore) clear -> :class:`AttitudeSetpoint`
from ``q`` (w, x, y, z; normalised, refused unless within 10 % of unit norm) and ``thrust``
(0..1), with the body yaw rate as feed-forward unless bit 4 is set. Bit 128 set ->
:class:`RatesSetpoint` from the body rates; an axis whose ignore bit (1 roll, 2 pitch, 4 yaw) is
set is commanded 0 rad/s, and all three ignored is refused. Bit 64 (throttle ignore) and bit 32
(thrust_body) are refused: every setpoint here carries its thrust.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np
from pymavlink.dialects.v20 import common as mav

from autopilot.messages import AttitudeSetpoint, RatesSetpoint, Setpoint, TrajectorySetpoint
from missions.frames import geodetic_to_ned

POS_IGNORE = 0b111
VEL_IGNORE = 0b111 << 3
ACC_IGNORE = 0b111 << 6
FORCE_SET = mav.POSITION_TARGET_TYPEMASK_FORCE_SET  # 512
YAW_IGNORE = mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE  # 1024
YAW_RATE_IGNORE = mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE  # 2048

ATT_ROLL_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE  # 1
ATT_PITCH_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE  # 2
ATT_YAW_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE  # 4
ATT_THRUST_BODY_SET = 32
ATT_THROTTLE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE  # 64
ATT_ATTITUDE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # 128

LOCAL_FRAMES = (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED, mav.MAV_FRAME_BODY_NED,
                mav.MAV_FRAME_BODY_OFFSET_NED)
GLOBAL_AMSL_FRAMES = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT)
GLOBAL_RELATIVE_FRAMES = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)

MIN_STREAM_RATE_HZ = 2.0  # PX4 / MAVSDK: stream before and during OFFBOARD
COM_OF_LOSS_T_S = 1.0  # PX4 default


class OffboardError(ValueError):
    """An offboard setpoint message that cannot be used."""


def _vec(f: dict, names: tuple[str, str, str], what: str) -> np.ndarray:
    try:
        v = np.array([float(f[n]) for n in names])
    except KeyError as e:
        raise OffboardError(f"{what}: field {e.args[0]} missing") from None
    except (TypeError, ValueError):
        raise OffboardError(f"{what}: fields {names} must be numbers") from None
    if not np.all(np.isfinite(v)):
        raise OffboardError(f"{what} {names} must be finite, got {v.tolist()}")
    return v


def _scalar(f: dict, name: str) -> float:
    try:
        v = float(f[name])
    except KeyError:
        raise OffboardError(f"field {name} missing") from None
    except (TypeError, ValueError):
        raise OffboardError(f"field {name} must be a number") from None
    if not math.isfinite(v):
        raise OffboardError(f"{name} must be finite, got {v}")
    return v


def _group(mask: int, bits: int, what: str) -> bool:
    """True when the group is used (no ignore bit set); partial groups are refused."""
    got = mask & bits
    if got not in (0, bits):
        raise OffboardError(f"type_mask {mask:#06x}: {what} must be used or ignored on all "
                            "three axes")
    return got == 0


def _yaw_rot(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _mask(f: dict) -> int:
    try:
        mask = int(f.get("type_mask", 0))
    except (TypeError, ValueError):
        raise OffboardError("type_mask must be an integer") from None
    if mask & FORCE_SET:
        raise OffboardError(f"type_mask {mask:#06x}: FORCE_SET (force setpoints) is unsupported")
    return mask


def _trajectory(f: dict, mask: int, position, rot: np.ndarray | None,
                yaw_offset_rad: float = 0.0) -> Setpoint:
    """Assemble after the position is known; ``rot`` rotates velocity/acceleration (body)."""
    vel = _vec(f, ("vx", "vy", "vz"), "velocity") if _group(mask, VEL_IGNORE, "velocity") \
        else None
    acc = _vec(f, ("afx", "afy", "afz"), "acceleration") \
        if _group(mask, ACC_IGNORE, "acceleration") else None
    if rot is not None:
        vel = None if vel is None else rot @ vel
        acc = None if acc is None else rot @ acc
    if position is None and vel is None and acc is None:
        raise OffboardError(f"type_mask {mask:#06x} ignores position, velocity and acceleration")
    yaw = None if mask & YAW_IGNORE else _scalar(f, "yaw") + yaw_offset_rad
    yawspeed = None if mask & YAW_RATE_IGNORE else _scalar(f, "yaw_rate")
    return Setpoint(trajectory=TrajectorySetpoint(position_ned_m=position, velocity_ned_mps=vel,
                                                  acceleration_ned_mps2=acc, yaw_rad=yaw,
                                                  yawspeed_radps=yawspeed))


def setpoint_from_position_target_local(f: dict, current_yaw_rad: float,
                                        current_position_ned_m=None) -> Setpoint:
    """SET_POSITION_TARGET_LOCAL_NED -> Setpoint (see the module tables).
    ``current_position_ned_m`` is needed only for the offset frames."""
    mask = _mask(f)
    frame = int(f.get("coordinate_frame", -1))
    if frame not in LOCAL_FRAMES:
        raise OffboardError(f"coordinate_frame {frame} is unsupported (LOCAL_NED 1, "
                            "LOCAL_OFFSET_NED 7, BODY_NED 8, BODY_OFFSET_NED 9)")
    if not math.isfinite(float(current_yaw_rad)):
        raise OffboardError(f"current yaw must be finite, got {current_yaw_rad}")
    body = frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED)
    rot = _yaw_rot(current_yaw_rad) if body else None
    pos = _vec(f, ("x", "y", "z"), "position") if _group(mask, POS_IGNORE, "position") else None
    if pos is not None and frame in (mav.MAV_FRAME_LOCAL_OFFSET_NED,
                                     mav.MAV_FRAME_BODY_OFFSET_NED):
        if current_position_ned_m is None:
            raise OffboardError(f"frame {frame} offsets the current position, which is unknown")
        here = np.asarray(current_position_ned_m, dtype=float)
        if here.shape != (3,) or not np.all(np.isfinite(here)):
            raise OffboardError("current position must be three finite numbers")
        pos = here + (rot @ pos if rot is not None else pos)
    yaw_offset = current_yaw_rad if frame == mav.MAV_FRAME_BODY_OFFSET_NED else 0.0
    return _trajectory(f, mask, pos, rot, yaw_offset)


def setpoint_from_position_target_global(f: dict, origin,
                                         home_alt_amsl_m: float | None = None) -> Setpoint:
    """SET_POSITION_TARGET_GLOBAL_INT -> Setpoint in the local NED frame about ``origin``
    (GeoOrigin or (lat, lon, alt)); relative altitudes are above ``home_alt_amsl_m``
    (default: the origin's altitude)."""
    mask = _mask(f)
    frame = int(f.get("coordinate_frame", -1))
    if frame not in GLOBAL_AMSL_FRAMES + GLOBAL_RELATIVE_FRAMES:
        raise OffboardError(f"coordinate_frame {frame} is unsupported (GLOBAL_INT 5, "
                            "GLOBAL_RELATIVE_ALT_INT 6)")
    o = ((origin.lat_deg, origin.lon_deg, origin.alt_m) if hasattr(origin, "lat_deg")
         else tuple(origin))
    pos = None
    if _group(mask, POS_IGNORE, "position"):
        lat_e7, lon_e7, alt = _vec(f, ("lat_int", "lon_int", "alt"), "position")
        if not (-90e7 <= lat_e7 <= 90e7 and -180e7 <= lon_e7 <= 180e7):
            raise OffboardError(f"lat_int/lon_int out of range: {lat_e7:.0f}, {lon_e7:.0f}")
        if frame in GLOBAL_RELATIVE_FRAMES:
            alt += o[2] if home_alt_amsl_m is None else float(home_alt_amsl_m)
        pos = geodetic_to_ned(lat_e7 / 1e7, lon_e7 / 1e7, alt, *o)
    return _trajectory(f, mask, pos, None)


def setpoint_from_attitude_target(f: dict) -> Setpoint:
    """SET_ATTITUDE_TARGET -> attitude + thrust, or body rates + thrust (attitude ignored)."""
    try:
        mask = int(f.get("type_mask", 0))
    except (TypeError, ValueError):
        raise OffboardError("type_mask must be an integer") from None
    if mask & ATT_THROTTLE_IGNORE:
        raise OffboardError(f"type_mask {mask:#04x}: throttle ignore is unsupported "
                            "(send the thrust)")
    if mask & ATT_THRUST_BODY_SET:
        raise OffboardError(f"type_mask {mask:#04x}: thrust_body is unsupported")
    thrust = _scalar(f, "thrust")
    if not 0.0 <= thrust <= 1.0:
        raise OffboardError(f"thrust must be in 0..1, got {thrust}")
    rate_names = ("body_roll_rate", "body_pitch_rate", "body_yaw_rate")
    rate_bits = (ATT_ROLL_RATE_IGNORE, ATT_PITCH_RATE_IGNORE, ATT_YAW_RATE_IGNORE)
    if not mask & ATT_ATTITUDE_IGNORE:
        try:
            q = np.array([float(x) for x in f["q"]])
        except (KeyError, TypeError, ValueError):
            raise OffboardError("q must be four numbers (w, x, y, z)") from None
        if q.shape != (4,) or not np.all(np.isfinite(q)):
            raise OffboardError(f"q must be four finite numbers, got {q.tolist()}")
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > 0.1:
            raise OffboardError(f"q is not a unit quaternion (norm {norm:.3g})")
        yaw_ff = 0.0 if mask & ATT_YAW_RATE_IGNORE else _scalar(f, "body_yaw_rate")
        return Setpoint(attitude=AttitudeSetpoint(q / norm, thrust, yaw_ff))
    if all(mask & b for b in rate_bits):
        raise OffboardError(f"type_mask {mask:#04x} ignores the attitude and all body rates")
    rates = np.array([0.0 if mask & b else _scalar(f, n) for n, b in zip(rate_names, rate_bits)])
    return Setpoint(rates=RatesSetpoint(rates, thrust))


class OffboardStream:
    """Arrival times of offboard setpoints: the rate PX4 requires before OFFBOARD and the age
    that COM_OF_LOSS_T is checked against. Times are the caller's monotonic seconds.

    ``rate_hz(now_s)`` counts the arrivals in the half-open window (now - window_s, now]
    divided by ``window_s`` (a steady 2 Hz stream always has 2 arrivals in a 1 s window);
    a clock that runs backwards (a restarted simulation) clears the history."""

    def __init__(self, window_s: float = 1.0):
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        self.window_s = window_s
        self._times: deque[float] = deque()
        self._last_s: float | None = None
        self.last_setpoint: Setpoint | None = None

    def record(self, now_s: float, setpoint: Setpoint | None = None) -> None:
        if self._last_s is not None and now_s < self._last_s:
            self._times.clear()
        self._times.append(float(now_s))
        self._last_s = float(now_s)
        if setpoint is not None:
            self.last_setpoint = setpoint
        self._prune(now_s)

    def _prune(self, now_s: float) -> None:
        while self._times and self._times[0] <= now_s - self.window_s:
            self._times.popleft()

    def rate_hz(self, now_s: float) -> float:
        self._prune(now_s)
        return sum(1 for t in self._times if t <= now_s) / self.window_s

    def age_s(self, now_s: float) -> float:
        """Seconds since the last setpoint (inf before the first)."""
        return math.inf if self._last_s is None else now_s - self._last_s

    def ready(self, now_s: float, min_rate_hz: float = MIN_STREAM_RATE_HZ) -> bool:
        """May OFFBOARD be entered: the stream runs at ``min_rate_hz`` or faster."""
        return self.rate_hz(now_s) >= min_rate_hz

    def lost(self, now_s: float, loss_timeout_s: float = COM_OF_LOSS_T_S) -> bool:
        """Has the stream been silent longer than COM_OF_LOSS_T?"""
        return self.age_s(now_s) > loss_timeout_s
