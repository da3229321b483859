"""Rescoring the CNN gate detector's boxes: a small learned second stage.

The network's heat-map score says how gate-like a cell's surroundings look; it cannot tell a
real gate from a box that falls between a near gate and a far one seen through its opening,
or a second box on one gate, which look alike at the cell. What tells them apart is cheap to
measure once the boxes are known: whether gate-colour pixels line all four sides of the box,
whether the classical quad fit agrees with it, how it overlaps the frame's other boxes.
:func:`features` measures these for every final box of a frame; :class:`Rescorer`, a
two-layer perceptron (16 -> 32 -> 32 -> 1), turns them into the probability that the box
is a gate found at IoU >= 0.5 (half weight) and how tightly (the mean over the COCO IoU
thresholds 0.5 ... 0.95, half weight), the target of its binary cross-entropy training.

It is trained on the detector's own output on rendered *training* frames
(``python -m policy.detector.rescore``), never on the held-out frames it is judged on, and
is stored in the detector's checkpoint beside the network (its score distribution is the
network's). Without one in the checkpoint the scores stay the network's.
"""
from __future__ import annotations

import math

import numpy as np

N_FEATURES = 16
FEATURE_NAMES = ("score_logit", "corners_fit", "complete", "log2_side_px", "log_aspect",
                 "iou_with_better", "inside_better", "boxes_inside", "rank", "score_vs_best",
                 "mask_fill", "mask_centre", "side1", "side2", "side3", "side4")
BAND_FRAC = 0.2  # the band inside each side that must hold gate pixels: a fifth of the box,
BAND_MIN_PX = 2.0  # at least 2 px (the snapping window of cnn_detector.snap_box)


def side_support(mask: np.ndarray, box) -> tuple[list[float], float, float]:
    """For the box ``x0, y0, x1, y1`` on ``mask`` (uint8, non-zero on gate colour): the
    fraction of each side's length (top, bottom, left, right) with a mask pixel in the band
    just inside it (1.0 for a side on the image border, where the gate goes on beyond the
    frame), the mask's fill of the box, and its fill of the box's central half."""
    h, w = mask.shape
    x0, y0, x1, y1 = (float(v) for v in box)
    X0, Y0 = max(int(math.floor(x0)), 0), max(int(math.floor(y0)), 0)
    X1, Y1 = min(int(math.ceil(x1)), w), min(int(math.ceil(y1)), h)
    rh, rw = Y1 - Y0, X1 - X0
    if rw < 2 or rh < 2:
        return [1.0] * 4, 0.0, 0.0
    b = max(1, int(round(max(BAND_MIN_PX, BAND_FRAC * max(x1 - x0, y1 - y0)))))
    m = mask[Y0:Y1, X0:X1]
    nz = np.count_nonzero
    sides = [nz(m[:b].any(0)) / rw if y0 > 1 else 1.0,
             nz(m[-b:].any(0)) / rw if y1 < h - 1 else 1.0,
             nz(m[:, :b].any(1)) / rh if x0 > 1 else 1.0,
             nz(m[:, -b:].any(1)) / rh if x1 < w - 1 else 1.0]
    c = m[rh // 4:rh - rh // 4, rw // 4:rw - rw // 4]
    return sides, nz(m) / m.size, nz(c) / c.size if c.size else 0.0


def features(mask: np.ndarray, boxes: np.ndarray, scores: np.ndarray, fitted: np.ndarray,
             complete: np.ndarray) -> np.ndarray:
    """(K, N_FEATURES) float32 for a frame's K final boxes (see ``FEATURE_NAMES``): the
    network score's logit, the quad fit's agreement, whether the box is inside the image,
    its size and aspect, its overlap with better-scored boxes (IoU, and the share of it
    inside one), how many boxes lie inside it, its rank and score against the frame's best,
    the mask's fill of it and of its centre, and its four side supports, weakest first.
    (A frame has a few boxes: plain floats beat array calls here.)"""
    bl = np.asarray(boxes, dtype=float).reshape(-1, 4).tolist()
    sl = [float(v) for v in np.asarray(scores, dtype=float).reshape(-1)]
    n = len(bl)
    out = np.zeros((n, N_FEATURES), np.float32)
    if not n:
        return out
    area = [max(b[2] - b[0], 1e-3) * max(b[3] - b[1], 1e-3) for b in bl]
    best = max(sl)
    order = sorted(range(n), key=lambda k: -sl[k])
    rank = [0] * n
    for r, k in enumerate(order):
        rank[k] = r
    for i, (bi, si) in enumerate(zip(bl, sl)):
        iou_b = in_b = 0.0
        inside = 0
        for j, bj in enumerate(bl):
            if j == i:
                continue
            inter = max(min(bi[2], bj[2]) - max(bi[0], bj[0]), 0.0) * \
                max(min(bi[3], bj[3]) - max(bi[1], bj[1]), 0.0)
            if sl[j] > si:
                iou_b = max(iou_b, inter / (area[i] + area[j] - inter))
                in_b = max(in_b, inter / area[i])  # the share of this box in a better one
            inside += inter / area[j] > 0.8  # boxes mostly inside this one
        w, h = max(bi[2] - bi[0], 1e-3), max(bi[3] - bi[1], 1e-3)
        p = min(max(si, 1e-4), 1.0 - 1e-4)
        sides, fill, centre = side_support(mask, bi)
        out[i, :12] = (math.log(p / (1.0 - p)), float(fitted[i]), float(complete[i]),
                       math.log2(max(w, h)), math.log(w / h), iou_b, in_b, min(inside, 3),
                       min(rank[i], 10) / 10.0, si / best, fill, centre)
        out[i, 12:] = sorted(sides)
    return out


class Rescorer:
    """The perceptron's forward pass in numpy (a frame's few boxes: microseconds)."""

    def __init__(self, state: dict):
        try:
            self.mean = np.asarray(state["mean"], np.float32)
            self.std = np.asarray(state["std"], np.float32)
            self.layers = [(np.asarray(W, np.float32), np.asarray(c, np.float32))
                           for W, c in state["layers"]]
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"not a box rescorer ({e})") from None
        if self.mean.shape != (N_FEATURES,) or self.layers[0][0].shape[1] != N_FEATURES:
            raise ValueError(f"box rescorer: expects {N_FEATURES} features")

    def __call__(self, feats: np.ndarray) -> np.ndarray:
        """(K, N_FEATURES) -> (K,) probabilities."""
        x = (np.asarray(feats, np.float32) - self.mean) / self.std
        for i, (W, c) in enumerate(self.layers):
            x = x @ W.T + c
            if i < len(self.layers) - 1:
                np.maximum(x, 0.0, out=x)
        return 1.0 / (1.0 + np.exp(-x[:, 0].astype(float)))
