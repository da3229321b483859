"""The referee: the SITL's ground-truth judge of a race.

A pure core: no I/O and no clock. The caller passes the simulation time (integer
microseconds) and the true vehicle state on every physics step; :meth:`Referee.update`
returns the events of that step and :meth:`Referee.result` the race so far. Everything is in
the NED world frame of :mod:`missions.frames` (metres, m/s). The vehicle is judged as a
sphere of radius ``collision_radius_m`` (``r`` below) centred on its position.

The rules (these definitions are the official ones; the training environment shares them
through :func:`segment_crosses_gate`, :func:`sphere_hits` and :func:`ground_impact`):

Gate crossing. A gate has centre ``c``, normal ``n`` (horizontal, along ``yaw_deg``: the
direction of flight), right axis ``e`` and the world down axis ``d``; its opening is
``width x height`` (half sizes ``hw, hh``) and its bars fill the ring between that opening and
the outer rectangle ``(hw + t) x (hh + t)``, ``t`` deep, centred on the plane. For one step,
the segment ``p0 -> p1`` with signed plane distances ``s = n . (p - c)``:

* crosses forward when ``s0 < 0 <= s1``, backward when ``s0 >= 0 > s1``, otherwise not at all
  (verdict ``None``);
* at the crossing point ``x`` (linear interpolation), ``u = e . (x - c)``, ``v = d . (x - c)``;
  its distance to the bars is ``min(hw - |u|, hh - |v|)`` inside the opening, 0 on the bars and
  the distance to the outer rectangle outside it;
* verdict ``'frame'`` when that distance is < ``r`` (the sphere strikes the bars: a collision
  with ``'gate i'``, never a passage), else ``'pass'`` (forward) or ``'backward'`` when ``x``
  is inside the opening, else ``'beside'``. So a clean pass is a forward crossing inside the
  opening shrunk by ``r`` on every side.

Progress. Gates are flown in course order, ``laps`` times. A ``'pass'`` of the next expected
gate advances progress. A ``'pass'`` of a later gate of the current lap marks the gates
skipped in between as missed (``gate_missed``) and continues after the gate passed. When
only the last gate of a lap remains, a ``'pass'`` of the first gate marks that last gate
missed, ends the lap and counts as the first gate of the next lap (not on the final lap).
Any other crossing (an earlier gate, backward, beside) does not change progress. Gate
passages count only once the race has started.

Clock. The race starts at lift-off: the first update with ``on_ground`` False after an update
with it True, or the very first update if the vehicle starts airborne. Crossing times are
interpolated inside the step. Lap ``k`` ends when its last gate is passed or skipped;
``lap_time[k] = end[k] - end[k-1]`` with ``end[-1]`` = lift-off. The race is finished when
all laps are done and, on a course with a goal, the goal has been reached; ``race_time`` is
lift-off to that moment. ``completed`` means finished with no gate missed.

Collisions (sampled at every update). Against each world primitive (gate bars, obstacles,
random drones): ``distance(p) < r`` with the primitive's exact distance function from
:mod:`sitl.world`; a ``'frame'`` crossing is also a hit on that gate, so a fast vehicle cannot
tunnel through a bar between samples. Against the ground (``down = 0``): contact
``down > -r`` while sinking faster than ``max_ground_vertical_mps`` (1.0) or the
horizontal speed exceeds ``max_ground_horizontal_mps`` (2.0); resting, taxiing and gentle
landings are not collisions. An object (a label: ``'gate 3'``, ``'house 2'``, ``'drone 0'``,
``'ground'``) hit again is a new collision only when it was not hit for ``rearm_s`` (0.5 s).

Geofence. Inside means :meth:`missions.course.Fence.contains` with altitude ``-down``; the
floor ``min_alt_m`` applies once the vehicle has first been above it (so the climb-out from
the ground is not an exit). Judged only while airborne: ``fence_exit`` on leaving (once per
exit), ``fence_return`` on coming back.

Goal. ``goal_reached`` once, the first time after the start that
``|p - goal| <= goal.radius_m``.

Statistics (airborne updates only): ``distance_flown_m`` = sum of the step lengths,
``max_speed_mps``, ``mean_speed_mps`` = time average of ``|v|``; for a finished race also
``race_distance_m`` (flown from lift-off to the finish) and ``race_mean_speed_mps`` = that over
``race_time_s`` (the airborne figures include the flight after the finish).

Cost. ``update`` runs at the physics rate, so it is mostly scalar Python. Gates, static
primitives and the fence are examined only when the vehicle may have come near them: each
keeps a conservative clearance (every distance used is 1-Lipschitz in the position) from the
last full test with precomputed numpy arrays, and nothing is computed while the vehicle has
moved less than that. Static primitives found within ``_NEAR_M`` are then tested one by one
in scalar arithmetic until the clearance of the others runs out. The random drones move, so
they are tested exactly on every step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from missions.course import Course, Gate, point_in_polygon
from sitl.world import Box, Cylinder, Sphere, World

PASS, BACKWARD, BESIDE, FRAME = "pass", "backward", "beside", "frame"
GROUND = "ground"
_NEAR_M = 0.5  # static primitives this close (beyond the radius) are tested one by one

# Event kinds.
RACE_START = "race_start"
GATE_PASSED = "gate_passed"
GATE_MISSED = "gate_missed"
LAP_COMPLETED = "lap_completed"
FINISHED = "finished"
COLLISION = "collision"
FENCE_EXIT = "fence_exit"
FENCE_RETURN = "fence_return"
GOAL_REACHED = "goal_reached"


# --------------------------------------------------------------------------- records
@dataclass(frozen=True)
class RefereeEvent:
    """One thing the referee saw. Fields that do not apply to a kind are None.

    ``gate_index`` and ``lap`` are 0-based; ``what`` names what was hit.
    """
    kind: str
    time_s: float
    gate_index: int | None = None
    lap: int | None = None
    lap_time_s: float | None = None
    race_time_s: float | None = None
    speed_mps: float | None = None
    what: str | None = None
    position_ned_m: tuple[float, float, float] | None = None

    def to_json_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"event": self.kind, "time_s": self.time_s}
        for k in ("gate_index", "lap", "lap_time_s", "race_time_s", "speed_mps", "what"):
            v = getattr(self, k)
            if v is not None:
                out[k] = v
        if self.position_ned_m is not None:
            out["position_ned_m"] = list(self.position_ned_m)
        return out


@dataclass(frozen=True)
class RaceResult:
    """The race so far. ``gates_total`` = gates x laps; ``missed_gates`` lists (lap, gate);
    ``lap_times_s`` has one entry per finished lap; ``race_time_s`` is None until finished;
    the speed and distance statistics cover the airborne updates."""
    course_name: str
    completed: bool
    finished: bool
    gates_passed: int
    gates_total: int
    gates_missed: int
    missed_gates: tuple[tuple[int, int], ...]  # (lap, gate_index)
    collisions: int
    collision_list: tuple[RefereeEvent, ...]
    fence_exits: int
    lap_times_s: tuple[float, ...]
    race_time_s: float | None
    max_speed_mps: float
    mean_speed_mps: float
    distance_flown_m: float
    airborne_time_s: float
    goal_reached: bool
    race_distance_m: float | None = None
    race_mean_speed_mps: float | None = None

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "course": self.course_name, "completed": self.completed,
            "finished": self.finished, "gates_passed": self.gates_passed,
            "gates_total": self.gates_total, "gates_missed": self.gates_missed,
            "missed_gates": [{"lap": lap, "gate_index": g} for lap, g in self.missed_gates],
            "collisions": self.collisions,
            "collision_list": [e.to_json_dict() for e in self.collision_list],
            "fence_exits": self.fence_exits, "lap_times_s": list(self.lap_times_s),
            "race_time_s": self.race_time_s, "max_speed_mps": self.max_speed_mps,
            "mean_speed_mps": self.mean_speed_mps, "distance_flown_m": self.distance_flown_m,
            "airborne_time_s": self.airborne_time_s, "goal_reached": self.goal_reached,
            "race_distance_m": self.race_distance_m,
            "race_mean_speed_mps": self.race_mean_speed_mps,
        }


# --------------------------------------------------------------------------- gate geometry
# Per-gate scalars: (cn, ce, cd, nn, ne, hw, hh, t). The right axis is (-ne, nn, 0).
_GateParams = tuple[float, float, float, float, float, float, float, float]


def _gate_params(gate: Gate) -> _GateParams:
    yaw = math.radians(gate.yaw_deg)
    return (gate.north_m, gate.east_m, gate.down_m, math.cos(yaw), math.sin(yaw),
            gate.width_m / 2, gate.height_m / 2, gate.thickness_m)


def _cross(p0: tuple[float, float, float], p1: tuple[float, float, float], g: _GateParams,
           r: float) -> tuple[str | None, float]:
    """Verdict of segment p0 -> p1 against one gate, and the crossing fraction in [0, 1]."""
    cn, ce, cd, nn, ne, hw, hh, t = g
    s0 = nn * (p0[0] - cn) + ne * (p0[1] - ce)
    s1 = nn * (p1[0] - cn) + ne * (p1[1] - ce)
    if s0 < 0.0 <= s1:
        forward = True
    elif s1 < 0.0 <= s0:
        forward = False
    else:
        return None, 0.0
    f = s0 / (s0 - s1)
    xn = p0[0] + f * (p1[0] - p0[0]) - cn
    xe = p0[1] + f * (p1[1] - p0[1]) - ce
    xd = p0[2] + f * (p1[2] - p0[2]) - cd
    au = abs(-ne * xn + nn * xe)
    av = abs(xd)
    inside = au < hw and av < hh
    if inside:
        bar_dist = min(hw - au, hh - av)
    else:
        bar_dist = math.hypot(max(au - hw - t, 0.0), max(av - hh - t, 0.0))
    if bar_dist < r:
        return FRAME, f
    if inside:
        return (PASS if forward else BACKWARD), f
    return BESIDE, f


def segment_crosses_gate(p0_ned_m, p1_ned_m, gate: Gate, radius_m: float) -> str | None:
    """Verdict of one step ``p0 -> p1`` ((3,) NED metres each) for a sphere of ``radius_m``.

    Returns ``'pass'``, ``'backward'``, ``'beside'``, ``'frame'`` (the sphere strikes the bars
    where it crosses the plane), or None when the gate's plane is not crossed. See the
    module docstring for the exact definitions.
    """
    p0 = tuple(float(x) for x in p0_ned_m)
    p1 = tuple(float(x) for x in p1_ned_m)
    return _cross(p0, p1, _gate_params(gate), float(radius_m))[0]


# --------------------------------------------------------------------------- collisions
def sphere_hits(world: World, p_ned_m, radius_m: float) -> list[str]:
    """Labels of the world primitives (static and the drones at their current positions) that
    a sphere of ``radius_m`` at ``p_ned_m`` (3,) touches: ``distance < radius_m``. Sorted,
    each once. The ground is judged separately, see :func:`ground_impact`."""
    p = np.asarray(p_ned_m, dtype=float)
    return sorted({prim.label for prim in world.primitives() if prim.distance(p) < radius_m})


def ground_impact(p_ned_m, v_ned_mps, radius_m: float, max_vertical_mps: float = 1.0,
                  max_horizontal_mps: float = 2.0) -> bool:
    """True when the sphere touches the ground (``down > -radius_m``) too fast: sinking faster
    than ``max_vertical_mps`` or sliding faster than ``max_horizontal_mps``. Climbing away
    from the ground, however fast, is a take-off, not an impact."""
    if not float(p_ned_m[2]) > -radius_m:
        return False
    vn, ve, vd = (float(x) for x in v_ned_mps)
    return vd > max_vertical_mps or math.hypot(vn, ve) > max_horizontal_mps


class StaticGeometry:
    """The static primitives of a world compiled into arrays for one-shot distance queries.

    Boxes and spheres share one batch (a sphere is a box of zero size rounded by its radius):
    ``local = A @ p - o`` gives every primitive's local coordinates at once.
    """

    def __init__(self, world: World):
        boxes: list[Box | Sphere] = [*world.boxes, *world.spheres]
        cyls: list[Cylinder] = list(world.cylinders)
        self.labels: list[str] = []
        label_id: dict[str, int] = {}

        def lid(label: str) -> int:
            if label not in label_id:
                label_id[label] = len(self.labels)
                self.labels.append(label)
            return label_id[label]

        n = len(boxes)
        a = np.zeros((3 * n, 3))
        o = np.zeros(3 * n)
        half = np.zeros((n, 3))
        rounding = np.zeros(n)
        ids = []
        # Scalar parameters of each primitive for :meth:`distance_one`:
        # (True, cn, ce, cd, cos, sin, hx, hy, hz, rounding) for boxes and spheres,
        # (False, cn, ce, cd, radius, half height) for cylinders.
        self.scalar: list[tuple] = []
        for i, b in enumerate(boxes):
            if isinstance(b, Box):
                rt = b.rotation.T
                half[i] = b.half_extents_m
                cs, sn = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
            else:
                rt = np.eye(3)
                rounding[i] = b.radius_m
                cs, sn = 1.0, 0.0
            a[3 * i:3 * i + 3] = rt
            o[3 * i:3 * i + 3] = rt @ b.center_ned_m
            ids.append(lid(b.label))
            self.scalar.append((True, *b.center_ned_m.tolist(), cs, sn, *half[i].tolist(),
                                float(rounding[i])))
        self.scalar += [(False, *c.center_ned_m.tolist(), c.radius_m, c.half_height_m)
                        for c in cyls]
        self.n_batch = n
        self.a, self.o, self.half, self.rounding = a, o, half, rounding
        self.cyl_center = np.array([c.center_ned_m for c in cyls], dtype=float).reshape(-1, 3)
        self.cyl_radius = np.array([c.radius_m for c in cyls], dtype=float)
        self.cyl_half_height = np.array([c.half_height_m for c in cyls], dtype=float)
        ids.extend(lid(c.label) for c in cyls)
        self.label_ids = np.array(ids, dtype=int)
        self.count = len(ids)

    def distance_one(self, i: int, p: tuple[float, float, float]) -> float:
        """Distance from ``p`` to primitive ``i`` in scalar arithmetic (cheap for a few)."""
        prm = self.scalar[i]
        dn, de, dd = p[0] - prm[1], p[1] - prm[2], p[2] - prm[3]
        if prm[0]:
            _, _, _, _, cs, sn, hx, hy, hz, rounding = prm
            qx = max(abs(cs * dn + sn * de) - hx, 0.0)
            qy = max(abs(cs * de - sn * dn) - hy, 0.0)
            qz = max(abs(dd) - hz, 0.0)
            return max(math.sqrt(qx * qx + qy * qy + qz * qz) - rounding, 0.0)
        radial = max(math.hypot(dn, de) - prm[4], 0.0)
        return math.hypot(radial, max(abs(dd) - prm[5], 0.0))

    def distances(self, p: np.ndarray) -> np.ndarray:
        """(P,) distance from ``p`` (3,) to every static primitive, 0 inside, in the order of
        ``label_ids`` (boxes and spheres, then cylinders)."""
        parts = []
        if self.n_batch:
            q = np.abs((self.a @ p - self.o).reshape(-1, 3)) - self.half
            np.maximum(q, 0.0, out=q)
            d = np.sqrt(np.einsum("ij,ij->i", q, q)) - self.rounding
            parts.append(np.maximum(d, 0.0))
        if len(self.cyl_radius):
            dd = p - self.cyl_center
            radial = np.maximum(np.hypot(dd[:, 0], dd[:, 1]) - self.cyl_radius, 0.0)
            axial = np.maximum(np.abs(dd[:, 2]) - self.cyl_half_height, 0.0)
            parts.append(np.hypot(radial, axial))
        if not parts:
            return np.zeros(0)
        return parts[0] if len(parts) == 1 else np.concatenate(parts)


# --------------------------------------------------------------------------- the referee
@dataclass
class _Clearance:
    """A conservative bound: nothing of interest within ``margin_m`` of ``ref``."""
    ref: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    margin_m: float = -math.inf

    def moved(self, p: tuple[float, float, float]) -> float:
        return math.sqrt((p[0] - self.ref[0]) ** 2 + (p[1] - self.ref[1]) ** 2
                         + (p[2] - self.ref[2]) ** 2)


@dataclass
class _State:
    """Mutable bookkeeping of a race."""
    prev_time_us: int | None = None
    prev_p: tuple[float, float, float] = (0.0, 0.0, 0.0)
    prev_on_ground: bool = True
    start_us: int | None = None
    progress: int = 0  # gates done (passed or missed) in race order
    gates_passed: int = 0
    missed: list[tuple[int, int]] = field(default_factory=list)
    lap_end_us: list[float] = field(default_factory=list)
    laps_done_us: float | None = None
    goal_us: float | None = None
    finish_us: float | None = None
    finish_distance_m: float | None = None
    last_hit_us: dict[str, int] = field(default_factory=dict)
    collisions: list[RefereeEvent] = field(default_factory=list)
    fence_inside: bool = True
    fence_floor_armed: bool = False
    fence_exits: int = 0
    max_speed: float = 0.0
    speed_integral: float = 0.0
    airborne_us: int = 0
    distance_m: float = 0.0


class Referee:
    """Judges one race of ``course`` in ``world`` (the same world the physics and cameras use,
    stepped by the caller). Feed every physics step to :meth:`update`."""

    def __init__(self, course: Course, world: World, collision_radius_m: float, *,
                 max_ground_vertical_mps: float = 1.0, max_ground_horizontal_mps: float = 2.0,
                 rearm_s: float = 0.5):
        if collision_radius_m <= 0:
            raise ValueError("collision_radius_m must be > 0")
        self.course, self.world = course, world
        self.radius_m = float(collision_radius_m)
        self.max_ground_vertical_mps = float(max_ground_vertical_mps)
        self.max_ground_horizontal_mps = float(max_ground_horizontal_mps)
        self.rearm_us = int(round(rearm_s * 1e6))
        r = self.radius_m

        # Gates: scalar parameters for the crossing test, centres and reach for the bound.
        self.n_gates = len(course.gates)
        self.gates_total = self.n_gates * course.laps
        self._gates = [_gate_params(g) for g in course.gates]
        self._gate_center = np.array([g.center_ned_m for g in course.gates],
                                     dtype=float).reshape(-1, 3)
        # A crossing that matters lies within this distance of the gate centre.
        self._gate_reach = np.array([math.hypot(g.width_m / 2 + g.thickness_m,
                                                g.height_m / 2 + g.thickness_m) + r
                                     for g in course.gates], dtype=float)
        yaw = np.radians([g.yaw_deg for g in course.gates])
        self._gate_normal = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
        self._gate_offset = np.einsum("ij,ij->i", self._gate_normal, self._gate_center)
        self._gate_clear = _Clearance()

        self._static = StaticGeometry(world)
        # Static primitives within _NEAR_M of the last full test are tested one by one;
        # the clearance bounds all the others.
        self._static_clear = _Clearance()
        self._static_near: list[int] = []

        fence = course.fence
        self._fence_clear = _Clearance()
        if fence is not None:
            poly = np.array(fence.polygon_ne_m, dtype=float)
            self._edge_a = poly
            self._edge_ab = np.roll(poly, -1, axis=0) - poly
            self._edge_len2 = np.maximum(np.einsum("ij,ij->i", self._edge_ab, self._edge_ab),
                                         1e-18)
        g = course.goal
        self._goal = None if g is None else (g.north_m, g.east_m, g.down_m, g.radius_m)
        self._s = _State()
        self.events: list[RefereeEvent] = []  # everything emitted so far

    # ----------------------------------------------------------------------- queries
    @property
    def started(self) -> bool:
        return self._s.start_us is not None

    @property
    def start_us(self) -> int | None:
        """When the race clock started (lift-off), None before."""
        return self._s.start_us

    @property
    def progress(self) -> int:
        """Gates done (passed or missed) in race order, 0..gates_total."""
        return self._s.progress

    @property
    def next_gate_index(self) -> int | None:
        """The gate expected next, or None when all laps are done."""
        p = self._s.progress
        return None if p >= self.gates_total else p % self.n_gates

    @property
    def lap(self) -> int:
        """Current lap, 0-based (= laps when all are done)."""
        return self._s.progress // self.n_gates if self.n_gates else 0

    # ----------------------------------------------------------------------- update
    def update(self, time_us: int, position_ned_m: np.ndarray, velocity_ned_mps: np.ndarray,
               on_ground: bool) -> list[RefereeEvent]:
        """Judge one physics step ending at ``time_us`` with the vehicle at
        ``position_ned_m`` (3,) moving at ``velocity_ned_mps`` (3,). Returns its events."""
        p = tuple(position_ned_m.tolist()) if isinstance(position_ned_m, np.ndarray) \
            else tuple(float(x) for x in position_ned_m)
        v = tuple(velocity_ned_mps.tolist()) if isinstance(velocity_ned_mps, np.ndarray) \
            else tuple(float(x) for x in velocity_ned_mps)
        return self.judge(int(time_us), p, v, on_ground)

    def judge(self, time_us: int, p: tuple[float, float, float],
              v: tuple[float, float, float], on_ground: bool) -> list[RefereeEvent]:
        """:meth:`update` for a caller that already has ``time_us`` as an int and the position
        and velocity as tuples of three floats (the simulator's :class:`TrueState` does)."""
        st = self._s
        vn, ve, vd = v
        speed = math.sqrt(vn * vn + ve * ve + vd * vd)
        ev: list[RefereeEvent] = []
        first = st.prev_time_us is None
        if not first and time_us < st.prev_time_us:
            raise ValueError(f"time went backwards: {time_us} < {st.prev_time_us} us")
        p0 = p if first else st.prev_p
        step_m = 0.0 if first else math.sqrt((p[0] - p0[0]) ** 2 + (p[1] - p0[1]) ** 2
                                             + (p[2] - p0[2]) ** 2)

        # Lift-off starts the clock.
        if st.start_us is None and not on_ground and (first or st.prev_on_ground):
            st.start_us = time_us
            ev.append(RefereeEvent(RACE_START, time_us * 1e-6, position_ned_m=p))

        if not on_ground:
            if not first:
                dt = time_us - st.prev_time_us
                st.airborne_us += dt
                st.speed_integral += speed * dt
                st.distance_m += step_m
            if speed > st.max_speed:
                st.max_speed = speed

        if not first and self.n_gates:
            self._gates_step(p0, p, step_m, time_us, speed, ev)
        self._collisions_step(p, v, speed, time_us, ev)
        if self.course.fence is not None and not on_ground:
            self._fence_step(p, time_us, ev)
        if self._goal is not None and st.goal_us is None and st.start_us is not None:
            gn, ge, gd, gr = self._goal
            if (p[0] - gn) ** 2 + (p[1] - ge) ** 2 + (p[2] - gd) ** 2 <= gr * gr:
                st.goal_us = time_us
                ev.append(RefereeEvent(GOAL_REACHED, time_us * 1e-6, speed_mps=speed,
                                       position_ned_m=p))
                self._check_finish(time_us, ev)

        st.prev_time_us, st.prev_p, st.prev_on_ground = time_us, p, bool(on_ground)
        if ev:
            self.events.extend(ev)
        return ev

    # ----------------------------------------------------------------------- gates
    def _gates_step(self, p0, p, step_m, time_us, speed, ev) -> None:
        clear = self._gate_clear
        if clear.moved(p) + step_m < clear.margin_m:
            return
        # A crossing that matters needs both the gate's plane and the ball of its reach within
        # a step: bound each gate by the larger of the two distances.
        pa = np.array(p)
        dc = self._gate_center - pa
        d = np.maximum(np.sqrt(np.einsum("ij,ij->i", dc, dc)) - self._gate_reach,
                       np.abs(self._gate_normal @ pa - self._gate_offset))
        clear.ref, clear.margin_m = p, float(d.min())
        if clear.margin_m > step_m:
            return
        st = self._s
        crossings = []
        for j in np.flatnonzero(d <= step_m).tolist():
            verdict, f = _cross(p0, p, self._gates[j], self.radius_m)
            if verdict is not None:
                crossings.append((f, j, verdict))
        for f, j, verdict in sorted(crossings):  # in the order they happened
            if verdict == FRAME:
                self._hit(f"gate {j}", time_us, speed, p, ev)
            elif verdict == PASS and st.start_us is not None:
                t_us = max(st.prev_time_us + f * (time_us - st.prev_time_us), float(st.start_us))
                x = tuple(a + f * (b - a) for a, b in zip(p0, p))
                self._gate_passed(j, t_us, speed, x, ev)

    def _gate_passed(self, j: int, t_us: float, speed: float, p, ev) -> None:
        """Gate ``j`` passed at ``t_us`` at the crossing point ``p``."""
        st, n = self._s, self.n_gates
        if st.progress >= self.gates_total:
            return
        lap, expected = divmod(st.progress, n)
        if j >= expected:
            skipped = range(expected, j)
        elif j == 0 and expected == n - 1 and lap + 1 < self.course.laps:
            skipped = range(expected, n)  # the lap's last gate, then the next lap's first
        else:
            return  # an earlier gate of this lap: no progress
        for _ in skipped:
            g_lap, g = divmod(st.progress, n)
            st.missed.append((g_lap, g))
            ev.append(RefereeEvent(GATE_MISSED, t_us * 1e-6, gate_index=g, lap=g_lap))
            self._advance(t_us, ev)
        g_lap = st.progress // n
        st.gates_passed += 1
        ev.append(RefereeEvent(GATE_PASSED, t_us * 1e-6, gate_index=j, lap=g_lap,
                               speed_mps=speed, position_ned_m=p))
        self._advance(t_us, ev)

    def _advance(self, t_us: float, ev) -> None:
        """One more gate done; close the lap and the race when due."""
        st, n = self._s, self.n_gates
        st.progress += 1
        if st.progress % n:
            return
        lap = st.progress // n - 1
        prev_end = st.lap_end_us[-1] if st.lap_end_us else float(st.start_us)
        st.lap_end_us.append(t_us)
        ev.append(RefereeEvent(LAP_COMPLETED, t_us * 1e-6, lap=lap,
                               lap_time_s=(t_us - prev_end) * 1e-6))
        if st.progress >= self.gates_total:
            st.laps_done_us = t_us
            self._check_finish(t_us, ev)

    def _check_finish(self, t_us: float, ev) -> None:
        st = self._s
        if st.finish_us is not None or st.start_us is None:
            return
        laps_done = self.n_gates == 0 or st.laps_done_us is not None
        goal_done = self._goal is None or st.goal_us is not None
        if laps_done and goal_done:
            st.finish_us = t_us
            st.finish_distance_m = st.distance_m
            ev.append(RefereeEvent(FINISHED, t_us * 1e-6,
                                   race_time_s=(t_us - st.start_us) * 1e-6))

    # ----------------------------------------------------------------------- collisions
    def _collisions_step(self, p, v, speed, time_us, ev) -> None:
        r = self.radius_m
        sg = self._static
        if sg.count:
            clear = self._static_clear
            if not clear.moved(p) <= clear.margin_m:
                d = sg.distances(np.array(p))
                near = d < r + _NEAR_M
                self._static_near = np.flatnonzero(near).tolist()
                far = d[~near]
                clear.ref, clear.margin_m = p, (float(far.min()) - r if len(far) else math.inf)
                hit = np.flatnonzero(d < r).tolist()
            elif self._static_near:
                hit = [i for i in self._static_near if sg.distance_one(i, p) < r]
            else:
                hit = []
            if hit:
                for lid in sorted(set(sg.label_ids[hit].tolist())):
                    self._hit(sg.labels[lid], time_us, speed, p, ev)
        drones = self.world.drones
        count = drones.spec.count
        if count:
            reach2 = (r + drones.spec.radius_m) ** 2
            if count <= 24:  # a scalar loop beats numpy's call overhead for a few drones
                x, y, z = p
                for i, (dn, de, dd) in enumerate(drones.positions_ned_m.tolist()):
                    if (dn - x) ** 2 + (de - y) ** 2 + (dd - z) ** 2 < reach2:
                        self._hit(f"drone {i}", time_us, speed, p, ev)
            else:
                dp = drones.positions_ned_m - np.array(p)
                d2 = np.einsum("ij,ij->i", dp, dp)
                for i in np.flatnonzero(d2 < reach2).tolist():
                    self._hit(f"drone {i}", time_us, speed, p, ev)
        if p[2] > -r and (v[2] > self.max_ground_vertical_mps
                          or math.hypot(v[0], v[1]) > self.max_ground_horizontal_mps):
            self._hit(GROUND, time_us, speed, p, ev)

    def _hit(self, what: str, time_us: int, speed: float, p, ev) -> None:
        """``what`` is touched now; a collision unless it was already touched lately."""
        st = self._s
        last = st.last_hit_us.get(what)
        st.last_hit_us[what] = time_us
        if last is not None and time_us - last <= self.rearm_us:
            return
        e = RefereeEvent(COLLISION, time_us * 1e-6, what=what, speed_mps=speed,
                         position_ned_m=p)
        st.collisions.append(e)
        ev.append(e)

    # ----------------------------------------------------------------------- fence
    def _fence_step(self, p, time_us, ev) -> None:
        st, fence = self._s, self.course.fence
        alt = -p[2]
        if not st.fence_floor_armed and alt > fence.min_alt_m:
            st.fence_floor_armed = True
            self._fence_clear.margin_m = -math.inf  # the boundary changed
        clear = self._fence_clear
        if clear.moved(p) < clear.margin_m:
            return
        floor = fence.min_alt_m if st.fence_floor_armed else -math.inf
        inside = (floor <= alt <= fence.max_alt_m
                  and point_in_polygon(p[0], p[1], fence.polygon_ne_m))
        # Distance to the nearest boundary: the status cannot change before moving that far.
        q = np.array(p[:2]) - self._edge_a
        t = np.clip(np.einsum("ij,ij->i", q, self._edge_ab) / self._edge_len2, 0.0, 1.0)
        w = q - t[:, None] * self._edge_ab
        margin = float(np.sqrt(np.einsum("ij,ij->i", w, w).min()))
        margin = min(margin, abs(fence.max_alt_m - alt), abs(alt - floor))
        clear.ref, clear.margin_m = p, margin
        if inside != st.fence_inside:
            st.fence_inside = inside
            if inside:
                ev.append(RefereeEvent(FENCE_RETURN, time_us * 1e-6, position_ned_m=p))
            else:
                st.fence_exits += 1
                ev.append(RefereeEvent(FENCE_EXIT, time_us * 1e-6, position_ned_m=p))

    # ----------------------------------------------------------------------- result
    def result(self) -> RaceResult:
        st = self._s
        finished = st.finish_us is not None
        return RaceResult(
            course_name=self.course.name,
            completed=finished and not st.missed,
            finished=finished,
            gates_passed=st.gates_passed,
            gates_total=self.gates_total,
            gates_missed=len(st.missed),
            missed_gates=tuple(st.missed),
            collisions=len(st.collisions),
            collision_list=tuple(st.collisions),
            fence_exits=st.fence_exits,
            lap_times_s=tuple((b - a) * 1e-6 for a, b in zip(
                [float(st.start_us or 0)] + st.lap_end_us[:-1], st.lap_end_us)),
            race_time_s=None if not finished else (st.finish_us - st.start_us) * 1e-6,
            max_speed_mps=st.max_speed,
            mean_speed_mps=st.speed_integral / st.airborne_us if st.airborne_us else 0.0,
            distance_flown_m=st.distance_m,
            airborne_time_s=st.airborne_us * 1e-6,
            goal_reached=st.goal_us is not None,
            race_distance_m=st.finish_distance_m if finished else None,
            race_mean_speed_mps=(st.finish_distance_m / ((st.finish_us - st.start_us) * 1e-6)
                                 if finished and st.finish_us > st.start_us else None),
        )
