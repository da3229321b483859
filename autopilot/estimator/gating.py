"""Innovation gating, PX4 EKF2 style. Pure functions, no state.

For a measurement ``z`` with prediction ``h(x)`` the innovation is ``y = z - h(x)`` and its
variance ``S = H P H' + R``. PX4 compares each axis with a gate given in standard deviations::

    test_ratio = y^2 / (gate^2 * S)          (EKF2 ``_aid_src_*.test_ratio``)

A ratio above 1 means the innovation lies outside ``gate`` standard deviations: the measurement
is rejected. A vector measurement (GPS horizontal position, GPS velocity, the 3 magnetometer
axes) is fused only if every axis passes; the reported ratio is the largest one.
"""
from __future__ import annotations

import numpy as np


def innovation_test_ratios(innovation: np.ndarray, innovation_var: np.ndarray,
                gate_sd: float | np.ndarray) -> np.ndarray:
    """Per-axis test ratio ``y^2 / (gate^2 * S)``; arrays of equal shape (or a scalar gate)."""
    s = np.asarray(innovation_var, dtype=float)
    if not (s > 0.0).all():
        raise ValueError("innovation variance must be positive")
    y = np.asarray(innovation, dtype=float)
    g = np.asarray(gate_sd, dtype=float)
    return y * y / (g * g * s)


def passes(ratios: np.ndarray) -> bool:
    """True when every axis lies inside its gate (PX4 rejects the vector if any axis fails)."""
    return bool(np.max(ratios) <= 1.0)


def innovation_test_ratio(innovation: float, innovation_var: float, gate_sd: float) -> float:
    """:func:`innovation_test_ratios` for one axis, on Python floats."""
    if not innovation_var > 0.0:
        raise ValueError("innovation variance must be positive")
    return innovation * innovation / (gate_sd * gate_sd * innovation_var)
