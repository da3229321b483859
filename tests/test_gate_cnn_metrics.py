"""COCO-style mAP (policy/detector/metrics.py) on hand-made boxes whose answers are worked out
by hand: 101 recall points, greedy matching by score, ignored boxes."""
from __future__ import annotations

import numpy as np
import pytest

from policy.detector.metrics import (COCO_IOUS, average_precision, box_iou, evaluate,
                                     match_image)

GT = np.array([[10.0, 10.0, 50.0, 50.0], [100.0, 20.0, 140.0, 80.0]])
NO_IGNORE = np.zeros(2, bool)


def test_iou_of_hand_made_boxes():
    a = np.array([[0.0, 0.0, 10.0, 10.0]])
    b = np.array([[0.0, 0.0, 10.0, 10.0], [5.0, 0.0, 15.0, 10.0], [20.0, 20.0, 30.0, 30.0],
                  [0.0, 0.0, 10.0, 5.0]])
    np.testing.assert_allclose(box_iou(a, b)[0], [1.0, 50 / 150, 0.0, 0.5])


def test_perfect_detections_score_one_at_every_threshold():
    s = evaluate([(GT, np.array([0.9, 0.8])), (GT[:1], np.array([0.7]))],
                 [(GT, NO_IGNORE), (GT[:1], np.zeros(1, bool))])
    assert s.map50 == 1.0 and s.map50_95 == 1.0 and s.n_gt == 3


def test_half_recall_gives_51_of_101_points():
    # one of two gates found, no false alarm: precision 1 up to recall 0.5, then nothing
    s = evaluate([(GT[:1], np.array([0.9]))], [(GT, NO_IGNORE)])
    assert s.map50 == pytest.approx(51 / 101)


def test_false_alarm_ranked_first_halves_precision():
    fp = np.array([[200.0, 150.0, 240.0, 190.0]])
    s = evaluate([(np.vstack([fp, GT[:1]]), np.array([0.9, 0.8]))],
                 [(GT[:1], np.zeros(1, bool))])
    assert s.map50 == pytest.approx(0.5)  # p = 0, then 1/2 at recall 1: envelope 0.5
    # ranked last, it costs nothing: recall 1 is reached at precision 1
    s = evaluate([(np.vstack([fp, GT[:1]]), np.array([0.1, 0.8]))],
                 [(GT[:1], np.zeros(1, bool))])
    assert s.map50 == pytest.approx(1.0)


def test_duplicate_detection_is_a_false_alarm():
    tp, dropped, n = match_image(np.vstack([GT[:1], GT[:1] + 1.0]), np.array([0.9, 0.8]),
                                 GT[:1], np.zeros(1, bool), 0.5)
    assert tp.tolist() == [True, False] and not dropped.any() and n == 1


def test_detection_of_an_ignored_gate_is_dropped_not_false():
    gt_ign = np.array([False, True])
    tp, dropped, n = match_image(GT, np.array([0.5, 0.9]), GT, gt_ign, 0.5)
    assert tp.tolist() == [True, False] and dropped.tolist() == [False, True] and n == 1
    s = evaluate([(GT, np.array([0.5, 0.9]))], [(GT, gt_ign)])
    assert s.map50 == 1.0


def test_loose_box_counts_only_below_its_iou():
    gt = np.array([[0.0, 0.0, 10.0, 10.0]])
    det = np.array([[0.0, 0.0, 10.0, 6.2]])  # IoU 0.62: matches at 0.50, 0.55, 0.60 only
    s = evaluate([(det, np.array([0.9]))], [(gt, np.zeros(1, bool))])
    assert s.ap_per_iou[:3] == (1.0, 1.0, 1.0) and set(s.ap_per_iou[3:]) == {0.0}
    assert s.map50_95 == pytest.approx(3 / len(COCO_IOUS))


def test_envelope_uses_best_precision_to_the_right():
    # ranks: TP, FP, TP over 2 gates: p = 1, 1/2, 2/3 at r = .5, .5, 1
    ap = average_precision(np.array([0.9, 0.8, 0.7]), np.array([True, False, True]), 2)
    assert ap == pytest.approx((51 * 1.0 + 50 * (2 / 3)) / 101)


def test_no_ground_truth_is_nan_and_mismatched_lists_raise():
    assert np.isnan(average_precision(np.zeros(0), np.zeros(0, bool), 0))
    with pytest.raises(ValueError):
        evaluate([(GT, np.ones(2))], [])
