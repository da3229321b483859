"""Frames and conversions, fixed in one place for the whole stack.

Conventions (every module in mavrace uses these and only these):

* World frame: local **NED** (x north, y east, z down), metres, origin at the course's geodetic
  origin on the ground.
* Body frame: **FRD** (x forward, y right, z down).
* Quaternions: Hamilton, scalar first ``(w, x, y, z)``, rotating body vectors into the world
  frame: ``v_ned = R(q) @ v_frd``. This is MAVLink's ``attitude_quaternion`` convention.
* Euler angles: ZYX (yaw, then pitch, then roll), radians, as PX4 and MAVLink ATTITUDE use.
* Geodetic <-> NED uses the azimuthal-equidistant projection that PX4's ``map_projection`` uses,
  on a spherical earth of radius ``EARTH_RADIUS_M``. Good to centimetres over a few kilometres.
"""
from __future__ import annotations

import math

import numpy as np

EARTH_RADIUS_M = 6371000.0
GRAVITY_MPS2 = 9.80665


# --------------------------------------------------------------------------- quaternions
def quat_normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    n = math.sqrt(float(q @ q))
    if n == 0.0:
        raise ValueError("zero quaternion")
    return q / n


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a*b, scalar first."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Body(FRD)->world(NED) rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotmat_to_quat(r: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quat_to_rotmat`; returns w >= 0."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = quat_normalize(np.array(q))
    return q if q[0] >= 0 else -q


def euler_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """ZYX Euler angles -> quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """Quaternion -> ZYX Euler (roll, pitch, yaw) in radians."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def rotmat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    return quat_to_rotmat(euler_to_quat(roll_rad, pitch_rad, yaw_rad))


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle into [-pi, pi)."""
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


# --------------------------------------------------------------------------- world frames
def ned_to_enu(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v[..., [1, 0, 2]] * np.array([1.0, 1.0, -1.0])


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    return ned_to_enu(v)  # the swap is its own inverse


def yaw_to_heading_vector(yaw_rad: float) -> np.ndarray:
    """Unit vector in NED pointing along a yaw angle (0 = north, +90 deg = east)."""
    return np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])


# --------------------------------------------------------------------------- geodetic
def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float,
                    lat0_deg: float, lon0_deg: float, alt0_m: float) -> np.ndarray:
    """Geodetic (deg, deg, m AMSL) -> local NED metres about an origin (azimuthal equidistant)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    dlon = lon - lon0
    cos_c = math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * math.cos(dlon)
    cos_c = max(-1.0, min(1.0, cos_c))
    c = math.acos(cos_c)
    k = c / math.sin(c) if c > 1e-12 else 1.0
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * math.cos(dlon))
    east = k * math.cos(lat) * math.sin(dlon)
    return np.array([north * EARTH_RADIUS_M, east * EARTH_RADIUS_M, -(alt_m - alt0_m)])


def ned_to_geodetic(ned_m: np.ndarray, lat0_deg: float, lon0_deg: float,
                    alt0_m: float) -> tuple[float, float, float]:
    """Local NED metres -> geodetic (lat deg, lon deg, alt m AMSL); inverse of the above."""
    x = float(ned_m[0]) / EARTH_RADIUS_M
    y = float(ned_m[1]) / EARTH_RADIUS_M
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    c = math.hypot(x, y)
    if c < 1e-12:
        lat, lon = lat0, lon0
    else:
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c)
        lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
    return math.degrees(lat), math.degrees(lon), alt0_m - float(ned_m[2])
