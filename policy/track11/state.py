"""Seed 004's state images: gate detections drawn onto a blank image (MSTM and MTTM).

Seed 004 (section 4.2.4-4.2.5) runs YOLOv7-tiny on the onboard image and draws the detected
boxes onto a black screen: the largest box only (MSTM, Maximum Single Target Method, Figure
15), or the two largest in two colours, the largest blue and the second pink (MTTM, Maximum
Two Target Method, Figure 17). That image is the policy's whole state.

Detections here, until the vision issue's CNN detector lands, are the SITL camera model's
projection (:mod:`sitl.camera`) of the TRUE outer corners of every gate frame: the box is
the bounding rectangle of the four projected corners, clipped to the image. Rules:

* a gate is detected only when all four outer corners lie in front of the camera
  (z-depth > ``near_m``); a frame the camera is passing through (corners beside or behind
  it) is not;
* the clipped box must cover at least ``autopilot.perception.gate_detector.MIN_AREA_PX``
  full-resolution pixels (the classical detector's threshold: a gate beyond about 20 m, or
  seen edge-on, is too small to find);
* gates do not occlude each other (the frames are thin bars; one seen through the opening
  of another stays detectable, as it is for a detector).

The boxes are drawn filled, straight at the low resolution: each low-resolution pixel gets
the fraction of its area the full-resolution box covers, which is what drawing at 320 x 240
and area-downsampling (``cv2.INTER_AREA``) gives. Channel 0 is the largest box (blue in
the paper), channel 1 the second (pink, MTTM only); the second is drawn first and the
largest over it, so where they overlap the largest wins. Images are uint8 (0-255),
``(N, C, H, W)`` with ``C`` = 1 (MSTM) or 2 (MTTM).

Two options of ours (:class:`StateSpec`; the defaults are the paper's): ``rank="height"``
takes the tallest boxes for the largest, and ``draw="quad"`` fills the quadrilateral of the
four projected outer corners instead of their box. Both are for a gate met from the side
(track11-test's gate 10 -> 0: the next gate 11 m away, 54 deg off its axis, the one behind
it seen square-on has the larger box but the smaller height).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.perception.gate_detector import MIN_AREA_PX
from sitl.camera import CameraModel

MSTM, MTTM = "mstm", "mttm"
STATE_CHANNELS = {MSTM: 1, MTTM: 2}
# What "largest" means: the box area (the paper's), or the box height (ours). The gates are
# upright and the camera level, so a box's height is the gate's size over its range whatever
# the angle it is seen at, while its width shrinks with the cosine of that angle: a near gate
# seen obliquely can have a smaller box than a farther one seen square-on.
RANKS = ("area", "height")
# What is drawn: the detection's box (the paper's), or the quadrilateral of the gate's four
# outer corners (ours). A box is the same for a gate turned left or right by the same angle;
# the quadrilateral's taper (the near side taller) says which way the gate faces.
DRAWN = ("box", "quad")
QUAD_SUBSAMPLES = 4  # lines per low-resolution pixel row, for the quadrilateral's coverage
# RGB colours of the paper's drawing, for pictures only (the policy sees the channels).
BLUE_RGB, PINK_RGB = (0, 0, 255), (255, 105, 180)


class StateError(ValueError):
    """An unknown state method or image size."""


@dataclass(frozen=True)
class StateSpec:
    """How the state image is made: ``method`` 'mstm' or 'mttm'; the low-resolution size;
    ``rank``: which detections are the largest (one of ``RANKS``); ``draw``: what is drawn
    of them (one of ``DRAWN``)."""
    method: str = MSTM
    height_px: int = 24
    width_px: int = 32
    rank: str = "area"
    draw: str = "box"

    def __post_init__(self):
        if self.method not in STATE_CHANNELS:
            raise StateError(f"unknown state {self.method!r} (expected mstm or mttm)")
        if self.rank not in RANKS:
            raise StateError(f"unknown state rank {self.rank!r} (expected area or height)")
        if self.draw not in DRAWN:
            raise StateError(f"unknown state drawing {self.draw!r} (expected box or quad)")
        if self.height_px < 2 or self.width_px < 2:
            raise StateError("state image must be at least 2 x 2")

    @property
    def channels(self) -> int:
        return STATE_CHANNELS[self.method]

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.channels, self.height_px, self.width_px)


def outer_corners(center: np.ndarray, right: np.ndarray, half_w: np.ndarray,
                  half_h: np.ndarray, thickness: np.ndarray) -> np.ndarray:
    """(G, 4, 3) outer corners of every frame (opening half sizes plus the bar width)."""
    down = np.array([0.0, 0.0, 1.0])
    hw, hh = half_w + thickness, half_h + thickness  # (G, 1)
    su = np.array([-1.0, 1.0, 1.0, -1.0])[None, :, None]
    sv = np.array([-1.0, -1.0, 1.0, 1.0])[None, :, None]
    return (center[:, None, :] + su * hw[:, :, None] * right[:, None, :]
            + sv * hh[:, :, None] * down[None, None, :])


def detect_boxes(model: CameraModel, corners_ned_m: np.ndarray, position_ned_m: np.ndarray,
                 yaw_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Detections of G gates by N level cameras.

    ``corners_ned_m`` (G, 4, 3); ``position_ned_m`` (N, 3); ``yaw_rad`` (N,) (the vehicle is
    taken level: a velocity-commanded multirotor at these speeds tilts a few degrees).
    Returns boxes (N, G, 4) ``(col0, row0, col1, row1)`` in continuous full-resolution
    pixels, clipped to the image, and their areas (N, G), 0 where not detected.
    """
    boxes, area, _ = detect_quads(model, corners_ned_m, position_ned_m, yaw_rad)
    return boxes, area


def detect_quads(model: CameraModel, corners_ned_m: np.ndarray, position_ned_m: np.ndarray,
                 yaw_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`detect_boxes`, and the projected outer corners (N, G, 4, 2) ``(col, row)``
    in full-resolution pixels, unclipped (meaningful where the area is not 0)."""
    n = len(position_ned_m)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    r_wb = np.zeros((n, 3, 3))
    r_wb[:, 0, 0], r_wb[:, 0, 1], r_wb[:, 1, 0], r_wb[:, 1, 1] = cy, -sy, sy, cy
    r_wb[:, 2, 2] = 1.0
    r_wc = r_wb @ model.camera_to_body()  # optical -> world, as sitl.camera.camera_pose
    origin = position_ned_m + r_wb @ np.asarray(model.mount_pos_frd_m, dtype=float)
    rel = corners_ned_m[None] - origin[:, None, None, :]  # (N, G, 4, 3)
    pc = np.einsum("ngkj,nji->ngki", rel, r_wc)  # world_to_camera: (p - o) @ R_wc
    z = pc[..., 2]
    front = (z > model.near_m).all(axis=2)  # (N, G)
    zs = np.where(z > model.near_m, z, 1.0)
    u = model.fx * pc[..., 0] / zs + model.cx
    v = model.fy * pc[..., 1] / zs + model.cy
    boxes = np.stack([np.clip(u.min(axis=2), 0, model.width_px),
                      np.clip(v.min(axis=2), 0, model.height_px),
                      np.clip(u.max(axis=2), 0, model.width_px),
                      np.clip(v.max(axis=2), 0, model.height_px)], axis=2)
    area = (boxes[..., 2] - boxes[..., 0]) * (boxes[..., 3] - boxes[..., 1])
    area = np.where(front & (area >= MIN_AREA_PX), area, 0.0)
    return boxes, area, np.stack([u, v], axis=3)


def largest_two(boxes: np.ndarray, area: np.ndarray, rank: str = "area"):
    """The largest and second-largest detection of each camera by ``rank`` (box area or
    height): boxes (N, 2, 4) and areas (N, 2) (area 0 where there is none), and their gate
    indices (N, 2)."""
    key = area if rank == "area" else np.where(area > 0, boxes[..., 3] - boxes[..., 1], 0.0)
    order = np.argsort(-key, axis=1, kind="stable")[:, :2]
    if order.shape[1] < 2:  # a course with one gate
        order = np.concatenate([order, order], axis=1)
    rows = np.arange(len(area))[:, None]
    top_area = area[rows, order]
    if area.shape[1] < 2:
        top_area = top_area * np.array([1.0, 0.0])
    return boxes[rows, order], top_area, order


def _coverage(lo: np.ndarray, hi: np.ndarray, cells: int, full: float) -> np.ndarray:
    """(N, cells): fraction of each low-resolution cell that the interval [lo, hi) (N,) of
    full-resolution pixels covers."""
    k = full / cells
    edges = np.arange(cells) * k
    cov = np.minimum(hi[:, None], edges + k) - np.maximum(lo[:, None], edges)
    return np.clip(cov / k, 0.0, 1.0)


def quad_coverage(quads: np.ndarray, height_px: int, width_px: int, full_h: float,
                  full_w: float, sub: int = QUAD_SUBSAMPLES) -> np.ndarray:
    """(N, H, W): the fraction of each low-resolution pixel inside the convex quadrilateral
    ``quads`` (N, 4, 2) (full-resolution ``(col, row)``, in order round the outline): on
    ``sub`` lines per pixel row the outline's span is exact, as :func:`_coverage` of it."""
    n = len(quads)
    ys = (np.arange(height_px * sub) + 0.5) * (full_h / (height_px * sub))  # (R,)
    a, b = quads[:, :, None, :], np.roll(quads, -1, axis=1)[:, :, None, :]  # (N, 4, 1, 2)
    y = ys[None, None, :]
    lo_y, hi_y = np.minimum(a[..., 1], b[..., 1]), np.maximum(a[..., 1], b[..., 1])
    crosses = (y >= lo_y) & (y < hi_y)  # (N, 4, R): the edge spans this line
    dy = np.where(hi_y > lo_y, b[..., 1] - a[..., 1], 1.0)
    x = a[..., 0] + (y - a[..., 1]) * (b[..., 0] - a[..., 0]) / dy
    left = np.where(crosses, x, np.inf).min(axis=1)  # (N, R)
    right = np.where(crosses, x, -np.inf).max(axis=1)
    right = np.where(right > left, right, left)  # no span: empty
    cov = _coverage(left.ravel(), right.ravel(), width_px, full_w)  # (N * R, W)
    return cov.reshape(n, height_px, sub, width_px).mean(axis=2)


def draw_state(spec: StateSpec, model: CameraModel, boxes: np.ndarray,
               area: np.ndarray, quads: np.ndarray | None = None) -> np.ndarray:
    """The state images (N, C, H, W) uint8 of the detections ``boxes`` (N, G, 4) with
    ``area`` (N, G) (0 = not detected); ``quads`` (N, G, 4, 2), the projected corners of
    :func:`detect_quads`, are needed for ``spec.draw`` 'quad'."""
    top, top_area, order = largest_two(boxes, area, spec.rank)
    n = len(boxes)
    img = np.zeros((n, spec.channels, spec.height_px, spec.width_px), np.float32)
    if spec.draw == "quad":
        if quads is None:
            raise StateError("the quad state needs the projected corners (detect_quads)")
        top_quads = quads[np.arange(n)[:, None], order]

    def fill(j: int, present: np.ndarray) -> np.ndarray:
        if spec.draw == "quad":
            cov = quad_coverage(top_quads[:, j], spec.height_px, spec.width_px,
                                model.height_px, model.width_px)
            return cov * present[:, None, None]
        b = top[:, j]
        cx = _coverage(b[:, 0], b[:, 2], spec.width_px, model.width_px)
        cy = _coverage(b[:, 1], b[:, 3], spec.height_px, model.height_px)
        return (cy[:, :, None] * cx[:, None, :]) * present[:, None, None]

    first = fill(0, top_area[:, 0] > 0)
    img[:, 0] = first
    if spec.method == MTTM:  # second drawn first, the largest painted over it
        img[:, 1] = fill(1, top_area[:, 1] > 0) * (1.0 - first)
    return np.round(img * 255.0).astype(np.uint8)


def to_rgb(state: np.ndarray) -> np.ndarray:
    """One state image (C, H, W) as the paper's picture (H, W, 3) RGB uint8: the largest
    box blue, the second pink, on black."""
    c, h, w = state.shape
    out = np.zeros((h, w, 3), np.float32)
    out += state[0, :, :, None] / 255.0 * np.array(BLUE_RGB, np.float32)
    if c > 1:
        out += state[1, :, :, None] / 255.0 * np.array(PINK_RGB, np.float32)
    return np.clip(out, 0, 255).astype(np.uint8)
