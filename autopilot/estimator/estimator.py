"""The estimator stage: sensor messages in, :class:`VehicleEstimate` out.

A thin runner around the pure filter of :mod:`autopilot.estimator.ekf`. It owns everything
that is not filter algebra: the parameters, the NED origin and the geodetic conversion, the
ground alignment, GPS quality checks, the time of validity of delayed measurements, the
schedule of compass and fake-position fusion, rejection counting and logging, timeouts and
resets, and the health summary. Time comes only from the measurements' ``time_us``.

Life cycle:

1. **Alignment** (on the ground, :mod:`autopilot.estimator.alignment`): 1 s of IMU and the
   compass samples of that second give roll, pitch, yaw, the earth field and, when the vehicle
   was still, the gyro bias; the initial covariance correlates the attitude and field errors
   with the accelerometer and compass biases that caused them. Nothing is fused before.
2. **Origin**: :meth:`Estimator.set_origin`, or else the first good GPS fix. Setting another
   origin later moves the position into the new frame.
3. **GPS start**: the first good fix after alignment resets position and velocity to GPS and
   the barometer offset to the GPS height; from then on GPS is fused, gated, at its time of
   validity (:mod:`autopilot.estimator.history`).
4. **Without GPS** the horizontal position is held by a fake position measurement (EKF2), so
   the filter stays bounded: 0.5 m before the first fix, EKF2_NOAID_NOISE once GPS has not
   been fused for NOAID_TIMEOUT_US (5 s); shorter outages are dead-reckoned.

Rates: prediction at the IMU rate (covariance every EKF2_PREDICT_US, 20 ms); GPS at its rate;
the barometer at 25 Hz and the compass at 10 Hz at most (``*_FUSE_INTERVAL_US``: samples in
between are dropped, as EKF2 drops samples faster than its observation interval).

Health: ``converged`` once GPS fusion runs and the tilt, heading, horizontal position and
velocity standard deviations are below ``CONV_*``; ``gps_fix`` while good fixes keep coming.

Rejections: a measurement whose test ratio exceeds 1 is not fused, counted, and its reason is
logged (``mavrace.estimator``: a warning when a sensor starts being rejected, debug for each
further one, info when it is accepted again) and kept in ``health.last_reject_reason``. If a
GPS group or the barometer stays rejected for ``RESET_TIMEOUT_US`` (7 s, EKF2's
``reset_timeout_max``), the state is reset to the measurement, as EKF2 does: the filter then
believes a lasting step in GPS rather than drifting away from it forever.
"""
from __future__ import annotations

import logging
import math

import numpy as np

from autopilot.estimator.alignment import AlignmentAccumulator
from autopilot.estimator.ekf import (INIT_BARO_B_STD_M, INIT_GYR_B_STD_RADPS,
                                     STILL_GYR_B_STD_RADPS, EkfConfig, ErrorStateEkf, Fusion)
from autopilot.estimator.history import time_of_validity_us
from autopilot.messages import (BaroMeasurement, EstimatorHealth, GpsMeasurement,
                                ImuMeasurement, MagMeasurement, VehicleEstimate)
from autopilot.params import ParamStore, declare
from missions.frames import geodetic_to_ned

log = logging.getLogger("mavrace.estimator")

# --------------------------------------------------------------------------- parameters
EKF2_PREDICT_US = declare(
    "EKF2_PREDICT_US", 20000, unit="us", min=1000, max=20000, is_int=True,
    description="Covariance prediction period (the nominal state is propagated every IMU "
                "sample; the covariance once per period with the mean IMU data). 20 ms gives "
                "the accuracy of 10 ms on the circle8 race for 40 % fewer predictions")
EKF2_ACC_NOISE = declare(
    "EKF2_ACC_NOISE", 0.02, unit="m/s^2/sqrt(Hz)", min=1e-4, max=1.0,
    description="Accelerometer noise density for covariance prediction (PX4's is a per-step "
                "1-sigma: its 0.35 m/s^2 at 100 Hz is 0.035 here)")
EKF2_GYR_NOISE = declare(
    "EKF2_GYR_NOISE", 1.0e-3, unit="rad/s/sqrt(Hz)", min=1e-5, max=0.1,
    description="Gyro noise density for covariance prediction")
EKF2_ACC_B_NOISE = declare(
    "EKF2_ACC_B_NOISE", 3.0e-3, unit="m/s^3/sqrt(Hz)", min=0.0, max=0.1,
    description="Accelerometer bias random walk")
EKF2_GYR_B_NOISE = declare(
    "EKF2_GYR_B_NOISE", 1.0e-4, unit="rad/s^2/sqrt(Hz)", min=0.0, max=0.01,
    description="Gyro bias random walk")
EKF2_MAG_E_NOISE = declare(
    "EKF2_MAG_E_NOISE", 1.0e-4, unit="gauss/sqrt(s)", min=0.0, max=0.1,
    description="Random walk of the earth magnetic field states")
EKF2_MAG_B_NOISE = declare(
    "EKF2_MAG_B_NOISE", 1.0e-4, unit="gauss/sqrt(s)", min=0.0, max=0.1,
    description="Random walk of the magnetometer bias states")
EKF2_GPS_DELAY = declare(
    "EKF2_GPS_DELAY", 120.0, unit="ms", min=0.0, max=300.0,
    description="GPS measurement delay relative to the IMU: a fix is taken as valid at "
                "min(its stamp, its arrival minus this delay)")
EKF2_BARO_DELAY = declare(
    "EKF2_BARO_DELAY", 0.0, unit="ms", min=0.0, max=300.0,
    description="Barometer measurement delay relative to the IMU (same rule as GPS)")
EKF2_GPS_P_NOISE = declare(
    "EKF2_GPS_P_NOISE", 0.5, unit="m", min=0.01, max=10.0,
    description="Least GPS position noise; the fix's eph (and epv) is used when larger")
EKF2_GPS_V_NOISE = declare(
    "EKF2_GPS_V_NOISE", 0.1, unit="m/s", min=0.01, max=5.0,
    description="GPS velocity noise (HIL_GPS has no speed accuracy field; the simulated "
                "receiver has 0.05 m/s, PX4's default of 0.3 is for real ones)")
EKF2_GPS_P_GATE = declare(
    "EKF2_GPS_P_GATE", 5.0, unit="SD", min=1.0, max=20.0,
    description="Gate size for GPS position fusion, in innovation standard deviations")
EKF2_GPS_V_GATE = declare(
    "EKF2_GPS_V_GATE", 8.0, unit="SD", min=1.0, max=20.0,
    description="Gate size for GPS velocity fusion, in innovation standard deviations. 8, "
                "not PX4's 5: with EKF2_GPS_V_NOISE 0.1 (PX4 0.3) a 5 SD gate rejected the "
                "GPS exactly when a hard manoeuvre made a heading error show (the PPO racer's "
                "launch at 30 m/s^2 with 5-11 deg of compass error), and the velocity error "
                "then grew to 2 m/s; with 8 it is corrected within 0.4 s (docs/results.md)")
EKF2_BARO_NOISE = declare(
    "EKF2_BARO_NOISE", 0.3, unit="m", min=0.01, max=15.0,
    description="Barometric height measurement noise (the simulated MS5611 has 0.1 m; "
                "PX4's default of 3.5 m allows for prop wash)")
EKF2_BARO_GATE = declare(
    "EKF2_BARO_GATE", 5.0, unit="SD", min=1.0, max=20.0,
    description="Gate size for barometric height fusion, in innovation standard deviations")
EKF2_HGT_REF = declare(
    "EKF2_HGT_REF", 0, min=0, max=1, is_int=True,
    description="Height reference, as PX4: 0 barometer (the height is barometric, relative "
                "to the ground where the filter started, taken as the origin's altitude; GPS "
                "height is only monitored), 1 GPS (GPS height is fused and the barometer "
                "offset follows it)")
EKF2_MAG_NOISE = declare(
    "EKF2_MAG_NOISE", 0.05, unit="gauss", min=0.001, max=1.0,
    description="Magnetometer measurement noise per axis")
EKF2_MAG_GATE = declare(
    "EKF2_MAG_GATE", 3.0, unit="SD", min=1.0, max=20.0,
    description="Gate size for magnetometer fusion, in innovation standard deviations")
EKF2_MAG_DECL = declare(
    "EKF2_MAG_DECL", 2.6, unit="deg", min=-180.0, max=180.0,
    description="Magnetic declination (east of true north) used at alignment; 2.6 deg is "
                "the simulated field's (docs/sensors.md)")
EKF2_REQ_EPH = declare(
    "EKF2_REQ_EPH", 3.0, unit="m", min=0.1, max=100.0,
    description="Largest GPS horizontal accuracy (eph) a fix may report to be used")
EKF2_REQ_EPV = declare(
    "EKF2_REQ_EPV", 5.0, unit="m", min=0.1, max=100.0,
    description="Largest GPS vertical accuracy (epv) a fix may report to be used")
EKF2_REQ_NSATS = declare(
    "EKF2_REQ_NSATS", 6, min=4, max=50, is_int=True,
    description="Fewest satellites a GPS fix may have to be used")
EKF2_NOAID_NOISE = declare(
    "EKF2_NOAID_NOISE", 10.0, unit="m", min=0.5, max=50.0,
    description="Fake position noise that holds the horizontal position without GPS")

# --------------------------------------------------------------------------- constants
ALIGN_DURATION_US = 1_000_000  # IMU data averaged for leveling
DECLINATION_STD_RAD = math.radians(1.0)  # how far EKF2_MAG_DECL may be off
# Least time between two fusions of one sensor; samples in between are dropped, as EKF2 drops
# samples that come faster than its observation interval. The compass at 10 Hz is ample for
# the heading (GPS velocity observes it too in flight): over the circle8 race (seeds 0-3) the
# position and velocity RMSE are those of 25 Hz fusion to 0.001, the attitude RMSE within
# 0.06 deg, for 2.5 times fewer fusions (CPU). The barometer stays at 25 Hz: at 10 Hz the height
# and climb rate are as accurate, but they differ enough on the ground after a landing to
# change how the touchdown logic in autopilot/vehicle.py plays out (the circle8 demo's landing,
# seed 0, then takes over 60 s instead of 10 s).
MAG_FUSE_INTERVAL_US = 100_000
BARO_FUSE_INTERVAL_US = 40_000
GPS_FIX_TIMEOUT_US = 1_000_000  # no good fix for this long: gps_fix False
NOAID_TIMEOUT_US = 5_000_000  # EKF2_NOAID_TOUT: no GPS fusion this long, fake position starts
FAKE_POS_INTERVAL_US = 200_000
FAKE_POS_STD_GROUND_M = 0.5  # before the first GPS fix: the vehicle is on the ground
RESET_TIMEOUT_US = 7_000_000  # EKF2 reset_timeout_max: a group rejected this long is reset
BARO_PROCESS_NOISE = 0.02  # m/sqrt(s): the barometer's slow drift, not a PX4 parameter
# Covariance bounds for "converged".
CONV_TILT_STD_RAD = math.radians(1.5)  # alignment starts at 2 deg; GPS velocity brings it down
CONV_YAW_STD_RAD = math.radians(10.0)  # on the ground the compass biases keep it near 6 deg
CONV_POS_STD_M = 1.5
CONV_VEL_STD_MPS = 0.5

_GROUPS = ("gps_hpos", "gps_vpos", "gps_vel", "baro", "mag")
HGT_REF_BARO, HGT_REF_GPS = 0, 1  # EKF2_HGT_REF values
BOOT_HEIGHT_STD_M = 0.05  # barometric reference: how well "on the ground at start" is known


class Estimator:
    """Kalman-filtered state estimator. ``update_*`` with each measurement, ``estimate()``."""

    def __init__(self, params: ParamStore):
        self.params = params
        self._user_origin: tuple[float, float, float] | None = None
        self._read_params()
        params.on_change(self._on_param)
        self.reset()

    # ------------------------------------------------------------------ parameters
    def _on_param(self, name: str, _value: float) -> None:
        if name.startswith("EKF2_"):
            self._read_params()
            if self._ekf is not None:
                self._ekf.set_config(self._cfg)

    def _read_params(self) -> None:
        p = self.params
        self._cfg = EkfConfig(
            predict_period_us=int(p[EKF2_PREDICT_US]), acc_noise=p[EKF2_ACC_NOISE],
            gyr_noise=p[EKF2_GYR_NOISE], acc_b_noise=p[EKF2_ACC_B_NOISE],
            gyr_b_noise=p[EKF2_GYR_B_NOISE], baro_b_noise=BARO_PROCESS_NOISE,
            mag_e_noise=p[EKF2_MAG_E_NOISE], mag_b_noise=p[EKF2_MAG_B_NOISE])
        self._gps_delay_us = int(round(p[EKF2_GPS_DELAY] * 1000))
        self._baro_delay_us = int(round(p[EKF2_BARO_DELAY] * 1000))
        self._p = {n: float(p[n]) for n in (
            EKF2_GPS_P_NOISE, EKF2_GPS_V_NOISE, EKF2_GPS_P_GATE, EKF2_GPS_V_GATE,
            EKF2_BARO_NOISE, EKF2_BARO_GATE, EKF2_MAG_NOISE, EKF2_MAG_GATE, EKF2_MAG_DECL,
            EKF2_REQ_EPH, EKF2_REQ_EPV, EKF2_REQ_NSATS, EKF2_NOAID_NOISE)}
        self._gps_height = int(p[EKF2_HGT_REF]) == HGT_REF_GPS

    # ------------------------------------------------------------------ life cycle
    def reset(self) -> None:
        """Back to the state after construction. An origin given by :meth:`set_origin` is
        kept; one taken from GPS is forgotten."""
        self._origin = self._user_origin
        self._align = AlignmentAccumulator(ALIGN_DURATION_US)
        self._ekf: ErrorStateEkf | None = None
        self._cov_cache: tuple | None = None
        self._health_cache: tuple | None = None  # (key, EstimatorHealth); see health()
        self._health_version = 0  # incremented whenever a ratio, count or reason changes
        self._last_imu_us: int | None = None
        self._gps_started = False
        self._baro_needs_init = True
        self._baro_ref_set = False  # barometric reference: the boot height has been taken
        self._last_baro_height: float | None = None
        self._last_good_gps_us: int | None = None
        self._last_mag_fuse_us: int | None = None
        self._last_baro_fuse_us: int | None = None
        self._last_fake_us: int | None = None
        self._fake_hold_ne: np.ndarray | None = None
        self._last_fused_us = {g: None for g in _GROUPS}
        self._rejecting = {g: 0 for g in _GROUPS}  # consecutive rejections
        self._ratios = {g: 0.0 for g in _GROUPS}
        self._rejected = {"gps": 0, "baro": 0, "mag": 0}
        self._resets = 0
        self._last_reason = ""

    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """The local NED origin (geodetic, AMSL). A later call moves the estimate into the
        new frame; :meth:`reset` keeps it."""
        new = (float(lat_deg), float(lon_deg), float(alt_m))
        self._user_origin = new
        self._set_origin(new)

    def _set_origin(self, new: tuple[float, float, float]) -> None:
        old = self._origin
        self._origin = new
        if old is None:
            self._baro_needs_init = True
            log.info("NED origin set to lat %.7f lon %.7f alt %.2f m", *new)
            return
        if old == new:
            return
        if self._ekf is not None:
            # Where the old origin lies in the new frame: every position moves by that.
            self._ekf.shift_frame(geodetic_to_ned(*old, *new))
            self._fake_hold_ne = None
        log.info("NED origin moved to lat %.7f lon %.7f alt %.2f m", *new)

    @property
    def origin(self) -> tuple[float, float, float] | None:
        return self._origin

    @property
    def aligned(self) -> bool:
        return self._ekf is not None

    # ------------------------------------------------------------------ IMU
    def update_imu(self, m: ImuMeasurement) -> None:
        """Prediction: the nominal state every sample, the covariance every EKF2_PREDICT_US."""
        t = m.time_us
        last = self._last_imu_us
        if last is not None and t <= last:
            return  # repeated or out of order: the IMU defines time
        self._last_imu_us = t
        ekf = self._ekf
        if ekf is None:
            self._align.add_imu(t, m.accel_frd_mps2, m.gyro_frd_radps)
            if self._align.ready():
                self._start(t)
            return
        if ekf.predict(t, m.accel_frd_mps2, m.gyro_frd_radps):
            if self._aided(t):
                self._fake_hold_ne = None
            else:
                self._fake_position(t)

    def _start(self, t: int) -> None:
        a = self._align.result(math.radians(self._p[EKF2_MAG_DECL]))
        std = STILL_GYR_B_STD_RADPS if a.gyro_bias_known else INIT_GYR_B_STD_RADPS
        self._ekf = ErrorStateEkf(self._cfg, t, a.quat_wxyz, a.gyro_bias_frd_radps, std,
                                  a.mag_field_ned_gauss)
        self._ekf.correlate_alignment(a.sensitivity, DECLINATION_STD_RAD)
        log.info("aligned at t=%.3f s: quat %s, gyro bias %s rad/s%s", t / 1e6,
                 np.round(a.quat_wxyz, 4), np.round(a.gyro_bias_frd_radps, 4),
                 "" if a.gyro_bias_known else " (not still: bias left to the filter)")

    def _aided(self, t: int) -> bool:
        """GPS horizontal position or velocity fused within NOAID_TIMEOUT_US."""
        if not self._gps_started:
            return False
        lf = self._last_fused_us
        hpos, vel = lf["gps_hpos"], lf["gps_vel"]
        return ((hpos is not None and t - hpos < NOAID_TIMEOUT_US)
                or (vel is not None and t - vel < NOAID_TIMEOUT_US))

    def _fake_position(self, t: int) -> None:
        if self._last_fake_us is not None and t - self._last_fake_us < FAKE_POS_INTERVAL_US:
            return
        ekf = self._ekf
        if self._fake_hold_ne is None:
            self._fake_hold_ne = ekf.p[:2].copy()
        self._last_fake_us = t
        std = FAKE_POS_STD_GROUND_M if not self._gps_started else self._p[EKF2_NOAID_NOISE]
        ekf.fuse_fake_position(self._fake_hold_ne, std)

    # ------------------------------------------------------------------ GPS
    def _gps_quality(self, m: GpsMeasurement) -> str:
        """Empty when the fix is good enough to use, else why not."""
        p = self._p
        if m.fix_type < 3:
            return f"fix type {m.fix_type} < 3"
        if m.satellites < p[EKF2_REQ_NSATS]:
            return f"{m.satellites} satellites < {p[EKF2_REQ_NSATS]:g}"
        if m.eph_m > p[EKF2_REQ_EPH] or m.epv_m > p[EKF2_REQ_EPV]:
            return f"accuracy eph {m.eph_m:.2f} m / epv {m.epv_m:.2f} m too poor"
        return ""

    def update_gps(self, m: GpsMeasurement) -> None:
        why = self._gps_quality(m)
        if why:
            log.debug("GPS fix not used: %s", why)
            return
        now = self._last_imu_us if self._last_imu_us is not None else m.time_us
        self._last_good_gps_us = now
        if self._origin is None:
            self._set_origin((m.lat_deg, m.lon_deg, m.alt_amsl_m))
        ekf = self._ekf
        if ekf is None:
            return  # not aligned yet
        p = self._p
        pos = geodetic_to_ned(m.lat_deg, m.lon_deg, m.alt_amsl_m, *self._origin)
        vel = np.asarray(m.velocity_ned_mps, dtype=float)
        t_v = time_of_validity_us(m.time_us, ekf.time_us, self._gps_delay_us)
        std_h = max(m.eph_m, p[EKF2_GPS_P_NOISE])
        std_v = max(m.epv_m, 1.5 * p[EKF2_GPS_P_NOISE])  # EKF2's vertical GPS noise
        std_vel = p[EKF2_GPS_V_NOISE]
        if not self._gps_started:
            self._start_gps(now, t_v, pos, vel, std_h, std_v, std_vel)
            return
        res = ekf.fuse_gps(t_v, pos, vel, std_h, std_v, std_vel, p[EKF2_GPS_P_GATE],
                           p[EKF2_GPS_V_GATE], fuse_height=self._gps_height)
        if not res.in_history:
            log.debug("GPS older than the state history (t_v=%d us, now %d us)", t_v, now)
        rejected = False
        groups = [("gps_hpos", res.horizontal, "NE"), ("gps_vel", res.velocity, "NED")]
        if self._gps_height:
            groups.insert(1, ("gps_vpos", res.vertical, "D"))
        else:  # monitored only: the test ratio is reported, nothing is fused or rejected
            self._ratios["gps_vpos"] = res.vertical.test_ratio
        for group, f, axes in groups:
            gate = p[EKF2_GPS_V_GATE] if group == "gps_vel" else p[EKF2_GPS_P_GATE]
            rejected |= not self._account(group, f, now, axes, gate)
        if rejected:
            self._rejected["gps"] += 1
            self._health_version += 1
        self._gps_timeouts(now, t_v, pos, vel, std_h, std_v, std_vel)

    def _start_gps(self, now: int, t_v: int, pos: np.ndarray, vel: np.ndarray, std_h: float,
                   std_v: float, std_vel: float) -> None:
        ekf = self._ekf
        p_t, v_t, _ok = ekf.state_at(t_v)
        ekf.reset_position(pos - p_t, [0, 1], std_h ** 2)
        if self._gps_height:
            ekf.reset_position(pos - p_t, [2], std_v ** 2)
        ekf.reset_velocity(vel - v_t, std_vel ** 2)
        self._gps_started = True
        self._fake_hold_ne = None
        for g in ("gps_hpos", "gps_vpos", "gps_vel"):
            self._last_fused_us[g] = now
        if self._gps_height and self._last_baro_height is not None:
            self._init_baro(self._last_baro_height)
        log.info("GPS fusion started at t=%.3f s: position %s m", now / 1e6, np.round(pos, 2))

    def _gps_timeouts(self, now: int, t_v: int, pos, vel, std_h, std_v, std_vel) -> None:
        """EKF2: a GPS group rejected for RESET_TIMEOUT_US is reset to the measurement."""
        ekf = self._ekf
        lf = self._last_fused_us
        if not self._gps_height:
            lf["gps_vpos"] = now  # not fused: never reset the height to GPS
        if (now - lf["gps_hpos"] <= RESET_TIMEOUT_US and now - lf["gps_vpos"] <= RESET_TIMEOUT_US
                and now - lf["gps_vel"] <= RESET_TIMEOUT_US):
            return
        p_t, v_t, _ok = ekf.state_at(t_v)
        if now - lf["gps_hpos"] > RESET_TIMEOUT_US:
            ekf.reset_position(pos - p_t, [0, 1], std_h ** 2)
            self._after_reset("gps_hpos", now, f"horizontal position to GPS "
                                               f"(moved {np.hypot(*(pos - p_t)[:2]):.2f} m)")
        if now - lf["gps_vpos"] > RESET_TIMEOUT_US:
            ekf.reset_position(pos - p_t, [2], std_v ** 2)
            self._after_reset("gps_vpos", now, f"height to GPS (moved {(pos - p_t)[2]:.2f} m)")
        if now - lf["gps_vel"] > RESET_TIMEOUT_US:
            ekf.reset_velocity(vel - v_t, std_vel ** 2)
            self._after_reset("gps_vel", now, "velocity to GPS")

    def _after_reset(self, group: str, now: int, what: str) -> None:
        self._resets += 1
        self._last_fused_us[group] = now
        self._rejecting[group] = 0
        log.warning("%s rejected for %.1f s: reset %s", group, RESET_TIMEOUT_US / 1e6, what)

    # ------------------------------------------------------------------ barometer
    def _baro_ref_alt(self) -> float | None:
        return None if self._origin is None else self._origin[2]

    def _init_baro(self, baro_alt_amsl_m: float) -> None:
        """Offset so that the barometer agrees with the current height above the origin.

        Barometric height reference, first time after alignment (on the ground): that height
        is the origin's, 0, known to BOOT_HEIGHT_STD_M; heights are then barometric relative
        to the ground at start, as PX4's local frame, and the offset's uncertainty is the
        barometer's own noise."""
        ekf = self._ekf
        ref = self._baro_ref_alt()
        if ekf is None or ref is None:
            return
        var = INIT_BARO_B_STD_M ** 2
        if not self._gps_height and not self._baro_ref_set:
            ekf.reset_position([0.0, 0.0, -float(ekf.p[2])], [2], BOOT_HEIGHT_STD_M ** 2)
            var = self._p[EKF2_BARO_NOISE] ** 2
            self._baro_ref_set = True
        ekf.reset_baro_offset(baro_alt_amsl_m - ref + float(ekf.p[2]), var)
        self._baro_needs_init = False
        self._last_fused_us["baro"] = self._last_imu_us

    def update_baro(self, m: BaroMeasurement) -> None:
        self._last_baro_height = float(m.altitude_amsl_m)
        ekf = self._ekf
        if ekf is None or self._origin is None:
            return
        if self._baro_needs_init:
            self._init_baro(m.altitude_amsl_m)
            return
        now = ekf.time_us
        if self._last_baro_fuse_us is not None and \
                now - self._last_baro_fuse_us < BARO_FUSE_INTERVAL_US:
            return
        self._last_baro_fuse_us = now
        p = self._p
        t_v = time_of_validity_us(m.time_us, now, self._baro_delay_us)
        height = m.altitude_amsl_m - self._origin[2]
        f = ekf.fuse_baro(t_v, height, p[EKF2_BARO_NOISE], p[EKF2_BARO_GATE])
        if not self._account("baro", f, now, "", p[EKF2_BARO_GATE]):
            self._rejected["baro"] += 1
            self._health_version += 1
            if now - self._last_fused_us["baro"] > RESET_TIMEOUT_US:
                self._init_baro(m.altitude_amsl_m)
                self._after_reset("baro", now, "barometer offset to the current height")

    # ------------------------------------------------------------------ magnetometer
    def update_mag(self, m: MagMeasurement) -> None:
        ekf = self._ekf
        if ekf is None:
            self._align.add_mag(m.field_frd_gauss)
            return
        now = ekf.time_us
        if self._last_mag_fuse_us is not None and \
                now - self._last_mag_fuse_us < MAG_FUSE_INTERVAL_US:
            return
        self._last_mag_fuse_us = now
        p = self._p
        f = ekf.fuse_mag(m.field_frd_gauss, p[EKF2_MAG_NOISE], p[EKF2_MAG_GATE])
        if not self._account("mag", f, now, "xyz", p[EKF2_MAG_GATE]):
            self._rejected["mag"] += 1
            self._health_version += 1

    # ------------------------------------------------------------------ bookkeeping
    def _account(self, group: str, f: Fusion, now: int, axes: str, gate: float) -> bool:
        """Record a gated fusion; log a rejection. Returns ``f.fused``."""
        self._ratios[group] = f.test_ratio
        self._health_version += 1
        if f.fused:
            if self._rejecting[group]:
                log.info("%s accepted again after %d rejections", group,
                         self._rejecting[group])
            self._rejecting[group] = 0
            self._last_fused_us[group] = now
            return True
        innov = " ".join(f"{a} {y:+.2f}" for a, y in zip(axes or "z", f.innovation))
        reason = (f"{group}: test ratio {f.test_ratio:.1f} > 1 (innovation {innov}, "
                  f"gate {gate:g} SD)")
        self._last_reason = reason
        self._rejecting[group] += 1
        (log.warning if self._rejecting[group] == 1 else log.debug)(
            "rejected at t=%.3f s: %s", now / 1e6, reason)
        return False

    # ------------------------------------------------------------------ output
    def health(self) -> EstimatorHealth:
        """Convergence, GPS fix, the latest test ratios and the rejection counts."""
        return self._health(self._converged())

    def _health(self, converged: bool) -> EstimatorHealth:
        """The health summary. It changes only with ``converged``, ``gps_fix`` and the
        bookkeeping of fusions (``_health_version``), so the (frozen) object is reused while
        none of these has changed."""
        now = self._last_imu_us
        last_gps = self._last_good_gps_us
        gps_fix = (last_gps is not None and now is not None
                   and now - last_gps <= GPS_FIX_TIMEOUT_US)
        key = (converged, gps_fix, self._health_version)
        cache = self._health_cache
        if cache is not None and cache[0] == key:
            return cache[1]
        r = self._ratios
        h = EstimatorHealth(
            converged=converged, gps_fix=gps_fix,
            gps_pos_test_ratio=max(r["gps_hpos"], r["gps_vpos"]),
            gps_vel_test_ratio=r["gps_vel"], baro_test_ratio=r["baro"],
            mag_test_ratio=r["mag"], rejected_gps=self._rejected["gps"],
            rejected_baro=self._rejected["baro"], rejected_mag=self._rejected["mag"],
            last_reject_reason=self._last_reason)
        self._health_cache = (key, h)
        return h

    def _covariance_summary(self) -> tuple:
        """``(cov_version, covariances below the convergence bounds, position std + velocity
        std as 6 floats)``, computed once per change of P (``cov_version``; a new filter comes
        only after :meth:`reset`, which clears the cache)."""
        ekf = self._ekf
        cache = self._cov_cache
        if cache is None or cache[0] != ekf.cov_version:
            pos_std, vel_std, att = ekf.std_summary()
            ok = (max(att[0], att[1]) < CONV_TILT_STD_RAD and att[2] < CONV_YAW_STD_RAD
                  and max(pos_std[0], pos_std[1]) < CONV_POS_STD_M
                  and max(vel_std) < CONV_VEL_STD_MPS)
            cache = self._cov_cache = (ekf.cov_version, ok, pos_std + vel_std)
        return cache

    def _converged(self) -> bool:
        ekf = self._ekf
        if ekf is None or not self._gps_started or not self._aided(ekf.time_us):
            return False
        return self._covariance_summary()[1]

    def estimate(self) -> VehicleEstimate:
        """The current estimate. Before alignment: zeros, identity attitude, infinite std."""
        ekf = self._ekf
        if ekf is None:
            inf = np.full(3, math.inf)
            z = np.zeros(3)
            return VehicleEstimate(self._last_imu_us or 0, z, z.copy(),
                                   np.array([1.0, 0.0, 0.0, 0.0]), z.copy(), z.copy(),
                                   z.copy(), inf, inf.copy(), self.health())
        _v, cov_ok, std = self._covariance_summary()
        converged = cov_ok and self._gps_started and self._aided(ekf.time_us)  # _converged()
        # New arrays from the filter's float state: the consumer may keep or modify them.
        arr = np.array
        return VehicleEstimate(ekf.time_us, arr(ekf._p), arr(ekf._v), arr(ekf._q),
                               arr(ekf._rates), arr(ekf._acc_b), arr(ekf._gyr_b),
                               arr(std[0:3]), arr(std[3:6]), self._health(converged))

    @property
    def resets(self) -> int:
        """State resets after a rejection timeout (RESET_TIMEOUT_US) since :meth:`reset`."""
        return self._resets

    @property
    def core(self) -> ErrorStateEkf | None:
        """The filter itself (for inspection and tests)."""
        return self._ekf
