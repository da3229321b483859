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
                time_us: int = 0, pose=None) -> GateObservation | None:
    """The observed gate's centre, or None when PnP fails or puts it behind the camera.
    ``pose``: :func:`sitl.camera.camera_pose` of this position and attitude, when the caller
    already has it (several detections of one frame)."""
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
    r_wc, origin = pose if pose is not None else camera_pose(cam, position_ned_m, quat_wxyz)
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


# The corners PnP fits are at most 3 px from the detected ones (RMS 1.5 px over four corners,
# MAX_REPROJ_PX); one more pixel covers the pixel-centre convention.
_CORNER_SLACK_PX = MAX_REPROJ_PX * 2.0 + 1.0
_ANGLE_SLACK_RAD = 0.05


def could_locate_near(det: GateDetection, cam: CameraModel, pose, point_ned_m,
                      radius_m: float, max_range_m: float) -> bool:
    """False when :func:`locate_gate` cannot put this detection's centre within ``radius_m``
    of ``point_ned_m`` and within ``max_range_m`` of the camera, so its PnP can be skipped.

    Why the test is safe: an accepted fit reprojects every corner within 3 px of the detected
    one, and the gate's centre projects inside the fitted quad, so the observed centre lies in
    the cone of the detection's box grown by ``_CORNER_SLACK_PX``. That cone's half-angle
    about the ray through the box centre is ``beta`` (its widest corner). A point within
    ``radius_m`` of ``point_ned_m``, seen from ``dist`` away, is at most
    ``asin(radius_m / dist)`` off the point's bearing; if the bearing is farther than that
    plus ``beta`` (plus a margin) from the box's ray, no such point is in the cone. And no
    point within ``max_range_m`` of the camera is within ``radius_m`` of one beyond
    ``max_range_m + radius_m``."""
    r_wc, origin = pose
    w = np.asarray(point_ned_m, dtype=float) - origin
    dist = math.sqrt(float(w @ w))
    if dist <= radius_m:
        return True
    if dist - radius_m > max_range_m + 1e-6:
        return False
    px, py, pz = (w @ r_wc).tolist()  # the point's bearing in the optical frame
    c = det.corners_px
    u0, v0 = c.min(axis=0).tolist()
    u1, v1 = c.max(axis=0).tolist()
    s = _CORNER_SLACK_PX
    fx, fy, cx, cy = cam.fx, cam.fy, cam.cx + 0.5, cam.cy + 0.5

    def ray(u: float, v: float) -> tuple[float, float, float]:
        x, y = (u - cx) / fx, (v - cy) / fy
        n = math.sqrt(x * x + y * y + 1.0)
        return x / n, y / n, 1.0 / n

    ax, ay, az = ray(0.5 * (u0 + u1), 0.5 * (v0 + v1))
    cos_beta = min(ax * bx + ay * by + az * bz for bx, by, bz in (
        ray(u0 - s, v0 - s), ray(u1 + s, v0 - s), ray(u0 - s, v1 + s), ray(u1 + s, v1 + s)))
    beta = math.acos(max(-1.0, min(1.0, cos_beta)))
    cos_off = (px * ax + py * ay + pz * az) / dist
    off = math.acos(max(-1.0, min(1.0, cos_off)))
    return off <= math.asin(radius_m / dist) + beta + _ANGLE_SLACK_RAD
