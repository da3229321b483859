"""COCO-style average precision of one object class (the gate).

For each IoU threshold, detections of every image are matched greedily in order of falling
score to the unmatched ground-truth box of highest IoU (at least the threshold); a detection
that matches nothing but an *ignored* box (a gate seen by too few pixels) is dropped rather
than counted false. Over all images, the detections sorted by score give precision p and
recall r; the precision envelope ``p_interp(r) = max_{r' >= r} p(r')`` is sampled at the 101
recall points ``0, 0.01, ..., 1`` (0 beyond the largest recall reached) and averaged:
``AP = mean_k p_interp(k / 100)`` (Lin et al. 2014, COCO; ``pycocotools`` ``accumulate``).
mAP@0.5:0.95 averages AP over the IoU thresholds ``0.50, 0.55, ..., 0.95``; with one class,
mAP is the class's AP. Boxes are ``x0, y0, x1, y1`` in continuous pixels.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COCO_IOUS = tuple(np.round(np.arange(0.5, 0.951, 0.05), 2))
RECALL_POINTS = np.linspace(0.0, 1.0, 101)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix (len(a), len(b)) of boxes ``x0, y0, x1, y1``."""
    a = np.asarray(a, dtype=float).reshape(-1, 4)
    b = np.asarray(b, dtype=float).reshape(-1, 4)
    iw = np.clip(np.minimum(a[:, None, 2], b[None, :, 2])
                 - np.maximum(a[:, None, 0], b[None, :, 0]), 0.0, None)
    ih = np.clip(np.minimum(a[:, None, 3], b[None, :, 3])
                 - np.maximum(a[:, None, 1], b[None, :, 1]), 0.0, None)
    inter = iw * ih
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0.0, inter / np.where(union > 0.0, union, 1.0), 0.0)


def match_image(det_boxes, det_scores, gt_boxes, gt_ignore, iou_threshold: float):
    """Greedy matching in one image: ``(is_tp (D,), is_dropped (D,), n_counted_gt)`` with the
    detections in the order given."""
    det_boxes = np.asarray(det_boxes, dtype=float).reshape(-1, 4)
    gt_boxes = np.asarray(gt_boxes, dtype=float).reshape(-1, 4)
    gt_ignore = np.asarray(gt_ignore, dtype=bool).reshape(-1)
    n_det = len(det_boxes)
    tp, dropped = np.zeros(n_det, bool), np.zeros(n_det, bool)
    if n_det == 0 or len(gt_boxes) == 0:
        return tp, dropped, int((~gt_ignore).sum())
    iou = box_iou(det_boxes, gt_boxes)
    taken = np.zeros(len(gt_boxes), bool)
    for d in np.argsort(-np.asarray(det_scores, dtype=float), kind="stable"):
        # a counted box first; an ignored one only when no counted box is left to match
        cand = np.where(~taken & ~gt_ignore & (iou[d] >= iou_threshold), iou[d], -1.0)
        g = int(np.argmax(cand))
        if cand[g] >= 0.0:
            tp[d], taken[g] = True, True
            continue
        if np.any(gt_ignore & (iou[d] >= iou_threshold)):
            dropped[d] = True  # ignored boxes may take any number of detections
    return tp, dropped, int((~gt_ignore).sum())


def average_precision(scores: np.ndarray, is_tp: np.ndarray, n_gt: int) -> float:
    """101-point interpolated AP of scored detections (already stripped of dropped ones).
    NaN when there is no ground truth."""
    if n_gt == 0:
        return float("nan")
    order = np.argsort(-np.asarray(scores, dtype=float), kind="mergesort")
    hits = np.asarray(is_tp, dtype=bool)[order]
    tp = np.cumsum(hits)
    fp = np.cumsum(~hits)
    recall = tp / n_gt
    precision = tp / np.maximum(tp + fp, 1)
    envelope = np.maximum.accumulate(precision[::-1])[::-1] if len(precision) else precision
    idx = np.searchsorted(recall, RECALL_POINTS, side="left")
    q = np.zeros(len(RECALL_POINTS))
    ok = idx < len(recall)
    q[ok] = envelope[idx[ok]]
    return float(q.mean())


@dataclass(frozen=True)
class DetectionScore:
    map50: float  # mAP@0.5
    map50_95: float  # mAP@0.5:0.95
    ap_per_iou: tuple[float, ...]  # AP at COCO_IOUS
    n_gt: int
    n_det: int


def evaluate(detections: list[tuple[np.ndarray, np.ndarray]],
             ground_truth: list[tuple[np.ndarray, np.ndarray]]) -> DetectionScore:
    """``detections[i] = (boxes (D, 4), scores (D,))``, ``ground_truth[i] = (boxes (G, 4),
    ignore (G,))`` for every image i -> mAP@0.5 and mAP@0.5:0.95."""
    if len(detections) != len(ground_truth):
        raise ValueError(f"{len(detections)} detection lists for {len(ground_truth)} images")
    aps = []
    n_gt_total = 0
    for thr in COCO_IOUS:
        all_scores, all_tp, n_gt = [], [], 0
        for (db, ds), (gb, gi) in zip(detections, ground_truth):
            tp, dropped, n = match_image(db, ds, gb, gi, thr)
            n_gt += n
            all_scores.append(np.asarray(ds, dtype=float).reshape(-1)[~dropped])
            all_tp.append(tp[~dropped])
        aps.append(average_precision(np.concatenate(all_scores) if all_scores else np.zeros(0),
                                     np.concatenate(all_tp) if all_tp else np.zeros(0, bool),
                                     n_gt))
        n_gt_total = n_gt
    n_det = int(sum(len(np.asarray(ds).reshape(-1)) for _, ds in detections))
    return DetectionScore(aps[0], float(np.mean(aps)), tuple(aps), n_gt_total, n_det)
