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

from missions.frames import GRAVITY_MPS2
from sitl.physics import TrueState, floats, vector_property, vector_slots

_new = object.__new__  # builds a sample without running its __init__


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


# The samples are immutable by convention: never modify one or its arrays. They are not frozen
# dataclasses, which pay an object.__setattr__ per field on construction.
class ImuSample:
    """``time_us``, ``accel_frd_mps2`` (3,), ``gyro_frd_radps`` (3,). Built at the IMU rate, so
    like :class:`TrueState` it holds its vectors as float tuples (``_accel_frd_mps2``, what the
    link encodes) and makes each numpy array on first access. ``FIELDS`` lists the fields (it
    has slots, no ``vars()``)."""
    FIELDS = ("time_us", "accel_frd_mps2", "gyro_frd_radps")
    VECTORS = FIELDS[1:]
    __slots__ = ("time_us",) + vector_slots(VECTORS)

    accel_frd_mps2 = vector_property("accel_frd_mps2", "(3,) specific force, FRD")
    gyro_frd_radps = vector_property("gyro_frd_radps", "(3,) body rates, FRD")

    def __init__(self, time_us: int, accel_frd_mps2, gyro_frd_radps):
        self.time_us = time_us
        self._accel_frd_mps2, self._accel_frd_mps2_array = floats(accel_frd_mps2), accel_frd_mps2
        self._gyro_frd_radps, self._gyro_frd_radps_array = floats(gyro_frd_radps), gyro_frd_radps

    def __repr__(self) -> str:
        return (f"ImuSample(time_us={self.time_us!r}, accel_frd_mps2={self.accel_frd_mps2!r}, "
                f"gyro_frd_radps={self.gyro_frd_radps!r})")


@dataclass
class MagSample:
    time_us: int
    field_frd_gauss: np.ndarray


@dataclass
class BaroSample:
    time_us: int
    pressure_hpa: float
    pressure_alt_m: float
    temperature_degc: float


@dataclass
class GpsSample:
    time_us: int
    position_ned_m: np.ndarray  # converted to lat/lon/alt at the link
    velocity_ned_mps: np.ndarray
    fix_type: int
    satellites: int
    eph_m: float
    epv_m: float


@dataclass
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
        self._refill()

    def _refill(self) -> None:
        self.buf = self.rng.standard_normal(self.block)
        self.i = 0

    def __call__(self, n: int | None = None):
        k = 1 if n is None else n
        if self.i + k > self.block:
            self._refill()
        out = self.buf[self.i:self.i + k]
        self.i += k
        return float(out[0]) if n is None else out

    def floats(self, n: int) -> list[float]:
        """The next ``n`` values as a list of floats (same stream as ``__call__``)."""
        if self.i + n > self.block:
            self._refill()
        i = self.i
        self.i = i + n
        return self.buf[i:i + n].tolist()  # cheaper than float() of each element


class SensorSuite:
    """All sensors of one vehicle. ``sample(state)`` returns what is due at ``state.time_us``."""

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator, origin_alt_m: float,
                 battery_cells: int, battery_capacity_mah: float, battery_r_ohm: float):
        self.cfg = cfg
        self.randn = _NormalStream(rng)
        self.origin_alt_m = origin_alt_m
        # IMU state as one 6-vector: gyro (rad/s) then accel (m/s^2). The IMU runs at 250 Hz,
        # so its arithmetic is on lists of floats (numpy's per-call cost dominates at length 6;
        # element-wise IEEE arithmetic is the same to the bit either way).
        self.imu_bias = self.randn(6) * np.repeat([cfg.gyro_turn_on_bias_std,
                                                  cfg.accel_turn_on_bias_std], 3)
        self._imu_walk = np.repeat([cfg.gyro_random_walk, cfg.accel_random_walk], 3).tolist()
        self._imu_walk_dt: tuple[float, list[float]] | None = None  # (dt, walk * sqrt(dt))
        # White noise of a density n sampled at rate 1/T has std n / sqrt(T).
        imu_period_s = 1.0 / cfg.imu_hz
        self._imu_white = (np.repeat([cfg.gyro_noise_density, cfg.accel_noise_density], 3)
                           / math.sqrt(imu_period_s)).tolist()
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
        # (name, period, model, delay line or None when it has no latency), in output order.
        models = {"imu": self._imu, "mag": self._mag, "baro": self._baro, "gps": self._gps,
                  "battery": self._battery}
        self._schedule = [(k, self.period_us[k], models[k],
                           self.delays[k] if self.delays[k].latency_us else None)
                          for k in self.delays]

    @property
    def imu_bias(self) -> np.ndarray:
        """The IMU bias now, (6,): gyro (rad/s) then accel (m/s^2)."""
        return np.array(self._imu_bias)

    @imu_bias.setter
    def imu_bias(self, value) -> None:
        self._imu_bias = [float(x) for x in value]

    # -------------------------------------------------------------- individual models
    def _imu(self, s: TrueState, dt_s: float) -> ImuSample:
        # One draw of 12 normals: 6 for the bias random walk, 6 for the white noise.
        z = self.randn.floats(12)
        b = self._imu_bias
        if dt_s > 0:
            if self._imu_walk_dt is None or self._imu_walk_dt[0] != dt_s:
                sq = math.sqrt(dt_s)
                self._imu_walk_dt = (dt_s, [w * sq for w in self._imu_walk])
            w = self._imu_walk_dt[1]
            b = self._imu_bias = [b[0] + w[0] * z[0], b[1] + w[1] * z[1], b[2] + w[2] * z[2],
                                  b[3] + w[3] * z[3], b[4] + w[4] * z[4], b[5] + w[5] * z[5]]
        n = self._imu_white
        f = s._specific_force_frd_mps2
        r = s._rates_frd_radps
        imu = _new(ImuSample)  # without __init__: the float tuples only
        imu.time_us = s.time_us
        imu._accel_frd_mps2 = (f[0] + (b[3] + n[3] * z[9]), f[1] + (b[4] + n[4] * z[10]),
                               f[2] + (b[5] + n[5] * z[11]))
        imu._gyro_frd_radps = (r[0] + (b[0] + n[0] * z[6]), r[1] + (b[1] + n[1] * z[7]),
                               r[2] + (b[2] + n[2] * z[8]))
        return imu

    def _mag(self, s: TrueState, dt_s: float = 0.0) -> MagSample:
        # missions.frames.quat_to_rotmat on floats (the same expressions, the same bits); the
        # product stays numpy's, whose BLAS kernel rounds unlike a scalar dot product.
        w, x, y, z = s._quat_wxyz
        r = np.array((
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        )).reshape(3, 3)
        f = (r.T @ self.mag_field_ned).tolist()
        b = self.mag_bias.tolist()
        k = self.cfg.mag_noise_std_gauss
        e = self.randn.floats(3)
        return MagSample(s.time_us, np.array((f[0] + b[0] + k * e[0], f[1] + b[1] + k * e[1],
                                              f[2] + b[2] + k * e[2])))

    def _baro(self, s: TrueState, dt_s: float) -> BaroSample:
        c = self.cfg
        if dt_s > 0 and c.baro_drift_std_pa > 0:
            a = math.exp(-dt_s / c.baro_drift_tau_s)
            self.baro_drift_pa = a * self.baro_drift_pa + c.baro_drift_std_pa \
                * math.sqrt(1 - a * a) * self.randn()
        alt = self.origin_alt_m - s._position_ned_m[2]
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
        out = {}
        for k, period, model, delay in self._schedule:
            t = nxt[k]
            if now >= t:
                m = model(s, period * 1e-6 if t > 0 else 0.0)
                t = (t or now) + period
                nxt[k] = now + 1 if now + 1 > t else t  # max(t, now + 1) without the call
                if delay is None:  # no latency: delivered at once, no queue
                    out[k] = [m]
                    continue
                delay.queue.append((now, m))
            if delay is not None and delay.queue:
                q = delay.queue  # its head is mostly not due yet: then skip the pop_ready call
                out[k] = delay.pop_ready(now) if q[0][0] + delay.latency_us <= now else []
        return out


__all__ = ["SensorConfig", "SensorSuite", "ImuSample", "MagSample", "BaroSample", "GpsSample",
           "BatterySample", "isa_pressure_pa", "isa_altitude_m", "GRAVITY_MPS2"]
