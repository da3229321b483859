"""The AUTO-mode behaviours of PX4's navigator, each a small class producing
:class:`~autopilot.messages.TrajectorySetpoint` s.

Every task has ``start(now_us, est, ctx)`` (called by the first ``update`` if not before),
``update(now_us, est, ctx) -> TrajectorySetpoint`` and ``done``; the yaw setpoint turns at
no more than 60 deg/s toward what the task wants. Pure cores: time is
``now_us``, parameters come from ``ctx.params``, positions are in the estimator's NED frame,
altitudes are heights above ``ctx.home_ned_m``. Straight legs are flown with
:class:`~autopilot.navigator.paths.PathFollower` (position = the vehicle's projection on the
leg, velocity feed-forward along it, a trapezoidal speed that ramps up and brakes at the
task's acceleration), so no task steps its setpoint.

* :class:`Takeoff` climbs vertically from where it starts to ``MIS_TAKEOFF_ALT`` above home
  (or the race mission's ``takeoff_alt_m``) at ``MPC_TKO_SPEED``, sweeping its yaw by
  ``MIS_TKO_SWEEP`` and back on the way up (an estimator manoeuvre); done within
  ``NAV_ACC_RAD`` of that altitude once the sweep is over.
* :class:`Hold` (AUTO.LOITER) brakes at ``MPC_ACC_HOR`` and holds the position and yaw it had
  at entry; :meth:`Hold.reposition` (MAV_CMD_DO_REPOSITION) flies to a new point at the
  cruise speed and holds there.
* :class:`Land` descends at ``MPC_LAND_SPEED`` and below ``MPC_LAND_ALT3`` at
  ``MPC_LAND_CRWL``, holding its horizontal position and yaw.
* :class:`ReturnToLaunch` climbs to ``RTL_RETURN_ALT`` (if lower; never closer than 1 m to the
  fence ceiling) at ``MPC_Z_V_AUTO_UP``, flies home in a straight line at the cruise speed
  facing home (no obstacle avoidance), descends to ``RTL_DESCEND_ALT`` at ``MPC_Z_V_AUTO_DN``,
  waits ``RTL_LAND_DELAY`` (< 0: hovers there for good) and lands.
* :class:`MissionRunner` flies a plain waypoint mission at the cruise speed; each waypoint is
  reached within its acceptance radius; corners are taken at a speed that falls with the turn.
* :class:`CruiseSpeed` holds MAV_CMD_DO_CHANGE_SPEED's override of ``MPC_XY_CRUISE``; share one
  instance between the tasks of a flight.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import replace
from enum import Enum
from typing import ClassVar

import numpy as np

from autopilot.control.position import MPC_XY_CRUISE  # declared by its other reader
from autopilot.messages import TrajectorySetpoint, VehicleEstimate
from autopilot.mission import Waypoint
from autopilot.navigator.base import NavContext, NavigatorError, NavProgress
from autopilot.navigator.paths import (FollowOutput, PathFollower, SampledPath,
                                       fence_braking_mps2)
from autopilot.params import ParamStore, declare
from missions.course import Fence
from missions.frames import quat_to_euler, wrap_pi

MIS_TAKEOFF_ALT = declare("MIS_TAKEOFF_ALT", 2.5, unit="m", min=0.5, max=80.0,
                          description="Take-off altitude above home")
NAV_ACC_RAD = declare("NAV_ACC_RAD", 0.5, unit="m", min=0.05, max=200.0,
                      description="Acceptance radius of the AUTO tasks: take-off altitude, "
                                  "reposition and return targets")
MPC_TKO_SPEED = declare("MPC_TKO_SPEED", 1.5, unit="m/s", min=0.5, max=5.0,
                        description="Take-off climb rate")
MIS_TKO_SWEEP = declare(
    "MIS_TKO_SWEEP", 60.0, unit="deg", min=0.0, max=90.0,
    description="Yaw sweep of the take-off climb: the yaw turns this far right and back at "
                "the tasks' 60 deg/s while climbing (0: no sweep). The accelerometer and "
                "compass biases turn with the body while tilt and heading errors stay fixed "
                "in the world, so the estimator separates them before the flight starts "
                "(circle8 race attitude RMSE 1.60 -> 1.2 deg); the take-off ends when both "
                "the sweep and the climb are done (a 2.5 m climb outlasts the 2 s sweep)")
MPC_ACC_HOR = declare("MPC_ACC_HOR", 3.0, unit="m/s^2", min=0.5, max=15.0,
                      description="Acceleration and braking of the AUTO tasks' legs")
MPC_Z_V_AUTO_UP = declare("MPC_Z_V_AUTO_UP", 3.0, unit="m/s", min=0.5, max=8.0,
                          description="Climb rate in autonomous modes (RTL climb)")
MPC_Z_V_AUTO_DN = declare("MPC_Z_V_AUTO_DN", 1.5, unit="m/s", min=0.3, max=4.0,
                          description="Descent rate in autonomous modes (RTL descent)")
MPC_LAND_SPEED = declare("MPC_LAND_SPEED", 0.7, unit="m/s", min=0.2, max=3.0,
                         description="Landing descent rate")
MPC_LAND_CRWL = declare("MPC_LAND_CRWL", 0.3, unit="m/s", min=0.1, max=1.0,
                        description="Landing descent rate of the final phase, below "
                                    "MPC_LAND_ALT3")
MPC_LAND_ALT3 = declare("MPC_LAND_ALT3", 1.0, unit="m", min=0.0, max=10.0,
                        description="Height above home below which landing slows to "
                                    "MPC_LAND_CRWL")
RTL_RETURN_ALT = declare("RTL_RETURN_ALT", 10.0, unit="m", min=0.5, max=150.0,
                         description="Return altitude above home (RTL climbs to it if lower)")
RTL_DESCEND_ALT = declare("RTL_DESCEND_ALT", 3.0, unit="m", min=0.5, max=100.0,
                          description="Altitude above home RTL descends to before landing")
RTL_LAND_DELAY = declare("RTL_LAND_DELAY", 0.0, unit="s", min=-1.0, max=300.0,
                         description="Hover time above home before landing (-1: do not land)")

VERTICAL_ACC_MPS2 = 2.0  # acceleration of climbs and descents (take-off, RTL, landing)
LAND_LEAD_M = 0.3  # the landing setpoint is at most this far below the vehicle
LANDED_ALT_M = 0.15  # touched down: this close to home altitude ...
LANDED_VZ_MPS = 0.1  # ... this still vertically ...
LANDED_TIME_S = 0.5  # ... for this long
RTL_FENCE_MARGIN_M = 1.0  # RTL's return altitude stays this far below the fence ceiling
YAW_RATE_AUTO_RADPS = math.radians(60.0)  # the tasks turn their yaw setpoint this fast at most
_MOVING_MPS = 0.3  # faster than this at entry, Hold brakes before holding
_FACE_TRAVEL_M = 1.0  # legs shorter than this horizontally keep the yaw


def yaw_of(est: VehicleEstimate) -> float:
    return quat_to_euler(est.quat_wxyz)[2]


def _altitude_m(est: VehicleEstimate, ctx: NavContext) -> float:
    return float(ctx.home_ned_m[2] - est.position_ned_m[2])


def _setpoint(out: FollowOutput, yaw_rad: float | None, v_max: float,
              a_max: float) -> TrajectorySetpoint:
    return TrajectorySetpoint(position_ned_m=out.position_ned_m,
                              velocity_ned_mps=out.velocity_ned_mps,
                              acceleration_ned_mps2=out.acceleration_ned_mps2, yaw_rad=yaw_rad,
                              max_speed_mps=v_max, max_accel_mps2=a_max)


def _leg(start, end, v_max: float, a_max: float, v: np.ndarray,
         v_end: float = 0.0) -> PathFollower | None:
    """A straight leg from ``start`` to ``end`` starting at the vehicle's speed along it;
    None when the two coincide."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    if np.linalg.norm(end - start) < 1e-3:
        return None
    path = SampledPath.line(start, end)
    speed0 = max(float(np.asarray(v, float) @ path.tangent(0.0)), 0.0)
    return PathFollower(path, v_max, a_max, v_end, min(speed0, v_max))


def _stopping_leg(p: np.ndarray, v: np.ndarray, ctx: NavContext):
    """(stopping point, leg there or None, deceleration): braking along ``v`` at
    MPC_ACC_HOR, or harder where the fence is near ahead (a racer's finish speed)."""
    speed = float(np.linalg.norm(v))
    a = fence_braking_mps2(ctx.fence, p, v, float(ctx.params[MPC_ACC_HOR]))
    stop = p + v * (speed / (2 * a))
    return stop, _leg(p, stop, speed, a, v), a


def _hold_setpoint(p: np.ndarray, yaw_rad: float | None) -> TrajectorySetpoint:
    return TrajectorySetpoint(position_ned_m=np.array(p, float), velocity_ned_mps=np.zeros(3),
                              acceleration_ned_mps2=np.zeros(3), yaw_rad=yaw_rad)


def _travel_yaw(start: np.ndarray, end: np.ndarray, default: float | None) -> float | None:
    d = end - start
    return math.atan2(d[1], d[0]) if math.hypot(d[0], d[1]) >= _FACE_TRAVEL_M else default


class CruiseSpeed:
    """The horizontal cruise speed of the AUTO tasks: ``MPC_XY_CRUISE`` unless
    MAV_CMD_DO_CHANGE_SPEED set another (:meth:`change`)."""

    def __init__(self):
        self.override_mps: float | None = None

    def get(self, params: ParamStore) -> float:
        return self.override_mps if self.override_mps is not None else float(
            params[MPC_XY_CRUISE])

    def change(self, speed_mps: float | None) -> None:
        """DO_CHANGE_SPEED's speed (param2): > 0 sets it; -2 returns to the default;
        None, NaN, 0 and -1 leave it unchanged (MAVLink's "not set" values)."""
        if speed_mps is None or math.isnan(speed_mps) or speed_mps in (0.0, -1.0):
            return
        if speed_mps == -2.0:
            self.override_mps = None
            return
        if not (math.isfinite(speed_mps) and speed_mps > 0):
            raise NavigatorError(f"DO_CHANGE_SPEED: speed {speed_mps!r} m/s is not valid")
        self.override_mps = float(speed_mps)

    def __repr__(self) -> str:
        return f"CruiseSpeed(override_mps={self.override_mps})"


class Task(ABC):
    """One AUTO behaviour. ``update`` starts the task on its first call if ``start`` was not
    called."""
    name: ClassVar[str] = ""

    def __init__(self):
        self._started = False
        self._last_us: int | None = None
        self._yaw_out = 0.0

    def start(self, now_us: int, est: VehicleEstimate, ctx: NavContext) -> None:
        self._started = True
        self._last_us = int(now_us)
        self._yaw_out = yaw_of(est)
        self._start(now_us, est, ctx)

    def update(self, now_us: int, est: VehicleEstimate, ctx: NavContext) -> TrajectorySetpoint:
        if not self._started:
            self.start(now_us, est, ctx)
        dt_s = max(int(now_us) - self._last_us, 0) * 1e-6
        self._last_us = int(now_us)
        sp = self._update(now_us, dt_s, est, ctx)
        if sp.yaw_rad is None:
            return sp
        # Turn toward the task's yaw at no more than YAW_RATE_AUTO_RADPS.
        step = YAW_RATE_AUTO_RADPS * dt_s
        self._yaw_out = wrap_pi(self._yaw_out + min(max(wrap_pi(sp.yaw_rad - self._yaw_out),
                                                        -step), step))
        return replace(sp, yaw_rad=self._yaw_out)

    @property
    @abstractmethod
    def done(self) -> bool: ...

    @abstractmethod
    def _start(self, now_us: int, est: VehicleEstimate, ctx: NavContext) -> None: ...

    @abstractmethod
    def _update(self, now_us: int, dt_s: float, est: VehicleEstimate,
                ctx: NavContext) -> TrajectorySetpoint: ...


# --------------------------------------------------------------------------- take-off
class Takeoff(Task):
    name = "takeoff"

    def __init__(self, altitude_m: float | None = None):
        """``altitude_m`` above home; None: the race's ``takeoff_alt_m``, else
        MIS_TAKEOFF_ALT."""
        super().__init__()
        self.altitude_m = altitude_m
        self.target_ned_m: np.ndarray | None = None
        self._done = False

    @property
    def done(self) -> bool:
        return self._done

    def _start(self, now_us, est, ctx) -> None:
        alt = self.altitude_m
        race = ctx.mission.race
        if alt is None and race is not None and race.takeoff_alt_m is not None:
            alt = race.takeoff_alt_m
        if alt is None:
            alt = float(ctx.params[MIS_TAKEOFF_ALT])
        p = np.asarray(est.position_ned_m, float)
        self.target_ned_m = np.array([p[0], p[1], ctx.home_ned_m[2] - alt])
        self._yaw = yaw_of(est)
        v = float(ctx.params[MPC_TKO_SPEED])
        self._leg = _leg(p, self.target_ned_m, v, VERTICAL_ACC_MPS2, est.velocity_ned_mps)
        self._done = False
        # yaw sweep: out to +sweep (the turn-rate limit of Task.update shapes it), then back
        self._sweep_rad = math.radians(float(ctx.params[MIS_TKO_SWEEP]))
        self._sweep_out = self._sweep_rad > 0.0

    def _sweep_yaw(self) -> tuple[float, bool]:
        """The yaw the sweep asks for now, and whether the sweep is over (the setpoint back
        at the start yaw; the vehicle follows it within about 0.3 s)."""
        if self._sweep_rad <= 0.0:
            return self._yaw, True
        turned = wrap_pi(self._yaw_out - self._yaw)  # the rate-limited yaw flown so far
        if self._sweep_out and turned >= self._sweep_rad - 1e-6:
            self._sweep_out = False
        if self._sweep_out:
            return wrap_pi(self._yaw + self._sweep_rad), False
        return self._yaw, abs(turned) < 1e-6

    def _update(self, now_us, dt_s, est, ctx) -> TrajectorySetpoint:
        z_err = abs(float(est.position_ned_m[2] - self.target_ned_m[2]))
        yaw, swept = self._sweep_yaw()
        self._done = self._done or (z_err <= float(ctx.params[NAV_ACC_RAD]) and swept)
        if self._leg is None:
            return _hold_setpoint(self.target_ned_m, yaw)
        out = self._leg.update(np.asarray(est.position_ned_m, float), dt_s)
        return _setpoint(out, yaw, float(ctx.params[MPC_TKO_SPEED]), VERTICAL_ACC_MPS2)


# --------------------------------------------------------------------------- hold
class Hold(Task):
    """AUTO.LOITER: brake, then hold the entry position and yaw; DO_REPOSITION moves it."""
    name = "hold"

    def __init__(self, cruise: CruiseSpeed | None = None):
        super().__init__()
        self.cruise = cruise or CruiseSpeed()
        self.target_ned_m: np.ndarray | None = None
        self.yaw_rad: float | None = None
        self._pending: tuple[np.ndarray, float | None] | None = None
        self._arrived = False

    @property
    def done(self) -> bool:
        """A hold never ends; see :attr:`arrived` for a reposition."""
        return False

    @property
    def arrived(self) -> bool:
        """Within NAV_ACC_RAD of the hold (or reposition) point."""
        return self._arrived

    def reposition(self, target_ned_m, yaw_rad: float | None = None,
                   fence: Fence | None = None) -> None:
        """MAV_CMD_DO_REPOSITION: fly to ``target`` (NED; altitude ``-down``) and hold there
        with ``yaw_rad`` (None: face the way there, then keep it). Refused (NavigatorError)
        outside ``fence``."""
        t = np.asarray(target_ned_m, float)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise NavigatorError(f"reposition target must be a finite NED point, got {t!r}")
        if fence is not None and not fence.contains(t[0], t[1], -t[2]):
            raise NavigatorError(f"reposition target {t.round(2).tolist()} is outside the fence")
        self._pending = (t, yaw_rad)

    def _start(self, now_us, est, ctx) -> None:
        p = np.asarray(est.position_ned_m, float)
        v = np.asarray(est.velocity_ned_mps, float)
        self.yaw_rad = yaw_of(est)
        self.target_ned_m = p.copy()
        self._leg = None
        self._a = float(ctx.params[MPC_ACC_HOR])
        speed = float(np.linalg.norm(v))
        if speed > _MOVING_MPS:  # brake along the velocity to the stopping point
            self.target_ned_m, self._leg, self._a = _stopping_leg(p, v, ctx)
        self._v_max = max(speed, 0.1)

    def _update(self, now_us, dt_s, est, ctx) -> TrajectorySetpoint:
        p = np.asarray(est.position_ned_m, float)
        if self._pending is not None:
            target, yaw = self._pending
            self._pending = None
            self._v_max = self.cruise.get(ctx.params)
            self._a = float(ctx.params[MPC_ACC_HOR])
            self.yaw_rad = yaw if yaw is not None else _travel_yaw(p, target, self.yaw_rad)
            self.target_ned_m = target
            self._leg = _leg(p, target, self._v_max, self._a, est.velocity_ned_mps)
        self._arrived = float(np.linalg.norm(p - self.target_ned_m)) <= float(
            ctx.params[NAV_ACC_RAD])
        if self._leg is None:
            return _hold_setpoint(self.target_ned_m, self.yaw_rad)
        out = self._leg.update(p, dt_s)
        return _setpoint(out, self.yaw_rad, self._v_max, self._a)


# --------------------------------------------------------------------------- land
class Land(Task):
    """Descend where the task started; slow final phase; ``done`` once touched down.
    Entered while moving (a race's finish), it first brakes along the horizontal velocity to
    its stopping point, as Hold does (inside the fence), and descends there."""
    name = "land"

    def __init__(self):
        super().__init__()
        self._done = False

    @property
    def done(self) -> bool:
        """Touched down as far as the estimate tells (the commander's land detector decides
        the disarm)."""
        return self._done

    def _start(self, now_us, est, ctx) -> None:
        p = np.asarray(est.position_ned_m, float)
        self._xy = p[:2].copy()
        self._z_sp = float(p[2])
        self._speed = max(float(est.velocity_ned_mps[2]), 0.0)
        self._yaw = yaw_of(est)
        self._still_s = 0.0
        self._done = False
        self._brake = None
        v = np.asarray(est.velocity_ned_mps, float) * [1.0, 1.0, 0.0]
        speed = float(np.linalg.norm(v))
        if speed > _MOVING_MPS:
            stop, leg, a = _stopping_leg(p, v, ctx)
            if leg is not None:
                self._brake = (leg, speed, a)
                self._xy = stop[:2].copy()

    def descent_rate(self, altitude_m: float, params: ParamStore) -> float:
        """The target descent rate at a height above home (m/s, positive down)."""
        if altitude_m > float(params[MPC_LAND_ALT3]):
            return float(params[MPC_LAND_SPEED])
        return float(params[MPC_LAND_CRWL])

    def _update(self, now_us, dt_s, est, ctx) -> TrajectorySetpoint:
        z = float(est.position_ned_m[2])
        if self._brake is not None:
            leg, v_max, a = self._brake
            out = leg.update(np.asarray(est.position_ned_m, float), dt_s)
            vn, ve = float(est.velocity_ned_mps[0]), float(est.velocity_ned_mps[1])
            # until the vehicle itself has stopped (it follows the profile with a lag; the
            # descent below accelerates at VERTICAL_ACC_MPS2 only)
            if out.remaining_m > 0.05 or math.hypot(vn, ve) > _MOVING_MPS:
                return _setpoint(out, self._yaw, v_max, a)
            self._brake = None  # stopped: descend from here
            self._z_sp = z
        alt = _altitude_m(est, ctx)
        target = self.descent_rate(alt, ctx.params)
        step = VERTICAL_ACC_MPS2 * dt_s
        self._speed = min(max(target, self._speed - step), self._speed + step)
        self._z_sp = min(self._z_sp + self._speed * dt_s, z + LAND_LEAD_M)
        still = alt <= LANDED_ALT_M and abs(float(est.velocity_ned_mps[2])) <= LANDED_VZ_MPS
        self._still_s = self._still_s + dt_s if still else 0.0
        self._done = self._done or self._still_s >= LANDED_TIME_S
        return TrajectorySetpoint(
            position_ned_m=np.array([self._xy[0], self._xy[1], self._z_sp]),
            velocity_ned_mps=np.array([0.0, 0.0, self._speed]),
            acceleration_ned_mps2=np.zeros(3), yaw_rad=self._yaw,
            max_speed_mps=float(ctx.params[MPC_LAND_SPEED]), max_accel_mps2=VERTICAL_ACC_MPS2)


# --------------------------------------------------------------------------- RTL
class RtlPhase(Enum):
    CLIMB = "climb"
    RETURN = "return"
    DESCEND = "descend"
    LOITER = "loiter"
    LAND = "land"
    DONE = "done"


class ReturnToLaunch(Task):
    """AUTO.RTL: climb, return, descend, (wait,) land. ``phase`` tells where it is."""
    name = "rtl"

    def __init__(self, cruise: CruiseSpeed | None = None):
        super().__init__()
        self.cruise = cruise or CruiseSpeed()
        self.phase = RtlPhase.CLIMB
        self.phases_seen: list[RtlPhase] = []
        self._land = Land()
        self._leg: PathFollower | None = None
        self._target: np.ndarray | None = None
        self._vmax = self._acc = 0.1

    @property
    def done(self) -> bool:
        return self.phase is RtlPhase.DONE

    def _start(self, now_us, est, ctx) -> None:
        self._yaw = yaw_of(est)
        self._land = Land()
        self._enter(RtlPhase.CLIMB, now_us, est, ctx)

    def _enter(self, phase: RtlPhase, now_us, est, ctx) -> None:
        """Begin ``phase``; phases with nothing to do pass straight to the next one."""
        p = np.asarray(est.position_ned_m, float)
        v = np.asarray(est.velocity_ned_mps, float)
        home = np.asarray(ctx.home_ned_m, float)
        prm = ctx.params
        self.phase = phase
        self.phases_seen.append(phase)
        prev_leg, prev_target = self._leg, self._target
        self._leg, self._target = None, p.copy()
        self._acc = VERTICAL_ACC_MPS2
        if phase is RtlPhase.CLIMB:
            ret_alt = float(prm[RTL_RETURN_ALT])
            if ctx.fence is not None:  # stay under the fence ceiling
                ret_alt = min(ret_alt, ctx.fence.max_alt_m - RTL_FENCE_MARGIN_M)
            z_ret = home[2] - ret_alt
            self._z_return = min(z_ret, float(p[2]))  # never descend to the return altitude
            if p[2] - z_ret <= float(prm[NAV_ACC_RAD]):
                return self._enter(RtlPhase.RETURN, now_us, est, ctx)
            self._target = np.array([p[0], p[1], self._z_return])
            self._vmax = float(prm[MPC_Z_V_AUTO_UP])
        elif phase is RtlPhase.RETURN:
            self._target = np.array([home[0], home[1], self._z_return])
            if np.linalg.norm((self._target - p)[:2]) <= float(prm[NAV_ACC_RAD]):
                return self._enter(RtlPhase.DESCEND, now_us, est, ctx)
            self._vmax, self._acc = self.cruise.get(prm), float(prm[MPC_ACC_HOR])
            self._yaw = _travel_yaw(p, self._target, self._yaw)
        elif phase is RtlPhase.DESCEND:
            z_desc = home[2] - float(prm[RTL_DESCEND_ALT])
            self._target = np.array([home[0], home[1], max(z_desc, float(p[2]))])
            if z_desc - p[2] <= float(prm[NAV_ACC_RAD]):
                return self._enter(RtlPhase.LOITER, now_us, est, ctx)
            self._vmax = float(prm[MPC_Z_V_AUTO_DN])
        elif phase is RtlPhase.LOITER:
            # Keep following the last leg to its end (it brakes there): no setpoint step.
            if prev_leg is not None:
                self._leg, self._target = prev_leg, prev_target
            self._loiter_until_us = now_us + float(prm[RTL_LAND_DELAY]) * 1e6
            self._forever = float(prm[RTL_LAND_DELAY]) < 0
            if not self._forever and now_us >= self._loiter_until_us:
                return self._enter(RtlPhase.LAND, now_us, est, ctx)
        elif phase is RtlPhase.LAND:
            self._land = Land()
            self._land.start(now_us, est, ctx)
            return
        if phase in (RtlPhase.CLIMB, RtlPhase.RETURN, RtlPhase.DESCEND):
            # From where the vehicle is (not the last target), so the setpoint does not step.
            self._leg = _leg(p, self._target, self._vmax, self._acc, v)

    def _update(self, now_us, dt_s, est, ctx) -> TrajectorySetpoint:
        p = np.asarray(est.position_ned_m, float)
        acc_rad = float(ctx.params[NAV_ACC_RAD])
        leg_done = self._leg is None or (
            np.linalg.norm(p - self._target) <= acc_rad and self._leg.speed_mps < 0.2)
        nxt = {RtlPhase.CLIMB: RtlPhase.RETURN, RtlPhase.RETURN: RtlPhase.DESCEND,
               RtlPhase.DESCEND: RtlPhase.LOITER}
        if self.phase in nxt and leg_done:
            self._enter(nxt[self.phase], now_us, est, ctx)
        elif (self.phase is RtlPhase.LOITER and not self._forever
              and now_us >= self._loiter_until_us):
            self._enter(RtlPhase.LAND, now_us, est, ctx)
        if self.phase in (RtlPhase.LAND, RtlPhase.DONE):
            sp = self._land.update(now_us, est, ctx)
            if self._land.done and self.phase is RtlPhase.LAND:
                self.phase = RtlPhase.DONE
                self.phases_seen.append(RtlPhase.DONE)
            return sp
        if self._leg is None:
            return _hold_setpoint(self._target, self._yaw)
        return _setpoint(self._leg.update(p, dt_s), self._yaw, self._vmax, self._acc)


# --------------------------------------------------------------------------- mission
class MissionRunner(Task):
    """AUTO.MISSION for plain waypoints: legs at the cruise speed; reached within each
    waypoint's acceptance radius; holds at the last one when finished."""
    name = "mission"

    def __init__(self, cruise: CruiseSpeed | None = None, progress: NavProgress | None = None):
        super().__init__()
        self.cruise = cruise or CruiseSpeed()
        self._progress0 = progress
        self._finished = False

    @property
    def done(self) -> bool:
        return self._finished

    def progress(self) -> NavProgress:
        return NavProgress(item_index=self._index, lap=0, laps=1,
                           items_per_lap=len(self._items), finished=self._finished,
                           items_reached=tuple(self._reached))

    def _start(self, now_us, est, ctx) -> None:
        self._items: tuple[Waypoint, ...] = tuple(ctx.mission.waypoints)
        if not self._items:
            raise NavigatorError("the mission has no waypoints")
        p0 = self._progress0
        self._index = p0.item_index if p0 else 0
        self._reached = list(p0.items_reached) if p0 else []
        self._finished = bool(p0 and p0.finished)
        if not 0 <= self._index < len(self._items):
            raise NavigatorError(f"mission item {self._index} is outside 0..{len(self._items) - 1}")
        self._yaw = yaw_of(est)
        self._begin_leg(np.asarray(est.position_ned_m, float), est.velocity_ned_mps, ctx)

    def _corner_speed(self, k: int, cruise: float) -> float:
        """Speed to cross waypoint k at: falls from cruise (straight on) to 0 (turning back)."""
        if k + 1 >= len(self._items):
            return 0.0
        a = self._items[k].position_ned_m - (self._items[k - 1].position_ned_m if k > 0
                                             else self._leg_start)
        b = self._items[k + 1].position_ned_m - self._items[k].position_ned_m
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na < 1e-6 or nb < 1e-6:
            return 0.0
        cos_turn = float(a @ b) / (na * nb)
        return cruise * max(cos_turn, 0.0)

    def _begin_leg(self, start: np.ndarray, v, ctx) -> None:
        self._leg_start = np.asarray(start, float)
        wp = self._items[self._index]
        self._cruise = self.cruise.get(ctx.params)
        self._acc = float(ctx.params[MPC_ACC_HOR])
        self._v_end = self._corner_speed(self._index, self._cruise)
        self._leg = _leg(start, wp.position_ned_m, self._cruise, self._acc, v, self._v_end)
        self._yaw = wp.yaw_rad if wp.yaw_rad is not None else _travel_yaw(
            self._leg_start, wp.position_ned_m, self._yaw)

    def _update(self, now_us, dt_s, est, ctx) -> TrajectorySetpoint:
        p = np.asarray(est.position_ned_m, float)
        wp = self._items[self._index]
        if not self._finished and np.linalg.norm(p - wp.position_ned_m) <= wp.acceptance_radius_m:
            self._reached.append(self._index)
            if self._index + 1 < len(self._items):
                self._index += 1
                # The next leg starts where the setpoint is now, so the setpoint does not step.
                start = (self._leg.path.point(self._leg.s_m) if self._leg is not None
                         else wp.position_ned_m)
                self._begin_leg(start, est.velocity_ned_mps, ctx)
            else:
                self._finished = True
        cruise = self.cruise.get(ctx.params)
        if self._leg is not None and cruise != self._cruise:  # DO_CHANGE_SPEED in flight
            self._cruise = cruise
            self._v_end = self._corner_speed(self._index, cruise)
            self._leg.set_limits(cruise, self._acc, self._v_end)
        if self._leg is None:
            return _hold_setpoint(self._items[self._index].position_ned_m, self._yaw)
        return _setpoint(self._leg.update(p, dt_s), self._yaw, self._cruise, self._acc)
