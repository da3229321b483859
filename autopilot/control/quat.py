"""Scalar quaternion kernels for the control loops.

The conventions are those of :mod:`missions.frames`, and only those: Hamilton quaternions,
scalar first ``(w, x, y, z)``, rotating body (FRD) vectors into the world (NED) frame.
``tests/test_control.py`` checks each kernel against the matching ``missions.frames`` function.

Why the kernels exist: the frames helpers build numpy arrays and cost 2-3 us a call. The
cascade uses about ten rotations a step and has to stay within 40 us a step. These take and
return plain tuples of floats and cost 0.2-0.5 us each.
"""
from __future__ import annotations

import math

Quat = tuple  # (w, x, y, z)
Vec3 = tuple  # (x, y, z)


def qmul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a*b (as ``frames.quat_multiply``)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def qconj(q: Quat) -> Quat:
    """Inverse of a unit quaternion."""
    return (q[0], -q[1], -q[2], -q[3])


def qnormalize(q: Quat) -> Quat:
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n == 0.0:
        raise ValueError("zero quaternion")
    return (w / n, x / n, y / n, z / n)


def dcm_z(q: Quat) -> Vec3:
    """Third column of R(q): the body z (down) axis in world NED."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def world_z_in_body(q: Quat) -> Vec3:
    """Third row of R(q): the world z (down) axis in body FRD, R^T e_z."""
    w, x, y, z = q
    return (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


def yaw_of(q: Quat) -> float:
    """ZYX yaw of q (as the third value of ``frames.quat_to_euler``)."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def from_two_vectors(src: Vec3, dst: Vec3) -> Quat:
    """The shortest rotation taking unit vector ``src`` onto ``dst`` (PX4's
    ``Quaternion(src, dst)``), the half-way construction, with the 180 degree corner case."""
    sx, sy, sz = src
    dx, dy, dz = dst
    cx, cy, cz = sy * dz - sz * dy, sz * dx - sx * dz, sx * dy - sy * dx
    d = sx * dx + sy * dy + sz * dz
    if cx * cx + cy * cy + cz * cz < 1e-10 and d < 0.0:
        # Opposite vectors: turn about any axis normal to src (the least aligned one).
        ax, ay, az = abs(sx), abs(sy), abs(sz)
        if ax < ay:
            e = (1.0, 0.0, 0.0) if ax < az else (0.0, 0.0, 1.0)
        else:
            e = (0.0, 1.0, 0.0) if ay < az else (0.0, 0.0, 1.0)
        cx, cy, cz = sy * e[2] - sz * e[1], sz * e[0] - sx * e[2], sx * e[1] - sy * e[0]
        w = 0.0
    else:
        w = d + math.sqrt((sx * sx + sy * sy + sz * sz) * (dx * dx + dy * dy + dz * dz))
    n = math.sqrt(w * w + cx * cx + cy * cy + cz * cz)
    return (w / n, cx / n, cy / n, cz / n)


def rotmat_columns_to_quat(bx: Vec3, by: Vec3, bz: Vec3) -> Quat:
    """Quaternion of the rotation matrix with columns bx, by, bz (as
    ``frames.rotmat_to_quat``, w >= 0)."""
    r00, r10, r20 = bx
    r01, r11, r21 = by
    r02, r12, r22 = bz
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    q = qnormalize(q)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def bodyz_yaw_to_quat(body_z: Vec3, yaw_rad: float) -> Quat:
    """Attitude whose body z (down) axis is ``body_z`` (world NED) and whose heading is
    ``yaw_rad``: PX4's ``ControlMath::bodyzToAttitude``."""
    zx, zy, zz = body_z
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    if n < 1e-6:
        zx, zy, zz, n = 0.0, 0.0, 1.0, 1.0  # no direction: level
    zx, zy, zz = zx / n, zy / n, zz / n
    # Desired yaw direction in the horizontal plane, turned by +90 deg: y_C.
    yx, yy = -math.sin(yaw_rad), math.cos(yaw_rad)
    # body_x = y_C x body_z (y_C has no z component).
    bx = (yy * zz, -yx * zz, yx * zy - yy * zx)
    if zz < 0.0:  # upside down: keep the nose to the front
        bx = (-bx[0], -bx[1], -bx[2])
    if abs(zz) < 1e-6:  # thrust in the horizontal plane: yaw is not defined
        bx = (0.0, 0.0, 1.0)
    nx = math.sqrt(bx[0] * bx[0] + bx[1] * bx[1] + bx[2] * bx[2])
    bx = (bx[0] / nx, bx[1] / nx, bx[2] / nx)
    by = (zy * bx[2] - zz * bx[1], zz * bx[0] - zx * bx[2], zx * bx[1] - zy * bx[0])
    return rotmat_columns_to_quat(bx, by, (zx, zy, zz))
