"""Messages between the autopilot's stages: small frozen dataclasses.

Frames are those of :mod:`missions.frames` (world NED, body FRD, quaternion w-x-y-z body->world)
and every field carries its unit in its name. ``None`` means "not commanded", never NaN.
Times are integer microseconds of the flyer's clock, which in SITL is the simulator's sim time
as stamped on HIL_SENSOR.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np


# --------------------------------------------------------------------------- sensors
@dataclass(frozen=True)
class ImuMeasurement:
    time_us: int
    accel_frd_mps2: np.ndarray  # (3,) specific force
    gyro_frd_radps: np.ndarray  # (3,)


@dataclass(frozen=True)
class MagMeasurement:
    time_us: int
    field_frd_gauss: np.ndarray  # (3,)


@dataclass(frozen=True)
class BaroMeasurement:
    time_us: int
    pressure_hpa: float
    altitude_amsl_m: float  # pressure altitude
    temperature_degc: float


@dataclass(frozen=True)
class GpsMeasurement:
    time_us: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    velocity_ned_mps: np.ndarray  # (3,)
    fix_type: int  # 0-1 no fix, 2 2D, 3 3D
    satellites: int
    eph_m: float
    epv_m: float


@dataclass(frozen=True)
class BatteryMeasurement:
    time_us: int
    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining_frac: float  # 0..1, or -1 when unknown


# --------------------------------------------------------------------------- estimate
@dataclass(frozen=True)
class EstimatorHealth:
    converged: bool
    gps_fix: bool
    # Innovation test ratios (innovation^2 / (gate^2 * innovation variance)); > 1 rejected.
    gps_pos_test_ratio: float
    gps_vel_test_ratio: float
    baro_test_ratio: float
    mag_test_ratio: float
    rejected_gps: int  # measurements rejected by innovation gating since start
    rejected_baro: int
    rejected_mag: int
    last_reject_reason: str = ""


@dataclass(frozen=True)
class VehicleEstimate:
    """The estimator's output. Position is in the local NED frame of the estimator's origin
    (the course origin once the race mission is known; otherwise the first GPS fix)."""
    time_us: int
    position_ned_m: np.ndarray  # (3,)
    velocity_ned_mps: np.ndarray  # (3,)
    quat_wxyz: np.ndarray  # (4,)
    rates_frd_radps: np.ndarray  # (3,) bias-corrected gyro
    accel_bias_frd_mps2: np.ndarray  # (3,)
    gyro_bias_frd_radps: np.ndarray  # (3,)
    position_std_m: np.ndarray  # (3,)
    velocity_std_mps: np.ndarray  # (3,)
    health: EstimatorHealth


# --------------------------------------------------------------------------- setpoints
class SetpointKind(Enum):
    POSITION = "position"
    VELOCITY = "velocity"
    ACCELERATION = "acceleration"
    ATTITUDE = "attitude"
    RATES = "rates"


@dataclass(frozen=True)
class TrajectorySetpoint:
    """Position / velocity / acceleration setpoint in NED, each part optional.

    Position alone: hold or go to it. Position plus velocity: track it with velocity
    feed-forward. Velocity alone: fly that velocity. Acceleration: feed-forward, or alone a
    pure acceleration command. ``yaw_rad`` None keeps the current heading;
    ``yawspeed_radps`` commands a yaw rate instead. ``max_speed_mps`` and
    ``max_accel_mps2`` override the controller's limits for this setpoint (the per-section
    vel/acc that the racer and the genetic algorithm tune)."""
    position_ned_m: np.ndarray | None = None
    velocity_ned_mps: np.ndarray | None = None
    acceleration_ned_mps2: np.ndarray | None = None
    yaw_rad: float | None = None
    yawspeed_radps: float | None = None
    max_speed_mps: float | None = None
    max_accel_mps2: float | None = None


@dataclass(frozen=True)
class AttitudeSetpoint:
    quat_wxyz: np.ndarray  # (4,) desired attitude
    thrust_norm: float  # collective thrust, 0..1 of the maximum
    yawspeed_ff_radps: float = 0.0


@dataclass(frozen=True)
class RatesSetpoint:
    """Body rates plus collective thrust: what a learned racing policy emits."""
    rates_frd_radps: np.ndarray  # (3,)
    thrust_norm: float  # 0..1


@dataclass(frozen=True)
class Setpoint:
    """One navigator output: exactly one of the three levels is set."""
    trajectory: TrajectorySetpoint | None = None
    attitude: AttitudeSetpoint | None = None
    rates: RatesSetpoint | None = None

    @property
    def kind(self) -> str:
        if self.rates is not None:
            return "rates"
        if self.attitude is not None:
            return "attitude"
        return "trajectory"


@dataclass(frozen=True)
class ActuatorOutputs:
    time_us: int
    motors: tuple[float, ...]  # (4,) in [0, 1], PX4 quad-X order
    armed: bool
    saturated: bool = False


# --------------------------------------------------------------------------- commander
class LandedState(Enum):
    """MAV_LANDED_STATE values."""
    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4
