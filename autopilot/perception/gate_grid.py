"""The actor network's input: a detected gate as a binary box mask pooled to a w x h grid.

Seed 000, Figure 2: "an array with the same size as the image is first initialized with zero,
and the region where the gate is detected is filled with value one. The array is divided into
width w and height h for averaging the value inside each of them." Here w = h = 5
(:data:`GRID_W`, :data:`GRID_H`): 25 numbers in [0, 1], row-major from the top-left cell.

The image is the *level view*: the detection's corners are carried from the real camera
(pitched up on the airframe, rolled and pitched with the vehicle) into a virtual camera of the
same intrinsics at the same place, looking along the vehicle's heading with no pitch or roll
(:func:`level_corners`). A gate's cell then depends on its bearing and elevation from the
vehicle only, not on how the vehicle happens to lean while it accelerates, so one network
serves every attitude. Frames: optical x right, y down, z forward; the level body frame is
forward, right, down (FRD with yaw only). Pixels continuous, centres at +0.5 (as
:mod:`sitl.camera`).
"""
from __future__ import annotations

import math

import numpy as np

from sitl.camera import CameraModel, camera_pose

GRID_W = GRID_H = 5
MIN_FORWARD_M = 0.05  # corner rays that do not point this far forward are not projected


def box_mask(box_px, width_px: int, height_px: int) -> np.ndarray:
    """float32 (H, W) mask: 1 inside the axis-aligned box ``(u0, v0, u1, v1)`` (continuous
    pixels, clipped to the image), 0 elsewhere. A pixel is inside when its centre is."""
    u0, v0, u1, v1 = box_px
    m = np.zeros((height_px, width_px), np.float32)
    c0, c1 = max(int(math.ceil(u0 - 0.5)), 0), min(int(math.floor(u1 - 0.5)) + 1, width_px)
    r0, r1 = max(int(math.ceil(v0 - 0.5)), 0), min(int(math.floor(v1 - 0.5)) + 1, height_px)
    if c1 > c0 and r1 > r0:
        m[r0:r1, c0:c1] = 1.0
    return m


def pool_grid(mask: np.ndarray, grid_w: int = GRID_W, grid_h: int = GRID_H) -> np.ndarray:
    """Average a (H, W) mask over a grid_h x grid_w grid of equal cells -> (grid_h * grid_w,)
    row-major. H and W need not be multiples of the grid: cell edges are ``floor(k * H / gh)``."""
    mask = np.asarray(mask, np.float32)
    h, w = mask.shape
    rows = (np.arange(grid_h + 1) * h) // grid_h
    cols = (np.arange(grid_w + 1) * w) // grid_w
    out = np.empty((grid_h, grid_w), np.float32)
    for i in range(grid_h):
        band = mask[rows[i]:rows[i + 1]]
        for j in range(grid_w):
            cell = band[:, cols[j]:cols[j + 1]]
            out[i, j] = float(cell.mean()) if cell.size else 0.0
    return out.reshape(-1)


def level_rotation(quat_wxyz) -> tuple[np.ndarray, float]:
    """(3, 3) rotation level-optical -> world for a vehicle of this attitude, and its yaw."""
    from missions.frames import quat_to_euler
    yaw = float(quat_to_euler(np.asarray(quat_wxyz, float))[2])
    c, s = math.cos(yaw), math.sin(yaw)
    # columns: optical x (right), y (down), z (forward) in NED
    return np.array([[-s, 0.0, c], [c, 0.0, s], [0.0, 1.0, 0.0]]), yaw


def level_corners(corners_px: np.ndarray, cam: CameraModel, quat_wxyz) -> np.ndarray | None:
    """A detection's corners (N, 2) in the real image -> the same rays in the level view;
    None when a ray does not point forward of the vehicle."""
    r_wc, _ = camera_pose(cam, np.zeros(3), quat_wxyz)
    r_wl, _ = level_rotation(quat_wxyz)
    uv = np.asarray(corners_px, float)
    rays = np.stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy,
                     np.ones(len(uv))], axis=1)
    lv = rays @ r_wc.T @ r_wl  # world, then level optical
    if np.any(lv[:, 2] < MIN_FORWARD_M * np.linalg.norm(lv, axis=1)):
        return None
    return np.stack([cam.fx * lv[:, 0] / lv[:, 2] + cam.cx,
                     cam.fy * lv[:, 1] / lv[:, 2] + cam.cy], axis=1)


def corners_box(corners_px: np.ndarray) -> tuple[float, float, float, float]:
    """The axis-aligned box ``(u0, v0, u1, v1)`` around corner points (what a detector's box
    is)."""
    c = np.asarray(corners_px, float)
    return float(c[:, 0].min()), float(c[:, 1].min()), float(c[:, 0].max()), float(c[:, 1].max())


def box_grid(box_px, cam: CameraModel) -> np.ndarray:
    """The network's input for one detected box: mask, then the 5 x 5 average (Figure 2)."""
    return pool_grid(box_mask(box_px, cam.width_px, cam.height_px))


def box_visible(box_px, cam: CameraModel) -> bool:
    u0, v0, u1, v1 = box_px
    return u1 > 0.0 and v1 > 0.0 and u0 < cam.width_px and v0 < cam.height_px


def gate_corners_ned(center_ned_m, yaw_rad: float, half_w_m: float,
                     half_h_m: float) -> np.ndarray:
    """(4, 3) outer corners of a vertical gate facing ``yaw_rad`` (its normal)."""
    c = np.asarray(center_ned_m, float)
    right = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    up = np.array([0.0, 0.0, -1.0])
    return np.array([c - half_w_m * right + half_h_m * up, c + half_w_m * right + half_h_m * up,
                     c + half_w_m * right - half_h_m * up, c - half_w_m * right - half_h_m * up])


def project_level(points_ned_m: np.ndarray, position_ned_m, yaw_rad: float,
                  cam: CameraModel) -> np.ndarray | None:
    """World points -> level-view pixels from a vehicle at ``position`` heading ``yaw``
    (the rendering that pre-training uses in place of a detector); None if any is behind."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    r_wl = np.array([[-s, 0.0, c], [c, 0.0, s], [0.0, 1.0, 0.0]])
    pc = (np.asarray(points_ned_m, float) - np.asarray(position_ned_m, float)) @ r_wl
    if np.any(pc[:, 2] < MIN_FORWARD_M):
        return None
    return np.stack([cam.fx * pc[:, 0] / pc[:, 2] + cam.cx,
                     cam.fy * pc[:, 1] / pc[:, 2] + cam.cy], axis=1)
