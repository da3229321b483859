"""The simulated world: a course compiled into geometric primitives, plus the random drones.

Everything here is in the NED world frame (metres). The same primitives feed the referee's
collision tests and both cameras, so what the camera shows is what the referee judges.

Primitives:
* :class:`Box` - an oriented box, yawed about the vertical axis (gate bars, houses);
* :class:`Cylinder` - vertical (trees, poles);
* :class:`Sphere` - obstacles and the random drones.
The ground is the plane ``down = 0``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from missions.course import Course, Gate, RandomDrones, Region

# Material tags, used by the cameras for colour and by the referee to name what was hit.
GATE, OBSTACLE, DRONE = "gate", "obstacle", "drone"


@dataclass(frozen=True)
class Box:
    center_ned_m: np.ndarray  # (3,)
    half_extents_m: np.ndarray  # (3,) along the box's own x (yaw direction), y, z (down)
    yaw_rad: float
    material: str
    label: str

    @property
    def rotation(self) -> np.ndarray:
        """Box frame -> world rotation (yaw only)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def distance(self, p: np.ndarray) -> float:
        """Euclidean distance from point ``p`` to the box (0 inside)."""
        local = self.rotation.T @ (np.asarray(p, dtype=float) - self.center_ned_m)
        d = np.maximum(np.abs(local) - self.half_extents_m, 0.0)
        return float(np.sqrt(d @ d))

    def corners(self) -> np.ndarray:
        """(8, 3) world corners."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                         dtype=float)
        return self.center_ned_m + (signs * self.half_extents_m) @ self.rotation.T


@dataclass(frozen=True)
class Cylinder:
    center_ned_m: np.ndarray  # (3,) mid-point of the vertical axis
    radius_m: float
    half_height_m: float
    material: str
    label: str

    def distance(self, p: np.ndarray) -> float:
        d = np.asarray(p, dtype=float) - self.center_ned_m
        radial = max(math.hypot(d[0], d[1]) - self.radius_m, 0.0)
        axial = max(abs(d[2]) - self.half_height_m, 0.0)
        return math.hypot(radial, axial)


@dataclass(frozen=True)
class Sphere:
    center_ned_m: np.ndarray
    radius_m: float
    material: str
    label: str

    def distance(self, p: np.ndarray) -> float:
        return max(float(np.linalg.norm(np.asarray(p, dtype=float) - self.center_ned_m))
                   - self.radius_m, 0.0)


def gate_frame(gate: Gate) -> np.ndarray:
    """Gate frame -> world rotation: columns are the normal (flight direction), the
    horizontal axis to the right of the flight direction, and down."""
    yaw = math.radians(gate.yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def gate_bars(gate: Gate, index: int) -> list[Box]:
    """The four bars of a gate: top, bottom, left and right, as oriented boxes."""
    center = np.array(gate.center_ned_m, dtype=float)
    rot = gate_frame(gate)
    right, down = rot[:, 1], rot[:, 2]
    t = gate.thickness_m
    hw, hh = gate.width_m / 2, gate.height_m / 2
    yaw = math.radians(gate.yaw_deg)
    label = f"gate {index}"
    horiz = np.array([t / 2, hw + t, t / 2])  # spans the outer width
    vert = np.array([t / 2, t / 2, hh])
    return [
        Box(center - down * (hh + t / 2), horiz, yaw, GATE, label),
        Box(center + down * (hh + t / 2), horiz, yaw, GATE, label),
        Box(center - right * (hw + t / 2), vert, yaw, GATE, label),
        Box(center + right * (hw + t / 2), vert, yaw, GATE, label),
    ]


def gate_corners(gate: Gate) -> np.ndarray:
    """(4, 3) inner corners of the opening: top-left, top-right, bottom-right, bottom-left,
    as seen when flying through it."""
    center = np.array(gate.center_ned_m, dtype=float)
    rot = gate_frame(gate)
    right, down = rot[:, 1], rot[:, 2]
    hw, hh = gate.width_m / 2, gate.height_m / 2
    return np.array([center - right * hw - down * hh, center + right * hw - down * hh,
                     center + right * hw + down * hh, center - right * hw + down * hh])


class RandomDroneSwarm:
    """Moving obstacles: each drone flies straight at ``speed_mps`` toward a random target
    point inside its region, then picks a new one. Deterministic for a given seed."""

    def __init__(self, spec: RandomDrones, seed_offset: int = 0):
        self.spec = spec
        self.rng = np.random.default_rng(spec.seed + 7919 * seed_offset)
        self.regions: list[Region] = [spec.regions[i % len(spec.regions)]
                                      for i in range(spec.count)] if spec.count else []
        self.positions_ned_m = np.zeros((spec.count, 3))
        self.velocities_ned_mps = np.zeros((spec.count, 3))
        self.targets = np.zeros((spec.count, 3))
        for i, reg in enumerate(self.regions):
            self.positions_ned_m[i] = self._sample(reg)
            self.targets[i] = self._sample(reg)

    def _sample(self, reg: Region) -> np.ndarray:
        return np.array([self.rng.uniform(reg.north_min_m, reg.north_max_m),
                         self.rng.uniform(reg.east_min_m, reg.east_max_m),
                         -self.spec.altitude_m])

    def step(self, dt_s: float) -> None:
        for i, reg in enumerate(self.regions):
            d = self.targets[i] - self.positions_ned_m[i]
            dist = float(np.linalg.norm(d))
            step = self.spec.speed_mps * dt_s
            if dist <= step:
                self.positions_ned_m[i] = self.targets[i]
                self.targets[i] = self._sample(reg)
                self.velocities_ned_mps[i] = 0.0
            else:
                v = d / dist * self.spec.speed_mps
                self.velocities_ned_mps[i] = v
                self.positions_ned_m[i] = self.positions_ned_m[i] + v * dt_s

    def spheres(self, positions_ned_m=None) -> list[Sphere]:
        """The drones as spheres, where they are now or at ``positions_ned_m`` (N, 3)."""
        pos = self.positions_ned_m if positions_ned_m is None else positions_ned_m
        return [Sphere(pos[i].copy(), self.spec.radius_m, DRONE, f"drone {i}")
                for i in range(self.spec.count)]


class World:
    """A course compiled into primitives. ``static`` never moves; drones move on ``step``."""

    def __init__(self, course: Course, seed: int = 0):
        self.course = course
        self.boxes: list[Box] = []
        self.cylinders: list[Cylinder] = []
        self.spheres: list[Sphere] = []
        for i, gate in enumerate(course.gates):
            self.boxes.extend(gate_bars(gate, i))
        for j, ob in enumerate(course.obstacles):
            label = ob.name or f"obstacle {j}"
            c = np.array(ob.center_ned_m, dtype=float)
            if ob.kind == "box":
                self.boxes.append(Box(c, np.array(ob.size_m) / 2, math.radians(ob.yaw_deg),
                                      OBSTACLE, label))
            elif ob.kind == "cylinder":
                self.cylinders.append(Cylinder(c, ob.radius_m, ob.height_m / 2, OBSTACLE, label))
            else:
                self.spheres.append(Sphere(c, ob.radius_m, OBSTACLE, label))
        self.drones = RandomDroneSwarm(course.random_drones, seed)

    def step(self, dt_s: float) -> None:
        self.drones.step(dt_s)

    def primitives(self) -> list:
        """Every primitive at the current time, static first, then the drones."""
        return [*self.boxes, *self.cylinders, *self.spheres, *self.drones.spheres()]

    def nearest(self, p_ned_m: np.ndarray) -> tuple[float, object | None]:
        """Distance to the nearest primitive surface, and that primitive."""
        best, hit = math.inf, None
        for prim in self.primitives():
            d = prim.distance(p_ned_m)
            if d < best:
                best, hit = d, prim
        return best, hit
