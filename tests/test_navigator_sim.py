"""Closed loop: the waypoint racer on sitl.sim.Simulation, the test controller as inner loop.

Ground truth stands in for the estimate and sitl.testflyer.TestController (a position-only
controller) for the control cascade: the trajectory setpoint's velocity and acceleration
feed-forwards are folded into its position target (``target = p + v / Kp + a / (Kp Kv)`` for
its gains Kp = 1.2 1/s, Kv = 2.5 1/s), and its speed limit follows ``max_speed_mps``. The
navigator runs at 50 Hz, the controller at the IMU rate (250 Hz). The referee judges.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from autopilot.messages import EstimatorHealth, TrajectorySetpoint, VehicleEstimate
from autopilot.mission import race_mission_from_course
from autopilot.navigator import Land, NavContext, NavigatorSwitcher, Takeoff
from autopilot.params import ParamStore
from missions.course import load_course
from missions.frames import quat_to_euler
from sitl.airframe import load_airframe
from sitl.sim import SimConfig, Simulation
from sitl.testflyer import FlyerState, TestController

NAV_HZ = 50
_KP, _KV = 1.2, 2.5  # TestController's position and velocity gains
_HEALTH = EstimatorHealth(True, True, 0, 0, 0, 0, 0, 0, 0)


def truth_estimate(st) -> VehicleEstimate:
    z3 = np.zeros(3)
    return VehicleEstimate(st.time_us, st.position_ned_m.copy(), st.velocity_ned_mps.copy(),
                           st.quat_wxyz.copy(), st.rates_frd_radps.copy(), z3, z3, z3, z3,
                           _HEALTH)


class SetpointInnerLoop:
    """TrajectorySetpoint -> motors through the test controller."""

    def __init__(self):
        self.ctl = TestController()

    def motors(self, st, sp: TrajectorySetpoint, dt_s: float) -> list[float]:
        target = np.array(sp.position_ned_m, float)
        if sp.velocity_ned_mps is not None:
            target = target + np.asarray(sp.velocity_ned_mps) / _KP
        if sp.acceleration_ned_mps2 is not None:
            target = target + np.asarray(sp.acceleration_ned_mps2) / (_KP * _KV)
        self.ctl.max_speed = (sp.max_speed_mps or 4.0) + 1.0
        yaw = sp.yaw_rad if sp.yaw_rad is not None else quat_to_euler(st.quat_wxyz)[2]
        fs = FlyerState(st.time_us, st.position_ned_m, st.velocity_ned_mps, st.quat_wxyz,
                        st.rates_frd_radps)
        return self.ctl.update(fs, target, yaw, dt_s)


@dataclass
class Flight:
    result: object  # sitl.referee.RaceResult
    nav_finished: bool
    nav_progress: object
    race_time_s: float | None
    landed: bool
    events: list = field(default_factory=list)  # the referee's
    log: list = field(default_factory=list)


def fly_course(name, noisy_map: bool = True, params: dict | None = None,
               max_s: float = 120.0, land: bool = True) -> Flight:
    """Take off, race, hold 2 s, land; ``name`` a shipped course's name or a Course."""
    course = load_course(name) if isinstance(name, str) else name
    sim = Simulation(course, load_airframe("racer5"), SimConfig(seed=1))
    mission = race_mission_from_course(course, noisy_map)
    store = ParamStore(params or {})
    home = sim.state.position_ned_m.copy()
    ctx = NavContext(mission, home, store, fence=mission.fence)
    inner = SetpointInnerLoop()
    takeoff, land_task = Takeoff(), Land()
    switcher = NavigatorSwitcher()
    dt = 1.0 / sim.config.sensors.imu_hz
    every = int(round(sim.config.sensors.imu_hz / NAV_HZ))
    phase, sp, k, t_fin = "takeoff", None, 0, None
    log = []
    while sim.time_us < max_s * 1e6:
        st = sim.state
        if k % every == 0:
            est = truth_estimate(st)
            now = st.time_us
            if phase == "takeoff":
                sp = takeoff.update(now, est, ctx)
                if takeoff.done:
                    phase = "race"
                    switcher.reset(now, est)
            if phase == "race":
                sp = switcher.update(now, est, ctx).trajectory
                if switcher.progress().finished and t_fin is None:
                    t_fin = now
                if t_fin is not None and now - t_fin > 2e6:
                    if not land:
                        break
                    phase = "land"
            if phase == "land":
                sp = land_task.update(now, est, ctx)
                if st.on_ground and land_task.done:
                    break
            log.append((now, phase, st.position_ned_m.copy(), sp))
        sim.advance(inner.motors(st, sp, dt))
        k += 1
    res = sim.referee.result()
    return Flight(res, switcher.progress().finished, switcher.progress(), res.race_time_s,
                  bool(sim.state.on_ground), events=list(sim.referee.events), log=log)


@pytest.mark.parametrize("name", ["circle8", "s5"])
def test_waypoint_racer_completes_course(name):
    fl = fly_course(name)
    r = fl.result
    assert r.collisions == 0, [e.to_json_dict() for e in r.collision_list]
    assert r.completed and r.gates_missed == 0, r.to_json_dict()
    assert fl.nav_finished and fl.nav_progress.items_missed == ()
    assert r.fence_exits == 0
    assert fl.landed
