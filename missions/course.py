"""Course files: the versioned schema, its dataclasses and the validating loader.

A course file (``missions/*.yaml``) describes one world in a local NED frame (metres, yaw in
degrees, see :mod:`missions.frames`) with a geodetic origin. The schema is documented in
``docs/course-format.md``; its version is the ``schema`` key, currently ``mavrace-course/1``.

Loading never raises anything but :class:`CourseError`, whose message names the file, the field
and the problem in one line.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

SCHEMA_VERSION = "mavrace-course/1"
MISSIONS_DIR = Path(__file__).resolve().parent


class CourseError(ValueError):
    """A course file is missing, unreadable or invalid."""

    def __init__(self, file: str, field_path: str, problem: str):
        self.file, self.field, self.problem = file, field_path, problem
        where = f"field '{field_path}': " if field_path else ""
        super().__init__(f"{file}: {where}{problem}")


# --------------------------------------------------------------------------- dataclasses
@dataclass(frozen=True)
class GeoOrigin:
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL of the NED origin (ground level)


@dataclass(frozen=True)
class Pose:
    north_m: float
    east_m: float
    down_m: float
    yaw_deg: float

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        return (self.north_m, self.east_m, self.down_m)


@dataclass(frozen=True)
class Gate:
    """A square-bar gate frame. ``yaw_deg`` is the direction of flight through it.

    The opening is ``width_m`` x ``height_m`` (inner size); the bars are ``thickness_m`` wide in
    the gate plane and ``thickness_m`` deep along its normal.
    """
    north_m: float
    east_m: float
    down_m: float
    yaw_deg: float
    width_m: float
    height_m: float
    thickness_m: float

    @property
    def center_ned_m(self) -> tuple[float, float, float]:
        return (self.north_m, self.east_m, self.down_m)


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle. ``kind`` is box, cylinder or sphere.

    box: ``center`` and ``size_m`` (length along yaw, width, height), ``yaw_deg``;
    cylinder: vertical, ``center`` of its axis mid-point, ``radius_m``, ``height_m``;
    sphere: ``center`` and ``radius_m``.
    """
    kind: str
    center_ned_m: tuple[float, float, float]
    size_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius_m: float = 0.0
    height_m: float = 0.0
    yaw_deg: float = 0.0
    name: str = ""


@dataclass(frozen=True)
class Region:
    """An axis-aligned rectangle in the horizontal plane (NED metres)."""
    north_min_m: float
    north_max_m: float
    east_min_m: float
    east_max_m: float

    def contains(self, north_m: float, east_m: float) -> bool:
        return (self.north_min_m <= north_m <= self.north_max_m
                and self.east_min_m <= east_m <= self.east_max_m)


@dataclass(frozen=True)
class RandomDrones:
    """Moving obstacles that wander inside their regions (roads) at a fixed altitude."""
    count: int = 0
    regions: tuple[Region, ...] = ()
    speed_mps: float = 2.0
    radius_m: float = 0.3
    altitude_m: float = 3.0
    seed: int = 0


@dataclass(frozen=True)
class Fence:
    """Inclusion geofence: a horizontal polygon (north, east pairs) and an altitude band."""
    polygon_ne_m: tuple[tuple[float, float], ...]
    min_alt_m: float
    max_alt_m: float

    def contains(self, north_m: float, east_m: float, alt_m: float) -> bool:
        if not (self.min_alt_m <= alt_m <= self.max_alt_m):
            return False
        return point_in_polygon(north_m, east_m, self.polygon_ne_m)


@dataclass(frozen=True)
class Wind:
    mean_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0  # std-dev of each gust component (first-order Gauss-Markov)
    gust_tau_s: float = 2.0  # correlation time of the gusts


@dataclass(frozen=True)
class GateMapNoise:
    """Perturbation of the gate map handed to the flyer (Game of Drones tiers 2 and 3)."""
    position_std_m: float = 0.0
    yaw_std_deg: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class Goal:
    north_m: float
    east_m: float
    down_m: float
    radius_m: float


@dataclass(frozen=True)
class Course:
    name: str
    description: str
    origin: GeoOrigin
    start: Pose
    laps: int
    gates: tuple[Gate, ...]
    obstacles: tuple[Obstacle, ...] = ()
    random_drones: RandomDrones = field(default_factory=RandomDrones)
    fence: Fence | None = None
    wind: Wind = field(default_factory=Wind)
    gate_map_noise: GateMapNoise = field(default_factory=GateMapNoise)
    goal: Goal | None = None
    source: str = ""  # the file it was loaded from

    def with_drones(self, count: int) -> "Course":
        """The same world with ``count`` random drones (seed 003's scenarios 0, 1, 2)."""
        if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count <= 64:
            raise CourseError(self.source, "random_drones.count",
                              f"must be an integer in 0..64, got {count!r}")
        if count > 0 and not self.random_drones.regions:
            raise CourseError(self.source, "random_drones.regions",
                              f"this course has no regions for {count} random drone(s)")
        return replace(self, random_drones=replace(self.random_drones, count=count))


def point_in_polygon(north_m: float, east_m: float,
                     polygon: tuple[tuple[float, float], ...]) -> bool:
    """Even-odd rule point-in-polygon test on (north, east) vertices."""
    inside = False
    n = len(polygon)
    for i in range(n):
        n1, e1 = polygon[i]
        n2, e2 = polygon[(i + 1) % n]
        if (e1 > east_m) != (e2 > east_m):
            t = (east_m - e1) / (e2 - e1)
            if north_m < n1 + t * (n2 - n1):
                inside = not inside
    return inside


# --------------------------------------------------------------------------- loading
def _is_finite_number(x: Any) -> bool:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:  # an int beyond the float range
        return False


class _Reader:
    """Typed access to a YAML mapping that reports the full field path on every error."""

    def __init__(self, file: str, data: Any, path: str = ""):
        self.file, self.data, self.path = file, data, path
        if not isinstance(data, dict):
            raise CourseError(file, path, f"must be a mapping, got {type(data).__name__}")

    def _p(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def err(self, key: str, problem: str) -> CourseError:
        return CourseError(self.file, self._p(key), problem)

    def has(self, key: str) -> bool:
        return key in self.data

    def sub(self, key: str, required: bool = False) -> "_Reader | None":
        if key not in self.data:
            if required:
                raise self.err(key, "is required")
            return None
        return _Reader(self.file, self.data[key], self._p(key))

    def number(self, key: str, default: float | None = None, *, min_: float | None = None,
               max_: float | None = None, positive: bool = False) -> float:
        if key not in self.data:
            if default is None:
                raise self.err(key, "is required")
            return float(default)
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(key, f"must be a number, got {v!r}")
        if not _is_finite_number(v):
            raise self.err(key, f"must be finite, got {v!r}")
        v = float(v)
        if positive and v <= 0:
            raise self.err(key, f"must be > 0, got {v:g}")
        if min_ is not None and v < min_:
            raise self.err(key, f"must be >= {min_:g}, got {v:g}")
        if max_ is not None and v > max_:
            raise self.err(key, f"must be <= {max_:g}, got {v:g}")
        return v

    def integer(self, key: str, default: int | None = None, *, min_: int | None = None,
                max_: int | None = None) -> int:
        if key not in self.data:
            if default is None:
                raise self.err(key, "is required")
            return default
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.err(key, f"must be an integer, got {v!r}")
        if min_ is not None and v < min_:
            raise self.err(key, f"must be >= {min_}, got {v}")
        if max_ is not None and v > max_:
            raise self.err(key, f"must be <= {max_}, got {v}")
        return v

    def string(self, key: str, default: str | None = None) -> str:
        if key not in self.data:
            if default is None:
                raise self.err(key, "is required")
            return default
        v = self.data[key]
        if not isinstance(v, str):
            raise self.err(key, f"must be a string, got {v!r}")
        return v

    def vector(self, key: str, n: int, default: tuple | None = None) -> tuple[float, ...]:
        if key not in self.data:
            if default is None:
                raise self.err(key, "is required")
            return tuple(default)
        v = self.data[key]
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise self.err(key, f"must be a list of {n} numbers, got {v!r}")
        out = []
        for i, x in enumerate(v):
            if not _is_finite_number(x):
                raise self.err(f"{key}[{i}]", f"must be a finite number, got {x!r}")
            out.append(float(x))
        return tuple(out)

    def items(self, key: str) -> list["_Reader"]:
        if key not in self.data or self.data[key] is None:
            return []
        v = self.data[key]
        if not isinstance(v, list):
            raise self.err(key, f"must be a list, got {type(v).__name__}")
        return [_Reader(self.file, x, f"{self._p(key)}[{i}]") for i, x in enumerate(v)]

    def reject_unknown(self, allowed: set[str]) -> None:
        for k in self.data:
            if k not in allowed:
                raise self.err(str(k), f"unknown field (allowed: {', '.join(sorted(allowed))})")


_TOP = {"schema", "name", "description", "origin", "start", "laps", "gate_defaults", "gates",
        "obstacles", "random_drones", "fence", "wind", "gate_map_noise", "goal"}


def _gate(r: _Reader, defaults: dict[str, float]) -> Gate:
    r.reject_unknown({"north_m", "east_m", "down_m", "yaw_deg", "width_m", "height_m",
                      "thickness_m"})
    for k in ("width_m", "height_m"):
        if not r.has(k) and k not in defaults:
            raise r.err(k, f"is required (no gate_defaults.{k} is set)")
    return Gate(
        north_m=r.number("north_m"), east_m=r.number("east_m"),
        down_m=r.number("down_m", max_=0.0), yaw_deg=r.number("yaw_deg", 0.0),
        width_m=r.number("width_m", defaults.get("width_m"), positive=True),
        height_m=r.number("height_m", defaults.get("height_m"), positive=True),
        thickness_m=r.number("thickness_m", defaults.get("thickness_m"), positive=True),
    )


def _obstacle(r: _Reader) -> Obstacle:
    kind = r.string("type")
    common = {"type", "center_ned_m", "name"}
    if kind == "box":
        r.reject_unknown(common | {"size_m", "yaw_deg"})
        size = r.vector("size_m", 3)
        if min(size) <= 0:
            raise r.err("size_m", f"every side must be > 0, got {list(size)}")
        return Obstacle("box", r.vector("center_ned_m", 3), size_m=size,
                        yaw_deg=r.number("yaw_deg", 0.0), name=r.string("name", ""))
    if kind == "cylinder":
        r.reject_unknown(common | {"radius_m", "height_m"})
        return Obstacle("cylinder", r.vector("center_ned_m", 3),
                        radius_m=r.number("radius_m", positive=True),
                        height_m=r.number("height_m", positive=True), name=r.string("name", ""))
    if kind == "sphere":
        r.reject_unknown(common | {"radius_m"})
        return Obstacle("sphere", r.vector("center_ned_m", 3),
                        radius_m=r.number("radius_m", positive=True), name=r.string("name", ""))
    raise r.err("type", f"must be one of box, cylinder, sphere, got {kind!r}")


def _region(r: _Reader) -> Region:
    r.reject_unknown({"north_min_m", "north_max_m", "east_min_m", "east_max_m"})
    reg = Region(r.number("north_min_m"), r.number("north_max_m"),
                 r.number("east_min_m"), r.number("east_max_m"))
    if reg.north_min_m >= reg.north_max_m:
        raise r.err("north_max_m", "must be greater than north_min_m")
    if reg.east_min_m >= reg.east_max_m:
        raise r.err("east_max_m", "must be greater than east_min_m")
    return reg


def parse_course(data: Any, file: str = "<course>") -> Course:
    """Validate a decoded YAML document and build a :class:`Course`."""
    r = _Reader(file, data)
    r.reject_unknown(_TOP)
    schema = r.string("schema")
    if schema != SCHEMA_VERSION:
        raise r.err("schema", f"unsupported version {schema!r} (this mavrace reads "
                              f"{SCHEMA_VERSION!r})")
    o = r.sub("origin", required=True)
    o.reject_unknown({"lat_deg", "lon_deg", "alt_m"})
    origin = GeoOrigin(o.number("lat_deg", min_=-90, max_=90),
                       o.number("lon_deg", min_=-180, max_=180), o.number("alt_m"))
    s = r.sub("start", required=True)
    s.reject_unknown({"north_m", "east_m", "down_m", "yaw_deg"})
    start = Pose(s.number("north_m"), s.number("east_m"), s.number("down_m", 0.0, max_=0.0),
                 s.number("yaw_deg", 0.0))
    gd = r.sub("gate_defaults")
    defaults: dict[str, float] = {"thickness_m": 0.1}
    if gd is not None:
        gd.reject_unknown({"width_m", "height_m", "thickness_m"})
        for k in ("width_m", "height_m", "thickness_m"):
            if gd.has(k):
                defaults[k] = gd.number(k, positive=True)
    gates = tuple(_gate(g, defaults) for g in r.items("gates"))
    obstacles = tuple(_obstacle(x) for x in r.items("obstacles"))

    drones = RandomDrones()
    d = r.sub("random_drones")
    if d is not None:
        d.reject_unknown({"count", "regions", "speed_mps", "radius_m", "altitude_m", "seed"})
        regions = tuple(_region(x) for x in d.items("regions"))
        count = d.integer("count", 0, min_=0, max_=64)
        if count > 0 and not regions:
            raise d.err("regions", "at least one region is needed when count > 0")
        drones = RandomDrones(count, regions, d.number("speed_mps", 2.0, min_=0.0),
                              d.number("radius_m", 0.3, positive=True),
                              d.number("altitude_m", 3.0, positive=True),
                              d.integer("seed", 0, min_=0))

    fence = None
    f = r.sub("fence")
    if f is not None:
        f.reject_unknown({"polygon_ne_m", "min_alt_m", "max_alt_m"})
        pts = f.data.get("polygon_ne_m")
        if not isinstance(pts, list) or len(pts) < 3:
            raise f.err("polygon_ne_m", "must be a list of at least 3 [north, east] points")
        poly = tuple(_point(f, pts, i) for i in range(len(pts)))
        fence = Fence(poly, f.number("min_alt_m", 0.0), f.number("max_alt_m", positive=True))
        if fence.min_alt_m >= fence.max_alt_m:
            raise f.err("max_alt_m", "must be greater than min_alt_m")
        if not point_in_polygon(start.north_m, start.east_m, poly):
            raise f.err("polygon_ne_m", "must contain the start position")

    wind = Wind()
    w = r.sub("wind")
    if w is not None:
        w.reject_unknown({"mean_ned_mps", "gust_std_mps", "gust_tau_s"})
        wind = Wind(w.vector("mean_ned_mps", 3, (0.0, 0.0, 0.0)),
                    w.number("gust_std_mps", 0.0, min_=0.0),
                    w.number("gust_tau_s", 2.0, positive=True))

    noise = GateMapNoise()
    n = r.sub("gate_map_noise")
    if n is not None:
        n.reject_unknown({"position_std_m", "yaw_std_deg", "seed"})
        noise = GateMapNoise(n.number("position_std_m", 0.0, min_=0.0),
                             n.number("yaw_std_deg", 0.0, min_=0.0), n.integer("seed", 0, min_=0))

    goal = None
    g = r.sub("goal")
    if g is not None:
        g.reject_unknown({"north_m", "east_m", "down_m", "radius_m"})
        goal = Goal(g.number("north_m"), g.number("east_m"), g.number("down_m", max_=0.0),
                    g.number("radius_m", positive=True))

    if not gates and goal is None:
        raise r.err("gates", "a course needs at least one gate or a goal")
    course = Course(
        name=r.string("name"), description=r.string("description", ""), origin=origin,
        start=start, laps=r.integer("laps", 1, min_=1, max_=100), gates=gates,
        obstacles=obstacles, random_drones=drones, fence=fence, wind=wind,
        gate_map_noise=noise, goal=goal, source=file)
    if fence is not None:
        for i, gate in enumerate(gates):
            if not fence.contains(gate.north_m, gate.east_m, -gate.down_m):
                raise CourseError(file, f"gates[{i}]", "lies outside the fence")
        if goal is not None and not fence.contains(goal.north_m, goal.east_m, -goal.down_m):
            raise CourseError(file, "goal", "lies outside the fence")
    return course


def _point(r: _Reader, pts: list, i: int) -> tuple[float, float]:
    p = pts[i]
    if not isinstance(p, (list, tuple)) or len(p) != 2 or not all(map(_is_finite_number, p)):
        raise r.err(f"polygon_ne_m[{i}]", f"must be [north, east] in metres, got {p!r}")
    return (float(p[0]), float(p[1]))


def resolve_course_path(name_or_path: str | Path) -> Path:
    """A path as given, or the name of a shipped course (``circle8`` or ``circle8.yaml``)."""
    p = Path(name_or_path)
    if p.exists():
        return p
    cand = MISSIONS_DIR / (p.name if p.suffix else p.name + ".yaml")
    if cand.exists():
        return cand
    return p


class _UniqueKeyLoader(yaml.SafeLoader):
    """A safe loader that refuses a key given twice in one mapping (YAML would keep the last)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if (isinstance(key_node, yaml.ScalarNode)
                    and key_node.tag != "tag:yaml.org,2002:merge"):
                key = (key_node.tag, key_node.value)
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key_node.value!r}", key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep)


def load_course(name_or_path: str | Path) -> Course:
    """Load and validate a course file; raises :class:`CourseError` on any problem."""
    path = resolve_course_path(name_or_path)
    file = str(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CourseError(file, "", "no such file (nor a shipped course of that name)") from None
    except OSError as e:
        raise CourseError(file, "", f"cannot be read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise CourseError(file, "", "is not UTF-8 text") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = " ".join(str(getattr(e, "problem", "") or "").split())
        raise CourseError(file, "", f"is not valid YAML{where}"
                                    + (f": {problem}" if problem else "")) from None
    return parse_course(data, file)


def shipped_courses() -> list[Path]:
    return sorted(MISSIONS_DIR.glob("*.yaml"))
