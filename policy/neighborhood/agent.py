"""Seed 003's joint neural network (JNN) and its checkpoints.

The depth image goes through a small CNN; its flattened output is concatenated with the
scalar part of the state and a fully connected layer maps the joint vector to the five
Q-values (plain head, or dueling with ``dueling=True``; :class:`policy.dqn.QHead`).

Checkpoint (``torch.save`` of a dict): ``state_dict``, ``network`` (constructor keywords),
``env_config`` (:class:`~policy.neighborhood.env.EnvConfig` fields), ``course``, ``scenario``
(random drones), ``args`` (the :class:`policy.dqn.Args` trained with) and ``train`` (steps,
episodes, wall time).
"""
from __future__ import annotations

from dataclasses import asdict, fields
from pathlib import Path

import torch
import torch.nn as nn

from policy.dqn import QHead
from policy.neighborhood.env import ACTIONS, N_SCALARS, EnvConfig


class CheckpointError(ValueError):
    """A DQN checkpoint is missing or does not hold a joint network."""


class JointNet(nn.Module):
    """obs {"depth": (B, 1, H, W) uint8, "scalars": (B, S) float32} -> Q (B, A)."""

    def __init__(self, img_h: int = 20, img_w: int = 100, n_scalars: int = N_SCALARS,
                 n_actions: int = len(ACTIONS), dueling: bool = False, hidden: int = 128,
                 channels: tuple[int, int, int] = (8, 16, 16)):
        super().__init__()
        self.kwargs = dict(img_h=img_h, img_w=img_w, n_scalars=n_scalars,
                           n_actions=n_actions, dueling=dueling, hidden=hidden,
                           channels=tuple(channels))
        c1, c2, c3 = channels
        self.cnn = nn.Sequential(
            nn.Conv2d(1, c1, kernel_size=5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(c1, c2, kernel_size=3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(c2, c3, kernel_size=3, stride=2, padding=1), nn.ReLU(),
            nn.Flatten())
        with torch.no_grad():
            n_flat = self.cnn(torch.zeros(1, 1, img_h, img_w)).shape[1]
        # the concatenation layer joins the flattened image features with the scalars
        self.joint = nn.Sequential(nn.Linear(n_flat + n_scalars, hidden), nn.ReLU())
        self.head = QHead(hidden, n_actions, dueling)

    def forward(self, obs: dict) -> torch.Tensor:
        img = obs["depth"].float() / 255.0
        h = torch.cat([self.cnn(img), obs["scalars"].float()], dim=1)
        return self.head(self.joint(h))


def save_checkpoint(path: Path, net: JointNet, cfg: EnvConfig, scenario: int, args: dict,
                    train: dict, course: str = "neighborhood") -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": net.state_dict(), "network": net.kwargs,
                "env_config": asdict(cfg), "course": course, "scenario": int(scenario),
                "args": args, "train": train}, path)


def load_checkpoint(path: Path) -> tuple[JointNet, EnvConfig, dict]:
    """The network (eval mode), its environment configuration and the whole record."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such DQN checkpoint")
    try:
        rec = torch.load(path, map_location="cpu", weights_only=False)
        net = JointNet(**rec["network"])
        net.load_state_dict(rec["state_dict"])
        names = {f.name for f in fields(EnvConfig)}
        cfg = EnvConfig(**{k: (tuple(v) if isinstance(v, list) else v)
                           for k, v in rec["env_config"].items() if k in names})
    except (KeyError, TypeError, RuntimeError, ValueError) as e:
        raise CheckpointError(f"{path}: not a DQN checkpoint ({e})") from None
    net.eval()
    return net, cfg, rec
