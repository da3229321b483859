"""The navigator's pure cores: paths, the waypoint racer's gate logic, the registry and the
switcher, and the AUTO tasks flown by a kinematic point mass that follows the setpoints."""
from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from autopilot.messages import EstimatorHealth, Setpoint, TrajectorySetpoint, VehicleEstimate
from autopilot.mission import (Mission, RaceGate, RaceMission, Waypoint,
                               race_mission_from_course)
from autopilot.navigator import (REGISTRY, CruiseSpeed, Hold, Land, MissionRunner, NavContext,
                                 Navigator, NavigatorError, NavigatorRegistry,
                                 NavigatorSwitcher, NavProgress, ReturnToLaunch, RtlPhase,
                                 SectionParams, Takeoff, WaypointRacer)
from autopilot.navigator.paths import (FENCE_LAG_S, FENCE_MARGIN_M, PathFollower,
                                       SampledPath, ray_exit_m, speed_profile,
                                       stopping_decel_mps2)
from autopilot.navigator.switcher import blend_trajectory, smoothstep
from autopilot.params import ParamStore
from missions.course import Fence, load_course
from missions.frames import euler_to_quat, wrap_pi

HEALTH = EstimatorHealth(True, True, 0, 0, 0, 0, 0, 0, 0)
NAV_DT_US = 20_000  # the navigator at 50 Hz


def estimate(p, v=(0.0, 0.0, 0.0), yaw=0.0, t_us=0) -> VehicleEstimate:
    z3 = np.zeros(3)
    return VehicleEstimate(t_us, np.array(p, float), np.array(v, float),
                           euler_to_quat(0.0, 0.0, yaw), z3, z3, z3, z3, z3, HEALTH)


def line_race(n: int = 3, laps: int = 1, spacing: float = 10.0) -> Mission:
    """Gates every ``spacing`` m due north at 2 m altitude, flown northward."""
    gates = tuple(RaceGate(np.array([spacing * (i + 1), 0.0, -2.0]), 0.0, 1.5, 1.5)
                  for i in range(n))
    return Mission(race=RaceMission(gates, laps))


def square_race(laps: int = 1) -> Mission:
    """Four gates on a 10 m square, flown clockwise, so laps close on themselves."""
    pts = [(10, 0, 0.0), (10, 10, 90.0), (0, 10, 180.0), (0, 0, 270.0)]
    gates = tuple(RaceGate(np.array([n, e, -2.0]), math.radians(y), 1.5, 1.5)
                  for n, e, y in pts)
    return Mission(race=RaceMission(gates, laps))


def context(mission: Mission, params=None, home=(0.0, 0.0, 0.0), fence=None) -> NavContext:
    return NavContext(mission, np.array(home, float), ParamStore(params or {}), fence=fence)


# --------------------------------------------------------------------------- point mass
class PointMass:
    """A kinematic point mass that follows trajectory setpoints through a PD loop:
    a = kp (p_sp - p) + kv (v_sp - v) + a_ff, |a| <= a_max; ground at home altitude."""

    def __init__(self, p, v=(0.0, 0.0, 0.0), yaw=0.0, kp=4.0, kv=4.0, a_max=10.0,
                 ground_z=0.0):
        self.p, self.v = np.array(p, float), np.array(v, float)
        self.yaw, self.kp, self.kv, self.a_max, self.ground_z = yaw, kp, kv, a_max, ground_z
        self.t_us = 0

    def est(self) -> VehicleEstimate:
        return estimate(self.p, self.v, self.yaw, self.t_us)

    def step(self, sp: TrajectorySetpoint, dt_s: float) -> None:
        a = np.zeros(3)
        if sp.position_ned_m is not None:
            a += self.kp * (sp.position_ned_m - self.p)
        v_sp = sp.velocity_ned_mps if sp.velocity_ned_mps is not None else np.zeros(3)
        a += self.kv * (v_sp - self.v)
        if sp.acceleration_ned_mps2 is not None:
            a += sp.acceleration_ned_mps2
        n = np.linalg.norm(a)
        if n > self.a_max:
            a *= self.a_max / n
        self.v += a * dt_s
        self.p += self.v * dt_s
        if self.p[2] >= self.ground_z:  # on the ground
            self.p[2] = self.ground_z
            self.v[:] = 0.0
        if sp.yaw_rad is not None:
            self.yaw = sp.yaw_rad
        self.t_us += int(round(dt_s * 1e6))


def run(task_or_nav, pm: PointMass, ctx: NavContext, seconds: float, until=None,
        substeps: int = 4):
    """Fly ``task_or_nav`` (a Task or Navigator) for up to ``seconds``; returns the log of
    (t_us, position, velocity, setpoint) at the navigator rate."""
    log = []
    dt = NAV_DT_US * 1e-6 / substeps
    for _ in range(int(seconds * 1e6 / NAV_DT_US)):
        sp = task_or_nav.update(pm.t_us, pm.est(), ctx)
        if isinstance(sp, Setpoint):
            sp = sp.trajectory
        log.append((pm.t_us, pm.p.copy(), pm.v.copy(), sp))
        for _ in range(substeps):
            pm.step(sp, dt)
        if until is not None and until():
            break
    return log


# --------------------------------------------------------------------------- paths
def test_hermite_path_ends_and_tangents():
    p0, p1 = np.array([0.0, 0.0, -2.0]), np.array([10.0, 10.0, -3.0])
    path = SampledPath.hermite(p0, np.array([10.0, 0, 0]), p1, np.array([0, 10.0, 0]))
    assert np.allclose(path.point(0.0), p0) and np.allclose(path.point(path.length_m), p1)
    assert np.allclose(path.tangent(0.0), [1, 0, 0], atol=0.02)
    assert np.allclose(path.tangent(path.length_m), [0, 1, 0], atol=0.02)
    s = path.project(np.array([5.0, 5.0, -2.5]), 0.0, 1.0, 50.0)
    assert 0.3 * path.length_m < s < 0.7 * path.length_m


def test_speed_profile_respects_lateral_and_braking_limits():
    path = SampledPath.hermite([0, 0, 0], [20.0, 0, 0], [10, 10, 0], [0, 20.0, 0])
    a, v_max = 4.0, 8.0
    v = speed_profile(path, v_max, a, 1.0)
    assert v.max() <= v_max + 1e-9 and v[-1] <= 1.0 + 1e-9
    assert np.all(v * v * path.curvature <= a * (1 + 1e-6))
    dv2 = np.diff(v * v)  # braking at no more than a: v_i^2 - v_{i+1}^2 <= 2 a ds
    assert np.all(-dv2 <= 2 * a * np.diff(path.s) + 1e-9)


def test_path_follower_speed_ramps_at_the_limit():
    f = PathFollower(SampledPath.line([0, 0, 0], [100, 0, 0]), 6.0, 3.0, 0.0, 0.0)
    out = [f.update(np.array([0.0, 0, 0]), 0.02).speed_mps for _ in range(5)]
    assert np.allclose(np.diff(out), 3.0 * 0.02)
    far = f.update(np.array([99.5, 0.0, 0.0]), 0.02)
    assert far.speed_mps <= math.sqrt(2 * 3.0 * 0.5) + 1e-6  # braking to the end


# --------------------------------------------------------------------------- racer: gates
def drive(racer: Navigator, ctx: NavContext, points, v=(3.0, 0.0, 0.0), t0_us=0):
    """Feed the racer estimates at ``points`` (one per navigator period); returns the
    setpoints."""
    out = []
    for k, p in enumerate(points):
        out.append(racer.update(t0_us + k * NAV_DT_US, estimate(p, v, 0.0,
                                                                t0_us + k * NAV_DT_US), ctx))
    return out


def test_gate_advances_on_plane_crossing_not_before():
    ctx = context(line_race())
    racer = WaypointRacer([SectionParams(5.0, 4.0, 0.0)] * 3)  # no acceptance distance
    racer.reset(0, estimate([0, 0, -2]))
    drive(racer, ctx, [[0, 0.3, -2], [9.0, 0.3, -2], [9.99, 0.3, -2.2]])
    assert racer.progress().item_index == 0 and racer.progress().items_reached == ()
    drive(racer, ctx, [[10.05, 0.3, -2.2]], t0_us=3 * NAV_DT_US)
    pr = racer.progress()
    assert pr.item_index == 1 and pr.items_reached == (0,) and not pr.finished


def test_backward_crossing_does_not_advance():
    ctx = context(line_race())
    racer = WaypointRacer([SectionParams(5.0, 4.0, 0.0)] * 3)
    racer.reset(0, estimate([12, 0, -2]))
    # Starting beyond gate 0's plane, going back through it, is no pass.
    drive(racer, ctx, [[12, 0, -2], [10.5, 0, -2], [9.5, 0, -2]], v=(-3, 0, 0))
    assert racer.progress().item_index == 0 and racer.progress().items_reached == ()


def test_acceptance_distance_advances_early():
    ctx = context(line_race())
    racer = WaypointRacer([SectionParams(5.0, 4.0, 1.0)] * 3)
    racer.reset(0, estimate([0, 0, -2]))
    drive(racer, ctx, [[0, 0, -2], [8.9, 0, -2]])
    assert racer.progress().items_reached == ()
    drive(racer, ctx, [[9.2, 0.1, -2]], t0_us=2 * NAV_DT_US)  # 0.8 m from the centre
    assert racer.progress().items_reached == (0,)


def test_crossing_far_beside_is_a_miss_not_a_pass():
    ctx = context(line_race())
    racer = WaypointRacer([SectionParams(5.0, 4.0, 0.0)] * 3)
    racer.reset(0, estimate([0, 0, -2]))
    drive(racer, ctx, [[0, 0, -2], [9.9, 6.0, -2], [10.1, 6.0, -2]])
    pr = racer.progress()
    assert pr.items_reached == () and pr.items_missed == (0,) and pr.item_index == 1


def test_laps_are_counted_and_the_race_finishes_then_holds():
    mission = square_race(laps=2)
    ctx = context(mission)
    pm = PointMass([5.0, 0.0, -2.0], yaw=0.0)
    racer = WaypointRacer()
    racer.reset(0, pm.est())
    seen: list[NavProgress] = []  # progress after each update, aligned with the log
    log = run(racer, pm, ctx, 60.0,
              until=lambda: seen.append(racer.progress()) or seen[-1].finished)
    pr = racer.progress()
    assert pr.finished and pr.items_reached == (0, 1, 2, 3, 0, 1, 2, 3), pr
    assert pr.lap == 1 and pr.item_index == 3
    assert [p.lap for p in seen if p.items_done == 4][0] == 1  # lap 1 begins after gate 3
    # After the finish it brakes along its way, smoothly, and holds (speed -> 0, no return).
    stop = run(racer, pm, ctx, 6.0)
    sps = [e[3] for e in log + stop]
    k = len(log) - 1  # the first setpoint of the hold
    assert setpoint_jump(sps, k - 1)[0] < 0.02
    # velocity steps of the braking (at FINISH_BRAKE_MPS2, above this race's 4 m/s^2) only
    from autopilot.navigator.waypoint_racer import FINISH_BRAKE_MPS2
    assert max(setpoint_jump(sps, i)[1] for i in range(k - 1, k + 20)) < \
        0.1 * FINISH_BRAKE_MPS2 / 4.0
    assert np.linalg.norm(stop[-1][2]) < 0.05
    assert np.linalg.norm(stop[-1][3].velocity_ned_mps) < 1e-6
    last = mission.race.gates[3]
    assert float(last.normal_ned @ (stop[-1][1] - last.position_ned_m)) > 0.0  # past it


def test_lap_counter_advances_at_the_lap_boundary():
    ctx = context(line_race(n=2, laps=3, spacing=10.0))
    racer = WaypointRacer([SectionParams(5.0, 4.0, 0.0)] * 2)
    racer.reset(0, estimate([0, 0, -2]))
    laps = []
    t = 0
    for _lap in range(3):  # teleport through the two planes, lap after lap
        for x in (9.9, 10.1, 19.9, 20.1):
            drive(racer, ctx, [[x, 0, -2]], t0_us=t)
            t += NAV_DT_US
            laps.append(racer.progress().lap)
        drive(racer, ctx, [[0.0, 0, -2]], t0_us=t)  # back to the start of the line
        t += NAV_DT_US
    pr = racer.progress()
    assert laps[:4] == [0, 0, 0, 1] and laps[4:8] == [1, 1, 1, 2]
    assert pr.finished and pr.items_reached == (0, 1) * 3


# --------------------------------------------------------------------------- racer: params
def test_per_section_params_reach_the_setpoints():
    mission = line_race(n=3, spacing=15.0)
    ctx = context(mission)
    secs = (SectionParams(3.0, 2.0, 0.3), SectionParams(6.0, 5.0, 0.3),
            SectionParams(4.0, 3.0, 0.3))
    racer = WaypointRacer(secs)
    pm = PointMass([0.0, 0.0, -2.0])
    racer.reset(0, pm.est())
    seen: dict[int, list] = {0: [], 1: [], 2: []}
    for _ in range(2000):
        sp = racer.update(pm.t_us, pm.est(), ctx).trajectory
        if racer.progress().finished:
            break
        seen[racer.progress().item_index].append(sp)  # the section this setpoint flies
        for _ in range(4):
            pm.step(sp, 0.005)
    assert racer.progress().finished
    for g, sec in enumerate(secs):
        assert {s.max_speed_mps for s in seen[g]} == {sec.vel_max_mps}
        assert {s.max_accel_mps2 for s in seen[g]} == {sec.acc_max_mps2}
        speeds = [np.linalg.norm(s.velocity_ned_mps) for s in seen[g]]
        assert max(speeds) <= sec.vel_max_mps + 1e-9
    # On the long straights each section gets up to its own limit.
    assert max(np.linalg.norm(s.velocity_ned_mps) for s in seen[1]) > 5.0


def test_sections_default_to_params_and_follow_them_live():
    ctx = context(line_race(), {"RACE_VEL_MAX": 4.0, "RACE_ACC_MAX": 2.5})
    racer = WaypointRacer()
    racer.reset(0, estimate([0, 0, -2]))
    sp = drive(racer, ctx, [[0, 0, -2]])[0].trajectory
    assert (sp.max_speed_mps, sp.max_accel_mps2) == (4.0, 2.5)
    assert racer.sections(3, ctx.params)[0] == SectionParams(4.0, 2.5, 0.5)
    ctx.params.set("RACE_VEL_MAX", 6.0)
    sp = drive(racer, ctx, [[0.1, 0, -2]], t0_us=NAV_DT_US)[0].trajectory
    assert sp.max_speed_mps == 6.0


def test_sections_can_be_replaced_in_flight():
    ctx = context(line_race())
    racer = WaypointRacer()
    racer.reset(0, estimate([0, 0, -2]))
    drive(racer, ctx, [[0, 0, -2]])
    racer.set_sections([SectionParams(2.0, 1.0, 0.3)] * 3)  # what the GA does between runs
    sp = drive(racer, ctx, [[0.05, 0, -2]], t0_us=NAV_DT_US)[0].trajectory
    assert (sp.max_speed_mps, sp.max_accel_mps2) == (2.0, 1.0)
    with pytest.raises(NavigatorError, match="4 sections given for 3 gates"):
        racer.set_sections([SectionParams(2.0, 1.0, 0.3)] * 4)
    racer.set_sections(None)  # back to the parameters
    sp = drive(racer, ctx, [[0.1, 0, -2]], t0_us=2 * NAV_DT_US)[0].trajectory
    assert sp.max_speed_mps == 7.0  # RACE_VEL_MAX's default


def test_sections_are_validated():
    with pytest.raises(NavigatorError):
        SectionParams(0.0, 3.0, 1.0)
    with pytest.raises(NavigatorError):
        SectionParams(5.0, 3.0, -1.0)
    racer = WaypointRacer([SectionParams(5.0, 3.0, 1.0)] * 2)
    racer.reset(0, estimate([0, 0, -2]))
    with pytest.raises(NavigatorError, match="2 sections"):
        drive(racer, context(line_race(n=3)), [[0, 0, -2]])
    with pytest.raises(NavigatorError, match="race"):
        drive(WaypointRacer(), context(Mission()), [[0, 0, -2]])


def test_yaw_faces_the_direction_of_travel():
    ctx = context(square_race())
    pm = PointMass([5.0, 0.0, -2.0])
    racer = WaypointRacer()
    racer.reset(0, pm.est())
    log = run(racer, pm, ctx, 20.0, until=lambda: racer.progress().finished)
    errs = []
    for _t, _p, v, sp in log:
        if np.linalg.norm(v[:2]) > 2.0:
            errs.append(abs(wrap_pi(sp.yaw_rad - math.atan2(v[1], v[0]))))
    assert errs and np.median(errs) < math.radians(15)


# --------------------------------------------------------------------------- registry
def test_registry_knows_the_waypoint_racer_and_falls_back(caplog):
    assert REGISTRY.ids()[0] == "waypoint" and REGISTRY.id_of("waypoint") == 0
    assert REGISTRY.resolve(0) == (0, None)
    got, warning = REGISTRY.resolve(9)  # not registered (3 is the vision racer)
    assert got == 0 and "NAV_RACER 9" in warning
    with caplog.at_level(logging.WARNING, logger="mavrace.navigator"):
        nav = REGISTRY.create(7)
    assert isinstance(nav, WaypointRacer) and "NAV_RACER 7" in caplog.text


def test_registry_registration_is_one_line_and_lazy():
    reg = NavigatorRegistry()
    reg.register(0, "waypoint", WaypointRacer)
    reg.register(2, "dqn", "autopilot.navigator.waypoint_racer:WaypointRacer")  # lazy import
    assert reg.ids() == {0: "waypoint", 2: "dqn"}
    assert isinstance(reg.create(2), WaypointRacer)
    with pytest.raises(ValueError):
        reg.register(2, "other", WaypointRacer)
    with pytest.raises(ValueError):
        reg.register(5, "dqn", WaypointRacer)


# --------------------------------------------------------------------------- switcher
class EagerRacer(WaypointRacer):
    """A different racer for the switch tests: other limits and a straighter path."""
    name, nav_id = "eager", 1

    def __init__(self):
        super().__init__()

    def sections(self, n_gates, params):
        return (SectionParams(5.0, 6.0, 0.2),) * n_gates


def switch_registry() -> NavigatorRegistry:
    reg = NavigatorRegistry()
    reg.register(0, "waypoint", WaypointRacer)
    reg.register(1, "eager", EagerRacer)
    return reg


def fly_with_switch(blend_s: float):
    """circle8 (true map) on the point mass; NAV_RACER 0 -> 1 five seconds in, at speed.
    Returns (setpoints, index of the switch update, switcher, progress just before)."""
    mission = race_mission_from_course(load_course("circle8"), noisy_map=False)
    ctx = context(mission, {"RACE_VEL_MAX": 8.0, "NAV_SW_BLEND": blend_s})
    sw = NavigatorSwitcher(switch_registry())
    pm = PointMass([0.0, 0.0, -2.5], yaw=math.radians(270))
    sw.reset(0, pm.est())
    log, switch_k, before = [], 250, None
    for k in range(3000):
        if k == switch_k:
            before = sw.progress()
            assert np.linalg.norm(pm.v) > 5.0 and 0 < before.item_index
            ctx.params.set("NAV_RACER", 1)
        sp = sw.update(pm.t_us, pm.est(), ctx).trajectory
        if k == switch_k:
            assert isinstance(sw.active, EagerRacer) and sw.blending == (blend_s > 0)
            assert sw.progress() == before  # handed over: same gate, lap and list
        log.append(sp)
        for _ in range(4):
            pm.step(sp, NAV_DT_US * 1e-6 / 4)
        if sw.progress().finished:
            break
    return log, switch_k, sw, before


def setpoint_jump(log, k):
    """How far setpoint k+1 is from setpoint k carried forward by its own velocity (m), the
    change of the velocity feed-forward (m/s) and of the yaw (rad)."""
    a, b, dt = log[k], log[k + 1], NAV_DT_US * 1e-6
    return (np.linalg.norm(b.position_ned_m - a.position_ned_m - a.velocity_ned_mps * dt),
            np.linalg.norm(b.velocity_ned_mps - a.velocity_ned_mps),
            abs(wrap_pi(b.yaw_rad - a.yaw_rad)))


def test_switcher_swaps_mid_flight_without_a_setpoint_jump():
    log, k0, sw, _ = fly_with_switch(0.5)
    assert sw.switches == 1 and not sw.blending and sw.active_id == 1
    assert sw.progress().finished and sw.progress().items_reached == tuple(range(8))
    at_switch = np.max([setpoint_jump(log, k) for k in range(k0 - 1, k0 + 3)], axis=0)
    cruise = np.max([setpoint_jump(log, k) for k in range(k0 - 60, k0 - 5)], axis=0)
    assert at_switch[0] < 0.02, at_switch  # m
    assert at_switch[1] < 0.2, at_switch  # m/s in 20 ms, under 10 m/s^2
    assert at_switch[2] < 0.05, at_switch  # rad
    assert at_switch[0] <= cruise[0] + 0.01 and at_switch[1] <= cruise[1] + 0.05
    # Over the whole blend, no step larger than in normal flight either.
    blend = np.max([setpoint_jump(log, k) for k in range(k0, k0 + 30)], axis=0)
    assert blend[1] < 0.25, blend


def test_without_the_blend_the_same_switch_steps():
    log, k0, sw, _ = fly_with_switch(0.0)  # proves the test above is not vacuous
    assert sw.switches == 1 and sw.progress().finished
    assert setpoint_jump(log, k0 - 1)[1] > 1.0


def test_switch_to_an_unknown_racer_keeps_flying_and_warns():
    ctx = context(line_race())
    sw = NavigatorSwitcher()
    sw.reset(0, estimate([0, 0, -2]))
    sw.update(0, estimate([0, 0, -2]), ctx)
    first = sw.active
    ctx.params.set("NAV_RACER", 9)  # an id no racer has
    sw.update(NAV_DT_US, estimate([0.1, 0, -2]), ctx)
    assert sw.active is first and sw.active_id == 0 and sw.switches == 0
    notices = sw.pop_notices()
    assert len(notices) == 1 and "NAV_RACER 9" in notices[0] and sw.pop_notices() == []


def test_switcher_starts_unknown_racer_as_waypoint():
    ctx = context(line_race(), {"NAV_RACER": 2})
    sw = NavigatorSwitcher()
    sw.reset(0, estimate([0, 0, -2]), NavProgress(item_index=1, laps=1, items_per_lap=3,
                                                  items_reached=(0,)))
    sw.update(0, estimate([0, 0, -2]), ctx)
    assert isinstance(sw.active, WaypointRacer) and sw.progress().item_index == 1
    assert sw.progress().items_reached == (0,) and sw.pop_notices()


def test_blend_weights_and_yaw_wrap():
    assert smoothstep(0) == 0 and smoothstep(1) == 1 and smoothstep(0.5) == 0.5
    a = TrajectorySetpoint(np.zeros(3), np.zeros(3), None, math.radians(170))
    b = TrajectorySetpoint(np.ones(3), None, np.ones(3), math.radians(-170))
    m = blend_trajectory(a, b, 0.5)
    assert np.allclose(m.position_ned_m, 0.5) and np.allclose(m.acceleration_ned_mps2, 0.5)
    assert abs(abs(m.yaw_rad) - math.pi) < 1e-9  # through 180, not through 0


# --------------------------------------------------------------------------- tasks
def test_takeoff_climbs_vertically_at_tko_speed_and_is_done_at_altitude():
    ctx = context(Mission(), {"MIS_TAKEOFF_ALT": 3.0, "MIS_TKO_SWEEP": 0.0})  # yaw held
    pm = PointMass([1.0, 2.0, 0.0], yaw=0.7)
    task = Takeoff()
    log = run(task, pm, ctx, 10.0, until=lambda: task.done)
    assert task.done and abs(-pm.p[2] - 3.0) <= 0.5
    assert max(-v[2] for _, _, v, _ in log) <= 1.5 + 0.05  # MPC_TKO_SPEED
    assert all(np.allclose(sp.position_ned_m[:2], [1.0, 2.0]) for *_, sp in log)
    assert all(sp.yaw_rad == pytest.approx(0.7) for *_, sp in log)
    run(task, pm, ctx, 5.0)
    assert abs(-pm.p[2] - 3.0) < 0.05 and np.allclose(pm.p[:2], [1.0, 2.0], atol=1e-6)


def test_takeoff_sweeps_its_yaw_right_and_back_and_ends_only_after_the_sweep():
    """The estimator manoeuvre: out to +MIS_TKO_SWEEP at the tasks' 60 deg/s and back to the
    start yaw; a climb that is over first waits for it."""
    ctx = context(Mission(), {"MIS_TAKEOFF_ALT": 1.0, "MIS_TKO_SWEEP": 45.0})
    pm = PointMass([1.0, 2.0, 0.0], yaw=0.7)
    task = Takeoff()
    log = run(task, pm, ctx, 10.0, until=lambda: task.done)
    yaw = np.array([wrap_pi(sp.yaw_rad - 0.7) for *_, sp in log])
    t_s = np.array([t for t, *_ in log]) * 1e-6
    assert yaw.max() == pytest.approx(math.radians(45.0))
    assert yaw.min() >= -1e-9 and yaw[-1] == pytest.approx(0.0, abs=1e-9)  # right, then back
    assert np.abs(np.diff(yaw)).max() <= math.radians(60.0) * NAV_DT_US * 1e-6 + 1e-9
    at_alt = t_s[np.flatnonzero(-np.array([p[2] for _, p, _, _ in log]) >= 0.5)[0]]
    assert at_alt < 1.2 and t_s[-1] >= 1.5 - 0.03  # 2 x 45 deg at 60 deg/s
    assert all(np.allclose(sp.position_ned_m[:2], [1.0, 2.0]) for *_, sp in log)


def test_takeoff_uses_the_race_takeoff_altitude():
    mission = Mission(race=RaceMission(line_race().race.gates, 1, takeoff_alt_m=4.0))
    pm = PointMass([0.0, 0.0, 0.0])
    task = Takeoff()
    run(task, pm, context(mission), 10.0, until=lambda: task.done)
    assert task.target_ned_m[2] == pytest.approx(-4.0)


def test_land_descends_at_land_speed_then_crawls_and_touches_down():
    ctx = context(Mission())
    pm = PointMass([3.0, -1.0, -5.0], yaw=1.0)
    task = Land()
    log = run(task, pm, ctx, 30.0, until=lambda: task.done)
    assert task.done and pm.p[2] == 0.0
    mid = [(v[2], sp) for _, p, v, sp in log if 1.5 < -p[2] < 4.0]
    low = [(v[2], sp) for _, p, v, sp in log if 0.05 < -p[2] < 0.6]
    # The setpoint descends at MPC_LAND_SPEED, then MPC_LAND_CRWL below MPC_LAND_ALT3 ...
    assert all(sp.velocity_ned_mps[2] == pytest.approx(0.7) for _, sp in mid)
    assert all(sp.velocity_ned_mps[2] == pytest.approx(0.3) for _, sp in low)
    zs = [sp.position_ned_m[2] for _, sp in mid]
    assert np.allclose(np.diff(zs), 0.7 * NAV_DT_US * 1e-6)
    # ... and the vehicle follows it.
    assert np.mean([v for v, _ in mid]) == pytest.approx(0.7, abs=0.05)
    assert np.mean([v for v, _ in low]) == pytest.approx(0.3, abs=0.05)
    assert max(v[2] for _, _, v, _ in log) < 1.0  # never a hard touchdown
    assert np.allclose(pm.p[:2], [3.0, -1.0], atol=1e-3)


def test_rtl_climbs_returns_descends_and_lands():
    ctx = context(Mission(), {"RTL_RETURN_ALT": 8.0, "RTL_DESCEND_ALT": 3.0,
                              "MPC_XY_CRUISE": 4.0, "RTL_LAND_DELAY": 1.0})
    pm = PointMass([20.0, 10.0, -3.0])
    task = ReturnToLaunch()
    log = run(task, pm, ctx, 80.0, until=lambda: task.done)
    assert task.done
    assert task.phases_seen == [RtlPhase.CLIMB, RtlPhase.RETURN, RtlPhase.DESCEND,
                                RtlPhase.LOITER, RtlPhase.LAND, RtlPhase.DONE]
    alts = np.array([-p[2] for _, p, _, _ in log])
    assert 7.5 < alts.max() < 8.3
    hspeed = max(np.linalg.norm(v[:2]) for _, _, v, _ in log)
    assert 3.5 < hspeed <= 4.0 + 0.1
    # The vehicle only moves horizontally once up at the return altitude.
    moving = [(-p[2]) for _, p, v, _ in log if np.linalg.norm(v[:2]) > 1.0]
    assert min(moving) > 7.0
    assert np.linalg.norm(pm.p) < 0.3


def test_rtl_stays_under_the_fence_ceiling():
    fence = Fence(((-50, -50), (-50, 50), (50, 50), (50, -50)), 0.0, 6.0)
    ctx = context(Mission(), {"RTL_RETURN_ALT": 10.0}, fence=fence)
    pm = PointMass([10.0, 0.0, -3.0])
    task = ReturnToLaunch()
    log = run(task, pm, ctx, 60.0, until=lambda: task.done)
    assert task.done and max(-p[2] for _, p, _, _ in log) < 5.2


def test_hold_brakes_then_holds_position_and_yaw():
    ctx = context(Mission(), {"MPC_ACC_HOR": 3.0})
    pm = PointMass([0.0, 0.0, -3.0], v=(6.0, 0.0, 0.0), yaw=0.3)
    task = Hold()
    log = run(task, pm, ctx, 8.0)
    assert np.allclose(pm.p, [6.0, 0.0, -3.0], atol=0.1)  # v^2 / 2a = 6 m
    assert np.linalg.norm(pm.v) < 0.02 and task.arrived
    assert all(sp.yaw_rad == pytest.approx(0.3) for *_, sp in log)


def test_ray_exit_and_stopping_deceleration():
    square = ((-10.0, -10.0), (-10.0, 10.0), (10.0, 10.0), (10.0, -10.0))
    assert ray_exit_m((0.0, 0.0), (1.0, 0.0), square) == pytest.approx(10.0)
    assert ray_exit_m((5.0, 0.0), (-1.0, 0.0), square) == pytest.approx(15.0)
    d = (math.sqrt(0.5), math.sqrt(0.5))
    assert ray_exit_m((0.0, 0.0), d, square) == pytest.approx(10.0 * math.sqrt(2.0))
    assert ray_exit_m((0.0, 0.0), (1.0, 0.0), ()) == math.inf
    assert stopping_decel_mps2(10.0, 10.0, 3.0, 12.0) == pytest.approx(5.0)  # v^2 / 2d
    assert stopping_decel_mps2(2.0, 10.0, 3.0, 12.0) == 3.0  # at least
    assert stopping_decel_mps2(20.0, 5.0, 3.0, 12.0) == 12.0  # at most
    assert stopping_decel_mps2(5.0, -1.0, 3.0, 12.0) == 12.0  # no room left


@pytest.mark.parametrize("task_cls", [Hold, Land])
def test_hold_and_land_entered_fast_toward_the_fence_stop_inside_it(task_cls):
    """A race's finish hands Hold (mission complete) or Land (a ground station's landing) a
    vehicle at speed; at MPC_ACC_HOR 3 m/s^2 it would stop 16.7 m on, 4.7 m beyond the
    fence 12 m ahead. Both brake harder, to stop 1.5 m inside it less 0.3 s of travel (the
    cascade's lag); far from the fence, at 3."""
    near = 12.0 - FENCE_MARGIN_M - 10.0 * FENCE_LAG_S
    for edge_m, stop_m in ((12.0, near), (50.0, 100.0 / 6.0)):
        fence = Fence(((-50, -50), (-50, 50), (edge_m, 50), (edge_m, -50)), 0.0, 10.0)
        ctx = context(Mission(), {"MPC_ACC_HOR": 3.0}, fence=fence)
        pm = PointMass([0.0, 0.0, -3.0], v=(10.0, 0.0, 0.0))
        task = task_cls()
        log = run(task, pm, ctx, 15.0, until=lambda: task_cls is Land and task.done)
        north = max(p[0] for _, p, _, _ in log)
        assert north == pytest.approx(stop_m, abs=0.3), (task_cls.__name__, edge_m, north)
        assert north < edge_m
    assert task_cls is Hold or pm.p[2] == 0.0  # and Land then lands there


def test_hold_reposition_flies_there_at_cruise_and_checks_the_fence():
    fence = Fence(((-20, -20), (-20, 20), (20, 20), (20, -20)), 0.0, 10.0)
    cruise = CruiseSpeed()
    ctx = context(Mission(), {"MPC_XY_CRUISE": 3.0}, fence=fence)
    pm = PointMass([0.0, 0.0, -3.0])
    task = Hold(cruise)
    run(task, pm, ctx, 1.0)
    task.reposition(np.array([10.0, 5.0, -4.0]), yaw_rad=1.2, fence=fence)
    log = run(task, pm, ctx, 15.0)
    assert task.arrived and np.allclose(pm.p, [10, 5, -4], atol=0.05)
    assert max(np.linalg.norm(v) for _, _, v, _ in log) <= 3.0 + 0.05
    assert log[-1][3].yaw_rad == pytest.approx(1.2)
    with pytest.raises(NavigatorError, match="fence"):
        task.reposition(np.array([30.0, 0.0, -3.0]), fence=fence)


def test_change_speed_semantics():
    params = ParamStore({"MPC_XY_CRUISE": 5.0})
    c = CruiseSpeed()
    assert c.get(params) == 5.0
    c.change(2.5)
    assert c.get(params) == 2.5
    for unset in (None, float("nan"), 0.0, -1.0):
        c.change(unset)
        assert c.get(params) == 2.5
    c.change(-2.0)
    assert c.get(params) == 5.0
    with pytest.raises(NavigatorError):
        c.change(-5.0)


def test_mission_runner_reaches_waypoints_in_order_and_obeys_change_speed():
    wps = (Waypoint(np.array([10.0, 0.0, -3.0]), acceptance_radius_m=0.5),
           Waypoint(np.array([10.0, 10.0, -3.0]), yaw_rad=0.5, acceptance_radius_m=0.5),
           Waypoint(np.array([0.0, 10.0, -4.0]), acceptance_radius_m=0.3))
    ctx = context(Mission(waypoints=wps), {"MPC_XY_CRUISE": 4.0})
    cruise = CruiseSpeed()
    task = MissionRunner(cruise)
    pm = PointMass([0.0, 0.0, -3.0])
    log = run(task, pm, ctx, 4.0)
    assert max(np.linalg.norm(v) for _, _, v, _ in log) == pytest.approx(4.0, abs=0.15)
    cruise.change(2.0)  # DO_CHANGE_SPEED in flight
    log2 = run(task, pm, ctx, 40.0, until=lambda: task.done)
    assert task.done and task.progress().items_reached == (0, 1, 2)
    late = [np.linalg.norm(v) for _, _, v, _ in log2[50:]]
    assert max(late) <= 2.0 + 0.1
    assert any(sp.yaw_rad == pytest.approx(0.5) for *_, sp in log2)  # waypoint 1's yaw
    run(task, pm, ctx, 5.0)
    assert np.allclose(pm.p, [0, 10, -4], atol=0.05)  # holds at the last one
