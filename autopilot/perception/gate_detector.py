"""Classical gate detector: HSV colour threshold -> outer contours -> convex quad fit.

Pure: an image in, detections out. Race gates are painted saturated orange (the SITL's
``Palette.gate``, BGR (0, 110, 255), hue 13 of OpenCV's 180); the threshold takes hue 4-24 at
saturation and value high enough that the sky, the ground and the shaded sides of houses stay
out. A gate is the outer boundary of an orange ring; its four corners come from the convex
hull simplified to a quadrilateral. Image coordinates are continuous pixels (column, row),
pixel centres at +0.5 (as :mod:`sitl.camera`).

The opening (the ring's hole) is fitted the same way when it is visible: its size is the
gate's nominal width and height, which a race mission carries, so it measures the gate
without knowing the bars' width.

A detection whose bounding box touches the image border is reported with ``complete`` False:
its quad is not the whole frame, so it must not be used to measure the gate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

HSV_LOW = (4, 140, 80)
HSV_HIGH = (24, 255, 255)
MIN_AREA_PX = 60.0  # smaller blobs (a gate beyond ~20 m) are too coarse to measure
BORDER_PX = 1
OUTER_OFFSET_PX = -0.5  # see detect_gates
OPENING_OFFSET_PX = 0.5
_EPSILONS = (0.02, 0.04, 0.06, 0.08)  # approxPolyDP tolerances tried, x the hull perimeter


@dataclass(frozen=True, eq=False)
class GateDetection:
    """One gate frame in an image. ``corners_px`` (4, 2): the frame's outer corners in image
    order top-left, top-right, bottom-right, bottom-left (continuous pixels)."""
    corners_px: np.ndarray
    area_px: float
    complete: bool  # the frame lies wholly inside the image
    opening_px: np.ndarray | None = None  # (4, 2) the opening's corners, same order, if seen
    corners_fit: bool = True  # corners fitted to the gate-colour pixels (False: regressed by a
    # network, too loose for PnP: a 1.6 m gate 12 m away is 21 px wide)

    @property
    def center_px(self) -> np.ndarray:
        """The perspective image of the frame's centre: where the diagonals cross."""
        return diagonal_intersection(self.corners_px)


def gate_mask(bgr: np.ndarray) -> np.ndarray:
    """uint8 mask (H, W), 255 where the pixel has the gates' colour."""
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    return cv2.inRange(hsv, HSV_LOW, HSV_HIGH)


def order_corners(pts: np.ndarray) -> np.ndarray:
    """Four points -> top-left, top-right, bottom-right, bottom-left (image rows grow down)."""
    pts = np.asarray(pts, dtype=float).reshape(4, 2)
    p = pts.tolist()  # four points: plain floats are four times faster than array calls
    cx = (p[0][0] + p[1][0] + p[2][0] + p[3][0]) / 4.0
    cy = (p[0][1] + p[1][1] + p[2][1] + p[3][1]) / 4.0
    # clockwise on screen from +x
    order = sorted(range(4), key=lambda i: math.atan2(p[i][1] - cy, p[i][0] - cx))
    sums = [p[i][0] + p[i][1] for i in order]
    start = sums.index(min(sums))  # top-left: smallest column + row
    return pts[order[start:] + order[:start]]


def diagonal_intersection(corners: np.ndarray) -> np.ndarray:
    """Where the diagonals TL-BR and TR-BL of a quad cross."""
    p0, p1, p2, p3 = np.asarray(corners, dtype=float)
    d1, d2 = p2 - p0, p3 - p1
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-9:
        return (p0 + p1 + p2 + p3) / 4.0
    t = ((p1[0] - p0[0]) * d2[1] - (p1[1] - p0[1]) * d2[0]) / den
    return p0 + t * d1


def _offset_quad(q: np.ndarray, d_px: float) -> np.ndarray:
    """Move each corner ``d_px`` outwards in column and row (inwards if negative), from the
    corners' mean. (Python floats, summed in numpy's order: the same bits as
    ``q + d_px * np.sign(q - q.mean(axis=0))`` at a fifth of the cost.)"""
    p = q.tolist()
    mx = (((p[0][0] + p[1][0]) + p[2][0]) + p[3][0]) / 4.0
    my = (((p[0][1] + p[1][1]) + p[2][1]) + p[3][1]) / 4.0

    def out(a: float, m: float) -> float:
        return a + d_px if a > m else (a - d_px if a < m else a)
    return np.array([[out(x, mx), out(y, my)] for x, y in p])


def _quad(contour: np.ndarray) -> np.ndarray | None:
    hull = cv2.convexHull(contour)
    peri = cv2.arcLength(hull, True)
    for eps in _EPSILONS:
        approx = cv2.approxPolyDP(hull, eps * peri, True)
        if len(approx) == 4:
            return approx.reshape(4, 2).astype(float)
        if len(approx) < 4:
            return None
    return None


def detect_gates(bgr: np.ndarray, min_area_px: float = MIN_AREA_PX) -> list[GateDetection]:
    """Every gate-coloured ring or blob with a quadrilateral outline, largest first."""
    if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
        raise ValueError(f"detect_gates needs an (H, W, 3) uint8 BGR image, got "
                         f"{bgr.dtype} {bgr.shape}")
    h, w = bgr.shape[:2]
    mask = gate_mask(bgr)
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    if hierarchy is None:
        return out
    links = hierarchy[0]
    for c, (_next, _prev, child, parent) in zip(contours, links):
        if parent != -1:
            continue  # a hole, not an outer boundary
        area = cv2.contourArea(c)
        if area < min_area_px:
            continue
        quad = _quad(c)
        if quad is None:
            continue
        x, y, bw, bh = cv2.boundingRect(c)
        complete = (x >= BORDER_PX and y >= BORDER_PX and x + bw <= w - BORDER_PX
                    and y + bh <= h - BORDER_PX)
        # contour vertices are pixel indices: their outer edges are at +0 / +1, the pixel
        # centres at +0.5; the outline runs through the boundary pixels' centres
        opening = None
        if child != -1:  # the largest hole is the opening
            holes, j = [], child
            while j != -1:
                holes.append(contours[j])
                j = links[j][0]
            hole = max(holes, key=cv2.contourArea)
            if cv2.contourArea(hole) >= min_area_px / 4:
                q = _quad(hole)
                opening = None if q is None else order_corners(_offset_quad(q + 0.5, OPENING_OFFSET_PX))
        out.append(GateDetection(order_corners(_offset_quad(quad + 0.5, OUTER_OFFSET_PX)), float(area),
                                 complete, opening))
    out.sort(key=lambda d: -d.area_px)
    return out
