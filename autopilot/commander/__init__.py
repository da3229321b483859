"""The commander: flight modes, arming, land detection and failsafes, as pure cores.

Time is always the ``now_us`` argument (integer microseconds of the flyer's clock); nothing in
this package reads a clock, does I/O or keeps globals other than parameter declarations. It
logs on the ``mavrace.commander`` logger and hands every message for the ground station back
in :attr:`CommanderStatus.messages`.

- :mod:`.modes`: FlightMode (PX4 custom_mode encoding and names), what each mode needs.
- :mod:`.inputs`: CommanderInputs, one update's view of the vehicle.
- :mod:`.arming`: pre-arm checks, the disarm rule, auto-disarm (COM_DISARM_LAND/PRFLT).
- :mod:`.land_detector`: ON_GROUND / TAKEOFF / IN_AIR / LANDING (LNDMC_*).
- :mod:`.failsafe`, :mod:`.failsafe_actions`: the failsafe state machine and its PX4 tables.
- :mod:`.geofence`, :mod:`.battery`, :mod:`.estimator_check`: the conditions it watches.
- :mod:`.commander`: Commander, which wires them; CommanderStatus, its output.
"""
from autopilot.commander.arming import (ArmingCheck, AutoDisarm, CheckFailure, disarm_refusal,
                                        prearm_checks)
from autopilot.commander.battery import BatteryWarning, battery_warning
from autopilot.commander.commander import ClockError, Commander, CommanderStatus
from autopilot.commander.estimator_check import PositionCheck, PositionValidity
from autopilot.commander.failsafe import (Failsafe, FailsafeAction, FailsafeInputs,
                                          FailsafeState, mode_for_action)
from autopilot.commander.geofence import (FenceStatus, GeofenceError, fence_breach,
                                          home_distance_breach)
from autopilot.commander.inputs import CommanderInputError, CommanderInputs
from autopilot.commander.land_detector import LandDetection, LandDetector
from autopilot.commander.modes import (Capabilities, FlightMode, UnknownModeError, can_run,
                                       unmet_requirements)
from autopilot.commander.result import Result, Severity, StatusText

__all__ = [
    "ArmingCheck", "AutoDisarm", "BatteryWarning", "Capabilities", "CheckFailure", "ClockError",
    "Commander", "CommanderInputError", "CommanderInputs", "CommanderStatus", "Failsafe",
    "FailsafeAction", "FailsafeInputs", "FailsafeState", "FenceStatus", "FlightMode",
    "GeofenceError", "LandDetection", "LandDetector", "PositionCheck", "PositionValidity",
    "Result", "Severity", "StatusText", "UnknownModeError", "battery_warning", "can_run",
    "disarm_refusal", "fence_breach", "home_distance_breach", "mode_for_action",
    "prearm_checks", "unmet_requirements",
]
