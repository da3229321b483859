"""Delayed measurements: the time a measurement is valid at and the state at that time.

GPS reaches the autopilot about 120 ms after it was measured (docs/sensors.md). Comparing it
with the *current* position would, at 10 m/s, see a 1.2 m innovation that is really latency.
Instead of running the whole filter on a delayed time horizon with an output predictor (EKF2),
this estimator keeps a short history of its own nominal position and velocity, one entry per
IMU sample, and forms the innovation against the state at the measurement's time of validity::

    y = z(t_v) - x(t_v)        x(t_v) interpolated in the history

The Kalman correction computed from ``y`` is then applied to the current state (the error is
taken to be constant across the delay, a first-order approximation that holds while the delay
is short against the filter's time constants). Every correction is also remembered as a
running sum, so that a later measurement compares against a past state *plus* the corrections
made since: the same innovation is never fused twice.
"""
from __future__ import annotations

from collections import deque

import numpy as np


def time_of_validity_us(stamp_us: int, now_us: int, delay_us: int) -> int:
    """When a measurement stamped ``stamp_us`` and received at ``now_us`` was valid.

    A link may stamp a measurement with its sampling time (sitl/link.py puts the sample time in
    HIL_GPS ``time_usec``) or with its arrival time (PX4 drivers do; EKF2 then subtracts
    EKF2_GPS_DELAY). Both are handled: the measurement is taken to be no newer than its stamp
    and no newer than ``delay_us`` before its arrival::

        t_v = min(stamp, now - delay)
    """
    return min(int(stamp_us), int(now_us) - int(delay_us))


class StateHistory:
    """Nominal position and velocity over the last ``maxlen`` IMU samples, with corrections.

    Each entry is ``(time_us, p, v, cp, cv)`` where ``cp, cv`` are the running sums of all
    corrections at the time the entry was written. Entries hold references to arrays that the
    filter never mutates (it replaces them), so appending costs no copy.
    """

    def __init__(self, maxlen: int):
        self.entries: deque = deque(maxlen=maxlen)
        self.corr_p = np.zeros(3)  # running sum of position corrections (m)
        self.corr_v = np.zeros(3)  # running sum of velocity corrections (m/s)

    def clear(self) -> None:
        self.entries.clear()

    def append(self, time_us: int, p: np.ndarray, v: np.ndarray) -> None:
        self.entries.append((time_us, p, v, self.corr_p, self.corr_v))

    def correct(self, dp: np.ndarray | None = None, dv: np.ndarray | None = None) -> None:
        """Record a correction applied to the current state (new arrays, never in place)."""
        if dp is not None:
            self.corr_p = self.corr_p + dp
        if dv is not None:
            self.corr_v = self.corr_v + dv

    def _corrected(self, entry) -> tuple[np.ndarray, np.ndarray]:
        _t, p, v, cp, cv = entry
        return p + (self.corr_p - cp), v + (self.corr_v - cv)

    def at(self, time_us: int) -> tuple[np.ndarray, np.ndarray, bool] | None:
        """Corrected (p, v, in_range) at ``time_us``, linearly interpolated; ``None`` if empty.

        ``in_range`` is False when ``time_us`` is older than the oldest entry (then the oldest
        entry is returned); a time at or after the newest entry gives the newest."""
        e = self.entries
        if not e:
            return None
        if time_us >= e[-1][0]:
            p, v = self._corrected(e[-1])
            return p, v, True
        newer = None
        for entry in reversed(e):
            if entry[0] <= time_us:
                p0, v0 = self._corrected(entry)
                if newer is None or newer[0] == entry[0]:
                    return p0, v0, True
                p1, v1 = self._corrected(newer)
                a = (time_us - entry[0]) / (newer[0] - entry[0])
                return p0 + a * (p1 - p0), v0 + a * (v1 - v0), True
            newer = entry
        p, v = self._corrected(e[0])
        return p, v, False
