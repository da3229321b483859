"""Gate centre in the world from one detection: PnP on the frame's outer corners.

The opening's corners, in the gate's own plane (x right, y down, z along the flight
direction, origin at the centre), are ``(+-w/2, +-h/2, 0)`` for an opening of ``w x h``; when
the opening was not fitted, the frame's outer corners ``(+-(w/2 + t), +-(h/2 + t), 0)`` with
bars ``t`` wide are used instead. OpenCV's IPPE solver gives the gate's pose in the optical frame;
its translation is the centre, which the estimated camera pose (:func:`sitl.camera.camera_pose`,
the mount from the airframe) carries into the estimator's NED frame. Because the result is
relative to the *estimated* pose, a position error of the estimate (GPS wander) is in the
observation too: a navigator aiming at the observed centre with its estimate flies through
the true gate.

Accuracy (320 x 240, 90 deg): the centre's bearing is good to a fraction of a pixel; the
range to about 2 % at 10 m (corner quantisation), and an attitude error of the estimate moves
the centre by range x angle (0.1 m at 4 m for 1.5 deg).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from autopilot.perception.gate_detector import GateDetection
from sitl.camera import CameraModel, camera_pose


MAX_REPROJ_PX = 1.5  # RMS corner misfit above which the quad is not taken for the frame


@dataclass(frozen=True, eq=False)
class GateObservation:
    """A gate seen by the camera, in the estimator's NED frame."""
    time_us: int
    center_ned_m: np.ndarray  # (3,)
    normal_ned: np.ndarray  # (3,) unit, horizontal, pointing away from the camera
    range_m: float  # camera to centre


def locate_gate(det: GateDetection, cam: CameraModel, position_ned_m, quat_wxyz,
                width_m: float, height_m: float, thickness_m: float,
                time_us: int = 0) -> GateObservation | None:
    """The observed gate's centre, or None when PnP fails or puts it behind the camera."""
    if det.opening_px is not None:
        ow, oh, corners = width_m / 2, height_m / 2, det.opening_px
    else:
        ow, oh, corners = width_m / 2 + thickness_m, height_m / 2 + thickness_m, det.corners_px
    obj = np.array([[-ow, -oh, 0.0], [ow, -oh, 0.0], [ow, oh, 0.0], [-ow, oh, 0.0]])
    k = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
    # OpenCV's pixel centres are at integer coordinates: shift ours (centres at +0.5)
    img = np.ascontiguousarray(corners - 0.5, dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    t = tvec.reshape(3)
    if t[2] <= 0.1:
        return None
    # A quad that is not the image of the frame (two gates merged, a frame partly hidden)
    # fits the square badly: its corners miss the reprojected ones.
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, None)
    if float(np.sqrt(np.mean(np.sum((proj.reshape(4, 2) - img) ** 2, axis=1)))) > MAX_REPROJ_PX:
        return None
    r_wc, origin = camera_pose(cam, position_ned_m, quat_wxyz)
    center = origin + r_wc @ t
    r_cg, _ = cv2.Rodrigues(rvec)
    n = r_wc @ r_cg[:, 2]
    n[2] = 0.0
    norm = float(np.linalg.norm(n))
    if norm < 1e-6:
        n = center - origin
        n[2] = 0.0
        norm = float(np.linalg.norm(n)) or 1.0
    n = n / norm
    if float(n @ (center - origin)) < 0.0:
        n = -n
    return GateObservation(int(time_us), center, n, float(math.sqrt(t @ t)))
