"""Labelled gate frames rendered by the SITL's own RGB camera.

Each frame is what :class:`sitl.camera.RgbRenderer` shows from a pose sampled along and around
a course (approaching a gate from near or far, off-axis, flying between two gates, or anywhere
inside the fence looking anywhere), with the random drones moved on. The labels are computed
from the *true* gate geometry through the same camera model, never from the pixels:

* ``boxes`` (M, 4) ``x0, y0, x1, y1`` continuous pixels: the image-clipped bounding box of the
  gate's outer frame (the solid ``(w + 2t) x (h + 2t) x t`` box, cut at the near plane), so
  every pixel the renderer paints for that gate lies inside it;
* ``corners`` (M, 4, 2): the outer corners of the frame's mid-plane, in image order top-left,
  top-right, bottom-right, bottom-left (:func:`order_corners`, as the classical detector
  reports them); NaN when a corner is behind the camera;
* ``opening`` (M, 4, 2): the opening's corners, same order;
* ``visible_px`` (M,): pixels of that gate in the rendered frame (a second render of the same
  mesh with one colour per gate; houses, trees and drones hide what they hide in the image);
* ``visible_box_px`` (M, 4): the bounding box of those pixels;
* ``ignore`` (M,): seen, but too little to count either way in the evaluation: fewer than
  ``MIN_VISIBLE_PX`` pixels, or mostly hidden (the visible pixels' box covers less than
  ``MIN_SHOWN_FRAC`` of the label box: a house in front, or most of the frame behind the
  camera, where the box of the projection is not what the image shows);
  ``complete`` (M,): the box does not touch the image border.

Splits: ``train`` draws poses with seed ``SPLIT_SEEDS['train']`` on every course but
``HELDOUT_COURSE``; ``heldout`` draws with another seed on every course, the held-out one
included. Stored as one compressed ``.npz`` per split (``runs/`` is ignored by git)::

    python -m policy.detector.dataset --out runs/gate_dataset --frames 12000 --split train
    python -m policy.detector.dataset --out runs/gate_dataset --frames 1500 --split heldout
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from autopilot.perception.gate_detector import order_corners
from missions.course import (Course, CourseError, Obstacle, RandomDrones, Region, load_course,
                             shipped_courses)
from missions.frames import euler_to_quat
from sitl.camera import CameraModel, RgbRenderer, camera_pose, merge_meshes, replicate_mesh
from sitl.world import World, gate_corners, gate_frame

MIN_VISIBLE_PX = 20  # a gate with fewer painted pixels is neither a target nor a false alarm
MIN_SHOWN_FRAC = 0.5  # nor is one whose painted pixels span less of its box than this
BORDER_PX = 1  # as the classical detector: a box this close to the border is not complete
MOUNT_PITCHES_DEG = (0.0, 10.0, 20.0, 30.0)  # camquad 0, racer5 20
HELDOUT_COURSE = "track11-test"
SPLIT_SEEDS = {"train": 0, "heldout": 1_000_003}
# the solid's 8 corners are indexed 4 * ix + 2 * iy + iz; an edge joins indices one bit apart
_EDGES = [(a, a | b) for a in range(8) for b in (1, 2, 4) if not a & b]


class DatasetError(ValueError):
    """A dataset file is missing or malformed, or a request cannot be met."""


# =========================================================================== gate geometry
def frame_solid_corners(gate) -> np.ndarray:
    """(8, 3) NED corners of the box enclosing a gate's frame (bars included)."""
    rot = gate_frame(gate)
    c = np.asarray(gate.center_ned_m, dtype=float)
    half = np.array([gate.thickness_m / 2, gate.width_m / 2 + gate.thickness_m,
                     gate.height_m / 2 + gate.thickness_m])
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                     dtype=float)
    return c + (signs * half) @ rot.T


def outer_corners(gate) -> np.ndarray:
    """(4, 3) outer corners of the frame's mid-plane (flight view TL, TR, BR, BL)."""
    rot = gate_frame(gate)
    c = np.asarray(gate.center_ned_m, dtype=float)
    hw, hh = gate.width_m / 2 + gate.thickness_m, gate.height_m / 2 + gate.thickness_m
    r, d = rot[:, 1], rot[:, 2]
    return np.array([c - r * hw - d * hh, c + r * hw - d * hh, c + r * hw + d * hh,
                     c - r * hw + d * hh])


def solid_box_px(model: CameraModel, corners8: np.ndarray, r_wc: np.ndarray,
                 origin: np.ndarray) -> np.ndarray | None:
    """Image-clipped bounding box ``(x0, y0, x1, y1)`` of a convex solid given by its 8 box
    corners, cut at the near plane; None when nothing of it is in the image."""
    pc = (corners8 - origin) @ r_wc
    near = model.near_m
    pts = [p for p in pc if p[2] >= near]
    for a, b in _EDGES:
        za, zb = pc[a, 2], pc[b, 2]
        if (za >= near) != (zb >= near):
            pts.append(pc[a] + (near - za) / (zb - za) * (pc[b] - pc[a]))
    if not pts:
        return None
    p = np.array(pts)
    u = model.fx * p[:, 0] / p[:, 2] + model.cx
    v = model.fy * p[:, 1] / p[:, 2] + model.cy
    x0, x1 = max(u.min(), 0.0), min(u.max(), float(model.width_px))
    y0, y1 = max(v.min(), 0.0), min(v.max(), float(model.height_px))
    if x1 <= x0 or y1 <= y0:
        return None
    return np.array([x0, y0, x1, y1])


def project_quad(model: CameraModel, pts_ned: np.ndarray, r_wc: np.ndarray,
                 origin: np.ndarray) -> np.ndarray:
    """(4, 3) world points -> (4, 2) pixels in image order; all NaN if one is behind."""
    pc = (pts_ned - origin) @ r_wc
    if np.any(pc[:, 2] < model.near_m):
        return np.full((4, 2), np.nan)
    uv = np.stack([model.fx * pc[:, 0] / pc[:, 2] + model.cx,
                   model.fy * pc[:, 1] / pc[:, 2] + model.cy], axis=1)
    return order_corners(uv)


# =========================================================================== rendering
class GateIdRenderer(RgbRenderer):
    """The RGB renderer's painter with one flat colour per gate: pixel value ``i + 1`` where
    gate ``i`` is the nearest surface, 255 for any other object, 0 for sky and ground."""

    def __init__(self, world: World, model: CameraModel | None = None):
        super().__init__(world, model)
        n_gate_faces = 24 * len(world.course.gates)  # World puts the 4 bars of each gate first
        ids = tuple((f // 24 + 1, 0, 0) if f < n_gate_faces else (255, 0, 0)
                    for f in range(self._static.n_faces))
        self._static = replace(self._static, colours=ids)
        self._drone_template = replace(self._drone_template,
                                       colours=((255, 0, 0),) * self._drone_template.n_faces)

    def render_ids(self, position_ned_m, quat_wxyz) -> np.ndarray:
        """(H, W) uint8 gate index + 1 of every pixel."""
        r_wc, origin = camera_pose(self.model, position_ned_m, quat_wxyz)
        img = np.zeros((self.model.height_px, self.model.width_px, 3), np.uint8)
        mesh = self._static
        drones = self.world.drones.positions_ned_m
        if len(drones):
            mesh = merge_meshes(mesh, replicate_mesh(self._drone_template, drones))
        if mesh.n_faces:
            self._paint(img, mesh, r_wc, origin)
        return img[:, :, 0]


@dataclass(frozen=True, eq=False)
class FrameLabels:
    """Labels of one frame, one row per gate with a box in the image (see module doc)."""
    gate_index: np.ndarray  # (M,) int
    boxes_px: np.ndarray  # (M, 4) x0, y0, x1, y1
    corners_px: np.ndarray  # (M, 4, 2)
    opening_px: np.ndarray  # (M, 4, 2)
    visible_px: np.ndarray  # (M,) int
    visible_box_px: np.ndarray  # (M, 4)
    ignore: np.ndarray  # (M,) bool
    complete: np.ndarray  # (M,) bool


def label_frame(course: Course, model: CameraModel, ids: np.ndarray, position_ned_m,
                quat_wxyz) -> FrameLabels:
    """Labels of the frame seen from a pose, from the true gates and the id image."""
    r_wc, origin = camera_pose(model, position_ned_m, quat_wxyz)
    counts = np.bincount(ids.ravel(), minlength=256)
    rows = []
    for i, gate in enumerate(course.gates):
        visible = int(counts[i + 1])
        box = solid_box_px(model, frame_solid_corners(gate), r_wc, origin)
        if box is None or visible == 0:
            continue
        complete = bool(box[0] >= BORDER_PX and box[1] >= BORDER_PX
                        and box[2] <= model.width_px - BORDER_PX
                        and box[3] <= model.height_px - BORDER_PX)
        r, c = np.nonzero(ids == i + 1)
        vbox = np.array([c.min(), r.min(), c.max() + 1, r.max() + 1], dtype=float)
        shown = _area(vbox) / max(_area(box), 1e-9)
        rows.append((i, box, project_quad(model, outer_corners(gate), r_wc, origin),
                     project_quad(model, gate_corners(gate), r_wc, origin), visible, vbox,
                     visible < MIN_VISIBLE_PX or shown < MIN_SHOWN_FRAC, complete))
    if not rows:
        return FrameLabels(np.zeros(0, int), np.zeros((0, 4)), np.zeros((0, 4, 2)),
                           np.zeros((0, 4, 2)), np.zeros(0, int), np.zeros((0, 4)),
                           np.zeros(0, bool), np.zeros(0, bool))
    return FrameLabels(*(np.array(col) for col in zip(*rows)))


def _area(b: np.ndarray) -> float:
    return float((b[2] - b[0]) * (b[3] - b[1]))


# =========================================================================== poses
def sample_pose(course: Course, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A vehicle pose (NED position, quaternion w, x, y, z) near the course.

    55 %: looking at a gate from 0.7-28 m (log-uniform), up to 70 deg off its axis, mostly
    from the approach side; 30 %: between two consecutive gates, heading to the next; 15 %:
    anywhere in the fence, any heading. Roll +-35 deg, pitch -30..+15 deg, heading noise.
    """
    gates = course.gates
    u = rng.random()
    if u < 0.55 or len(gates) < 2:
        g = gates[rng.integers(len(gates))]
        c = np.asarray(g.center_ned_m, dtype=float)
        dist = math.exp(rng.uniform(math.log(0.7), math.log(28.0)))
        az = math.radians(g.yaw_deg) + rng.uniform(-1.2, 1.2) + (math.pi if rng.random() < 0.2
                                                                 else 0.0)
        pos = c - dist * np.array([math.cos(az), math.sin(az), 0.0])
        pos[2] = c[2] + rng.uniform(-2.0, 2.5) * min(1.0, dist / 3.0)
        look = c - pos
        yaw = math.atan2(look[1], look[0]) + rng.normal(0.0, 0.35)
    elif u < 0.85:
        k = int(rng.integers(len(gates) - 1 if course.laps == 1 else len(gates)))
        a = np.asarray(gates[k].center_ned_m, dtype=float)
        b = np.asarray(gates[(k + 1) % len(gates)].center_ned_m, dtype=float)
        pos = a + rng.uniform(0.0, 1.0) * (b - a) + rng.normal(0.0, [1.0, 1.0, 0.5])
        look = b - pos
        yaw = math.atan2(look[1], look[0]) + rng.normal(0.0, 0.25)
    else:
        pts = np.array([g.center_ned_m for g in gates])
        lo, hi = pts.min(axis=0) - 8.0, pts.max(axis=0) + 8.0
        pos = rng.uniform(lo, hi)
        pos[2] = -rng.uniform(0.5, 8.0)
        yaw = rng.uniform(-math.pi, math.pi)
    pos[2] = min(pos[2], -0.3)  # above the ground
    roll = rng.uniform(-0.6, 0.6)
    pitch = rng.uniform(-0.52, 0.26)
    return pos, euler_to_quat(roll, pitch, yaw)


def cluttered(course: Course, rng: np.random.Generator, n_obstacles: int = 10) -> Course:
    """The course with houses, trees, bushes and two random drones scattered round it, none
    within 4 m of a gate: backgrounds and occluders the shipped race courses do not have."""
    pts = np.array([g.center_ned_m for g in course.gates])
    lo, hi = pts.min(axis=0)[:2] - 12.0, pts.max(axis=0)[:2] + 12.0
    obs = []
    while len(obs) < n_obstacles:
        n, e = rng.uniform(lo, hi)
        if np.min(np.hypot(pts[:, 0] - n, pts[:, 1] - e)) < 4.0:
            continue
        kind = ("box", "cylinder", "sphere")[rng.integers(3)]
        if kind == "box":
            size = (rng.uniform(3, 10), rng.uniform(3, 10), rng.uniform(3, 8))
            obs.append(Obstacle("box", (n, e, -size[2] / 2), size, yaw_deg=rng.uniform(0, 90)))
        elif kind == "cylinder":
            h = rng.uniform(3, 8)
            obs.append(Obstacle("cylinder", (n, e, -h / 2), radius_m=rng.uniform(0.2, 0.6),
                                height_m=h))
        else:
            obs.append(Obstacle("sphere", (n, e, -rng.uniform(1, 5)),
                                radius_m=rng.uniform(0.8, 2)))
    region = Region(lo[0], hi[0], lo[1], hi[1])
    drones = RandomDrones(count=2, regions=(region,), altitude_m=float(rng.uniform(1.5, 4.0)),
                          seed=int(rng.integers(1 << 16)))
    return replace(course, obstacles=tuple(obs), random_drones=drones)


def split_courses(split: str, rng: np.random.Generator) -> list[Course]:
    """The split's courses (those with gates), each also in a cluttered variant."""
    if split not in SPLIT_SEEDS:
        raise DatasetError(f"unknown split {split!r} (train or heldout)")
    paths = shipped_courses()
    if split == "train":
        paths = [p for p in paths if p.stem != HELDOUT_COURSE]
    courses = [c for c in (load_course(p) for p in paths) if c.gates]
    return courses + [replace(cluttered(c, rng), name=c.name + "+clutter") for c in courses]


def render_split(split: str, n_frames: int, seed_offset: int = 0,
                 width_px: int = 320, height_px: int = 240, progress=None) -> dict:
    """Render ``n_frames`` labelled frames of a split; returns the arrays of the ``.npz``."""
    if n_frames < 1:
        raise DatasetError("need at least one frame")
    rng = np.random.default_rng(SPLIT_SEEDS[split] + seed_offset)
    courses = split_courses(split, rng)
    worlds = [World(c, seed=int(rng.integers(1 << 30))) for c in courses]
    renderers: dict = {}
    images = np.zeros((n_frames, height_px, width_px, 3), np.uint8)
    poses = np.zeros((n_frames, 7))
    pitch = np.zeros(n_frames)
    course_index = np.zeros(n_frames, int)
    keys = ("gate_index", "boxes_px", "corners_px", "opening_px", "visible_px",
            "visible_box_px", "ignore", "complete")
    lab = {k: [] for k in ("frame",) + keys}
    for n in range(n_frames):
        ci = int(rng.integers(len(courses)))
        mp = float(MOUNT_PITCHES_DEG[rng.integers(len(MOUNT_PITCHES_DEG))])
        world = worlds[ci]
        world.step(float(rng.uniform(0.0, 3.0)))  # the random drones move on
        key = (ci, mp)
        if key not in renderers:
            model = CameraModel.rgb(width_px=width_px, height_px=height_px, mount_pitch_deg=mp)
            renderers[key] = (RgbRenderer(world, model), GateIdRenderer(world, model))
        rgb, idr = renderers[key]
        pos, quat = sample_pose(courses[ci], rng)
        images[n] = rgb.render(pos, quat)
        fl = label_frame(courses[ci], rgb.model, idr.render_ids(pos, quat), pos, quat)
        poses[n, :3], poses[n, 3:] = pos, quat
        pitch[n], course_index[n] = mp, ci
        lab["frame"].append(np.full(len(fl.gate_index), n))
        for k in keys:
            lab[k].append(getattr(fl, k))
        if progress is not None and (n + 1) % 500 == 0:
            progress(n + 1)
    out = {k: np.concatenate(v) for k, v in lab.items()}
    out.update(images=images, poses=poses, mount_pitch_deg=pitch, course_index=course_index,
               course_names=np.array([c.name for c in courses]), split=np.array(split),
               hfov_deg=np.array(90.0))
    return out


def save(path: Path, arrays: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


def load(path: str | Path) -> dict:
    """A saved split as a dict of arrays (see :func:`render_split`)."""
    try:
        with np.load(path) as z:
            out = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise DatasetError(f"{path}: cannot read a gate dataset ({e})") from None
    missing = {"images", "frame", "boxes_px", "ignore"} - out.keys()
    if missing:
        raise DatasetError(f"{path}: not a gate dataset (missing {sorted(missing)})")
    return out


def frame_targets(data: dict, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (K, 4) and ignore flags (K,) of frame ``n`` of a loaded split."""
    sel = data["frame"] == n
    return data["boxes_px"][sel], data["ignore"][sel]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m policy.detector.dataset",
                                 description="Render labelled gate frames with the SITL camera.")
    ap.add_argument("--out", type=Path, default=Path("runs/gate_dataset"), help="folder")
    ap.add_argument("--frames", type=int, default=12000, help="frames to render")
    ap.add_argument("--split", default="train", help="train or heldout")
    ap.add_argument("--seed-offset", type=int, default=0, help="added to the split's seed")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    try:
        data = render_split(a.split, a.frames, a.seed_offset, progress=lambda k: print(
            f"{k} frames, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True))
        path = a.out / f"{a.split}.npz"
        save(path, data)
    except (DatasetError, CourseError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    kept = int((~data["ignore"]).sum())
    print(f"{path}: {a.frames} frames, {kept} gate boxes (+{int(data['ignore'].sum())} "
          f"ignored), {path.stat().st_size / 1e6:.1f} MB, {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
