"""Initial alignment on the ground: roll and pitch from the accelerometer, yaw from the compass.

Pure: samples are added with their time; nothing reads a clock.

While the vehicle stands still the accelerometer reads the specific force of gravity alone,
``f = R' (0, 0, -g)``, which in FRD with ZYX Euler angles is::

    f = g * ( sin(theta), -sin(phi) cos(theta), -cos(phi) cos(theta) )

so ``phi = atan2(-f_y, -f_z)`` and ``theta = atan2(f_x, sqrt(f_y^2 + f_z^2))``. Rotating the
measured field by the tilt alone gives it in the level (yaw-only) frame, where it reads
``(H cos(D - psi), H sin(D - psi), V)`` for declination ``D`` and heading ``psi``; hence
``psi = D - atan2(m_y, m_x)``. The earth field used by the filter is taken from the same
measurement: its horizontal strength ``H`` and vertical part ``V``, pointing along ``D``.

An accelerometer bias ``b`` tilts the result by about ``b / g`` (unobservable until the
vehicle turns in flight), the tilt error turns the compass heading by ``tan(inclination)``
times as much (the vertical field leaks into the horizontal), and a compass bias or a wrong
declination turns it further. None of this can be seen on the ground, but it is known *how*
each bias moves the alignment: :func:`alignment_sensitivity` gives the Jacobian of the aligned
attitude and earth field with respect to the accelerometer and compass readings and the
declination, from which the filter's initial covariance correlates the attitude and field
errors with the bias states. When flight makes one of them observable (GPS shows the heading
error in the first turn), the others are corrected with it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from missions.frames import euler_to_quat, quat_multiply, rotmat_from_euler

# Gyro spread below which the vehicle is taken to be still, so that the mean gyro reading is
# the gyro bias (the simulated ADIS16448 has 0.0054 rad/s of noise per 250 Hz sample).
STILL_GYRO_STD_RADPS = 0.03
STILL_GYRO_MEAN_RADPS = 0.1


@dataclass(frozen=True)
class Alignment:
    quat_wxyz: np.ndarray  # (4,) body FRD -> NED
    mag_field_ned_gauss: np.ndarray  # (3,) earth field in NED, along the declination
    gyro_bias_frd_radps: np.ndarray  # (3,) mean gyro when still, else zeros
    gyro_bias_known: bool  # True when the vehicle was still, so the mean is the bias
    sensitivity: np.ndarray  # (6, 7) d(dtheta, field) / d(accel, mag, declination)


def tilt_from_accel(accel_frd_mps2: np.ndarray) -> tuple[float, float]:
    """(roll, pitch) in radians from the mean specific force of a vehicle at rest."""
    fx, fy, fz = (float(a) for a in accel_frd_mps2)
    return math.atan2(-fy, -fz), math.atan2(fx, math.hypot(fy, fz))


def heading_from_mag(mag_frd: np.ndarray, roll_rad: float, pitch_rad: float,
                     declination_rad: float) -> tuple[float, np.ndarray]:
    """Heading (rad) and the earth field in NED (gauss) from a tilt-compensated compass."""
    m_level = rotmat_from_euler(roll_rad, pitch_rad, 0.0) @ np.asarray(mag_frd, dtype=float)
    yaw = declination_rad - math.atan2(m_level[1], m_level[0])
    h = math.hypot(m_level[0], m_level[1])
    field = np.array([h * math.cos(declination_rad), h * math.sin(declination_rad),
                      m_level[2]])
    return math.atan2(math.sin(yaw), math.cos(yaw)), field


def align(accel_frd_mps2: np.ndarray, mag_frd: np.ndarray,
          declination_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """(attitude quaternion, earth field NED) from mean accelerometer and compass readings."""
    roll, pitch = tilt_from_accel(accel_frd_mps2)
    yaw, field = heading_from_mag(mag_frd, roll, pitch, declination_rad)
    return euler_to_quat(roll, pitch, yaw), field


def alignment_sensitivity(accel_frd_mps2: np.ndarray, mag_frd: np.ndarray,
                          declination_rad: float) -> np.ndarray:
    """(6, 7) Jacobian of the alignment by central differences. Rows: the attitude change as
    a body-frame rotation vector (``q' = q * Exp(dtheta)``), then the earth field NED; columns:
    accelerometer FRD (m/s^2), compass FRD (gauss), declination (rad)."""
    a0 = np.asarray(accel_frd_mps2, dtype=float)
    m0 = np.asarray(mag_frd, dtype=float)
    q0, _h0 = align(a0, m0, declination_rad)
    q0_inv = q0 * np.array([1.0, -1.0, -1.0, -1.0])
    steps = (1e-3,) * 3 + (1e-5,) * 3 + (1e-5,)
    jac = np.zeros((6, 7))
    for j, step in enumerate(steps):
        out = []
        for sign in (1.0, -1.0):
            d = np.zeros(7)
            d[j] = sign * step
            q, h = align(a0 + d[:3], m0 + d[3:6], declination_rad + d[6])
            dq = quat_multiply(q0_inv, q)
            out.append(np.concatenate([2.0 * np.sign(dq[0]) * dq[1:], h]))
        jac[:, j] = (out[0] - out[1]) / (2.0 * step)
    return jac


class AlignmentAccumulator:
    """Averages IMU and compass samples until ``duration_us`` of IMU data and at least
    ``min_mag`` compass samples are in, then :meth:`result` gives the initial attitude."""

    def __init__(self, duration_us: int, min_mag: int = 5):
        self.duration_us = duration_us
        self.min_mag = min_mag
        self.first_us: int | None = None
        self.last_us: int | None = None
        self.n_imu = 0
        self.n_mag = 0
        self.sum_accel = np.zeros(3)
        self.sum_gyro = np.zeros(3)
        self.sum_gyro_sq = np.zeros(3)
        self.sum_mag = np.zeros(3)

    def add_imu(self, time_us: int, accel_frd_mps2: np.ndarray,
                gyro_frd_radps: np.ndarray) -> None:
        if self.first_us is None:
            self.first_us = time_us
        self.last_us = time_us
        self.n_imu += 1
        self.sum_accel += accel_frd_mps2
        self.sum_gyro += gyro_frd_radps
        self.sum_gyro_sq += np.square(gyro_frd_radps)

    def add_mag(self, field_frd_gauss: np.ndarray) -> None:
        self.n_mag += 1
        self.sum_mag += field_frd_gauss

    def ready(self) -> bool:
        return (self.first_us is not None and self.last_us - self.first_us >= self.duration_us
                and self.n_mag >= self.min_mag)

    def result(self, declination_rad: float) -> Alignment:
        if not self.ready():
            raise RuntimeError("alignment has not collected enough samples")
        accel = self.sum_accel / self.n_imu
        gyro = self.sum_gyro / self.n_imu
        gyro_std = np.sqrt(np.maximum(self.sum_gyro_sq / self.n_imu - gyro * gyro, 0.0))
        mag = self.sum_mag / self.n_mag
        q, field = align(accel, mag, declination_rad)
        still = bool(gyro_std.max() < STILL_GYRO_STD_RADPS
                     and np.abs(gyro).max() < STILL_GYRO_MEAN_RADPS)
        return Alignment(q, field, gyro.copy() if still else np.zeros(3), still,
                         alignment_sensitivity(accel, mag, declination_rad))
