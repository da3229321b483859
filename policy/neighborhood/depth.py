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

from sitl.camera import CameraModel, DepthRenderer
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


class SampledDepthRenderer(DepthRenderer):
    """:class:`sitl.camera.DepthRenderer` restricted to the pixels ``rows x cols``: the same
    rays, kernels and clipping, so each value equals the full frame's at that pixel."""

    def __init__(self, world: World, model: CameraModel, rows: np.ndarray, cols: np.ndarray):
        super().__init__(world, model, rows, cols)
