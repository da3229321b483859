"""The dqn navigator (NAV_RACER 2) in the in-process runner: depth frames from the SITL
camera stream in, velocity setpoints out, the commander underneath; and the commands."""
import numpy as np
import pytest
import torch

from autopilot.control.airframes import airframe_params
from autopilot.navigator.base import NAV_RACER, REGISTRY
from autopilot.navigator.dqn_racer import DQN_RACER_ID, NAV_DQN_SCEN, DqnRacer
from autopilot.params import ParamStore
from autopilot.racing import RaceSequencer
from autopilot.runner import InProcessRunner
from missions.course import load_course
from policy.neighborhood.agent import JointNet, save_checkpoint
from policy.neighborhood.env import config_for_airframe
from sitl.airframe import load_airframe
from sitl.sim import SimConfig


class Recorder(torch.nn.Module):
    """Wraps a network: keeps every observation it is shown."""

    def __init__(self, net):
        super().__init__()
        self.net, self.seen = net, []

    def forward(self, obs):
        self.seen.append({k: v.clone() for k, v in obs.items()})
        return self.net(obs)


def constant_policy(tmp_path, monkeypatch, action: int, scenario: int):
    """A joint network whose greedy action is always ``action``, flown via DQN_WEIGHTS."""
    torch.manual_seed(0)
    net = JointNet()
    with torch.no_grad():
        bias = torch.zeros(5)
        bias[action] = 1e3
        net.head.advantage.bias[:] = bias
    path = tmp_path / f"dqn_scenario{scenario}.pt"
    save_checkpoint(path, net, config_for_airframe(), scenario, {}, {})
    monkeypatch.setenv("DQN_WEIGHTS", str(path))
    return path


@pytest.fixture()
def north_policy(tmp_path, monkeypatch):
    """Always action 0: +0.5 m/s north."""
    return constant_policy(tmp_path, monkeypatch, 0, 1)


def test_registered_as_nav_racer_2():
    assert REGISTRY.ids()[2] == "dqn" and DQN_RACER_ID == 2
    assert isinstance(REGISTRY.instantiate(2), DqnRacer)
    assert DqnRacer().camera_kinds(None) == ("depth",)


def test_dqn_navigator_flies_velocity_setpoints_from_depth_frames(north_policy):
    course = load_course("neighborhood").with_drones(1)
    params = ParamStore(airframe_params("camquad"))
    params.set(NAV_RACER, DQN_RACER_ID)
    params.set(NAV_DQN_SCEN, 1)
    r = InProcessRunner(course, load_airframe("camquad"), SimConfig(seed=2), params=params)
    seq = RaceSequencer(r.autopilot)
    rec = None
    try:
        while r.time_s < 25.0:
            r.step()
            seq.update(r.sim.time_us)
            nav = r.autopilot.racers.active
            if isinstance(nav, DqnRacer) and nav._net is not None and rec is None:
                rec = nav._net = Recorder(nav._net)
            if rec is not None and nav.actions_taken >= 4:
                break
    finally:
        r.close()
    assert isinstance(nav, DqnRacer) and nav.actions_taken == 4
    assert "depth" in r.autopilot.camera_frames and r.autopilot.camera_kinds() == ("depth",)
    # the observations came from the SITL depth stream: house-c1 stands 5.5 m ahead
    depth = rec.seen[-1]["depth"]
    assert depth.shape == (1, 1, 20, 100) and depth.dtype == torch.uint8
    assert int(depth.min()) < 0.4 * 255
    # four times +0.5 m/s north: the setpoint is a velocity at the goal's altitude
    sp = r.autopilot.setpoint.trajectory
    assert sp.velocity_ned_mps[:2].tolist() == pytest.approx([2.0, 0.0])
    assert sp.position_ned_m[2] == pytest.approx(course.goal.down_m)
    assert sp.yaw_rad == pytest.approx(0.0)  # the start yaw, whatever the take-off left
    v = r.sim.state.velocity_ned_mps
    assert v[0] > 0.5 and abs(v[1]) < 0.5  # the vehicle answers: flying north
    assert -r.sim.state.position_ned_m[2] == pytest.approx(3.0, abs=0.6)


def test_cli_refuses_a_bad_scenario(capsys):
    from policy.cli import main
    assert main(["eval", "dqn", "--scenario", "5"]) == 2
    assert "scenario" in capsys.readouterr().err
    assert main(["eval", "dqn", "--scenario", "0", "--checkpoint", "/nonexistent.pt"]) == 2


def test_train_cli_refuses_a_bad_depth_pooling(capsys):
    from policy.cli import main
    with pytest.raises(SystemExit) as e:  # argparse's own refusal of a choice
        main(["train", "dqn", "--scenario", "1", "--pooling", "max"])
    assert e.value.code == 2 and "--pooling" in capsys.readouterr().err
    assert main(["train", "dqn", "--scenario", "1", "--pooling", "rowmin", "--pool-rows", "0"]) == 2
    assert "--pool-rows" in capsys.readouterr().err


def test_mission_carries_the_goal():
    from autopilot.mission import race_mission_from_course
    m = race_mission_from_course(load_course("neighborhood"))
    assert m.race.goal_ned_m.tolist() == [50.0, 0.0, -3.0] and m.race.goal_radius_m == 2.0
    assert m.race.takeoff_alt_m == 3.0 and m.fence is not None
    assert m.race.goal_yaw_rad == 0.0  # the course's start yaw, the environment's heading
    assert race_mission_from_course(load_course("circle4")).race.goal_ned_m is None
    assert np.isfinite(m.race.goal_ned_m).all()


class Scripted(torch.nn.Module):
    """Greedy actions from a plan, one per decision."""

    def __init__(self, plan):
        super().__init__()
        self.plan, self.k = plan, 0

    def forward(self, obs):
        q = torch.zeros(1, 5)
        q[0, self.plan[min(self.k, len(self.plan) - 1)]] = 1.0
        self.k += 1
        return q


def test_vehicle_velocity_response_is_the_env_first_order_lag(north_policy):
    """The environment's velocity model (lag tau = 1 / MPC_XY_VEL_P_ACC) against the SITL
    vehicle flying the navigator's setpoints east along the open south street."""
    import math
    plan = [2] * 5 + [4] * 3 + [3] * 4 + [4] * 2
    params = ParamStore(airframe_params("camquad"))
    params.set(NAV_RACER, DQN_RACER_ID)
    r = InProcessRunner(load_course("neighborhood"), load_airframe("camquad"), SimConfig(seed=1),
                        params=params)
    seq = RaceSequencer(r.autopilot)
    log = []
    try:
        while r.time_s < 30.0:
            r.step()
            seq.update(r.sim.time_us)
            nav = r.autopilot.racers.active
            if isinstance(nav, DqnRacer) and nav._net is not None \
                    and not isinstance(nav._net, Scripted):
                nav._net = Scripted(plan)
            if isinstance(nav, DqnRacer) and nav.actions_taken:
                log.append((r.time_s, *nav._v_sp, *r.sim.state.velocity_ned_mps[:2]))
                if nav.actions_taken > len(plan):
                    break
    finally:
        r.close()
    a = np.array(log)
    tau = config_for_airframe().tau_s
    v, err = np.zeros(2), []
    for i in range(1, len(a)):
        v = v + (a[i, 1:3] - v) * (1.0 - math.exp(-(a[i, 0] - a[i - 1, 0]) / tau))
        err.append(v - a[i, 3:5])
    assert a[:, 2].max() == pytest.approx(2.5)  # the plan reached 2.5 m/s east
    assert float(np.sqrt(np.mean(np.square(err)))) < 0.15  # m/s


def test_fence_velocity_limit_caps_the_speed_towards_each_edge():
    from autopilot.commander.geofence import fence_velocity_limit
    from missions.course import Fence
    box = Fence(((-10.0, -10.0), (-10.0, 10.0), (10.0, 10.0), (10.0, -10.0)), 0.0, 6.0)
    # 3 m/s east, 4 m from the east edge, margin 1 m, 1.5 m/s^2: sqrt(2 * 1.5 * 3) = 3.0 m/s
    assert fence_velocity_limit(0.0, 6.0, [1.0, 3.0], box, 1.0, 1.5) == pytest.approx([1.0, 3.0])
    # 2 m from it: the eastward part is cut to sqrt(3) m/s, the northward part kept
    assert fence_velocity_limit(0.0, 8.0, [1.0, 3.0], box, 1.0, 1.5) == pytest.approx(
        [1.0, 3.0 ** 0.5])
    # within the margin: nothing towards the edge, away from it is free
    assert fence_velocity_limit(0.0, 9.5, [0.0, 2.0], box, 1.0, 1.5) == pytest.approx([0.0, 0.0])
    assert fence_velocity_limit(0.0, 9.5, [0.0, -2.0], box, 1.0, 1.5) == pytest.approx(
        [0.0, -2.0])
    # a corner caps both axes
    assert fence_velocity_limit(9.5, 9.5, [2.0, 2.0], box, 1.0, 1.5) == pytest.approx([0.0, 0.0])
    # outside (east of the box): only the motion further out is removed
    assert fence_velocity_limit(0.0, 11.0, [1.0, 2.0], box, 1.0, 1.5) == pytest.approx([1.0, 0.0])
    assert fence_velocity_limit(0.0, 11.0, [1.0, -2.0], box, 1.0, 1.5) == pytest.approx(
        [1.0, -2.0])
    # margin 0: no cap; no fence: no cap
    assert fence_velocity_limit(0.0, 9.5, [0.0, 2.0], box, 0.0, 1.5) == pytest.approx([0.0, 2.0])
    assert fence_velocity_limit(0.0, 9.5, [0.0, 2.0], None, 1.0, 1.5) == pytest.approx([0.0, 2.0])


@pytest.fixture()
def east_policy(tmp_path, monkeypatch):
    """Always action 2: +0.5 m/s east, into the fence."""
    return constant_policy(tmp_path, monkeypatch, 2, 0)


def test_a_policy_flying_at_the_fence_stops_inside_it(east_policy):
    """The real autopilot and SITL: a policy that only ever asks for more speed east flies
    the south street to the east fence (32 m) and stops short of it, with no breach."""
    course = load_course("neighborhood")
    params = ParamStore(airframe_params("camquad"))
    params.set(NAV_RACER, DQN_RACER_ID)
    params.set(NAV_DQN_SCEN, 0)
    r = InProcessRunner(course, load_airframe("camquad"), SimConfig(seed=3), params=params)
    seq = RaceSequencer(r.autopilot)
    east_max = max(e for _, e in course.fence.polygon_ne_m)
    fastest = 0.0
    try:
        while r.time_s < 32.0:
            r.step()
            seq.update(r.sim.time_us)
            fastest = max(fastest, float(r.sim.state.velocity_ned_mps[1]))
            assert r.autopilot.status.failsafe_mode is None, r.autopilot.status.failsafe_cause
    finally:
        r.close()
    res = r.sim.referee.result()
    east = float(r.sim.state.position_ned_m[1])
    assert res.fence_exits == 0 and not res.collisions
    assert fastest > 2.0  # it did fly at the fence at speed
    assert east_max - 1.6 < east < east_max - 0.3, east  # stopped about NAV_DQN_GF_M short
    assert abs(float(r.sim.state.velocity_ned_mps[1])) < 0.2


def test_goal_is_finished_at_the_goal_not_at_the_radius_edge():
    """Inside the goal's radius the policy stops deciding and the navigator holds at the
    goal itself; the mission is reported finished (the sequence then lands) only once the
    estimate is within GOAL_SETTLE_M of it, or after GOAL_SETTLE_S of holding."""
    from autopilot.mission import race_mission_from_course
    from autopilot.navigator.base import NavContext
    from autopilot.navigator.dqn_racer import GOAL_SETTLE_M, GOAL_SETTLE_S
    from autopilot.messages import EstimatorHealth, VehicleEstimate
    health = EstimatorHealth(True, True, 0.0, 0.0, 0.0, 0.0, 0, 0, 0)

    def estimate(t_us, pos):
        z = np.zeros(3)
        return VehicleEstimate(t_us, np.array(pos, float), z, np.array([1.0, 0, 0, 0]), z, z,
                               z, np.full(3, 0.3), np.full(3, 0.1), health)
    mission = race_mission_from_course(load_course("neighborhood"))
    ctx = NavContext(mission, np.zeros(3), ParamStore(airframe_params("camquad")),
                     fence=mission.fence)
    nav = DqnRacer()
    nav._net, nav._cfg = Scripted([4]), config_for_airframe("camquad")  # no weights file
    goal = mission.race.goal_ned_m
    edge = goal - np.array([1.9, 0.0, 0.0])  # inside the 2 m radius, at its edge
    sp = nav.update(1_000_000, estimate(1_000_000, edge), ctx)
    assert sp.trajectory.position_ned_m.tolist() == goal.tolist()  # flies on to the goal
    assert not nav.progress().finished
    near = goal - np.array([GOAL_SETTLE_M - 0.05, 0.0, 0.0])
    nav.update(2_000_000, estimate(2_000_000, near), ctx)
    assert nav.progress().finished
    # a vehicle that cannot close in is released after GOAL_SETTLE_S
    nav2 = DqnRacer()
    nav2._net, nav2._cfg = Scripted([4]), config_for_airframe("camquad")
    nav2.update(0, estimate(0, edge), ctx)
    nav2.update(int((GOAL_SETTLE_S - 0.1) * 1e6), estimate(1, edge), ctx)
    assert not nav2.progress().finished
    nav2.update(int(GOAL_SETTLE_S * 1e6), estimate(2, edge), ctx)
    assert nav2.progress().finished
