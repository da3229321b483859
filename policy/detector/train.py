"""Train GateNet on rendered frames, on one CPU thread (CleanRL-style, one file).

    python -m policy.detector.train --data runs/gate_dataset --time-budget-s 840 \
        --save policy/weights/detector/gate_cnn.pt

Loss (Zhou et al. 2019, "Objects as Points"): the penalty-reduced focal loss on the centre
heat map (their eq. 1, alpha 2, beta 4) plus L1 losses on the centre offset (eq. 2), on the
log box size and on the corner offsets, at each gate's centre cell of its level (and, with
``--reg-neighbours``, at the cells round it). Corners are
learned from complete gates only (a clipped gate's corners are outside the image). The frames
are mirrored left-right at random (corners re-ordered), the only augmentation: the test frames
come from the same renderer.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch

from policy.detector import dataset as ds
from policy.detector.metrics import evaluate
from policy.detector.model import (IMAGE_W_PX, LEVEL_BOUNDS_PX, N_OUT, STRIDES_PX, GateNet,
                                   batch_tensor, decode, grid_shapes, save_model, to_input)

_FLIP_CORNERS = [1, 0, 3, 2]  # TL<->TR, BR<->BL


@dataclass
class Args:
    data: str = "runs/gate_dataset"
    """folder with train.npz and heldout.npz (policy.detector.dataset)"""
    save: str = ""
    """write the trained model here (e.g. policy/weights/detector/gate_cnn.pt)"""
    seed: int = 1
    """seeds torch and the batch sampler"""
    time_budget_s: float = 840.0
    """stop training after this many seconds (0: use steps)"""
    cpu_clock: int = 1
    """1: the budget counts this thread's CPU time (a core shared with other processes
    still gives the budget of a dedicated core), 0: wall-clock"""
    steps: int = 0
    """stop after this many updates (0: use the time budget)"""
    max_wall_s: float = 0.0
    """stop anyway after this many seconds of wall-clock (0: no limit); the learning-rate
    schedule follows whichever budget is spent faster"""
    batch_size: int = 32
    """frames per update"""
    lr: float = 3e-3
    """Adam learning rate, cosine-annealed to 5 % over the budget"""
    weight_decay: float = 1e-4
    """AdamW weight decay"""
    max_frames: int = 0
    """use only the first N training frames (0: all)"""
    eval_frames: int = 0
    """evaluate on the first N held-out frames at the end (0: all)"""
    init: str = ""
    """start from this model's weights (a second stage of training) instead of at random"""
    full_res: int = 0
    """channels of a stride-2 conv on the full 320 x 240 frame (0: the frame is area-downsampled
    to 160 x 120 instead); with --init of a downsampling model, see :func:`init_from`"""
    reg_neighbours: float = 0.0
    """weight of the box regressions also learned at the 8 cells round each gate's centre
    cell, relative to the centre's (0: the centre cell only, CenterNet)"""
    checkpoint_every_s: float = 0.0
    """also write the model to --save every this many wall-clock seconds (0: only at the end)"""


def level_of(box: np.ndarray) -> int:
    side = max(box[2] - box[0], box[3] - box[1])
    return int(np.searchsorted(LEVEL_BOUNDS_PX, side, side="right"))


def encode(boxes: np.ndarray, ignore: np.ndarray, corners: np.ndarray, complete: np.ndarray,
           visible: np.ndarray, neighbours: float = 0.0) -> list[dict]:
    """Training targets of one frame, per level: ``heat`` (H, W) gaussian peaks,
    ``weight`` (H, W) 0 where a prediction is neither rewarded nor punished, ``reg`` (12, H, W),
    ``reg_mask`` and ``corner_mask`` (H, W) the regressions' weights.

    ``neighbours`` > 0: the 8 cells round a centre also learn that gate's box (offset to its
    centre, size, corners) with this weight, where no gate's centre and no nearer gate's
    peak is (box NMS then merges what they report instead of keeping a stray box)."""
    levels = []
    for (rows, cols), s in zip(grid_shapes(), STRIDES_PX):
        levels.append({"heat": np.zeros((rows, cols), np.float32),
                       "weight": np.ones((rows, cols), np.float32),
                       "reg": np.zeros((N_OUT - 1, rows, cols), np.float32),
                       "reg_mask": np.zeros((rows, cols), np.float32),
                       "corner_mask": np.zeros((rows, cols), np.float32), "stride": s,
                       "owner": np.zeros((rows, cols), np.float32)})
    yy, xx = {}, {}
    for k in np.argsort(visible, kind="stable"):  # the most visible gate wins a shared cell
        b = boxes[k]
        cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
        lv = level_of(b)
        for li, L in enumerate(levels):
            s = L["stride"]
            rows, cols = L["heat"].shape
            j, i = min(int(cx / s), cols - 1), min(int(cy / s), rows - 1)
            side = max(b[2] - b[0], b[3] - b[1])  # near a level's bound: both levels may fire
            near_bound = (li == lv - 1 and side < LEVEL_BOUNDS_PX[li] * 1.4) \
                or (li == lv + 1 and side > LEVEL_BOUNDS_PX[lv] / 1.4)
            if ignore[k] or (li != lv and near_bound):
                L["weight"][max(i - 1, 0):i + 2, max(j - 1, 0):j + 2] = 0.0
                continue
            if li != lv:
                continue
            w, h = max(b[2] - b[0], 1.0), max(b[3] - b[1], 1.0)
            sigma = max(0.5, max(w, h) / s / 6.0)
            key = (rows, cols)
            if key not in yy:
                yy[key], xx[key] = np.mgrid[0:rows, 0:cols]
            g = np.exp(-((xx[key] - j) ** 2 + (yy[key] - i) ** 2) / (2 * sigma ** 2))
            np.maximum(L["heat"], g.astype(np.float32), out=L["heat"])
            L["heat"][i, j] = 1.0
            L["weight"][i, j] = 1.0
            c = corners[k]
            has_corners = bool(complete[k] and not np.isnan(c).any())
            cells = [(i, j, 1.0, 2.0)]  # (row, col, weight, ownership): a centre owns its cell
            if neighbours > 0:
                cells += [(i + di, j + dj, neighbours, float(g[i + di, j + dj]))
                          for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di or dj)
                          and 0 <= i + di < rows and 0 <= j + dj < cols]
            for ci, cj, wgt_c, own in cells:
                if own < 2.0 and L["owner"][ci, cj] > own:
                    continue  # another gate's centre, or a gate nearer this cell
                L["owner"][ci, cj] = own
                reg = L["reg"][:, ci, cj]
                reg[0], reg[1] = cx / s - cj, cy / s - ci
                reg[2], reg[3] = math.log(w / s), math.log(h / s)
                L["reg_mask"][ci, cj] = wgt_c
                if has_corners:
                    reg[4::2] = (c[:, 0] - cx) / w
                    reg[5::2] = (c[:, 1] - cy) / h
                L["corner_mask"][ci, cj] = wgt_c if has_corners else 0.0
    return levels


def flip_labels(boxes, corners):
    """Labels of the left-right mirrored frame."""
    b = boxes.copy()
    b[:, 0], b[:, 2] = IMAGE_W_PX - boxes[:, 2], IMAGE_W_PX - boxes[:, 0]
    c = corners.copy()
    c[:, :, 0] = IMAGE_W_PX - corners[:, :, 0]
    return b, c[:, _FLIP_CORNERS]


def make_batch(images_half, data, index, frames, rng, neighbours: float = 0.0):
    """Input tensor and stacked per-level targets for the frames ``frames``."""
    imgs, targets = [], []
    for n in frames:
        sel = index[n]
        b, c = data["boxes_px"][sel], data["corners_px"][sel]
        img = images_half[n]
        if rng.random() < 0.5:
            img = img[:, ::-1]
            b, c = flip_labels(b, c)
        imgs.append(img)
        targets.append(encode(b, data["ignore"][sel], c, data["complete"][sel],
                              data["visible_px"][sel], neighbours))
    x = batch_tensor(np.stack(imgs))
    stacked = []
    for li in range(len(STRIDES_PX)):
        stacked.append({k: torch.from_numpy(np.stack([t[li][k] for t in targets]))
                        for k in ("heat", "weight", "reg", "reg_mask", "corner_mask")})
    return x, stacked


def detection_loss(outputs, targets) -> tuple[torch.Tensor, dict]:
    """Focal heat-map loss normalised by the number of gate centres, plus L1 regressions
    normalised by their total weight."""
    focal, l_off, l_size, l_corner = 0.0, 0.0, 0.0, 0.0
    n_pos = sum(float((t["heat"] >= 1.0).sum()) for t in targets)
    n_pos = max(n_pos, 1.0)
    for out, t in zip(outputs, targets):
        p = torch.sigmoid(out[:, 0]).clamp(1e-4, 1 - 1e-4)
        y, wgt = t["heat"], t["weight"]
        pos = (y >= 1.0).float()
        # eq. 1: -(1-p)^a log p at centres, -(1-y)^b p^a log(1-p) elsewhere
        focal = focal - (pos * (1 - p) ** 2 * torch.log(p)
                         + wgt * (1 - pos) * (1 - y) ** 4 * p ** 2 * torch.log(1 - p)).sum()
        m = t["reg_mask"][:, None]
        diff = (out[:, 1:] - t["reg"]).abs()
        l_off = l_off + (diff[:, 0:2] * m).sum()
        l_size = l_size + (diff[:, 2:4] * m).sum()
        l_corner = l_corner + (diff[:, 4:] * t["corner_mask"][:, None]).sum()
    n_reg = max(sum(float(t["reg_mask"].sum()) for t in targets), 1.0)
    n_cor = max(sum(float(t["corner_mask"].sum()) for t in targets), 1.0)
    parts = {"focal": focal / n_pos, "offset": l_off / n_reg, "size": l_size / n_reg,
             "corner": l_corner / n_cor}
    total = parts["focal"] + parts["offset"] + parts["size"] + 2.0 * parts["corner"]
    return total, {k: float(v.detach()) if torch.is_tensor(v) else float(v)
                   for k, v in parts.items()}


def frame_index(data: dict, n_frames: int) -> list[np.ndarray]:
    order = np.argsort(data["frame"], kind="stable")
    bounds = np.searchsorted(data["frame"][order], np.arange(n_frames + 1))
    return [order[bounds[i]:bounds[i + 1]] for i in range(n_frames)]


def half_images(images: np.ndarray, full_res: bool = False) -> np.ndarray:
    """The network's input frames (area-downsampled unless ``full_res``)."""
    if full_res:
        return images
    return np.stack([to_input(im) for im in images])


def init_from(model: GateNet, state: dict) -> None:
    """Load a saved state into ``model``; a downsampling model's state into a full-resolution
    one starts the new stride-2 conv as the 2 x 2 area average of B, G, R in its first three
    channels (kernel taps 0.25 on the 2 x 2 the stride lands on, BN shift 2 so that the ReLU
    passes them) with the old first conv reading those, the other channels free: the same
    detector up to BatchNorm's per-channel scale, to go on training from."""
    own = model.state_dict()
    if model.full is not None and not any(k.startswith("full.") for k in state):
        w = own["full.0.weight"]
        w[:3] = 0.0
        for k in range(3):
            w[k, k, 1:3, 1:3] = 0.25
        own["full.1.bias"][:3] = 2.0
        old = state["stem.0.0.weight"]
        new = torch.zeros_like(own["stem.0.0.weight"])
        new[:, :old.shape[1]] = old
        state = dict(state, **{"stem.0.0.weight": new})
    own.update(state)
    model.load_state_dict(own)


def evaluate_model(model: GateNet, data: dict, max_frames: int = 0, batch: int = 64):
    """mAP of the model on a loaded split (all frames unless ``max_frames``)."""
    n = len(data["images"]) if not max_frames else min(max_frames, len(data["images"]))
    index = frame_index(data, n)
    dets, gts = [], []
    model.eval()
    with torch.inference_mode():
        for s in range(0, n, batch):
            x = batch_tensor(half_images(data["images"][s:min(s + batch, n)],
                                         model.full_res > 0))
            for k, r in enumerate(decode(model(x))):
                sel = index[s + k]
                dets.append((r["boxes"], r["scores"]))
                gts.append((data["boxes_px"][sel], data["ignore"][sel]))
    return evaluate(dets, gts)


def train(args: Args, log=print) -> tuple[GateNet, dict]:
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    data = ds.load(Path(args.data) / "train.npz")
    n = len(data["images"]) if not args.max_frames else min(args.max_frames,
                                                            len(data["images"]))
    t0 = time.perf_counter()
    images_half = half_images(data["images"][:n], args.full_res > 0)
    del data["images"]
    index = frame_index(data, n)
    log(f"{n} training frames ready in {time.perf_counter() - t0:.0f} s")
    model = GateNet(full_res=args.full_res)
    if args.init:
        ckpt = torch.load(args.init, map_location="cpu", weights_only=False)
        model = GateNet(tuple(ckpt["widths"]), ckpt.get("dilation32", 1),
                        args.full_res or ckpt.get("full_res", 0))
        init_from(model, ckpt["state_dict"])
        log(f"starting from {args.init}")
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    clock = time.thread_time if args.cpu_clock else time.perf_counter
    t_start, w_start = clock(), time.perf_counter()
    step, last_log, last_save = 0, w_start, w_start
    while True:
        elapsed = clock() - t_start
        frac = step / args.steps if args.steps else elapsed / max(args.time_budget_s, 1e-9)
        if args.max_wall_s:  # whichever budget runs out first also ends the schedule
            frac = max(frac, (time.perf_counter() - w_start) / args.max_wall_s)
        if frac >= 1.0:
            break
        for g in opt.param_groups:  # cosine to 5 %
            g["lr"] = args.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0))))
        model.train()
        x, targets = make_batch(images_half, data, index, rng.integers(n, size=args.batch_size),
                                rng, args.reg_neighbours)
        loss, parts = detection_loss(model(x), targets)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        if args.save and args.checkpoint_every_s and \
                time.perf_counter() - last_save > args.checkpoint_every_s:
            last_save = time.perf_counter()
            Path(args.save).parent.mkdir(parents=True, exist_ok=True)
            save_model(args.save, model, {"args": asdict(args), "steps": step, "partial": True,
                                          "train_s": round(clock() - t_start, 1)})
            model.train()
        if time.perf_counter() - last_log > 30 or step == 1:
            last_log = time.perf_counter()
            log(f"step {step} {clock() - t_start:.0f} s ({last_log - w_start:.0f} s wall) "
                f"loss {loss.item():.3f} " +
                " ".join(f"{k} {v:.3f}" for k, v in parts.items()))
    train_s, wall_s = clock() - t_start, time.perf_counter() - w_start
    meta = {"args": asdict(args), "steps": step,
            "init_meta": torch.load(args.init, map_location="cpu", weights_only=False)["meta"]
            if args.init else None, "train_s": round(train_s, 1),
            "train_wall_s": round(wall_s, 1), "cpu_clock": args.cpu_clock,
            "frames_seen": step * args.batch_size, "train_frames": n}
    held = Path(args.data) / "heldout.npz"
    if held.exists():
        score = evaluate_model(model, ds.load(held), args.eval_frames)
        meta["heldout"] = {"map50": score.map50, "map50_95": score.map50_95,
                           "n_gt": score.n_gt, "n_det": score.n_det}
        log(f"held-out: mAP@0.5 {score.map50:.4f}  mAP@0.5:0.95 {score.map50_95:.4f} "
            f"({score.n_gt} gates)")
    if args.save:
        Path(args.save).parent.mkdir(parents=True, exist_ok=True)
        save_model(args.save, model, meta)
        log(f"saved {args.save}")
    return model, meta


def parse_args(argv=None) -> Args:
    ap = argparse.ArgumentParser(prog="python -m policy.detector.train",
                                 description="Train the CNN gate detector on one CPU thread.")
    for f in fields(Args):
        ap.add_argument("--" + f.name.replace("_", "-"), dest=f.name,
                        type={"int": int, "float": float, "str": str}[f.type], default=f.default)
    return Args(**vars(ap.parse_args(argv)))


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        train(args, log=lambda s: print(s, file=sys.stderr, flush=True))
    except (ds.DatasetError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
