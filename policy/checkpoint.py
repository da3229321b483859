"""Checkpoints: the network weights together with everything needed to run them again.

A checkpoint is a ``torch.save`` of a plain dictionary (loadable with
``torch.load(..., weights_only=True)``): ``format``, ``state_dict``, ``arch``, and the
metadata: ``course`` (name, file, its SHA-256 and text, laps, gates), ``obs_spec``,
``action_spec``, ``env`` (the whole :class:`policy.env.racing.EnvConfig`), ``params`` (the
identified dynamics), ``git`` (commit and whether the tree was dirty), ``args`` (the
training arguments) and ``train`` (steps, wall-clock, evaluation at save time).
"""
from __future__ import annotations

import hashlib
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from missions.course import Course, resolve_course_path
from policy.agent import Agent
from policy.env.params import QuadParams, params_from_dict
from policy.env.rewards import RewardSpec
from policy.env.racing import EnvConfig, InitSpec
from policy.env.params import Randomization
from policy.env.spec import ActionSpec, ObsSpec, spec_from_dict

FORMAT = "mavrace-ppo/1"
REPO_ROOT = Path(__file__).resolve().parent.parent


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or not a mavrace policy."""


def git_state(root: Path = REPO_ROOT) -> dict[str, Any]:
    """The commit the code was at and whether the tree had changes (None outside git)."""
    def run(*cmd: str) -> str | None:
        try:
            return subprocess.run(["git", *cmd], cwd=root, capture_output=True, text=True,
                                  timeout=10, check=True).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return None
    commit = run("rev-parse", "HEAD")
    status = run("status", "--porcelain")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def course_meta(course: Course) -> dict[str, Any]:
    """Name, file, its SHA-256 and text, laps and gates of the course trained on."""
    src = resolve_course_path(course.source) if course.source else None
    data = src.read_bytes() if src is not None and src.exists() else None
    return {"name": course.name, "file": str(src) if src else None,
            "sha256": hashlib.sha256(data).hexdigest() if data is not None else None,
            "text": data.decode("utf-8") if data is not None else None, "laps": course.laps,
            "gates": [{"north_m": g.north_m, "east_m": g.east_m, "down_m": g.down_m,
                       "yaw_deg": g.yaw_deg, "width_m": g.width_m, "height_m": g.height_m,
                       "thickness_m": g.thickness_m} for g in course.gates]}


def save_checkpoint(path: str | Path, agent: Agent, course: Course, params: QuadParams,
                    cfg: EnvConfig, args: dict[str, Any], train: dict[str, Any]) -> None:
    data = {"format": FORMAT, "state_dict": {k: v.detach().clone()
                                             for k, v in agent.state_dict().items()},
            "arch": agent.arch(), "course": course_meta(course),
            "obs_spec": cfg.obs.to_json_dict(), "action_spec": cfg.action.to_json_dict(),
            "env": cfg.to_json_dict(), "params": params.to_json_dict(), "git": git_state(),
            "args": args, "train": train}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    torch.save(data, path)


@dataclass(frozen=True)
class Policy:
    """A loaded checkpoint: the agent (eval mode) and its metadata."""
    agent: Agent
    meta: dict[str, Any]
    config: EnvConfig
    params: QuadParams
    path: str

    def act(self, obs, deterministic: bool = True):
        """(N, D) float32 observations -> (N, 4) numpy actions."""
        with torch.no_grad():
            return self.agent.act(torch.as_tensor(obs), deterministic).numpy()


def _init_spec(data: dict[str, Any]) -> InitSpec:
    kw = dict(data)
    if "airborne_alt_m" in kw:
        kw["airborne_alt_m"] = tuple(kw["airborne_alt_m"])
    kw.setdefault("airborne", 0.0)  # older checkpoints had no airborne starts
    return InitSpec(**kw)


def env_config_from_meta(env: dict[str, Any]) -> EnvConfig:
    return EnvConfig(dt_s=float(env["dt_s"]), substeps=int(env["substeps"]),
                     max_episode_s=float(env["max_episode_s"]),
                     end_on_miss=bool(env.get("end_on_miss", False)),  # older checkpoints
                     miss_margin_m=float(env.get("miss_margin_m", 2.0)),
                     obs=spec_from_dict(ObsSpec, env["obs"]),
                     action=spec_from_dict(ActionSpec, env["action"]),
                     reward=RewardSpec(**env["reward"]), init=_init_spec(env["init"]),
                     randomization=Randomization(**{"obs_pos_bias_m": 0.0, "obs_vel_noise_mps": 0.0,
                                                    **env["randomization"]}))


def load_checkpoint(path: str | Path) -> Policy:
    p = Path(path)
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{p}: no such checkpoint") from None
    except Exception as e:  # torch raises many kinds for a corrupt or foreign file
        raise CheckpointError(f"{p}: not a readable checkpoint ({e.__class__.__name__}: "
                              f"{str(e)[:200]})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{p}: not a mavrace PPO checkpoint (format "
                              f"{data.get('format') if isinstance(data, dict) else '?'!r})")
    try:
        arch = data["arch"]
        agent = Agent(int(arch["obs_dim"]), int(arch["act_dim"]), int(arch["hidden"]),
                      int(arch["layers"]))
        agent.load_state_dict(data["state_dict"])
        cfg = env_config_from_meta(data["env"])
        params = params_from_dict(data["params"], f"{p}: params")
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{p}: invalid checkpoint contents ({e})") from None
    agent.eval()
    return Policy(agent, data, cfg, params, str(p))
