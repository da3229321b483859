"""Tests of the frame conventions (missions/frames.py): NED/FRD, w-x-y-z body->world
quaternions, ZYX Euler angles and the azimuthal-equidistant geodetic <-> NED projection."""
from __future__ import annotations

import math

import numpy as np
import pytest

from missions.frames import (EARTH_RADIUS_M, enu_to_ned, euler_to_quat, geodetic_to_ned,
                             ned_to_enu, ned_to_geodetic, quat_multiply, quat_normalize,
                             quat_to_euler, quat_to_rotmat, rotmat_from_euler, rotmat_to_quat,
                             wrap_pi, yaw_to_heading_vector)

N_RANDOM = 500


def random_quats(seed: int, n: int = N_RANDOM) -> np.ndarray:
    q = np.random.default_rng(seed).standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def same_rotation(q1, q2, tol=1e-9) -> bool:
    """q and -q are the same rotation."""
    return min(np.abs(np.asarray(q1) - q2).max(), np.abs(np.asarray(q1) + q2).max()) < tol


# --------------------------------------------------------------------------- round trips
def test_rotmat_is_a_proper_rotation():
    for q in random_quats(1):
        r = quat_to_rotmat(q)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


def test_quat_rotmat_round_trip():
    for q in random_quats(2):
        back = rotmat_to_quat(quat_to_rotmat(q))
        assert back[0] >= 0
        assert same_rotation(back, q), (q, back)


def test_rotmat_to_quat_covers_every_branch():
    # 180 deg rotations about each axis have trace -1: the non-trace branches.
    for axis in range(3):
        r = -np.eye(3)
        r[axis, axis] = 1.0
        q = rotmat_to_quat(r)
        np.testing.assert_allclose(quat_to_rotmat(q), r, atol=1e-12)


def test_euler_quat_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(N_RANDOM):
        roll = rng.uniform(-math.pi, math.pi)
        pitch = rng.uniform(-1.5, 1.5)  # away from gimbal lock
        yaw = rng.uniform(-math.pi, math.pi)
        q = euler_to_quat(roll, pitch, yaw)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        r2, p2, y2 = quat_to_euler(q)
        assert wrap_pi(r2 - roll) == pytest.approx(0.0, abs=1e-9)
        assert p2 == pytest.approx(pitch, abs=1e-9)
        assert wrap_pi(y2 - yaw) == pytest.approx(0.0, abs=1e-9)


def test_quat_euler_round_trip_from_random_quaternions():
    for q in random_quats(4):
        back = euler_to_quat(*quat_to_euler(q))
        assert same_rotation(back, q, tol=1e-7), (q, back)


def test_euler_matrix_is_zyx_composition():
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll): yaw applied last in the world frame."""
    def rx(a):
        return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

    def ry(a):
        return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    def rz(a):
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    rng = np.random.default_rng(5)
    for _ in range(100):
        r, p, y = rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)
        np.testing.assert_allclose(rotmat_from_euler(r, p, y), rz(y) @ ry(p) @ rx(r),
                                   atol=1e-12)


# --------------------------------------------------------------------------- meaning
@pytest.mark.parametrize("yaw_deg,heading", [
    (0.0, (1, 0, 0)), (90.0, (0, 1, 0)), (180.0, (-1, 0, 0)), (-90.0, (0, -1, 0)),
    (45.0, (math.sqrt(0.5), math.sqrt(0.5), 0)),
])
def test_pure_yaw_points_body_forward_along_heading(yaw_deg, heading):
    r = quat_to_rotmat(euler_to_quat(0.0, 0.0, math.radians(yaw_deg)))
    np.testing.assert_allclose(r @ [1, 0, 0], heading, atol=1e-12)
    np.testing.assert_allclose(yaw_to_heading_vector(math.radians(yaw_deg)), heading, atol=1e-12)
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 0, 1], atol=1e-12)  # down stays down


def test_yaw_90_body_right_points_south():
    r = quat_to_rotmat(euler_to_quat(0.0, 0.0, math.radians(90)))
    np.testing.assert_allclose(r @ [0, 1, 0], [-1, 0, 0], atol=1e-12)


def test_positive_roll_is_right_wing_down():
    r = quat_to_rotmat(euler_to_quat(math.radians(30), 0.0, 0.0))
    right = r @ [0, 1, 0]
    assert right[2] == pytest.approx(math.sin(math.radians(30)), abs=1e-12)  # +down component
    np.testing.assert_allclose(r @ [1, 0, 0], [1, 0, 0], atol=1e-12)


def test_positive_pitch_is_nose_up():
    r = quat_to_rotmat(euler_to_quat(0.0, math.radians(20), 0.0))
    fwd = r @ [1, 0, 0]
    assert fwd[2] == pytest.approx(-math.sin(math.radians(20)), abs=1e-12)  # up = -down
    assert fwd[0] > 0
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 1, 0], atol=1e-12)


def test_quat_multiply_composition_matches_matrix_product():
    qa, qb = random_quats(6), random_quats(7)
    for a, b in zip(qa, qb):
        ab = quat_multiply(a, b)
        assert np.linalg.norm(ab) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(quat_to_rotmat(ab), quat_to_rotmat(a) @ quat_to_rotmat(b),
                                   atol=1e-12)


def test_quat_multiply_identity_and_inverse():
    ident = np.array([1.0, 0, 0, 0])
    for q in random_quats(8, 50):
        np.testing.assert_allclose(quat_multiply(q, ident), q, atol=1e-15)
        np.testing.assert_allclose(quat_multiply(ident, q), q, atol=1e-15)
        conj = q * [1, -1, -1, -1]
        np.testing.assert_allclose(quat_multiply(q, conj), ident, atol=1e-12)


def test_quat_normalize():
    np.testing.assert_allclose(quat_normalize([2.0, 0, 0, 0]), [1, 0, 0, 0])
    assert np.linalg.norm(quat_normalize([1.0, 2, 3, 4])) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        quat_normalize([0.0, 0, 0, 0])


# --------------------------------------------------------------------------- angles
@pytest.mark.parametrize("a,expected", [
    (0.0, 0.0), (math.pi / 2, math.pi / 2), (3 * math.pi / 2, -math.pi / 2),
    (-3 * math.pi / 2, math.pi / 2), (2 * math.pi, 0.0), (math.pi, -math.pi),
    (-math.pi, -math.pi), (7.0, 7.0 - 2 * math.pi), (-100.0, -100.0 + 32 * math.pi),
])
def test_wrap_pi(a, expected):
    assert wrap_pi(a) == pytest.approx(expected, abs=1e-12)


def test_wrap_pi_range_and_equivalence():
    for a in np.random.default_rng(9).uniform(-50, 50, 1000):
        w = wrap_pi(a)
        assert -math.pi <= w < math.pi
        assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
        assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


# --------------------------------------------------------------------------- world frames
def test_ned_enu():
    np.testing.assert_allclose(ned_to_enu([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_allclose(enu_to_ned([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])
    pts = np.random.default_rng(10).standard_normal((20, 3))
    np.testing.assert_allclose(enu_to_ned(ned_to_enu(pts)), pts)
    np.testing.assert_allclose(ned_to_enu(pts)[:, 2], -pts[:, 2])  # up = -down, batched


# --------------------------------------------------------------------------- geodetic
ORIGINS = [(47.3977, 8.5456, 488.0), (-33.86, 151.21, 20.0), (0.0, 0.0, 0.0), (64.1, -21.9, 50.0)]


@pytest.mark.parametrize("origin", ORIGINS)
def test_geodetic_round_trip_under_a_millimetre(origin):
    lat0, lon0, alt0 = origin
    rng = np.random.default_rng(11)
    for ned in rng.uniform([-2000, -2000, -300], [2000, 2000, 10], (200, 3)):
        lat, lon, alt = ned_to_geodetic(ned, lat0, lon0, alt0)
        back = geodetic_to_ned(lat, lon, alt, lat0, lon0, alt0)
        assert np.abs(back - ned).max() < 1e-3, (ned, back)


@pytest.mark.parametrize("origin", ORIGINS)
def test_geodetic_origin_and_axes(origin):
    lat0, lon0, alt0 = origin
    np.testing.assert_allclose(geodetic_to_ned(lat0, lon0, alt0, lat0, lon0, alt0), 0, atol=1e-9)
    lat, lon, alt = ned_to_geodetic(np.zeros(3), lat0, lon0, alt0)
    assert (lat, lon, alt) == pytest.approx((lat0, lon0, alt0))
    # 1e-5 deg of latitude is about 1.11 m north and nothing east.
    n, e, d = geodetic_to_ned(lat0 + 1e-5, lon0, alt0, lat0, lon0, alt0)
    assert n == pytest.approx(1.112, abs=0.005)
    assert abs(e) < 1e-6 and abs(d) < 1e-9
    # 1e-5 deg of longitude is 1.11 m * cos(lat) east.
    n, e, d = geodetic_to_ned(lat0, lon0 + 1e-5, alt0, lat0, lon0, alt0)
    assert e == pytest.approx(1.112 * math.cos(math.radians(lat0)), abs=0.005)
    assert abs(n) < 1e-3
    # Higher is up: NED down is negative.
    assert geodetic_to_ned(lat0, lon0, alt0 + 10, lat0, lon0, alt0)[2] == pytest.approx(-10)
    lat, lon, alt = ned_to_geodetic(np.array([0, 0, -25.0]), lat0, lon0, alt0)
    assert alt == pytest.approx(alt0 + 25)


def test_geodetic_distances_are_equidistant_from_origin():
    """Azimuthal equidistant: the distance to the origin equals the great-circle distance."""
    lat0, lon0 = 47.0, 8.0
    for ned in np.random.default_rng(12).uniform(-2000, 2000, (50, 3)):
        lat, lon, _ = ned_to_geodetic(ned, lat0, lon0, 0.0)
        p1, p2 = math.radians(lat0), math.radians(lat)
        dl = math.radians(lon - lon0)
        c = math.acos(min(1.0, math.sin(p1) * math.sin(p2)
                          + math.cos(p1) * math.cos(p2) * math.cos(dl)))
        assert c * EARTH_RADIUS_M == pytest.approx(math.hypot(ned[0], ned[1]), abs=1e-3)


def test_ned_north_moves_latitude_east_moves_longitude():
    lat0, lon0 = 47.0, 8.0
    lat, lon, _ = ned_to_geodetic(np.array([100.0, 0, 0]), lat0, lon0, 0.0)
    assert lat > lat0 and lon == pytest.approx(lon0, abs=1e-12)
    lat, lon, _ = ned_to_geodetic(np.array([0, 100.0, 0]), lat0, lon0, 0.0)
    assert lon > lon0 and lat == pytest.approx(lat0, abs=1e-6)
