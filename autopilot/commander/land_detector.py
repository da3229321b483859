"""The multicopter land detector: ON_GROUND / TAKEOFF / IN_AIR / LANDING from the estimate.

PX4's ``MulticopterLandDetector`` in three stages over LNDMC_TRIG_TIME (T); each ends at once
when its condition fails:

1. ground contact: low thrust (setpoint at most LNDMC_LOW_T_THR x hover thrust), no vertical
   movement (|v_down| <= LNDMC_Z_VEL_MAX) and no horizontal movement (<= LNDMC_XY_VEL_MAX),
   held for T/3;
2. maybe landed: ground contact and no rotation (roll/pitch rate <= LNDMC_ROT_MAX), held 2T/3;
3. landed: the same, held for T.

(PX4 chains three T/3 hysteresis stages, so its total depends a little on the update rate;
here the times count from the start of the condition, the same at any rate.) While maybe
landed the velocity and rate thresholds widen 2.5x (PX4), because a vehicle on the ground
spinning its propellers up and down shakes the estimate. Disarmed means landed.

The MAVLink landed state: landed -> ON_GROUND. Not landed: TAKEOFF until the vehicle first
climbs LNDMC_TKO_ALT above home; then IN_AIR, or LANDING while the ground-contact conditions hold
(the landed sequence has begun) or while it sinks (faster than LNDMC_Z_VEL_MAX) below
LNDMC_TKO_ALT. Altitudes are above home: ``-down - home_alt_m`` (see
:mod:`autopilot.commander.geofence`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.messages import LandedState, VehicleEstimate
from autopilot.params import ParamStore, declare

LNDMC_Z_VEL_MAX = declare("LNDMC_Z_VEL_MAX", 0.25, unit="m/s", min=0.0, max=5.0,
                          description="Max vertical speed in the landed state")
LNDMC_XY_VEL_MAX = declare("LNDMC_XY_VEL_MAX", 1.5, unit="m/s", min=0.0, max=10.0,
                           description="Max horizontal speed in the landed state")
LNDMC_ROT_MAX = declare("LNDMC_ROT_MAX", 20.0, unit="deg/s", min=0.0, max=360.0,
                        description="Max roll/pitch rate in the landed state")
LNDMC_TRIG_TIME = declare("LNDMC_TRIG_TIME", 1.0, unit="s", min=0.1, max=10.0,
                          description="Time the landed conditions must hold before landed")
LNDMC_LOW_T_THR = declare("LNDMC_LOW_T_THR", 0.3, unit="norm", min=0.1, max=0.9,
                          description="Low-thrust threshold as a fraction of the hover thrust")
LNDMC_TKO_ALT = declare("LNDMC_TKO_ALT", 1.0, unit="m", min=0.1, max=10.0,
                        description="mavrace: height above home that ends TAKEOFF; a descent "
                                    "below it reports LANDING")

WIDEN = 2.5  # PX4: thresholds while maybe landed


@dataclass(frozen=True)
class LandDetection:
    landed_state: LandedState
    landed: bool
    maybe_landed: bool
    ground_contact: bool
    alt_above_home_m: float | None

    @property
    def in_air(self) -> bool:
        return self.landed_state is not LandedState.ON_GROUND


class _Held:
    """How long a condition has held (0 when it does not)."""

    def __init__(self):
        self.since_us: float | None = -math.inf  # start landed (disarmed)

    def update(self, condition: bool, now_us: int) -> float:
        if not condition:
            self.since_us = None
            return 0.0
        if self.since_us is None:
            self.since_us = now_us
        return now_us - self.since_us

    def force(self) -> None:
        self.since_us = -math.inf


class LandDetector:
    """Feed :meth:`update` with every estimate; time must not go backwards."""

    def __init__(self, params: ParamStore):
        self._params = params
        self._contact = _Held()  # ground-contact conditions
        self._still = _Held()  # ground contact and no rotation
        self._was_maybe = True
        self._reached_tko_alt = False
        self.last = LandDetection(LandedState.ON_GROUND, True, True, True, None)

    def __repr__(self) -> str:
        return (f"LandDetector({self.last.landed_state.name}, "
                f"reached_tko_alt={self._reached_tko_alt})")

    def update(self, now_us: int, *, armed: bool, estimate: VehicleEstimate | None,
               thrust_sp_norm: float | None, hover_thrust_norm: float = 0.5,
               home_alt_m: float = 0.0) -> LandDetection:
        """``thrust_sp_norm``: the collective thrust setpoint (None: none commanded, idle);
        ``hover_thrust_norm``: the current hover-thrust estimate; ``home_alt_m``: home's height
        in the local frame. Without an estimate the last verdict stands."""
        if not armed:
            self._contact.force()
            self._still.force()
            self._was_maybe, self._reached_tko_alt = True, False
            alt = None if estimate is None else -float(estimate.position_ned_m[2]) - home_alt_m
            self.last = LandDetection(LandedState.ON_GROUND, True, True, True, alt)
            return self.last
        if estimate is None:
            return self.last
        p = self._params
        widen = WIDEN if self._was_maybe else 1.0
        v = np.asarray(estimate.velocity_ned_mps, dtype=float)
        rates = np.asarray(estimate.rates_frd_radps, dtype=float)
        alt = -float(estimate.position_ned_m[2]) - home_alt_m
        thrust = 0.0 if thrust_sp_norm is None else float(thrust_sp_norm)
        low_thrust = thrust <= p[LNDMC_LOW_T_THR] * hover_thrust_norm
        still_z = abs(v[2]) <= p[LNDMC_Z_VEL_MAX] * widen
        still_xy = math.hypot(v[0], v[1]) <= p[LNDMC_XY_VEL_MAX] * widen
        no_rotation = math.hypot(rates[0], rates[1]) <= math.radians(p[LNDMC_ROT_MAX]) * widen
        trig_us = p[LNDMC_TRIG_TIME] * 1e6
        contact = low_thrust and still_z and still_xy
        ground = self._contact.update(contact, now_us) >= trig_us / 3
        still_us = self._still.update(contact and no_rotation, now_us)
        maybe = ground and still_us >= 2 * trig_us / 3
        landed = maybe and still_us >= trig_us
        self._was_maybe = maybe
        self.last = LandDetection(self._landed_state(landed, contact, alt, v[2]), landed, maybe,
                                  ground, alt)
        return self.last

    def _landed_state(self, landed: bool, contact: bool, alt_m: float,
                      v_down_mps: float) -> LandedState:
        tko_alt = self._params[LNDMC_TKO_ALT]
        if landed:
            self._reached_tko_alt = False
            return LandedState.ON_GROUND
        if not self._reached_tko_alt:
            if alt_m < tko_alt:
                return LandedState.TAKEOFF
            self._reached_tko_alt = True
        sinking_low = alt_m < tko_alt and v_down_mps > self._params[LNDMC_Z_VEL_MAX]
        return LandedState.LANDING if contact or sinking_low else LandedState.IN_AIR
