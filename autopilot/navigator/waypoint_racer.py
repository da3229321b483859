"""The baseline waypoint racer: flies a race mission through the mapped gate centres.

The path. Each section ends at a gate: section ``i`` is the leg flown to gate ``i``. It starts
where section ``i - 1`` handed over (its setpoint when gate ``i - 1`` was done: the gate centre
after a plane crossing, a point on the way there when the acceptance distance triggered; for
the first section flown, the vehicle when the racer takes over) along the tangent it had there,
and ends at the mapped centre of gate ``i`` along the gate normal. It is a cubic Hermite curve
with tangents ``RACE_TAN_GAIN`` times the chord long, so the vehicle crosses every gate along
its normal, centred on the mapped opening, and the path (and so the setpoint) is C1 from
section to section.
A gain of 1 gives near-circular arcs on a circular course (the Hermite tangent of a circular
arc of angle theta and chord D is 4 tan(theta / 4) R, 1.04 D at 45 degrees).

The setpoint. Position: the vehicle's projection onto the path. Velocity feed-forward: the
path tangent times the speed of a profile that stays under the section's ``vel_max``, keeps the
lateral acceleration ``v^2 kappa`` under its ``acc_max``, brakes at ``acc_max`` for what comes
(including the next section's entry speed) and ramps up at ``acc_max``. Acceleration
feed-forward: centripetal plus tangential. Yaw: the direction of travel a little ahead.
``max_speed_mps`` / ``max_accel_mps2`` carry the section's limits to the controller.

Gate advance, judged from the estimate and the map only (never ground truth): the current
gate is done when the vehicle crosses its mapped plane forward (``s = n . (p - c)`` goes from
negative to non-negative) within ``max(w, h) / 2 + PASS_WINDOW_M`` of the mapped centre, or
comes within the section's acceptance distance ``acc_dist`` of the centre. A vehicle that has
reached the end of the section beyond the plane without either (the map was far off) moves on
and lists the gate in ``items_missed``. After the last gate of the last lap the racer is
finished: it brakes along its direction of travel at the last section's ``acc_max`` (at least
``FINISH_BRAKE_MPS2``) and holds
where it stopped, facing the way it flew (the commander lands it).

Sections (the vel / acc / dist triple per gate that the genetic algorithm of seeds 000 and 001
tunes, Eq. 5) default to ``RACE_VEL_MAX``, ``RACE_ACC_MAX`` and ``RACE_ACC_RAD`` for every
gate, read live from the parameters, and can be replaced at any time with
:meth:`WaypointRacer.set_sections`.

Map noise. With the godrones map (centres off by ~1 m, yaw by ~10 deg) the racer flies the
mapped centre: gates whose true opening (less the collision radius) does not contain the mapped
centre's line are missed or struck; no setting of this racer fixes that (the vision racer
does). Long straight approaches (``RACE_TAN_GAIN``) keep the crossing near-perpendicular to the
true gate despite the yaw error.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from autopilot.messages import Setpoint, TrajectorySetpoint, VehicleEstimate
from autopilot.mission import RaceGate, RaceMission
from autopilot.navigator.base import (Navigator, NavigatorError, NavContext, NavProgress,
                                      WAYPOINT_RACER_ID)
from autopilot.navigator.gate_refiner import GateRefiner
from autopilot.navigator.paths import PathFollower, SampledPath, speed_profile
from autopilot.params import ParamStore, declare
from missions.frames import quat_to_euler

RACE_VEL_MAX = declare("RACE_VEL_MAX", 7.0, unit="m/s", min=0.5, max=40.0,
                       description="Maximum speed of each race section unless set per section "
                                   "(the GA's vel)")
RACE_ACC_MAX = declare("RACE_ACC_MAX", 4.0, unit="m/s^2", min=0.5, max=40.0,
                       description="Maximum acceleration of each race section unless set per "
                                   "section: lateral, braking and speed-up (the GA's acc)")
RACE_ACC_RAD = declare("RACE_ACC_RAD", 0.5, unit="m", min=0.0, max=40.0,
                       description="Acceptance distance of each race section unless set per "
                                   "section: a gate this close to its mapped centre is done "
                                   "(the GA's dist)")
# Per-section overrides, section i being the leg flown to gate i (what the genetic algorithm
# writes, so that a tuned racer is a parameter file: `mavrace param load`). 0 = the default.
MAX_SECTIONS = 32
RACE_SEC_VEL = tuple(declare(f"RACE_S{i:02d}_VEL", 0.0, unit="m/s", min=0.0, max=40.0,
                             description=f"Section {i} (to gate {i}) maximum speed; 0: "
                                         f"RACE_VEL_MAX") for i in range(MAX_SECTIONS))
RACE_SEC_ACC = tuple(declare(f"RACE_S{i:02d}_ACC", 0.0, unit="m/s^2", min=0.0, max=40.0,
                             description=f"Section {i} maximum acceleration; 0: RACE_ACC_MAX")
                     for i in range(MAX_SECTIONS))
RACE_SEC_RAD = tuple(declare(f"RACE_S{i:02d}_RAD", 0.0, unit="m", min=0.0, max=40.0,
                             description=f"Section {i} acceptance distance; 0: RACE_ACC_RAD")
                     for i in range(MAX_SECTIONS))
RACE_TAN_GAIN = declare("RACE_TAN_GAIN", 1.0, min=0.2, max=3.0,
                        description="Length of the path tangent at each gate, times the "
                                    "distance between the gates (longer: straighter through "
                                    "the gates, tighter between them)")

RACE_GATE_CAM = declare("RACE_GATE_CAM", 1, min=0, max=1, is_int=True,
                        description="1: correct the mapped gate centres with the RGB camera "
                                    "(classical gate detector) when one is wired; 0: fly the "
                                    "map as given")

RACE_CAM_HZ = declare("RACE_CAM_HZ", 6.25, unit="Hz", min=1.0, max=50.0,
                      description="Most camera frames per second read for the gate "
                                  "refinement (each one is drawn, searched for gates and "
                                  "located by PnP; the map's centres need no more than this)")

# The RGB stream is asked for only this long before each look (and at least one navigator tick
# before it): one 30 Hz frame period (33.3 ms, on the 4 ms output grid up to 36 ms) plus the
# output a request needs to take effect. The frame a look reads is then the one it read with
# the stream always on; the SITL draws about a quarter of the frames (108 of 427 on circle8).
CAM_LEAD_US = 50_000


def _look_period_us(params: ParamStore) -> float:
    """Least time between two looks: 1 / RACE_CAM_HZ, less 1 ms of slack (the navigator's
    ticks are whole cycles of the control loop)."""
    return 1e6 / float(params[RACE_CAM_HZ]) - 1000.0

RACE_FF_LEAD = declare("RACE_FF_LEAD", 0.2, unit="s", min=0.0, max=0.5,
                       description="The centripetal acceleration fed forward is the path's "
                                   "this far ahead, for the lag of the attitude and rate loops")
RACE_FF_GAIN = declare("RACE_FF_GAIN", 1.1, min=0.5, max=2.0,
                       description="Gain on the centripetal acceleration fed forward")

FINISH_BRAKE_MPS2 = 6.0  # after the last gate: brake at least this hard (stay in the fence)
REPLAN_M = 0.05  # the gate's refined centre moved this far: the section is re-planned
REPLAN_MIN_LEFT_M = 1.0  # ... unless the vehicle is this close to its end
PASS_WINDOW_M = 2.0  # a plane crossing this far beyond the mapped opening still counts
_PATH_SAMPLES = 160
_YAW_LOOKAHEAD_S = 0.3  # yaw faces the path this far ahead (at the commanded speed)
_MIN_SPEED_FOR_TANGENT_MPS = 1.0  # below this, the first section starts along the chord


@dataclass(frozen=True)
class SectionParams:
    """The limits of one race section (the leg that ends at a gate)."""
    vel_max_mps: float
    acc_max_mps2: float
    acc_dist_m: float  # acceptance distance to the mapped gate centre

    def __post_init__(self):
        for name in ("vel_max_mps", "acc_max_mps2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise NavigatorError(f"SectionParams.{name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.acc_dist_m) and self.acc_dist_m >= 0):
            raise NavigatorError(f"SectionParams.acc_dist_m must be finite and >= 0, "
                                 f"got {self.acc_dist_m!r}")

    @classmethod
    def from_params(cls, params: ParamStore, section: int | None = None) -> "SectionParams":
        """The racer-wide defaults, with section ``section``'s overrides (those set > 0)."""
        vel, acc, rad = (float(params[RACE_VEL_MAX]), float(params[RACE_ACC_MAX]),
                         float(params[RACE_ACC_RAD]))
        if section is not None and section < MAX_SECTIONS:
            vel = float(params[RACE_SEC_VEL[section]]) or vel
            acc = float(params[RACE_SEC_ACC[section]]) or acc
            rad = float(params[RACE_SEC_RAD[section]]) or rad
        return cls(vel, acc, rad)

    def to_params(self, section: int) -> dict[str, float]:
        """This section as the parameters that :meth:`from_params` reads back."""
        return {RACE_SEC_VEL[section]: self.vel_max_mps, RACE_SEC_ACC[section]:
                self.acc_max_mps2, RACE_SEC_RAD[section]: self.acc_dist_m}


def gate_section_path(start_ned_m: np.ndarray, start_dir: np.ndarray, gate: RaceGate,
                      tan_gain: float) -> SampledPath:
    """The Hermite section from ``start`` (leaving along unit ``start_dir``) to the centre of
    ``gate`` (arriving along its normal)."""
    p0 = np.asarray(start_ned_m, float)
    p1 = gate.position_ned_m
    d = max(float(np.linalg.norm(p1 - p0)), 0.05)
    return SampledPath.hermite(p0, tan_gain * d * start_dir, p1, tan_gain * d * gate.normal_ned,
                               _PATH_SAMPLES)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / float(np.linalg.norm(v))


class WaypointRacer(Navigator):
    """Gate-centre racer with per-section vel / acc / dist. See the module docstring."""
    name = "waypoint"
    nav_id = WAYPOINT_RACER_ID

    def __init__(self, sections: Sequence[SectionParams] | None = None):
        self._sections: tuple[SectionParams, ...] | None = None
        self._gate_paths: dict[int, SampledPath] = {}
        self._entry_speed: dict[tuple, float] = {}
        self._race_key: tuple | None = None
        self._race: RaceMission | None = None
        self._refiner: GateRefiner | None = None
        self._ff = (0.0, 1.0)
        self.set_sections(sections)
        self._clear()

    # ----------------------------------------------------------------- configuration
    def set_sections(self, sections: Sequence[SectionParams] | None) -> None:
        """Per-gate section limits (one per gate, in gate order), or None for the
        parameter defaults. Takes effect at the next update."""
        if sections is None:
            self._sections = None
            return
        secs = tuple(sections)
        if not secs or not all(isinstance(s, SectionParams) for s in secs):
            raise NavigatorError("sections must be a non-empty sequence of SectionParams")
        if self._race_key is not None and len(secs) != self._n:
            raise NavigatorError(f"{len(secs)} sections given for {self._n} gates")
        self._sections = secs

    def sections(self, n_gates: int, params: ParamStore) -> tuple[SectionParams, ...]:
        """The section limits in force for a race of ``n_gates`` gates."""
        if self._sections is not None:
            if len(self._sections) != n_gates:
                raise NavigatorError(f"{len(self._sections)} sections set for {n_gates} gates")
            return self._sections
        return tuple(SectionParams.from_params(params, i) for i in range(n_gates))

    # ----------------------------------------------------------------- Navigator
    def reset(self, now_us: int, est: VehicleEstimate,
              progress: NavProgress | None = None) -> None:
        self._clear()
        p = progress or NavProgress()
        self._gate, self._lap, self._finished = p.item_index, p.lap, p.finished
        self._reached, self._missed = list(p.items_reached), list(p.items_missed)
        self._last_us = int(now_us)
        self._yaw = quat_to_euler(est.quat_wxyz)[2]

    def progress(self) -> NavProgress:
        return NavProgress(item_index=self._gate, lap=self._lap, laps=self._laps,
                           items_per_lap=self._n, finished=self._finished,
                           items_reached=tuple(self._reached), items_missed=tuple(self._missed))

    def update(self, now_us: int, est: VehicleEstimate, ctx: NavContext) -> Setpoint:
        race = ctx.mission.race
        if race is None or not race.gates:
            raise NavigatorError("the waypoint racer needs a race mission with gates")
        self._bind(race, ctx.params)
        self._look(now_us, ctx, est)
        if not (0 <= self._gate < self._n and 0 <= self._lap < self._laps):
            raise NavigatorError(f"progress (gate {self._gate}, lap {self._lap}) is outside "
                                 f"a race of {self._n} gates x {self._laps} laps")
        dt_s = max(now_us - self._last_us, 0) * 1e-6 if self._last_us is not None else 0.0
        self._last_us = int(now_us)
        self._cam_on = self._look_soon(now_us, int(dt_s * 1e6), ctx.params)
        p = np.asarray(est.position_ned_m, float)
        v = np.asarray(est.velocity_ned_mps, float)
        secs = self.sections(self._n, ctx.params)
        if not self._finished:
            if self._follower is None:
                self._start_section_from_state(race, p, v, secs)
            self._check_gate(race, p, secs)
        if self._finished:
            return self._hold(p, v, dt_s, secs[-1])
        return self._track(race, p, dt_s, secs)

    # ----------------------------------------------------------------- internals
    def _clear(self) -> None:
        self._gate = self._lap = 0
        self._finished = False
        self._reached: list[int] = []
        self._missed: list[int] = []
        self._look_us: int | None = None  # when the refinement last read a frame
        self._cam_on = True  # the RGB stream wanted (a look may come before the next tick)
        self._follower: PathFollower | None = None
        self._plane_prev: float | None = None
        self._brake: PathFollower | None = None
        self._last_us: int | None = None
        self._yaw = 0.0
        self._limits: tuple | None = None
        if self._race_key is None:
            self._n, self._laps = 0, 1

    def _bind(self, race: RaceMission, params: ParamStore) -> None:
        """Cache the gate-to-gate paths of this race (rebuilt if the race or the tangent gain
        changes)."""
        self._ff = (float(params[RACE_FF_LEAD]), float(params[RACE_FF_GAIN]))
        if self._follower is not None:
            self._follower.ff_lead_s, self._follower.ff_gain = self._ff
        key = (len(race.gates), race.laps, float(params[RACE_TAN_GAIN]))
        if race is self._race and key == self._race_key:
            return
        self._race, self._race_key, self._n, self._laps = race, key, len(race.gates), race.laps
        self._refiner = GateRefiner(race.gates)
        self._gate_paths.clear()
        self._entry_speed.clear()
        self._tan_gain = key[2]

    def _gate_path(self, race: RaceMission, i: int) -> SampledPath:
        """The section from gate i - 1 (cyclically) to gate i: what the entry speed of
        section i is judged on."""
        path = self._gate_paths.get(i)
        if path is None:
            prev = race.gates[i - 1]
            path = gate_section_path(prev.position_ned_m, prev.normal_ned, race.gates[i],
                                     self._tan_gain)
            self._gate_paths[i] = path
        return path

    def _is_last(self) -> bool:
        return self._gate == self._n - 1 and self._lap == self._laps - 1

    def _next_entry_speed(self, race: RaceMission, secs) -> float:
        """Speed allowed at the start of the next section (its profile, braking to its own
        end at its vel_max): what the current section must brake to by the gate."""
        if self._is_last():
            return secs[self._gate].vel_max_mps  # the race ends at the gate: no braking
        j = (self._gate + 1) % self._n
        key = (j, secs[j])
        got = self._entry_speed.get(key)
        if got is None:
            sp = secs[j]
            got = float(speed_profile(self._gate_path(race, j), sp.vel_max_mps,
                                      sp.acc_max_mps2, sp.vel_max_mps)[0])
            self._entry_speed[key] = got
        return got

    def _start_section_from_state(self, race: RaceMission, p, v, secs) -> None:
        """The first section flown after a reset: from the vehicle, along its velocity."""
        gate = self._target(race, self._gate)
        vh = np.array([v[0], v[1], 0.0])
        if np.linalg.norm(vh) >= _MIN_SPEED_FOR_TANGENT_MPS:
            d0 = _unit(vh)
        else:
            chord = gate.position_ned_m - p
            d0 = _unit(chord) if np.linalg.norm(chord) > 1e-6 else gate.normal_ned
        path = gate_section_path(p, d0, gate, self._tan_gain)
        speed0 = max(float(v @ path.tangent(0.0)), 0.0)
        self._begin(race, path, secs, speed0)

    def _begin(self, race: RaceMission, path: SampledPath, secs, speed0: float) -> None:
        sec = secs[self._gate]
        v_end = self._next_entry_speed(race, secs)
        self._follower = PathFollower(path, sec.vel_max_mps, sec.acc_max_mps2, v_end, speed0,
                                      ff_lead_s=self._ff[0], ff_gain=self._ff[1])
        self._limits = (sec, v_end)
        self._plane_prev = None

    def _check_gate(self, race: RaceMission, p: np.ndarray, secs) -> None:
        gate = self._target(race, self._gate)
        rel = p - gate.position_ned_m
        s_now = float(gate.normal_ned @ rel)
        passed = False
        if self._plane_prev is not None and self._plane_prev < 0.0 <= s_now:
            in_plane = rel - s_now * gate.normal_ned  # close enough to the crossing point
            window = max(gate.width_m, gate.height_m) / 2 + PASS_WINDOW_M
            passed = float(np.linalg.norm(in_plane)) <= window
        reached = float(np.linalg.norm(rel)) <= secs[self._gate].acc_dist_m
        f = self._follower
        f.s_m = f.path.project(p, f.s_m)  # where the vehicle is along the section now
        overshot = s_now >= 0.0 and f.path.length_m - f.s_m < 0.05
        self._plane_prev = s_now
        if passed or reached:
            self._advance(race, secs, missed=False)
        elif overshot:
            self._advance(race, secs, missed=True)

    def _advance(self, race: RaceMission, secs, missed: bool) -> None:
        (self._missed if missed else self._reached).append(self._gate)
        speed = self._follower.speed_mps
        if self._is_last():
            self._finished = True
            return
        # The next section starts at the current setpoint along the current tangent, so the
        # setpoint does not step (at a plane crossing that is the gate centre: the end of
        # the section; within acc_dist it is on the way there).
        f = self._follower
        start, start_dir = f.path.point(f.s_m), f.path.tangent(f.s_m)
        self._gate += 1
        if self._gate == self._n:
            self._gate, self._lap = 0, self._lap + 1
        path = gate_section_path(start, start_dir, self._target(race, self._gate),
                                 self._tan_gain)
        self._begin(race, path, secs, speed)

    # ----------------------------------------------------------------- camera
    def camera_kinds(self, params: ParamStore) -> tuple[str, ...]:
        """The camera streams this navigator uses (the vehicle wires only those): RGB, from
        the tick ``CAM_LEAD_US`` before each look to the look."""
        return ("rgb",) if int(params[RACE_GATE_CAM]) and self._cam_on else ()

    def _look_soon(self, now_us: int, tick_us: int, params: ParamStore) -> bool:
        """Whether the next look may come within ``CAM_LEAD_US`` (or one tick) of now."""
        if self._finished:
            return False
        if self._look_us is None:
            return True
        return now_us + max(CAM_LEAD_US, tick_us) >= self._look_us + _look_period_us(params)

    def _target(self, race: RaceMission, i: int) -> RaceGate:
        """Gate ``i`` as flown: the map's, with its centre refined by the camera."""
        return self._refiner.gate(i) if self._refiner is not None else race.gates[i]

    def _look(self, now_us: int, ctx: NavContext, est: VehicleEstimate) -> None:
        """Refine the current and the next gate from the latest RGB frame, at most
        ``RACE_CAM_HZ`` times a second; re-plan the section from the current setpoint when
        the current gate moved."""
        frames, models = ctx.camera_frames, ctx.camera_models
        if (self._finished or not frames or not models or "rgb" not in frames
                or "rgb" not in models or not int(ctx.params[RACE_GATE_CAM])):
            return
        if self._look_us is not None and now_us - self._look_us < _look_period_us(ctx.params):
            return
        self._look_us = int(now_us)
        targets = (self._gate, (self._gate + 1) % self._n)
        changed = self._refiner.observe(frames["rgb"], models["rgb"], est.position_ned_m,
                                        est.quat_wxyz, targets)
        f = self._follower
        if self._gate not in changed or f is None:
            return
        gate = self._target(self._race, self._gate)
        end = f.path.point(f.path.length_m)
        if (float(np.linalg.norm(gate.position_ned_m - end)) < REPLAN_M
                or f.path.length_m - f.s_m < REPLAN_MIN_LEFT_M):
            return
        path = gate_section_path(f.path.point(f.s_m), f.path.tangent(f.s_m), gate,
                                 self._tan_gain)
        self._begin(self._race, path, self.sections(self._n, ctx.params), f.speed_mps)

    def _track(self, race: RaceMission, p: np.ndarray, dt_s: float, secs) -> Setpoint:
        sec = secs[self._gate]
        f = self._follower
        v_end = self._next_entry_speed(race, secs)
        if self._limits != (sec, v_end):  # section params changed at runtime
            f.set_limits(sec.vel_max_mps, sec.acc_max_mps2, v_end)
            self._limits = (sec, v_end)
        out = f.update(p, dt_s)
        ahead = f.path.tangent(out.s_m + out.speed_mps * _YAW_LOOKAHEAD_S)
        if math.hypot(ahead[0], ahead[1]) > 0.2:
            self._yaw = math.atan2(ahead[1], ahead[0])
        return Setpoint(trajectory=TrajectorySetpoint(
            position_ned_m=out.position_ned_m, velocity_ned_mps=out.velocity_ned_mps,
            acceleration_ned_mps2=out.acceleration_ned_mps2, yaw_rad=self._yaw,
            max_speed_mps=sec.vel_max_mps, max_accel_mps2=sec.acc_max_mps2))

    def _hold(self, p: np.ndarray, v: np.ndarray, dt_s: float, sec: SectionParams) -> Setpoint:
        """Brake along the direction of travel, then hold where stopped."""
        if self._brake is None:
            f = self._follower
            if f is not None:  # on from the last setpoint, along the path: no step
                start, direction, speed = f.path.point(f.s_m), f.path.tangent(f.s_m), f.speed_mps
            else:  # reset into a finished race
                speed = float(np.linalg.norm(v))
                start = p
                direction = _unit(v) if speed > 1e-3 else np.array([1.0, 0.0, 0.0])
            brake = max(sec.acc_max_mps2, FINISH_BRAKE_MPS2)
            dist = speed * speed / (2 * brake) + 0.01
            self._brake = PathFollower(SampledPath.line(start, start + dist * direction),
                                       max(speed, 0.1), brake, 0.0, speed)
        out = self._brake.update(p, dt_s)
        return Setpoint(trajectory=TrajectorySetpoint(
            position_ned_m=out.position_ned_m, velocity_ned_mps=out.velocity_ned_mps,
            acceleration_ned_mps2=out.acceleration_ned_mps2, yaw_rad=self._yaw,
            max_speed_mps=sec.vel_max_mps,
            max_accel_mps2=max(sec.acc_max_mps2, FINISH_BRAKE_MPS2)))
