"""Seed 004's state images (MSTM, MTTM) from a known pose, against the SITL's camera."""
from dataclasses import replace

import numpy as np
import pytest

from autopilot.perception.gate_detector import detect_gates
from missions.course import load_course
from missions.frames import euler_to_quat
from policy.track11.env import EnvConfig, Track11Env
from policy.track11.state import (MSTM, MTTM, StateError, StateSpec, detect_boxes, draw_state,
                                  largest_two, to_rgb)
from sitl.camera import RgbRenderer, project_points
from sitl.world import World


@pytest.fixture(scope="module")
def env():
    e = Track11Env(load_course("track11-train"), EnvConfig(state=StateSpec(MTTM)), 1)
    e.reset(start_gates=np.array([0]))  # at gate 0's centre, facing gate 1
    return e


def _quat(yaw):
    return euler_to_quat(0.0, 0.0, float(yaw))


def test_boxes_are_the_sitl_projection_of_the_frame_corners(env):
    boxes, area = detect_boxes(env.camera, env.corners, env.pos, env.yaw)
    for g in np.flatnonzero(area[0] > 0):
        uv, z = project_points(env.camera, env.corners[g], env.pos[0], _quat(env.yaw[0]))
        assert np.all(z > 0)
        w, h = env.camera.width_px, env.camera.height_px
        want = [max(uv[:, 0].min(), 0), max(uv[:, 1].min(), 0), min(uv[:, 0].max(), w),
                min(uv[:, 1].max(), h)]
        assert boxes[0, g] == pytest.approx(want, abs=1e-6)


def test_the_largest_box_matches_the_rendered_gate(env):
    """The SITL's rendering of the next gate, found by the classical detector, lies where the
    projection puts it (gate 1 alone: on the full course the contour detector merges it with
    gate 2, which overlaps it on screen)."""
    boxes, area = detect_boxes(env.camera, env.corners, env.pos, env.yaw)
    top, top_area, idx = largest_two(boxes, area)
    assert idx[0, 0] == 1  # gate 1, straight ahead, is the largest
    alone = replace(env.course, gates=(env.course.gates[1],))
    img = RgbRenderer(World(alone), env.camera).render(env.pos[0], _quat(env.yaw[0]))
    dets = detect_gates(img)
    assert dets
    q = dets[0].corners_px
    seen = [q[:, 0].min(), q[:, 1].min(), q[:, 0].max(), q[:, 1].max()]
    assert top[0, 0] == pytest.approx(seen, abs=3.0)


def test_mstm_draws_the_largest_and_mttm_adds_the_second(env):
    boxes, area = detect_boxes(env.camera, env.corners, env.pos, env.yaw)
    one = draw_state(StateSpec(MSTM), env.camera, boxes, area)
    two = draw_state(StateSpec(MTTM), env.camera, boxes, area)
    assert one.shape == (1, 1, 24, 32) and two.shape == (1, 2, 24, 32)
    assert one.dtype == np.uint8
    assert np.array_equal(one[0, 0], two[0, 0])
    top, top_area, _ = largest_two(boxes, area)
    assert top_area[0, 1] > 0  # a second gate is in view
    # channel 0 covers the largest box's area (in low-resolution pixels)
    k = env.camera.width_px / 32
    b = top[0, 0]
    assert one[0, 0].sum() / 255 == pytest.approx((b[2] - b[0]) * (b[3] - b[1]) / k / k,
                                                  rel=1e-2)
    assert one[0, 0].max() == 255 and two[0, 1].max() > 0
    # the second is drawn under the largest: no pixel more than full
    assert (two[0, 0].astype(int) + two[0, 1]).max() <= 256
    # the picture: blue for the largest, pink for the second, black elsewhere
    rgb = to_rgb(two[0])
    assert rgb.shape == (24, 32, 3) and rgb[..., 2].max() > 0 and rgb[..., 0].max() > 0
    assert (rgb.sum(axis=2) == 0).any()


def test_gates_behind_or_too_small_are_not_detected(env):
    boxes, area = detect_boxes(env.camera, env.corners, env.pos, env.yaw + np.pi)
    assert area[0, 1] == 0.0  # gate 1 is behind the camera now
    far = env.pos + np.array([[-200.0, 0.0, 0.0]])
    _, area = detect_boxes(env.camera, env.corners, far, env.yaw)
    assert np.all(area == 0.0)
    img = draw_state(StateSpec(MTTM), env.camera, boxes * 0, area)
    assert img.max() == 0


def test_bad_state_is_a_typed_error():
    with pytest.raises(StateError):
        StateSpec("rgb")
