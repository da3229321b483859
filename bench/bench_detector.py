"""Gate detectors on held-out SITL frames: mAP@0.5, mAP@0.5:0.95 and frames/s on one core.

Both detectors see the same 320 x 240 frames of the held-out split
(:mod:`policy.detector.dataset`, rendered now if the file is missing): the CNN
(:mod:`autopilot.perception.cnn_detector`, every detection above score 0.05 ranked by score)
and the classical one (:mod:`autopilot.perception.gate_detector`, which has no score: its
detections are ranked by area). A detection's box is the CNN's box, or the bounding box of
the classical quad. Frames/s is the whole call as a navigator makes it (the CNN at its
default score threshold 0.3: resize, network, decoding, records) on one torch thread, frame
after frame, by the wall clock and per second of the thread's own CPU time (what one core
gives when other processes share it). "corner err" is the median distance of the four outer
corners from the true ones, over complete gates matched at IoU >= 0.5. The CNN runs three
times: with the network's own boxes and corners; with its boxes snapped to the gate-colour
pixels, soft-NMS and corners from the classical fit in each box (``refine``,
:mod:`autopilot.perception.cnn_detector`); and as deployed, that refinement plus the
checkpoint's box rescorer (:mod:`autopilot.perception.rescore`) where it has one.

    python -m bench.bench_detector [--data runs/gate_dataset/heldout.npz] [--frames 1500]
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import torch

from autopilot.perception.cnn_detector import DEFAULT_WEIGHTS, CnnGateDetector
from autopilot.perception.gate_detector import detect_gates
from policy.detector import dataset as ds
from policy.detector.metrics import box_iou, evaluate
from policy.detector.train import frame_index


def classical_boxes(bgr: np.ndarray):
    dets = detect_gates(bgr)
    h, w = bgr.shape[:2]
    if not dets:
        return np.zeros((0, 4)), np.zeros(0), np.zeros((0, 4, 2)), dets
    q = np.array([d.corners_px for d in dets])
    boxes = np.stack([q[:, :, 0].min(1), q[:, :, 1].min(1), q[:, :, 0].max(1),
                      q[:, :, 1].max(1)], 1)
    boxes[:, 0::2] = boxes[:, 0::2].clip(0, w)
    boxes[:, 1::2] = boxes[:, 1::2].clip(0, h)
    return boxes, np.array([d.area_px for d in dets]), q, dets


def cnn_boxes(det: CnnGateDetector):
    def run(bgr):
        dets = det.detect(bgr, 0.05)
        if not dets:
            return np.zeros((0, 4)), np.zeros(0), np.zeros((0, 4, 2)), dets
        return (np.array([d.box_px for d in dets]), np.array([d.score for d in dets]),
                np.array([d.corners_px for d in dets]), dets)
    return run


def corner_errors(boxes, corners, gt_boxes, gt_corners, gt_ok) -> list[float]:
    """Mean corner distance of each complete true gate's best match at IoU >= 0.5."""
    if not len(boxes) or not len(gt_boxes):
        return []
    iou = box_iou(gt_boxes, boxes)
    out = []
    for g in np.flatnonzero(gt_ok):
        k = int(np.argmax(iou[g]))
        if iou[g, k] >= 0.5:
            out.append(float(np.linalg.norm(corners[k] - gt_corners[g], axis=1).mean()))
    return out


def frames_per_s(detect, data: dict, n: int) -> tuple[float, float]:
    """(wall-clock, CPU-time) frames/s of a detector as deployed, frame after frame."""
    t0, c0 = time.perf_counter(), time.thread_time()
    for i in range(n):
        detect(data["images"][i])
    return n / (time.perf_counter() - t0), n / (time.thread_time() - c0)


def measure(name: str, fn, deployed, data: dict, index, n: int) -> dict:
    dets, gts, errs = [], [], []
    fps, cpu_fps = frames_per_s(deployed, data, n)
    for i in range(n):
        img = data["images"][i]
        boxes, scores, corners, _ = fn(img)
        sel = index[i]
        dets.append((boxes, scores))
        gts.append((data["boxes_px"][sel], data["ignore"][sel]))
        ok = data["complete"][sel] & ~data["ignore"][sel]
        errs += corner_errors(boxes, corners, data["boxes_px"][sel], data["corners_px"][sel], ok)
    s = evaluate(dets, gts)
    return {"name": name, "map50": s.map50, "map50_95": s.map50_95, "fps": fps,
            "ms": 1e3 / fps, "cpu_fps": cpu_fps, "n_gt": s.n_gt, "n_det": s.n_det,
            "corner_px": float(np.median(errs)) if errs else float("nan"),
            "corner_n": len(errs)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=Path("runs/gate_dataset/heldout.npz"))
    ap.add_argument("--frames", type=int, default=1500, help="held-out frames used")
    ap.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    if a.data.exists():
        data = ds.load(a.data)
    else:
        print(f"rendering {a.frames} held-out frames into {a.data}", flush=True)
        data = ds.render_split("heldout", a.frames)
        ds.save(a.data, data)
    n = min(a.frames, len(data["images"]))
    index = frame_index(data, n)
    cnn = CnnGateDetector(a.weights, refine=False)
    cnn_refined = CnnGateDetector(a.weights, refine=True, rescore=False)
    cnn_deployed = CnnGateDetector(a.weights, refine=True)
    for _ in range(20):  # warm-up
        cnn.detect(data["images"][0])
    rows = [measure(f"CNN (GateNet, {a.weights.name}), network boxes and corners",
                    cnn_boxes(cnn), cnn.detect, data, index, n),
            measure("CNN, boxes snapped to the gate pixels, soft-NMS, corners by the "
                    "classical fit", cnn_boxes(cnn_refined), cnn_refined.detect, data, index, n)]
    if cnn_deployed.rescorer is not None:
        rows.append(measure("CNN, the same, boxes rescored (default)",
                            cnn_boxes(cnn_deployed), cnn_deployed.detect, data, index, n))
    rows.append(measure("classical (HSV, contours, quad fit)", classical_boxes, detect_gates,
                        data, index, n))
    load = os.getloadavg()[0]
    print(f"\n{n} held-out frames 320x240, {rows[0]['n_gt']} gates counted, one CPU thread, "
          f"load average {load:.1f} on {os.cpu_count()} cores\n")
    print("| detector | frames/s (wall) | frames per CPU-second | ms/frame (wall) | mAP@0.5 | "
          "mAP@0.5:0.95 | corner err px (median, n) | detections |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['fps']:.0f} | {r['cpu_fps']:.0f} | {r['ms']:.2f} | "
              f"{r['map50']:.3f} | {r['map50_95']:.3f} | {r['corner_px']:.2f} "
              f"({r['corner_n']}) | {r['n_det']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
