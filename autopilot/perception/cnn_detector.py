"""CNN gate detector: GateNet (:mod:`policy.detector.model`) behind the classical detector's
interface.

:meth:`CnnGateDetector.detect` takes the same (240, 320, 3) uint8 BGR frame as
:func:`autopilot.perception.gate_detector.detect_gates` and returns the same
:class:`GateDetection` records, largest first: ``corners_px`` the regressed outer corners of
the frame (top-left, top-right, bottom-right, bottom-left, continuous pixels), ``area_px`` the
area of that quad, ``complete`` False when the box touches the image border (the corners are
then a guess beyond the image: do not measure the gate with them), ``opening_px`` the
opening's corners when the refinement below found them, else None (the network does not fit
the opening; :func:`locate_gate` then uses the outer corners and the bars' thickness). The
records are :class:`CnnGateDetection`, which adds the network's ``score`` and its ``box_px``
(both after the box refinement below when it is on).

Box refinement (on by default): each edge of a network box moves to the edge of the
gate-colour pixels inside a window round it (:func:`snap_box`) where the two are within a fifth
of the box's size (at least 2 px); an edge of a hidden or clipped part keeps the network's
guess. The snapped boxes then go through soft-NMS (:func:`policy.detector.model.soft_nms`),
so a second box on one gate ranks low instead of counting as a gate (held-out, committed
weights: mAP@0.5 0.938 -> 0.946, mAP@0.5:0.95 0.653 -> 0.718; rescored below: 0.959 and
0.771, ``bench/bench_detector.py``).

Box rescoring (on by default, where the checkpoint holds a rescorer): a small perceptron
trained on the detector's own output on rendered training frames
(:mod:`autopilot.perception.rescore`, ``python -m policy.detector.rescore``) replaces each
final box's score by the probability that it is a gate, from what the heat map cannot see:
whether gate pixels line all four sides, whether the quad fit agrees, how it overlaps the
frame's other boxes. It changes the ranking only, never the boxes; ``VIS_CNN_SCORE`` still
thresholds the network's score, before it.

Corner refinement (on by default): inside a window round each box, the classical quad fit
is run; where it finds one gate whose outline agrees with the box (IoU >= 0.7, not touching
the window), its corners and opening replace the regressed corners (held-out median corner
error 0.85 px against the network's own 1.5 px, ``bench/bench_detector.py``), and
``corners_fit`` is True; elsewhere the regressed corners stay and ``corners_fit`` is False
(the gate-map refiner does not locate such a record: a low-scored phantom box between two
nested gates, located by PnP on its guessed corners, once put a gate 8 m short). The network
decides *what* is a gate; the colour mask only sharpens *where* its box and corners are.

Which detector a navigator uses is the parameter ``VIS_DETECTOR`` (0 classical, 1 CNN):
:func:`gate_detector` returns the callable for a parameter store. The weights are
``policy/weights/detector/gate_cnn.pt`` unless the environment's ``VIS_CNN_WEIGHTS`` names
another file.
Torch is imported only when a CNN detector is made. Inference runs on however many threads
torch has; the benchmarks (``bench/bench_detector.py``) use one.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from autopilot.params import ParamStore, declare
from autopilot.perception import gate_detector as classical
from autopilot.perception.gate_detector import GateDetection
from autopilot.perception.rescore import Rescorer, features

DEFAULT_WEIGHTS = (Path(__file__).resolve().parents[2] / "policy" / "weights" / "detector"
                   / "gate_cnn.pt")
BORDER_PX = 1  # as the classical detector
REFINE_PAD_PX = 4.0  # the window round a CNN box that the classical fit looks in
REFINE_MIN_IOU = 0.7  # the classical fit must agree this well with the CNN's box
SNAP_FRAC = 0.2  # snap_box moves an edge by at most this fraction of the box's longer side
SNAP_MIN_PX = 2.0  # ... or this many pixels, whichever is more
SNAP_MIN_IOU = 0.3  # and keeps the network's box if the snapped one overlaps it less
# the painter fills every pixel a gate's outline crosses: the true edge lies half a pixel
# inside the painted pixels' bounds on average (held-out labels: 0.4-0.5 px on each side)
SNAP_INSET_PX = 0.5
PRE_NMS_IOU = 0.7  # refined: the network's boxes NMS'd loosely, snapped, then soft-NMS'd
SOFT_NMS_IOU = 0.1  # (hard at 0.5): an overlap above this lowers the weaker box's score

VIS_DETECTOR = declare("VIS_DETECTOR", 0, min=0, max=1, is_int=True,
                       description="gate detector of vision navigators: 0 classical "
                                   "(colour, contours, quad fit), 1 CNN")
VIS_CNN_SCORE = declare("VIS_CNN_SCORE", 0.3, min=0.01, max=0.99,
                        description="CNN gate detector: lowest heat-map score reported")


class DetectorError(RuntimeError):
    """The CNN detector's weights are missing or not a GateNet checkpoint."""


@dataclass(frozen=True, eq=False)
class CnnGateDetection(GateDetection):
    score: float = 1.0  # 0..1: the rescorer's probability, else the heat-map peak (lowered
    # by soft-NMS where it overlaps)
    box_px: np.ndarray | None = None  # (4,) x0, y0, x1, y1 of the outer frame, image-clipped


def quad_area(q: np.ndarray) -> float:
    """Shoelace area of a quad (4, 2)."""
    x, y = q[:, 0], q[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2.0)


class CnnGateDetector:
    """GateNet loaded once; ``detect(bgr)`` per frame (3-4 ms of one core, refinement included)."""

    def __init__(self, weights: str | Path | None = None, score_threshold: float = 0.3,
                 refine: bool = True, rescore: bool = True):
        """``weights`` default: ``$VIS_CNN_WEIGHTS`` or ``policy/weights/detector/gate_cnn.pt``;
        ``refine``: boxes snapped, corners from the classical quad fit inside each box where
        it agrees; ``rescore`` (with ``refine``): the scores from the checkpoint's box
        rescorer where it has one (:mod:`autopilot.perception.rescore`)."""
        import torch  # noqa: F401  (only CNN users pay for torch)
        from policy.detector.model import load_model
        path = Path(weights or os.environ.get("VIS_CNN_WEIGHTS") or DEFAULT_WEIGHTS)
        try:
            self.model, self.meta = load_model(path)
        except (OSError, ValueError, RuntimeError, KeyError) as e:
            raise DetectorError(f"CNN gate detector: {e}") from None
        self.path = path
        self.score_threshold = float(score_threshold)
        self.refine = bool(refine)
        self.rescorer = None
        if refine and rescore and self.meta.get("rescorer") is not None:
            try:
                self.rescorer = Rescorer(self.meta["rescorer"])
            except ValueError as e:
                raise DetectorError(f"CNN gate detector: {path}: {e}") from None

    def raw(self, bgr: np.ndarray, score_threshold: float | None = None,
            nms_iou: float = 0.5) -> dict:
        """The decoded network output of one frame: ``boxes`` (K, 4), ``scores`` (K,),
        ``corners`` (K, 4, 2), best score first."""
        import torch
        from policy.detector.model import batch_tensor, decode
        thr = self.score_threshold if score_threshold is None else score_threshold
        with torch.inference_mode():
            out = self.model(batch_tensor(self.model.to_input(bgr)[None]))
        return decode(out, score_threshold=thr, nms_iou=nms_iou)[0]

    def detect(self, bgr: np.ndarray, score_threshold: float | None = None
               ) -> list[CnnGateDetection]:
        """Gates in a 320 x 240 BGR frame, largest first (see the module doc)."""
        from autopilot.perception.gate_detector import order_corners
        from policy.detector.model import soft_nms
        thr = self.score_threshold if score_threshold is None else float(score_threshold)
        r = self.raw(bgr, thr, PRE_NMS_IOU if self.refine else 0.5)
        h, w = bgr.shape[:2]
        out = []
        if self.refine and len(r["boxes"]):
            mask = classical.gate_mask(bgr)
            boxes = np.array([snap_box(mask, b) for b in r["boxes"]])
            keep, scores = soft_nms(boxes, r["scores"], 0.5, SOFT_NMS_IOU)
            r = {"boxes": boxes[keep], "scores": scores, "corners": r["corners"][keep]}
        parts = []
        for box, corners in zip(r["boxes"], r["corners"]):
            complete = bool(box[0] >= BORDER_PX and box[1] >= BORDER_PX
                            and box[2] <= w - BORDER_PX and box[3] <= h - BORDER_PX)
            q, opening, fitted = order_corners(corners), None, False
            if self.refine:
                fit = refine_in_box(bgr, box)
                if fit is not None:
                    q, opening, fitted = fit.corners_px, fit.opening_px, True
            parts.append((q, complete, opening, fitted))
        scores = r["scores"]
        if self.rescorer is not None and parts:
            scores = self.rescorer(features(mask, r["boxes"], scores,
                                            np.array([p[3] for p in parts]),
                                            np.array([p[1] for p in parts])))
        for (q, complete, opening, fitted), box, score in zip(parts, r["boxes"], scores):
            out.append(CnnGateDetection(q, quad_area(q), complete, opening, corners_fit=fitted,
                                        score=float(score), box_px=box.copy()))
        out.sort(key=lambda d: -d.area_px)
        return out

    __call__ = detect


def snap_box(mask: np.ndarray, box: np.ndarray, snap_frac: float = SNAP_FRAC,
             min_px: float = SNAP_MIN_PX, min_iou: float = SNAP_MIN_IOU,
             inset_px: float = SNAP_INSET_PX) -> np.ndarray:
    """A CNN box ``x0, y0, x1, y1`` with its edges moved to the gate-colour pixels'.

    In a window round the box (a fifth of its size, at least 2 px), the connected components
    of ``mask`` (:func:`~autopilot.perception.gate_detector.gate_mask` of the frame) lying at
    least half inside the box are the gate; each edge of their bounding box (pixel bounds,
    ``inset_px`` inside) replaces the network's edge when it is within
    ``max(min_px, snap_frac * side)`` of it and does not touch the window (there the gate
    goes on beyond it). The network's box is kept if nothing is found or the result overlaps
    it by less than ``min_iou``."""
    h, w = mask.shape
    bx0, by0, bx1, by1 = (float(v) for v in box)
    side = max(bx1 - bx0, by1 - by0)
    pad = max(2.0, 0.2 * side)
    x0, y0 = max(int(bx0 - pad), 0), max(int(by0 - pad), 0)
    x1, y1 = min(math.ceil(bx1 + pad), w), min(math.ceil(by1 + pad), h)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return box
    k, _, st, _ = cv2.connectedComponentsWithStats(mask[y0:y1, x0:x1], connectivity=8)
    u = None  # bounds of the components at least half inside the box (plain floats: fast)
    for cx, cy, cw, ch, _ in st[1:].tolist():
        cx0, cy0, cx1, cy1 = cx + x0, cy + y0, cx + cw + x0, cy + ch + y0
        iw = min(cx1, bx1) - max(cx0, bx0)
        ih = min(cy1, by1) - max(cy0, by0)
        if iw > 0 and ih > 0 and iw * ih >= 0.5 * cw * ch:
            u = [cx0, cy0, cx1, cy1] if u is None else \
                [min(u[0], cx0), min(u[1], cy0), max(u[2], cx1), max(u[3], cy1)]
    if u is None:
        return box
    at_window = (u[0] <= x0 and x0 > 0, u[1] <= y0 and y0 > 0,
                 u[2] >= x1 and x1 < w, u[3] >= y1 and y1 < h)
    # an edge at the image border is the clipped box's edge itself
    u = [u[0] + inset_px * (u[0] > 0), u[1] + inset_px * (u[1] > 0),
         u[2] - inset_px * (u[2] < w), u[3] - inset_px * (u[3] < h)]
    tol = max(min_px, snap_frac * side)
    old = (bx0, by0, bx1, by1)
    n0, n1, n2, n3 = (u[e] if abs(u[e] - old[e]) <= tol and not at_window[e] else old[e]
                      for e in range(4))
    inter = max(min(n2, bx1) - max(n0, bx0), 0.0) * max(min(n3, by1) - max(n1, by0), 0.0)
    union = (n2 - n0) * (n3 - n1) + (bx1 - bx0) * (by1 - by0) - inter
    if union <= 0 or inter < min_iou * union:
        return box
    return np.array([n0, n1, n2, n3])


def refine_in_box(bgr: np.ndarray, box: np.ndarray, min_iou: float = REFINE_MIN_IOU
                  ) -> GateDetection | None:
    """The classical detector's quad (and opening) inside a CNN box, in frame pixels, if
    exactly what the box shows: the fit's bounding box within ``min_iou`` of the box, the
    quad not touching the window's edge. Sub-pixel corners where the colour mask is clean;
    None where it is not (a gate partly hidden, two gates overlapping, a clipped gate)."""
    from policy.detector.metrics import box_iou
    h, w = bgr.shape[:2]
    pad = max(REFINE_PAD_PX, 0.15 * max(box[2] - box[0], box[3] - box[1]))
    x0, y0 = max(int(box[0] - pad), 0), max(int(box[1] - pad), 0)
    x1, y1 = min(int(np.ceil(box[2] + pad)), w), min(int(np.ceil(box[3] + pad)), h)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return None
    best, best_iou = None, min_iou
    for d in classical.detect_gates(np.ascontiguousarray(bgr[y0:y1, x0:x1])):
        if not d.complete:  # touches the window: not the whole gate
            continue
        q = d.corners_px
        fit = np.array([q[:, 0].min(), q[:, 1].min(), q[:, 0].max(), q[:, 1].max()])
        iou = float(box_iou(fit + [x0, y0, x0, y0], box)[0, 0])
        if iou > best_iou:
            best, best_iou = d, iou
    if best is None:
        return None
    off = np.array([x0, y0], dtype=float)
    return GateDetection(best.corners_px + off, best.area_px, True,
                         None if best.opening_px is None else best.opening_px + off)


_DEFAULT: CnnGateDetector | None = None


def default_detector() -> CnnGateDetector:
    """The process's shared detector with the default weights (loaded on first use)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = CnnGateDetector()
    return _DEFAULT


def detect_gates(bgr: np.ndarray, score_threshold: float | None = None) -> list[GateDetection]:
    """The classical :func:`~autopilot.perception.gate_detector.detect_gates`'s twin: the
    shared CNN detector on one frame (default threshold ``VIS_CNN_SCORE``'s default)."""
    return default_detector().detect(bgr, score_threshold)


def gate_detector(params: ParamStore | None = None) -> Callable[[np.ndarray], list[GateDetection]]:
    """The detector ``VIS_DETECTOR`` selects: ``bgr -> [GateDetection, ...]`` largest first."""
    if params is None or int(params[VIS_DETECTOR]) == 0:
        return classical.detect_gates
    det = default_detector()
    thr = float(params[VIS_CNN_SCORE])
    return lambda bgr: det.detect(bgr, thr)
