"""The failsafe state machine: which action the vehicle takes when something goes wrong.

A pure core modelled on PX4's ``failsafe/framework.cpp`` and ``failsafe.cpp`` (whose
``failsafe_test.cpp`` the tests mirror). Each update gets :class:`FailsafeInputs`; every
*source* (data link, geofence, battery level, mode requirements) whose condition holds keeps an
*entry* with an action, a clear condition and a user-takeover rule. The most severe action of
all entries wins, in PX4's order::

    NONE < WARN < FALLBACK_POSCTL < FALLBACK_ALTCTL < FALLBACK_STABILIZED
         < HOLD < RTL < LAND < DESCEND < DISARM < TERMINATE

Rules, as PX4:

- Clear conditions. A data-link, geofence or battery action is not undone when its condition
  clears: it stays until the user requests a mode (or disarms). Mode fallbacks (offboard
  setpoints lost, position estimate lost, mission gone) clear with their condition, and the
  vehicle returns to the user's mode. TERMINATE never clears (restart required).
- Delay (COM_FAIL_ACT_T). An RTL/LAND/DESCEND from data-link, battery, or geofence RTL/LAND is
  preceded by that long in HOLD, during which the user can switch modes.
- User takeover. A mode request while HOLD/RTL/LAND/DESCEND is active takes control back
  (the action drops to WARN) unless an active action forbids it (TERMINATE, DISARM). A new
  action of HOLD or worse ends the takeover.
- Escalation. An action whose mode cannot run falls through the chain (fallbacks -> HOLD ->
  RTL -> LAND -> DESCEND), e.g. RTL without home or position becomes LAND or DESCEND.
- Nothing acts while disarmed (except a TERMINATE, which stays). Data-link loss is ignored in
  AUTO.LAND; an RTL while the user already lands is only a warning.

mavrace addition: on the ground (landed state ON_GROUND) a failsafe never takes off: the
fallbacks, HOLD and RTL become LAND (PX4's RTL does nothing once landed), so the vehicle stays
down and the auto-disarm (COM_DISARM_LAND / COM_DISARM_PRFLT) disarms it; a mode request still
takes over. DISARM and TERMINATE act on the ground too.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum

from autopilot.commander.battery import (BAT_CRIT_THR, BAT_EMERGEN_THR, BAT_LOW_THR,
                                         BatteryWarning, battery_warning)
from autopilot.commander.failsafe_actions import (MOVEMENT_ACTIONS, OMC, TAKEOVER_ACTIONS,
                                                  ActionOptions, ClearCondition,
                                                  FailsafeAction, Takeover, action_can_run,
                                                  battery_options, datalink_loss_options,
                                                  geofence_options, mode_for_action,
                                                  offboard_loss_action)
from autopilot.commander.geofence import GF_ACTION, FenceStatus
from autopilot.commander.modes import Capabilities, FlightMode, can_run, unmet_requirements
from autopilot.commander.result import Severity, StatusText, status_text
from autopilot.messages import LandedState
from autopilot.params import ParamStore, declare


NAV_DLL_ACT = declare("NAV_DLL_ACT", 0, min=0, max=6, is_int=True,
                      description="GCS connection loss action: 0 off, 1 hold, 2 return, 3 land, "
                                  "5 terminate, 6 disarm")
COM_DL_LOSS_T = declare("COM_DL_LOSS_T", 10, unit="s", min=5, max=300, is_int=True,
                        description="Time without a GCS heartbeat after which the link is lost")
COM_LOW_BAT_ACT = declare("COM_LOW_BAT_ACT", 0, min=0, max=3, is_int=True,
                          description="Battery failsafe: 0 warning, 1 return, 2 land, 3 return "
                                      "at critical and land at emergency level")
COM_OBL_RC_ACT = declare("COM_OBL_RC_ACT", 0, min=0, max=7, is_int=True,
                         description="Offboard loss action: 0 position, 1 altitude, "
                                     "2 stabilized, 3 return, 4 land, 5 hold, 6 terminate, "
                                     "7 disarm")
COM_OF_LOSS_T = declare("COM_OF_LOSS_T", 1.0, unit="s", min=0.0, max=60.0,
                        description="Time without an offboard setpoint after which offboard "
                                    "control is lost")
COM_FAIL_ACT_T = declare("COM_FAIL_ACT_T", 5.0, unit="s", min=0.0, max=25.0,
                         description="Hold this long before a failsafe RTL/land, for the user "
                                     "to react (0: no delay)")


# --------------------------------------------------------------------------- inputs / outputs
@dataclass(frozen=True)
class FailsafeInputs:
    """One update of the failsafe state machine.

    ``user_mode`` is the mode the user asked for last (not the one a failsafe forces);
    ``user_mode_changed``: a mode request was accepted since the previous update (even one for
    the same mode: that is how the user takes control back). ``caps``: what the vehicle has
    (``caps.position_valid`` carries the estimator check, ``position_problem`` its reason).
    Durations are the caller's (see :mod:`autopilot.commander.inputs`)."""
    armed: bool
    landed_state: LandedState
    user_mode: FlightMode
    caps: Capabilities
    user_mode_changed: bool = False
    position_problem: str = ""
    fence: FenceStatus | None = None
    battery_remaining_frac: float | None = None
    gcs_link_age_s: float | None = None
    offboard_setpoint_age_s: float | None = None

    @property
    def in_air(self) -> bool:
        return self.landed_state is not LandedState.ON_GROUND


@dataclass(frozen=True)
class FailsafeState:
    """The failsafe's verdict. ``action`` is what the vehicle does now; during the
    COM_FAIL_ACT_T delay it is HOLD and ``delayed_action`` says what follows."""
    action: FailsafeAction = FailsafeAction.NONE
    delayed_action: FailsafeAction = FailsafeAction.NONE
    delay_remaining_s: float = 0.0
    cause: str = ""
    user_takeover: bool = False
    battery_warning: BatteryWarning = BatteryWarning.NONE
    active: tuple[str, ...] = ()  # causes of every active entry
    messages: tuple[StatusText, ...] = ()

    @property
    def mode(self) -> FlightMode | None:
        """The mode this failsafe forces (None: the user's mode stands)."""
        return mode_for_action(self.action)


class _Source(Enum):
    DATALINK = "data link lost"
    GEOFENCE = "geofence breached"
    BATTERY_LOW = "battery low"
    BATTERY_CRITICAL = "battery critical"
    BATTERY_EMERGENCY = "battery emergency"
    MODE = "mode cannot run"


_BATTERY_SOURCE = {BatteryWarning.LOW: _Source.BATTERY_LOW,
                   BatteryWarning.CRITICAL: _Source.BATTERY_CRITICAL,
                   BatteryWarning.EMERGENCY: _Source.BATTERY_EMERGENCY}


@dataclass
class _Entry:
    action: FailsafeAction
    clear: ClearCondition
    takeover: Takeover
    cause: str
    condition: bool = True
    activated: bool = True


@dataclass
class _Selection:
    action: FailsafeAction = FailsafeAction.NONE
    delayed: FailsafeAction = FailsafeAction.NONE
    cause: str = ""
    takeover: bool = False
    escalated_from: FailsafeAction | None = None
    requested: FailsafeAction = FailsafeAction.NONE  # before takeover, escalation, ground rule


# --------------------------------------------------------------------------- the machine
class Failsafe:
    """Feed :meth:`update` at any rate; ``now_us`` must not go backwards."""

    def __init__(self, params: ParamStore):
        self._params = params
        self._entries: dict[_Source, _Entry] = {}
        self._last_condition: dict[_Source, bool] = {}
        self._sel = _Selection()
        self._delay_us = 0
        self._start_delay_us = self._configured_delay_us()
        self._battery = BatteryWarning.NONE
        self._last_us: int | None = None
        self.state = FailsafeState()

    def __repr__(self) -> str:
        return (f"Failsafe(action={self._sel.action.name}, delayed={self._sel.delayed.name}, "
                f"takeover={self._sel.takeover}, entries={[s.name for s in self._entries]})")

    def _configured_delay_us(self) -> int:
        return int(round(self._params[COM_FAIL_ACT_T] * 1e6))

    def update(self, now_us: int, inp: FailsafeInputs) -> FailsafeState:
        if self._last_us is not None and now_us < self._last_us:
            raise ValueError(f"failsafe time went backwards: {now_us} us < {self._last_us} us")
        dt_us = 0 if self._last_us is None else now_us - self._last_us
        self._last_us = now_us
        msgs: list[StatusText] = []
        if not inp.armed:
            return self._disarmed(now_us, inp, msgs)
        if inp.user_mode_changed or self._sel.takeover:
            self._remove(OMC)
        self._delay_us = max(0, self._delay_us - dt_us)
        for e in self._entries.values():
            e.activated = False
        self._check_sources(now_us, inp, msgs)
        for src in [s for s, e in self._entries.items() if not e.activated]:
            self._condition_cleared(src)
        if (self._sel.action > FailsafeAction.HOLD or self._sel.takeover
                or not action_can_run(FailsafeAction.HOLD, inp.caps)):
            self._delay_us = 0
        sel = self._select(inp)
        self._update_start_delay(dt_us, sel.delayed is not FailsafeAction.NONE)
        self._announce(now_us, sel, inp, msgs)
        self._sel = sel
        return self._publish(msgs)

    # ----------------------------------------------------------------- sources
    def _check_sources(self, now_us: int, inp: FailsafeInputs, msgs: list[StatusText]) -> None:
        p = self._params
        # Data link: ignored in AUTO.LAND (PX4), needs a GCS to have been heard once.
        age = inp.gcs_link_age_s
        lost = age is not None and age > p[COM_DL_LOSS_T]
        self._check(now_us, _Source.DATALINK, lost, datalink_loss_options(p[NAV_DLL_ACT]),
                    enabled=p[NAV_DLL_ACT] != 0 and inp.user_mode is not FlightMode.AUTO_LAND,
                    msgs=msgs, detail=lambda: f"no GCS heartbeat for {age or 0:.1f} s "
                                              f"(COM_DL_LOSS_T {p[COM_DL_LOSS_T]:g} s)")
        fence = inp.fence
        self._check(now_us, _Source.GEOFENCE, bool(fence and fence.breached),
                    geofence_options(p[GF_ACTION]), msgs=msgs,
                    detail=lambda: fence.reason if fence is not None else "")
        # Battery: the level only rises while armed (a sagging voltage recovering is no reason
        # to resume), each level is its own source as in PX4.
        self._battery = max(self._battery, battery_warning(inp.battery_remaining_frac, p))
        for level, src in _BATTERY_SOURCE.items():
            self._check(now_us, src, self._battery is level,
                        battery_options(p[COM_LOW_BAT_ACT], level), msgs=msgs,
                        detail=lambda level=level: self._battery_detail(
                            level, inp.battery_remaining_frac))
        fallback, cause, detail = self._mode_fallback(inp)
        self._check(now_us, _Source.MODE, fallback is not FailsafeAction.NONE,
                    ActionOptions(fallback, takeover=Takeover.ALWAYS), msgs=msgs,
                    detail=lambda: detail, cause=cause)

    def _battery_detail(self, level: BatteryWarning, frac: float | None) -> str:
        pct = f"{frac * 100:.0f}%" if frac is not None else "unknown"
        thr = {BatteryWarning.LOW: BAT_LOW_THR, BatteryWarning.CRITICAL: BAT_CRIT_THR,
               BatteryWarning.EMERGENCY: BAT_EMERGEN_THR}[level]
        advice = {BatteryWarning.LOW: "return advised", BatteryWarning.CRITICAL: "land now",
                  BatteryWarning.EMERGENCY: "land immediately"}[level]
        return f"{pct} < {thr} {self._params[thr] * 100:.0f}%, {advice}"

    def _offboard_lost(self, inp: FailsafeInputs) -> bool:
        age = inp.offboard_setpoint_age_s
        return age is None or age > self._params[COM_OF_LOSS_T]

    def _mode_fallback(self, inp: FailsafeInputs) -> tuple[FailsafeAction, str, str]:
        """PX4 ``checkModeFallback``: the action when the user's mode cannot run, with a
        steady cause and a detailed message."""
        A, mode = FailsafeAction, inp.user_mode
        lost = self._offboard_lost(inp)
        caps = inp.caps
        if caps.offboard_signal != (not lost):  # replace() costs more than the whole check
            caps = replace(caps, offboard_signal=not lost)
        action = A.NONE
        if mode is FlightMode.OFFBOARD and lost:
            action = offboard_loss_action(self._params[COM_OBL_RC_ACT])
            age = inp.offboard_setpoint_age_s
            detail = ((f"none for {age:.1f} s" if age is not None else "none received")
                      + f" (COM_OF_LOSS_T {self._params[COM_OF_LOSS_T]:g} s)")
            mode = mode_for_action(action)
            if mode is None or can_run(mode, caps):  # terminate/disarm, or a runnable fallback
                return action, "offboard setpoints lost", detail
        if mode is FlightMode.POSCTL and not can_run(mode, caps):
            action, mode = A.FALLBACK_ALTCTL, FlightMode.ALTCTL
        if mode is FlightMode.ALTCTL and not can_run(mode, caps):
            action, mode = A.FALLBACK_STABILIZED, FlightMode.STABILIZED
        if not can_run(mode, caps):
            action = A.RTL
        if action is A.NONE:
            return action, "", ""
        if inp.user_mode is FlightMode.OFFBOARD and lost:
            cause = "offboard setpoints lost"
        else:
            cause = (f"{inp.user_mode.px4_name} cannot run: "
                     + "; ".join(unmet_requirements(inp.user_mode, caps)))
        detail = cause + (f" ({inp.position_problem})"
                          if inp.position_problem and not caps.position_valid else "")
        return action, cause, detail

    def _check(self, now_us: int, src: _Source, condition: bool, options: ActionOptions, *,
               msgs: list[StatusText], detail, enabled: bool = True,
               cause: str = "") -> None:
        """PX4 ``checkFailsafe``: add or refresh the entry while the condition holds.
        ``detail()`` gives the text of the message sent when the condition starts (called
        only then: formatting it every update cost more than the rest of the check)."""
        last = self._last_condition.get(src, False)
        self._last_condition[src] = condition
        if condition and not last:
            sev = Severity.WARNING if src is not _Source.BATTERY_EMERGENCY else Severity.CRITICAL
            head = src.value.capitalize() if src is not _Source.MODE else "Failsafe check"
            text = detail()
            msgs.append(status_text(now_us, sev, f"{head}: {text}" if text else head))
        elif last and not condition and _CLEARED_TEXT.get(src):
            msgs.append(status_text(now_us, Severity.INFO, _CLEARED_TEXT[src]))
        if not enabled:
            return
        cause = cause or src.value
        e = self._entries.get(src)
        if condition and e is not None:
            e.condition = e.activated = True
            e.action, e.cause = options.action, cause
        elif condition:
            self._entries[src] = self._new_entry(options, cause)
        elif last and e is not None:
            self._condition_cleared(src)

    def _new_entry(self, options: ActionOptions, cause: str) -> _Entry:
        takeover = options.takeover
        if takeover is Takeover.AUTO:
            if self._params[COM_FAIL_ACT_T] > 0.1:
                if options.action > FailsafeAction.WARN and self._delay_us == 0:
                    self._delay_us = self._start_delay_us
                takeover = Takeover.ALWAYS
            else:
                takeover = Takeover.MODE_SWITCH_ONLY
        if options.action >= FailsafeAction.HOLD:
            self._sel.takeover = False  # a new serious failsafe ends the user's takeover
        return _Entry(options.action, options.clear, takeover, cause)

    def _condition_cleared(self, src: _Source) -> None:
        e = self._entries[src]
        if e.clear is ClearCondition.WHEN_CONDITION_CLEARS:
            del self._entries[src]
        else:
            e.condition = False

    def _remove(self, clear: ClearCondition) -> None:
        for src in [s for s, e in self._entries.items() if e.clear is clear and not e.condition]:
            del self._entries[src]

    # ----------------------------------------------------------------- selection
    def _select(self, inp: FailsafeInputs) -> _Selection:
        """PX4 ``getSelectedAction``."""
        A, prev = FailsafeAction, self._sel
        if prev.action is A.TERMINATE:
            return replace(prev, takeover=False)
        sel, allow = _Selection(), Takeover.ALWAYS
        for e in self._entries.values():
            allow = max(allow, e.takeover)
            if e.action > sel.action:
                sel.action, sel.cause = e.action, e.cause
        if (self._delay_us > 0 and not prev.takeover and allow <= Takeover.MODE_SWITCH_ONLY
                and A.WARN < sel.action < A.DISARM):
            sel.delayed, sel.action, allow = sel.action, A.HOLD, Takeover.MODE_SWITCH_ONLY
        sel.requested = sel.action
        want = inp.user_mode_changed and prev.requested is sel.action
        if (sel.action in TAKEOVER_ACTIONS and allow <= Takeover.MODE_SWITCH_ONLY
                and (prev.takeover or want)):
            sel.action, sel.delayed, sel.takeover = A.WARN, A.NONE, True
            fallback, cause, _ = self._mode_fallback(inp)
            if fallback > sel.action:
                sel.action, sel.cause = fallback, cause
        self._escalate(sel, inp.caps)
        if (inp.user_mode is FlightMode.AUTO_LAND and A.RTL in (sel.action, sel.delayed)
                and action_can_run(A.LAND, inp.caps)):
            sel.action, sel.delayed = A.WARN, A.NONE  # already landing: do not return
        if not inp.in_air and sel.action in MOVEMENT_ACTIONS and sel.action < A.LAND:
            # mavrace: on the ground a failsafe never takes off; it stays down (lands).
            sel.action = A.LAND if action_can_run(A.LAND, inp.caps) else A.DESCEND
            sel.delayed = A.NONE
        return sel

    def _escalate(self, sel: _Selection, caps: Capabilities) -> None:
        """Fall through to the first action whose mode can run (PX4's switch fallthrough)."""
        for attr in ("action", "delayed"):
            action = getattr(sel, attr)
            if action in MOVEMENT_ACTIONS:
                chain = [a for a in FailsafeAction if action <= a <= FailsafeAction.DESCEND]
                runnable = next((a for a in chain if action_can_run(a, caps)), action)
                if runnable is not action and attr == "action":
                    sel.escalated_from = action
                setattr(sel, attr, runnable)

    def _update_start_delay(self, dt_us: int, delay_active: bool) -> None:
        """PX4: shorten the next delay while one runs, regrow it slowly (dt/4) otherwise, so a
        toggling condition cannot hold the vehicle in HOLD forever."""
        if delay_active:
            self._start_delay_us = max(0, self._start_delay_us - dt_us)
        else:
            self._start_delay_us = min(self._configured_delay_us(),
                                       self._start_delay_us + dt_us // 4)

    # ----------------------------------------------------------------- output
    def _announce(self, now_us: int, sel: _Selection, inp: FailsafeInputs,
                  msgs: list[StatusText]) -> None:
        prev, A = self._sel, FailsafeAction
        if (sel.action, sel.delayed, sel.takeover) == (prev.action, prev.delayed, prev.takeover):
            return
        if sel.takeover and not prev.takeover:
            text, sev = f"Failsafe: user took control in {inp.user_mode.px4_name}", Severity.NOTICE
        elif sel.action is A.NONE:
            text, sev = "Failsafe cleared", Severity.INFO
        elif sel.action is A.WARN:
            if prev.action <= A.WARN:
                return  # the source's own message already warned
            where = " on the ground" if not inp.in_air else ""
            text, sev = f"Failsafe: warning only{where} ({sel.cause})", Severity.WARNING
        elif sel.delayed is not A.NONE:
            text = (f"Failsafe: Hold for {self._delay_us * 1e-6:.1f} s, then "
                    f"{sel.delayed.label} ({sel.cause})")
            sev = Severity.CRITICAL
        else:
            instead = (f" instead of {sel.escalated_from.label}"
                       if sel.escalated_from is not None else "")
            text = f"Failsafe: {sel.action.label}{instead} ({sel.cause})"
            sev = Severity.EMERGENCY if sel.action is A.TERMINATE else Severity.CRITICAL
        msgs.append(status_text(now_us, sev, text))

    def _publish(self, msgs: list[StatusText]) -> FailsafeState:
        sel = self._sel
        self.state = FailsafeState(
            action=sel.action, delayed_action=sel.delayed,
            delay_remaining_s=self._delay_us * 1e-6 if sel.delayed is not FailsafeAction.NONE
            else 0.0, cause=sel.cause, user_takeover=sel.takeover,
            battery_warning=self._battery,
            active=tuple(f"{e.cause}: {e.action.label}" for e in self._entries.values()),
            messages=tuple(msgs))
        return self.state

    def _disarmed(self, now_us: int, inp: FailsafeInputs,
                  msgs: list[StatusText]) -> FailsafeState:
        """Disarmed: every action ends (PX4 clears them on disarm) except TERMINATE; the
        battery level is reported as it is, unlatched."""
        if self._sel.action is not FailsafeAction.TERMINATE:
            if self._sel.action is not FailsafeAction.NONE:
                msgs.append(status_text(now_us, Severity.INFO, "Failsafe cleared (disarmed)"))
            self._sel = _Selection()
        self._entries.clear()
        self._last_condition.clear()
        self._battery = battery_warning(inp.battery_remaining_frac, self._params)
        self._delay_us = 0
        state = self._publish(msgs)
        self._battery = BatteryWarning.NONE  # the latch starts afresh at arming
        return state


_CLEARED_TEXT = {
    _Source.DATALINK: "Data link regained",
    _Source.GEOFENCE: "Back inside the geofence",
    # battery levels only rise while armed: a level clears only into a worse one
    _Source.MODE: "Mode can run again",
}
