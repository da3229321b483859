"""The actor-critic network and the observation normalizer (torch).

Separate actor and critic MLPs (tanh, orthogonal initialization as in CleanRL's
``ppo_continuous_action.py``), a state-independent log standard deviation, and a running
mean / variance of the observations kept as buffers, so the checkpoint carries them.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


class RunningNorm(nn.Module):
    """Running mean and variance (parallel algorithm of Chan et al.), applied as
    ``clip((x - mean) / sqrt(var + eps), -clip, clip)``."""

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.tensor(1e-4))
        self.clip, self.eps = clip, eps

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        batch_mean, batch_var, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean += delta * n / total
        m2 = self.var * self.count + batch_var * n + delta ** 2 * self.count * n / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp((x - self.mean) / torch.sqrt(self.var + self.eps),
                           -self.clip, self.clip)


def _layer(n_in: int, n_out: int, std: float = float(np.sqrt(2))) -> nn.Linear:
    layer = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, 0.0)
    return layer


def mlp(n_in: int, hidden: int, layers: int, n_out: int, out_std: float) -> nn.Sequential:
    mods: list[nn.Module] = []
    width = n_in
    for _ in range(layers):
        mods += [_layer(width, hidden), nn.Tanh()]
        width = hidden
    mods.append(_layer(width, n_out, out_std))
    return nn.Sequential(*mods)


class Agent(nn.Module):
    """Gaussian policy over ``act_dim`` actions (clipped to [-1, 1] by the environment)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 128, layers: int = 2,
                 init_log_std: float = -0.5):
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden, self.layers = obs_dim, act_dim, hidden, layers
        self.obs_norm = RunningNorm(obs_dim)
        self.critic = mlp(obs_dim, hidden, layers, 1, 1.0)
        self.actor_mean = mlp(obs_dim, hidden, layers, act_dim, 0.01)
        self.actor_logstd = nn.Parameter(torch.full((1, act_dim), float(init_log_std)))

    def arch(self) -> dict:
        return {"obs_dim": self.obs_dim, "act_dim": self.act_dim, "hidden": self.hidden,
                "layers": self.layers}

    def get_value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(self.obs_norm(obs)).squeeze(-1)

    def get_action_and_value(self, obs: torch.Tensor, action: torch.Tensor | None = None):
        """Sample (or score ``action``): action, log-prob, entropy, value. The diagonal
        Gaussian is written out (torch.distributions' checks cost more than the network)."""
        x = self.obs_norm(obs)
        mean = self.actor_mean(x)
        log_std = self.actor_logstd.expand_as(mean)
        std = torch.exp(log_std)
        if action is None:
            with torch.no_grad():
                action = mean + std * torch.randn_like(mean)
        z = (action - mean) / std
        logprob = (-0.5 * z * z - log_std - HALF_LOG_2PI).sum(-1)
        entropy = (0.5 + HALF_LOG_2PI + log_std).sum(-1)
        return action, logprob, entropy, self.critic(x).squeeze(-1)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        mean = self.actor_mean(self.obs_norm(obs))
        if deterministic:
            return mean
        return mean + torch.exp(self.actor_logstd) * torch.randn_like(mean)
