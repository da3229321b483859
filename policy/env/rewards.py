"""Rewards of seed 002 (section 2.4), as pure batched functions.

Positions are component-major ``(3, N)`` NED metres; each function returns ``(N,)``. The
step goes from ``p0`` (previous position, ``p_{t-1}``) to ``p1`` (``p_t``); ``gate``
``(3, N)`` is the centre of the gate each drone is flying to (``g_k``).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class RewardSpec:
    """Reward mode and weights.

    ``mode`` 0 is the gate progress reward (eq. 3): ``gain * r_d - b |w|``; mode 1 adds path
    following and safety (eq. 4): ``gain * (r_p + r_d) + alpha * r_s - b |w|``. A collision
    or leaving the map gives ``collision_reward`` and ends the episode; passing the last gate
    gives ``finish_reward``. ``gate_reward`` (0 in the paper) is added per gate passed.
    """
    mode: int = 0
    gain: float = 1.0
    body_rate_penalty: float = 0.002  # b, per rad/s of |w| per step
    safety_alpha: float = 0.1  # alpha
    safety_d_max_m: float = 3.0  # distance to the gate plane where r_s starts to act
    collision_reward: float = -20.0
    finish_reward: float = 20.0
    gate_reward: float = 0.0

    def __post_init__(self):
        if self.mode not in (0, 1):
            raise ValueError(f"reward mode must be 0 or 1, got {self.mode!r}")

    def to_json_dict(self) -> dict[str, Any]:
        return asdict(self)


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("in,in->n", x, x))


def gate_progress(p0: np.ndarray, p1: np.ndarray, gate: np.ndarray) -> np.ndarray:
    """``r_d = |g_k - p_{t-1}| - |g_k - p_t|`` (eq. 1 without the rate penalty)."""
    return _norm(gate - p0) - _norm(gate - p1)


def path_progress(p0: np.ndarray, p1: np.ndarray, g1: np.ndarray, g2: np.ndarray) -> np.ndarray:
    """``r_p = s(p_t,proj) - s(p_{t-1},proj)`` (eq. 2): progress along the segment from the
    previous gate's centre ``g1`` to the next one's ``g2``, the projections clamped to the
    segment."""
    seg = g2 - g1
    length = np.maximum(_norm(seg), 1e-6)
    s0 = np.clip(np.einsum("in,in->n", p0 - g1, seg) / length, 0.0, length)
    s1 = np.clip(np.einsum("in,in->n", p1 - g1, seg) / length, 0.0, length)
    return s1 - s0


def safety(p: np.ndarray, gate: np.ndarray, normal: np.ndarray, width_m: np.ndarray,
           d_max_m: float) -> np.ndarray:
    """Safety reward ``r_s`` of [2] (Song et al., IROS 2021), at most 0: near the gate plane
    (distance ``d_p`` < ``d_max``) it punishes the distance ``d_n`` from the gate's normal
    axis, more sharply the closer the plane::

        f = max(1 - d_p / d_max, 0),  v = max((1 - f) w / 6, 0.05),
        r_s = -f^2 (1 - exp(-d_n^2 / (2 v)))
    """
    d = p - gate
    along = np.einsum("in,in->n", d, normal)
    d_p = np.abs(along)
    off = d - along * normal
    d_n2 = np.einsum("in,in->n", off, off)
    f = np.maximum(1.0 - d_p / d_max_m, 0.0)
    v = np.maximum((1.0 - f) * width_m / 6.0, 0.05)
    return -(f * f) * (1.0 - np.exp(-0.5 * d_n2 / v))


def step_reward(spec: RewardSpec, p0, p1, gate, seg_start, normal, width_m,
                omega: np.ndarray) -> np.ndarray:
    """The per-step reward of ``spec.mode`` (eq. 3 or eq. 4), terminal rewards excluded."""
    r_d = gate_progress(p0, p1, gate)
    penalty = spec.body_rate_penalty * _norm(omega)
    if spec.mode == 0:
        return spec.gain * r_d - penalty  # eq. 3
    r_p = path_progress(p0, p1, seg_start, gate)
    r_s = safety(p1, gate, normal, width_m, spec.safety_d_max_m)
    return spec.gain * (r_p + r_d) + spec.safety_alpha * r_s - penalty  # eq. 4
