"""The depth camera at the policy's resolution: the SITL camera's rays at sampled pixels.

The policy sees a 20x100 depth image. With ``pooling="sample"`` (the default of
:func:`~policy.neighborhood.env.config_for_airframe`) that image is the SITL camera's 256x144
z-depth frame read at one pixel per block: the pixel under each block's centre
(:func:`sample_pixels`). The environment casts only those rays (:class:`SampledDepthRenderer`,
the SITL's :class:`sitl.camera.DepthRenderer` with its kernels, culling and clipping, on a
subset of its pixel rays), 2,000 instead of 36,864, and the navigator reads the same pixels
from the frames it receives, so training and flight see the same numbers. ``pooling="min"``
is :func:`sitl.camera.downsample_depth` of the full frame instead (the nearest depth of each
block), rendered in full.
"""
from __future__ import annotations

import numpy as np

from sitl.camera import (CameraModel, camera_pose, cast_primitive, primitive_record,
                         ray_ground, screen_rects)
from sitl.world import World


def sample_pixels(model: CameraModel, out_h: int, out_w: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows (out_h,) and columns (out_w,) of the full-resolution pixels under the centres of an
    ``out_h x out_w`` grid of blocks."""
    rows = ((np.arange(out_h) + 0.5) * model.height_px / out_h).astype(int)
    cols = ((np.arange(out_w) + 0.5) * model.width_px / out_w).astype(int)
    return rows, cols


def sample_depth(frame_m: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """A full depth frame (H, W) read at the sampled pixels: (len(rows), len(cols))."""
    return np.asarray(frame_m)[np.ix_(rows, cols)]


class SampledDepthRenderer:
    """:class:`sitl.camera.DepthRenderer` restricted to the pixels ``rows x cols``: the same
    rays, kernels and clipping, so each value equals the full frame's at that pixel."""

    def __init__(self, world: World, model: CameraModel, rows: np.ndarray, cols: np.ndarray):
        self.world, self.model = world, model
        self.rows, self.cols = np.asarray(rows), np.asarray(cols)
        x, y = model.pixel_rays()
        self._x, self._y = x[self.cols], y[self.rows]
        self._static = [primitive_record(p) for p in (*world.boxes, *world.cylinders,
                                                     *world.spheres)]
        self._static_corners = np.array([r[1] for r in self._static]).reshape(-1, 8, 3)

    def render(self, position_ned_m, quat_wxyz) -> np.ndarray:
        """(len(rows), len(cols)) float32 z-depth in metres from a vehicle pose."""
        m = self.model
        r_wc, origin = camera_pose(m, position_ned_m, quat_wxyz)
        xg, yg = self._x[None, :], self._y[:, None]
        down = r_wc[2, 0] * xg + r_wc[2, 1] * yg + r_wc[2, 2]
        depth = ray_ground(float(origin[2]), down)
        drones = [primitive_record(s) for s in self.world.drones.spheres()]
        records = self._static + drones
        if records:
            corners = self._static_corners
            if drones:
                corners = np.concatenate([corners, np.array([r[1] for r in drones])])
            rects = screen_rects(m, corners, r_wc, origin)
            # pixel rectangles [r0, r1) x [c0, c1) -> index ranges of the sampled pixels
            i0 = np.searchsorted(self.rows, rects[:, 0])
            i1 = np.searchsorted(self.rows, rects[:, 1])
            j0 = np.searchsorted(self.cols, rects[:, 2])
            j1 = np.searchsorted(self.cols, rects[:, 3])
            for k, (kind, _, params) in enumerate(records):
                a, b, c, d = int(i0[k]), int(i1[k]), int(j0[k]), int(j1[k])
                if a >= b or c >= d:
                    continue
                t = cast_primitive(kind, params, r_wc, origin, self._x[c:d][None, :],
                                   self._y[a:b][:, None])
                sub = depth[a:b, c:d]
                np.minimum(sub, t, out=sub)
        return np.minimum(depth, m.max_range_m).astype(np.float32)
