"""Invariants of the batched racing environment (policy/env): dynamics at rest and in hover,
the race clock, gate passage and collisions judged as the referee judges the same
trajectories, observations built by the navigator's function, actions, resets, the
Gymnasium wrapper."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from missions.course import load_course
from missions.frames import quat_to_rotmat
from policy.env.dynamics import QuadBatch, second_order_coeffs
from policy.env.observation import build_observation, race_gates
from policy.env.params import Randomization, load_params
from policy.env.racing import EnvConfig, InitSpec, RacingEnv
from policy.env.spec import ActionSpec, ObsSpec, action_to_rates_setpoint
from sitl.referee import Referee
from sitl.world import World

PARAMS = load_params("racer5")
EXACT = Randomization.none()


def make_env(course="circle8", n=8, seed=0, **init):
    """No randomization; starts at rest unless ``init`` says otherwise."""
    kw = {"airborne": 0.0, "init_speed_mps": 0.0, "init_tilt_deg": 0.0, **init}
    cfg = EnvConfig(init=InitSpec(**kw), randomization=EXACT)
    return RacingEnv(load_course(course), PARAMS, cfg, num_envs=n, seed=seed)


def test_zero_action_hovers_in_place():
    env = make_env(fixed=0.0)
    env.reset()
    p0 = env.quad.pos.copy()
    for _ in range(50):  # 1 s
        _, _, term, trunc, _ = env.step(np.zeros((env.n, 4), np.float32))
        assert not (term | trunc).any()
    assert np.abs(env.quad.pos - p0).max() < 0.05
    assert np.abs(env.quad.vel).max() < 0.1


def test_ground_start_rests_then_lifts_off_and_starts_the_clock():
    env = make_env(fixed=1.0, n=4)
    env.reset()
    assert env.quad.on_ground.all() and np.isnan(env.race_start).all()
    idle = np.tile([-1.0, 0.5, -0.5, 0.3], (4, 1)).astype(np.float32)  # no thrust, any rates
    for _ in range(25):
        _, _, term, _, _ = env.step(idle)
        assert not term.any()
    assert env.quad.on_ground.all() and np.abs(env.quad.pos[2]).max() == 0.0
    assert np.abs(env.quad.quat[1:3]).max() < 1e-6  # held level on its feet
    climb = np.tile([0.5, 0.0, 0.0, 0.0], (4, 1)).astype(np.float32)
    t_before = float(env.t[0])
    _, _, term, _, _ = env.step(climb)
    for _ in range(10):
        _, _, term, _, _ = env.step(climb)
        assert not term.any()
    assert (env.quad.pos[2] < -0.1).all()
    assert np.all((env.race_start > t_before) & (env.race_start < t_before + 0.06))


def test_hard_landing_is_a_collision():
    env = make_env(fixed=0.0, n=2)
    env.reset()
    env.quad.set_state(np.arange(2), np.array([[0.0, 3.0], [0.0, 0.0], [-0.3, -0.3]]),
                       np.array([[0.0, 0.0], [0.0, 0.0], [3.0, 0.5]]), np.tile([[1.0], [0], [0], [0]], 2),
                       thrust=np.full(2, np.sqrt(PARAMS.hover_thrust_norm)))
    env._gc = None
    ended = {}
    for _ in range(50):
        # drone 0 cuts its motors, drone 1 holds hover thrust and sinks at 0.5 m/s
        _, r, term, _, info = env.step(np.array([[-1.0, 0, 0, 0], [0, 0, 0, 0]], np.float32))
        for j in np.flatnonzero(term):
            ended[int(j)] = (bool(info["episodes"]["crashed"][list(info["episodes"]["index"])
                                                        .index(j)]), float(r[j]))
    assert ended.get(0, (False, 0.0))[0] and ended[0][1] < -19  # 3 m/s down: a crash
    assert 1 not in ended and -env.quad.pos[2, 1] < 0.05  # 0.5 m/s onto the ground: landed


def fly_through(env, offsets_right_m, speed_mps=6.0, offsets_down_m=None):
    """Put drone i 1 m before gate 0 at ``offsets_right_m[i]`` to the right of its centre
    (and ``offsets_down_m[i]`` below it), flying along the gate normal; step 0.5 s at hover
    thrust. Returns (rewards, infos)."""
    g = env.course.gates[0]
    yaw = np.radians(g.yaw_deg)
    n = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    right = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    k = len(offsets_right_m)
    down = np.zeros(k) if offsets_down_m is None else np.asarray(offsets_down_m)
    pos = np.stack([np.array(g.center_ned_m) - n + right * o + np.array([0, 0, d])
                    for o, d in zip(offsets_right_m, down)], 1)
    quat = np.tile([[np.cos(yaw / 2)], [0.0], [0.0], [np.sin(yaw / 2)]], k)
    env.quad.set_state(np.arange(k), pos, np.tile((n * speed_mps)[:, None], k), quat,
                       thrust=np.full(k, np.sqrt(PARAMS.hover_thrust_norm)))
    env.progress[:k] = 0
    env.race_start[:k] = 0.0
    env._gc = None
    total, infos = np.zeros(k), []
    for _ in range(25):
        _, r, _, _, info = env.step(np.zeros((k, 4), np.float32))
        total += r
        infos.append(info)
    return total, infos


def test_a_clean_pass_advances_progress_and_a_bar_ends_the_episode():
    env = make_env(fixed=0.0, n=3)
    env.reset()
    total, infos = fly_through(env, [0.0, 0.65, 3.0])  # centre, onto the right bar, beside
    ended = {int(i): info["episodes"] for info in infos if info["episodes"] is not None
             for i in info["episodes"]["index"]}
    assert 0 not in ended and env.progress[0] == 1
    assert ended[1]["crashed"][0] and total[1] < -15
    assert 2 not in ended and env.progress[2] == 0  # beside the gate: nothing happens


def test_flying_under_the_next_gate_is_a_miss_that_ends_the_episode():
    env = make_env(fixed=0.0, n=3)
    env.reset()
    # under the bottom bar (outer edge 0.85 m below the centre), far above, far beside
    total, infos = fly_through(env, [0.0, 0.0, 6.0], offsets_down_m=[1.2, -3.5, 0.0])
    ended = {int(i): {k: v[m] for k, v in info["episodes"].items()}
             for info in infos if info["episodes"] is not None
             for m, i in enumerate(info["episodes"]["index"])}
    assert ended[0]["missed"] and not ended[0]["crashed"] and total[0] < -15
    assert 1 not in ended and 2 not in ended  # beyond miss_margin_m of the frame: flying on
    cfg = replace(env.cfg, end_on_miss=False)
    env = RacingEnv(env.course, PARAMS, cfg, num_envs=1, seed=0)
    env.reset()
    total, infos = fly_through(env, [0.0], offsets_down_m=[1.2])
    assert all(info["episodes"] is None for info in infos) and env.progress[0] == 0


# ---------------------------------------------------------------- the referee agrees
def steer(env):
    """A crude scripted pilot on ground truth: aim 1 m past the next gate's centre at
    5 m/s, tilt the thrust towards it with rate commands. Passes gates and clips some."""
    q = env.quad
    k = np.minimum(env.progress, env.k_total - 1)
    right = np.stack([-env.normals[k, 1], env.normals[k, 0], np.zeros(env.n)])
    offset = np.linspace(-0.9, 0.9, env.n)  # some drones aim at the bars
    aim = env.centers[k].T + env.normals[k].T * 1.0 + right * offset
    d = aim - q.pos
    v_des = 5.0 * d / np.maximum(np.linalg.norm(d, axis=0), 1e-6)
    a_des = 3.0 * (v_des - q.vel)
    f = a_des - np.array([[0.0], [0.0], [PARAMS.gravity_mps2]])
    z_des = -f / np.linalg.norm(f, axis=0)
    out = np.zeros((env.n, 4), np.float32)
    for i in range(env.n):
        r = quat_to_rotmat(q.quat[:, i].astype(float))
        err_body = r.T @ np.cross(r[:, 2], z_des[:, i])
        rates = np.clip(6.0 * err_body / 8.0, -1, 1)
        thr = np.linalg.norm(f[:, i]) / PARAMS.thrust_lin_mps2
        out[i] = [2 * thr ** (1 / env.cfg.action.thrust_exponent) - 1, rates[0], rates[1], 0.0]
    return out


def test_the_referee_judges_env_trajectories_the_same_way():
    course = load_course("circle8")
    env = make_env("circle8", n=16, seed=4, fixed=0.0, segment_jitter_m=0.8)
    env.reset()
    track = [[(env.quad.pos[:, i].copy(), env.quad.vel[:, i].copy())] for i in range(env.n)]
    starts = env.progress.copy()
    episodes = {}
    for _ in range(400):
        _, _, _, _, info = env.step(steer(env))
        ep = info["episodes"]
        final = {} if ep is None else {int(j): m for m, j in enumerate(ep["index"])}
        for i in range(env.n):
            if i in episodes:
                continue
            if i in final:  # the state that ended the episode (reset since)
                m = final[i]
                episodes[i] = {k: ep[k][m] for k in ("gates", "crashed", "out", "finished")}
                track[i].append((ep["pos"][:, m], ep["vel"][:, m]))
            else:
                track[i].append((env.quad.pos[:, i].copy(), env.quad.vel[:, i].copy()))
        if len(episodes) == env.n:
            break
    for i in range(env.n):  # still racing: judge the trajectory so far
        if i not in episodes:
            episodes[i] = {"gates": env.progress[i] - starts[i], "crashed": False,
                           "out": False}
    outcomes = {"passed": 0, "crashed": 0}
    for i, ep in episodes.items():
        ref = Referee(course, World(course), PARAMS.collision_radius_m)
        dt_us = int(round(env.cfg.dt_s * 1e6))
        for k, (p, v) in enumerate(track[i]):
            ref.update(k * dt_us, p.astype(float), v.astype(float), on_ground=False)
        res = ref.result()
        assert res.gates_passed == ep["gates"], (i, starts[i])
        assert (res.collisions > 0) == bool(ep["crashed"]), i
        assert (res.fence_exits > 0) == bool(ep["out"]), i
        outcomes["passed"] += int(ep["gates"])
        outcomes["crashed"] += int(ep["crashed"])
    assert outcomes["passed"] >= 8 and outcomes["crashed"] >= 1  # both kinds were judged


# ---------------------------------------------------------------- observation, action
def test_the_navigator_function_builds_the_env_observation():
    env = make_env("s5", n=6, seed=2, fixed=0.0)
    obs = env.reset()
    rng = np.random.default_rng(1)
    for _ in range(20):
        obs, *_ = env.step(rng.uniform(-0.3, 0.3, size=(6, 4)).astype(np.float32))
    gates = race_gates(env.course)
    q = env.quad
    for i in range(6):
        kw = dict(spec=env.cfg.obs, rates_frd_radps=q.omega[:, i],
                  last_action=env.last_action[:, i])
        from_quat = build_observation(q.pos[:, i], q.vel[:, i], q.quat[:, i], gates,
                                      int(env.progress[i]), **kw)
        from_matrix = build_observation(q.pos[:, i], q.vel[:, i],
                                        quat_to_rotmat(q.quat[:, i].astype(float)), gates,
                                        int(env.progress[i]), **kw)
        np.testing.assert_allclose(from_quat, obs[i], atol=1e-5)
        np.testing.assert_allclose(from_matrix, obs[i], atol=1e-5)
    with pytest.raises(ValueError):
        build_observation(q.pos[:, 0], q.vel[:, 0], q.quat[:, 0], gates, len(gates))


def test_heading_frame_observation_ignores_the_course_orientation():
    from missions.course import Gate
    rng = np.random.default_rng(0)
    gates = [Gate(5.0, 1.0, -2.0, 20.0, 1.5, 1.5, 0.1), Gate(9.0, 6.0, -3.0, 70.0, 1.5, 1.5, 0.1)]
    p, v = np.array([1.0, -0.5, -1.5]), np.array([2.0, 1.0, -0.3])
    quat = np.array([0.9, 0.1, -0.2, 0.3])
    quat /= np.linalg.norm(quat)
    base = build_observation(p, v, quat, gates, 0)
    world = build_observation(p, v, quat, gates, 0, spec=ObsSpec(frame="world"))
    for turn in rng.uniform(-np.pi, np.pi, 3):
        c, s = np.cos(turn), np.sin(turn)
        rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        turned = [Gate(*(rz @ g.center_ned_m), g.yaw_deg + np.degrees(turn), 1.5, 1.5, 0.1)
                  for g in gates]
        obs = build_observation(rz @ p, rz @ v, rz @ quat_to_rotmat(quat), turned, 0)
        np.testing.assert_allclose(obs, base, atol=1e-4)
        assert np.abs(build_observation(rz @ p, rz @ v, rz @ quat_to_rotmat(quat), turned, 0,
                                        spec=ObsSpec(frame="world")) - world).max() > 0.1


def test_action_scaling_is_what_the_docs_say():
    spec = ActionSpec.for_hover(PARAMS.hover_thrust_norm)
    rates, thrust = action_to_rates_setpoint([0.0, 0.5, -1.0, 2.0], spec)
    assert thrust == pytest.approx(PARAMS.hover_thrust_norm, rel=1e-5)
    np.testing.assert_allclose(rates, [4.0, -8.0, 3.0])  # clipped to [-1, 1] first
    assert action_to_rates_setpoint([-1, 0, 0, 0], spec)[1] == 0.0
    assert action_to_rates_setpoint([1, 0, 0, 0], spec)[1] == pytest.approx(1.0)
    rotor = replace(spec, mode="rotor").commands(np.zeros((4, 1), np.float32))
    np.testing.assert_allclose(rotor[:, 0] ** 2, PARAMS.hover_thrust_norm, rtol=1e-5)


# ---------------------------------------------------------------- episodes and resets
def test_time_limit_truncates_with_the_final_observation():
    cfg = EnvConfig(max_episode_s=0.5, init=InitSpec(fixed=0.0), randomization=EXACT)
    env = RacingEnv(load_course("circle8"), PARAMS, cfg, num_envs=3, seed=0)
    env.reset()
    for k in range(25):
        obs, _, term, trunc, info = env.step(np.zeros((3, 4), np.float32))
    assert trunc.all() and not term.any()
    assert info["episodes"]["timeout"].all()
    assert not np.allclose(info["final_obs"], obs)  # obs already begins the next episode
    assert (env.t == 0).all()


def test_initial_state_buffer_restarts_from_stored_gate_passages():
    cfg = EnvConfig(init=InitSpec(fixed=0.0, airborne=0.0, buffer=1.0, buffer_store_prob=1.0),
                    randomization=EXACT)
    env = RacingEnv(load_course("circle8"), PARAMS, cfg, num_envs=2, seed=0)
    env.reset()
    fly_through(env, [0.0, 0.0])
    assert env.buf_count == 2 and set(env.buf["progress"][:2]) == {1}
    env._reset(np.arange(2))
    assert (env.progress == 1).all()
    np.testing.assert_allclose(env.quad.pos, env.buf["pos"][:, :2])


def test_airborne_and_moving_starts():
    env = make_env(n=400, fixed=0.0, airborne=0.5, init_speed_mps=1.5, init_tilt_deg=10.0)
    env.reset()
    q = env.quad
    start = np.array(env.course.start.position_ned_m)
    above = np.linalg.norm(q.pos[:2] - start[:2, None], axis=0) < 0.3
    assert 150 < above.sum() < 250  # half of them hover above the start
    alt = -q.pos[2, above]
    assert alt.min() >= 0.5 and alt.max() <= 3.0 and not q.on_ground.any()
    speed = np.linalg.norm(q.vel, axis=0)
    assert speed.max() <= 1.5 + 1e-5 and speed.mean() > 0.5
    tilt = np.degrees(np.arccos(1 - 2 * (q.quat[1] ** 2 + q.quat[2] ** 2)))
    assert tilt.max() <= 10 * np.sqrt(2) + 0.01 and tilt.mean() > 2
    assert (env.race_start == 0).all() and (env.progress[above] == 0).all()


def test_randomization_changes_the_dynamics_per_episode():
    env = RacingEnv(load_course("circle8"), PARAMS, EnvConfig(), num_envs=64, seed=0)
    env.reset()
    a1 = env.quad.a1
    assert a1.std() > 0 and np.all(np.abs(a1 / PARAMS.thrust_lin_mps2 - 1) <= 0.0601)
    assert np.all(np.linalg.norm(env.quad.dist, axis=0) <= 0.3 + 1e-6)


def test_second_order_step_matches_a_fine_integration():
    wn, zeta, dt = 48.0, 0.8, 0.005
    p00, p01, p10, p11, g0, g1 = second_order_coeffs(wn, zeta, dt)
    x = np.array([0.3, -2.0])
    y = x.copy()
    h = dt / 20000
    for _ in range(20000):  # explicit Euler, tiny steps, u = 1
        y = y + h * np.array([y[1], wn * wn * (1.0 - y[0]) - 2 * zeta * wn * y[1]])
    np.testing.assert_allclose([p00 * x[0] + p01 * x[1] + g0, p10 * x[0] + p11 * x[1] + g1],
                               y, rtol=1e-3, atol=1e-4)


def test_rotor_mode_hover_and_torque_sign():
    b = QuadBatch(2, PARAMS, 0.02, 4, mode="rotor")
    b.set_state(np.arange(2), np.array([[0, 0], [0, 0], [-5.0, -5.0]]), np.zeros((3, 2)),
                np.tile([[1.0], [0], [0], [0]], 2), thrust=np.full(2, np.sqrt(PARAMS.hover_thrust_norm)))
    s = np.sqrt(PARAMS.hover_thrust_norm)
    cmd = np.full((4, 2), s, np.float32)
    cmd[[1, 2], 1] += 0.02  # motors 2 and 3 (left side) faster: roll right
    for _ in range(5):
        b.step(cmd)
    assert abs(b.pos[2, 0] + 5.0) < 0.02 and np.abs(b.omega[:, 0]).max() < 1e-4
    assert b.omega[0, 1] > 0.5 and abs(b.omega[1, 1]) < 1e-3


# ---------------------------------------------------------------- gymnasium
def test_gymnasium_wrapper_passes_the_env_checker():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env
    from policy.env.gym_wrapper import RacingGymEnv
    env = RacingGymEnv("circle8")
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == env.observation_space.shape and info["progress"] >= 0
    done, steps = False, 0
    while not done:
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        done, steps = term or trunc, steps + 1
    assert "episode" in info and env.observation_space.contains(obs)
    made = gym.make("mavrace/Racing-v0", course="s5")
    assert made.reset(seed=0)[0].shape == (made.unwrapped.config.obs.dim,)
