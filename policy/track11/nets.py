"""Networks for the state images of :mod:`policy.track11.state`: a small CNN trunk (the
SB3 ``CnnPolicy`` the paper used, scaled down to a 24 x 32 image), an actor-critic on it
(A2C, PPO) and a Q-network (DQN, ending in :class:`policy.dqn.QHead`).

Inputs are uint8 images (B, C, H, W); the trunk scales them to [0, 1].
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical

from policy.dqn import QHead


def _init(layer: nn.Module, gain: float = float(np.sqrt(2))) -> nn.Module:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.constant_(layer.bias, 0.0)
    return layer


class Trunk(nn.Module):
    """(B, C, H, W) uint8 -> (B, features)."""

    def __init__(self, shape: tuple[int, int, int], features: int = 64):
        super().__init__()
        c, h, w = shape
        self.conv = nn.Sequential(
            _init(nn.Conv2d(c, 8, 5, stride=2, padding=2)), nn.ReLU(),
            _init(nn.Conv2d(8, 16, 3, stride=2, padding=1)), nn.ReLU(),
            _init(nn.Conv2d(16, 16, 3, stride=2, padding=1)), nn.ReLU(),
            nn.Flatten())
        with torch.no_grad():
            n = self.conv(torch.zeros(1, c, h, w)).shape[1]
        self.fc = nn.Sequential(_init(nn.Linear(n, features)), nn.ReLU())
        self.features = features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.conv(x.float() / 255.0))


class ActorCritic(nn.Module):
    """Shared trunk, a categorical policy head and a value head."""

    def __init__(self, shape: tuple[int, int, int], n_actions: int, features: int = 64):
        super().__init__()
        self.trunk = Trunk(shape, features)
        self.actor = _init(nn.Linear(features, n_actions), 0.01)
        self.critic = _init(nn.Linear(features, 1), 1.0)

    def get_value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(self.trunk(x)).squeeze(-1)

    def get_action_and_value(self, x: torch.Tensor, action: torch.Tensor | None = None):
        """(action, log pi(action), entropy, V) for a batch, sampling when ``action`` is None."""
        h = self.trunk(x)
        dist = Categorical(logits=self.actor(h))
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action), dist.entropy(), self.critic(h).squeeze(-1)

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        logits = self.actor(self.trunk(torch.as_tensor(obs)))
        if deterministic:
            return logits.argmax(dim=1).numpy()
        return Categorical(logits=logits).sample().numpy()


class QNetwork(nn.Module):
    """Trunk + :class:`policy.dqn.QHead`: Q-values (B, n_actions)."""

    def __init__(self, shape: tuple[int, int, int], n_actions: int, features: int = 64):
        super().__init__()
        self.trunk = Trunk(shape, features)
        self.head = QHead(features, n_actions)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(x))

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        return self(torch.as_tensor(obs)).argmax(dim=1).numpy()
