"""The track11 environment judges as the SITL's referee does (sitl/referee.py)."""
import math

import numpy as np
import pytest

from missions.course import load_course
from policy.track11.env import ACTION_SETS, EnvConfig, EnvError, Track11Env
from sitl.referee import ground_impact, segment_crosses_gate, sphere_hits
from sitl.world import World
from tests.referee_cases import REFEREE_CASES


class RecordingEnv(Track11Env):
    """Keeps every physics step's segment (start, end position, velocity at the end)."""

    def _physics_step(self, cmd, h):
        p0 = self.pos.copy()
        super()._physics_step(cmd, h)
        self.segments.append((p0, self.pos.copy(), self.vel.copy()))


@pytest.mark.parametrize("track", ["track11-train", "track11-test"])
def test_crossings_and_hits_agree_with_the_referee(track):
    course = load_course(track)
    world = World(course)
    env = RecordingEnv(course, EnvConfig(), 16, seed=5, mode="test")
    env.reset(start_gates=np.arange(16) % len(course.gates))
    rng = np.random.default_rng(0)
    seen = {"crossed": 0, "hit": 0}
    for _ in range(60):
        if not env.alive.any():
            break
        live, target = env.alive.copy(), env.target.copy()
        env.segments = []
        _, _, _, _, info = env.step(rng.choice([0, 0, 0, 1, 2, 3, 4, 5, 6], 16))
        for i in np.flatnonzero(live):
            verdicts = []
            hit = False
            for p0, p1, v in env.segments:
                gate = course.gates[target[i]]
                verdicts.append(segment_crosses_gate(p0[i], p1[i], gate, env.radius_m))
                crossings = [segment_crosses_gate(p0[i], p1[i], g, env.radius_m)
                             for g in course.gates]
                hit |= bool(sphere_hits(world, p1[i], env.radius_m)) or "frame" in crossings \
                    or ground_impact(p1[i], v[i], env.radius_m) \
                    or not course.fence.contains(p1[i][0], p1[i][1], -p1[i][2])
                if hit or verdicts[-1] == "pass":  # the decision's first event decides
                    break
            crossed = not hit and verdicts[-1] == "pass"
            assert info["hit"][i] == hit
            assert info["crossed"][i] == crossed
            seen["crossed"] += crossed
            seen["hit"] += hit
    assert seen["crossed"] > 0 and seen["hit"] > 0  # both verdicts were exercised


def test_shared_referee_cases_through_the_environment():
    """A drone flown along each shared referee case's step sees the case's verdict."""
    from missions.course import Course
    base = load_course("track11-train")
    for case in REFEREE_CASES:
        if case.verdict not in ("pass", "frame") or "exactly" in case.name \
                or "on the plane" in case.name:  # boundary cases need the exact end point
            continue
        other = base.gates[0].__class__(north_m=90.0, east_m=0.0, down_m=-2.0, yaw_deg=0.0,
                                        width_m=1.5, height_m=1.5, thickness_m=0.1)
        course = Course(**{**base.__dict__, "gates": (other, case.gate), "fence": None})
        env = Track11Env(course, EnvConfig(), 1, mode="test")
        env.reset(start_gates=np.array([0]))
        env.radius_m = case.radius_m
        env.pos[0], env.target[0] = case.p0_ned_m, 1
        step = np.subtract(case.p1_ned_m, case.p0_ned_m)
        env.vel[0] = step  # already at the setpoint: the step is p0 -> p1
        env.cfg = EnvConfig(substeps=1, tau_xy_s=1e-6, tau_z_s=1e-6, decision_s=1.0,
                            forward_mps=float(np.linalg.norm(step)))
        env.actions = env.cfg.action_table()
        env.yaw[0] = np.arctan2(step[1], step[0])
        _, _, _, _, info = env.step(np.array([0]))
        assert info["crossed"][0] == (case.verdict == "pass"), case.name
        assert info["hit"][0] == (case.verdict == "frame"), case.name


def test_actions_are_velocity_setpoints_followed_with_the_autopilot_lag():
    env = Track11Env(load_course("track11-train"), EnvConfig(), 1)
    env.reset(start_gates=np.array([0]))
    env.step(np.array([0]))  # forward, 0.25 s
    cfg = env.cfg
    want = cfg.forward_mps * (1 - np.exp(-cfg.decision_s / cfg.tau_xy_s))
    heading = np.array([np.cos(env.yaw[0]), np.sin(env.yaw[0])])
    assert env.vel[0, :2] @ heading == pytest.approx(want, rel=1e-6)
    assert set(ACTION_SETS) == {"forward", "commands"}
    assert all(len(names) == 9 == len(units) for names, units in ACTION_SETS.values())
    with pytest.raises(EnvError):
        env.step(np.array([9]))
    with pytest.raises(EnvError):
        EnvConfig(action_set="joystick")


def test_mirrored_course_turns_the_other_way_and_multi_env_keeps_the_api():
    from policy.track11.augment import MultiCourseEnv, mirrored
    course = load_course("track11-train")
    m = mirrored(course, height_jitter_m=0.5, seed=1)
    for g, h in zip(course.gates, m.gates):
        assert (h.north_m, h.east_m, h.yaw_deg) == (g.north_m, -g.east_m, -g.yaw_deg)
        assert abs(h.down_m - g.down_m) <= 0.5
    assert m.fence.contains(0.0, -50.0, 5.0) and not m.fence.contains(0.0, 50.0, 5.0)
    env = MultiCourseEnv([course, m], EnvConfig(), 5, seed=2)
    obs = env.reset(seed=2)
    assert env.num_envs == 5 and obs.shape == (5, 1, 24, 32)
    obs, r, term, trunc, info = env.step(np.zeros(5, int))
    assert obs.shape == (5, 1, 24, 32) and r.shape == term.shape == info["hit"].shape == (5,)
    assert info["final_obs"].shape == obs.shape


def test_jittered_course_env_swaps_the_course_and_truncates_the_drones_in_flight():
    from policy.track11.augment import (JITTER_POS_M, JITTER_YAW_DEG, JitteredCourseEnv,
                                        jittered)
    course = load_course("track11-train")
    j = jittered(course, seed=7, height_m=0.5)
    assert j == jittered(course, seed=7, height_m=0.5) and j != jittered(course, seed=8)
    moved = 0.0
    for g, h in zip(course.gates, j.gates, strict=True):
        assert abs(h.north_m - g.north_m) <= JITTER_POS_M
        assert abs(h.east_m - g.east_m) <= JITTER_POS_M
        assert abs(h.yaw_deg - g.yaw_deg) <= JITTER_YAW_DEG
        assert abs(h.down_m - g.down_m) <= 0.5
        moved += abs(h.north_m - g.north_m)
    assert moved > 1.0  # the gates did move
    env = JitteredCourseEnv(course, EnvConfig(), 3, seed=4, every=5, start_steps=0,
                            ramp_steps=30)
    env.reset(seed=4)
    first = env.env
    for k in range(1, 11):
        obs, r, term, trunc, info = env.step(np.zeros(3, int))  # straight on
        if k % 5:
            assert env.env is first and env.swaps == (k - 1) // 5
            assert not (trunc & ~info["timed_out"]).any()
        else:  # every drone still flying ends as a time limit, re-spawned on the new course
            assert env.swaps == k // 5 and env.env is not first
            assert env.env.env_steps == 3 * k  # the count goes on across swaps
            assert (trunc | term).all()
            assert info["final_obs"].shape == obs.shape == (3, 1, 24, 32)
            first = env.env
    assert env.scale() == 1.0
    names = {env.env.course.name}
    for _ in range(40):
        env.step(np.zeros(3, int))
        names.add(env.env.course.name)
    assert len(names) >= 3 and all(n.startswith("track11-train") for n in names)
    late = JitteredCourseEnv(course, EnvConfig(), 3, seed=4, every=5, start_steps=60,
                             ramp_steps=30)
    late.reset(seed=4)
    for _ in range(20):  # 60 environment steps: the course alone, the curriculum not started
        late.step(np.zeros(3, int))
        assert late.env.course is course and late.scale() == 0.0
    for _ in range(5):
        late.step(np.zeros(3, int))
    assert 0.0 < late.scale() < 1.0


def test_spawn_yaw_turns_training_starts_only():
    course = load_course("track11-train")
    facing = Track11Env(course, EnvConfig(), 200, seed=3)
    facing.reset(start_gates=np.arange(200) % 11)
    cfg = EnvConfig(spawn_yaw_deg=90.0, spawn_yaw_start_steps=400, spawn_yaw_ramp_steps=0)
    turned = Track11Env(course, cfg, 200, seed=3)
    turned.reset(start_gates=np.arange(200) % 11)
    assert np.array_equal(turned.yaw, facing.yaw)  # the curriculum has not started
    turned.step(np.zeros(200, int))
    turned.step(np.zeros(200, int))  # 400 environment steps
    assert turned.spawn_yaw_now() == 90.0
    turned.reset(start_gates=np.arange(200) % 11)
    off = np.degrees((turned.yaw - facing.yaw + np.pi) % (2 * np.pi) - np.pi)
    assert np.abs(off).max() <= 90.0 and np.abs(off).max() > 80.0
    assert (np.abs(off) > 45.0).mean() > 0.3  # the next gate often starts out of view
    test = Track11Env(course, EnvConfig(spawn_yaw_deg=90.0), 11, mode="test")
    ref = Track11Env(course, EnvConfig(), 11, mode="test")
    test.reset(start_gates=np.arange(11))
    ref.reset(start_gates=np.arange(11))
    assert np.array_equal(test.yaw, ref.yaw)  # the paper's test protocol is untouched
    with pytest.raises(EnvError, match="spawn_yaw_deg"):
        EnvConfig(spawn_yaw_deg=200.0)


def _from_next_gate(env, moved):
    """Drones ``moved`` relative to their next gate's centre: the offset, its component
    along the flight direction (negative in front of the gate) and to the gate's right."""
    g, nxt = env.geom, env.target[moved]
    rel = env.pos[moved] - g.center[nxt]
    return (rel, np.einsum("ij,ij->i", rel, g.normal[nxt]),
            np.einsum("ij,ij->i", rel, g.right[nxt]))


def test_approach_starts_lie_in_front_of_the_next_gate_facing_it():
    """With spawn_approach_deg the share of training starts asked for lies in front of the
    next gate (behind its plane, off its axis by at most the bound, 3 m to the range bound
    away) and faces its centre; before the curriculum and in test mode nothing moves."""
    from policy.track11.env import APPROACH_HEIGHT_M, APPROACH_MIN_M
    course = load_course("track11-train")
    cfg = EnvConfig(spawn_approach_deg=60.0, spawn_approach_prob=0.5, spawn_approach_max_m=10.0,
                    spawn_yaw_start_steps=400, spawn_yaw_ramp_steps=0)
    plain = Track11Env(course, EnvConfig(), 400, seed=3)
    plain.reset(start_gates=np.arange(400) % 11)
    env = Track11Env(course, cfg, 400, seed=3)
    env.reset(start_gates=np.arange(400) % 11)
    assert np.array_equal(env.pos, plain.pos)  # the curriculum has not started
    env.step(np.zeros(400, int))  # 400 environment steps
    env.reset(start_gates=np.arange(400) % 11)
    moved = np.linalg.norm(env.pos - plain.pos, axis=1) > 1e-9
    assert 0.4 < moved.mean() < 0.6
    g = env.geom
    nxt = env.target[moved]
    rel, s, u = _from_next_gate(env, moved)
    r = np.hypot(s, u)
    assert (s < 0).all() and (r >= APPROACH_MIN_M - 1e-9).all() and (r <= 10.0 + 1e-9).all()
    off = np.degrees(np.arctan2(np.abs(u), -s))
    assert off.max() <= 60.0 + 1e-6 and off.max() > 50.0
    assert (np.abs(rel[:, 2]) <= APPROACH_HEIGHT_M + 1e-9).all()
    to_gate = g.center[nxt] - env.pos[moved]
    assert np.allclose(env.yaw[moved], np.arctan2(to_gate[:, 1], to_gate[:, 0]))
    assert np.allclose(env.d_prev[moved], np.linalg.norm(to_gate, axis=1))
    test = Track11Env(course, cfg, 11, mode="test")
    ref = Track11Env(course, EnvConfig(), 11, mode="test")
    test.env_steps = 10_000
    test.reset(start_gates=np.arange(11))
    ref.reset(start_gates=np.arange(11))
    assert np.array_equal(test.pos, ref.pos) and np.array_equal(test.yaw, ref.yaw)
    with pytest.raises(EnvError, match="spawn_approach_deg"):
        EnvConfig(spawn_approach_deg=90.0)


def test_early_approach_starts_begin_at_3_m_straight_ahead_and_grow():
    """spawn_approach_early: from the very first reset the approach starts lie APPROACH_MIN_M
    in front of the next gate on its axis (height aside), then spread with the ramp."""
    from policy.track11.env import APPROACH_HEIGHT_M, APPROACH_MIN_M
    course = load_course("track11-train")
    cfg = EnvConfig(spawn_approach_deg=60.0, spawn_approach_early=True,
                    spawn_yaw_ramp_steps=800)
    env = Track11Env(course, cfg, 400, seed=5)
    plain = Track11Env(course, EnvConfig(), 400, seed=5)
    env.reset(start_gates=np.arange(400) % 11)
    plain.reset(start_gates=np.arange(400) % 11)
    moved = np.linalg.norm(env.pos - plain.pos, axis=1) > 1e-9
    assert 0.4 < moved.mean() < 0.6
    rel, s, u = _from_next_gate(env, moved)
    assert np.allclose(s, -APPROACH_MIN_M) and np.allclose(u, 0.0, atol=1e-9)
    assert (np.abs(rel[:, 2]) <= APPROACH_HEIGHT_M + 1e-9).all()
    env.step(np.zeros(400, int))  # half way up the ramp
    env.reset(start_gates=np.arange(400) % 11)
    moved = np.linalg.norm(env.pos - plain.pos, axis=1) > 1e-9
    _, s, u = _from_next_gate(env, moved)
    r, off = np.hypot(s, u), np.degrees(np.arctan2(np.abs(u), -s))
    assert r.max() > APPROACH_MIN_M + 1.0 and r.max() <= APPROACH_MIN_M + 0.5 * 9.0 + 1e-9
    assert 20.0 < off.max() <= 30.0 + 1e-6


def _bearing(a, b) -> float:
    return math.degrees(math.atan2(b.east_m - a.east_m, b.north_m - a.north_m))


def test_random_loops_keep_the_course_gates_spacing_and_direction_and_vary_the_rest():
    from policy.track11.augment import (LOOP_GAP_RANGE, LOOP_MIN_GAP_M, JitteredCourseEnv,
                                        loop_courses, random_loop)
    course = load_course("track11-train")
    gaps = [math.dist((g.north_m, g.east_m), (h.north_m, h.east_m))
            for g, h in zip(course.gates, course.gates[1:] + course.gates[:1])]
    wrap = lambda a: (a + 180.0) % 360.0 - 180.0  # noqa: E731
    offsets, kinks = [], 0
    for seed in range(40):
        loop = random_loop(course, seed)
        assert loop == random_loop(course, seed) and loop != random_loop(course, seed + 1)
        assert len(loop.gates) == len(course.gates)
        g = loop.gates
        nxt = g[1:] + g[:1]
        for a, b, gap in zip(g, nxt, gaps, strict=True):
            d = math.dist((a.north_m, a.east_m), (b.north_m, b.east_m))
            # a chord of the arc its gap spans, the course's gap stretched or shrunk
            assert LOOP_MIN_GAP_M <= d <= LOOP_GAP_RANGE[1] * gap + 1e-9
            assert d >= 0.7 * LOOP_GAP_RANGE[0] * gap  # (a chord across a tight end)
            assert (a.width_m, a.height_m) == (2.0, 2.0)
            assert abs(a.down_m + 2.5) <= 0.5
            offsets.append(abs(wrap(b.yaw_deg - _bearing(a, b))))
        # every link's heading change (out of a gate, into the next) adds up to one
        # clockwise turn, like the course's own
        total = sum(wrap(_bearing(a, b) - a.yaw_deg) + wrap(b.yaw_deg - _bearing(a, b))
                    for a, b in zip(g, nxt))
        assert total == pytest.approx(360.0, abs=1e-6)
        kinks += sum(wrap(_bearing(a, b) - a.yaw_deg) + wrap(b.yaw_deg - _bearing(a, b)) < 0
                     for a, b in zip(g, nxt))
        assert all(course.fence.contains(x.north_m, x.east_m, -x.down_m) for x in g)
    # (track11-train itself meets its gates at most 24 deg off their axes and never turns left)
    assert max(offsets) > 45.0 and kinks > 0
    # at curriculum 0: a circle, gates along its tangents, heights unchanged
    c0 = random_loop(course, 3, scale=0.0)
    assert all(x.down_m == y.down_m for x, y in zip(c0.gates, course.gates))
    links = [wrap(_bearing(a, b) - a.yaw_deg) for a, b in zip(c0.gates, c0.gates[1:])]
    assert max(links) - min(links) < 8.0 and min(links) > 0
    assert [c.name for c in loop_courses(course, 0.5, seed=2)][1:] == \
        [f"track11-train-loop{2000 + k}" for k in (1, 2, 3)]
    env = JitteredCourseEnv(course, EnvConfig(), 3, seed=4, every=5, start_steps=0,
                            ramp_steps=1, variant="loops")
    env.reset(seed=4)
    names = set()
    for _ in range(60):
        obs, *_ = env.step(np.zeros(3, int))
        names.add(env.env.course.name)
    assert obs.shape == (3, 1, 24, 32)
    assert any("-loop" in n for n in names) and "track11-train" in names
    with pytest.raises(ValueError, match="variant"):
        JitteredCourseEnv(course, EnvConfig(), 3, variant="spiral")
    from dataclasses import replace
    crowded = replace(course, gates=tuple(replace(g, north_m=0.3 * i, east_m=0.0)
                                          for i, g in enumerate(course.gates)))
    with pytest.raises(ValueError, match="track11-train: no random loop"):
        random_loop(crowded, 1)
