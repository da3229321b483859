"""SITL cameras: a pinhole model, an OpenCV RGB renderer, a ray-cast depth renderer, and the
binary wire format the frames travel in.

Frames (see :mod:`missions.frames`): world NED, body FRD, quaternion ``(w, x, y, z)`` body->world.
The camera's optical frame is z forward (body x), x right (body y), y down (body z), before the
mount pitch; a positive ``mount_pitch_deg`` tilts the optical axis up, as on racing quads.

Pixels: pixel ``(col, row)`` covers ``[col, col + 1) x [row, row + 1)`` in continuous image
coordinates, so its centre is at ``(col + 0.5, row + 0.5)`` and the principal point of a
``W x H`` image is ``(W / 2, H / 2)``. Square pixels: ``fy = fx = (W / 2) / tan(hfov / 2)``.

Depth images hold **z-depth**: metres along the optical axis (the camera-frame z of the hit
point), not the range along each ray. Rays that hit nothing within ``max_range_m``, or whose
hit is farther than that along the axis, read ``max_range_m``.

Wire format (one message per frame, all integers little-endian, 24-byte header)::

    offset size type   field
         0    4 bytes  magic        b"MVRF"
         4    1 uint8  version      1
         5    1 uint8  kind         1 = rgb, 2 = depth
         6    2 uint16 reserved     0
         8    2 uint16 width_px     1 .. 4096
        10    2 uint16 height_px    1 .. 4096
        12    8 uint64 time_us      sensor time stamp, microseconds
        20    4 uint32 payload_len  bytes that follow: W*H*3 (rgb) or W*H*4 (depth)
        24    -        payload      rgb: uint8 BGR, row-major (H, W, 3);
                                    depth: float32 little-endian metres, row-major (H, W)

Messages are concatenated on a TCP stream; :class:`FrameDecoder` reassembles them from
arbitrary chunks. A header with a wrong magic, version, kind, reserved field, size or payload
length raises :class:`FrameFormatError`; the stream cannot be resynchronised after that.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import cv2
import numpy as np

from missions.frames import quat_normalize, quat_to_rotmat
from sitl.raycast import ray_box, ray_ground, ray_sphere, ray_vertical_cylinder
from sitl.world import DRONE, GATE, Box, Cylinder, Sphere, World


# =========================================================================== camera model
@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera rigidly mounted on the vehicle.

    ``mount_pos_frd_m`` is the optical centre in the body frame; ``mount_pitch_deg`` > 0 tilts
    the camera up. ``max_range_m`` is the depth camera's range; ``near_m`` the near clipping
    plane of both renderers.
    """
    width_px: int = 320
    height_px: int = 240
    hfov_deg: float = 90.0
    mount_pos_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_pitch_deg: float = 0.0
    max_range_m: float = 20.0
    near_m: float = 0.05
    fx: float = field(init=False)
    fy: float = field(init=False)
    cx: float = field(init=False)
    cy: float = field(init=False)

    def __post_init__(self):
        if self.width_px < 1 or self.height_px < 1:
            raise ValueError("image size must be positive")
        if not 0.0 < self.hfov_deg < 180.0:
            raise ValueError("hfov_deg must be in (0, 180)")
        if self.max_range_m <= 0.0 or self.near_m <= 0.0:
            raise ValueError("max_range_m and near_m must be > 0")
        fx = (self.width_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)
        object.__setattr__(self, "fx", fx)
        object.__setattr__(self, "fy", fx)
        object.__setattr__(self, "cx", self.width_px / 2.0)
        object.__setattr__(self, "cy", self.height_px / 2.0)

    @classmethod
    def rgb(cls, **overrides) -> "CameraModel":
        """The default RGB camera: 320x240, 90 deg hfov."""
        return cls(**{"width_px": 320, "height_px": 240, "hfov_deg": 90.0, **overrides})

    @classmethod
    def depth(cls, **overrides) -> "CameraModel":
        """The default depth camera: 256x144, 90 deg hfov, 20 m range."""
        return cls(**{"width_px": 256, "height_px": 144, "hfov_deg": 90.0,
                      "max_range_m": 20.0, **overrides})

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.cy / self.fy))

    @property
    def intrinsics(self) -> np.ndarray:
        """(3, 3) K matrix for continuous pixel coordinates (pixel centres at +0.5)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def camera_to_body(self) -> np.ndarray:
        """(3, 3) rotation, optical frame -> body FRD; its columns are the optical x, y, z."""
        p = math.radians(self.mount_pitch_deg)
        c, s = math.cos(p), math.sin(p)
        return np.array([[0.0, s, c], [1.0, 0.0, 0.0], [0.0, c, -s]])

    def pixel_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Normalised image coordinates of the pixel centres: x (W,) and y (H,). The ray of
        pixel (col, row) in the optical frame is ``(x[col], y[row], 1)``."""
        x = (np.arange(self.width_px) + 0.5 - self.cx) / self.fx
        y = (np.arange(self.height_px) + 0.5 - self.cy) / self.fy
        return x, y


def camera_pose(model: CameraModel, position_ned_m, quat_wxyz) -> tuple[np.ndarray, np.ndarray]:
    """Optical frame -> world rotation R_wc (3, 3) and the optical centre in NED (3,)."""
    r_wb = quat_to_rotmat(quat_normalize(np.asarray(quat_wxyz, dtype=float)))
    origin = np.asarray(position_ned_m, dtype=float) + r_wb @ np.asarray(model.mount_pos_frd_m)
    return r_wb @ model.camera_to_body(), origin


def world_to_camera(points_ned_m: np.ndarray, r_wc: np.ndarray,
                    origin_ned_m: np.ndarray) -> np.ndarray:
    """World points (N, 3) -> optical-frame points (N, 3)."""
    return (np.asarray(points_ned_m, dtype=float) - origin_ned_m) @ r_wc


def project_points(model: CameraModel, points_ned_m: np.ndarray, position_ned_m,
                   quat_wxyz) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N, 3) for a vehicle pose.

    Returns ``uv`` (N, 2) continuous pixel coordinates (column, row) and ``z`` (N,) z-depth in
    metres. Points with ``z <= 0`` (behind the camera) get NaN pixel coordinates; points in
    front but outside the image keep their (out-of-range) coordinates.
    """
    r_wc, origin = camera_pose(model, position_ned_m, quat_wxyz)
    pc = world_to_camera(np.atleast_2d(points_ned_m), r_wc, origin)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = model.fx * pc[:, 0] / z + model.cx
        v = model.fy * pc[:, 1] / z + model.cy
    uv = np.stack([u, v], axis=1)
    uv[z <= 0.0] = np.nan
    return uv, z


def unproject_pixels(model: CameraModel, uv: np.ndarray, z_depth_m: np.ndarray,
                     position_ned_m, quat_wxyz) -> np.ndarray:
    """Inverse of :func:`project_points`: pixel coordinates (N, 2) and z-depth (N,) -> world
    points (N, 3)."""
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    z = np.asarray(z_depth_m, dtype=float).reshape(-1)
    r_wc, origin = camera_pose(model, position_ned_m, quat_wxyz)
    pc = np.stack([(uv[:, 0] - model.cx) / model.fx * z, (uv[:, 1] - model.cy) / model.fy * z, z],
                  axis=1)
    return pc @ r_wc.T + origin


# =========================================================================== colours, meshes
@dataclass(frozen=True)
class Palette:
    """BGR colours and the sun used by :class:`RgbRenderer`."""
    gate: tuple[int, int, int] = (0, 110, 255)  # saturated orange
    house: tuple[int, int, int] = (105, 120, 140)  # brownish grey (box obstacles)
    tree: tuple[int, int, int] = (40, 115, 35)  # green (cylinder obstacles)
    bush: tuple[int, int, int] = (60, 140, 70)  # green (sphere obstacles)
    drone: tuple[int, int, int] = (30, 25, 140)  # dark red
    sky_horizon: tuple[int, int, int] = (235, 222, 205)
    sky_zenith: tuple[int, int, int] = (185, 115, 50)
    ground_horizon: tuple[int, int, int] = (120, 150, 135)
    ground: tuple[int, int, int] = (60, 105, 80)
    sun_dir_ned: tuple[float, float, float] = (-0.35, 0.45, -0.82)  # toward the sun
    ambient: float = 0.55  # brightness of a face turned away from the sun
    gate_ambient: float = 0.8  # gates are painted bright, so they stay orange in shadow


@dataclass(frozen=True)
class Mesh:
    """Convex polygons with per-face shading, flattened for vectorised projection.

    ``vertices`` (V, 3) NED, face f owns ``vertices[starts[f] : starts[f] + counts[f]]``;
    ``normals`` (F, 3) outward unit normals; ``centroids`` (F, 3); ``colours`` F BGR tuples.
    """
    vertices: np.ndarray
    starts: np.ndarray
    counts: np.ndarray
    normals: np.ndarray
    centroids: np.ndarray
    colours: tuple

    @property
    def n_faces(self) -> int:
        return len(self.starts)


def box_polygons(box: Box) -> tuple[list[np.ndarray], np.ndarray]:
    """Six quads (4, 3) of an oriented box and their outward normals (6, 3)."""
    rot, h = box.rotation, box.half_extents_m
    quad = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
    polys, normals = [], []
    for axis in range(3):
        a, b = [k for k in range(3) if k != axis]
        for sign in (-1.0, 1.0):
            local = np.zeros((4, 3))
            local[:, axis] = sign
            local[:, a], local[:, b] = quad[:, 0], quad[:, 1]
            polys.append(box.center_ned_m + (local * h) @ rot.T)
            n = np.zeros(3)
            n[axis] = sign
            normals.append(rot @ n)
    return polys, np.array(normals)


def cylinder_polygons(cyl: Cylinder, sides: int = 16) -> tuple[list[np.ndarray], np.ndarray]:
    """A vertical cylinder as a prism: ``sides`` quads plus top and bottom caps."""
    ang = np.arange(sides + 1) * (2.0 * math.pi / sides)
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1) * cyl.radius_m
    top = cyl.center_ned_m + ring - [0.0, 0.0, cyl.half_height_m]
    bot = cyl.center_ned_m + ring + [0.0, 0.0, cyl.half_height_m]
    polys = [np.array([top[i], top[i + 1], bot[i + 1], bot[i]]) for i in range(sides)]
    mid = ang[:-1] + math.pi / sides
    normals = [np.array([math.cos(m), math.sin(m), 0.0]) for m in mid]
    polys += [top[:-1].copy(), bot[:-1].copy()]
    normals += [np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0])]
    return polys, np.array(normals)


def sphere_polygons(center: np.ndarray, radius: float, n_lon: int = 12,
                    n_lat: int = 6) -> tuple[list[np.ndarray], np.ndarray]:
    """A UV sphere: triangles at the poles, quads between; normals through face centres."""
    lat = np.linspace(-math.pi / 2, math.pi / 2, n_lat + 1)  # -pi/2 = up (negative down)
    lon = np.linspace(0.0, 2.0 * math.pi, n_lon + 1)

    def pt(i: int, j: int) -> np.ndarray:
        return np.array([math.cos(lat[i]) * math.cos(lon[j]), math.cos(lat[i]) * math.sin(lon[j]),
                         math.sin(lat[i])])

    polys, normals = [], []
    for i in range(n_lat):
        for j in range(n_lon):
            ring = [pt(i, j), pt(i, j + 1), pt(i + 1, j + 1), pt(i + 1, j)]
            if i == 0:
                ring = ring[1:]  # the pole vertex repeats at the top
            elif i == n_lat - 1:
                ring = ring[:3]
            unit = np.array(ring)
            n = unit.mean(axis=0)
            normals.append(n / np.linalg.norm(n))
            polys.append(center + radius * unit)
    return polys, np.array(normals)


def shade(base_bgr: tuple[int, int, int], normals: np.ndarray, palette: Palette,
          ambient: float | None = None) -> tuple:
    """Lambert shading of one base colour over normals (F, 3): F BGR int tuples."""
    sun = np.asarray(palette.sun_dir_ned, dtype=float)
    sun = sun / np.linalg.norm(sun)
    a = palette.ambient if ambient is None else ambient
    k = a + (1.0 - a) * np.clip(normals @ sun, 0.0, 1.0)
    cols = np.clip(np.outer(k, base_bgr), 0, 255).round().astype(int)
    return tuple(tuple(int(c) for c in row) for row in cols)


def build_mesh(groups: list[tuple[list[np.ndarray], np.ndarray, tuple]]) -> Mesh:
    """Flatten (polygons, normals (F, 3), colours) groups into one :class:`Mesh`."""
    polys = [p for g in groups for p in g[0]]
    if not polys:
        return Mesh(np.zeros((0, 3)), np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3)),
                    np.zeros((0, 3)), ())
    counts = np.array([len(p) for p in polys])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return Mesh(np.concatenate(polys), starts, counts,
                np.concatenate([g[1] for g in groups if g[0]]),
                np.array([p.mean(axis=0) for p in polys]),
                tuple(c for g in groups for c in g[2]))


def replicate_mesh(template: Mesh, offsets_ned_m: np.ndarray) -> Mesh:
    """Copies of a mesh translated by each of ``offsets_ned_m`` (K, 3)."""
    k = len(offsets_ned_m)
    nv = len(template.vertices)
    return Mesh((template.vertices[None] + offsets_ned_m[:, None]).reshape(-1, 3),
                (template.starts[None] + nv * np.arange(k)[:, None]).reshape(-1),
                np.tile(template.counts, k), np.tile(template.normals, (k, 1)),
                (template.centroids[None] + offsets_ned_m[:, None]).reshape(-1, 3),
                template.colours * k)


def merge_meshes(a: Mesh, b: Mesh) -> Mesh:
    return Mesh(np.concatenate([a.vertices, b.vertices]),
                np.concatenate([a.starts, b.starts + len(a.vertices)]),
                np.concatenate([a.counts, b.counts]), np.concatenate([a.normals, b.normals]),
                np.concatenate([a.centroids, b.centroids]), a.colours + b.colours)


def static_mesh(world: World, palette: Palette) -> Mesh:
    """Every static primitive of a world as shaded polygons."""
    groups = []
    for box in world.boxes:
        polys, normals = box_polygons(box)
        if box.material == GATE:
            colours = shade(palette.gate, normals, palette, palette.gate_ambient)
        else:
            colours = shade(palette.house, normals, palette)
        groups.append((polys, normals, colours))
    for cyl in world.cylinders:
        polys, normals = cylinder_polygons(cyl)
        groups.append((polys, normals, shade(palette.tree, normals, palette)))
    for sph in world.spheres:
        polys, normals = sphere_polygons(sph.center_ned_m, sph.radius_m)
        base = palette.drone if sph.material == DRONE else palette.bush
        groups.append((polys, normals, shade(base, normals, palette)))
    return build_mesh(groups)


def clip_near(poly_cam: np.ndarray, near_m: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex polygon (n, 3), optical frame, to ``z >= near_m``.
    Returns (m, 3), possibly empty."""
    out = []
    n = len(poly_cam)
    for i in range(n):
        a, b = poly_cam[i], poly_cam[(i + 1) % n]
        a_in, b_in = a[2] >= near_m, b[2] >= near_m
        if a_in:
            out.append(a)
        if a_in != b_in:
            out.append(a + (near_m - a[2]) / (b[2] - a[2]) * (b - a))
    return np.array(out).reshape(-1, 3)


def sky_lut(palette: Palette) -> np.ndarray:
    """(256, 1, 3) uint8 colour table indexed by ``floor(128 * (s + 1))``, where ``s`` is the
    down component of the unit view ray: < 128 sky, >= 128 ground."""
    s = (np.arange(256) + 0.5) / 128.0 - 1.0
    up = np.sqrt(np.clip(-s, 0.0, 1.0))[:, None]
    down = np.clip(s, 0.0, 1.0)[:, None] ** 0.35
    sky = np.array(palette.sky_horizon) * (1 - up) + np.array(palette.sky_zenith) * up
    gnd = np.array(palette.ground_horizon) * (1 - down) + np.array(palette.ground) * down
    lut = np.where((s < 0.0)[:, None], sky, gnd)
    return np.clip(lut.round(), 0, 255).astype(np.uint8).reshape(256, 1, 3)


def fixed_point_pixels(model: CameraModel, xn: np.ndarray, yn: np.ndarray,
                       shift: int) -> np.ndarray:
    """Normalised image coordinates (N,), (N,) -> (N, 2) int32 OpenCV vertices with ``shift``
    fractional bits. OpenCV puts pixel centres on integers, hence the half-pixel offset.
    Coordinates are clamped to +-1e6 px, far outside any image and safe for OpenCV."""
    lim = 1e6
    u = np.clip(model.fx * xn + (model.cx - 0.5), -lim, lim)
    v = np.clip(model.fy * yn + (model.cy - 0.5), -lim, lim)
    return np.rint(np.stack([u, v], axis=1) * float(1 << shift)).astype(np.int32)


# =========================================================================== RGB renderer
class RgbRenderer:
    """Flat-shaded OpenCV painter's-algorithm renderer of a :class:`World`.

    Static geometry is meshed once; the random drones are meshed each frame at their current
    positions. Cylinders are 16-sided prisms and spheres 12x6 UV spheres. Faces are back-face
    culled, frustum culled, sorted far to near by centroid distance and filled with
    ``cv2.fillConvexPoly``; faces crossing the near plane are clipped against it first.
    """

    _SHIFT = 4  # fractional bits of the vertex coordinates handed to OpenCV

    def __init__(self, world: World, model: CameraModel | None = None,
                 palette: Palette | None = None):
        self.world = world
        self.model = model or CameraModel.rgb()
        self.palette = palette or Palette()
        self._static = static_mesh(world, self.palette)
        polys, normals = sphere_polygons(np.zeros(3), world.course.random_drones.radius_m, 8, 4)
        self._drone_template = build_mesh(
            [(polys, normals, shade(self.palette.drone, normals, self.palette))])
        self._lut = sky_lut(self.palette)
        x, y = self.model.pixel_rays()
        rays = np.stack(np.broadcast_arrays(x[None, :], y[:, None], 1.0), axis=-1)
        unit = (rays / np.linalg.norm(rays, axis=-1, keepdims=True)).astype(np.float32)
        # (3, H, W), optical frame: one contiguous plane per axis for _background
        self._ray_planes = np.ascontiguousarray(np.moveaxis(unit, -1, 0))
        m = self.model
        # frustum side planes as slopes x/z, y/z, a pixel beyond the image edges
        self._slopes = ((-m.cx - 1) / m.fx, (m.width_px - m.cx + 1) / m.fx,
                        (-m.cy - 1) / m.fy, (m.height_px - m.cy + 1) / m.fy)

    def render(self, position_ned_m, quat_wxyz, drones_ned_m=None) -> np.ndarray:
        """(H, W, 3) uint8 BGR image seen from a vehicle pose (NED m, quaternion w, x, y, z),
        with the moving drones where they are now or at ``drones_ned_m`` (N, 3)."""
        r_wc, origin = camera_pose(self.model, position_ned_m, quat_wxyz)
        img = self._background(r_wc)
        mesh = self._static
        drones = self.world.drones.positions_ned_m if drones_ned_m is None else drones_ned_m
        if len(drones):
            mesh = merge_meshes(mesh, replicate_mesh(self._drone_template, drones))
        if mesh.n_faces:
            self._paint(img, mesh, r_wc, origin)
        return img

    def _background(self, r_wc: np.ndarray) -> np.ndarray:
        """Sky and ground from the world-down component of every pixel's unit ray."""
        # s = ray . world-down, in float32, summed x + y + z: the same bits as the (H*W, 3)
        # matrix-vector product this replaced (checked on 3,000 directions on the CI host),
        # 30 % faster
        d = r_wc[2].astype(np.float32)
        rx, ry, rz = self._ray_planes
        s = rx * d[0]
        s += ry * d[1]
        s += rz * d[2]
        idx = cv2.convertScaleAbs(s, alpha=128.0, beta=127.5)  # round(x - 0.5) == floor(x)
        # applyColorMap with a user table is the one-channel -> BGR lookup (4x faster than
        # cvtColor to BGR and a three-channel LUT, and the same pixels)
        return cv2.applyColorMap(idx, self._lut)

    def _paint(self, img: np.ndarray, mesh: Mesh, r_wc: np.ndarray, origin: np.ndarray) -> None:
        m, near = self.model, self.model.near_m
        vc = (mesh.vertices - origin) @ r_wc  # (V, 3) optical frame
        x, y, z = vc[:, 0], vc[:, 1], vc[:, 2]
        xl, xr, yt, yb = self._slopes
        out = ((x < xl * z).astype(np.uint8) | ((x > xr * z) << 1) | ((y < yt * z) << 2)
               | ((y > yb * z) << 3) | ((z < near) << 4))
        outside = np.bitwise_and.reduceat(out, mesh.starts)  # every vertex beyond one plane
        rel = mesh.centroids - origin
        facing = np.einsum("ij,ij->i", rel, mesh.normals) < 0.0
        faces = np.flatnonzero(facing & (outside == 0))
        if not len(faces):
            return
        dist2 = np.einsum("ij,ij->i", rel[faces], rel[faces])
        faces = faces[np.argsort(-dist2, kind="stable")]  # far to near
        crossing = np.bitwise_or.reduceat(out, mesh.starts) & 16
        zc = np.maximum(z, near)  # only faces wholly in front use these
        pts = fixed_point_pixels(m, x / zc, y / zc, self._SHIFT)
        starts, counts, colours = mesh.starts, mesh.counts, mesh.colours
        for f in faces.tolist():
            s, n = starts[f], counts[f]
            if crossing[f]:
                poly = self._clip_to_pixels(vc[s:s + n])
                if poly is None:
                    continue
            else:
                poly = pts[s:s + n]
            cv2.fillConvexPoly(img, poly, colours[f], cv2.LINE_8, self._SHIFT)

    def _clip_to_pixels(self, poly_cam: np.ndarray) -> np.ndarray | None:
        """Near-plane clip and projection of one face; None if nothing is left."""
        m = self.model
        p = clip_near(poly_cam, m.near_m)
        if len(p) < 3:
            return None
        return fixed_point_pixels(m, p[:, 0] / p[:, 2], p[:, 1] / p[:, 2], self._SHIFT)


# =========================================================================== depth renderer
_BOX, _CYL, _SPH = 0, 1, 2


def primitive_record(prim) -> tuple:
    """(kind, corners (8, 3) of a bounding box, params) for the depth ray caster."""
    if isinstance(prim, Box):
        return _BOX, prim.corners(), (prim.center_ned_m, prim.rotation, prim.half_extents_m)
    if isinstance(prim, Cylinder):
        half = np.array([prim.radius_m, prim.radius_m, prim.half_height_m])
        return _CYL, aabb_corners(prim.center_ned_m, half), (
            prim.center_ned_m, prim.radius_m, prim.half_height_m)
    if isinstance(prim, Sphere):
        return _SPH, aabb_corners(prim.center_ned_m, np.full(3, prim.radius_m)), (
            prim.center_ned_m, prim.radius_m)
    raise TypeError(f"unknown primitive {type(prim).__name__}")


def aabb_corners(center: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(8, 3) corners of an axis-aligned box."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                     dtype=float)
    return np.asarray(center, dtype=float) + signs * half


def screen_rects(model: CameraModel, corners: np.ndarray, r_wc: np.ndarray,
                 origin: np.ndarray) -> np.ndarray:
    """Pixel rectangles that can contain each primitive: corners (P, 8, 3) -> (P, 4) int
    ``(row0, row1, col0, col1)``, half-open; empty (row0 >= row1) if nothing can be seen within
    ``max_range_m``. A primitive reaching behind the camera gets the whole image."""
    pc = (corners - origin) @ r_wc  # (P, 8, 3)
    z = pc[..., 2]
    zmin, zmax = z.min(axis=1), z.max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = model.fx * pc[..., 0] / z + model.cx
        v = model.fy * pc[..., 1] / z + model.cy
    # the pixel centre (i + 0.5) must lie inside [min, max]; one pixel of slack
    c0 = np.floor(u.min(axis=1) - 0.5) - 1
    c1 = np.ceil(u.max(axis=1) - 0.5) + 2
    r0 = np.floor(v.min(axis=1) - 0.5) - 1
    r1 = np.ceil(v.max(axis=1) - 0.5) + 2
    w, h = model.width_px, model.height_px
    rects = np.stack([np.clip(r0, 0, h), np.clip(r1, 0, h), np.clip(c0, 0, w),
                      np.clip(c1, 0, w)], axis=1)
    rects[zmin <= 1e-6] = (0, h, 0, w)  # reaches behind the camera: no bound from projection
    rects[(zmax <= 0.0) | (zmin > model.max_range_m)] = 0  # wholly behind, or out of range
    return rects.astype(int)


class DepthRenderer:
    """Ray-cast z-depth camera of a :class:`World`.

    One ray per pixel centre, scaled so its optical-axis component is 1 (the ray parameter
    is then z-depth). Every primitive is intersected analytically, vectorised over the rays of
    the pixel rectangle its bounding box projects to; the ground plane over all rays. Output
    is clipped to ``max_range_m``; misses read ``max_range_m``; a camera inside a primitive
    reads 0 for it.

    ``rows`` and ``cols`` (ascending pixel indices) restrict it to the pixels ``rows x cols``:
    the same rays, kernels and clipping, so each value equals the full frame's at that pixel
    (the DQN environment casts 2,000 rays instead of 36,864 this way).
    """

    def __init__(self, world: World, model: CameraModel | None = None, rows=None, cols=None):
        self.world = world
        self.model = model or CameraModel.depth()
        m = self.model
        self.rows = np.arange(m.height_px) if rows is None else np.asarray(rows)
        self.cols = np.arange(m.width_px) if cols is None else np.asarray(cols)
        x, y = m.pixel_rays()
        self._x, self._y = x[self.cols], y[self.rows]
        self._static = [primitive_record(p) for p in (*world.boxes, *world.cylinders,
                                                     *world.spheres)]
        self._static_corners = np.array([r[1] for r in self._static]).reshape(-1, 8, 3)

    def render(self, position_ned_m, quat_wxyz, drones_ned_m=None) -> np.ndarray:
        """(H, W) float32 z-depth in metres from a vehicle pose (``(len(rows), len(cols))``
        for a pixel subset), the moving drones where they are now or at ``drones_ned_m``."""
        m = self.model
        r_wc, origin = camera_pose(m, position_ned_m, quat_wxyz)
        xg, yg = self._x[None, :], self._y[:, None]
        down = r_wc[2, 0] * xg + r_wc[2, 1] * yg + r_wc[2, 2]  # world-down of each ray
        depth = ray_ground(float(origin[2]), down)
        drones = [primitive_record(s) for s in self.world.drones.spheres(drones_ned_m)]
        records = self._static + drones
        if records:
            corners = self._static_corners
            if drones:
                corners = np.concatenate([corners, np.array([r[1] for r in drones])])
            rects = screen_rects(m, corners, r_wc, origin)
            # pixel rectangles [r0, r1) x [c0, c1) -> index ranges of the rendered pixels
            i0 = np.searchsorted(self.rows, rects[:, 0]).tolist()
            i1 = np.searchsorted(self.rows, rects[:, 1]).tolist()
            j0 = np.searchsorted(self.cols, rects[:, 2]).tolist()
            j1 = np.searchsorted(self.cols, rects[:, 3]).tolist()
            for (kind, _, params), a, b, c, d in zip(records, i0, i1, j0, j1):
                if a >= b or c >= d:
                    continue
                t = cast_primitive(kind, params, r_wc, origin, self._x[c:d][None, :],
                                   self._y[a:b][:, None])
                sub = depth[a:b, c:d]
                np.minimum(sub, t, out=sub)
        return np.minimum(depth, m.max_range_m).astype(np.float32)


def cast_primitive(kind: int, params: tuple, r_wc: np.ndarray, origin: np.ndarray,
                   x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """z-depth (h, w) of one primitive for the optical-frame rays ``(x (1, w), y (h, 1), 1)``."""
    if kind == _BOX:
        center, rot, half = params
        m = rot.T @ r_wc  # optical -> box frame
        d = tuple(m[k, 0] * x + m[k, 1] * y + m[k, 2] for k in range(3))
        return ray_box(rot.T @ (origin - center), d, half)
    d = tuple(r_wc[k, 0] * x + r_wc[k, 1] * y + r_wc[k, 2] for k in range(3))
    if kind == _CYL:
        center, radius, half_h = params
        return ray_vertical_cylinder(origin - center, d, radius, half_h)
    center, radius = params
    return ray_sphere(origin - center, d, radius)


def downsample_depth(depth: np.ndarray, out_h: int = 20, out_w: int = 100) -> np.ndarray:
    """Min-pool a depth image (H, W) to (out_h, out_w): each output cell is the nearest depth
    in its block of input pixels (blocks split the image as evenly as integers allow), so a
    thin obstacle is never averaged away. Needs ``out_h <= H`` and ``out_w <= W``."""
    h, w = depth.shape
    if not (0 < out_h <= h and 0 < out_w <= w):
        raise ValueError(f"cannot min-pool {h}x{w} to {out_h}x{out_w}")
    rows = (np.arange(out_h) * h) // out_h
    cols = (np.arange(out_w) * w) // out_w
    return np.minimum.reduceat(np.minimum.reduceat(depth, rows, axis=0), cols, axis=1)


# =========================================================================== wire format
class FrameFormatError(ValueError):
    """A camera frame message is malformed (bad magic, version, kind, size or length)."""


FRAME_MAGIC = b"MVRF"
FRAME_VERSION = 1
MAX_FRAME_SIDE_PX = 4096
_HEADER = struct.Struct("<4sBBHHHQI")
_KIND_CODES = {"rgb": 1, "depth": 2}
_KIND_NAMES = {v: k for k, v in _KIND_CODES.items()}


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One camera image: ``data`` is (H, W, 3) uint8 BGR for ``rgb``, (H, W) float32 metres
    for ``depth``."""
    time_us: int
    kind: str
    width_px: int
    height_px: int
    data: np.ndarray

    def __post_init__(self):
        if self.kind not in _KIND_CODES:
            raise ValueError(f"kind must be 'rgb' or 'depth', got {self.kind!r}")
        shape = (self.height_px, self.width_px) + ((3,) if self.kind == "rgb" else ())
        dtype = np.uint8 if self.kind == "rgb" else np.float32
        if self.data.shape != shape or self.data.dtype != dtype:
            raise ValueError(f"{self.kind} data must be {np.dtype(dtype).name} {shape}, got "
                             f"{self.data.dtype.name} {self.data.shape}")

    @classmethod
    def from_image(cls, time_us: int, data: np.ndarray) -> "CameraFrame":
        """A frame from an RGB (H, W, 3) uint8 or a depth (H, W) float32 image."""
        kind = "rgb" if data.ndim == 3 else "depth"
        return cls(int(time_us), kind, data.shape[1], data.shape[0], data)


class DeferredFrame:
    """A :class:`CameraFrame` whose pixels come later: ``time_us``, ``kind`` and the size at
    once, ``data`` from ``load()`` when first read, or from :meth:`fill` if that came first.
    The in-process runner draws frames this way only when a navigator reads them
    (:meth:`sitl.sim.Simulation.render_later`); the autopilot's camera link hands out a frame
    that has not arrived yet this way (:mod:`autopilot.camlink`)."""
    __slots__ = ("time_us", "kind", "width_px", "height_px", "_load", "_data")

    def __init__(self, time_us: int, kind: str, width_px: int, height_px: int, load):
        self.time_us, self.kind = time_us, kind
        self.width_px, self.height_px = width_px, height_px
        self._load, self._data = load, None

    @property
    def ready(self) -> bool:
        return self._data is not None

    def fill(self, data: np.ndarray) -> None:
        self._data, self._load = data, None

    @property
    def data(self) -> np.ndarray:
        if self._data is None:
            self.fill(self._load())
        return self._data


def _payload_len(kind_code: int, width: int, height: int) -> int:
    return width * height * (3 if kind_code == 1 else 4)


def encode_frame(frame: CameraFrame) -> bytes:
    """Header + payload bytes of one frame (format in the module docstring)."""
    code = _KIND_CODES[frame.kind]
    if not (0 < frame.width_px <= MAX_FRAME_SIDE_PX and 0 < frame.height_px <= MAX_FRAME_SIDE_PX):
        raise FrameFormatError(f"frame size {frame.width_px}x{frame.height_px} out of range")
    if not 0 <= frame.time_us < 2 ** 64:
        raise FrameFormatError(f"time_us {frame.time_us} does not fit uint64")
    dtype = "u1" if code == 1 else "<f4"
    payload = np.ascontiguousarray(frame.data, dtype=dtype).tobytes()
    return _HEADER.pack(FRAME_MAGIC, FRAME_VERSION, code, 0, frame.width_px, frame.height_px,
                        frame.time_us, len(payload)) + payload


def parse_header(header: bytes) -> tuple[str, int, int, int, int]:
    """Validate a 24-byte header: (kind, width, height, time_us, payload_len)."""
    magic, version, code, reserved, w, h, t_us, n = _HEADER.unpack(header)
    if magic != FRAME_MAGIC:
        raise FrameFormatError(f"bad magic {magic!r}, expected {FRAME_MAGIC!r}")
    if version != FRAME_VERSION:
        raise FrameFormatError(f"unsupported frame version {version}")
    if code not in _KIND_NAMES:
        raise FrameFormatError(f"unknown frame kind code {code}")
    if reserved != 0:
        raise FrameFormatError(f"reserved header field is {reserved}, expected 0")
    if not (0 < w <= MAX_FRAME_SIDE_PX and 0 < h <= MAX_FRAME_SIDE_PX):
        raise FrameFormatError(f"frame size {w}x{h} out of range")
    if n != _payload_len(code, w, h):
        raise FrameFormatError(f"payload length {n} does not match a {w}x{h} "
                               f"{_KIND_NAMES[code]} frame ({_payload_len(code, w, h)})")
    return _KIND_NAMES[code], w, h, t_us, n


def _frame_from_payload(kind: str, w: int, h: int, t_us: int, payload: bytes) -> CameraFrame:
    if kind == "rgb":
        data = np.frombuffer(payload, dtype=np.uint8).reshape(h, w, 3)
    else:
        data = np.frombuffer(payload, dtype="<f4").astype(np.float32, copy=False).reshape(h, w)
    return CameraFrame(t_us, kind, w, h, data)


def decode_frame(message: bytes) -> CameraFrame:
    """Decode exactly one complete message."""
    if len(message) < _HEADER.size:
        raise FrameFormatError(f"message of {len(message)} bytes is shorter than the header")
    kind, w, h, t_us, n = parse_header(message[:_HEADER.size])
    if len(message) != _HEADER.size + n:
        raise FrameFormatError(f"message is {len(message)} bytes, header says {_HEADER.size + n}")
    return _frame_from_payload(kind, w, h, t_us, bytes(message[_HEADER.size:]))


class FrameDecoder:
    """Incremental decoder for a stream of concatenated frame messages.

    ``feed(chunk)`` returns the frames completed by that chunk (possibly none); their
    ``data`` arrays are read-only. After a :class:`FrameFormatError` the decoder stays failed
    and raises again on every feed.
    """

    def __init__(self):
        self._buf = bytearray()
        self._header: tuple | None = None
        self._error: FrameFormatError | None = None

    @property
    def buffered_bytes(self) -> int:
        return len(self._buf)

    def feed(self, chunk: bytes) -> list[CameraFrame]:
        if self._error is not None:
            raise self._error
        self._buf += chunk
        frames = []
        while True:
            if self._header is None:
                if len(self._buf) < _HEADER.size:
                    break
                try:
                    self._header = parse_header(bytes(self._buf[:_HEADER.size]))
                except FrameFormatError as e:
                    self._error = e
                    raise
                del self._buf[:_HEADER.size]
            kind, w, h, t_us, n = self._header
            if len(self._buf) < n:
                break
            frames.append(_frame_from_payload(kind, w, h, t_us, bytes(self._buf[:n])))
            del self._buf[:n]
            self._header = None
        return frames
