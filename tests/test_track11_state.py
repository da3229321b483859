"""Seed 004's state images (MSTM, MTTM) from a known pose, against the SITL's camera."""
from dataclasses import replace

import numpy as np
import pytest

from autopilot.perception.gate_detector import detect_gates
from missions.course import load_course
from missions.frames import euler_to_quat
from policy.track11.env import EnvConfig, Track11Env
from policy.track11.state import (MSTM, MTTM, StateError, StateSpec, _coverage, detect_boxes,
                                  detect_quads, draw_state, largest_two, quad_coverage, to_rgb)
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
    with pytest.raises(StateError, match="rank"):
        StateSpec(MTTM, rank="width")


def test_height_rank_picks_the_near_gate_seen_at_an_angle():
    """track11-test, at gate 10's centre facing gate 0: gate 0 is 11 m away but seen 54 deg
    off its axis, gate 1 beyond it nearly square-on; by area gate 1 is the larger box, by
    height (range alone, for upright gates) gate 0, the one to fly through."""
    e = Track11Env(load_course("track11-test"), EnvConfig(state=StateSpec(MTTM)), 1)
    e.reset(start_gates=np.array([10]))
    boxes, area = detect_boxes(e.camera, e.corners, e.pos, e.yaw)
    assert area[0, 0] > 0 and area[0, 1] > 0
    _, _, by_area = largest_two(boxes, area, "area")
    _, _, by_height = largest_two(boxes, area, "height")
    assert by_area[0, 0] == 1 and by_height[0, 0] == 0
    assert set(by_height[0]) == {0, 1}
    hs = StateSpec(MTTM, rank="height")
    img_a = draw_state(StateSpec(MTTM), e.camera, boxes, area)
    img_h = draw_state(hs, e.camera, boxes, area)
    # channel 0 holds gate 0's box under the height rank, gate 1's under the area rank
    k = e.camera.width_px / 32
    for img, g in ((img_a, 1), (img_h, 0)):
        b = boxes[0, g]
        assert img[0, 0].sum() / 255 == pytest.approx((b[2] - b[0]) * (b[3] - b[1]) / k / k,
                                                      rel=2e-2)
    # the rank travels with the environment's config
    eh = Track11Env(load_course("track11-test"), EnvConfig(state=hs), 1)
    eh.reset(start_gates=np.array([10]))
    assert np.array_equal(eh.observe(), img_h)


def test_quad_coverage_of_a_rectangle_is_the_box_coverage():
    q = np.array([[[40.3, 30.7], [201.2, 30.7], [201.2, 131.9], [40.3, 131.9]]])
    cov = quad_coverage(q, 24, 32, 240.0, 320.0)
    cx = _coverage(np.array([40.3]), np.array([201.2]), 32, 320.0)
    cy = _coverage(np.array([30.7]), np.array([131.9]), 24, 240.0)
    box = cy[:, :, None] * cx[:, None, :]
    # exact across, sampled on 4 lines per pixel row down: within a quarter row at the edges
    assert np.abs(cov - box).max() <= 0.25 + 1e-9
    assert cov.sum() == pytest.approx(box.sum(), rel=3e-2)  # half a line at top and bottom
    # the same outline the other way round, and a triangle's half
    assert np.array_equal(quad_coverage(q[:, ::-1], 24, 32, 240.0, 320.0), cov)
    tri = np.array([[[0.0, 0.0], [320.0, 0.0], [0.0, 240.0], [0.0, 240.0]]])
    assert quad_coverage(tri, 24, 32, 240.0, 320.0).sum() == pytest.approx(24 * 32 / 2, rel=1e-2)


def test_quad_state_shows_which_way_a_gate_faces():
    """A gate seen 50 deg off its axis from the left and from the right gives one and the
    same box, but mirrored quadrilaterals: the near side is the taller."""
    e = Track11Env(load_course("track11-train"), EnvConfig(state=StateSpec(MSTM, draw="quad")),
                   2)
    e.reset(start_gates=np.array([0, 0]))
    g = e.geom
    c, nrm, right = g.center[1], g.normal[1], g.right[1]
    ang = np.radians(50.0)
    for k, side in enumerate((-1.0, 1.0)):
        e.pos[k] = c - nrm * 3.0 * np.cos(ang) + side * right * 3.0 * np.sin(ang)
        d = c - e.pos[k]
        e.yaw[k] = np.arctan2(d[1], d[0])
    boxes, area, quads = detect_quads(e.camera, e.corners, e.pos, e.yaw)
    assert area[0, 1] > 0 and area[1, 1] > 0
    b0, b1 = boxes[0, 1], boxes[1, 1]
    w = e.camera.width_px
    assert b0[1] == pytest.approx(b1[1], abs=1e-6) and b0[3] == pytest.approx(b1[3], abs=1e-6)
    assert b0[0] == pytest.approx(w - b1[2], abs=1e-6)  # mirror images across the centre
    img = e.observe()[:, 0].astype(float)
    box_img = draw_state(StateSpec(MSTM), e.camera, boxes, area)[:, 0]
    assert np.array_equal(box_img[0], box_img[1][:, ::-1])  # the boxes cannot tell
    for k, near_is_left in ((0, True), (1, False)):  # the quads can: the near side taller
        cols = np.flatnonzero(img[k].sum(axis=0) > 0)
        lft, rgt = img[k][:, cols[0]:cols[0] + 2].sum(), img[k][:, cols[-1] - 1:].sum()
        assert (lft > rgt) == near_is_left
    assert np.allclose(img[0], img[1][:, ::-1], atol=2.0)
    with pytest.raises(StateError, match="corners"):
        draw_state(StateSpec(MSTM, draw="quad"), e.camera, boxes, area)
