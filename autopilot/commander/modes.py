"""PX4 flight modes: the custom_mode encoding, PX4's names, and what each mode needs to run.

A PX4 HEARTBEAT carries the mode in ``custom_mode = (main << 16) | (sub << 24)``; the low 16
bits are zero. MAV_CMD_DO_SET_MODE carries it as param2 = main, param3 = sub.

What each mode needs (:data:`REQUIREMENTS`) follows PX4's ``mode_requirements.cpp`` with one
deliberate difference. mavrace has no RC receiver: manual control exists only while a ground
station streams MANUAL_CONTROL. So:

- POSCTL does **not** need manual control here. Centred sticks in PX4's position mode mean "hold
  this position", and that is what POSCTL does when no stick input arrives (like AUTO.LOITER).
  It still needs a position estimate. PX4 requires manual control for POSCTL.
- ALTCTL, STABILIZED, ACRO and MANUAL need manual control. Without stick input, ALTCTL holds
  altitude but drifts with the wind, STABILIZED holds only attitude, and ACRO and MANUAL hold
  nothing, so the vehicle would drift or fall. They are refused with a readable reason.
- AUTO.READY is a heartbeat-only sub-mode: it decodes, but it cannot be commanded.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

OFFBOARD_MIN_RATE_HZ = 2.0  # PX4: a setpoint stream of at least 2 Hz before entering OFFBOARD


class UnknownModeError(ValueError):
    """A custom_mode or (main, sub) pair that names no mode this autopilot knows."""


class FlightMode(Enum):
    """A PX4 flight mode: (main mode, sub mode, PX4 name)."""
    MANUAL = (1, 0, "MANUAL")
    ALTCTL = (2, 0, "ALTCTL")
    POSCTL = (3, 0, "POSCTL")
    AUTO_READY = (4, 1, "AUTO.READY")
    AUTO_TAKEOFF = (4, 2, "AUTO.TAKEOFF")
    AUTO_LOITER = (4, 3, "AUTO.LOITER")
    AUTO_MISSION = (4, 4, "AUTO.MISSION")
    AUTO_RTL = (4, 5, "AUTO.RTL")
    AUTO_LAND = (4, 6, "AUTO.LAND")
    ACRO = (5, 0, "ACRO")
    OFFBOARD = (6, 0, "OFFBOARD")
    STABILIZED = (7, 0, "STABILIZED")

    def __init__(self, main: int, sub: int, px4_name: str):
        self.main = main
        self.sub = sub
        self.px4_name = px4_name

    @property
    def custom_mode(self) -> int:
        """The HEARTBEAT custom_mode of this mode."""
        return (self.main << 16) | (self.sub << 24)

    def __str__(self) -> str:
        return self.px4_name

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> "FlightMode":
        """Decode a HEARTBEAT custom_mode; raises :class:`UnknownModeError`."""
        if isinstance(custom_mode, bool) or not isinstance(custom_mode, int):
            raise UnknownModeError(f"custom_mode must be an integer, got {custom_mode!r}")
        if not 0 <= custom_mode < 1 << 32 or custom_mode & 0xFFFF:
            raise UnknownModeError(f"custom_mode {custom_mode} (0x{custom_mode:08x}) is not a "
                                   "PX4 mode: the low 16 bits must be zero")
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        for mode in cls:
            if (mode.main, mode.sub) == (main, sub):
                return mode
        raise UnknownModeError(f"custom_mode {custom_mode} (main {main}, sub {sub}) is not a "
                               "PX4 mode this autopilot knows")

    @classmethod
    def from_main_sub(cls, main: int | float, sub: int | float = 0) -> "FlightMode":
        """Decode MAV_CMD_DO_SET_MODE's param2/param3 (floats that hold integers are
        accepted). As PX4 does, main AUTO with sub 0 means AUTO.MISSION."""
        m, s = _as_mode_int(main, "main mode"), _as_mode_int(sub, "sub mode")
        if m == 4 and s == 0:
            return cls.AUTO_MISSION
        for mode in cls:
            if (mode.main, mode.sub) == (m, s):
                return mode
        raise UnknownModeError(f"main mode {m}, sub mode {s} is not a PX4 mode this autopilot "
                               "knows")

    @classmethod
    def from_name(cls, name: str) -> "FlightMode":
        """Look a mode up by its PX4 name (``"AUTO.LOITER"``) or enum name (``"AUTO_LOITER"``)."""
        key = name.strip().upper()
        for mode in cls:
            if key in (mode.px4_name, mode.name):
                return mode
        raise UnknownModeError(f"{name!r} is not a PX4 mode name "
                               f"({', '.join(m.px4_name for m in cls)})")


def _as_mode_int(value, what: str) -> int:
    if isinstance(value, bool):
        raise UnknownModeError(f"{what} must be a number, got {value!r}")
    if isinstance(value, float):
        if not math.isfinite(value) or not value.is_integer():
            raise UnknownModeError(f"{what} must be a whole number, got {value!r}")
        value = int(value)
    if not isinstance(value, int) or not 0 <= value <= 255:
        raise UnknownModeError(f"{what} must be an integer in 0..255, got {value!r}")
    return value


# --------------------------------------------------------------------------- requirements
@dataclass(frozen=True)
class Capabilities:
    """What the vehicle has right now, as the commander judged it this update.

    ``offboard_signal``: an offboard setpoint stream of at least :data:`OFFBOARD_MIN_RATE_HZ`
    whose last setpoint is newer than COM_OF_LOSS_T. ``offboard_needs_position``: the stream
    carries position or velocity setpoints (attitude and rate setpoints fly without one)."""
    position_valid: bool = False
    home_valid: bool = False
    mission_available: bool = False
    offboard_signal: bool = False
    manual_control: bool = False
    offboard_needs_position: bool = True


@dataclass(frozen=True)
class ModeRequirements:
    position: bool = False
    home: bool = False
    mission: bool = False
    offboard_signal: bool = False
    manual_control: bool = False
    prevents_arming: bool = False  # PX4: cannot arm while this mode is selected
    commandable: bool = True  # False: decodes from a heartbeat but cannot be requested


REQUIREMENTS: dict[FlightMode, ModeRequirements] = {
    FlightMode.MANUAL: ModeRequirements(manual_control=True),
    FlightMode.ALTCTL: ModeRequirements(manual_control=True),
    FlightMode.POSCTL: ModeRequirements(position=True),  # no stick input = hold (see above)
    FlightMode.AUTO_READY: ModeRequirements(commandable=False),
    FlightMode.AUTO_TAKEOFF: ModeRequirements(position=True),
    FlightMode.AUTO_LOITER: ModeRequirements(position=True),
    FlightMode.AUTO_MISSION: ModeRequirements(position=True, mission=True),
    FlightMode.AUTO_RTL: ModeRequirements(position=True, home=True, prevents_arming=True),
    FlightMode.AUTO_LAND: ModeRequirements(position=True, prevents_arming=True),
    FlightMode.ACRO: ModeRequirements(manual_control=True),
    FlightMode.OFFBOARD: ModeRequirements(offboard_signal=True),  # + position, see below
    FlightMode.STABILIZED: ModeRequirements(manual_control=True),
}

_WHY_MANUAL = {
    FlightMode.ALTCTL: "it holds altitude only and would drift with the wind",
    FlightMode.STABILIZED: "it holds attitude only and would not hold altitude",
    FlightMode.ACRO: "it flies body rates from the sticks and would not stay level",
    FlightMode.MANUAL: "it flies from the sticks alone",
}


def unmet_requirements(mode: FlightMode, caps: Capabilities) -> list[str]:
    """Readable reasons why ``mode`` cannot run with ``caps``; empty when it can."""
    req = REQUIREMENTS[mode]
    out = []
    if not req.commandable:
        out.append(f"{mode.px4_name} is reported by the vehicle and cannot be commanded")
    needs_position = req.position or (mode is FlightMode.OFFBOARD and caps.offboard_needs_position)
    if needs_position and not caps.position_valid:
        out.append("no valid position estimate")
    if req.home and not caps.home_valid:
        out.append("no home position")
    if req.mission and not caps.mission_available:
        out.append("no mission")
    if req.offboard_signal and not caps.offboard_signal:
        out.append(f"no offboard setpoint stream (needs >= {OFFBOARD_MIN_RATE_HZ:g} Hz)")
    if req.manual_control and not caps.manual_control:
        out.append(f"no manual control input (RC or MANUAL_CONTROL): {_WHY_MANUAL[mode]}")
    return out


def can_run(mode: FlightMode, caps: Capabilities) -> bool:
    return not unmet_requirements(mode, caps)


def needs_manual_control(mode: FlightMode) -> bool:
    return REQUIREMENTS[mode].manual_control


def prevents_arming(mode: FlightMode) -> bool:
    return REQUIREMENTS[mode].prevents_arming
