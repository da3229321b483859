"""SITL cameras: pinhole model, RGB painter, depth ray caster, frame wire format."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from missions.course import parse_course
from missions.frames import euler_to_quat, quat_to_rotmat
from sitl import raycast
from sitl.camera import (CameraFrame, CameraModel, DepthRenderer, FrameDecoder, FrameFormatError,
                         RgbRenderer, camera_pose, clip_near, decode_frame, downsample_depth,
                         encode_frame, project_points, unproject_pixels)
from sitl.world import Box, Cylinder, World

LEVEL = euler_to_quat(0.0, 0.0, 0.0)
FAR_GATE = {"north_m": -200.0, "east_m": 0.0, "down_m": -2.0}  # behind the camera, out of view


def make_world(gates=(FAR_GATE,), obstacles=(), drones=0, drone_ne=(4.0, 0.0)) -> World:
    doc = {"schema": "mavrace-course/1", "name": "camera-test",
           "origin": {"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 400.0},
           "start": {"north_m": 0.0, "east_m": 0.0, "down_m": 0.0},
           "gate_defaults": {"width_m": 1.5, "height_m": 1.5, "thickness_m": 0.1},
           "gates": list(gates), "obstacles": list(obstacles)}
    if drones:
        doc["random_drones"] = {"count": drones, "radius_m": 0.3, "altitude_m": 2.0, "regions": [
            {"north_min_m": drone_ne[0], "north_max_m": drone_ne[0] + 1e-3,
             "east_min_m": drone_ne[1], "east_max_m": drone_ne[1] + 1e-3}]}
    return World(parse_course(doc))


def orange_mask(img: np.ndarray) -> np.ndarray:
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    return (h >= 5) & (h <= 22) & (s > 200) & (v > 120)


def hsv(bgr) -> np.ndarray:
    """(3,) OpenCV HSV (hue 0..179) of one BGR colour."""
    return cv2.cvtColor(np.uint8([[bgr]]), cv2.COLOR_BGR2HSV)[0, 0].astype(int)


def ground_mask(img: np.ndarray) -> np.ndarray:
    """Sky is bluish (B > G), the ground greenish (G > B)."""
    return img[..., 1].astype(int) > img[..., 0].astype(int)


# --------------------------------------------------------------------------- model, projection
def test_intrinsics_defaults():
    rgb, depth = CameraModel.rgb(), CameraModel.depth()
    assert (rgb.width_px, rgb.height_px, rgb.hfov_deg) == (320, 240, 90.0)
    assert (depth.width_px, depth.height_px, depth.max_range_m) == (256, 144, 20.0)
    assert rgb.fx == pytest.approx(160.0) and rgb.fy == rgb.fx
    assert (rgb.cx, rgb.cy) == (160.0, 120.0)
    assert depth.fx == pytest.approx(128.0)


def test_projection_of_known_points():
    m = CameraModel.rgb()
    pos = np.array([1.0, 2.0, -3.0])
    yaw = math.radians(90.0)  # facing east
    q = euler_to_quat(0.0, 0.0, yaw)
    pts = np.array([[1.0, 12.0, -3.0],  # 10 m ahead on the axis
                    [2.0, 12.0, -3.0],  # 1 m north, i.e. to the left when facing east
                    [1.0, 12.0, -4.0],  # 1 m up
                    [1.0, -5.0, -3.0]])  # behind
    uv, z = project_points(m, pts, pos, q)
    assert uv[0] == pytest.approx([160.0, 120.0]) and z[0] == pytest.approx(10.0)
    # facing east, body right is south (-north): a point 1 m north lies 16 px left
    assert uv[1] == pytest.approx([160.0 - 16.0, 120.0])
    assert uv[2] == pytest.approx([160.0, 120.0 - 16.0])  # up is towards row 0
    assert np.isnan(uv[3]).all() and z[3] < 0


def test_projection_round_trip_with_mount():
    m = CameraModel.rgb(mount_pos_frd_m=(0.12, 0.01, -0.03), mount_pitch_deg=25.0)
    pos = np.array([3.0, -4.0, -2.5])
    q = euler_to_quat(0.2, -0.3, 1.1)
    rng = np.random.default_rng(1)
    r_wc, origin = camera_pose(m, pos, q)
    # random points in front of the camera
    pc = np.column_stack([rng.uniform(-3, 3, 50), rng.uniform(-2, 2, 50), rng.uniform(1, 15, 50)])
    world = pc @ r_wc.T + origin
    uv, z = project_points(m, world, pos, q)
    assert z == pytest.approx(pc[:, 2])
    back = unproject_pixels(m, uv, z, pos, q)
    assert np.abs(back - world).max() < 1e-9


def test_mount_pitch_tilts_axis_up():
    m = CameraModel.rgb(mount_pitch_deg=30.0)
    r_wc, _ = camera_pose(m, np.zeros(3), LEVEL)
    axis = r_wc[:, 2]
    assert axis == pytest.approx([math.cos(math.radians(30)), 0.0, -math.sin(math.radians(30))])
    # the camera frame stays right-handed
    assert np.linalg.det(r_wc) == pytest.approx(1.0)


# --------------------------------------------------------------------------- RGB
def test_gate_ahead_is_centred_with_pinhole_size():
    d = 6.0
    world = make_world([{"north_m": d, "east_m": 0.0, "down_m": -2.0, "yaw_deg": 0.0}])
    m = CameraModel.rgb()
    img = RgbRenderer(world, m).render([0.0, 0.0, -2.0], LEVEL)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    mask = orange_mask(img)
    rows, cols = np.nonzero(mask)
    assert len(rows) > 200
    # outer size 1.5 + 2 * 0.1 m, front face at d - thickness / 2
    expected_px = m.fx * 1.7 / (d - 0.05)
    width = cols.max() - cols.min() + 1
    height = rows.max() - rows.min() + 1
    assert width == pytest.approx(expected_px, abs=2.0)
    assert height == pytest.approx(expected_px, abs=2.0)
    assert (cols.min() + cols.max() + 1) / 2 == pytest.approx(m.cx, abs=1.0)
    assert (rows.min() + rows.max() + 1) / 2 == pytest.approx(m.cy, abs=1.0)
    # the opening is see-through and the bars are about thickness-sized
    assert not mask[120, 160]
    bar_px = m.fx * 0.1 / (d - 0.05)
    assert mask[120, :160].sum() == pytest.approx(bar_px, abs=2.0)


def test_gate_off_axis_lands_where_projected():
    world = make_world([{"north_m": 8.0, "east_m": 2.0, "down_m": -3.0, "yaw_deg": 0.0}])
    m = CameraModel.rgb()
    img = RgbRenderer(world, m).render([0.0, 0.0, -2.0], LEVEL)
    rows, cols = np.nonzero(orange_mask(img))
    uv, _ = project_points(m, np.array([[7.95, 2.0, -3.0]]), [0.0, 0.0, -2.0], LEVEL)
    assert (cols.min() + cols.max() + 1) / 2 == pytest.approx(uv[0, 0], abs=1.5)
    assert (rows.min() + rows.max() + 1) / 2 == pytest.approx(uv[0, 1], abs=1.5)


def first_ground_row(img: np.ndarray, col: int) -> int:
    g = ground_mask(img)[:, col]
    assert not g[0] and g[-1]
    return int(np.argmax(g))


def test_horizon_level_pitch_and_roll():
    world = make_world()
    m = CameraModel.rgb()
    r = RgbRenderer(world, m)
    pos = [0.0, 0.0, -2.0]
    level = r.render(pos, LEVEL)
    assert first_ground_row(level, 160) == 120 and first_ground_row(level, 5) == 120
    assert ground_mask(level)[120:].all() and not ground_mask(level)[:120].any()
    # pitched up 10 deg: the horizon drops by fx tan(10 deg)
    up = r.render(pos, euler_to_quat(0.0, math.radians(10.0), 0.0))
    expected = 120 + m.fx * math.tan(math.radians(10.0))
    assert first_ground_row(up, 160) == pytest.approx(expected, abs=1.0)
    # the same through the camera mount on a level vehicle
    tilted = RgbRenderer(world, CameraModel.rgb(mount_pitch_deg=10.0)).render(pos, LEVEL)
    assert first_ground_row(tilted, 160) == first_ground_row(up, 160)
    # pitched down: the horizon rises
    down = r.render(pos, euler_to_quat(0.0, math.radians(-15.0), 0.0))
    assert first_ground_row(down, 160) == pytest.approx(
        120 - m.fx * math.tan(math.radians(15.0)), abs=1.0)
    # rolled right 20 deg: the horizon rises on the right, slope tan(20 deg)
    rolled = r.render(pos, euler_to_quat(math.radians(20.0), 0.0, 0.0))
    left, right = first_ground_row(rolled, 60), first_ground_row(rolled, 260)
    assert first_ground_row(rolled, 160) == pytest.approx(120, abs=1.0)
    assert (left - right) / 200.0 == pytest.approx(math.tan(math.radians(20.0)), abs=0.02)


def test_sky_and_ground_follow_the_colour_table_pixel_for_pixel():
    """The background is the colour table indexed by floor(128 (s + 1)), s the world-down
    component of each pixel's unit ray (the one-call lookup against the plain formula)."""
    world = make_world()
    r = RgbRenderer(world, CameraModel.rgb())
    for roll, pitch in ((0.0, 0.0), (25.0, -10.0), (-40.0, 30.0)):
        q = euler_to_quat(math.radians(roll), math.radians(pitch), 0.3)
        r_wc, _ = camera_pose(r.model, [0.0, 0.0, -2.0], q)
        img = r.render([0.0, 0.0, -2.0], q)
        s = np.einsum("khw,k->hw", r._ray_planes.astype(float), r_wc[2])
        idx = np.clip(np.floor(128.0 * (s + 1.0)), 0, 255).astype(int)
        expected = r._lut.reshape(256, 3)[idx]
        # float32 rays in the renderer: a pixel whose index sits on a bin edge may differ
        assert (np.abs(img.astype(int) - expected).max(axis=2) > 0).mean() < 1e-3


def test_materials_have_distinct_colours():
    world = make_world(
        [{"north_m": 6.0, "east_m": -3.0, "down_m": -2.0}],
        [{"type": "box", "center_ned_m": [10.0, 4.0, -2.0], "size_m": [2.0, 2.0, 4.0]},
         {"type": "cylinder", "center_ned_m": [10.0, -8.0, -3.0], "radius_m": 0.6,
          "height_m": 6.0}], drones=1)
    m = CameraModel.rgb()
    img = RgbRenderer(world, m).render([0.0, 0.0, -2.0], LEVEL)

    def colour_at(p):
        uv, _ = project_points(m, np.array([p]), [0.0, 0.0, -2.0], LEVEL)
        return img[int(uv[0, 1]), int(uv[0, 0])].astype(int)

    house = colour_at([9.0, 4.0, -2.0])
    tree = colour_at([9.4, -8.0, -3.0])
    drone = colour_at(world.drones.positions_ned_m[0] - [0.3, 0.0, 0.0])
    assert hsv(tree)[0] in range(35, 85) and tree[1] > tree[0] and tree[1] > tree[2]  # green
    assert (hsv(drone)[0] <= 5 or hsv(drone)[0] >= 170) and hsv(drone)[1] > 150  # dark red
    assert hsv(drone)[2] < 180
    assert hsv(house)[1] < 120  # a dull brownish grey, not confused with a gate
    assert orange_mask(img).any()


def test_painter_draws_near_over_far():
    """A gate between the camera and a house wall stays visible in front of it."""
    world = make_world([{"north_m": 5.0, "east_m": 0.0, "down_m": -2.0}],
                       [{"type": "box", "center_ned_m": [12.0, 0.0, -4.0],
                         "size_m": [2.0, 20.0, 8.0]}])
    img = RgbRenderer(world).render([0.0, 0.0, -2.0], LEVEL)
    mask = orange_mask(img)
    assert mask[120, :160].sum() >= 2 and mask[120, 160:].sum() >= 2
    assert not mask[120, 160]  # the house shows through the opening


def test_near_plane_clipping_matches_ray_cast():
    """Faces crossing the near plane are clipped: the RGB silhouette of a wall reaching
    behind the camera matches the ray-cast one (a dropped or wrapped polygon would not)."""
    world = make_world(obstacles=[{"type": "box", "center_ned_m": [0.0, 1.5, -3.0],
                                   "size_m": [40.0, 1.0, 6.0]},
                                  {"type": "box", "center_ned_m": [6.0, -3.0, -1.0],
                                   "size_m": [1.0, 1.0, 2.0], "yaw_deg": 30.0}])
    m = CameraModel.rgb(width_px=256, height_px=144)
    rgb, depth = RgbRenderer(world, m), DepthRenderer(world, m)
    empty = make_world()
    sky, ground = RgbRenderer(empty, m), DepthRenderer(empty, m)
    for pos, q in [([0.0, 0.0, -2.0], euler_to_quat(0.0, 0.0, math.radians(20.0))),
                   ([0.0, 0.2, -2.0], euler_to_quat(0.3, -0.2, math.radians(10.0))),
                   ([-3.0, 0.9, -5.5], euler_to_quat(0.0, -0.6, math.radians(20.0)))]:
        img = rgb.render(pos, q)
        d = depth.render(pos, q)
        hit = d < ground.render(pos, q) - 1e-3  # an obstacle in front of the ground or sky
        painted = ~(img == sky.render(pos, q)).all(axis=2)
        mismatch = np.mean(hit != painted)
        assert 0.2 < hit.mean() < 0.9
        assert mismatch < 0.01, mismatch


def test_clip_near_keeps_the_front_part():
    quad = np.array([[-1.0, 0.0, -1.0], [1.0, 0.0, -1.0], [1.0, 0.0, 3.0], [-1.0, 0.0, 3.0]])
    out = clip_near(quad, 0.5)
    assert len(out) == 4 and (out[:, 2] >= 0.5 - 1e-12).all()
    assert sorted(out[:, 2].tolist()) == pytest.approx([0.5, 0.5, 3.0, 3.0])
    assert len(clip_near(quad - [0.0, 0.0, 5.0], 0.5)) == 0


def test_render_with_moving_drones():
    world = make_world(drones=2)
    r = RgbRenderer(world)
    a = r.render([0.0, 0.0, -2.0], LEVEL)
    world.step(0.5)
    b = r.render([0.0, 0.0, -2.0], LEVEL)
    assert a.shape == b.shape == (240, 320, 3)


# --------------------------------------------------------------------------- depth
def test_depth_of_a_wall_is_z_depth():
    world = make_world(obstacles=[{"type": "box", "center_ned_m": [6.0, 0.0, -3.0],
                                   "size_m": [2.0, 30.0, 6.0]}])
    m = CameraModel.depth()
    depth = DepthRenderer(world, m).render([0.0, 0.0, -2.0], LEVEL)
    assert depth.shape == (144, 256) and depth.dtype == np.float32
    assert depth[72, 128] == pytest.approx(5.0, abs=0.05)
    # z-depth, not ray range: a flat wall square to the axis reads 5 m across the image
    assert depth[60, 10] == pytest.approx(5.0, abs=1e-4)
    assert depth[10, 250] == pytest.approx(5.0, abs=1e-4)


def test_depth_of_ground_for_a_downward_camera():
    h, pitch = 3.0, math.radians(30.0)
    world = make_world()
    for model, q in [(CameraModel.depth(), euler_to_quat(0.0, -pitch, 0.4)),
                     (CameraModel.depth(mount_pitch_deg=-30.0), euler_to_quat(0.0, 0.0, 0.4))]:
        depth = DepthRenderer(world, model).render([1.0, 2.0, -h], q)
        _, y = model.pixel_rays()
        denom = math.sin(pitch) + y * math.cos(pitch)  # world-down of the ray (x, y, 1)
        with np.errstate(divide="ignore"):
            expected = np.where(denom > 0, h / denom, np.inf)
        expected = np.minimum(expected, model.max_range_m)
        assert depth[:, 128] == pytest.approx(expected, rel=1e-5)
        assert depth[72, 128] == pytest.approx(h / (math.sin(pitch) + 0.5 / model.fy
                                                    * math.cos(pitch)), rel=1e-6)
        assert depth[0, 128] == pytest.approx(model.max_range_m)  # upper rows see the sky


def test_depth_misses_and_range_clip():
    world = make_world(obstacles=[{"type": "box", "center_ned_m": [30.0, 0.0, -3.0],
                                   "size_m": [2.0, 30.0, 6.0]}])
    m = CameraModel.depth(max_range_m=20.0)
    depth = DepthRenderer(world, m).render([0.0, 0.0, -2.0], euler_to_quat(0, 0.3, 0))
    assert depth.max() == pytest.approx(20.0) and depth[0, 128] == pytest.approx(20.0)


def test_depth_of_sphere_cylinder_and_drone():
    world = make_world(obstacles=[{"type": "cylinder", "center_ned_m": [5.0, 0.0, -3.0],
                                   "radius_m": 0.5, "height_m": 6.0},
                                  {"type": "sphere", "center_ned_m": [0.0, 8.0, -2.0],
                                   "radius_m": 1.0}], drones=1, drone_ne=(-4.0, 0.0))
    r = DepthRenderer(world, CameraModel.depth(width_px=255, height_px=145))  # odd: axis pixel
    assert r.render([0.0, 0.0, -2.0], LEVEL)[72, 127] == pytest.approx(4.5, abs=1e-5)
    east = euler_to_quat(0.0, 0.0, math.radians(90.0))
    assert r.render([0.0, 0.0, -2.0], east)[72, 127] == pytest.approx(7.0, abs=1e-5)
    # the cylinder's top cap, looking straight down from 2 m above it
    down = euler_to_quat(0.0, math.radians(-90.0), 0.0)
    assert r.render([5.0, 0.0, -8.0], down)[72, 127] == pytest.approx(2.0, abs=1e-5)
    # the random drone sits 4 m south at 2 m altitude, radius 0.3
    drone = world.drones.positions_ned_m[0]
    assert r.render(drone - [4.0, 0.0, 0.0], LEVEL)[72, 127] == pytest.approx(3.7, abs=1e-3)


def test_camera_inside_a_box_reads_zero():
    world = make_world(obstacles=[{"type": "box", "center_ned_m": [0.0, 0.0, -3.0],
                                   "size_m": [4.0, 4.0, 6.0]}])
    assert DepthRenderer(world).render([0.0, 0.0, -2.0], LEVEL).max() == 0.0


@pytest.mark.parametrize("seed", range(3))
def test_ray_kernels_agree_with_sphere_tracing(seed):
    """Each kernel's first hit matches marching the world's own distance functions."""
    rng = np.random.default_rng(seed)
    world = make_world(
        [{"north_m": 3.0, "east_m": 1.0, "down_m": -2.0, "yaw_deg": 35.0}],
        [{"type": "box", "center_ned_m": [6.0, -2.0, -1.5], "size_m": [2.0, 1.0, 3.0],
          "yaw_deg": 20.0},
         {"type": "cylinder", "center_ned_m": [4.0, 4.0, -2.0], "radius_m": 0.7,
          "height_m": 4.0},
         {"type": "sphere", "center_ned_m": [8.0, 2.0, -3.0], "radius_m": 1.2}])
    origin = np.array([0.0, 0.0, -2.5])
    for prim in world.primitives():
        # rays aimed at random points around the primitive, so that most of them hit
        d = points_around(prim, rng, 300) - origin
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        dirs = (d[:, 0], d[:, 1], d[:, 2])
        if isinstance(prim, Box):
            rot = prim.rotation
            dl = d @ rot
            t = raycast.ray_box(rot.T @ (origin - prim.center_ned_m),
                                (dl[:, 0], dl[:, 1], dl[:, 2]), prim.half_extents_m)
        elif isinstance(prim, Cylinder):
            t = raycast.ray_vertical_cylinder(origin - prim.center_ned_m, dirs, prim.radius_m,
                                              prim.half_height_m)
        else:
            t = raycast.ray_sphere(origin - prim.center_ned_m, dirs, prim.radius_m)
        marched = np.array([sphere_trace(prim, origin, di) for di in d])
        hit = np.isfinite(t)
        assert (hit == np.isfinite(marched)).mean() > 0.99  # grazing rays may differ
        both = hit & np.isfinite(marched)
        assert both.sum() > 30
        assert np.abs(t[both] - marched[both]).max() < 1e-3


def points_around(prim, rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) random points in a primitive's bounding box, grown by 30 %."""
    u = rng.uniform(-1.3, 1.3, size=(n, 3))
    if isinstance(prim, Box):
        return prim.center_ned_m + (u * prim.half_extents_m) @ prim.rotation.T
    if isinstance(prim, Cylinder):
        return prim.center_ned_m + u * [prim.radius_m, prim.radius_m, prim.half_height_m]
    return prim.center_ned_m + u * prim.radius_m


def sphere_trace(prim, origin: np.ndarray, d: np.ndarray, t_max: float = 40.0) -> float:
    t = 0.0
    for _ in range(20000):
        if t > t_max:
            break
        dist = prim.distance(origin + t * d)
        if dist < 1e-5:
            return t
        t += dist
    return math.inf


def test_ground_kernel_sides():
    d = np.array([-1.0, 0.0, 1.0])
    assert raycast.ray_ground(-2.0, d).tolist() == [math.inf, math.inf, 2.0]
    assert raycast.ray_ground(2.0, d).tolist() == [2.0, math.inf, math.inf]


def test_downsample_depth_min_pools():
    depth = np.full((144, 256), 20.0, dtype=np.float32)
    depth[71, 200] = 1.5  # a thin pole one pixel wide
    small = downsample_depth(depth)
    assert small.shape == (20, 100) and small.dtype == np.float32
    assert small.min() == 1.5 and (small == 1.5).sum() == 1
    row, col = np.argwhere(small == 1.5)[0]
    assert row == 71 * 20 // 144 and col == int(200 * 100 / 256)
    assert downsample_depth(depth, 144, 256) == pytest.approx(depth)
    with pytest.raises(ValueError):
        downsample_depth(depth, 200, 100)


# --------------------------------------------------------------------------- wire format
def sample_frames() -> list[CameraFrame]:
    rng = np.random.default_rng(7)
    rgb = rng.integers(0, 256, size=(24, 32, 3), dtype=np.uint8)
    depth = rng.uniform(0, 20, size=(9, 16)).astype(np.float32)
    return [CameraFrame(123456789, "rgb", 32, 24, rgb), CameraFrame(2 ** 40 + 5, "depth", 16, 9,
                                                                      depth),
            CameraFrame.from_image(0, rgb[:5, :7].copy())]


def test_frame_round_trip_single_and_streamed():
    frames = sample_frames()
    blobs = [encode_frame(f) for f in frames]
    assert blobs[0][:4] == b"MVRF" and len(blobs[0]) == 24 + 32 * 24 * 3
    assert len(blobs[1]) == 24 + 16 * 9 * 4
    for f, b in zip(frames, blobs):
        g = decode_frame(b)
        assert (g.time_us, g.kind, g.width_px, g.height_px) == (f.time_us, f.kind, f.width_px,
                                                                f.height_px)
        assert g.data.dtype == f.data.dtype and np.array_equal(g.data, f.data)
    stream = b"".join(blobs)
    rng = np.random.default_rng(3)
    dec, got, i = FrameDecoder(), [], 0
    while i < len(stream):
        n = int(rng.integers(1, 700))
        got += dec.feed(stream[i:i + n])
        i += n
    assert len(got) == 3 and dec.buffered_bytes == 0
    assert all(np.array_equal(a.data, b.data) and a.time_us == b.time_us
               for a, b in zip(got, frames))
    assert len(FrameDecoder().feed(stream)) == 3  # all at once


def test_header_layout_is_little_endian():
    f = sample_frames()[1]
    blob = encode_frame(f)
    assert blob[4] == 1 and blob[5] == 2  # version, kind = depth
    assert int.from_bytes(blob[8:10], "little") == 16 and int.from_bytes(blob[10:12],
                                                                         "little") == 9
    assert int.from_bytes(blob[12:20], "little") == f.time_us
    assert int.from_bytes(blob[20:24], "little") == 16 * 9 * 4
    assert np.frombuffer(blob[24:], "<f4")[0] == f.data[0, 0]


@pytest.mark.parametrize("offset,value", [(0, b"X"), (4, b"\x09"), (5, b"\x07"), (6, b"\x01"),
                                          (8, b"\x00\x00"), (20, b"\x01\x00\x00\x00")])
def test_corrupted_header_raises(offset, value):
    blob = bytearray(encode_frame(sample_frames()[0]))
    blob[offset:offset + len(value)] = value
    with pytest.raises(FrameFormatError):
        decode_frame(bytes(blob))
    dec = FrameDecoder()
    with pytest.raises(FrameFormatError):
        dec.feed(bytes(blob[:10]) + bytes(blob[10:]))
    with pytest.raises(FrameFormatError):  # stays failed
        dec.feed(encode_frame(sample_frames()[0]))


def test_truncated_and_bad_frames():
    blob = encode_frame(sample_frames()[0])
    with pytest.raises(FrameFormatError):
        decode_frame(blob[:-1])
    with pytest.raises(FrameFormatError):
        decode_frame(blob[:10])
    assert FrameDecoder().feed(blob[:-1]) == []  # incomplete, not an error
    with pytest.raises(ValueError):
        CameraFrame(0, "rgb", 4, 4, np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError):
        CameraFrame(0, "ir", 4, 4, np.zeros((4, 4), np.float32))
    assert issubclass(FrameFormatError, ValueError)


def test_attitude_quaternion_matches_frames_module():
    """The renderer uses missions.frames' body->world convention: yaw 90 deg looks east."""
    m = CameraModel.rgb()
    r_wc, _ = camera_pose(m, np.zeros(3), euler_to_quat(0.0, 0.0, math.radians(90.0)))
    assert r_wc[:, 2] == pytest.approx(quat_to_rotmat(euler_to_quat(0, 0, math.pi / 2))[:, 0])
    assert r_wc[:, 2] == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)
