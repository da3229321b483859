"""The vision racer's actor network f and its online learning (seed 000, section 3.1).

f maps the 5 x 5 grid of a detected gate box (:mod:`autopilot.perception.gate_grid`, 25
numbers in [0, 1]) to three body-frame velocities in [-1, 1] (times the section's vel):
``x`` to the right, ``y`` forward, ``z`` up (the paper's X horizontal, Y forward, Z
vertical). A small MLP: 25 -> 64 -> 64 -> 3, tanh hidden and output.

Online learning minimises seed 000's loss over the last ``n`` samples of the race:

    L_o = 1/n sum_i (C_i - f(FPV_i))^2                                        (Eq. 1)
    C^xz_t = f(x, z | FPV_{t-1}) + (Gate_t - img_center) / img_{width,height}   (Eq. 2)
    C^y_t  = f(y | FPV_{t-1}) + (d_{t-1} - d_t) / d_{t-1}                      (Eq. 3)

t counting the actions (commands) made from frames, each target C_t pairing with the input
it corrects, FPV_{t-1}: the previous action should have pointed more towards where the gate
is now (Gate_t, the detected box's centre in the level view) and forward by how much the
distance d to the gate shrank.
Signs: the paper writes ``img_center - Gate`` with its X positive to the left; here x is to
the right, so the horizontal term is ``Gate_u - c_u``; the vertical one is the paper's,
``c_v - Gate_v`` (image rows grow down, z up). Targets are clipped to f's range [-1, 1].
Adam, learning rate 5e-3 (seed 000, section 4.3); one optimisation step per race over all
its samples (seed 000, Figure 3: "an optimization step means a racing from the start to the
terminal state").

Weights files (``torch.save`` of a plain dict, ``weights_only`` loadable): ``format``,
``state_dict``, ``hidden`` and ``meta`` (how they were made).
"""
from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np
import torch
from torch import nn

FORMAT = "mavrace-vision-f/1"
GRID_CELLS = 25
HIDDEN = 64
LR = 5e-3  # seed 000, section 4.3
BUFFER = 4096  # n of Eq. 1 at most: a race's samples


class VisionWeightsError(ValueError):
    """A vision weights file is missing, unreadable or not this network's."""


class ActorNet(nn.Module):
    """f: grid (B, 25) -> body velocities (B, 3) = (x right, y forward, z up) in [-1, 1]."""

    def __init__(self, hidden: int = HIDDEN):
        super().__init__()
        self.hidden = hidden
        self.net = nn.Sequential(nn.Linear(GRID_CELLS, hidden), nn.Tanh(),
                                 nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, 3),
                                 nn.Tanh())

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        return self.net(grid)

    @torch.no_grad()
    def act(self, grid: np.ndarray) -> np.ndarray:
        """One grid (25,) -> (3,) float64."""
        x = torch.as_tensor(np.asarray(grid, np.float32).reshape(1, GRID_CELLS))
        return self.net(x)[0].double().numpy()


def online_target(prev_out: np.ndarray, gate_px: np.ndarray, img_wh: tuple[int, int],
                  d_prev_m: float, d_now_m: float) -> np.ndarray:
    """C_t of Eq. 2-3 for the previous frame's input, from its output f(FPV_{t-1}), the gate
    centre now (level-view pixels) and the distances to the gate then and now."""
    w, h = img_wh
    c = np.array(prev_out, float).copy()
    c[0] += (float(gate_px[0]) - w / 2.0) / w  # Eq. 2, x to the right
    c[2] += (h / 2.0 - float(gate_px[1])) / h  # Eq. 2, z up
    if d_prev_m > 1e-6:
        c[1] += (d_prev_m - d_now_m) / d_prev_m  # Eq. 3
    return np.clip(c, -1.0, 1.0)


def loss_o(net: ActorNet, grids: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Eq. 1 (the mean over samples and the three outputs)."""
    return ((targets - net(grids)) ** 2).mean()


class OnlineLearner:
    """Eq. 1-3 over a race: feed every action's (grid, output, gate centre, distance) with
    :meth:`observe`; :meth:`step` takes the Adam step on the samples gathered (the race's)."""

    def __init__(self, net: ActorNet, lr: float = LR, buffer: int = BUFFER):
        self.net = net
        self.opt = torch.optim.Adam(net.parameters(), lr=lr)
        self.samples: deque = deque(maxlen=buffer)
        self._prev = None  # (grid, output, distance) of the previous frame
        self.steps = 0
        self.losses: list[float] = []

    def forget_previous(self) -> None:
        """The next frame does not continue the last one (new gate, or a gap)."""
        self._prev = None

    def observe(self, grid: np.ndarray, out: np.ndarray, gate_px: np.ndarray,
                img_wh: tuple[int, int], d_m: float) -> bool:
        """One action; True when it made a sample (for the previous action)."""
        prev, self._prev = self._prev, (np.asarray(grid, np.float32), np.asarray(out), d_m)
        if prev is None:
            return False
        self.samples.append((prev[0], online_target(prev[1], gate_px, img_wh, prev[2], d_m)))
        return True

    def step(self) -> float | None:
        """One Adam step on L_o over the samples; returns L_o before it (None: no samples).
        The samples are then dropped."""
        if not self.samples:
            return None
        g = torch.as_tensor(np.stack([s[0] for s in self.samples]))
        c = torch.as_tensor(np.stack([s[1] for s in self.samples]).astype(np.float32))
        loss = loss_o(self.net, g, c)
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        self.steps += 1
        self.losses.append(loss.item())
        self.samples.clear()
        self._prev = None
        return self.losses[-1]


def save_actor(net: ActorNet, path: str | Path, meta: dict | None = None) -> None:
    """Atomically write ``net`` (a crash leaves the old file or the new one)."""
    import io

    from autopilot.paramfile import atomic_write
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "hidden": net.hidden,
                "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()},
                "meta": meta or {}}, buf)
    atomic_write(Path(path), buf.getvalue())


def load_actor(path: str | Path) -> tuple[ActorNet, dict]:
    p = Path(path)
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise VisionWeightsError(f"{p}: no such weights file") from None
    except Exception as e:  # torch raises many kinds for a corrupt or foreign file
        raise VisionWeightsError(f"{p}: not readable ({e.__class__.__name__})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise VisionWeightsError(f"{p}: not a {FORMAT} file")
    try:
        net = ActorNet(int(data["hidden"]))
        net.load_state_dict(data["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise VisionWeightsError(f"{p}: invalid contents ({e})") from None
    net.eval()
    return net, dict(data.get("meta", {}))
