"""Observation and action specifications: what the policy sees and what its outputs mean.

Both are small frozen dataclasses saved in every checkpoint, so a policy is always run with
the spaces it was trained on (:mod:`policy.checkpoint`).

Action (4 numbers, each clipped to [-1, 1]):

* ``mode="rates"`` (the default; seed 002's body-rate control): ``a[0]`` is the collective
  thrust, ``thrust_norm = ((a[0] + 1) / 2) ** thrust_exponent`` in [0, 1], the autopilot's
  ``RatesSetpoint.thrust_norm`` (fraction of full thrust; the exponent puts the hover at
  ``a[0] = 0``); ``a[1:4]`` are the body rates ``a[1:4] * rate_max_radps`` in rad/s, FRD
  (p roll right-side-down, q pitch nose-up, r yaw clockwise from above), the autopilot's
  ``RatesSetpoint.rates_frd_radps``.
* ``mode="rotor"`` (seed 002's rotor-speed control, for comparison): ``a[i]`` sets the
  speed fraction of rotor ``i`` (PX4 quad-X order), ``((a[i] + 1) / 2) ** (thrust_exponent
  / 2)``, so that its thrust fraction (speed squared) is the same curve as above.

Observation (seed 002 section 2.3.2 and [1]; component order fixed by :meth:`ObsSpec.names`):
velocity (3), rotation matrix body -> frame (9, row-major), the next gate's four inner
corners relative to the drone (12), the following gate's corners relative to the next gate's
(12) - the 36 of the paper - then, as additions, the body rates (3, rad/s FRD) and the
previous action (4). ``frame="world"`` expresses the vectors in world NED as the paper does;
``frame="heading"`` (the default) in the drone's heading frame (NED turned by the drone's
yaw), which makes the policy independent of the course's orientation: the eight identical
turns of circle8 look the same to it.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

FRAMES = ("heading", "world")
ACTION_MODES = ("rates", "rotor")


class SpecError(ValueError):
    """An observation or action specification is invalid."""


@dataclass(frozen=True)
class ObsSpec:
    frame: str = "heading"
    rates: bool = True
    last_action: bool = True

    def __post_init__(self):
        if self.frame not in FRAMES:
            raise SpecError(f"observation frame must be one of {FRAMES}, got {self.frame!r}")

    @property
    def dim(self) -> int:
        return 36 + 3 * self.rates + 4 * self.last_action

    def names(self) -> list[str]:
        xyz = ("x", "y", "z")
        out = [f"vel_{a}" for a in xyz] + [f"rot_{i}{j}" for i in range(3) for j in range(3)]
        out += [f"next_c{k}_{a}" for k in range(4) for a in xyz]
        out += [f"follow_c{k}_{a}" for k in range(4) for a in xyz]
        if self.rates:
            out += ["rate_p", "rate_q", "rate_r"]
        if self.last_action:
            out += [f"last_a{i}" for i in range(4)]
        return out

    def to_json_dict(self) -> dict[str, Any]:
        return {**asdict(self), "dim": self.dim, "names": self.names()}


@dataclass(frozen=True)
class ActionSpec:
    mode: str = "rates"
    rate_max_radps: tuple[float, float, float] = (8.0, 8.0, 3.0)
    thrust_exponent: float = 2.56  # log(hover) / log(0.5) for racer5's hover 0.169

    def __post_init__(self):
        if self.mode not in ACTION_MODES:
            raise SpecError(f"action mode must be one of {ACTION_MODES}, got {self.mode!r}")
        if len(self.rate_max_radps) != 3 or min(self.rate_max_radps) <= 0:
            raise SpecError("rate_max_radps must be three positive numbers")
        if not self.thrust_exponent > 0:
            raise SpecError("thrust_exponent must be > 0")

    @classmethod
    def for_hover(cls, hover_thrust_norm: float, **kw) -> "ActionSpec":
        """The spec whose zero thrust action is ``hover_thrust_norm``."""
        return cls(thrust_exponent=math.log(hover_thrust_norm) / math.log(0.5), **kw)

    def commands(self, action: np.ndarray) -> np.ndarray:
        """(4, N) actions (clipped here) -> (4, N) float32 commands of
        :meth:`policy.env.dynamics.QuadBatch.step`."""
        a = np.clip(action, -1.0, 1.0).astype(np.float32)
        half = (a + 1.0) * 0.5
        out = np.empty_like(a)
        if self.mode == "rates":
            out[0] = half[0] ** np.float32(self.thrust_exponent)
            out[1:4] = a[1:4] * np.asarray(self.rate_max_radps, np.float32)[:, None]
        else:
            out[:] = half ** np.float32(self.thrust_exponent / 2)
        return out

    def to_json_dict(self) -> dict[str, Any]:
        return {**asdict(self), "rate_max_radps": list(self.rate_max_radps)}


def action_to_rates_setpoint(action, spec: ActionSpec) -> tuple[np.ndarray, float]:
    """One rates-mode action (4,) -> (rates_frd_radps (3,), thrust_norm): the fields of
    :class:`autopilot.messages.RatesSetpoint`, for a navigator that flies the policy."""
    if spec.mode != "rates":
        raise SpecError("only a rates-mode policy maps onto a RatesSetpoint")
    cmd = spec.commands(np.asarray(action, dtype=np.float32).reshape(4, 1))[:, 0]
    return cmd[1:4].astype(float), float(cmd[0])


def spec_from_dict(cls, data: dict[str, Any]):
    """Rebuild an :class:`ObsSpec` or :class:`ActionSpec` saved by ``to_json_dict``."""
    keys = {"frame", "rates", "last_action"} if cls is ObsSpec else \
        {"mode", "rate_max_radps", "thrust_exponent"}
    kw = {k: data[k] for k in keys if k in data}
    if "rate_max_radps" in kw:
        kw["rate_max_radps"] = tuple(float(x) for x in kw["rate_max_radps"])
    return cls(**kw)
