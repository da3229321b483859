"""Error-state extended Kalman filter: the pure core of the estimator (no clock, no I/O).

Nominal state (what the filter reports), frames of :mod:`missions.frames`:

    p      position NED (m)                 v      velocity NED (m/s)
    q      attitude, w-x-y-z, body FRD -> NED
    b_a    accelerometer bias FRD (m/s^2)   b_g    gyro bias FRD (rad/s)
    b_h    barometer offset (m): baro height minus true height above the origin
    m_e    earth magnetic field NED (gauss) m_b    magnetometer bias FRD (gauss)

Error state (22), the quantity the Kalman filter estimates, zero after every correction:

    0:3 dp   3:6 dv   6:9 dtheta   9:12 db_a   12:15 db_g   15 db_h   16:19 dm_e   19:22 dm_b

with the attitude error local to the body (Sola 2017, "Quaternion kinematics for the
error-state Kalman filter", section 5.3): ``q_true = q * Exp(dtheta)``.

Propagation, at the IMU rate on the nominal state (Sola eq. 260), with ``w = w_m - b_g`` and
``f = a_m - b_a``::

    q <- q * Exp(w dt)
    a  = 1/2 (R(q_k) + R(q_k+1)) f + g          (rotation averaged over the step)
    p <- p + v dt + 1/2 a dt^2
    v <- v + a dt

and on the covariance every ``predict_period_us`` (EKF2_PREDICT_US: 20 ms, every fifth 250 Hz
sample) with the mean rates and specific force of the samples since (Sola eq. 269, first
order)::

    ddp/dt  = dv
    ddv/dt  = -R [f]x dtheta - R db_a - R a_n
    dtheta' = -[w]x dtheta - db_g - w_n
    biases, baro offset, earth field: random walks

    P <- F P F' + Q,   F = I + A dt,  Q = diag(sigma_i^2 dt)   (continuous densities)

Corrections are Kalman updates of the error state (gain and Joseph-form covariance). With the
error state at zero before each update, the linearised measurement of an error-state EKF,
``z - h(x_nominal) = H dx + noise``, is a linear Kalman update whose measurement is the
innovation and whose ``H`` is the Jacobian of ``h``; the posterior ``x`` *is* the error
estimate. It is injected into the nominal state (Sola eq. 282) and the covariance is reset for
the attitude part (Sola eq. 287: ``P <- G P G'``, ``G = I - [dtheta/2]x``).

* GPS (position and velocity, one 6-D update) and the fake position: filterpy's
  ``KalmanFilter.update``.
* Scalar measurements, the barometer and each axis of the compass (independent noise): the
  textbook scalar, sequential Kalman update with the same Joseph-form covariance, written with
  rank-one terms (:meth:`ErrorStateEkf._fuse_sequential`). filterpy's generic update costs the
  22x22 products of ``I - K H`` whatever the size of ``z``; this one an outer product.

The covariance prediction is filterpy's ``predict``.

CPU: the filter runs at 250 Hz in one Python process with the simulator, where a numpy call on
a 3-vector costs far more than its arithmetic. So the per-sample work (nominal propagation, the
transition matrix's entries, the compass model) is written on Python floats: the nominal state
lives in tuples of floats, handed out as new arrays (:attr:`ErrorStateEkf.p` ...), and only the
covariance algebra is numpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.linalg import lapack as _lapack  # scipy: a dependency of filterpy

from missions.frames import GRAVITY_MPS2
from autopilot.estimator.gating import innovation_test_ratio
from autopilot.estimator.history import StateHistory

N_STATES = 22
POS, VEL, ATT = slice(0, 3), slice(3, 6), slice(6, 9)
ACC_B, GYR_B = slice(9, 12), slice(12, 15)
BARO_B = 15
MAG_E, MAG_B = slice(16, 19), slice(19, 22)

G_NED_MPS2 = np.array([0.0, 0.0, GRAVITY_MPS2])
_I3 = np.eye(3)
# Constant measurement Jacobians.
_H_GPS = np.eye(6, N_STATES)  # z = (p, v) + noise
_H_POS_NE = np.eye(2, N_STATES)  # z = (p_n, p_e) + noise
_H_BARO = np.zeros((1, N_STATES))
_H_BARO[0, 2], _H_BARO[0, BARO_B] = -1.0, 1.0  # z = -p_d + b_h + noise
_H_BARO_ROW = _H_BARO[0]
_GPS_GROUPS = ((0, 1), (2,), (3, 4, 5))  # horizontal position, vertical position, velocity


def _flat(rows, cols) -> list[int]:
    """Flat (row-major) indices of the block ``rows x cols`` of a 22x22 matrix."""
    return [i * N_STATES + j for i in rows for j in cols]


# The entries of F = I + A dt that depend on the IMU data, in the order
# :func:`_transition_entries` gives them: F[VEL, ATT], F[VEL, ACC_B], F[ATT, ATT] (row-major
# 3x3 blocks), then the diagonals of F[POS, VEL] and F[ATT, GYR_B].
_F_IDX = np.array(_flat(range(3, 6), range(6, 9)) + _flat(range(3, 6), range(9, 12))
                  + _flat(range(6, 9), range(6, 9)) + [0 * 22 + 3, 1 * 22 + 4, 2 * 22 + 5]
                  + [6 * 22 + 12, 7 * 22 + 13, 8 * 22 + 14])
# P's entries that :meth:`ErrorStateEkf.std_summary` reads: the position and velocity variances,
# then the upper triangle of the attitude block (6,6) (6,7) (6,8) (7,7) (7,8) (8,8).
_SUMMARY_IDX = np.array([k * (N_STATES + 1) for k in range(6)]
                        + [6 * N_STATES + 6, 6 * N_STATES + 7, 6 * N_STATES + 8,
                           7 * N_STATES + 7, 7 * N_STATES + 8, 8 * N_STATES + 8])
_DIAG6_IDX = _SUMMARY_IDX[:6]  # (flat) the variances of p and v
# The compass Jacobian's entries that depend on the state: H[:, ATT] and H[:, MAG_E] of a 3x22.
_H_MAG_IDX = np.array([i * N_STATES + j for i in range(3)
                       for j in (6, 7, 8, 16, 17, 18)])

# Initial standard deviations at alignment (PX4's EKF2_*_INIT defaults where it has one).
INIT_POS_STD_M = 0.5  # before GPS; reset to the GPS accuracy on the first fix
INIT_VEL_STD_MPS = 0.5  # at rest on the ground
INIT_TILT_STD_RAD = math.radians(2.0)  # an accel bias of 0.2 m/s^2 tilts by 1.2 deg
INIT_YAW_STD_RAD = math.radians(10.0)  # compass with an unknown hard-iron bias
INIT_ACC_B_STD_MPS2 = 0.2  # EKF2_ABIAS_INIT
INIT_GYR_B_STD_RADPS = 0.1  # EKF2_GBIAS_INIT, when the vehicle was not still at alignment
STILL_GYR_B_STD_RADPS = 0.003  # the mean gyro of a still second, noise and motion left over
INIT_BARO_B_STD_M = 1.0
INIT_MAG_E_STD_GAUSS = 0.02
INIT_MAG_B_STD_GAUSS = 0.02
# Independent error left in an alignment besides the biases (noise, a slightly moving vehicle).
ALIGN_TILT_FLOOR_RAD = math.radians(0.3)
ALIGN_FIELD_FLOOR_GAUSS = 0.003
# History of nominal states for delayed measurements: 0.5 s at 250 Hz, 0.125 s at 1 kHz.
HISTORY_LEN = 125
MAX_IMU_DT_S = 0.05  # a longer gap is integrated as this long
RESET_JACOBIAN_MIN_RAD = 1e-3  # attitude corrections below this skip the covariance reset
# F P F' is symmetric but for rounding (about 1e-16 of P per prediction), which only adds up
# over many predictions: P is made symmetric again every this many (0.2 s at 50 Hz).
SYMMETRIZE_EVERY = 10


@dataclass(frozen=True)
class EkfConfig:
    """Process noise as continuous white-noise densities, and the covariance update period."""
    predict_period_us: int = 20_000
    acc_noise: float = 0.02  # m/s^2/sqrt(Hz)
    gyr_noise: float = 1.0e-3  # rad/s/sqrt(Hz)
    acc_b_noise: float = 3.0e-3  # m/s^3/sqrt(Hz)
    gyr_b_noise: float = 1.0e-4  # rad/s^2/sqrt(Hz)
    baro_b_noise: float = 0.02  # m/sqrt(s)
    mag_e_noise: float = 1.0e-4  # gauss/sqrt(s)
    mag_b_noise: float = 1.0e-4  # gauss/sqrt(s)

    def density_sq(self) -> np.ndarray:
        """(22,) squared densities: ``Q = diag(density_sq * dt)``."""
        d = np.zeros(N_STATES)
        d[VEL] = self.acc_noise ** 2
        d[ATT] = self.gyr_noise ** 2
        d[ACC_B] = self.acc_b_noise ** 2
        d[GYR_B] = self.gyr_b_noise ** 2
        d[BARO_B] = self.baro_b_noise ** 2
        d[MAG_E] = self.mag_e_noise ** 2
        d[MAG_B] = self.mag_b_noise ** 2
        return d


@dataclass(frozen=True)
class Fusion:
    """One gated measurement (or one group of axes of it)."""
    innovation: tuple[float, ...]  # (k,) z - h(x)
    innovation_var: tuple[float, ...]  # (k,) diagonal of H P H' + R
    test_ratio: float  # largest per-axis y^2 / (gate^2 S)
    fused: bool


@dataclass(frozen=True)
class GpsFusion:
    horizontal: Fusion
    vertical: Fusion
    velocity: Fusion
    in_history: bool  # False: the time of validity was older than the state history


# --------------------------------------------------------------------------- pure helpers
def _inverse(s: np.ndarray) -> np.ndarray:
    """S^-1 for filterpy (``KalmanFilter.inv``): a division for one axis, else LAPACK's LU
    inverse (getrf, getri: what ``numpy.linalg.inv`` computes, without its per-call overhead,
    which is most of the cost for S of at most 6x6); numpy's, which raises, if S is singular."""
    if s.shape == (1, 1):
        return np.array([[1.0 / s[0, 0]]])
    lu, piv, info = _lapack.dgetrf(s)
    if info == 0:
        inv, info = _lapack.dgetri(lu, piv)
        if info == 0:
            return inv
    return np.linalg.inv(s)


def _floats(v) -> list[float]:
    """A vector (array or sequence) as a list of Python floats."""
    return v.tolist() if isinstance(v, np.ndarray) else [float(x) for x in v]


def skew(v) -> np.ndarray:
    """[v]x, so that skew(a) @ b = a x b."""
    x, y, z = v.tolist() if isinstance(v, np.ndarray) else v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _exp(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """Exp(rv) = (cos(|rv|/2), sin(|rv|/2) rv/|rv|) (Sola eq. 101); (1, rv/2) below 1e-12."""
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return 1.0, 0.5 * x, 0.5 * y, 0.5 * z
    s = math.sin(0.5 * angle) / angle
    return math.cos(0.5 * angle), x * s, y * s, z * s


def quat_from_rotvec(rv) -> np.ndarray:
    """Exp of a rotation vector (rad) as a w-x-y-z quaternion (Sola eq. 101)."""
    return np.array(_exp(*_floats(rv)))


def _rotate(q, x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """q * Exp((x, y, z)), normalised: the attitude turned by a body-frame rotation vector."""
    aw, ax, ay, az = q
    # b = Exp((x, y, z)) (as _exp, written out)
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        bw, s = 1.0, 0.5
    else:
        bw, s = math.cos(0.5 * angle), math.sin(0.5 * angle) / angle
    bx, by, bz = x * s, y * s, z * s
    # Hamilton product a*b, scalar first
    w = aw * bw - ax * bx - ay * by - az * bz
    i = aw * bx + ax * bw + ay * bz - az * by
    j = aw * by - ax * bz + ay * bw + az * bx
    k = aw * bz + ax * by - ay * bx + az * bw
    n = math.sqrt(w * w + i * i + j * j + k * k)
    return w / n, i / n, j / n, k / n


def _rotmat(q) -> tuple[float, ...]:
    """R(q), body FRD -> NED, as 9 floats row-major (missions.frames.quat_to_rotmat)."""
    w, x, y, z = q
    # 1 - 2 (y^2 + z^2), 2 (x y - w z), ... with the doubled components computed once
    x2, y2, z2 = x + x, y + y, z + z
    xx, yy, zz, xy, xz, yz = x * x2, y * y2, z * z2, x * y2, x * z2, y * z2
    wx, wy, wz = w * x2, w * y2, w * z2
    return (1.0 - (yy + zz), xy - wz, xz + wy,
            xy + wz, 1.0 - (xx + zz), yz - wx,
            xz - wy, yz + wx, 1.0 - (xx + yy))


def _propagate(p, v, q, r, f, w, dt: float):
    """Float kernel of :func:`propagate_nominal`: 3-, 4- and 9-sequences in, tuples out.
    (:func:`_rotate` and :func:`_rotmat` written out: this runs at the IMU rate.)"""
    # q_k+1 = q_k * Exp(w dt), Exp(rv) = (cos(|rv|/2), sin(|rv|/2) rv/|rv|) (Sola eq. 101)
    x, y, z = w
    x, y, z = x * dt, y * dt, z * dt
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        bw, s = 1.0, 0.5
    else:
        bw, s = math.cos(0.5 * angle), math.sin(0.5 * angle) / angle
    bx, by, bz = x * s, y * s, z * s
    aw, ax, ay, az = q
    qw = aw * bw - ax * bx - ay * by - az * bz  # Hamilton product, then normalised
    qx = aw * bx + ax * bw + ay * bz - az * by
    qy = aw * by - ax * bz + ay * bw + az * bx
    qz = aw * bz + ax * by - ay * bx + az * bw
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
    # R_k+1 = R(q_k+1) (as _rotmat)
    x2, y2, z2 = qx + qx, qy + qy, qz + qz
    xx, yy, zz, xy, xz, yz = qx * x2, qy * y2, qz * z2, qx * y2, qx * z2, qy * z2
    wx, wy, wz = qw * x2, qw * y2, qw * z2
    b00, b01, b02 = 1.0 - (yy + zz), xy - wz, xz + wy
    b10, b11, b12 = xy + wz, 1.0 - (xx + zz), yz - wx
    b20, b21, b22 = xz - wy, yz + wx, 1.0 - (xx + yy)
    # a = 1/2 (R_k + R_k+1) f + g
    fx, fy, fz = f
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = r
    an = 0.5 * ((a00 + b00) * fx + (a01 + b01) * fy + (a02 + b02) * fz)
    ae = 0.5 * ((a10 + b10) * fx + (a11 + b11) * fy + (a12 + b12) * fz)
    ad = 0.5 * ((a20 + b20) * fx + (a21 + b21) * fy + (a22 + b22) * fz) + GRAVITY_MPS2
    # p_k+1 = p_k + v_k dt + 1/2 a dt^2 ;  v_k+1 = v_k + a dt
    pn, pe, pd = p
    vn, ve, vd = v
    h = 0.5 * dt
    return ((pn + (vn + h * an) * dt, pe + (ve + h * ae) * dt, pd + (vd + h * ad) * dt),
            (vn + an * dt, ve + ae * dt, vd + ad * dt), (qw, qx, qy, qz),
            (b00, b01, b02, b10, b11, b12, b20, b21, b22))


def propagate_nominal(p: np.ndarray, v: np.ndarray, q: np.ndarray, r: np.ndarray,
                      accel_frd_mps2: np.ndarray, rates_frd_radps: np.ndarray,
                      dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One IMU step of the nominal kinematics with bias-corrected inputs; ``r = R(q)``.

    Returns new arrays (p, v, q, R(q)); the inputs are not modified."""
    p1, v1, q1, r1 = _propagate(_floats(p), _floats(v), _floats(q),
                                np.asarray(r, dtype=float).ravel().tolist(),
                                _floats(accel_frd_mps2), _floats(rates_frd_radps), float(dt_s))
    return np.array(p1), np.array(v1), np.array(q1), np.array(r1).reshape(3, 3)


def _transition_entries(r, f, w, dt: float) -> list[float]:
    """The IMU-dependent entries of F = I + A dt (order of ``_F_IDX``); ``r`` 9 floats."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    fx, fy, fz = f
    wx, wy, wz = w
    m = -dt
    return [
        # F[VEL, ATT]: dv <- dv - R [f]x dtheta dt. Column j of R [f]x is R (f x e_j):
        #   f x e_0 = (0, fz, -fy),  f x e_1 = (-fz, 0, fx),  f x e_2 = (fy, -fx, 0)
        m * (r01 * fz - r02 * fy), m * (r02 * fx - r00 * fz), m * (r00 * fy - r01 * fx),
        m * (r11 * fz - r12 * fy), m * (r12 * fx - r10 * fz), m * (r10 * fy - r11 * fx),
        m * (r21 * fz - r22 * fy), m * (r22 * fx - r20 * fz), m * (r20 * fy - r21 * fx),
        # F[VEL, ACC_B]: dv <- dv - R db_a dt
        m * r00, m * r01, m * r02, m * r10, m * r11, m * r12, m * r20, m * r21, m * r22,
        # F[ATT, ATT]: dtheta <- (I - [w]x dt) dtheta, [w]x = [[0 -wz wy] [wz 0 -wx] [-wy wx 0]]
        1.0, wz * dt, m * wy, m * wz, 1.0, wx * dt, wy * dt, m * wx, 1.0,
        # diag F[POS, VEL]: dp <- dp + dv dt ;  diag F[ATT, GYR_B]: dtheta <- dtheta - db_g dt
        dt, dt, dt, m, m, m]


def error_transition(r: np.ndarray, accel_frd_mps2: np.ndarray, rates_frd_radps: np.ndarray,
                     dt_s: float, out: np.ndarray | None = None) -> np.ndarray:
    """F = I + A dt of the error state (module docstring). ``out`` (22x22, C-contiguous), if
    given, must hold an identity outside the blocks written here (a previous result
    qualifies)."""
    f = np.eye(N_STATES) if out is None else out
    f.reshape(-1)[_F_IDX] = _transition_entries(
        np.asarray(r, dtype=float).ravel().tolist(), _floats(accel_frd_mps2),
        _floats(rates_frd_radps), float(dt_s))
    return f


def _add3(a, b) -> tuple[float, float, float]:
    return a[0] + b[0], a[1] + b[1], a[2] + b[2]


# --------------------------------------------------------------------------- the filter
class ErrorStateEkf:
    """The filter. ``predict`` per IMU sample; ``fuse_*`` per measurement; times in us.

    The nominal state lives in tuples of floats (``_p``, ``_v``, ``_q``, ``_r`` 9 floats
    row-major, ``_rates``, ``_acc_b``, ``_gyr_b``, ``_mag_e``, ``_mag_b``; replaced, never
    modified, so they may be kept: the state history and the estimator's output read them);
    the properties :attr:`p`, :attr:`v`, :attr:`q`, :attr:`r`, :attr:`rates`, :attr:`acc_b`,
    :attr:`gyr_b`, :attr:`mag_e`, :attr:`mag_b` give them as new arrays.
    """

    def __init__(self, cfg: EkfConfig, time_us: int, quat_wxyz: np.ndarray,
                 gyro_bias_frd_radps: np.ndarray, gyro_bias_std_radps: float,
                 mag_field_ned_gauss: np.ndarray, position_ned_m: np.ndarray | None = None,
                 velocity_ned_mps: np.ndarray | None = None):
        self.cfg = cfg
        self._q_density_sq = cfg.density_sq()
        self._q_dt = None  # the dt that kf.Q was last computed for
        self.time_us = int(time_us)
        zero = (0.0, 0.0, 0.0)
        self._p = zero if position_ned_m is None else tuple(_floats(position_ned_m))
        self._v = zero if velocity_ned_mps is None else tuple(_floats(velocity_ned_mps))
        q = _floats(quat_wxyz)
        n = math.sqrt(sum(x * x for x in q))
        if n == 0.0:
            raise ValueError("zero quaternion")
        self._q = tuple(x / n for x in q)
        self._r = _rotmat(self._q)
        self._acc_b = zero
        self._gyr_b = tuple(_floats(gyro_bias_frd_radps))
        self.baro_b = 0.0
        self._mag_e = tuple(_floats(mag_field_ned_gauss))
        self._mag_b = zero
        self._rates = zero  # latest bias-corrected gyro

        std = np.zeros(N_STATES)
        std[POS], std[VEL] = INIT_POS_STD_M, INIT_VEL_STD_MPS
        std[ATT] = (INIT_TILT_STD_RAD, INIT_TILT_STD_RAD, INIT_YAW_STD_RAD)
        std[ACC_B], std[GYR_B] = INIT_ACC_B_STD_MPS2, gyro_bias_std_radps
        std[BARO_B] = INIT_BARO_B_STD_M
        std[MAG_E], std[MAG_B] = INIT_MAG_E_STD_GAUSS, INIT_MAG_B_STD_GAUSS
        self.kf = KalmanFilter(dim_x=N_STATES, dim_z=1)
        self.kf.inv = _inverse
        self.kf.P = np.diag(std ** 2)
        self.kf.Q = np.zeros((N_STATES, N_STATES))
        self.kf.F = np.eye(N_STATES)
        self._x0 = self.kf.x  # filterpy's zero state
        self._r_mats = {k: np.zeros((k, k)) for k in range(1, 7)}  # R of each size, _fuse
        self._f_flat = self.kf.F.reshape(-1)  # a view: F's IMU-dependent entries go here
        self._h_mag = np.zeros((3, N_STATES))  # compass Jacobian; H[:, MAG_B] = I is constant
        self._h_mag[:, MAG_B] = _I3
        self._h_mag_flat = self._h_mag.reshape(-1)

        self.cov_version = 0  # incremented whenever P changes (for caching its summaries)
        self.history = StateHistory(HISTORY_LEN)
        self.history.append(self.time_us, self._p, self._v)
        self._n_predict = 0  # covariance predictions
        self._dt_sum = 0.0  # since the last covariance prediction
        self._n_sum = 0  # IMU samples since then, and the sums of their w and f
        self._sum_w = zero
        self._sum_f = zero

    # ------------------------------------------------------------------ nominal state
    p = property(lambda self: np.array(self._p), doc="position NED (m), a new array")
    v = property(lambda self: np.array(self._v), doc="velocity NED (m/s)")
    q = property(lambda self: np.array(self._q), doc="attitude w-x-y-z, body FRD -> NED")
    r = property(lambda self: np.array(self._r).reshape(3, 3), doc="R(q), (3, 3)")
    rates = property(lambda self: np.array(self._rates), doc="latest bias-corrected gyro")
    acc_b = property(lambda self: np.array(self._acc_b), doc="accelerometer bias FRD")
    gyr_b = property(lambda self: np.array(self._gyr_b), doc="gyro bias FRD")
    mag_e = property(lambda self: np.array(self._mag_e), doc="earth field NED (gauss)")
    mag_b = property(lambda self: np.array(self._mag_b), doc="compass bias FRD (gauss)")

    def correlate_alignment(self, sensitivity: np.ndarray, declination_std_rad: float) -> None:
        """Initial attitude and earth-field covariance from the alignment's sensitivity.

        The alignment was computed from readings that include the (unknown) accelerometer and
        compass biases and from a declination that may be off; with ``J`` their Jacobian
        (:func:`autopilot.estimator.alignment.alignment_sensitivity`) the errors are::

            (dtheta, dm_e) = -J (db_a, dm_b, dD)

        so ``P`` gets ``J S J'`` for the attitude and field block and ``-J S`` for its
        correlation with the bias states, ``S`` the biases' prior covariance."""
        p = self.kf.P
        s = np.diag(np.concatenate([np.diag(p)[ACC_B], np.diag(p)[MAG_B],
                                    [declination_std_rad ** 2]]))
        g = -np.asarray(sensitivity, dtype=float)  # (6, 7): (dtheta, dm_e) per source
        err = np.r_[ATT, MAG_E]  # the errors the alignment made
        src = np.r_[ACC_B, MAG_B]  # the biases that made them
        block = g @ s @ g.T
        block[np.diag_indices(6)] += np.array([ALIGN_TILT_FLOOR_RAD ** 2] * 3
                                              + [ALIGN_FIELD_FLOOR_GAUSS ** 2] * 3)
        p[np.ix_(err, err)] = block
        cross = (g @ s)[:, :6]
        p[np.ix_(err, src)] = cross
        p[np.ix_(src, err)] = cross.T
        self.cov_version += 1

    def set_config(self, cfg: EkfConfig) -> None:
        self.cfg = cfg
        self._q_density_sq = cfg.density_sq()
        self._q_dt = None

    # ------------------------------------------------------------------ prediction
    def predict(self, time_us: int, accel_frd_mps2: np.ndarray,
                gyro_frd_radps: np.ndarray) -> bool:
        """Propagate to ``time_us``. Returns True when the covariance was predicted too."""
        dt = (time_us - self.time_us) * 1e-6
        if dt <= 0.0:
            return False
        if dt > MAX_IMU_DT_S:
            dt = MAX_IMU_DT_S
        self.time_us = time_us
        ax, ay, az = (accel_frd_mps2.tolist() if isinstance(accel_frd_mps2, np.ndarray)
                      else _floats(accel_frd_mps2))
        gx, gy, gz = (gyro_frd_radps.tolist() if isinstance(gyro_frd_radps, np.ndarray)
                      else _floats(gyro_frd_radps))
        bax, bay, baz = self._acc_b
        bgx, bgy, bgz = self._gyr_b
        # w = w_m - b_g ;  f = a_m - b_a
        wx, wy, wz = w = self._rates = (gx - bgx, gy - bgy, gz - bgz)
        fx, fy, fz = f = (ax - bax, ay - bay, az - baz)
        p, v, self._q, self._r = _propagate(self._p, self._v, self._q, self._r, f, w, dt)
        self._p, self._v = p, v
        h = self.history  # StateHistory.append, written out
        h.entries.append((time_us, p, v, h.corr_p, h.corr_v))
        swx, swy, swz = self._sum_w
        sfx, sfy, sfz = self._sum_f
        self._sum_w = (swx + wx, swy + wy, swz + wz)
        self._sum_f = (sfx + fx, sfy + fy, sfz + fz)
        self._n_sum += 1
        self._dt_sum += dt
        if self._dt_sum * 1e6 < self.cfg.predict_period_us:
            return False
        self._predict_covariance()
        return True

    def _predict_covariance(self) -> None:
        dt, n = self._dt_sum, self._n_sum
        kf = self.kf
        # F = I + A dt with the mean w and f since the last prediction (written in place:
        # the rest of kf.F stays the identity)
        sw, sf = self._sum_w, self._sum_f
        self._f_flat[_F_IDX] = _transition_entries(
            self._r, (sf[0] / n, sf[1] / n, sf[2] / n), (sw[0] / n, sw[1] / n, sw[2] / n), dt)
        if dt != self._q_dt:  # Q = diag(density_sq dt); dt is the same period nearly always
            kf.Q.flat[::N_STATES + 1] = self._q_density_sq * dt
            self._q_dt = dt
        kf.predict()  # P <- F P F' + Q; x stays zero: F @ 0
        self._n_predict += 1
        if self._n_predict % SYMMETRIZE_EVERY == 0:
            p = kf.P  # P <- (P + P') / 2, in place (kf.P is a new array after predict)
            p += p.T
            p *= 0.5
        self.cov_version += 1
        self._dt_sum = 0.0
        self._n_sum = 0
        self._sum_w = self._sum_f = (0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ corrections
    def _fuse(self, y, h: np.ndarray, r_diag) -> None:
        """Kalman update (filterpy) of the error state with innovation ``y = z - h(x)``, then
        inject the estimate.

        With ``x_error = 0``, filterpy's ``y = z - H x`` is the innovation and ``x <- K y``
        the error estimate; filterpy's covariance update is the Joseph form."""
        kf = self.kf
        r = self._r_mats[len(r_diag)]  # R = diag(r_diag), in the matrix kept for its size
        r.flat[::len(r_diag) + 1] = r_diag
        kf.update(np.array(y, dtype=float)[:, None], R=r, H=h)
        dx = kf.x.ravel().tolist()
        kf.x = self._x0  # back to zero (filterpy replaces x, it never writes into it)
        self.cov_version += 1
        self._inject(dx)

    def _fuse_sequential(self, h: np.ndarray, y, r, ph0: np.ndarray, s0: float) -> None:
        """Scalar Kalman updates of the error state, one per row of ``h`` (k, 22), with
        innovations ``y = z - h(x)`` and independent noise variances ``r`` (k floats);
        ``ph0 = P h_0'`` and ``s0 = h_0 P h_0' + r_0`` of the first row, which the gate has
        computed already.

        For one row ``h`` the algebra is filterpy's ``update`` written for a scalar::

            s  = h P h' + r                                innovation variance
            K  = P h' / s                                  (22,)
            dx <- dx + K (y - h dx)                        (error state, zero at the start)
            P  <- (I - K h) P (I - K h)' + K r K'          (Joseph form)
                =  P - K (h P) - (P h') K' + K s K'        (expanded, exact for any K)
                =  P + M + M',   M = K (s K / 2 - P h')'

        so the Joseph form costs one outer product (O(n^2)) instead of filterpy's O(n^3)
        products of ``I - K H``, and keeps a symmetric P exactly symmetric. With independent
        noise (diagonal R) the rows may be fused one after another (the textbook sequential
        update, as EKF2 fuses its compass axes): the linear measurement's posterior is that of
        the joint update, ``y - h dx`` being the innovation against the state already corrected
        by the previous rows. The error state is injected once, at the end."""
        p = self.kf.P
        dx = None
        for hi, yi, ri in zip(h, y, r):
            if dx is None:
                ph, s = ph0, s0
                k = ph / s
                dx = k * yi
            else:
                ph = p @ hi  # P h' (P symmetric)
                s = float(hi @ ph) + ri
                k = ph / s
                dx += k * (yi - float(hi @ dx))
            m = np.multiply.outer(k, (0.5 * s) * k - ph)  # M = K (s K / 2 - P h')'
            m += m.T  # M + M', exactly symmetric (a + b == b + a)
            p += m  # P <- P + M + M'
        self.cov_version += 1
        self._inject(dx.tolist())

    def _inject(self, dx: list[float]) -> None:
        # Sola eq. 282: p += dp, v += dv, q = q * Exp(dtheta), biases += dbias
        (dpn, dpe, dpd, dvn, dve, dvd, tx, ty, tz, dan, dae, dad, dgn, dge, dgd, dbh,
         den, dee, ded, dmx, dmy, dmz) = dx
        p, v, ab, gb = self._p, self._v, self._acc_b, self._gyr_b
        me, mb = self._mag_e, self._mag_b
        self._p = (p[0] + dpn, p[1] + dpe, p[2] + dpd)
        self._v = (v[0] + dvn, v[1] + dve, v[2] + dvd)
        self.history.correct((dpn, dpe, dpd), (dvn, dve, dvd))
        self._q = _rotate(self._q, tx, ty, tz)
        self._r = _rotmat(self._q)
        self._acc_b = (ab[0] + dan, ab[1] + dae, ab[2] + dad)
        self._gyr_b = (gb[0] + dgn, gb[1] + dge, gb[2] + dgd)
        self.baro_b += dbh
        self._mag_e = (me[0] + den, me[1] + dee, me[2] + ded)
        self._mag_b = (mb[0] + dmx, mb[1] + dmy, mb[2] + dmz)
        # Sola eq. 287: P <- G P G', G = I - [dtheta/2]x on the attitude block. Below
        # RESET_JACOBIAN_MIN_RAD G differs from I by under 0.05 %: skipped (EKF2 never applies it).
        if tx * tx + ty * ty + tz * tz > RESET_JACOBIAN_MIN_RAD ** 2:
            g = _I3 - skew((0.5 * tx, 0.5 * ty, 0.5 * tz))
            p = self.kf.P
            p[ATT, :] = g @ p[ATT, :]
            p[:, ATT] = p[:, ATT] @ g.T

    def _state_at(self, time_us: int):
        """(p, v, in_range) as float tuples at a past time: the history, corrected."""
        if time_us >= self.time_us:
            return self._p, self._v, True
        got = self.history.at(time_us)
        if got is None:
            return self._p, self._v, False
        return got

    def state_at(self, time_us: int) -> tuple[np.ndarray, np.ndarray, bool]:
        """Nominal (p, v) at a past time from the history, with the corrections since."""
        p, v, ok = self._state_at(time_us)
        return np.array(p, dtype=float), np.array(v, dtype=float), ok

    def fuse_gps(self, time_valid_us: int, position_ned_m: np.ndarray,
                 velocity_ned_mps: np.ndarray, pos_std_h_m: float, pos_std_v_m: float,
                 vel_std_mps: float, pos_gate_sd: float, vel_gate_sd: float,
                 fuse_height: bool = True) -> GpsFusion:
        """GPS position and velocity valid at ``time_valid_us``. Horizontal position, vertical
        position and velocity are gated separately (EKF2); the accepted groups are fused as
        one filterpy update (all six axes in the usual case). With ``fuse_height`` False (the
        barometer is the height reference) the vertical position is tested but not fused."""
        p_t, v_t, in_range = self._state_at(time_valid_us)
        # y = z - h(x) = (p, v)_GPS - (p, v)(t_v)
        pn, pe, pd = _floats(position_ned_m)
        vn, ve, vd = _floats(velocity_ned_mps)
        y = (pn - p_t[0], pe - p_t[1], pd - p_t[2], vn - v_t[0], ve - v_t[1], vd - v_t[2])
        rh, rv, rvel = pos_std_h_m * pos_std_h_m, pos_std_v_m * pos_std_v_m, vel_std_mps ** 2
        r_diag = (rh, rh, rv, rvel, rvel, rvel)
        # S = diag(H P H') + R; with H the first six rows of I, diag(H P H') = diag(P)[:6]
        d0, d1, d2, d3, d4, d5 = self.kf.P.take(_DIAG6_IDX).tolist()
        s = (d0 + rh, d1 + rh, d2 + rv, d3 + rvel, d4 + rvel, d5 + rvel)
        ratio = [innovation_test_ratio(y[i], s[i], pos_gate_sd if i < 3 else vel_gate_sd)
                 for i in range(6)]
        # a group is fused when every axis of it lies inside its gate
        r_h, r_v, r_vel = max(ratio[0], ratio[1]), ratio[2], max(ratio[3], ratio[4], ratio[5])
        ok = (r_h <= 1.0, r_v <= 1.0, r_vel <= 1.0)
        result = GpsFusion(Fusion(y[0:2], s[0:2], r_h, ok[0]), Fusion(y[2:3], s[2:3], r_v, ok[1]),
                           Fusion(y[3:6], s[3:6], r_vel, ok[2]), in_range)
        if not fuse_height:
            ok = (ok[0], False, ok[2])
        if all(ok):
            self._fuse(y, _H_GPS, r_diag)
        elif any(ok):
            fuse = [i for rows, fused in zip(_GPS_GROUPS, ok) if fused for i in rows]
            self._fuse([y[i] for i in fuse], _H_GPS[fuse], [r_diag[i] for i in fuse])
        return result

    def fuse_baro(self, time_valid_us: int, height_m: float, std_m: float,
                  gate_sd: float) -> Fusion:
        """Barometric height above the origin: ``z = -p_d + b_h``; a scalar update
        (:meth:`_fuse_sequential`)."""
        p_t, _v, _ok = self._state_at(time_valid_us)
        y = float(height_m) - (-p_t[2] + self.baro_b)
        r = std_m * std_m
        # S = h P h' + r, h = -e_2' + e_15': h (P h') = (P h')_15 - (P h')_2
        ph = self.kf.P @ _H_BARO_ROW
        s = float(ph[BARO_B] - ph[2]) + r
        ratio = innovation_test_ratio(y, s, gate_sd)
        ok = ratio <= 1.0
        if ok:
            self._fuse_sequential(_H_BARO, (y,), (r,), ph, s)
        return Fusion((y,), (s,), ratio, ok)

    def fuse_mag(self, field_frd_gauss: np.ndarray, std_gauss: float,
                 gate_sd: float) -> Fusion:
        """3-axis compass: ``z = R' m_e + m_b``; all axes fused or none. The axes have
        independent noise: three scalar updates (:meth:`_fuse_sequential`)."""
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self._r
        en, ee, ed = self._mag_e
        # m_body = R' m_e
        mx = r00 * en + r10 * ee + r20 * ed
        my = r01 * en + r11 * ee + r21 * ed
        mz = r02 * en + r12 * ee + r22 * ed
        bx, by, bz = self._mag_b
        zx, zy, zz = _floats(field_frd_gauss)
        y = (zx - (mx + bx), zy - (my + by), zz - (mz + bz))
        # H = [0 0 [m_body]x 0 0 0 R' I]: R(q Exp(dth))' m = R' m + [R' m]x dth; the constant
        # H[:, MAG_B] = I was set once.
        h = self._h_mag
        self._h_mag_flat[_H_MAG_IDX] = (0.0, -mz, my, r00, r10, r20,
                                        mz, 0.0, -mx, r01, r11, r21,
                                        -my, mx, 0.0, r02, r12, r22)
        r = std_gauss * std_gauss
        # S = diag(H P H') + R, from the columns P h_i' of P H'
        ph = self.kf.P @ h.T
        sx, sy, sz = (ph.T * h).sum(axis=1).tolist()
        s = (sx + r, sy + r, sz + r)
        ratio = max(innovation_test_ratio(y[0], s[0], gate_sd),
                    innovation_test_ratio(y[1], s[1], gate_sd),
                    innovation_test_ratio(y[2], s[2], gate_sd))
        ok = ratio <= 1.0
        if ok:
            self._fuse_sequential(h, y, (r, r, r), ph[:, 0], s[0])
        return Fusion(y, s, ratio, ok)

    def fuse_fake_position(self, position_ne_m: np.ndarray, std_m: float) -> None:
        """Without aiding, hold the horizontal position (EKF2's fake position fusion)."""
        n, e = _floats(position_ne_m)
        self._fuse((n - self._p[0], e - self._p[1]), _H_POS_NE, (std_m * std_m,) * 2)

    # ------------------------------------------------------------------ resets
    def _reset_covariance(self, idx: list[int], var: float) -> None:
        p = self.kf.P
        p[idx, :] = 0.0
        p[:, idx] = 0.0
        p[idx, idx] = var
        self.cov_version += 1

    def reset_position(self, delta_ned_m: np.ndarray, axes: list[int], var: float) -> None:
        """Jump the position by ``delta`` on ``axes`` (0 N, 1 E, 2 D); their variance ``var``."""
        delta = _floats(delta_ned_m)
        d = [delta[i] if i in axes else 0.0 for i in range(3)]
        self._p = _add3(self._p, d)
        self.history.correct(dp=d)
        self._reset_covariance(list(axes), var)

    def reset_velocity(self, delta_ned_mps: np.ndarray, var: float) -> None:
        d = _floats(delta_ned_mps)
        self._v = _add3(self._v, d)
        self.history.correct(dv=d)
        self._reset_covariance([3, 4, 5], var)

    def reset_baro_offset(self, offset_m: float, var: float) -> None:
        self.baro_b = float(offset_m)
        self._reset_covariance([BARO_B], var)

    def shift_frame(self, offset_ned_m: np.ndarray) -> None:
        """A new origin: every position moves by ``offset`` (no covariance change)."""
        d = _floats(offset_ned_m)
        self._p = _add3(self._p, d)
        self.history.correct(dp=d)

    # ------------------------------------------------------------------ uncertainty
    def std_summary(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """(position std NED, velocity std NED, attitude std about the NED axes) as floats:
        :meth:`position_std`, :meth:`velocity_std`, :meth:`attitude_std_ned` in one pass."""
        sqrt = math.sqrt
        d0, d1, d2, d3, d4, d5, a, b, c, e, f, i = self.kf.P.take(_SUMMARY_IDX).tolist()
        pos = (sqrt(max(d0, 0.0)), sqrt(max(d1, 0.0)), sqrt(max(d2, 0.0)))
        vel = (sqrt(max(d3, 0.0)), sqrt(max(d4, 0.0)), sqrt(max(d5, 0.0)))
        # (R P_att R')_kk = r_k' P_att r_k for row r_k of R; P_att = [[a b c] [b e f] [c f i]]
        x0, y0, z0, x1, y1, z1, x2, y2, z2 = self._r
        v0 = (a * x0 * x0 + e * y0 * y0 + i * z0 * z0
              + 2.0 * (b * x0 * y0 + c * x0 * z0 + f * y0 * z0))
        v1 = (a * x1 * x1 + e * y1 * y1 + i * z1 * z1
              + 2.0 * (b * x1 * y1 + c * x1 * z1 + f * y1 * z1))
        v2 = (a * x2 * x2 + e * y2 * y2 + i * z2 * z2
              + 2.0 * (b * x2 * y2 + c * x2 * z2 + f * y2 * z2))
        return pos, vel, (sqrt(max(v0, 0.0)), sqrt(max(v1, 0.0)), sqrt(max(v2, 0.0)))

    def position_std(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.kf.P)[POS], 0.0))

    def velocity_std(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.kf.P)[VEL], 0.0))

    def attitude_std_ned(self) -> np.ndarray:
        """(3,) std of the attitude error about the NED axes: roll-ish, pitch-ish, yaw."""
        r = self.r
        p_w = r @ self.kf.P[ATT, ATT] @ r.T
        return np.sqrt(np.maximum(np.diag(p_w), 0.0))
