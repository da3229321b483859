"""Train the CNN gate detector's box rescorer (:mod:`autopilot.perception.rescore`).

    python -m policy.detector.rescore --weights policy/weights/detector/gate_cnn.pt

Renders ``--frames`` fresh *training* frames (``--seed-offset`` draws poses no detector
training set used), runs the detector on them as deployed (boxes snapped, soft-NMS, corner
fit; scores the network's), labels each box by COCO matching against the true gates, and fits
the perceptron with binary cross-entropy to the target ``0.5 tp@0.5 + 0.5 mean_t tp@t`` over
the COCO IoU thresholds ``t`` (so it ranks found gates first and tight boxes before loose
ones, mAP@0.5 and mAP@0.5:0.95 alike). Boxes that match only an ignored gate are left out,
as the evaluation leaves them out. It then scores the held-out split without and with the
rescorer and writes the rescorer into the checkpoint (``--save``, default the weights file
itself; written to a temporary file and renamed, so a crash leaves the old file whole).
"""
from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

import numpy as np
import torch

from autopilot.paramfile import atomic_write
from autopilot.perception import cnn_detector as cd
from autopilot.perception.gate_detector import gate_mask
from autopilot.perception.rescore import N_FEATURES, Rescorer, features
from policy.detector import dataset as ds
from policy.detector.metrics import COCO_IOUS, evaluate, match_image
from policy.detector.train import frame_index

HIDDEN = 32


def detections(det: cd.CnnGateDetector, data: dict, n: int, progress=None) -> list[tuple]:
    """Per frame: (boxes (K, 4), network scores (K,), features (K, N_FEATURES)) as deployed,
    the rescorer off."""
    out = []
    for i in range(n):
        img = data["images"][i]
        dd = det.detect(img, 0.05)
        boxes = np.array([d.box_px for d in dd]).reshape(-1, 4)
        scores = np.array([d.score for d in dd])
        f = features(gate_mask(img), boxes, scores, np.array([d.corners_fit for d in dd]),
                     np.array([d.complete for d in dd]))
        out.append((boxes, scores, f))
        if progress is not None and (i + 1) % 500 == 0:
            progress(i + 1)
    return out


def targets(dets: list[tuple], gts: list[tuple]) -> tuple[np.ndarray, np.ndarray]:
    """Features of every box not matched to an ignored gate only, and its target."""
    xs, ys = [], []
    for (b, s, f), (gb, gi) in zip(dets, gts):
        if not len(b):
            continue
        tp = np.stack([match_image(b, s, gb, gi, t)[0] for t in COCO_IOUS], 1)
        dropped = match_image(b, s, gb, gi, 0.5)[1]
        xs.append(f[~dropped])
        ys.append((0.5 * tp[:, 0] + 0.5 * tp.mean(1))[~dropped])
    return np.concatenate(xs), np.concatenate(ys).astype(np.float32)


def fit(x: np.ndarray, y: np.ndarray, seed: int = 0, epochs: int = 300, lr: float = 3e-3
        ) -> dict:
    """The perceptron's state (mean, std, layers) fitted by Adam with a cosine schedule."""
    torch.manual_seed(seed)
    mean, std = x.mean(0), x.std(0) + 1e-6
    xt, yt = torch.tensor((x - mean) / std), torch.tensor(y)
    net = torch.nn.Sequential(torch.nn.Linear(N_FEATURES, HIDDEN), torch.nn.ReLU(),
                              torch.nn.Linear(HIDDEN, HIDDEN), torch.nn.ReLU(),
                              torch.nn.Linear(HIDDEN, 1))
    opt = torch.optim.Adam(net.parameters(), lr, weight_decay=1e-4)
    batches = (len(xt) + 511) // 512
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs * batches)
    for _ in range(epochs):
        perm = torch.randperm(len(xt))
        for k in range(batches):
            j = perm[k * 512:(k + 1) * 512]
            loss = torch.nn.functional.binary_cross_entropy_with_logits(net(xt[j])[:, 0], yt[j])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    layers = [(m.weight.detach().numpy().tolist(), m.bias.detach().numpy().tolist())
              for m in net if isinstance(m, torch.nn.Linear)]
    return {"mean": mean.tolist(), "std": std.tolist(), "layers": layers}


def score_split(dets: list[tuple], gts: list[tuple], rescorer: Rescorer | None):
    return evaluate([(b, rescorer(f) if rescorer is not None and len(b) else s)
                     for b, s, f in dets], gts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m policy.detector.rescore",
                                 description="Train the CNN gate detector's box rescorer.")
    ap.add_argument("--weights", type=Path, default=cd.DEFAULT_WEIGHTS)
    ap.add_argument("--save", type=Path, default=None, help="default: --weights")
    ap.add_argument("--frames", type=int, default=20000, help="training frames rendered")
    ap.add_argument("--seed-offset", type=int, default=7, help="their draw of the train split")
    ap.add_argument("--heldout", type=Path, default=Path("runs/gate_dataset/heldout.npz"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=300)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t0:5.0f} s] {msg}", file=sys.stderr, flush=True)
    try:
        det = cd.CnnGateDetector(a.weights, refine=True, rescore=False)
        ckpt = torch.load(a.weights, map_location="cpu", weights_only=False)
        log(f"rendering {a.frames} training frames (seed offset {a.seed_offset})")
        data = ds.render_split("train", a.frames, a.seed_offset)
        index = frame_index(data, a.frames)
        gts = [(data["boxes_px"][k], data["ignore"][k]) for k in index]
        dets = detections(det, data, a.frames, lambda k: log(f"detected {k} frames"))
        x, y = targets(dets, gts)
        log(f"fitting on {len(x)} boxes ({(y > 0).mean():.1%} found gates)")
        state = fit(x, y, a.seed, a.epochs)
        rescorer = Rescorer(state)
        before, after = score_split(dets, gts, None), score_split(dets, gts, rescorer)
        log(f"training frames: mAP@0.5 {before.map50:.4f} -> {after.map50:.4f}, "
            f"mAP@0.5:0.95 {before.map50_95:.4f} -> {after.map50_95:.4f}")
        meta = dict(ckpt.get("meta", {}))
        meta["rescorer"] = dict(state, frames=a.frames, seed_offset=a.seed_offset,
                                seed=a.seed, epochs=a.epochs, boxes=len(x))
        if a.heldout.exists():
            held = ds.load(a.heldout)
            n = len(held["images"])
            hidx = frame_index(held, n)
            hgts = [(held["boxes_px"][k], held["ignore"][k]) for k in hidx]
            hdets = detections(det, held, n)
            hb, ha = score_split(hdets, hgts, None), score_split(hdets, hgts, rescorer)
            log(f"held-out ({n} frames): mAP@0.5 {hb.map50:.4f} -> {ha.map50:.4f}, "
                f"mAP@0.5:0.95 {hb.map50_95:.4f} -> {ha.map50_95:.4f}")
            meta["rescorer"]["heldout"] = {"map50": [hb.map50, ha.map50],
                                           "map50_95": [hb.map50_95, ha.map50_95]}
        else:
            log(f"no held-out split at {a.heldout}: held-out figures not measured")
        save = a.save or a.weights
        buf = io.BytesIO()
        torch.save(dict(ckpt, meta=meta), buf)  # the network as it was, its meta extended
        atomic_write(save, buf.getvalue())
        log(f"saved {save}")
    except (cd.DetectorError, ds.DatasetError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
