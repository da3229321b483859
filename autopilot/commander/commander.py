"""The commander: arming state, flight mode, failsafe, as one pure core.

It owns what PX4's Commander owns for a multicopter, wired from the small cores beside it:
:mod:`arming` (pre-arm checks, auto-disarm), :mod:`failsafe` (which action when something
fails), :mod:`estimator_check` (is the position usable), :mod:`geofence`, :mod:`modes`. The
caller runs the land detector, measures link ages and passes everything in
:class:`~autopilot.commander.inputs.CommanderInputs`; time is the ``now_us`` argument (the
flyer's clock) and must not go backwards across calls. Nothing here reads a clock or does I/O.

Modes, as PX4: the *user mode* is the last mode requested (commands, or the commander itself
when AUTO.TAKEOFF or AUTO.MISSION finish into AUTO.LOITER). A failsafe may fly another mode
while the user mode is kept; a new mode request takes control back where the failsafe allows
it. On disarm the user mode returns to the last requested mode that allows arming (PX4's
``UserModeIntention``): after an AUTO.LAND or AUTO.RTL landing that is usually AUTO.LOITER.
AUTO.LAND can always be requested; the other modes are refused while their requirements
(:data:`~autopilot.commander.modes.REQUIREMENTS`) are not met.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass

from autopilot.commander.arming import AutoDisarm, disarm_refusal, prearm_checks
from autopilot.commander.battery import BatteryWarning
from autopilot.commander.estimator_check import PositionCheck
from autopilot.commander.failsafe import (COM_OF_LOSS_T, Failsafe, FailsafeAction,
                                          FailsafeInputs, FailsafeState)
from autopilot.commander.geofence import (GF_MAX_HOR_DIST, GF_MAX_VER_DIST, NO_FENCE,
                                          FenceStatus, combine, fence_breach,
                                          home_distance_breach)
from autopilot.commander.inputs import CommanderInputs
from autopilot.commander.modes import FlightMode, prevents_arming, unmet_requirements
from autopilot.commander.result import Result, Severity, StatusText, status_text
from autopilot.messages import LandedState
from autopilot.params import ParamStore


class ClockError(ValueError):
    """``now_us`` went backwards between two calls."""


@dataclass(frozen=True)
class CommanderStatus:
    """The commander after one update.

    mode: the mode flown now (the HEARTBEAT's custom_mode); user_mode: the mode last
    requested; failsafe_mode: the mode a failsafe forces (None: none), so that
    ``mode == failsafe_mode or user_mode``. armable / prearm_failures: the pre-arm verdict
    while disarmed (MAVLink's PREARM_CHECK health bit). messages: every message since the last
    update (STATUSTEXT), oldest first."""
    time_us: int
    armed: bool
    mode: FlightMode
    user_mode: FlightMode
    failsafe_mode: FlightMode | None
    landed_state: LandedState
    failsafe_action: FailsafeAction
    failsafe_delayed_action: FailsafeAction
    failsafe_cause: str
    user_takeover: bool
    terminated: bool
    position_valid: bool
    battery_warning: BatteryWarning
    fence: FenceStatus
    armable: bool
    prearm_failures: tuple[str, ...]
    messages: tuple[StatusText, ...]

    @property
    def custom_mode(self) -> int:
        return self.mode.custom_mode


class Commander:
    def __init__(self, params: ParamStore, *, initial_mode: FlightMode = FlightMode.AUTO_LOITER):
        self._params = params
        self._failsafe = Failsafe(params)
        self._position = PositionCheck(params)
        self._auto_disarm = AutoDisarm(params)
        self._armed = False
        self._terminated = False
        self._user_mode = initial_mode
        self._mode_after_disarm = (initial_mode if _armable_home_mode(initial_mode)
                                   else FlightMode.AUTO_LOITER)
        self._mode_changed = False
        self._flown_mode = initial_mode
        self._landed_state = LandedState.ON_GROUND
        self._fence_floor_active = False
        self._last_inputs: CommanderInputs | None = None
        self._last_us: int | None = None
        self._messages: list[StatusText] = []
        self.status: CommanderStatus | None = None

    def __repr__(self) -> str:
        return (f"Commander(armed={self._armed}, user_mode={self._user_mode}, "
                f"landed={self._landed_state.name}, terminated={self._terminated}, "
                f"{self._failsafe!r})")

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def user_mode(self) -> FlightMode:
        return self._user_mode

    # ----------------------------------------------------------------- commands
    def arm(self, now_us: int, inputs: CommanderInputs) -> Result:
        """Arm if every pre-arm check passes; each failure is also sent as a message."""
        self._tick(now_us)
        if self._armed:
            return Result(True, "already armed")
        fails = prearm_checks(now_us, inputs, self._params, self._user_mode,
                              terminated=self._terminated)
        if fails:
            for f in fails:
                self._say(now_us, Severity.CRITICAL, f.reason)
            return Result(False, fails[0].reason, tuple(f.reason for f in fails))
        self._set_armed(now_us, True, f"Armed in {self._user_mode}")
        return Result(True, "armed")

    def disarm(self, now_us: int, force: bool = False) -> Result:
        """Disarm; without ``force`` only on the ground (as of the last update)."""
        self._tick(now_us)
        if not self._armed:
            return Result(True, "already disarmed")
        why = disarm_refusal(self._landed_state, force)
        if why:
            self._say(now_us, Severity.CRITICAL, why)
            return Result(False, why)
        self._set_armed(now_us, False, "Disarmed (forced)" if force else "Disarmed")
        return Result(True, "disarmed")

    def kill(self, now_us: int) -> Result:
        """Motors off now, in the air too (MAVLink: disarm with param2 = 21196)."""
        return self.disarm(now_us, force=True)

    def terminate(self, now_us: int) -> Result:
        """Flight termination (MAV_CMD_DO_FLIGHTTERMINATION): motors off; no arming until the
        commander is made anew (PX4: reboot)."""
        self._tick(now_us)
        self._terminated = True
        self._say(now_us, Severity.EMERGENCY, "Flight termination commanded")
        if self._armed:
            self._set_armed(now_us, False, "Disarmed (flight terminated)")
        return Result(True, "terminated")

    def set_mode(self, now_us: int, mode: FlightMode,
                 inputs: CommanderInputs | None = None) -> Result:
        """Request ``mode``; refused (with the reason, also sent as a message) when its
        requirements fail. ``inputs`` None: the last update's."""
        self._tick(now_us)
        if not isinstance(mode, FlightMode):
            raise TypeError(f"mode must be a FlightMode, got {mode!r}")
        why = self._mode_refusal(now_us, mode, inputs or self._last_inputs)
        if why:
            self._say(now_us, Severity.CRITICAL, why)
            return Result(False, why)
        self._user_mode = mode
        self._mode_changed = True
        if _armable_home_mode(mode):
            self._mode_after_disarm = mode
        return Result(True, mode.px4_name)

    def takeoff(self, now_us: int, inputs: CommanderInputs | None = None) -> Result:
        """MAV_CMD_NAV_TAKEOFF: AUTO.TAKEOFF (armed only); it finishes into AUTO.LOITER."""
        if not self._armed:
            self._tick(now_us)
            why = "Takeoff denied: not armed"
            self._say(now_us, Severity.CRITICAL, why)
            return Result(False, why)
        return self.set_mode(now_us, FlightMode.AUTO_TAKEOFF, inputs)

    def land(self, now_us: int, inputs: CommanderInputs | None = None) -> Result:
        """MAV_CMD_NAV_LAND: AUTO.LAND (always accepted); it ends disarmed after landing."""
        return self.set_mode(now_us, FlightMode.AUTO_LAND, inputs)

    def rtl(self, now_us: int, inputs: CommanderInputs | None = None) -> Result:
        """Return: AUTO.RTL (needs home and a position); it ends disarmed after landing."""
        return self.set_mode(now_us, FlightMode.AUTO_RTL, inputs)

    def _mode_refusal(self, now_us: int, mode: FlightMode,
                      inputs: CommanderInputs | None) -> str:
        head = f"{mode.px4_name} denied: "
        if self._terminated:
            return head + "flight terminated"
        if mode is FlightMode.AUTO_LAND:
            return ""  # landing is always possible; without a position the failsafe descends
        if inputs is None:
            return head + "no vehicle state yet"
        pos = self._position.update(now_us, inputs.estimate)
        caps = inputs.capabilities(pos.valid, self._params[COM_OF_LOSS_T])
        unmet = unmet_requirements(mode, caps)
        if not unmet:
            return ""
        if not caps.position_valid and pos.reason and not pos.reason.startswith("no "):
            unmet = [f"{u} ({pos.reason})" if "position" in u else u for u in unmet]
        if mode is FlightMode.OFFBOARD and not caps.offboard_signal:
            age = inputs.offboard_setpoint_age_s
            unmet.append(f"stream at {inputs.offboard_setpoint_rate_hz:.1f} Hz, last setpoint "
                         + (f"{age:.1f} s ago" if age is not None else "never")
                         + f" (COM_OF_LOSS_T {self._params[COM_OF_LOSS_T]:g} s)")
        return head + "; ".join(unmet)

    # ----------------------------------------------------------------- update
    def update(self, now_us: int, inputs: CommanderInputs) -> CommanderStatus:
        """One commander cycle: position check, fence, mode completion, failsafe, disarms."""
        self._tick(now_us)
        self._last_inputs = inputs
        self._landed_state = inputs.landed_state
        pos = self._position.update(now_us, inputs.estimate)
        caps = inputs.capabilities(pos.valid, self._params[COM_OF_LOSS_T])
        fence = self._fence_status(inputs)
        self._complete_auto_task(now_us, inputs)
        fs = self._failsafe.update(now_us, FailsafeInputs(
            armed=self._armed, landed_state=inputs.landed_state, user_mode=self._user_mode,
            caps=caps, user_mode_changed=self._mode_changed, position_problem=pos.reason,
            fence=fence, battery_remaining_frac=inputs.battery_remaining_frac,
            gcs_link_age_s=inputs.gcs_link_age_s,
            offboard_setpoint_age_s=inputs.offboard_setpoint_age_s))
        self._mode_changed = False
        self._messages.extend(fs.messages)
        self._apply_failsafe(now_us, fs)
        if self._armed:
            why = self._auto_disarm.update(now_us, inputs.landed_state)
            if why:
                self._set_armed(now_us, False, why)
        return self._publish(now_us, inputs, fs, pos.valid, fence)

    def _fence_status(self, inputs: CommanderInputs) -> FenceStatus:
        """The fence floor counts once the vehicle has been above it since arming (the climb
        after takeoff is no breach), and not while landing (AUTO.LAND, AUTO.RTL, or the land
        detector reports LANDING or ON_GROUND), so a landing is never stopped at the floor."""
        est = inputs.estimate
        if est is None:
            return NO_FENCE
        if (self._armed and inputs.fence is not None
                and -float(est.position_ned_m[2]) - inputs.home_alt_m > inputs.fence.min_alt_m):
            self._fence_floor_active = True
        landing = (self._flown_mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL)
                   or inputs.landed_state in (LandedState.LANDING, LandedState.ON_GROUND))
        return combine(
            fence_breach(inputs.fence, est.position_ned_m, inputs.home_alt_m,
                         apply_floor=self._fence_floor_active and not landing),
            home_distance_breach(est.position_ned_m, inputs.home_ned_m,
                                 self._params[GF_MAX_HOR_DIST], self._params[GF_MAX_VER_DIST]))

    def _complete_auto_task(self, now_us: int, inputs: CommanderInputs) -> None:
        """AUTO.TAKEOFF and a finished AUTO.MISSION continue in AUTO.LOITER (PX4), unless a
        failsafe flies another mode."""
        done = {FlightMode.AUTO_TAKEOFF: "Takeoff complete",
                FlightMode.AUTO_MISSION: "Mission complete"}
        if (self._armed and inputs.auto_task_complete and self._user_mode in done
                and self._failsafe.state.mode is None):
            self._say(now_us, Severity.INFO, f"{done[self._user_mode]}: AUTO.LOITER")
            self._user_mode = FlightMode.AUTO_LOITER
            self._mode_after_disarm = FlightMode.AUTO_LOITER
            self._mode_changed = True

    def _apply_failsafe(self, now_us: int, fs: FailsafeState) -> None:
        if fs.action is FailsafeAction.TERMINATE and not self._terminated:
            self._terminated = True
            if self._armed:
                self._set_armed(now_us, False, f"Flight terminated by failsafe ({fs.cause})")
        elif fs.action is FailsafeAction.DISARM and self._armed:
            self._set_armed(now_us, False, f"Disarmed by failsafe ({fs.cause})")

    def _publish(self, now_us: int, inputs: CommanderInputs, fs: FailsafeState,
                 position_valid: bool, fence: FenceStatus) -> CommanderStatus:
        forced = fs.mode if self._armed else None
        mode = forced or self._user_mode
        if mode is not self._flown_mode:
            self._say(now_us, Severity.INFO, f"Mode {mode}" + (" (failsafe)" if forced else ""))
            self._flown_mode = mode
        fails = () if self._armed else tuple(
            f.reason for f in prearm_checks(now_us, inputs, self._params, self._user_mode,
                                            terminated=self._terminated))
        self.status = CommanderStatus(
            time_us=now_us, armed=self._armed, mode=mode, user_mode=self._user_mode,
            failsafe_mode=forced, landed_state=inputs.landed_state, failsafe_action=fs.action,
            failsafe_delayed_action=fs.delayed_action, failsafe_cause=fs.cause,
            user_takeover=fs.user_takeover, terminated=self._terminated,
            position_valid=position_valid, battery_warning=fs.battery_warning, fence=fence,
            armable=not self._armed and not fails, prearm_failures=fails,
            messages=tuple(self._messages))
        self._messages = []
        return self.status

    # ----------------------------------------------------------------- helpers
    def _set_armed(self, now_us: int, armed: bool, text: str) -> None:
        self._armed = armed
        self._fence_floor_active = False
        if armed:
            self._auto_disarm.reset(now_us)
        else:
            self._auto_disarm.reset(None)
            self._user_mode = self._mode_after_disarm
        self._say(now_us, Severity.INFO if armed or "failsafe" not in text else Severity.CRITICAL,
                  text)

    def _say(self, now_us: int, severity: Severity, text: str) -> None:
        self._messages.append(status_text(now_us, severity, text))

    def _tick(self, now_us: int) -> None:
        if isinstance(now_us, bool) or not isinstance(now_us, numbers.Integral):
            raise ClockError(f"now_us must be integer microseconds, got {now_us!r}")
        now_us = int(now_us)
        if self._last_us is not None and now_us < self._last_us:
            raise ClockError(f"time went backwards: {now_us} us after {self._last_us} us")
        self._last_us = now_us


def _armable_home_mode(mode: FlightMode) -> bool:
    """A mode the user mode may return to on disarm (PX4: not one that prevents arming, not
    AUTO.TAKEOFF, and a commandable one)."""
    return (not prevents_arming(mode) and mode is not FlightMode.AUTO_TAKEOFF
            and mode is not FlightMode.AUTO_READY)
