"""The observation, as a pure function of the drone state and the gates ahead.

:func:`observe` is the batched kernel the training environment calls every step;
:func:`build_observation` wraps it for one drone, so a navigator flying the policy in the
autopilot builds exactly the same vector from its estimate (position, velocity, attitude),
the race's gate list and the index of the next gate. Layout: :class:`policy.env.spec.ObsSpec`.

Gates are taken in race order (:func:`race_gates`: the course's gates repeated per lap). The
gate following the final one is a virtual gate ``FINAL_LOOKAHEAD_M`` beyond it along its
normal (fly straight on through the finish).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from missions.course import Course, Gate
from missions.frames import quat_to_rotmat
from policy.env.spec import ObsSpec
from sitl.world import gate_corners

FINAL_LOOKAHEAD_M = 5.0
F32 = np.float32


def race_gates(course: Course) -> list[Gate]:
    """The gates in the order they are flown: every lap in turn."""
    return list(course.gates) * course.laps


def corner_table(gates: Sequence[Gate]) -> np.ndarray:
    """(K + 1, 12) float32: row k holds gate k's four inner corners (x, y, z each, NED m),
    row K the virtual gate after the last."""
    if not gates:
        raise ValueError("a race needs at least one gate")
    rows = [gate_corners(g).reshape(12) for g in gates]
    last = gates[-1]
    yaw = np.radians(last.yaw_deg)
    ahead = np.tile([np.cos(yaw) * FINAL_LOOKAHEAD_M, np.sin(yaw) * FINAL_LOOKAHEAD_M, 0.0], 4)
    rows.append(rows[-1] + ahead)
    return np.array(rows, dtype=F32)


def _heading(rot: np.ndarray):
    """cos and sin of the drone's yaw from rotation rows (9, N)."""
    c, s = rot[0], rot[3]
    h = np.sqrt(c * c + s * s)
    small = h < 1e-6
    h = np.where(small, 1.0, h)
    return np.where(small, 1.0, c / h), np.where(small, 0.0, s / h)


def observe(spec: ObsSpec, pos: np.ndarray, vel: np.ndarray, rot: np.ndarray,
            next_corners: np.ndarray, follow_corners: np.ndarray, rates: np.ndarray,
            last_action: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Observations (spec.dim, N) of N drones, component-major.

    ``pos``, ``vel`` (3, N) NED; ``rot`` (9, N) body -> world rotation, row-major;
    ``next_corners``, ``follow_corners`` (12, N) NED corner coordinates (as
    :func:`corner_table` rows); ``rates`` (3, N) FRD rad/s; ``last_action`` (4, N).
    """
    n = pos.shape[1]
    o = np.empty((spec.dim, n), F32) if out is None else out
    dp = next_corners.reshape(4, 3, n) - pos[None]  # (4, 3, N) corners - drone
    dc = (follow_corners - next_corners).reshape(4, 3, n)
    if spec.frame == "world":
        o[0:3] = vel
        o[3:12] = rot
        o[12:24] = dp.reshape(12, n)
        o[24:36] = dc.reshape(12, n)
    else:
        c, s = _heading(rot)
        o[0] = c * vel[0] + s * vel[1]
        o[1] = c * vel[1] - s * vel[0]
        o[2] = vel[2]
        o[3:6] = c * rot[0:3] + s * rot[3:6]
        o[6:9] = c * rot[3:6] - s * rot[0:3]
        o[9:12] = rot[6:9]
        for block, d in ((12, dp), (24, dc)):
            view = o[block:block + 12].reshape(4, 3, n)
            view[:, 0] = c * d[:, 0] + s * d[:, 1]
            view[:, 1] = c * d[:, 1] - s * d[:, 0]
            view[:, 2] = d[:, 2]
    k = 36
    if spec.rates:
        o[k:k + 3] = rates
        k += 3
    if spec.last_action:
        o[k:k + 4] = last_action
    return o


def build_observation(position_ned_m, velocity_ned_mps, attitude, gates: Sequence[Gate],
                      next_gate_index: int, *, spec: ObsSpec = ObsSpec(),
                      rates_frd_radps=(0.0, 0.0, 0.0),
                      last_action=(0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """The (spec.dim,) float32 observation of one drone.

    ``attitude``: body (FRD) -> world (NED) rotation as a (3, 3) matrix or a (4,)
    quaternion w-x-y-z; ``gates``: race order (:func:`race_gates`); ``next_gate_index``:
    the gate to fly through next, 0 <= index < len(gates)."""
    att = np.asarray(attitude, dtype=float)
    if att.shape == (4,):
        rot = quat_to_rotmat(att / np.linalg.norm(att))
    elif att.shape == (3, 3):
        rot = att
    else:
        raise ValueError(f"attitude must be a (4,) quaternion or a (3, 3) matrix, got "
                         f"shape {att.shape}")
    if not 0 <= next_gate_index < len(gates):
        raise ValueError(f"next_gate_index {next_gate_index} is outside 0..{len(gates) - 1}")
    table = corner_table(gates)
    col = lambda x, k: np.asarray(x, dtype=F32).reshape(k, 1)  # noqa: E731
    return observe(spec, col(position_ned_m, 3), col(velocity_ned_mps, 3), col(rot, 9),
                   table[next_gate_index].reshape(12, 1), table[next_gate_index + 1]
                   .reshape(12, 1), col(rates_frd_radps, 3), col(last_action, 4))[:, 0]
