"""The commander's pure cores: mode encoding, geofence, land detector, arming, and scenarios
with an injected clock (take off, fly, land, failsafes, user override)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.commander import (ArmingCheck, ClockError, Commander, CommanderInputError,
                                 CommanderInputs, FailsafeAction, FlightMode, LandDetector,
                                 UnknownModeError, fence_breach, home_distance_breach,
                                 prearm_checks)
from autopilot.commander.geofence import combine
from autopilot.commander.modes import Capabilities, can_run, unmet_requirements
from autopilot.messages import (BatteryMeasurement, EstimatorHealth, LandedState,
                                VehicleEstimate)
from autopilot.params import ParamStore
from missions.course import Fence

S = 1_000_000
A = FailsafeAction
FENCE = Fence(((-10.0, -10.0), (-10.0, 10.0), (10.0, 10.0), (10.0, -10.0)), 0.5, 15.0)


def health(**kw) -> EstimatorHealth:
    base = dict(converged=True, gps_fix=True, gps_pos_test_ratio=0.1, gps_vel_test_ratio=0.1,
                baro_test_ratio=0.1, mag_test_ratio=0.1, rejected_gps=0, rejected_baro=0,
                rejected_mag=0)
    base.update(kw)
    return EstimatorHealth(**base)


def estimate(t_us: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), std_m=0.3,
             rates=(0.0, 0.0, 0.0), **health_kw) -> VehicleEstimate:
    z = np.zeros(3)
    return VehicleEstimate(t_us, np.array(pos, float), np.array(vel, float),
                           np.array([1.0, 0, 0, 0]), np.array(rates, float), z, z,
                           np.full(3, std_m), np.full(3, 0.1), health(**health_kw))


def battery(frac: float) -> BatteryMeasurement:
    return BatteryMeasurement(0, 16.0, 10.0, 100.0, frac)


def inputs(t_us: int, landed=LandedState.ON_GROUND, pos=(0.0, 0.0, 0.0), est=True, **kw):
    base = dict(home_ned_m=np.zeros(3), fence=FENCE, battery=battery(0.9), gcs_link_age_s=0.2,
                mission_available=True)
    base.update(kw)
    e = estimate(t_us, pos) if est is True else est
    return CommanderInputs(e, landed, **base)


# --------------------------------------------------------------------------- mode encoding
CONTRACT_MODES = [  # mavlink-contract.md, "PX4 flight modes"
    ("MANUAL", 1, 0, 65536), ("ALTCTL", 2, 0, 131072), ("POSCTL", 3, 0, 196608),
    ("AUTO.READY", 4, 1, 17039360), ("AUTO.TAKEOFF", 4, 2, 33816576),
    ("AUTO.LOITER", 4, 3, 50593792), ("AUTO.MISSION", 4, 4, 67371008),
    ("AUTO.RTL", 4, 5, 84148224), ("AUTO.LAND", 4, 6, 100925440), ("ACRO", 5, 0, 327680),
    ("OFFBOARD", 6, 0, 393216), ("STABILIZED", 7, 0, 458752)]


@pytest.mark.parametrize("name, main, sub, custom_mode", CONTRACT_MODES)
def test_mode_encoding_matches_the_contract(name, main, sub, custom_mode):
    mode = FlightMode.from_name(name)
    assert (mode.px4_name, mode.main, mode.sub, mode.custom_mode) == (name, main, sub, custom_mode)
    assert FlightMode.from_custom_mode(custom_mode) is mode
    assert FlightMode.from_main_sub(main, sub) is mode
    assert FlightMode.from_main_sub(float(main), float(sub)) is mode  # command params are floats


def test_every_mode_is_in_the_contract():
    assert {m.px4_name for m in FlightMode} == {row[0] for row in CONTRACT_MODES}


def test_auto_with_sub_mode_zero_is_mission_as_px4():
    assert FlightMode.from_main_sub(4, 0) is FlightMode.AUTO_MISSION


@pytest.mark.parametrize("bad", [0, 65537, 9 << 16, (4 << 16) | (9 << 24), -1, 1 << 32, 3.0])
def test_unknown_custom_modes_are_refused(bad):
    with pytest.raises(UnknownModeError):
        FlightMode.from_custom_mode(bad)


@pytest.mark.parametrize("main, sub", [(3, 1), (8, 0), (4, 7), (math.nan, 0), (2.5, 0)])
def test_unknown_main_sub_pairs_are_refused(main, sub):
    with pytest.raises(UnknownModeError):
        FlightMode.from_main_sub(main, sub)


def test_modes_without_manual_control():
    caps = Capabilities(position_valid=True, home_valid=True, mission_available=True)
    assert can_run(FlightMode.POSCTL, caps)  # holds position when no stick input arrives
    assert can_run(FlightMode.AUTO_LOITER, caps)
    for mode in (FlightMode.STABILIZED, FlightMode.ACRO, FlightMode.MANUAL, FlightMode.ALTCTL):
        (why,) = unmet_requirements(mode, caps)
        assert why.startswith("no manual control input (RC or MANUAL_CONTROL)")
        assert can_run(mode, Capabilities(manual_control=True))
    assert unmet_requirements(FlightMode.POSCTL, Capabilities()) == ["no valid position estimate"]


# --------------------------------------------------------------------------- geofence
def test_fence_breach_inside_outside_and_altitudes():
    inside = fence_breach(FENCE, [0.0, 0.0, -3.0])
    assert not inside.breached and inside.distance_m == pytest.approx(-2.5)  # 2.5 m above floor
    out = fence_breach(FENCE, [13.0, 14.0, -3.0])
    assert out.breached and out.distance_m == pytest.approx(5.0)
    assert out.reason == "5.0 m outside the fence polygon"
    high = fence_breach(FENCE, [0.0, 0.0, -17.0])
    assert high.breached and "2.0 m above the fence ceiling (15 m)" in high.reason
    assert fence_breach(FENCE, [0.0, 0.0, 0.0]).breached  # below the 0.5 m floor
    assert not fence_breach(FENCE, [0.0, 0.0, 0.0], apply_floor=False).breached
    # Home 2 m up in the local frame: altitudes are above home.
    assert not fence_breach(FENCE, [0.0, 0.0, -16.0], home_alt_m=2.0).breached
    assert not fence_breach(None, [1e3, 1e3, 1e3]).breached


def test_home_distance_limits():
    home = np.zeros(3)
    assert not home_distance_breach([30.0, 40.0, -5.0], home, 0.0, 0.0).breached  # disabled
    far = home_distance_breach([30.0, 40.0, -5.0], home, 45.0, 0.0)
    assert far.breached and "5.0 m beyond GF_MAX_HOR_DIST" in far.reason
    assert home_distance_breach([0.0, 0.0, -12.0], home, 0.0, 10.0).breached
    both = combine(fence_breach(FENCE, [0, 0, -3.0]), far)
    assert both.breached and both.distance_m == pytest.approx(5.0)


# --------------------------------------------------------------------------- land detector
def test_land_detector_through_takeoff_hover_and_landing():
    ld, t = LandDetector(ParamStore()), 0

    def step(dt_s, pos_d, vel_d, thrust, armed=True):
        nonlocal t
        t += int(dt_s * S)
        e = estimate(t, (0.0, 0.0, pos_d), (0.0, 0.0, vel_d))
        return ld.update(t, armed=armed, estimate=e, thrust_sp_norm=thrust,
                         hover_thrust_norm=0.5).landed_state

    assert step(0.1, 0.0, 0.0, 0.0, armed=False) is LandedState.ON_GROUND
    assert step(0.1, 0.0, 0.0, 0.05) is LandedState.ON_GROUND  # armed, idle
    assert step(0.1, 0.0, 0.0, 0.6) is LandedState.TAKEOFF  # spooling up: ground contact lost
    assert step(0.5, -0.5, -1.0, 0.6) is LandedState.TAKEOFF
    assert step(0.5, -1.5, -1.0, 0.55) is LandedState.IN_AIR
    for _ in range(20):  # hover at 3 m
        assert step(0.1, -3.0, 0.0, 0.5) is LandedState.IN_AIR
    assert step(0.5, -2.0, 0.5, 0.45) is LandedState.IN_AIR  # descending, still high
    assert step(0.5, -0.7, 0.5, 0.45) is LandedState.LANDING  # sinking below LNDMC_TKO_ALT
    assert step(0.5, 0.0, 0.0, 0.1) is LandedState.LANDING  # touchdown, idle thrust
    assert step(0.5, 0.0, 0.0, 0.1) is LandedState.LANDING  # conditions held 0.5 s < 1 s
    assert step(0.6, 0.0, 0.0, 0.1) is LandedState.ON_GROUND  # held LNDMC_TRIG_TIME


def test_land_detector_hysteresis_restarts_on_a_thrust_spike():
    ld, t = LandDetector(ParamStore({"LNDMC_TRIG_TIME": 1.5})), 0
    e = lambda: estimate(t, (0.0, 0.0, -2.0))  # noqa: E731
    ld.update(t, armed=True, estimate=e(), thrust_sp_norm=0.6)
    t += 2 * S
    ld.update(t, armed=True, estimate=e(), thrust_sp_norm=0.6)  # in the air
    for thrust in (0.1, 0.1, 0.1, 0.1, 0.6):  # 0.8 s of low thrust, then a spike
        t += 200_000
        assert not ld.update(t, armed=True, estimate=e(), thrust_sp_norm=thrust).landed
    landed_after = []
    for i in range(10):  # low thrust again: the 1.5 s count starts over
        t += 200_000
        if ld.update(t, armed=True, estimate=e(), thrust_sp_norm=0.1).landed:
            landed_after.append(i * 0.2)
    assert landed_after[0] == pytest.approx(1.6)  # first sample at or past 1.5 s
    assert ld.last.landed_state is LandedState.ON_GROUND


def test_land_detector_moving_vehicle_is_not_landed():
    ld, t = LandDetector(ParamStore()), 0
    ld.update(t, armed=True, estimate=estimate(t), thrust_sp_norm=0.6)
    for _ in range(30):
        t += 100_000
        out = ld.update(t, armed=True, estimate=estimate(t, (0, 0, -0.2), (3.0, 0.0, 0.0)),
                        thrust_sp_norm=0.1)
    assert not out.landed  # sliding at 3 m/s > LNDMC_XY_VEL_MAX


# --------------------------------------------------------------------------- arming checks

@pytest.mark.parametrize("change, check, text", [
    (dict(est=None), ArmingCheck.ESTIMATOR, "Arming denied: estimator not converged"),
    (dict(est="not converged"), ArmingCheck.ESTIMATOR, "Arming denied: estimator not converged"),
    (dict(est="no gps"), ArmingCheck.GPS, "Arming denied: no GPS fix"),
    (dict(est="inaccurate"), ArmingCheck.POSITION_ACCURACY,
     "Arming denied: position estimate inaccurate (eph 8.5 m >= COM_POS_FS_EPH 5 m)"),
    (dict(pos=(20.0, 0.0, 0.0)), ArmingCheck.GEOFENCE,
     "Arming denied: outside geofence (10.0 m outside the fence polygon)"),
    (dict(battery=battery(0.12)), ArmingCheck.BATTERY,
     "Arming denied: battery below BAT_LOW_THR (12% < 15%)"),
    (dict(sensor_faults=("mag",)), ArmingCheck.SENSORS, "Arming denied: sensors unhealthy (mag)"),
    (dict(est="baro innovations"), ArmingCheck.SENSORS,
     "Arming denied: sensors unhealthy (baro innovation test ratio 1.70 > 1)"),
    (dict(landed=LandedState.IN_AIR), ArmingCheck.LANDED, "Arming denied: not landed (IN_AIR)"),
])
def test_each_failed_prearm_check_gives_its_reason(change, check, text):
    t = 5 * S
    est = change.pop("est", True)
    est = {"not converged": estimate(t, converged=False),
           "no gps": estimate(t, gps_fix=False),
           "inaccurate": estimate(t, std_m=6.0),
           "baro innovations": estimate(t, baro_test_ratio=1.7)}.get(est, est)
    fails = prearm_checks(t, inputs(t, est=est, **change), ParamStore(), FlightMode.AUTO_LOITER)
    assert [(f.check, f.reason) for f in fails] == [(check, text)]


def test_prearm_checks_pass_on_good_inputs_and_list_several_failures():
    t = 5 * S
    assert prearm_checks(t, inputs(t), ParamStore(), FlightMode.AUTO_LOITER) == []
    fails = prearm_checks(t, inputs(t, est=estimate(t, gps_fix=False), battery=battery(0.1),
                                    landed=LandedState.TAKEOFF),
                          ParamStore(), FlightMode.AUTO_LOITER)
    assert [f.check for f in fails] == [ArmingCheck.GPS, ArmingCheck.BATTERY, ArmingCheck.LANDED]


@pytest.mark.parametrize("mode, params, change, text", [
    (FlightMode.AUTO_RTL, {}, {}, "not possible in AUTO.RTL"),
    (FlightMode.AUTO_LAND, {}, {}, "not possible in AUTO.LAND"),
    (FlightMode.AUTO_MISSION, {}, dict(mission_available=False),
     "AUTO.MISSION cannot run: no mission"),
    (FlightMode.OFFBOARD, {}, {}, "OFFBOARD cannot run: no offboard setpoint stream"),
    (FlightMode.STABILIZED, {}, {}, "STABILIZED cannot run: no manual control input"),
    (FlightMode.AUTO_LOITER, {"NAV_DLL_ACT": 2}, dict(gcs_link_age_s=None),
     "no GCS connection (NAV_DLL_ACT 2)"),
])
def test_mode_and_link_prearm_checks(mode, params, change, text):
    t = 5 * S
    fails = prearm_checks(t, inputs(t, **change), ParamStore(params), mode)
    assert len(fails) == 1 and fails[0].reason.startswith("Arming denied: ")
    assert text in fails[0].reason


# --------------------------------------------------------------------------- the commander
class Flight:
    """A commander driven through time, with inputs built per step."""

    def __init__(self, **params):
        params.setdefault("COM_FAIL_ACT_T", 0.0)
        self.cmd = Commander(ParamStore(params))
        self.t = 10 * S
        self.kw = {}
        self.messages = []  # every message text so far

    def inputs(self, **kw):
        return inputs(self.t, **{**self.kw, **kw})

    def step(self, dt_s=0.1, **kw):
        self.t += int(dt_s * S)
        st = self.cmd.update(self.t, self.inputs(**kw))
        self.messages += [m.text for m in st.messages]
        return st

    def fly(self, seconds, **kw):
        for _ in range(int(round(seconds / 0.1))):
            st = self.step(**kw)
        return st

    def airborne(self):
        self.step()
        assert self.cmd.arm(self.t, self.inputs())
        assert self.cmd.takeoff(self.t)
        self.step(landed=LandedState.TAKEOFF, pos=(0, 0, -0.5))
        self.kw.update(landed=LandedState.IN_AIR, pos=(0.0, 0.0, -3.0))
        return self.step(auto_task_complete=True)


def test_arm_result_and_messages():
    f = Flight()
    f.step()
    res = f.cmd.arm(f.t, f.inputs(battery=battery(0.1), sensor_faults=("baro",)))
    assert not res.ok
    assert res.reason == "Arming denied: sensors unhealthy (baro)"
    assert res.details[1] == "Arming denied: battery below BAT_LOW_THR (10% < 15%)"
    st = f.step()
    assert not st.armed and st.armable
    assert [m.text for m in st.messages] == list(res.details)
    assert f.cmd.arm(f.t, f.inputs()).ok
    assert f.cmd.arm(f.t, f.inputs()).reason == "already armed"
    st = f.step()
    assert st.armed and st.mode is FlightMode.AUTO_LOITER and not st.armable
    assert st.custom_mode == 50593792


def test_takeoff_finishes_into_loiter_and_disarm_rules():
    f = Flight()
    f.step()
    assert f.cmd.takeoff(f.t).reason == "Takeoff denied: not armed"
    st = f.airborne()
    assert st.mode is FlightMode.AUTO_LOITER and st.user_mode is FlightMode.AUTO_LOITER
    assert any(m.text == "Takeoff complete: AUTO.LOITER" for m in st.messages)
    res = f.cmd.disarm(f.t)
    assert not res.ok and res.reason.startswith("Disarming denied: not landed")
    assert f.cmd.armed
    assert f.cmd.kill(f.t).ok and not f.cmd.armed


def test_land_ends_disarmed_on_the_ground_after_com_disarm_land():
    f = Flight()
    f.airborne()
    assert f.cmd.land(f.t).ok
    assert f.step().mode is FlightMode.AUTO_LAND
    f.step(landed=LandedState.LANDING, pos=(0, 0, -0.5))
    st = f.fly(1.9, landed=LandedState.ON_GROUND, pos=(0, 0, 0))
    assert st.armed  # COM_DISARM_LAND is 2 s
    st = f.fly(0.2, landed=LandedState.ON_GROUND, pos=(0, 0, 0))
    assert not st.armed
    assert any("Auto-disarmed: landed (COM_DISARM_LAND 2 s)" in m.text for m in st.messages)
    assert st.mode is FlightMode.AUTO_LOITER  # back to the last mode that allows arming (PX4)


def test_rtl_ends_disarmed_after_landing():
    f = Flight()
    f.airborne()
    assert f.cmd.rtl(f.t).ok
    assert f.step().mode is FlightMode.AUTO_RTL
    st = f.fly(3.0, landed=LandedState.ON_GROUND, pos=(0, 0, 0))
    assert not st.armed


def test_auto_disarm_when_armed_but_never_taking_off():
    f = Flight()
    f.step()
    f.cmd.arm(f.t, f.inputs())
    assert f.fly(9.8).armed
    st = f.fly(0.3)
    assert not st.armed
    assert "Auto-disarmed: no takeoff within COM_DISARM_PRFLT (10 s)" in f.messages


def test_mission_complete_continues_in_loiter():
    f = Flight()
    f.airborne()
    assert f.cmd.set_mode(f.t, FlightMode.AUTO_MISSION, f.inputs()).ok
    assert f.step().mode is FlightMode.AUTO_MISSION
    st = f.step(auto_task_complete=True)
    assert st.mode is FlightMode.AUTO_LOITER


@pytest.mark.parametrize("mode, change, text", [
    (FlightMode.AUTO_MISSION, dict(mission_available=False), "AUTO.MISSION denied: no mission"),
    (FlightMode.OFFBOARD, dict(offboard_setpoint_age_s=0.2, offboard_setpoint_rate_hz=1.0),
     "OFFBOARD denied: no offboard setpoint stream (needs >= 2 Hz); stream at 1.0 Hz"),
    (FlightMode.OFFBOARD, dict(offboard_setpoint_age_s=None),
     "last setpoint never"),
    (FlightMode.POSCTL, dict(est=None), "POSCTL denied: no valid position estimate"),
    (FlightMode.AUTO_RTL, dict(home_ned_m=None), "AUTO.RTL denied: no home position"),
    (FlightMode.STABILIZED, {}, "STABILIZED denied: no manual control input"),
    (FlightMode.AUTO_READY, {}, "AUTO.READY is reported by the vehicle and cannot be commanded"),
])
def test_set_mode_refuses_modes_whose_preconditions_fail(mode, change, text):
    f = Flight()
    f.step()
    res = f.cmd.set_mode(f.t, mode, f.inputs(**change))
    assert not res.ok and text in res.reason
    assert f.step().user_mode is FlightMode.AUTO_LOITER


def test_set_mode_accepts_offboard_with_a_stream_and_land_always():
    f = Flight()
    f.step()
    ok = f.cmd.set_mode(f.t, FlightMode.OFFBOARD,
                        f.inputs(offboard_setpoint_age_s=0.05, offboard_setpoint_rate_hz=20.0))
    assert ok.ok
    assert f.cmd.set_mode(f.t, FlightMode.AUTO_LAND, f.inputs(est=None)).ok


def test_user_override_after_a_datalink_failsafe():
    f = Flight(NAV_DLL_ACT=2)
    f.airborne()
    assert f.cmd.set_mode(f.t, FlightMode.POSCTL, f.inputs()).ok
    f.step()
    st = f.step(gcs_link_age_s=10.5)
    assert (st.mode, st.user_mode, st.failsafe_mode) == (FlightMode.AUTO_RTL, FlightMode.POSCTL,
                                                         FlightMode.AUTO_RTL)
    assert st.failsafe_action is A.RTL and st.failsafe_cause == "data link lost"
    assert any(m.text == "Mode AUTO.RTL (failsafe)" for m in st.messages)
    # The link comes back: nothing is restored automatically.
    assert f.step(gcs_link_age_s=0.1).mode is FlightMode.AUTO_RTL
    # A new mode request takes control back.
    assert f.cmd.set_mode(f.t, FlightMode.AUTO_LOITER).ok
    st = f.step()
    assert st.mode is FlightMode.AUTO_LOITER and st.failsafe_mode is None
    assert st.failsafe_action is A.NONE


def test_user_takes_over_while_the_link_is_still_lost():
    f = Flight(NAV_DLL_ACT=2)
    f.airborne()
    f.kw["gcs_link_age_s"] = 20.0
    assert f.step().mode is FlightMode.AUTO_RTL
    assert f.cmd.set_mode(f.t, FlightMode.POSCTL).ok  # e.g. from a second link
    st = f.step()
    assert st.mode is FlightMode.POSCTL and st.user_takeover and st.failsafe_action is A.WARN


def test_offboard_loss_runs_com_obl_rc_act_and_the_stream_return_restores_offboard():
    f = Flight(COM_OBL_RC_ACT=0)
    f.airborne()
    f.kw.update(offboard_setpoint_age_s=0.05, offboard_setpoint_rate_hz=20.0)
    assert f.cmd.set_mode(f.t, FlightMode.OFFBOARD, f.inputs()).ok
    assert f.step().mode is FlightMode.OFFBOARD
    assert f.step(offboard_setpoint_age_s=0.9).mode is FlightMode.OFFBOARD
    st = f.step(offboard_setpoint_age_s=1.2)
    assert st.mode is FlightMode.POSCTL and st.failsafe_action is A.FALLBACK_POSCTL
    assert st.user_mode is FlightMode.OFFBOARD
    assert f.step().mode is FlightMode.OFFBOARD  # PX4 mode fallback clears with the stream


def test_geofence_breach_in_the_air_holds_and_a_mode_request_escapes():
    f = Flight(GF_ACTION=2)
    f.airborne()
    st = f.step(pos=(12.0, 0.0, -3.0))
    assert st.fence.breached and st.failsafe_action is A.HOLD
    assert st.mode is FlightMode.AUTO_LOITER and st.failsafe_mode is FlightMode.AUTO_LOITER
    assert any(m.text == "Geofence breached: 2.0 m outside the fence polygon"
               for m in st.messages)
    assert f.cmd.rtl(f.t).ok
    assert f.step(pos=(12.0, 0.0, -3.0)).mode is FlightMode.AUTO_RTL


def test_position_loss_descends_and_recovers_after_probation():
    f = Flight()
    f.airborne()
    bad = estimate(f.t, (0.0, 0.0, -3.0), std_m=10.0)  # eph 14 m >= 2.5 x 5 m
    st = f.step(est=bad)
    assert not st.position_valid and st.failsafe_action is A.DESCEND
    assert st.mode is FlightMode.AUTO_LAND
    assert f.step().failsafe_action is A.DESCEND  # 1 s probation before valid again
    st = f.fly(1.0)
    assert st.position_valid and st.mode is FlightMode.AUTO_LOITER


def test_failsafe_termination_is_final():
    f = Flight(GF_ACTION=4)
    f.airborne()
    st = f.step(pos=(0.0, 30.0, -3.0))
    assert st.terminated and not st.armed and st.failsafe_action is A.TERMINATE
    st = f.step(landed=LandedState.ON_GROUND, pos=(0.0, 0.0, 0.0))
    assert not st.armable
    res = f.cmd.arm(f.t, f.inputs(landed=LandedState.ON_GROUND, pos=(0.0, 0.0, 0.0)))
    assert res.reason == "Arming denied: flight terminated, restart required"


def test_low_battery_and_link_loss_together_take_the_worse_action():
    f = Flight(NAV_DLL_ACT=1, COM_LOW_BAT_ACT=3)
    f.airborne()
    st = f.step(gcs_link_age_s=11.0, battery=battery(0.06))
    assert st.failsafe_action is A.RTL and st.mode is FlightMode.AUTO_RTL  # RTL > HOLD
    st = f.step(gcs_link_age_s=11.0, battery=battery(0.04))
    assert st.failsafe_action is A.LAND and st.mode is FlightMode.AUTO_LAND


def test_time_going_backwards_is_an_error():
    f = Flight()
    f.step()
    with pytest.raises(ClockError):
        f.cmd.update(f.t - 1, f.inputs())


@pytest.mark.parametrize("bad", [dict(gcs_link_age_s=-1.0), dict(gcs_link_age_s=math.inf),
                                 dict(offboard_setpoint_age_s=math.nan),
                                 dict(offboard_setpoint_rate_hz=-2.0),
                                 dict(home_ned_m=[0.0, math.nan, 0.0]),
                                 dict(home_ned_m=[0.0, 0.0])])
def test_inputs_reject_impossible_values(bad):
    with pytest.raises(CommanderInputError):
        inputs(0, **bad)


def test_fence_floor_counts_in_flight_but_never_stops_a_landing():
    f = Flight(GF_ACTION=2)
    f.airborne()  # climbed to 3 m: the 0.5 m floor is now in force
    st = f.step(pos=(0.0, 0.0, -0.3))
    assert st.fence.breached and st.failsafe_action is A.HOLD
    f = Flight(GF_ACTION=2)
    f.airborne()
    assert f.cmd.land(f.t).ok
    f.step()
    st = f.step(landed=LandedState.LANDING, pos=(0.0, 0.0, -0.3))
    assert not st.fence.breached and st.mode is FlightMode.AUTO_LAND
