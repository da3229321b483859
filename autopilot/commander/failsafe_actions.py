"""Failsafe actions, PX4's order of precedence, and the tables from parameter values to actions.

The tables follow PX4's ``failsafe.cpp`` (``fromNavDllOrRclActParam``, ``fromGfActParam``,
``fromBatteryWarningActParam``, ``fromOffboardLossActParam``); each action says how it clears
and whether the user may take over by a mode request. See :mod:`autopilot.commander.failsafe`.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum

from autopilot.commander.battery import BatteryWarning
from autopilot.commander.modes import Capabilities, FlightMode, can_run


class FailsafeAction(IntEnum):
    """PX4's failsafe actions; a higher value takes precedence."""
    NONE = 0
    WARN = 1
    FALLBACK_POSCTL = 2
    FALLBACK_ALTCTL = 3
    FALLBACK_STABILIZED = 4
    HOLD = 5
    RTL = 6
    LAND = 7
    DESCEND = 8
    DISARM = 9
    TERMINATE = 10

    @property
    def label(self) -> str:
        return _LABELS[self]


_LABELS = {
    FailsafeAction.NONE: "None", FailsafeAction.WARN: "Warn",
    FailsafeAction.FALLBACK_POSCTL: "Position mode", FailsafeAction.FALLBACK_ALTCTL:
        "Altitude mode", FailsafeAction.FALLBACK_STABILIZED: "Stabilized mode",
    FailsafeAction.HOLD: "Hold", FailsafeAction.RTL: "Return", FailsafeAction.LAND: "Land",
    FailsafeAction.DESCEND: "Descend", FailsafeAction.DISARM: "Disarm",
    FailsafeAction.TERMINATE: "Terminate",
}

_ACTION_MODE = {
    FailsafeAction.FALLBACK_POSCTL: FlightMode.POSCTL,
    FailsafeAction.FALLBACK_ALTCTL: FlightMode.ALTCTL,
    FailsafeAction.FALLBACK_STABILIZED: FlightMode.STABILIZED,
    FailsafeAction.HOLD: FlightMode.AUTO_LOITER,
    FailsafeAction.RTL: FlightMode.AUTO_RTL,
    FailsafeAction.LAND: FlightMode.AUTO_LAND,
    FailsafeAction.DESCEND: FlightMode.AUTO_LAND,  # AUTO.LAND without a position estimate
}

TAKEOVER_ACTIONS = (FailsafeAction.HOLD, FailsafeAction.RTL, FailsafeAction.LAND,
                     FailsafeAction.DESCEND)
MOVEMENT_ACTIONS = frozenset(_ACTION_MODE)


def mode_for_action(action: FailsafeAction) -> FlightMode | None:
    """The flight mode an action flies (None: the action does not change the mode)."""
    return _ACTION_MODE.get(action)


def action_can_run(action: FailsafeAction, caps: Capabilities) -> bool:
    if action is FailsafeAction.DESCEND:
        return True  # level descent: attitude only
    return can_run(_ACTION_MODE[action], caps)


class ClearCondition(Enum):
    WHEN_CONDITION_CLEARS = "when the condition clears"
    ON_MODE_CHANGE_OR_DISARM = "after the condition clears, on a mode change or disarm"
    NEVER = "never (restart required)"


class Takeover(IntEnum):
    """Whether the user may take over by a mode request (higher is more restrictive)."""
    ALWAYS = 0
    MODE_SWITCH_ONLY = 1
    AUTO = 2  # becomes ALWAYS with a COM_FAIL_ACT_T delay, MODE_SWITCH_ONLY without
    NEVER = 3


@dataclass(frozen=True)
class ActionOptions:
    action: FailsafeAction
    clear: ClearCondition = ClearCondition.WHEN_CONDITION_CLEARS
    takeover: Takeover = Takeover.AUTO


OMC = ClearCondition.ON_MODE_CHANGE_OR_DISARM


def _final(action: FailsafeAction, clear=ClearCondition.NEVER) -> ActionOptions:
    return ActionOptions(action, clear, Takeover.NEVER)


def datalink_loss_options(nav_dll_act: int) -> ActionOptions:
    """NAV_DLL_ACT -> action (PX4 ``fromNavDllOrRclActParam``); unknown values do nothing."""
    return {1: ActionOptions(FailsafeAction.HOLD, OMC), 2: ActionOptions(FailsafeAction.RTL, OMC),
            3: ActionOptions(FailsafeAction.LAND, OMC), 5: _final(FailsafeAction.TERMINATE),
            6: _final(FailsafeAction.DISARM, ClearCondition.WHEN_CONDITION_CLEARS),
            }.get(int(nav_dll_act), ActionOptions(FailsafeAction.NONE))


def geofence_options(gf_action: int) -> ActionOptions:
    """GF_ACTION -> action (PX4 ``fromGfActParam``)."""
    return {0: ActionOptions(FailsafeAction.NONE),
            2: ActionOptions(FailsafeAction.HOLD, OMC, Takeover.MODE_SWITCH_ONLY),
            3: ActionOptions(FailsafeAction.RTL, OMC), 4: _final(FailsafeAction.TERMINATE),
            5: ActionOptions(FailsafeAction.LAND, OMC),
            }.get(int(gf_action), ActionOptions(FailsafeAction.WARN))


def battery_options(com_low_bat_act: int, level: BatteryWarning) -> ActionOptions:
    """COM_LOW_BAT_ACT and the warning level -> action (PX4 ``fromBatteryWarningActParam``):
    LOW only warns; 1 returns at both critical and emergency; 2 lands; 3 returns at critical
    and lands at emergency."""
    act, A = int(com_low_bat_act), FailsafeAction
    if level is BatteryWarning.CRITICAL:
        return ActionOptions({1: A.RTL, 2: A.LAND, 3: A.RTL}.get(act, A.WARN))
    if level is BatteryWarning.EMERGENCY:
        return ActionOptions({1: A.RTL, 2: A.LAND, 3: A.LAND}.get(act, A.WARN))
    return ActionOptions(A.WARN if level is BatteryWarning.LOW else A.NONE)


def offboard_loss_action(com_obl_rc_act: int) -> FailsafeAction:
    """COM_OBL_RC_ACT -> action (PX4 ``fromOffboardLossActParam``)."""
    A = FailsafeAction
    return {0: A.FALLBACK_POSCTL, 1: A.FALLBACK_ALTCTL, 2: A.FALLBACK_STABILIZED, 3: A.RTL,
            4: A.LAND, 5: A.HOLD, 6: A.TERMINATE, 7: A.DISARM}.get(int(com_obl_rc_act),
                                                                   A.FALLBACK_POSCTL)
