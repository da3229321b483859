"""Arming: the pre-arm checks, the disarm rule, and auto-disarm after landing or idling.

Every failed pre-arm check gives one reason in PX4's style ("Arming denied: no GPS fix");
:func:`prearm_checks` returns all of them, in the order below, so a ground station can show
every problem at once. A forced disarm (MAVLink kill: param2 = 21196) always succeeds; a normal
disarm needs the vehicle on the ground.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from autopilot.commander.battery import BAT_LOW_THR
from autopilot.commander.estimator_check import STALE_US, eph_limit_m, horizontal_eph_m
from autopilot.commander.failsafe import COM_DL_LOSS_T, COM_OF_LOSS_T, NAV_DLL_ACT
from autopilot.commander.geofence import (GF_ACTION, GF_MAX_HOR_DIST, GF_MAX_VER_DIST, combine,
                                          fence_breach, home_distance_breach)
from autopilot.commander.inputs import CommanderInputs
from autopilot.commander.modes import FlightMode, prevents_arming, unmet_requirements
from autopilot.messages import LandedState
from autopilot.params import ParamStore, declare

COM_DISARM_LAND = declare("COM_DISARM_LAND", 2.0, unit="s", min=-1.0, max=20.0,
                          description="Auto-disarm this long after landing (<= 0: disabled)")
COM_DISARM_PRFLT = declare("COM_DISARM_PRFLT", 10.0, unit="s", min=-1.0, max=20.0,
                           description="Auto-disarm if no takeoff this long after arming "
                                       "(<= 0: disabled)")

DENIED = "Arming denied: "


class ArmingCheck(Enum):
    TERMINATED = "flight terminated"
    ESTIMATOR = "estimator"
    GPS = "gps"
    POSITION_ACCURACY = "position accuracy"
    SENSORS = "sensors"
    BATTERY = "battery"
    LANDED = "landed"
    GEOFENCE = "geofence"
    DATALINK = "data link"
    MODE = "mode"


@dataclass(frozen=True)
class CheckFailure:
    check: ArmingCheck
    reason: str  # "Arming denied: ..."


def prearm_checks(now_us: int, inputs: CommanderInputs, params: ParamStore,
                  mode: FlightMode, *, terminated: bool = False) -> list[CheckFailure]:
    """Every reason the vehicle may not arm in ``mode`` now (empty: it may)."""
    fails: list[CheckFailure] = []

    def fail(check: ArmingCheck, why: str) -> None:
        fails.append(CheckFailure(check, DENIED + why))

    if terminated:
        fail(ArmingCheck.TERMINATED, "flight terminated, restart required")
    est, eph_max = inputs.estimate, eph_limit_m(params)
    if est is None or not est.health.converged:
        fail(ArmingCheck.ESTIMATOR, "estimator not converged")
    elif now_us - est.time_us > STALE_US:
        fail(ArmingCheck.ESTIMATOR, f"estimate stale ({(now_us - est.time_us) * 1e-6:.1f} s old)")
    elif not horizontal_eph_m(est) < eph_max:
        fail(ArmingCheck.POSITION_ACCURACY, f"position estimate inaccurate (eph "
             f"{horizontal_eph_m(est):.1f} m >= COM_POS_FS_EPH {eph_max:g} m)")
    if est is not None and not est.health.gps_fix:
        fail(ArmingCheck.GPS, "no GPS fix")
    sensors = _sensor_problems(inputs)
    if sensors:
        fail(ArmingCheck.SENSORS, f"sensors unhealthy ({', '.join(sensors)})")
    frac, low = inputs.battery_remaining_frac, params[BAT_LOW_THR]
    if frac is not None and frac < low:
        fail(ArmingCheck.BATTERY,
             f"battery below BAT_LOW_THR ({frac * 100:.0f}% < {low * 100:.0f}%)")
    if inputs.landed_state is not LandedState.ON_GROUND:
        fail(ArmingCheck.LANDED, f"not landed ({inputs.landed_state.name})")
    fence = _fence_at_arming(inputs, params)
    if fence:
        fail(ArmingCheck.GEOFENCE, f"outside geofence ({fence})")
    if params[NAV_DLL_ACT] != 0 and (inputs.gcs_link_age_s is None
                                     or inputs.gcs_link_age_s > params[COM_DL_LOSS_T]):
        fail(ArmingCheck.DATALINK, f"no GCS connection (NAV_DLL_ACT {params[NAV_DLL_ACT]})")
    # A bad estimate is reported above; the mode check then only names what else is missing.
    for why in _mode_problems(mode, inputs, params, position_ok=True):
        fail(ArmingCheck.MODE, why)
    return fails


def _sensor_problems(inputs: CommanderInputs) -> list[str]:
    out = list(inputs.sensor_faults)
    est = inputs.estimate
    if est is not None:
        h = est.health
        for name, ratio in (("GPS position", h.gps_pos_test_ratio),
                            ("GPS velocity", h.gps_vel_test_ratio),
                            ("baro", h.baro_test_ratio), ("mag", h.mag_test_ratio)):
            if ratio > 1.0:
                out.append(f"{name} innovation test ratio {ratio:.2f} > 1")
    return out


def _fence_at_arming(inputs: CommanderInputs, params: ParamStore) -> str:
    """Why the vehicle is outside the fence ("" inside). The floor does not count on the
    ground; no check when GF_ACTION is none."""
    if params[GF_ACTION] == 0 or inputs.estimate is None:
        return ""
    pos = inputs.estimate.position_ned_m
    status = combine(
        fence_breach(inputs.fence, pos, inputs.home_alt_m, apply_floor=False),
        home_distance_breach(pos, inputs.home_ned_m, params[GF_MAX_HOR_DIST],
                             params[GF_MAX_VER_DIST]))
    return status.reason if status.breached else ""


def _mode_problems(mode: FlightMode, inputs: CommanderInputs, params: ParamStore,
                   position_ok: bool) -> list[str]:
    if prevents_arming(mode):
        return [f"not possible in {mode.px4_name}, switch to AUTO.LOITER first"]
    caps = inputs.capabilities(position_ok, params[COM_OF_LOSS_T])
    return [f"{mode.px4_name} cannot run: {why}" for why in unmet_requirements(mode, caps)]


def disarm_refusal(landed_state: LandedState, force: bool) -> str:
    """Why a disarm request is refused ("" when it is allowed)."""
    if force or landed_state is LandedState.ON_GROUND:
        return ""
    return f"Disarming denied: not landed ({landed_state.name}); use kill to force"


class AutoDisarm:
    """PX4's auto-disarm: COM_DISARM_LAND seconds after landing (once the vehicle has taken
    off since arming), or COM_DISARM_PRFLT seconds after arming if it never took off."""

    def __init__(self, params: ParamStore):
        self._params = params
        self.reset(None)

    def reset(self, armed_at_us: int | None) -> None:
        """Call on arming (with the time) and on disarming (with None)."""
        self._armed_at_us = armed_at_us
        self._landed_since_us: int | None = None
        self.has_taken_off = False

    def update(self, now_us: int, landed_state: LandedState) -> str:
        """The reason to disarm now ("" to stay armed)."""
        if self._armed_at_us is None:
            return ""
        on_ground = landed_state is LandedState.ON_GROUND
        if not on_ground:
            self.has_taken_off = True
            self._landed_since_us = None
            return ""
        if self.has_taken_off:
            limit = self._params[COM_DISARM_LAND]
            if self._landed_since_us is None:
                self._landed_since_us = now_us
            if limit > 0 and now_us - self._landed_since_us >= limit * 1e6:
                return f"Auto-disarmed: landed (COM_DISARM_LAND {limit:g} s)"
            return ""
        limit = self._params[COM_DISARM_PRFLT]
        if limit > 0 and now_us - self._armed_at_us >= limit * 1e6:
            return f"Auto-disarmed: no takeoff within COM_DISARM_PRFLT ({limit:g} s)"
        return ""
