"""Gate map refinement from the camera: each mapped gate centre, corrected by what is seen.

Pure: frames, the camera model and the estimate come in with their time stamps. For the gate
being flown to (and the one after it), every complete detection of the RGB frame whose
corners were fitted to the gate's pixels is located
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

Re-acquisition. The outlier test trusts the first observations, so a bad start (a far gate
seen through a near one, its corners misplaced, PnP off by metres) would lock the centre
and reject every good observation after it. When ``REACQUIRE_N`` observations in a row are
rejected and agree with one another (each within ``OUTLIER_SD`` of its own standard
deviation from their mean), the gate starts again from the map and those observations.
"""
from __future__ import annotations

import numpy as np

from autopilot.mission import RaceGate
from autopilot.perception import could_locate_near, detect_gates, locate_gate
from sitl.camera import camera_pose

ASSOC_RADIUS_M = 5.0  # the godrones map is off by up to 3.8 m
MIN_RANGE_M, MAX_RANGE_M = 1.2, 14.0
MAP_STD_M = 1.0  # how far a mapped centre is trusted
OBS_STD_M, OBS_STD_PER_M = 0.05, 0.03  # measured: tests/test_perception.py
OUTLIER_SD, MIN_FOR_OUTLIER = 4.0, 3
REACQUIRE_N = 5  # consecutive, mutually consistent outliers that restart a gate
DEFAULT_BAR_M = 0.1  # bar width assumed when only the outer outline is seen


class GateRefiner:
    """Refined gate centres for one race's gate list."""

    def __init__(self, gates: tuple[RaceGate, ...]):
        self.gates = gates
        self._centre = [np.array(g.position_ned_m, float) for g in gates]
        self._info = [1.0 / MAP_STD_M ** 2] * len(gates)
        self._sum = [c / MAP_STD_M ** 2 for c in self._centre]
        self.observations = [0] * len(gates)
        self.reacquired = [0] * len(gates)  # restarts from the map, per gate
        self._rejected: list[list[tuple[np.ndarray, float]]] = [[] for _ in gates]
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
        incomplete detections and those whose corners were not fitted to the image
        (``corners_fit``: a network's guess) are skipped, ``fused`` as :meth:`fuse` returns."""
        if self._last_frame_us is not None and t_us <= self._last_frame_us:
            return {}
        self._last_frame_us = int(t_us)
        far = min(max_range_m, MAX_RANGE_M)
        found = {}
        located: dict[tuple, object] = {}  # one PnP per detection and gate size
        pose = camera_pose(camera, position_ned_m, quat_wxyz)
        for i in dict.fromkeys(targets):
            g = self.gates[i]
            best, best_d = None, ASSOC_RADIUS_M
            for k, d in enumerate(dets):
                if not d.complete or not d.corners_fit:
                    continue
                key = (k, g.width_m, g.height_m)
                if key not in located:
                    # a detection that cannot be gate i's is not located for it (PnP is most
                    # of the refiner's cost); another target may still locate it
                    if not could_locate_near(d, camera, pose, self._centre[i], ASSOC_RADIUS_M,
                                             far):
                        continue
                    located[key] = locate_gate(d, camera, position_ned_m, quat_wxyz, g.width_m,
                                               g.height_m, DEFAULT_BAR_M, t_us, pose)
                o = located[key]
                if o is None or not MIN_RANGE_M <= o.range_m <= far:
                    continue
                dist = float(np.linalg.norm(o.center_ned_m - self._centre[i]))
                if dist < best_d and self._nearest(o.center_ned_m) == i:
                    best, best_d = (k, o), dist
            if best is not None:
                found[i] = (best[0], self.fuse(i, best[1]))
        return found

    def _nearest(self, p: np.ndarray) -> int:
        return int(np.argmin([np.linalg.norm(p - c) for c in self._centre]))

    def fuse(self, i: int, o) -> bool:
        """Fuse one located observation (:class:`~autopilot.perception.GateObservation`)
        into gate ``i``; True when the gate's centre moved (fused, or an outlier that
        completed a re-acquisition), False for an outlier kept aside."""
        s = OBS_STD_M + OBS_STD_PER_M * o.range_m
        if self.observations[i] >= MIN_FOR_OUTLIER:
            own = 1.0 / np.sqrt(self._info[i])
            if float(np.linalg.norm(o.center_ned_m - self._centre[i])) > OUTLIER_SD * max(own, s):
                return self._reject(i, o.center_ned_m, s)
        self._rejected[i].clear()
        self._add(i, o.center_ned_m, s)
        return True

    def _add(self, i: int, c: np.ndarray, s: float) -> None:
        w = 1.0 / (s * s)
        self._info[i] += w
        self._sum[i] = self._sum[i] + w * c
        self._centre[i] = self._sum[i] / self._info[i]
        self.observations[i] += 1

    def _reject(self, i: int, c: np.ndarray, s: float) -> bool:
        """Keep an outlier; restart the gate from the map and the last ``REACQUIRE_N``
        outliers when they agree (True: the centre moved)."""
        run = self._rejected[i]
        run.append((np.array(c, float), s))
        if len(run) < REACQUIRE_N:
            return False
        del run[:-REACQUIRE_N]
        mean = sum(c_k for c_k, _ in run) / len(run)
        if any(float(np.linalg.norm(c_k - mean)) > OUTLIER_SD * s_k for c_k, s_k in run):
            return False
        mapped = np.array(self.gates[i].position_ned_m, float)
        self._info[i] = 1.0 / MAP_STD_M ** 2
        self._sum[i] = mapped / MAP_STD_M ** 2
        self.observations[i] = 0
        for c_k, s_k in run:
            self._add(i, c_k, s_k)
        run.clear()
        self.reacquired[i] += 1
        return True
