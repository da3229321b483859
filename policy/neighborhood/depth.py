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

One pixel per block is 7.2 rows apart at 20 of 144 rows: a random drone (0.6 m across, about
128 px / distance tall) falls between two sampled rows from about 10 m on, and blinks in
and out of the image as the camera pitches. ``pooling="rowmin"`` keeps one column per block
(2.56 px apart: the drone spans one up to 30 m) and reads ``pool_rows`` rows in each block,
the nearest of them being the block's value: with 3 rows (2.4 px apart) the drone is seen
out to the camera's 20 m range, for 3 x 2,000 rays (:func:`sample_pixels`,
:func:`min_rows`).
"""
from __future__ import annotations

import numpy as np

from sitl.camera import CameraModel, DepthRenderer
from sitl.world import World


def sample_pixels(model: CameraModel, out_h: int, out_w: int,
                  rows_per_block: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Rows (out_h * rows_per_block,) and columns (out_w,) of the full-resolution pixels of an
    ``out_h x out_w`` grid of blocks: the column under each block's centre, and
    ``rows_per_block`` rows evenly spread in each block (its centre row when 1), block by
    block from the top."""
    n = out_h * rows_per_block
    rows = ((np.arange(n) + 0.5) * model.height_px / n).astype(int)
    cols = ((np.arange(out_w) + 0.5) * model.width_px / out_w).astype(int)
    return rows, cols


def min_rows(depth: np.ndarray, rows_per_block: int) -> np.ndarray:
    """Depths at the rows of :func:`sample_pixels` (out_h * k, w) -> the nearest of each
    block's ``k`` rows (out_h, w)."""
    d = np.asarray(depth)
    k = int(rows_per_block)
    return d.reshape(d.shape[0] // k, k, d.shape[1]).min(axis=1)


def sample_depth(frame_m: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """A full depth frame (H, W) read at the sampled pixels: (len(rows), len(cols))."""
    return np.asarray(frame_m)[np.ix_(rows, cols)]


class SampledDepthRenderer(DepthRenderer):
    """:class:`sitl.camera.DepthRenderer` restricted to the pixels ``rows x cols``: the same
    rays, kernels and clipping, so each value equals the full frame's at that pixel."""

    def __init__(self, world: World, model: CameraModel, rows: np.ndarray, cols: np.ndarray):
        super().__init__(world, model, rows, cols)
