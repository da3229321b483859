"""The failsafe state machine with an injected clock (after PX4's failsafe_test.cpp)."""
from __future__ import annotations

from dataclasses import replace

import pytest

from autopilot.commander.failsafe import Failsafe, FailsafeAction, FailsafeInputs
from autopilot.commander.geofence import FenceStatus
from autopilot.commander.modes import Capabilities, FlightMode
from autopilot.messages import LandedState
from autopilot.params import ParamStore

A = FailsafeAction
S = 1_000_000  # one second in microseconds
ALL_CAPS = Capabilities(position_valid=True, home_valid=True, mission_available=True,
                        offboard_signal=True, manual_control=False)
BREACH = FenceStatus(True, 2.0, "2.0 m outside the fence polygon")


def inputs(**kw) -> FailsafeInputs:
    base = dict(armed=True, landed_state=LandedState.IN_AIR, user_mode=FlightMode.AUTO_MISSION,
                caps=ALL_CAPS, gcs_link_age_s=0.1, battery_remaining_frac=0.8,
                offboard_setpoint_age_s=0.05)
    base.update(kw)
    return FailsafeInputs(**base)


def machine(**params) -> Failsafe:
    params.setdefault("COM_FAIL_ACT_T", 0.0)
    return Failsafe(ParamStore(params))


class Clock:
    """The injected clock: every step advances sim time by ``dt_s``."""

    def __init__(self, fs: Failsafe, t_s: float = 5.0):
        self.fs, self.t_us = fs, int(t_s * S)

    def step(self, dt_s: float = 0.01, **kw):
        self.t_us += int(dt_s * S)
        return self.fs.update(self.t_us, inputs(**kw))


# --------------------------------------------------------------------------- action tables
@pytest.mark.parametrize("gf_action, expected", [
    (0, A.NONE), (1, A.WARN), (2, A.HOLD), (3, A.RTL), (4, A.TERMINATE), (5, A.LAND)])
def test_geofence_action_table(gf_action, expected):
    c = Clock(machine(GF_ACTION=gf_action))
    assert c.step().action is A.NONE
    assert c.step(fence=BREACH).action is expected


@pytest.mark.parametrize("nav_dll_act, expected", [
    (0, A.NONE), (1, A.HOLD), (2, A.RTL), (3, A.LAND), (5, A.TERMINATE), (6, A.DISARM)])
def test_datalink_loss_action_table(nav_dll_act, expected):
    c = Clock(machine(NAV_DLL_ACT=nav_dll_act))
    c.step()
    assert c.step(gcs_link_age_s=10.5).action is expected


@pytest.mark.parametrize("low_bat_act, remaining, expected", [
    (0, 0.14, A.WARN), (0, 0.06, A.WARN), (0, 0.04, A.WARN),
    (1, 0.14, A.WARN), (1, 0.06, A.RTL), (1, 0.04, A.RTL),
    (2, 0.14, A.WARN), (2, 0.06, A.LAND), (2, 0.04, A.LAND),
    (3, 0.14, A.WARN), (3, 0.06, A.RTL), (3, 0.04, A.LAND),
    (3, 0.50, A.NONE)])
def test_low_battery_action_table(low_bat_act, remaining, expected):
    c = Clock(machine(COM_LOW_BAT_ACT=low_bat_act))
    c.step()
    st = c.step(battery_remaining_frac=remaining)
    assert st.action is expected


@pytest.mark.parametrize("obl_act, manual_control, expected", [
    (0, False, A.FALLBACK_POSCTL),  # POSCTL holds without sticks in mavrace
    (1, False, A.RTL),  # ALTCTL and STABILIZED need sticks: PX4 falls back to RTL
    (2, False, A.RTL),
    (1, True, A.FALLBACK_ALTCTL),
    (2, True, A.FALLBACK_STABILIZED),
    (3, False, A.RTL), (4, False, A.LAND), (5, False, A.HOLD),
    (6, False, A.TERMINATE), (7, False, A.DISARM)])
def test_offboard_loss_action_table(obl_act, manual_control, expected):
    c = Clock(machine(COM_OBL_RC_ACT=obl_act))
    caps = replace(ALL_CAPS, manual_control=manual_control)
    c.step(user_mode=FlightMode.OFFBOARD, caps=caps)
    assert c.step(0.5, user_mode=FlightMode.OFFBOARD, caps=caps,
                  offboard_setpoint_age_s=0.9).action is A.NONE
    st = c.step(0.5, user_mode=FlightMode.OFFBOARD, caps=caps, offboard_setpoint_age_s=1.1)
    assert st.action is expected
    assert "offboard setpoints lost" in st.cause


# --------------------------------------------------------------------------- severity
@pytest.mark.parametrize("dll, bat, remaining, expected", [
    (1, 2, 0.06, A.LAND),  # hold + land -> land
    (2, 2, 0.06, A.LAND),  # return + land -> land
    (2, 0, 0.14, A.RTL),  # return + warning -> return
    (3, 3, 0.06, A.LAND),  # land + return -> land
    (5, 2, 0.06, A.TERMINATE),  # terminate beats everything
    (6, 3, 0.04, A.DISARM)])
def test_most_severe_action_wins(dll, bat, remaining, expected):
    c = Clock(machine(NAV_DLL_ACT=dll, COM_LOW_BAT_ACT=bat))
    c.step()
    st = c.step(gcs_link_age_s=11.0, battery_remaining_frac=remaining)
    assert st.action is expected
    assert len(st.active) == 2


def test_severity_order_is_px4s():
    order = [A.NONE, A.WARN, A.FALLBACK_POSCTL, A.FALLBACK_ALTCTL, A.FALLBACK_STABILIZED,
             A.HOLD, A.RTL, A.LAND, A.DESCEND, A.DISARM, A.TERMINATE]
    assert sorted(A) == order


# --------------------------------------------------------------------------- timers
def test_link_loss_fires_only_after_com_dl_loss_t_of_the_passed_duration():
    c = Clock(machine(NAV_DLL_ACT=2, COM_DL_LOSS_T=10))
    # The flyer's clock races ahead (faster than real time) but the link age stays small.
    for _ in range(20):
        assert c.step(30.0, gcs_link_age_s=0.5).action is A.NONE
    assert c.step(gcs_link_age_s=9.9).action is A.NONE
    assert c.step(gcs_link_age_s=10.0).action is A.NONE  # not longer than COM_DL_LOSS_T yet
    st = c.step(gcs_link_age_s=10.01)
    assert st.action is A.RTL
    assert any("Data link lost" in m.text for m in st.messages)


def test_link_loss_respects_a_changed_timeout():
    c = Clock(machine(NAV_DLL_ACT=1, COM_DL_LOSS_T=30))
    assert c.step(gcs_link_age_s=20.0).action is A.NONE
    assert c.step(gcs_link_age_s=31.0).action is A.HOLD


def test_link_never_heard_is_no_link_loss():
    c = Clock(machine(NAV_DLL_ACT=2))
    assert c.step(gcs_link_age_s=None).action is A.NONE


def test_hold_delay_then_return_like_px4_failsafe_test():
    """COM_FAIL_ACT_T: data-link loss -> Hold for the delay -> RTL."""
    c = Clock(machine(NAV_DLL_ACT=2, COM_FAIL_ACT_T=5.0))
    c.step()
    st = c.step(gcs_link_age_s=10.5)
    assert (st.action, st.delayed_action) == (A.HOLD, A.RTL)
    assert st.mode is FlightMode.AUTO_LOITER
    assert any("Hold for 5.0 s, then Return" in m.text for m in st.messages)
    st = c.step(4.9, gcs_link_age_s=15.4)
    assert st.action is A.HOLD and 0 < st.delay_remaining_s < 0.2
    st = c.step(0.2, gcs_link_age_s=15.6)
    assert (st.action, st.delayed_action) == (A.RTL, A.NONE)
    assert st.mode is FlightMode.AUTO_RTL


def test_mode_switch_during_the_hold_delay_takes_over():
    c = Clock(machine(NAV_DLL_ACT=2, COM_FAIL_ACT_T=5.0))
    c.step()
    assert c.step(gcs_link_age_s=10.5).action is A.HOLD
    st = c.step(1.0, gcs_link_age_s=11.5, user_mode=FlightMode.POSCTL, user_mode_changed=True)
    assert st.action is A.WARN and st.user_takeover
    st = c.step(10.0, gcs_link_age_s=21.5, user_mode=FlightMode.POSCTL)
    assert st.action is A.WARN  # the delay does not come back to bite


def test_geofence_hold_has_no_delay():
    c = Clock(machine(GF_ACTION=2, COM_FAIL_ACT_T=5.0))
    c.step()
    st = c.step(fence=BREACH)
    assert (st.action, st.delayed_action) == (A.HOLD, A.NONE)


# --------------------------------------------------------------------------- clearing
def test_regained_link_restores_nothing_until_a_mode_change():
    c = Clock(machine(NAV_DLL_ACT=2))
    c.step()
    assert c.step(gcs_link_age_s=12.0).action is A.RTL
    st = c.step(gcs_link_age_s=0.2)
    assert st.action is A.RTL
    assert any(m.text == "Data link regained" for m in st.messages)
    st = c.step(user_mode=FlightMode.AUTO_LOITER, user_mode_changed=True)
    assert st.action is A.NONE
    assert st.mode is None


def test_geofence_return_keeps_returning_back_inside():
    c = Clock(machine(GF_ACTION=3))
    c.step()
    assert c.step(fence=BREACH).action is A.RTL
    assert c.step(fence=FenceStatus(False, -1.0)).action is A.RTL


def test_offboard_loss_clears_when_the_stream_returns():
    """PX4's mode fallback clears with its condition: the vehicle returns to OFFBOARD."""
    c = Clock(machine(COM_OBL_RC_ACT=5))
    kw = dict(user_mode=FlightMode.OFFBOARD)
    c.step(**kw)
    assert c.step(**kw, offboard_setpoint_age_s=1.5).action is A.HOLD
    st = c.step(**kw, offboard_setpoint_age_s=0.05)
    assert st.action is A.NONE and st.mode is None


def test_battery_level_is_latched_while_armed():
    c = Clock(machine(COM_LOW_BAT_ACT=2))
    c.step()
    assert c.step(battery_remaining_frac=0.06).action is A.LAND
    assert c.step(battery_remaining_frac=0.09).action is A.LAND  # voltage recovered a bit


def test_disarmed_clears_everything_and_terminate_is_final():
    c = Clock(machine(GF_ACTION=4, NAV_DLL_ACT=2))
    c.step()
    assert c.step(gcs_link_age_s=12.0).action is A.RTL
    assert c.step(armed=False, landed_state=LandedState.ON_GROUND).action is A.NONE
    c.step()
    assert c.step(fence=BREACH).action is A.TERMINATE
    # Termination is final: takeover, disarm and a clean state do not clear it.
    assert c.step(user_mode=FlightMode.AUTO_LOITER, user_mode_changed=True).action is A.TERMINATE
    assert c.step(armed=False, landed_state=LandedState.ON_GROUND).action is A.TERMINATE


# --------------------------------------------------------------------------- takeover
def test_user_takeover_then_a_worse_failsafe_ends_it():
    c = Clock(machine(NAV_DLL_ACT=2, COM_LOW_BAT_ACT=3))
    c.step()
    assert c.step(gcs_link_age_s=12.0).action is A.RTL
    st = c.step(gcs_link_age_s=12.0, user_mode=FlightMode.POSCTL, user_mode_changed=True)
    assert st.action is A.WARN and st.user_takeover and st.mode is None
    assert any("user took control in POSCTL" in m.text for m in st.messages)
    st = c.step(gcs_link_age_s=12.0, user_mode=FlightMode.POSCTL, battery_remaining_frac=0.04)
    assert st.action is A.LAND and not st.user_takeover


@pytest.mark.parametrize("dll, expected", [(5, A.TERMINATE), (6, A.DISARM)])
def test_terminate_and_disarm_deny_takeover(dll, expected):
    c = Clock(machine(NAV_DLL_ACT=dll))
    c.step()
    assert c.step(gcs_link_age_s=12.0).action is expected
    st = c.step(gcs_link_age_s=12.0, user_mode=FlightMode.AUTO_LOITER, user_mode_changed=True)
    assert st.action is expected and not st.user_takeover


def test_takeover_of_a_degraded_failsafe():
    """Like PX4's can_takeover_degraded_failsafe: RTL degraded to Land, then a mode request."""
    c = Clock(machine(COM_LOW_BAT_ACT=1))
    c.step()
    assert c.step(battery_remaining_frac=0.06).action is A.RTL
    no_home = replace(ALL_CAPS, home_valid=False)
    assert c.step(battery_remaining_frac=0.06, caps=no_home).action is A.LAND
    st = c.step(battery_remaining_frac=0.06, caps=no_home, user_mode=FlightMode.POSCTL,
                user_mode_changed=True)
    assert st.action is A.WARN and st.user_takeover


# --------------------------------------------------------------------------- escalation
@pytest.mark.parametrize("missing, expected", [("home_valid", A.LAND),
                                               ("position_valid", A.DESCEND)])
def test_rtl_falls_through_to_what_can_run(missing, expected):
    # OFFBOARD attitude control runs without a position, so only the RTL is affected.
    caps = replace(ALL_CAPS, offboard_needs_position=False, **{missing: False})
    c = Clock(machine(NAV_DLL_ACT=2))
    assert c.step(caps=caps, user_mode=FlightMode.OFFBOARD).action is A.NONE
    st = c.step(gcs_link_age_s=12.0, caps=caps, user_mode=FlightMode.OFFBOARD)
    assert st.action is expected
    assert any(f"Failsafe: {expected.label} instead of Return" in m.text for m in st.messages)


def test_position_loss_in_mission_descends_and_clears_with_it():
    c = Clock(machine())
    c.step()
    lost = replace(ALL_CAPS, position_valid=False)
    st = c.step(caps=lost, position_problem="position estimate inaccurate (eph 14 m)")
    assert st.action is A.DESCEND and st.mode is FlightMode.AUTO_LAND
    assert "AUTO.MISSION cannot run: no valid position estimate" in st.cause
    assert c.step().action is A.NONE  # mode fallbacks clear with their condition


def test_position_loss_in_posctl_with_sticks_falls_back_to_altitude():
    c = Clock(machine())
    caps = replace(ALL_CAPS, position_valid=False, manual_control=True)
    assert c.step(caps=caps, user_mode=FlightMode.POSCTL).action is A.FALLBACK_ALTCTL


def test_mission_gone_returns():
    c = Clock(machine())
    assert c.step(caps=replace(ALL_CAPS, mission_available=False)).action is A.RTL


def test_no_datalink_failsafe_while_landing_and_no_return_while_landing():
    c = Clock(machine(NAV_DLL_ACT=2, COM_LOW_BAT_ACT=1))
    c.step(user_mode=FlightMode.AUTO_LAND)
    assert c.step(user_mode=FlightMode.AUTO_LAND, gcs_link_age_s=20.0).action is A.NONE
    st = c.step(user_mode=FlightMode.AUTO_LAND, gcs_link_age_s=20.0, battery_remaining_frac=0.06)
    assert st.action is A.WARN


# --------------------------------------------------------------------------- ground
@pytest.mark.parametrize("dll, expected", [(1, A.LAND), (2, A.LAND), (3, A.LAND),
                                           (6, A.DISARM), (5, A.TERMINATE)])
def test_on_the_ground_a_failsafe_stays_down_but_disarm_acts(dll, expected):
    c = Clock(machine(NAV_DLL_ACT=dll))
    c.step(landed_state=LandedState.ON_GROUND)
    st = c.step(landed_state=LandedState.ON_GROUND, gcs_link_age_s=12.0)
    assert st.action is expected


def test_a_return_that_touches_down_keeps_landing():
    c = Clock(machine(NAV_DLL_ACT=2))
    c.step()
    assert c.step(gcs_link_age_s=12.0).action is A.RTL
    st = c.step(gcs_link_age_s=12.0, landed_state=LandedState.ON_GROUND)
    assert st.action is A.LAND and st.mode is FlightMode.AUTO_LAND


def test_disarmed_vehicle_has_no_failsafe():
    c = Clock(machine(NAV_DLL_ACT=2, GF_ACTION=3))
    st = c.step(armed=False, landed_state=LandedState.ON_GROUND, gcs_link_age_s=60.0,
                fence=BREACH)
    assert st.action is A.NONE


def test_every_transition_emits_a_readable_message():
    c = Clock(machine(NAV_DLL_ACT=1))
    c.step()
    texts = [m.text for m in c.step(gcs_link_age_s=10.5).messages]
    assert texts[0].startswith("Data link lost: no GCS heartbeat for 10.5 s")
    assert texts[1] == "Failsafe: Hold (data link lost)"
    c.step(gcs_link_age_s=0.1)
    texts = [m.text for m in c.step(user_mode=FlightMode.AUTO_LOITER,
                                    user_mode_changed=True).messages]
    assert texts == ["Failsafe cleared"]


def test_time_must_not_go_backwards():
    fs = machine()
    fs.update(10 * S, inputs())
    with pytest.raises(ValueError, match="backwards"):
        fs.update(9 * S, inputs())
