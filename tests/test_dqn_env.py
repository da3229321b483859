"""policy/neighborhood/env.py: seed 003's reward table, the fence distances, the velocity
lag, and the depth image against the SITL's own depth camera."""
import math

import numpy as np
import pytest

from missions.course import load_course
from policy.neighborhood.env import (CRASH, FENCE, GOAL, INNOCENT, REWARDS, EnvConfig,
                                     NeighborhoodEnv,
                                     apply_actions, build_scalars, config_for_airframe,
                                     depth_observation, encode_depth, fence_distances, fence_limits,
                                     tilt_quaternion)
from policy.neighborhood.depth import min_rows


@pytest.fixture(scope="module")
def cfg():
    return config_for_airframe("camquad", start_jitter_m=0.0, tau_jitter=0.0)


def make_env(cfg, drones=0, n=1):
    env = NeighborhoodEnv(load_course("neighborhood").with_drones(drones), n, cfg)
    env.reset(seed=0)
    return env


def place(env, p_ne, v_sp=(0.0, 0.0), i=0):
    env.p[i] = [p_ne[0], p_ne[1], env.alt_down]
    env.v[i] = env.v_sp[i] = v_sp
    env.accel[i] = 0.0


def test_reward_table_matches_seed_003(cfg):
    assert REWARDS == {GOAL: 100.0, CRASH: -100.0, FENCE: -100.0, INNOCENT: -10.0}
    env = make_env(cfg)
    # goal: 2.2 m south of the goal at 1 m/s north, the goal radius is 2 m
    place(env, (47.8, 0.0), (1.0, 0.0))
    _, r, term, trunc, info = env.step([4])
    assert term[0] and not trunc[0] and r[0] == 100.0 and info["episodes"][0]["outcome"] == GOAL
    # obstacle: flying north into house-c1's south wall (north 5.5) from 0.5 m away
    place(env, (4.7, 0.0), (2.0, 0.0))
    _, r, term, _, info = env.step([4])
    assert term[0] and r[0] == -100.0 and info["episodes"][0]["outcome"] == CRASH
    # fence: the fence's south limit is north -12
    place(env, (-11.5, -20.0), (-2.0, 0.0))
    _, r, term, _, info = env.step([4])
    assert term[0] and r[0] == -100.0 and info["episodes"][0]["outcome"] == FENCE


@pytest.mark.parametrize("shaping", ["euclid", "path"])
def test_otherwise_reward_is_minus_one_plus_distance_gain(cfg, shaping):
    from dataclasses import replace
    env = make_env(replace(cfg, shaping=shaping))
    place(env, (-2.0, 10.0), (1.0, 0.0))  # the open south-east corner, flying north
    p0 = env.p[0].copy()
    _, r, term, trunc, _ = env.step([0])
    p1 = env.p[0]
    if shaping == "euclid":  # seed 003's straight-line distance
        d0, d1 = (float(np.linalg.norm(env.goal - p)) for p in (p0, p1))
    else:
        d0, d1 = env.goal_distance(p0), env.goal_distance(p1)
    assert not term[0] and not trunc[0]
    assert r[0] == pytest.approx(-1.0 + (d0 - d1), abs=1e-5) and d1 < d0


def test_path_distance_goes_round_the_houses(cfg):
    env = make_env(cfg)
    d = env.goal_distance
    straight = float(np.linalg.norm(env.goal - env.start))
    assert d(env.start) > straight + 3.0  # the central block is in the way
    # along the east street every step north gets closer, by about the step
    east = [d(np.array([n, 11.0, -3.0])) for n in (5.0, 15.0, 25.0, 35.0)]
    assert np.all(np.diff(east) < -9.0) and np.all(np.diff(east) > -10.5)
    assert d(env.goal) < 0.5


def test_random_drone_collisions_seen_and_innocent(cfg):
    env = make_env(cfg, drones=1)
    drones = env.worlds[0].drones
    drones.spec = drones.spec.__class__(**{**drones.spec.__dict__, "speed_mps": 0.0})
    # a drone 0.8 m ahead of the learner flying north at 2 m/s: in view, its fault -100
    place(env, (20.0, 11.0), (2.0, 0.0))
    drones.positions_ned_m[0] = [20.8, 11.0, env.alt_down]
    drones.targets[0] = drones.positions_ned_m[0]
    _, r, term, _, info = env.step([4])
    assert term[0] and r[0] == -100.0 and info["episodes"][0]["outcome"] == CRASH
    # the same drone 0.8 m behind the learner flying south: out of view, "innocent" -10
    drones = env.worlds[0].drones
    drones.spec = drones.spec.__class__(**{**drones.spec.__dict__, "speed_mps": 0.0})
    place(env, (20.0, 11.0), (-2.0, 0.0))
    drones.positions_ned_m[0] = [19.2, 11.0, env.alt_down]
    drones.targets[0] = drones.positions_ned_m[0]
    _, r, term, _, info = env.step([4])
    assert term[0] and r[0] == -10.0 and info["episodes"][0]["outcome"] == INNOCENT


def test_fence_distances_and_scalars(cfg):
    course = load_course("neighborhood")
    lim = fence_limits(course)
    assert lim.tolist() == [-12.0, 62.0, -32.0, 32.0]
    d = fence_distances(np.array([[0.0, 0.0], [60.0, -30.5]]), lim)
    assert d.tolist() == [[12.0, 62.0, 32.0, 32.0], [72.0, 2.0, 1.5, 62.5]]
    assert fence_distances(np.array([-13.0, 0.0]), lim)[0] == -1.0  # outside: negative
    s = build_scalars(np.array([0.0, 0.0, -3.0]), np.array([1.5, -3.0]),
                      np.array([50.0, 50.0, -3.0]), 0.0, lim, 50.0, 3.0)
    assert s[:2].tolist() == [0.5, -1.0]
    assert s[2] == pytest.approx(math.sqrt(2.0))
    assert s[3] == pytest.approx(0.25)  # the goal 45 deg right of the heading
    assert s[4] == pytest.approx(0.0)
    assert s[5:].tolist() == pytest.approx([12 / 74, 62 / 74, 32 / 74, 32 / 74])


def test_actions_change_the_setpoint_by_half_a_metre_per_second(cfg):
    v = apply_actions(np.zeros((5, 2)), [0, 1, 2, 3, 4], cfg)
    assert v.tolist() == [[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5], [0.0, -0.5], [0.0, 0.0]]
    assert apply_actions(np.array([[3.0, 0.0]]), [0], cfg)[0, 0] == cfg.v_max_mps


def test_velocity_follows_a_first_order_lag(cfg):
    env = make_env(cfg)
    place(env, (-2.0, 10.0))
    env.v_sp[0] = [0.0, 0.0]
    env.step([0])  # setpoint 0.5 m/s north for dt
    expected = 0.5 * (1.0 - math.exp(-cfg.dt_s / cfg.tau_s))
    assert env.v[0, 0] == pytest.approx(expected, rel=1e-9)
    # the autopilot's velocity loop: P gain 3 /s -> tau 1/3 s
    assert cfg.tau_s == pytest.approx(1.0 / 3.0)


@pytest.mark.parametrize("pooling", ["sample", "rowmin", "min"])
def test_env_depth_matches_the_sitl_depth_camera(cfg, pooling):
    """The environment's 20x100 image equals the SITL camera's depth frame reduced the same
    way (one pixel per block, the nearest of three rows per block, or the block minimum), for
    the same pose: the simulator's own
    frame at its start, and a tilted pose among drones."""
    from dataclasses import replace

    from sitl.airframe import load_airframe
    from sitl.camera import DepthRenderer
    from sitl.sim import SimConfig, Simulation
    from sitl.world import World
    cfg = replace(cfg, pooling=pooling)
    course = load_course("neighborhood").with_drones(2)
    sim = Simulation(course, load_airframe("camquad"), SimConfig(seed=4))
    assert sim.camera_model("depth") == cfg.camera()
    frame = sim.render("depth")
    env = make_env(cfg, drones=2)
    env.worlds[0].drones.positions_ned_m[:] = sim.world.drones.positions_ned_m
    img = env.renderers[0].render(sim.state.position_ned_m, sim.state.quat_wxyz)
    if pooling == "min":
        got = depth_observation(img, cfg)
    else:  # the sampled rays: one row, or pool_rows rows, per block
        got = encode_depth(min_rows(img, 1 if pooling == "sample" else cfg.pool_rows),
                           cfg.camera_range_m)
    assert np.array_equal(got, depth_observation(frame.data, cfg))
    # mid-street, accelerating (tilted), with both drones placed in view
    world = World(course, seed=9)
    world.drones.positions_ned_m[:] = [[12.0, 10.5, -3.0], [14.0, 12.0, -3.2]]
    env.worlds[0].drones.positions_ned_m[:] = world.drones.positions_ned_m
    place(env, (4.0, 11.0), (2.0, 0.0))
    env.accel[0] = [1.5, -0.8]
    obs = env._observe([0])["depth"][0]
    sitl = DepthRenderer(world, sim.camera_model("depth")).render(
        env.p[0], tilt_quaternion(np.array([1.5, -0.8]), 0.0))
    assert np.array_equal(obs, depth_observation(sitl, cfg))
    assert obs.min() < 60  # the drones (about 8 m away) are in the image
    assert obs.shape == (1, 20, 100)


def test_sampled_image_is_close_to_the_block_minimum(cfg):
    """One pixel per block reads at least the block's nearest depth, and on most blocks the
    same (walls are flat): the sampled image loses little against min-pooling."""
    from dataclasses import replace
    env = make_env(cfg, drones=2)
    place(env, (2.0, 10.0))
    full = NeighborhoodEnv(env.course, 1, replace(cfg, pooling="min"))
    full.reset(0)
    full.p[0], full.worlds[0].drones.positions_ned_m[:] = env.p[0], \
        env.worlds[0].drones.positions_ned_m
    a = env._observe([0])["depth"][0].astype(int)
    b = full._observe([0])["depth"][0].astype(int)
    assert (a >= b).all() and np.mean(a - b <= 2) > 0.6  # ground rows differ most


def test_rowmin_keeps_a_distant_drone_that_one_pixel_per_block_loses(cfg):
    """A random drone 14 m ahead at the flight altitude (0.6 m across: about 5 px of the
    256 x 144 frame) falls between two of the 20 sampled rows; three rows per block see it,
    as the block minimum of the full frame does. Their middle row is the sampled one, so
    the image lies between the two others everywhere."""
    from dataclasses import replace
    env = {pool: make_env(replace(cfg, pooling=pool), drones=1)
           for pool in ("sample", "rowmin", "min")}
    img = {}
    for pool, e in env.items():
        place(e, (-8.0, 11.0))  # the east street, looking north along it
        e.worlds[0].drones.positions_ned_m[:] = [[6.0, 11.0, e.alt_down]]
        img[pool] = e._observe([0])["depth"][0, 0].astype(int)
    near = 14.0 / cfg.camera_range_m * 255  # the drone's depth
    centre = (slice(6, 12), slice(44, 56))  # round the image centre, above the ground's rows
    assert (img["sample"][centre] == 255).all()  # lost between the sampled rows: open sky
    assert abs(img["rowmin"][centre].min() - near) < 10
    assert abs(int(img["rowmin"][centre].min()) - int(img["min"][centre].min())) <= 2
    assert (img["rowmin"] >= img["min"]).all() and (img["rowmin"] <= img["sample"]).all()


def test_min_rows_takes_the_nearest_row_of_each_block():
    d = np.arange(24, dtype=float).reshape(6, 4)[::-1]  # 6 rows, decreasing downwards
    assert np.array_equal(min_rows(d, 3), d[[2, 5]])
    assert np.array_equal(min_rows(d, 1), d)


def test_tilt_quaternion_pitches_forward_to_accelerate_north():
    from missions.frames import quat_to_euler
    roll, pitch, yaw = quat_to_euler(tilt_quaternion(np.array([2.0, 0.0]), 0.0))
    assert pitch == pytest.approx(-math.atan(2.0 / 9.80665)) and abs(roll) < 1e-9
    roll, pitch, yaw = quat_to_euler(tilt_quaternion(np.array([0.0, 2.0]), 0.0))
    assert roll == pytest.approx(math.atan(2.0 / 9.80665)) and abs(pitch) < 1e-9


@pytest.mark.parametrize("kw, field", [({"pooling": "max"}, "pooling"),
                                       ({"pool_rows": 0}, "pool_rows")])
def test_env_config_refuses_a_bad_depth_pooling(kw, field):
    with pytest.raises(ValueError, match=field):
        EnvConfig(**kw)
