"""GateNet: a tiny fully convolutional gate detector, CenterNet-style at three strides.

Input: a 320 x 240 BGR frame, either area-downsampled 2x to 160 x 120 (:func:`to_input`; the
flat-shaded gates survive it, and it quarters the work) or, with ``full_res`` channels (the
committed model), the full frame through one stride-2 conv of that many channels, which keeps
the detail a far gate of a few pixels has. A plain conv-BN-ReLU backbone reaches
strides 8, 16 and 32 of the full frame; a light top-down path (FPN) adds the coarse context to
the finer levels. Each level has a head of ``N_OUT`` maps per cell:

* ``0``: gate-centre heat-map logit (Zhou et al. 2019, "Objects as Points", eq. 1 focal loss);
* ``1, 2``: centre offset inside the cell, in cells;
* ``3, 4``: log of the box width and height, in cells;
* ``5 .. 12``: the four outer corners (TL, TR, BR, BL), relative to the centre, in box sizes.

A gate is assigned to one level by the longer side of its box (``LEVEL_BOUNDS_PX``), so a far
gate seen through a near one (same centre, different size) lands on another level. Boxes are
continuous pixels of the full frame (``x0, y0, x1, y1``), as :mod:`policy.detector.dataset`.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

IMAGE_W_PX, IMAGE_H_PX = 320, 240
STRIDES_PX = (8, 16, 32)  # of the full frame
LEVEL_BOUNDS_PX = (40.0, 100.0)  # longer box side: < 40 -> stride 8, < 100 -> 16, else 32
N_OUT = 13


def to_input(bgr: np.ndarray, full_res: bool = False) -> np.ndarray:
    """(240, 320, 3) uint8 BGR -> (120, 160, 3) uint8, 2x2 area average; the frame itself when
    ``full_res`` (a model with a full-resolution stem)."""
    if bgr.shape != (IMAGE_H_PX, IMAGE_W_PX, 3) or bgr.dtype != np.uint8:
        raise ValueError(f"GateNet needs a ({IMAGE_H_PX}, {IMAGE_W_PX}, 3) uint8 BGR frame, "
                         f"got {bgr.dtype} {bgr.shape}")
    if full_res:
        return bgr
    return cv2.resize(bgr, (IMAGE_W_PX // 2, IMAGE_H_PX // 2), interpolation=cv2.INTER_AREA)


def grid_shapes() -> list[tuple[int, int]]:
    """(rows, cols) of each level's output for a 320 x 240 frame."""
    out, h, w = [], IMAGE_H_PX // 2, IMAGE_W_PX // 2
    for k in range(4):  # stride-2 convs (padding 1) of the half-size input: 4, 8, 16, 32
        h, w = (h + 1) // 2, (w + 1) // 2
        if k >= 1:
            out.append((h, w))
    return out


def cbr(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, dilation, dilation=dilation,
                                   bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class GateNet(nn.Module):
    def __init__(self, widths: tuple[int, ...] = (16, 24, 32, 48), dilation32: int = 2,
                 full_res: int = 0):
        """``full_res``: channels of a stride-2 conv on the full frame before the stem (0: the
        frame is area-downsampled instead, :func:`to_input`)."""
        super().__init__()
        c0, c1, c2, c3 = widths
        self.widths, self.dilation32, self.full_res = tuple(widths), int(dilation32), int(full_res)
        self.full = cbr(3, full_res, 2) if full_res else None  # 320 x 240 -> 160 x 120
        self.stem = nn.Sequential(cbr(full_res or 3, c0, 2), cbr(c0, c1, 2),
                                  cbr(c1, c1))  # stride 8
        self.down16 = nn.Sequential(cbr(c1, c2, 2), cbr(c2, c2))
        # dilated at the coarsest level: a near gate's centre cell sees the whole frame
        self.down32 = nn.Sequential(cbr(c2, c3, 2), cbr(c3, c3), cbr(c3, c3, dilation=dilation32))
        self.lat16 = nn.Conv2d(c3, c2, 1)
        self.lat8 = nn.Conv2d(c2, c1, 1)
        self.heads = nn.ModuleList(
            nn.Sequential(cbr(c, c), nn.Conv2d(c, N_OUT, 1)) for c in (c1, c2, c3))
        for h in self.heads:  # CenterNet's prior: few centres at the start
            nn.init.constant_(h[-1].bias, 0.0)
            nn.init.constant_(h[-1].bias[0], -4.0)

    def to_input(self, bgr: np.ndarray) -> np.ndarray:
        """One 320 x 240 uint8 BGR frame -> what :func:`batch_tensor` stacks for this model."""
        return to_input(bgr, self.full_res > 0)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """x (N, 3, 120, 160) float in [0, 1] (N, 3, 240, 320 with ``full_res``) ->
        [(N, 13, 30, 40), (N, 13, 15, 20), (N, 13, 8, 10)] at strides 8, 16, 32."""
        p8 = self.stem(self.full(x - 0.5) if self.full is not None else x - 0.5)
        p16 = self.down16(p8)
        p32 = self.down32(p16)
        t16 = p16 + F.interpolate(self.lat16(p32), size=p16.shape[-2:], mode="nearest")
        t8 = p8 + F.interpolate(self.lat8(t16), size=p8.shape[-2:], mode="nearest")
        return [h(f) for h, f in zip(self.heads, (t8, t16, p32))]


def batch_tensor(images_half: np.ndarray) -> torch.Tensor:
    """(N, H, W, 3) uint8 (from :func:`to_input`) -> (N, 3, H, W) float32 in [0, 1]."""
    t = torch.from_numpy(np.ascontiguousarray(images_half)).permute(0, 3, 1, 2)
    return t.float().div_(255.0)


def decode(outputs: list[torch.Tensor], score_threshold: float = 0.05, top_k: int = 50,
           nms_iou: float = 0.5, peak_window: int = 1) -> list[dict]:
    """Network outputs -> per image ``{"boxes" (K, 4), "scores" (K,), "corners" (K, 4, 2)}``
    in full-frame pixels, best first: the ``top_k`` best cells of each level above the threshold,
    then greedy non-maximum suppression of their boxes across levels.

    ``peak_window`` 3 keeps only a cell that is the maximum of its 3 x 3 neighbourhood first
    (CenterNet's peak extraction; the earlier default, with ``nms_iou`` 0.6): it also drops
    the centre of a second gate one cell away, a far gate seen through a near one or beside
    it, which box NMS keeps (held-out mAP@0.5 0.875 -> 0.909 for the stage-2 weights of
    ``policy/weights/README.md``)."""
    n = outputs[0].shape[0]
    per_image = [[] for _ in range(n)]
    logit_threshold = math.log(score_threshold / (1.0 - score_threshold))
    for out, s in zip(outputs, STRIDES_PX):  # numpy on the few cells kept: a frame's 0.3 ms
        o = out.detach().float().cpu().numpy()
        logit = o[:, 0]
        if peak_window > 1:
            top = F.max_pool2d(out[:, :1].detach(), peak_window, 1, peak_window // 2)
            logit = np.where(top[:, 0].cpu().numpy() == logit, logit, -np.inf)
        rows, cols = logit.shape[-2:]
        flat = logit.reshape(n, -1)
        for b in range(n):
            ii = np.flatnonzero(flat[b] > logit_threshold)
            if not len(ii):
                continue
            if len(ii) > top_k:
                ii = ii[np.argsort(-flat[b, ii], kind="stable")[:top_k]]
            score = 1.0 / (1.0 + np.exp(-flat[b, ii].astype(float)))
            reg = o[b, 1:].reshape(N_OUT - 1, -1)[:, ii].astype(float)  # (12, K)
            cx = (ii % cols + reg[0]) * s
            cy = (ii // cols + reg[1]) * s
            w = np.exp(reg[2].clip(-6, 6)) * s
            h = np.exp(reg[3].clip(-6, 6)) * s
            boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)
            corners = np.stack([cx[:, None] + reg[4::2].T * w[:, None],
                                cy[:, None] + reg[5::2].T * h[:, None]], 2)
            per_image[b].append((boxes, score, corners))
    results = []
    for parts in per_image:
        if not parts:
            results.append({"boxes": np.zeros((0, 4)), "scores": np.zeros(0),
                            "corners": np.zeros((0, 4, 2))})
            continue
        boxes = np.concatenate([p[0] for p in parts])
        scores = np.concatenate([p[1] for p in parts])
        corners = np.concatenate([p[2] for p in parts])
        boxes[:, 0::2] = boxes[:, 0::2].clip(0.0, IMAGE_W_PX)
        boxes[:, 1::2] = boxes[:, 1::2].clip(0.0, IMAGE_H_PX)
        keep = nms(boxes, scores, nms_iou)
        results.append({"boxes": boxes[keep], "scores": scores[keep], "corners": corners[keep]})
    return results


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices of the boxes kept by greedy non-maximum suppression, best first."""
    from policy.detector.metrics import box_iou
    order = np.argsort(-scores, kind="stable")
    keep = []
    while len(order):
        i = order[0]
        keep.append(i)
        if len(order) == 1:
            break
        iou = box_iou(boxes[i:i + 1], boxes[order[1:]])[0]
        order = order[1:][iou <= iou_threshold]
    return np.array(keep, dtype=int)


def soft_nms(boxes: np.ndarray, scores: np.ndarray, hard_iou: float = 0.5,
             soft_iou: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Greedy NMS that lowers rather than drops: each box, best first, removes the others that
    overlap it by more than ``hard_iou`` and scales the score of those above ``soft_iou`` by
    ``1 - IoU`` (Bodla et al. 2017, "Soft-NMS", the linear rule). A second box on one gate
    then ranks below the gates found once. Returns (indices kept, best first; their scores)."""
    from policy.detector.metrics import box_iou
    s = np.asarray(scores, dtype=float).copy()
    alive = np.arange(len(s))
    iou = box_iou(boxes, boxes)
    keep, kept_scores = [], []
    while len(alive):
        i = alive[int(np.argmax(s[alive]))]
        keep.append(i)
        kept_scores.append(s[i])
        alive = alive[alive != i]
        o = iou[i, alive]
        s[alive] *= np.where(o > soft_iou, 1.0 - o, 1.0)
        alive = alive[o <= hard_iou]
    return np.array(keep, dtype=int), np.array(kept_scores)


def save_model(path, model: GateNet, meta: dict) -> None:
    torch.save({"format": "mavrace-gatenet/1", "widths": list(model.widths),
                "dilation32": model.dilation32, "full_res": model.full_res,
                "state_dict": model.state_dict(), "meta": meta},
               path)


def load_model(path) -> tuple[GateNet, dict]:
    """A saved GateNet in eval mode and its metadata; raises ValueError if it is not one."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(ckpt, dict) or ckpt.get("format") != "mavrace-gatenet/1":
        raise ValueError(f"{path}: not a GateNet checkpoint")
    model = GateNet(tuple(ckpt["widths"]), ckpt.get("dilation32", 1), ckpt.get("full_res", 0))
    model.load_state_dict(ckpt["state_dict"])
    model.eval()
    fuse_batch_norms(model)
    return model, ckpt.get("meta", {})


def fuse_batch_norms(module: nn.Module) -> None:
    """Fold every eval-mode BatchNorm into the convolution before it (inference only: the
    same outputs, a fifth less time)."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval
    for child in module.children():
        if isinstance(child, nn.Sequential) and len(child) >= 2 and \
                isinstance(child[0], nn.Conv2d) and isinstance(child[1], nn.BatchNorm2d):
            child[0] = fuse_conv_bn_eval(child[0], child[1])
            child[1] = nn.Identity()
        else:
            fuse_batch_norms(child)
