"""Ground-station link loss (COM_DL_LOSS_T, NAV_DLL_ACT) with real processes, at two sim speeds.

A pymavlink ground station sends GCS HEARTBEATs while the vehicle is armed (hovering in the
lockstep run, on the ground in the real-time one, to save the climb's wall time), then
stops. The vehicle must take the NAV_DLL_ACT action COM_DL_LOSS_T seconds of *wall clock*
after the last heartbeat, whether the simulation runs in real time (``--speed 1``) or in fast
lockstep (``--speed 0``, about 15-25x on this machine): the link timer lives on the endpoint's
wall clock, so a fast sim clock cannot make it fire early. The measured delay is printed
(``-s``) and recorded in docs/mavlink.md.
"""
from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavsdk_helpers import Gcs, px4_mode, vehicle

LOSS_T_S = 5  # COM_DL_LOSS_T (PX4's minimum)
AUTO_LAND, AUTO_RTL = px4_mode(4, 6), px4_mode(4, 5)
INT32 = mavlink.MAV_PARAM_TYPE_INT32


def _sim_speed(gcs: Gcs, t_from: float, t_to: float) -> float:
    """Sim seconds per wall second between two wall times, from ATTITUDE.time_boot_ms."""
    att = [(t, m.time_boot_ms) for typ, m, t in gcs.log
           if typ == "ATTITUDE" and t_from <= t <= t_to]
    assert len(att) >= 2, "no ATTITUDE received while the link was lost"
    (w0, s0), (w1, s1) = att[0], att[-1]
    return (s1 - s0) / 1000.0 / (w1 - w0)


@pytest.mark.parametrize("speed, action, mode, fly", [("1", 3, AUTO_LAND, False),
                                                 ("0", 2, AUTO_RTL, True)],
                         ids=["speed1-armed-on-ground-land", "lockstep-hovering-rtl"])
def test_heartbeat_loss_fires_nav_dll_act_after_com_dl_loss_t_of_wall_clock(speed, action,
                                                                            mode, fly):
    with vehicle(sitl_args=("--speed", speed)) as v:
        g = Gcs(v.gcs)
        try:
            g.wait_vehicle()
            g.start_heartbeat(0.2)
            g.set_rate(mavlink.MAVLINK_MSG_ID_HEARTBEAT, 20.0)  # mode changes seen within 50 ms
            for name, value, t in (("COM_DL_LOSS_T", LOSS_T_S, INT32),
                                   ("NAV_DLL_ACT", action, INT32),
                                   ("COM_FAIL_ACT_T", 0.0, mavlink.MAV_PARAM_TYPE_REAL32),
                                   ("COM_DISARM_PRFLT", -1.0, mavlink.MAV_PARAM_TYPE_REAL32)):
                ans = g.param_set(name, value, t)
                assert ans.get_type() == "PARAM_VALUE", ans
            g.wait_ready()
            if fly:
                g.take_off()
            else:  # armed on the ground, holding (the real-time run saves the climb)
                ack = g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                assert ack.result == mavlink.MAV_RESULT_ACCEPTED, g.texts()[-4:]
            assert not any("Data link lost" in t for t in g.texts())

            t_last = g.stop_heartbeat()
            hb = g.recv(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                        and m.custom_mode != px4_mode(4, 3), LOSS_T_S + 10.0, "the failsafe")
            t_action = g.log[-1][2]
            delay = t_action - t_last
            speed_x = _sim_speed(g, t_last, t_action)
            lost = [(tt, m) for typ, m, tt in g.log if typ == "STATUSTEXT"
                    and "Data link lost" in str(m.text)]
            print(f"\nspeed {speed}: sim ran {speed_x:.1f}x real time; NAV_DLL_ACT {action} "
                  f"after {delay:.3f} s of wall clock (COM_DL_LOSS_T {LOSS_T_S} s); "
                  f"'Data link lost' after {lost[0][0] - t_last:.3f} s" if lost else "")
            assert hb.custom_mode == mode, (hb, g.texts()[-6:])
            assert lost, g.texts()[-6:]
            assert LOSS_T_S - 0.05 <= delay <= LOSS_T_S + 1.5, delay
            if speed == "0":
                # On the sim clock COM_DL_LOSS_T would have run out after LOSS_T_S / speed_x
                # wall seconds: the sim really was fast, and the timer did not follow it.
                assert speed_x > 2.0, speed_x
                assert LOSS_T_S / speed_x < LOSS_T_S - 1.0
            else:
                assert 0.7 < speed_x < 1.3, speed_x

            g.start_heartbeat(0.2)  # the link comes back: the action stands (PX4)
            g.recv(lambda m: m.get_type() == "STATUSTEXT" and "Data link regained" in
                   str(m.text), 5.0, "Data link regained")
            hb = g.wait_vehicle()
            assert hb.custom_mode == mode or not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert v.alive()
        finally:
            g.close()



# NAV_DLL_ACT 0 (off) and the other actions are covered on the pure failsafe core with an
# injected clock (tests/test_commander_failsafe.py); these two runs check the clocks.
