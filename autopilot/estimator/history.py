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

from bisect import bisect_right
from collections import deque
from operator import itemgetter

_time_of = itemgetter(0)  # an entry's time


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

    Each entry is ``(time_us, p, v, cp, cv)``, times strictly increasing, where ``cp, cv``
    are the running sums of all corrections at the time the entry was written. Entries hold
    references to 3-sequences that the filter never mutates (it keeps its state in tuples and
    replaces them), so appending costs no copy. Positions and velocities come back as tuples of
    floats.
    """

    def __init__(self, maxlen: int):
        self.entries: deque = deque(maxlen=maxlen)
        self.corr_p = (0.0, 0.0, 0.0)  # running sum of position corrections (m)
        self.corr_v = (0.0, 0.0, 0.0)  # running sum of velocity corrections (m/s)

    def clear(self) -> None:
        self.entries.clear()

    def append(self, time_us: int, p, v) -> None:
        self.entries.append((time_us, p, v, self.corr_p, self.corr_v))

    def correct(self, dp=None, dv=None) -> None:
        """Record a correction applied to the current state (new tuples, never in place)."""
        if dp is not None:
            c = self.corr_p
            self.corr_p = (c[0] + float(dp[0]), c[1] + float(dp[1]), c[2] + float(dp[2]))
        if dv is not None:
            c = self.corr_v
            self.corr_v = (c[0] + float(dv[0]), c[1] + float(dv[1]), c[2] + float(dv[2]))

    def _corrected(self, entry) -> tuple[tuple, tuple]:
        # x + (corrections now - corrections when the entry was written)
        _t, p, v, cp, cv = entry
        kp, kv = self.corr_p, self.corr_v
        return ((p[0] + (kp[0] - cp[0]), p[1] + (kp[1] - cp[1]), p[2] + (kp[2] - cp[2])),
                (v[0] + (kv[0] - cv[0]), v[1] + (kv[1] - cv[1]), v[2] + (kv[2] - cv[2])))

    def at(self, time_us: int) -> tuple[tuple, tuple, bool] | None:
        """Corrected (p, v, in_range) at ``time_us``, linearly interpolated; ``None`` if empty.

        ``in_range`` is False when ``time_us`` is older than the oldest entry (then the oldest
        entry is returned); a time at or after the newest entry gives the newest."""
        e = self.entries
        if not e:
            return None
        i = bisect_right(e, time_us, key=_time_of) - 1  # the newest entry not after time_us
        if i < 0:
            p, v = self._corrected(e[0])
            return p, v, False
        older = e[i]
        p0, v0 = self._corrected(older)
        if i == len(e) - 1 or older[0] == time_us:
            return p0, v0, True
        newer = e[i + 1]
        p1, v1 = self._corrected(newer)
        a = (time_us - older[0]) / (newer[0] - older[0])
        return ((p0[0] + a * (p1[0] - p0[0]), p0[1] + a * (p1[1] - p0[1]),
                 p0[2] + a * (p1[2] - p0[2])),
                (v0[0] + a * (v1[0] - v0[0]), v0[1] + a * (v1[1] - v0[1]),
                 v0[2] + a * (v1[2] - v0[2])), True)
