"""What the commander looks at in one update: :class:`CommanderInputs`.

Frames as in :mod:`autopilot.messages` (local NED of the estimator). Durations are measured by
the caller on a clock of its choosing and passed in: the commander never reads a clock. Link
timeouts should be measured on the clock the link lives on (wall-clock time for a ground
station, whose heartbeats do not speed up when the simulation runs faster than real time);
the commander only compares the durations with its parameters.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.commander.modes import OFFBOARD_MIN_RATE_HZ, Capabilities
from autopilot.messages import BatteryMeasurement, LandedState, VehicleEstimate
from missions.course import Fence


class CommanderInputError(ValueError):
    """An input the commander cannot use (negative or non-finite duration, bad home)."""


@dataclass(frozen=True, eq=False)
class CommanderInputs:
    """One update's view of the vehicle.

    estimate: the estimator's output; None while it produces none.
    landed_state: the land detector's verdict (:class:`~autopilot.commander.land_detector.
        LandDetector`), run by the caller with the commander's armed state.
    home_ned_m: (3,) home in the local NED frame; None while no home is set.
    fence: the inclusion fence in force (the mission's), None for none.
    battery: the latest battery measurement; None or ``remaining_frac < 0`` is unknown.
    gcs_link_age_s: seconds since the last ground-station HEARTBEAT; None = never heard one
        (no link-loss failsafe fires before a ground station has been heard).
    offboard_setpoint_age_s: seconds since the last offboard setpoint; None = none yet.
    offboard_setpoint_rate_hz: the rate of the offboard setpoint stream (caller's estimate).
    offboard_needs_position: the offboard stream carries position or velocity setpoints.
    mission_available: a non-empty mission is loaded (AUTO.MISSION can run).
    auto_task_complete: the navigator reports the current AUTO.TAKEOFF or AUTO.MISSION done
        (takeoff altitude reached, last item reached); it must refer to the run started by the
        latest mode change.
    manual_control_available: stick input arrives (RC or MANUAL_CONTROL).
    sensor_faults: names of unhealthy sensors ("mag", "baro"); empty when all are healthy.
    """
    estimate: VehicleEstimate | None
    landed_state: LandedState
    home_ned_m: np.ndarray | None = None
    fence: Fence | None = None
    battery: BatteryMeasurement | None = None
    gcs_link_age_s: float | None = None
    offboard_setpoint_age_s: float | None = None
    offboard_setpoint_rate_hz: float = 0.0
    offboard_needs_position: bool = True
    mission_available: bool = False
    auto_task_complete: bool = False
    manual_control_available: bool = False
    sensor_faults: tuple[str, ...] = ()

    def __post_init__(self):
        if not isinstance(self.landed_state, LandedState):
            raise CommanderInputError(f"landed_state must be a LandedState, "
                                      f"got {self.landed_state!r}")
        for name in ("gcs_link_age_s", "offboard_setpoint_age_s"):
            v = getattr(self, name)
            if v is not None and not (_finite(v) and v >= 0):
                raise CommanderInputError(f"{name} must be None or a finite duration >= 0 s, "
                                          f"got {v!r}")
        if not (_finite(self.offboard_setpoint_rate_hz) and self.offboard_setpoint_rate_hz >= 0):
            raise CommanderInputError(f"offboard_setpoint_rate_hz must be finite and >= 0, "
                                      f"got {self.offboard_setpoint_rate_hz!r}")
        if self.home_ned_m is not None:
            h = np.array(self.home_ned_m, dtype=float).reshape(-1)
            if h.shape != (3,) or not np.all(np.isfinite(h)):
                raise CommanderInputError(f"home_ned_m must be 3 finite metres, "
                                          f"got {self.home_ned_m!r}")
            object.__setattr__(self, "home_ned_m", h)
        object.__setattr__(self, "sensor_faults", tuple(self.sensor_faults))

    @property
    def home_alt_m(self) -> float:
        """Home's height in the local frame (up positive); 0 while no home is set."""
        return 0.0 if self.home_ned_m is None else -float(self.home_ned_m[2])

    @property
    def battery_remaining_frac(self) -> float | None:
        b = self.battery
        if b is None or not _finite(b.remaining_frac) or b.remaining_frac < 0:
            return None
        return float(b.remaining_frac)

    def offboard_signal(self, loss_timeout_s: float) -> bool:
        """A stream fit to enter OFFBOARD: fresh (age <= COM_OF_LOSS_T) and >= 2 Hz."""
        age = self.offboard_setpoint_age_s
        return (age is not None and age <= loss_timeout_s
                and self.offboard_setpoint_rate_hz >= OFFBOARD_MIN_RATE_HZ)

    def capabilities(self, position_valid: bool, offboard_loss_timeout_s: float) -> Capabilities:
        return Capabilities(
            position_valid=position_valid, home_valid=self.home_ned_m is not None,
            mission_available=self.mission_available,
            offboard_signal=self.offboard_signal(offboard_loss_timeout_s),
            manual_control=self.manual_control_available,
            offboard_needs_position=self.offboard_needs_position)


def _finite(x) -> bool:
    try:
        return not isinstance(x, bool) and math.isfinite(float(x))
    except (TypeError, ValueError):
        return False
