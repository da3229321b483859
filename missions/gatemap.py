"""The gate map a flyer is given: the course's gates, perturbed by ``gate_map_noise``.

Game of Drones tiers 2 and 3 handed the racer a map whose gate poses were off by up to a few
metres; the racer had to find the true gates with its camera. ``flyer_gates`` applies the same
kind of error, deterministically from the course's noise seed: a Gaussian offset of each gate
centre (std ``position_std_m`` per horizontal axis, half of it vertically) and of its yaw (std
``yaw_std_deg``). Sizes are not perturbed. The referee always judges the true gates.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from missions.course import Course, Gate


def flyer_gates(course: Course, noisy: bool = True) -> tuple[Gate, ...]:
    noise = course.gate_map_noise
    if not noisy or (noise.position_std_m == 0 and noise.yaw_std_deg == 0):
        return course.gates
    rng = np.random.default_rng(noise.seed)
    out = []
    for g in course.gates:
        dn, de, dd = rng.standard_normal(3) * noise.position_std_m * np.array([1.0, 1.0, 0.5])
        dyaw = rng.standard_normal() * noise.yaw_std_deg
        out.append(replace(g, north_m=g.north_m + float(dn), east_m=g.east_m + float(de),
                           down_m=min(g.down_m + float(dd), -0.5), yaw_deg=g.yaw_deg + float(dyaw)))
    return tuple(out)
