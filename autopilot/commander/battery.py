"""Battery warning levels from the remaining charge, PX4's thresholds."""
from __future__ import annotations

from enum import IntEnum

from autopilot.params import ParamStore, declare

BAT_LOW_THR = declare("BAT_LOW_THR", 0.15, unit="norm", min=0.12, max=0.4,
                      description="Remaining charge below which the battery is low (warning)")
BAT_CRIT_THR = declare("BAT_CRIT_THR", 0.07, unit="norm", min=0.05, max=0.1,
                       description="Remaining charge below which the battery is critical "
                                   "(COM_LOW_BAT_ACT)")
BAT_EMERGEN_THR = declare("BAT_EMERGEN_THR", 0.05, unit="norm", min=0.03, max=0.07,
                          description="Remaining charge below which the battery is an "
                                      "emergency (land)")


class BatteryWarning(IntEnum):
    """PX4 battery_status warning levels (higher is worse)."""
    NONE = 0
    LOW = 1
    CRITICAL = 2
    EMERGENCY = 3


def battery_warning(remaining_frac: float | None, params: ParamStore) -> BatteryWarning:
    """The warning level of a remaining charge (0..1); None (unknown) is no warning.
    The worst level is tested first, so misordered thresholds still give the worst match."""
    if remaining_frac is None:
        return BatteryWarning.NONE
    if remaining_frac < params[BAT_EMERGEN_THR]:
        return BatteryWarning.EMERGENCY
    if remaining_frac < params[BAT_CRIT_THR]:
        return BatteryWarning.CRITICAL
    if remaining_frac < params[BAT_LOW_THR]:
        return BatteryWarning.LOW
    return BatteryWarning.NONE
