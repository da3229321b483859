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

and on the covariance every ``predict_period_us`` (about 100 Hz, like EKF2's filter update)
with the mean rates and specific force of the samples since (Sola eq. 269, first order)::

    ddp/dt  = dv
    ddv/dt  = -R [f]x dtheta - R db_a - R a_n
    dtheta' = -[w]x dtheta - db_g - w_n
    biases, baro offset, earth field: random walks

    P <- F P F' + Q,   F = I + A dt,  Q = diag(sigma_i^2 dt)   (continuous densities)

Corrections are filterpy's ``KalmanFilter.update`` (gain and Joseph-form covariance) on the
error state. With the error state at zero before each update, the linearised measurement of
an error-state EKF, ``z - h(x_nominal) = H dx + noise``, is a linear Kalman update whose
measurement is the innovation and whose ``H`` is the Jacobian of ``h``; the posterior ``x``
*is* the error estimate. It is injected into the nominal state (Sola eq. 282) and the
covariance is reset for the attitude part (Sola eq. 287: ``P <- G P G'``,
``G = I - [dtheta/2]x``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from missions.frames import GRAVITY_MPS2, quat_multiply, quat_normalize, quat_to_rotmat
from autopilot.estimator.gating import innovation_test_ratios, passes
from autopilot.estimator.history import StateHistory

N_STATES = 22
POS, VEL, ATT = slice(0, 3), slice(3, 6), slice(6, 9)
ACC_B, GYR_B = slice(9, 12), slice(12, 15)
BARO_B = 15
MAG_E, MAG_B = slice(16, 19), slice(19, 22)

G_NED_MPS2 = np.array([0.0, 0.0, GRAVITY_MPS2])
_I3 = np.eye(3)
_DP_DV = (np.arange(0, 3), np.arange(3, 6))  # indices of the diagonal of the F[POS, VEL] block
_DTH_DBG = (np.arange(6, 9), np.arange(12, 15))  # and of F[ATT, GYR_B]
# Constant measurement Jacobians.
_H_GPS = np.eye(6, N_STATES)  # z = (p, v) + noise
_H_BARO = np.zeros((1, N_STATES))
_H_BARO[0, 2], _H_BARO[0, BARO_B] = -1.0, 1.0  # z = -p_d + b_h + noise
_H_POS_NE = np.eye(2, N_STATES)  # z = (p_n, p_e) + noise
_GPS_GROUPS = ((0, 1), (2,), (3, 4, 5))  # horizontal position, vertical position, velocity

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


@dataclass(frozen=True)
class EkfConfig:
    """Process noise as continuous white-noise densities, and the covariance update period."""
    predict_period_us: int = 10_000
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
    innovation: np.ndarray  # (k,) z - h(x)
    innovation_var: np.ndarray  # (k,) diagonal of H P H' + R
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
    """S^-1 for filterpy: a division for one axis, numpy otherwise (S is at most 6x6)."""
    if s.shape == (1, 1):
        return np.array([[1.0 / s[0, 0]]])
    return np.linalg.inv(s)


def skew(v) -> np.ndarray:
    """[v]x, so that skew(a) @ b = a x b."""
    x, y, z = v.tolist() if isinstance(v, np.ndarray) else v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def quat_from_rotvec(rv) -> np.ndarray:
    """Exp of a rotation vector (rad) as a w-x-y-z quaternion (Sola eq. 101)."""
    x, y, z = rv.tolist() if isinstance(rv, np.ndarray) else rv
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return np.array([1.0, 0.5 * x, 0.5 * y, 0.5 * z])
    s = math.sin(0.5 * angle) / angle
    return np.array([math.cos(0.5 * angle), x * s, y * s, z * s])


def propagate_nominal(p: np.ndarray, v: np.ndarray, q: np.ndarray, r: np.ndarray,
                      accel_frd_mps2: np.ndarray, rates_frd_radps: np.ndarray,
                      dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One IMU step of the nominal kinematics with bias-corrected inputs; ``r = R(q)``.

    Returns new arrays (p, v, q, R(q)); the inputs are not modified."""
    # q_k+1 = q_k * Exp(w dt)
    q1 = quat_normalize(quat_multiply(q, quat_from_rotvec(rates_frd_radps * dt_s)))
    r1 = quat_to_rotmat(q1)
    # a = 1/2 (R_k + R_k+1) f + g
    a = 0.5 * ((r + r1) @ accel_frd_mps2) + G_NED_MPS2
    # p_k+1 = p_k + v_k dt + 1/2 a dt^2 ;  v_k+1 = v_k + a dt
    return p + (v + (0.5 * dt_s) * a) * dt_s, v + a * dt_s, q1, r1


def error_transition(r: np.ndarray, accel_frd_mps2: np.ndarray, rates_frd_radps: np.ndarray,
                     dt_s: float, out: np.ndarray | None = None) -> np.ndarray:
    """F = I + A dt of the error state (module docstring). ``out`` (22x22), if given, must
    hold an identity outside the blocks written here (a previous result qualifies)."""
    f = np.eye(N_STATES) if out is None else out
    f[_DP_DV] = dt_s  # dp <- dp + dv dt
    f[_DTH_DBG] = -dt_s  # dtheta <- dtheta - db_g dt
    f[VEL, ATT] = (r @ skew(accel_frd_mps2)) * -dt_s  # dv <- dv - R [f]x dtheta dt
    f[VEL, ACC_B] = r * -dt_s  # dv <- dv - R db_a dt
    f[ATT, ATT] = _I3 - skew(rates_frd_radps) * dt_s  # dtheta <- (I - [w]x dt) dtheta
    return f


# --------------------------------------------------------------------------- the filter
class ErrorStateEkf:
    """The filter. ``predict`` per IMU sample; ``fuse_*`` per measurement; times in us."""

    def __init__(self, cfg: EkfConfig, time_us: int, quat_wxyz: np.ndarray,
                 gyro_bias_frd_radps: np.ndarray, gyro_bias_std_radps: float,
                 mag_field_ned_gauss: np.ndarray, position_ned_m: np.ndarray | None = None,
                 velocity_ned_mps: np.ndarray | None = None):
        self.cfg = cfg
        self._q_density_sq = cfg.density_sq()
        self.time_us = int(time_us)
        self.p = np.zeros(3) if position_ned_m is None else np.array(position_ned_m, float)
        self.v = np.zeros(3) if velocity_ned_mps is None else np.array(velocity_ned_mps, float)
        self.q = quat_normalize(np.array(quat_wxyz, float))
        self.r = quat_to_rotmat(self.q)
        self.acc_b = np.zeros(3)
        self.gyr_b = np.array(gyro_bias_frd_radps, float)
        self.baro_b = 0.0
        self.mag_e = np.array(mag_field_ned_gauss, float)
        self.mag_b = np.zeros(3)
        self.rates = np.zeros(3)  # latest bias-corrected gyro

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

        self.cov_version = 0  # incremented whenever P changes (for caching its summaries)
        self.history = StateHistory(HISTORY_LEN)
        self.history.append(self.time_us, self.p, self.v)
        self._dt_sum = 0.0  # since the last covariance prediction
        self._n_sum = 0  # IMU samples since then, and the sums of their w and f
        self._sum_w = np.zeros(3)
        self._sum_f = np.zeros(3)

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
        w = gyro_frd_radps - self.gyr_b
        f = accel_frd_mps2 - self.acc_b
        self.rates = w
        self.p, self.v, self.q, self.r = propagate_nominal(self.p, self.v, self.q, self.r,
                                                           f, w, dt)
        self.history.append(time_us, self.p, self.v)
        self._sum_w += w
        self._sum_f += f
        self._n_sum += 1
        self._dt_sum += dt
        if self._dt_sum * 1e6 < self.cfg.predict_period_us:
            return False
        self._predict_covariance()
        return True

    def _predict_covariance(self) -> None:
        dt, n = self._dt_sum, self._n_sum
        kf = self.kf
        kf.F = error_transition(self.r, self._sum_f / n, self._sum_w / n, dt, out=kf.F)
        kf.Q.flat[::N_STATES + 1] = self._q_density_sq * dt
        kf.predict()  # x stays zero: F @ 0
        kf.P = 0.5 * (kf.P + kf.P.T)
        self.cov_version += 1
        self._dt_sum = 0.0
        self._n_sum = 0
        self._sum_w[:] = 0.0
        self._sum_f[:] = 0.0

    # ------------------------------------------------------------------ corrections
    def _gate(self, y: np.ndarray, h: np.ndarray, r_diag: np.ndarray,
              gate_sd: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-axis (S diagonal, test ratios) for innovation ``y`` of rows ``h``."""
        s = ((h @ self.kf.P) * h).sum(axis=1) + r_diag  # diag(H P H') + R
        return s, innovation_test_ratios(y, s, gate_sd)

    def _fuse(self, z: np.ndarray, hx: np.ndarray, h: np.ndarray, r_diag: np.ndarray) -> None:
        """Kalman update (filterpy) of the error state, then inject the estimate.

        ``y = z - h(x)`` is the innovation; with ``x_error = 0``, filterpy's
        ``y = z - H x`` is the same and ``x <- K y`` the error estimate."""
        kf = self.kf
        kf.update((z - hx).reshape(-1, 1), R=np.diag(r_diag), H=h)
        dx = kf.x[:, 0].copy()
        kf.x[:] = 0.0
        self.cov_version += 1
        self._inject(dx)

    def _inject(self, dx: np.ndarray) -> None:
        # Sola eq. 282: p += dp, v += dv, q = q * Exp(dtheta), biases += dbias
        dp, dv, dth = dx[POS], dx[VEL], dx[ATT]
        self.p = self.p + dp
        self.v = self.v + dv
        self.history.correct(dp, dv)
        self.q = quat_normalize(quat_multiply(self.q, quat_from_rotvec(dth)))
        self.r = quat_to_rotmat(self.q)
        self.acc_b = self.acc_b + dx[ACC_B]
        self.gyr_b = self.gyr_b + dx[GYR_B]
        self.baro_b += float(dx[BARO_B])
        self.mag_e = self.mag_e + dx[MAG_E]
        self.mag_b = self.mag_b + dx[MAG_B]
        # Sola eq. 287: P <- G P G', G = I - [dtheta/2]x on the attitude block. Below
        # RESET_JACOBIAN_MIN_RAD G differs from I by under 0.05 %: skipped (EKF2 never applies it).
        if float(dth @ dth) > RESET_JACOBIAN_MIN_RAD ** 2:
            g = _I3 - skew(0.5 * dth)
            p = self.kf.P
            p[ATT, :] = g @ p[ATT, :]
            p[:, ATT] = p[:, ATT] @ g.T

    def state_at(self, time_us: int) -> tuple[np.ndarray, np.ndarray, bool]:
        """Nominal (p, v) at a past time from the history, with the corrections since."""
        if time_us >= self.time_us:
            return self.p, self.v, True
        got = self.history.at(time_us)
        if got is None:
            return self.p, self.v, False
        return got

    def fuse_gps(self, time_valid_us: int, position_ned_m: np.ndarray,
                 velocity_ned_mps: np.ndarray, pos_std_h_m: float, pos_std_v_m: float,
                 vel_std_mps: float, pos_gate_sd: float, vel_gate_sd: float) -> GpsFusion:
        """GPS position and velocity valid at ``time_valid_us``. Horizontal position, vertical
        position and velocity are gated separately (EKF2); the accepted groups fused at once."""
        p_t, v_t, in_range = self.state_at(time_valid_us)
        z = np.concatenate([position_ned_m, velocity_ned_mps])
        hx = np.concatenate([p_t, v_t])
        y = z - hx
        r_diag = np.array([pos_std_h_m, pos_std_h_m, pos_std_v_m,
                           vel_std_mps, vel_std_mps, vel_std_mps]) ** 2
        gates = np.array([pos_gate_sd] * 3 + [vel_gate_sd] * 3)
        s, ratios = self._gate(y, _H_GPS, r_diag, gates)
        groups = []
        fuse = []
        for rows in _GPS_GROUPS:
            idx = list(rows)
            ok = passes(ratios[idx])
            groups.append(Fusion(y[idx], s[idx], float(ratios[idx].max()), ok))
            if ok:
                fuse += idx
        if fuse:
            self._fuse(z[fuse], hx[fuse], _H_GPS[fuse], r_diag[fuse])
        return GpsFusion(groups[0], groups[1], groups[2], in_range)

    def fuse_baro(self, time_valid_us: int, height_m: float, std_m: float,
                  gate_sd: float) -> Fusion:
        """Barometric height above the origin: ``z = -p_d + b_h``."""
        p_t, _v, _ok = self.state_at(time_valid_us)
        hx = np.array([-p_t[2] + self.baro_b])
        z = np.array([height_m])
        r_diag = np.array([std_m * std_m])
        y = z - hx
        s, ratios = self._gate(y, _H_BARO, r_diag, gate_sd)
        ok = bool(ratios[0] <= 1.0)
        if ok:
            self._fuse(z, hx, _H_BARO, r_diag)
        return Fusion(y, s, float(ratios[0]), ok)

    def fuse_mag(self, field_frd_gauss: np.ndarray, std_gauss: float,
                 gate_sd: float) -> Fusion:
        """3-axis compass: ``z = R' m_e + m_b``; all axes fused or none."""
        rt = self.r.T
        m_body = rt @ self.mag_e
        hx = m_body + self.mag_b
        z = np.asarray(field_frd_gauss, dtype=float)
        h = np.zeros((3, N_STATES))
        h[:, ATT] = skew(m_body)  # R(q Exp(dth))' m = R' m + [R' m]x dth
        h[:, MAG_E] = rt
        h[:, MAG_B] = _I3
        r_diag = np.full(3, std_gauss * std_gauss)
        y = z - hx
        s, ratios = self._gate(y, h, r_diag, gate_sd)
        ok = passes(ratios)
        if ok:
            self._fuse(z, hx, h, r_diag)
        return Fusion(y, s, float(ratios.max()), ok)

    def fuse_fake_position(self, position_ne_m: np.ndarray, std_m: float) -> None:
        """Without aiding, hold the horizontal position (EKF2's fake position fusion)."""
        self._fuse(np.asarray(position_ne_m, float), self.p[:2].copy(), _H_POS_NE,
                   np.full(2, std_m * std_m))

    # ------------------------------------------------------------------ resets
    def _reset_covariance(self, idx: list[int], var: float) -> None:
        p = self.kf.P
        p[idx, :] = 0.0
        p[:, idx] = 0.0
        p[idx, idx] = var
        self.cov_version += 1

    def reset_position(self, delta_ned_m: np.ndarray, axes: list[int], var: float) -> None:
        """Jump the position by ``delta`` on ``axes`` (0 N, 1 E, 2 D); their variance ``var``."""
        d = np.zeros(3)
        d[axes] = np.asarray(delta_ned_m, float)[axes]
        self.p = self.p + d
        self.history.correct(dp=d)
        self._reset_covariance(list(axes), var)

    def reset_velocity(self, delta_ned_mps: np.ndarray, var: float) -> None:
        d = np.asarray(delta_ned_mps, float)
        self.v = self.v + d
        self.history.correct(dv=d)
        self._reset_covariance([3, 4, 5], var)

    def reset_baro_offset(self, offset_m: float, var: float) -> None:
        self.baro_b = float(offset_m)
        self._reset_covariance([BARO_B], var)

    def shift_frame(self, offset_ned_m: np.ndarray) -> None:
        """A new origin: every position moves by ``offset`` (no covariance change)."""
        d = np.asarray(offset_ned_m, float)
        self.p = self.p + d
        self.history.correct(dp=d)

    # ------------------------------------------------------------------ uncertainty
    def position_std(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.kf.P)[POS], 0.0))

    def velocity_std(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.kf.P)[VEL], 0.0))

    def attitude_std_ned(self) -> np.ndarray:
        """(3,) std of the attitude error about the NED axes: roll-ish, pitch-ish, yaw."""
        p_w = self.r @ self.kf.P[ATT, ATT] @ self.r.T
        return np.sqrt(np.maximum(np.diag(p_w), 0.0))
