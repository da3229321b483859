"""Is the position estimate good enough to fly position modes? PX4's check, with hysteresis.

As PX4's ``EstimatorChecks::checkPosVelValidity``: a valid estimate becomes invalid when its
horizontal error (eph) reaches 2.5 x COM_POS_FS_EPH, when it is stale (older than 1 s) or when
the estimator is not converged; an invalid one becomes valid again only after its eph has stayed
below COM_POS_FS_EPH for a 1 s probation. Arming uses the stricter limit (eph below
COM_POS_FS_EPH), see :mod:`autopilot.commander.arming`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.messages import VehicleEstimate
from autopilot.params import ParamStore, declare

COM_POS_FS_EPH = declare("COM_POS_FS_EPH", 5.0, unit="m", min=-1.0, max=400.0,
                         description="Horizontal position error that makes the estimate invalid "
                                     "(x2.5 once valid; -1: no accuracy check)")

INVALIDATE_FACTOR = 2.5  # PX4: threshold for invalidation is 2.5 x the one for validation
PROBATION_US = 1_000_000  # PX4: good data for 1 s before an invalid estimate is valid again
STALE_US = 1_000_000  # PX4 COM_POS_FS_DELAY default: an estimate older than this is stale


def horizontal_eph_m(estimate: VehicleEstimate) -> float:
    """Horizontal position standard deviation, sqrt(var_n + var_e), as PX4's eph."""
    s = estimate.position_std_m
    return float(math.hypot(float(s[0]), float(s[1])))


def eph_limit_m(params: ParamStore) -> float:
    v = params[COM_POS_FS_EPH]
    return math.inf if v < 0 else float(v)


def estimate_problem(now_us: int, estimate: VehicleEstimate | None, eph_max_m: float) -> str:
    """Why ``estimate`` is not usable for position control at ``eph_max_m`` ("" if it is)."""
    if estimate is None:
        return "no position estimate"
    if not estimate.health.converged:
        return "estimator not converged"
    age_us = now_us - estimate.time_us
    if age_us > STALE_US:
        return f"position estimate stale ({age_us * 1e-6:.1f} s old)"
    eph = horizontal_eph_m(estimate)
    if not eph < eph_max_m:
        return f"position estimate inaccurate (eph {eph:.1f} m >= {eph_max_m:g} m)"
    return ""


@dataclass(frozen=True)
class PositionValidity:
    valid: bool
    eph_m: float | None
    reason: str = ""  # why invalid ("" when valid)


class PositionCheck:
    """The hysteresis state of position validity; feed it every estimate (any rate, time must
    not go backwards). Calling it twice at the same time is harmless."""

    def __init__(self, params: ParamStore):
        self._params = params
        self._valid = False
        self._last_fail_us: int | None = None
        self.last = PositionValidity(False, None, "no position estimate")

    def update(self, now_us: int, estimate: VehicleEstimate | None) -> PositionValidity:
        limit = eph_limit_m(self._params)
        problem = estimate_problem(now_us, estimate,
                                   limit * INVALIDATE_FACTOR if self._valid else limit)
        if problem:
            self._valid = False
            self._last_fail_us = now_us
        elif not self._valid and (self._last_fail_us is None
                                  or now_us - self._last_fail_us >= PROBATION_US):
            self._valid = True
        elif not self._valid:
            problem = "position estimate on probation after a failure"
        eph = horizontal_eph_m(estimate) if estimate is not None else None
        self.last = PositionValidity(self._valid, eph, "" if self._valid else problem)
        return self.last
