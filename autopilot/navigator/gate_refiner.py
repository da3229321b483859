"""Gate map refinement from the camera: each mapped gate centre, corrected by what is seen.

Pure: frames, the camera model and the estimate come in with their time stamps. For the gate
being flown to (and the one after it), every complete detection of the RGB frame is located
(:func:`autopilot.perception.locate_gate`); the observation nearest to the gate's current
centre, within ``ASSOC_RADIUS_M`` of it and nearer to it than to any other gate's centre,
is fused with the map as a weighted mean (inverse variances):

    c = (c_map / s_map^2 + sum_k c_k / s_k^2) / (1 / s_map^2 + sum_k 1 / s_k^2)
    s_k = OBS_STD_M + OBS_STD_PER_M * range_k

Observations beyond ``MAX_RANGE_M`` or closer than ``MIN_RANGE_M`` are not used, nor, once a
gate has ``MIN_FOR_OUTLIER`` observations, one farther than ``OUTLIER_SD`` of its own
standard deviation from the fused centre. The observations are in the estimator's frame,
so the refined map is too: flying it with the estimate cancels the estimate's own slowly
wandering GPS error as well as the map's.
"""
from __future__ import annotations

import numpy as np

from autopilot.mission import RaceGate
from autopilot.perception import detect_gates, locate_gate

ASSOC_RADIUS_M = 5.0  # the godrones map is off by up to 3.8 m
MIN_RANGE_M, MAX_RANGE_M = 1.2, 14.0
MAP_STD_M = 1.0  # how far a mapped centre is trusted
OBS_STD_M, OBS_STD_PER_M = 0.05, 0.03  # measured: tests/test_perception.py
OUTLIER_SD, MIN_FOR_OUTLIER = 4.0, 3
DEFAULT_BAR_M = 0.1  # bar width assumed when only the outer outline is seen


class GateRefiner:
    """Refined gate centres for one race's gate list."""

    def __init__(self, gates: tuple[RaceGate, ...]):
        self.gates = gates
        self._centre = [np.array(g.position_ned_m, float) for g in gates]
        self._info = [1.0 / MAP_STD_M ** 2] * len(gates)
        self._sum = [c / MAP_STD_M ** 2 for c in self._centre]
        self.observations = [0] * len(gates)
        self._last_frame_us: int | None = None

    def centre(self, i: int) -> np.ndarray:
        return self._centre[i]

    def gate(self, i: int) -> RaceGate:
        """Gate ``i`` with its refined centre."""
        g = self.gates[i]
        if self.observations[i] == 0:
            return g
        return RaceGate(self._centre[i].copy(), g.yaw_rad, g.width_m, g.height_m)

    def observe(self, frame, camera, position_ned_m, quat_wxyz, targets,
                max_range_m: float = MAX_RANGE_M) -> list[int]:
        """Use one RGB frame (once) for the gate indices ``targets``, seen from no farther
        than ``max_range_m``; the gates whose centre changed."""
        t = int(frame.time_us)
        if self._last_frame_us is not None and t <= self._last_frame_us:
            return []
        dets = [d for d in detect_gates(frame.data) if d.complete]
        found = self.observe_detections(dets, t, camera, position_ned_m, quat_wxyz, targets,
                                        max_range_m)
        return [i for i, (_k, fused) in found.items() if fused]

    def observe_detections(self, dets, t_us: int, camera, position_ned_m, quat_wxyz, targets,
                           max_range_m: float = MAX_RANGE_M) -> dict[int, tuple[int, bool]]:
        """The same for detections already made of the frame taken at ``t_us`` (once per
        frame time): ``{target: (index of the detection associated with it, fused)}``;
        incomplete detections are skipped, ``fused`` is False for an outlier."""
        if self._last_frame_us is not None and t_us <= self._last_frame_us:
            return {}
        self._last_frame_us = int(t_us)
        far = min(max_range_m, MAX_RANGE_M)
        found = {}
        located: dict[tuple, object] = {}  # one PnP per detection and gate size
        for i in dict.fromkeys(targets):
            g = self.gates[i]
            best, best_d = None, ASSOC_RADIUS_M
            for k, d in enumerate(dets):
                if not d.complete:
                    continue
                key = (k, g.width_m, g.height_m)
                if key not in located:
                    located[key] = locate_gate(d, camera, position_ned_m, quat_wxyz, g.width_m,
                                               g.height_m, DEFAULT_BAR_M, t_us)
                o = located[key]
                if o is None or not MIN_RANGE_M <= o.range_m <= far:
                    continue
                dist = float(np.linalg.norm(o.center_ned_m - self._centre[i]))
                if dist < best_d and self._nearest(o.center_ned_m) == i:
                    best, best_d = (k, o), dist
            if best is not None:
                found[i] = (best[0], self._fuse(i, best[1]))
        return found

    def _nearest(self, p: np.ndarray) -> int:
        return int(np.argmin([np.linalg.norm(p - c) for c in self._centre]))

    def _fuse(self, i: int, o) -> bool:
        s = OBS_STD_M + OBS_STD_PER_M * o.range_m
        if self.observations[i] >= MIN_FOR_OUTLIER:
            own = 1.0 / np.sqrt(self._info[i])
            if float(np.linalg.norm(o.center_ned_m - self._centre[i])) > OUTLIER_SD * max(own, s):
                return False
        w = 1.0 / (s * s)
        self._info[i] += w
        self._sum[i] = self._sum[i] + w * o.center_ned_m
        self._centre[i] = self._sum[i] / self._info[i]
        self.observations[i] += 1
        return True
