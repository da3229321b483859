"""Sensor models: IMU, magnetometer, barometer, GPS and battery. Pure: time and RNG passed in.

Every model turns a :class:`sitl.physics.TrueState` into a measurement with white noise, a bias
(constant turn-on part plus a random walk) and a latency (a delay line on sim time). Default
figures and where they come from are listed in ``docs/sensors.md``:

* IMU: the ADIS16448-class figures PX4's Gazebo IMU plugin uses as defaults;
* magnetometer: the earth field at the course origin (dipole-free constant), HMC5883-class noise;
* barometer: ISA pressure, MS5611-class noise (about 10 cm) and a slow drift;
* GPS: u-blox M8-class; white noise plus a slowly wandering (Gauss-Markov) position error,
  120 ms latency as in PX4 SITL's GPS plugin;
* battery: a LiPo open-circuit-voltage curve with internal resistance sag.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields, replace

import numpy as np

from missions.frames import GRAVITY_MPS2, quat_to_rotmat
from sitl.physics import TrueState


class SensorConfigError(ValueError):
    """A sensor configuration field is unknown or out of range."""


@dataclass(frozen=True)
class SensorConfig:
    """Noise, bias and latency of every sensor. All defaults are realistic (docs/sensors.md)."""
    imu_hz: float = 250.0
    mag_hz: float = 100.0
    baro_hz: float = 50.0
    gps_hz: float = 10.0
    battery_hz: float = 10.0
    # IMU (ADIS16448 figures, as in PX4's Gazebo IMU plugin).
    gyro_noise_density: float = 3.394e-4  # rad/s/sqrt(Hz)
    gyro_random_walk: float = 3.8785e-5  # rad/s^2/sqrt(Hz)
    gyro_turn_on_bias_std: float = 0.0087  # rad/s
    accel_noise_density: float = 4.0e-3  # m/s^2/sqrt(Hz)
    accel_random_walk: float = 6.0e-3  # m/s^3/sqrt(Hz)
    accel_turn_on_bias_std: float = 0.196  # m/s^2
    imu_latency_s: float = 0.0
    # Magnetometer (gauss).
    mag_field_strength_gauss: float = 0.48
    mag_declination_deg: float = 2.6
    mag_inclination_deg: float = 63.5
    mag_noise_std_gauss: float = 0.004
    mag_bias_std_gauss: float = 0.01
    mag_latency_s: float = 0.0
    # Barometer.
    baro_noise_std_pa: float = 1.2  # about 0.1 m
    baro_drift_std_pa: float = 2.0  # slow Gauss-Markov drift (about 0.17 m)
    baro_drift_tau_s: float = 300.0
    baro_latency_s: float = 0.0
    # GPS.
    gps_pos_noise_std_m: float = 0.10  # white, per axis horizontal
    gps_alt_noise_std_m: float = 0.20
    gps_pos_wander_std_m: float = 0.20  # Gauss-Markov wander, per axis
    gps_pos_wander_tau_s: float = 60.0
    gps_vel_noise_std_mps: float = 0.05
    gps_latency_s: float = 0.12
    gps_eph_m: float = 0.8
    gps_epv_m: float = 1.2
    gps_satellites: int = 14
    # Battery.
    battery_avionics_current_a: float = 0.6
    battery_voltage_noise_std_v: float = 0.01

    @staticmethod
    def ideal() -> "SensorConfig":
        """No noise, no bias, no latency: for tests of the plumbing, not of estimation."""
        zero = {f.name: 0.0 for f in fields(SensorConfig)
                if any(k in f.name for k in ("noise", "random_walk", "bias", "latency", "drift",
                                             "wander"))}
        return replace(SensorConfig(), **zero)

    @staticmethod
    def from_mapping(data: dict, base: "SensorConfig | None" = None) -> "SensorConfig":
        base = base or SensorConfig()
        known = {f.name: f for f in fields(SensorConfig)}
        updates = {}
        for k, v in (data or {}).items():
            if k not in known:
                raise SensorConfigError(f"unknown sensor field {k!r}")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0:
                raise SensorConfigError(f"sensor field {k!r} must be a number >= 0, got {v!r}")
            updates[k] = int(v) if known[k].type in ("int", int) else float(v)
        cfg = replace(base, **updates)
        for name in ("imu_hz", "mag_hz", "baro_hz", "gps_hz", "battery_hz"):
            if getattr(cfg, name) <= 0:
                raise SensorConfigError(f"sensor field {name!r} must be > 0")
        return cfg


@dataclass(frozen=True)
class ImuSample:
    time_us: int
    accel_frd_mps2: np.ndarray
    gyro_frd_radps: np.ndarray


@dataclass(frozen=True)
class MagSample:
    time_us: int
    field_frd_gauss: np.ndarray


@dataclass(frozen=True)
class BaroSample:
    time_us: int
    pressure_hpa: float
    pressure_alt_m: float
    temperature_degc: float


@dataclass(frozen=True)
class GpsSample:
    time_us: int
    position_ned_m: np.ndarray  # converted to lat/lon/alt at the link
    velocity_ned_mps: np.ndarray
    fix_type: int
    satellites: int
    eph_m: float
    epv_m: float


@dataclass(frozen=True)
class BatterySample:
    time_us: int
    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining_frac: float
    cell_count: int


def isa_pressure_pa(alt_amsl_m: float) -> float:
    """International Standard Atmosphere, troposphere."""
    return 101325.0 * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588


def isa_altitude_m(pressure_pa: float) -> float:
    return (1.0 - (pressure_pa / 101325.0) ** (1 / 5.25588)) / 2.25577e-5


def lipo_cell_ocv(soc: float) -> float:
    """Open-circuit voltage of one LiPo cell versus state of charge (typical discharge curve)."""
    pts_soc = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9, 1.0)
    pts_v = (3.3, 3.5, 3.6, 3.7, 3.75, 3.82, 3.92, 4.08, 4.2)
    return float(np.interp(min(max(soc, 0.0), 1.0), pts_soc, pts_v))


class DelayLine:
    """Holds samples until ``latency_s`` of sim time has passed."""

    def __init__(self, latency_s: float):
        self.latency_us = int(round(latency_s * 1e6))
        self.queue: deque = deque()

    def push(self, time_us: int, sample) -> None:
        self.queue.append((time_us, sample))

    def pop_ready(self, now_us: int) -> list:
        out = []
        while self.queue and self.queue[0][0] + self.latency_us <= now_us:
            out.append(self.queue.popleft()[1])
        return out


class _NormalStream:
    """Standard normals drawn from a generator in blocks (one numpy call per 4096 values),
    so a sensor sample costs a slice instead of a generator call. Same seed, same stream."""

    def __init__(self, rng: np.random.Generator, block: int = 4096):
        self.rng, self.block = rng, block
        self.buf = rng.standard_normal(block)
        self.i = 0

    def __call__(self, n: int | None = None):
        k = 1 if n is None else n
        if self.i + k > self.block:
            self.buf = self.rng.standard_normal(self.block)
            self.i = 0
        out = self.buf[self.i:self.i + k]
        self.i += k
        return float(out[0]) if n is None else out


class SensorSuite:
    """All sensors of one vehicle. ``sample(state)`` returns what is due at ``state.time_us``."""

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator, origin_alt_m: float,
                 battery_cells: int, battery_capacity_mah: float, battery_r_ohm: float):
        self.cfg = cfg
        self.randn = _NormalStream(rng)
        self.origin_alt_m = origin_alt_m
        # IMU state as one 6-vector: gyro (rad/s) then accel (m/s^2).
        self.imu_bias = self.randn(6) * np.repeat([cfg.gyro_turn_on_bias_std,
                                                  cfg.accel_turn_on_bias_std], 3)
        self._imu_walk = np.repeat([cfg.gyro_random_walk, cfg.accel_random_walk], 3)
        # White noise of a density n sampled at rate 1/T has std n / sqrt(T).
        imu_period_s = 1.0 / cfg.imu_hz
        self._imu_white = np.repeat([cfg.gyro_noise_density, cfg.accel_noise_density], 3) \
            / math.sqrt(imu_period_s)
        self.mag_bias = self.randn(3) * cfg.mag_bias_std_gauss
        self.baro_drift_pa = self.randn() * cfg.baro_drift_std_pa
        self.gps_wander = self.randn(3) * cfg.gps_pos_wander_std_m
        inc, dec = math.radians(cfg.mag_inclination_deg), math.radians(cfg.mag_declination_deg)
        self.mag_field_ned = cfg.mag_field_strength_gauss * np.array(
            [math.cos(inc) * math.cos(dec), math.cos(inc) * math.sin(dec), math.sin(inc)])
        self.cells, self.capacity_mah, self.r_ohm = battery_cells, battery_capacity_mah, \
            battery_r_ohm
        self.consumed_mah = 0.0
        self.delays = {k: DelayLine(getattr(cfg, f"{k}_latency_s"))
                       for k in ("imu", "mag", "baro", "gps")}
        self.delays["battery"] = DelayLine(0.0)
        self.period_us = {k: int(round(1e6 / getattr(cfg, f"{k}_hz")))
                          for k in ("imu", "mag", "baro", "gps", "battery")}
        self.next_us = {k: 0 for k in self.period_us}
        self.last_time_us: int | None = None

    # -------------------------------------------------------------- individual models
    def _imu(self, s: TrueState, dt_s: float) -> ImuSample:
        # One draw of 12 normals: 6 for the bias random walk, 6 for the white noise.
        z = self.randn(12)
        if dt_s > 0:
            self.imu_bias = self.imu_bias + self._imu_walk * math.sqrt(dt_s) * z[:6]
        meas = self.imu_bias + self._imu_white * z[6:]
        return ImuSample(s.time_us, s.specific_force_frd_mps2 + meas[3:],
                         s.rates_frd_radps + meas[:3])

    def _mag(self, s: TrueState) -> MagSample:
        r = quat_to_rotmat(s.quat_wxyz)
        field_frd = r.T @ self.mag_field_ned + self.mag_bias \
            + self.cfg.mag_noise_std_gauss * self.randn(3)
        return MagSample(s.time_us, field_frd)

    def _baro(self, s: TrueState, dt_s: float) -> BaroSample:
        c = self.cfg
        if dt_s > 0 and c.baro_drift_std_pa > 0:
            a = math.exp(-dt_s / c.baro_drift_tau_s)
            self.baro_drift_pa = a * self.baro_drift_pa + c.baro_drift_std_pa \
                * math.sqrt(1 - a * a) * self.randn()
        alt = self.origin_alt_m - float(s.position_ned_m[2])
        p = isa_pressure_pa(alt) + self.baro_drift_pa + c.baro_noise_std_pa \
            * self.randn()
        temp = 15.0 - 0.0065 * alt
        return BaroSample(s.time_us, p / 100.0, isa_altitude_m(p), temp)

    def _gps(self, s: TrueState, dt_s: float) -> GpsSample:
        c = self.cfg
        if dt_s > 0 and c.gps_pos_wander_std_m > 0:
            a = math.exp(-dt_s / c.gps_pos_wander_tau_s)
            self.gps_wander = a * self.gps_wander + c.gps_pos_wander_std_m \
                * math.sqrt(1 - a * a) * self.randn(3)
        white = self.randn(3) * np.array(
            [c.gps_pos_noise_std_m, c.gps_pos_noise_std_m, c.gps_alt_noise_std_m])
        pos = s.position_ned_m + self.gps_wander + white
        vel = s.velocity_ned_mps + c.gps_vel_noise_std_mps * self.randn(3)
        return GpsSample(s.time_us, pos, vel, 3, c.gps_satellites, c.gps_eph_m, c.gps_epv_m)

    def _battery(self, s: TrueState, dt_s: float) -> BatterySample:
        current = float(np.sum(s.motor_current_a)) + self.cfg.battery_avionics_current_a
        self.consumed_mah += current * dt_s / 3.6
        remaining = max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)
        volts = self.cells * lipo_cell_ocv(remaining) - current * self.r_ohm \
            + self.cfg.battery_voltage_noise_std_v * self.randn()
        return BatterySample(s.time_us, volts, current, self.consumed_mah, remaining, self.cells)

    # -------------------------------------------------------------- scheduling
    def sample(self, s: TrueState) -> dict[str, list]:
        """Measurements due at ``s.time_us`` after their latency, keyed by sensor name."""
        now = s.time_us
        nxt = self.next_us
        for k, period in self.period_us.items():
            if now < nxt[k]:
                continue
            dt = period * 1e-6 if nxt[k] > 0 else 0.0
            if k == "imu":
                m = self._imu(s, dt)
            elif k == "mag":
                m = self._mag(s)
            elif k == "baro":
                m = self._baro(s, dt)
            elif k == "gps":
                m = self._gps(s, dt)
            else:
                m = self._battery(s, dt)
            self.delays[k].push(now, m)
            nxt[k] = max((nxt[k] or now) + period, now + 1)
        out = {}
        for k, d in self.delays.items():
            if d.queue:
                out[k] = d.pop_ready(now)
        return out


__all__ = ["SensorConfig", "SensorSuite", "ImuSample", "MagSample", "BaroSample", "GpsSample",
           "BatterySample", "isa_pressure_pa", "isa_altitude_m", "GRAVITY_MPS2"]
