"""Supervised pre-training of the vision racer's actor network f (stands in for seed 000's
pre-trained actor of Shin et al. 2020, which learned from a segmentation model's reward).

    .venv/bin/python -m policy.vision.pretrain [--out policy/weights/vision/vision_f.pt]
        [--samples 30000] [--steps 3000] [--seed 0]

The scheme. Each sample is a gate and a vehicle pose drawn at random: a gate of 1.2-2.4 m
(its outer frame 0.15 m wider each side), facing any way; the vehicle 1-20 m from it
(log-uniform), within 55 deg of the gate's normal on its front side, 3 m above to 3 m below
it, heading at the gate give or take 40 deg. The gate's outer corners are projected into the
level view (:func:`autopilot.perception.gate_grid.project_level`: a perfect detector), their
box rasterised and pooled to the 5 x 5 grid; the label is the unit vector from the vehicle
to the gate centre in the level body frame, (right, forward, up), with its right and up
parts doubled (``LATERAL_GAIN``: a proportional-navigation-like gain, since the vehicle's
momentum lags every command) and normalised again. f is fitted to it by mean
squared error with Adam. Every random source is seeded: the same command writes the same
weights (one CPU thread).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from autopilot.perception.gate_grid import (box_grid, box_visible, corners_box,
                                            gate_corners_ned, project_level)
from policy.vision.actor import ActorNet, loss_o, save_actor
from sitl.camera import CameraModel

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "weights" / "vision" / "vision_f.pt"
BAR_M = 0.15
LATERAL_GAIN = 2.0  # steer twice the bearing: the vehicle's momentum lags the command


@dataclass(frozen=True)
class Args:
    out: str = str(DEFAULT_OUT)
    """where the weights go"""
    samples: int = 30000
    """poses drawn"""
    steps: int = 3000
    """Adam steps"""
    batch: int = 256
    lr: float = 1e-3
    seed: int = 0


def sample_pose(rng: np.random.Generator, cam: CameraModel):
    """One (grid (25,), label (3,)) or None when the gate is out of view."""
    w = rng.uniform(1.2, 2.4)
    h = w if rng.random() < 0.7 else rng.uniform(1.2, 2.4)
    gyaw = rng.uniform(-math.pi, math.pi)
    centre = np.array([0.0, 0.0, -3.0])
    r = math.exp(rng.uniform(math.log(1.0), math.log(20.0)))
    side = gyaw + math.pi + math.radians(rng.uniform(-55.0, 55.0))  # where the vehicle is
    pos = centre + r * np.array([math.cos(side), math.sin(side), 0.0])
    pos[2] += rng.uniform(-3.0, 3.0) * min(1.0, r / 4.0)
    rel = centre - pos
    yaw = math.atan2(rel[1], rel[0]) + math.radians(rng.uniform(-40.0, 40.0))
    corners = gate_corners_ned(centre, gyaw, w / 2 + BAR_M, h / 2 + BAR_M)
    uv = project_level(corners, pos, yaw, cam)
    if uv is None:
        return None
    box = corners_box(uv)
    if not box_visible(box, cam):
        return None
    c, s = math.cos(yaw), math.sin(yaw)
    # (right, forward, up) to the gate centre, the cross-track part times LATERAL_GAIN
    label = np.array([LATERAL_GAIN * (-s * rel[0] + c * rel[1]), c * rel[0] + s * rel[1],
                      -LATERAL_GAIN * rel[2]])
    return box_grid(box, cam), label / np.linalg.norm(label)


def make_dataset(n: int, seed: int, cam: CameraModel | None = None):
    cam = cam or CameraModel(320, 240, 90.0)
    rng = np.random.default_rng(seed)
    grids, labels = [], []
    while len(grids) < n:
        s = sample_pose(rng, cam)
        if s is not None:
            grids.append(s[0])
            labels.append(s[1])
    return np.stack(grids).astype(np.float32), np.stack(labels).astype(np.float32)


def pretrain(args: Args, log=print) -> tuple[ActorNet, dict]:
    torch.manual_seed(args.seed)
    t0 = time.perf_counter()
    grids, labels = make_dataset(args.samples, args.seed)
    n_val = max(args.samples // 10, 1)
    g, y = torch.as_tensor(grids[n_val:]), torch.as_tensor(labels[n_val:])
    gv, yv = torch.as_tensor(grids[:n_val]), torch.as_tensor(labels[:n_val])
    net = ActorNet()
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    gen = torch.Generator().manual_seed(args.seed)
    for step in range(1, args.steps + 1):
        idx = torch.randint(0, len(g), (args.batch,), generator=gen)
        loss = loss_o(net, g[idx], y[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 500 == 0 or step == args.steps:
            with torch.no_grad():
                val = float(loss_o(net, gv, yv))
            log(f"step {step:5d}  train {loss.item():.5f}  val {val:.5f}")
    with torch.no_grad():
        pred = net(gv)
        cos = torch.nn.functional.cosine_similarity(pred, yv).clamp(-1, 1)
        err_deg = torch.rad2deg(torch.acos(cos))
    report = {"val_mse": val, "val_median_angle_deg": float(err_deg.median()),
              "val_p90_angle_deg": float(err_deg.quantile(0.9)),
              "wall_s": time.perf_counter() - t0}
    return net, report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m policy.vision.pretrain", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    for name, default in asdict(Args()).items():
        p.add_argument(f"--{name}", type=type(default), default=default)
    a = p.parse_args(argv)
    args = Args(**vars(a))
    if args.samples < 10 or args.steps < 1:
        print("pretrain: --samples must be >= 10 and --steps >= 1", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    net, report = pretrain(args)
    save_actor(net, args.out, {"scheme": "supervised: unit vector to the gate centre from "
                                         "projected gate boxes (policy/vision/pretrain.py)",
                               "args": asdict(args), "report": report})
    print(f"wrote {args.out}: val MSE {report['val_mse']:.5f}, direction error median "
          f"{report['val_median_angle_deg']:.1f} deg, p90 {report['val_p90_angle_deg']:.1f} "
          f"deg ({report['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
