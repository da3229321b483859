"""The autopilot: estimator -> commander -> navigator -> control cascade, wired for one vehicle.

:class:`Autopilot` is the thin module beside the pure cores (PX4's pattern): it owns them,
feeds each one's output to the next once per lockstep cycle and exposes the commands a ground
station sends (arm, modes, take-off, land, mission, offboard setpoints, parameters). It reads
no clock: time is the HIL_SENSOR stamp of each cycle, except the ground-station link age,
which the MAVLink endpoint measures in wall-clock seconds and passes in (a fast simulation must
not make a link look lost).

Rates per cycle (250 Hz by default): estimator prediction and the whole control cascade every
cycle; commander and navigator every ``CTRL_POS_DIV`` cycles (25 Hz).
"""
from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from autopilot.commander import (Commander, CommanderInputs, CommanderStatus, FlightMode,
                                 LandDetector, Result, Severity)
from autopilot.commander.result import status_text
from autopilot.control.cascade import ControlCascade
from autopilot.estimator import Estimator
from autopilot.flightlog import LOG_RATE_HZ, FlightLog
from autopilot.messages import (ActuatorOutputs, AttitudeSetpoint, LandedState, Setpoint,
                                TrajectorySetpoint, VehicleEstimate)
from autopilot.mission import Mission
from autopilot.navigator import (Hold, Land, MissionRunner, NavContext, NavigatorSwitcher,
                                 NavProgress, ReturnToLaunch, Takeoff)
from autopilot.navigator.base import NAV_RACER
from autopilot.params import ParamStore, declare
from autopilot.simlink import SensorCycle
from missions.frames import geodetic_to_ned, quat_to_euler

log = logging.getLogger("mavrace.autopilot")

CTRL_POS_DIV = declare("CTRL_POS_DIV", 10, min=1, max=25, is_int=True,
                       description="mavrace: run commander and navigator every N sensor "
                                   "cycles (10 at 250 Hz = 25 Hz; PX4 runs its navigator at 20 Hz)")

TOUCHDOWN_ALT_M = 0.35  # landing: below this height above home and not sinking ...
TOUCHDOWN_S = 0.5  # ... for this long is a touchdown


class Autopilot:
    def __init__(self, params: ParamStore | None = None, log_dir: Path | None = None):
        self.params = params or ParamStore()
        self.estimator = Estimator(self.params)
        self.land_detector = LandDetector(self.params)
        self.commander = Commander(self.params)
        self.cascade = ControlCascade(self.params)
        self.racers = NavigatorSwitcher()
        self.mission = Mission()
        self.home_ned_m: np.ndarray | None = None
        self.status: CommanderStatus | None = None
        self.estimate: VehicleEstimate | None = None
        self.setpoint = Setpoint(trajectory=TrajectorySetpoint())
        self.offboard: Setpoint | None = None
        self.offboard_time_us: int | None = None
        self._offboard_times: list[int] = []
        self.gcs_link_age_s: float | None = None
        self._offboard_wall: tuple[float, float] | None = None
        self.battery = None
        self.last_truth = None
        self.camera_frames: dict = {}  # kind -> latest sitl.camera.CameraFrame
        self.camera_models: dict = {}  # kind -> sitl.camera.CameraModel of that stream
        self._task = None
        self._task_mode: FlightMode | None = None
        self._mission_start: NavProgress | None = None  # MISSION_SET_CURRENT before a start
        self._mode_entered_us = 0
        self._cycle = 0
        self._hover_ref = 0.5
        self._touchdown = False
        self._touchdown_since: int | None = None
        self._last_us: int | None = None
        self._next_log_us = 0
        self.flight_log = FlightLog(log_dir) if log_dir is not None else None
        self.messages: list = []  # StatusTexts for the ground station, drained by the endpoint

    # ------------------------------------------------------------------ configuration
    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """The local NED frame's origin (the course origin for a race)."""
        self.estimator.set_origin(lat_deg, lon_deg, alt_m)

    def set_mission(self, mission: Mission) -> None:
        self.mission = mission
        self._mission_start = None
        if self._task_mode is FlightMode.AUTO_MISSION:
            self._task = None  # restart the mission task with the new items

    def set_mission_item(self, index: int) -> Result:
        """MISSION_SET_CURRENT: fly mission item ``index`` (a gate of the race, a waypoint of
        a plain mission) next. In AUTO.MISSION the vehicle turns to it at once, keeping the
        lap and the items reached so far; otherwise the next mission start begins there (at
        lap 0). Never changes the mode."""
        m = self.mission
        n = len(m.race.gates) if m.race is not None else len(m.waypoints)
        if not 0 <= int(index) < n:
            return Result(False, f"Mission item {index} does not exist ({n} items)")
        index = int(index)
        flying = self._task_mode is FlightMode.AUTO_MISSION and self._task is not None
        if m.race is not None:
            p = self.racers.progress() if flying and self._task is self.racers else None
            start = NavProgress(item_index=index) if p is None or p.finished else NavProgress(
                item_index=index, lap=p.lap, laps=p.laps, items_per_lap=p.items_per_lap,
                items_reached=p.items_reached, items_missed=p.items_missed)
            if flying and self.racers.active is not None:
                # the racer flying goes on from there (the switcher keeps it, and with it the
                # camera streams it asked for)
                self.racers.active.reset(self._now(), self.estimate, start)
            else:
                self.racers.reset(self._now(), self.estimate, start)
        else:
            old = self._task if flying and isinstance(self._task, MissionRunner) else None
            reached = old.progress().items_reached if old is not None else ()
            start = NavProgress(item_index=index, items_reached=reached)
            if old is not None:
                self._task = MissionRunner(old.cruise, start)
        self._mission_start = None if flying else start
        return Result(True, f"next mission item {index}")

    # ------------------------------------------------------------------ commands
    def arm(self) -> Result:
        now = self._now()
        r = self.commander.arm(now, self._make_inputs(now))
        if r.ok:
            self._set_home()
        return r

    def disarm(self, force: bool = False) -> Result:
        return self.commander.disarm(self._now(), force)

    def kill(self) -> Result:
        return self.commander.kill(self._now())

    def terminate(self) -> Result:
        return self.commander.terminate(self._now())

    def set_mode(self, mode: FlightMode) -> Result:
        now = self._now()
        return self.commander.set_mode(now, mode, self._make_inputs(now))

    def takeoff(self) -> Result:
        now = self._now()
        return self.commander.takeoff(now, self._make_inputs(now))

    def land(self) -> Result:
        now = self._now()
        return self.commander.land(now, self._make_inputs(now))

    def rtl(self) -> Result:
        now = self._now()
        return self.commander.rtl(now, self._make_inputs(now))

    def reposition(self, target_ned_m, yaw_rad: float | None = None) -> Result:
        """MAV_CMD_DO_REPOSITION: AUTO.LOITER, flying to ``target_ned_m`` and holding there
        with ``yaw_rad`` (None: face the way there). Refused outside the fence, when not
        armed or when AUTO.LOITER cannot run."""
        from autopilot.navigator.base import NavigatorError
        if not self.commander.armed or self.estimate is None:
            return Result(False, "Reposition denied: not armed")
        r = self.set_mode(FlightMode.AUTO_LOITER)
        if not r.ok:
            return r
        if self._task_mode is not FlightMode.AUTO_LOITER or not isinstance(self._task, Hold):
            self._enter_mode(self._now(), self.estimate, FlightMode.AUTO_LOITER)
        try:
            self._task.reposition(target_ned_m, yaw_rad, fence=self.mission.fence)
        except NavigatorError as e:
            return Result(False, f"Reposition denied: {e}")
        return Result(True, "reposition")

    def set_offboard_setpoint(self, sp: Setpoint) -> None:
        now = self._now()
        self.offboard, self.offboard_time_us = sp, now
        self._offboard_times = [t for t in self._offboard_times if now - t < 1_000_000] + [now]

    def note_gcs_link_age(self, age_s: float | None) -> None:
        self.gcs_link_age_s = age_s

    def note_offboard_stream(self, age_s: float, rate_hz: float) -> None:
        """The offboard stream's age and rate as the MAVLink endpoint measures them on the
        wall clock. Without it (setpoints given in process) they are taken in sim time."""
        self._offboard_wall = (age_s, rate_hz)

    def _now(self) -> int:
        return self._last_us or 0

    # ------------------------------------------------------------------ the cycle
    def step(self, cycle: SensorCycle) -> ActuatorOutputs:
        now = cycle.time_us
        dt = 0.004 if self._last_us is None else max((now - self._last_us) * 1e-6, 1e-4)
        self._last_us = now
        est_core = self.estimator
        est_core.update_imu(cycle.imu)
        if cycle.mag is not None:
            est_core.update_mag(cycle.mag)
        if cycle.baro is not None:
            est_core.update_baro(cycle.baro)
        for g in cycle.gps:
            est_core.update_gps(g)
        if cycle.battery is not None:
            self.battery = cycle.battery
        if cycle.truth is not None:
            self.last_truth = cycle.truth
        est = self.estimate = est_core.estimate()

        div = int(self.params[CTRL_POS_DIV])
        if self._task is self.racers:  # a racer may ask to be run faster (the PPO racer)
            div = min(div, self.racers.outer_div() or div)
        if self._cycle % div == 0:
            self._outer_loop(now, est)
        self._cycle += 1
        armed = self.status is not None and self.status.armed
        ld = self.land_detector.last
        landed = ld.landed_state is LandedState.ON_GROUND or ld.ground_contact or self._touchdown
        sp = self.setpoint
        if armed and landed and self._ground_idle_wanted():
            sp = self._idle_setpoint(est)
        out = self.cascade.update(now, dt, est, sp, armed, landed)
        if self.flight_log is not None and now >= self._next_log_us:
            self._next_log_us = now + int(1e6 / self.params[LOG_RATE_HZ])
            self._log_row(now, est, out)
        return out

    def _outer_loop(self, now: int, est: VehicleEstimate) -> None:
        armed = self.commander.armed
        last = self.cascade.last
        # The land detector compares the thrust with the hover thrust learnt in free flight;
        # near the ground the estimator's value is not that any more, so it is latched.
        if (self.land_detector.last.landed_state is LandedState.IN_AIR and last.hover_thrust > 0
                and -float(est.position_ned_m[2]) - self._home_alt() > 1.0):
            self._hover_ref = last.hover_thrust
        self.land_detector.update(now, armed=armed, estimate=est,
                                  thrust_sp_norm=last.thrust_norm if armed else None,
                                  hover_thrust_norm=self._hover_ref,
                                  home_alt_m=self._home_alt())
        self._update_touchdown(now, est)
        inputs = self._make_inputs(now)
        self._last_inputs = inputs
        was_armed = self.status.armed if self.status is not None else False
        st = self.status = self.commander.update(now, inputs)
        if st.armed and not was_armed:
            self._set_home()
        for m in st.messages:
            self.messages.append(m)
            if self.flight_log is not None:
                self.flight_log.event(now / 1e6, "status", str(m))
            log.info("%s", m)
        if st.mode is not self._task_mode or self._task is None:
            self._enter_mode(now, est, st.mode)
        self.setpoint = self._navigate(now, est, st)
        for text in self.racers.pop_notices():  # e.g. a NAV_RACER that is not available
            m = status_text(now, Severity.WARNING, text)
            self.messages.append(m)
            if self.flight_log is not None:
                self.flight_log.event(now / 1e6, "status", str(m))

    def _ground_idle_wanted(self) -> bool:
        """On the ground with nothing asking to climb: idle, level, no position control (so
        the vehicle does not tip on its feet chasing a setpoint it cannot reach)."""
        if self._touchdown:
            return True
        return self._task_mode not in (FlightMode.AUTO_TAKEOFF, FlightMode.OFFBOARD,
                                       FlightMode.AUTO_MISSION) or not self.commander.armed

    @staticmethod
    def _idle_setpoint(est: VehicleEstimate) -> Setpoint:
        w, x, y, z = (float(v) for v in est.quat_wxyz)
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        level = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
        return Setpoint(attitude=AttitudeSetpoint(level, 0.0))

    def _update_touchdown(self, now: int, est: VehicleEstimate) -> None:
        """Touchdown while landing: low, not sinking, for TOUCHDOWN_S. Thrust then goes to
        idle so the land detector can confirm (the velocity loop alone would take seconds to
        wind the thrust down against the ground)."""
        landing = self._task_mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL) and \
            self.commander.armed
        if not landing:
            self._touchdown_since = None
            self._touchdown = False
            return
        if self._touchdown:
            return  # latched until the landing ends: cutting the thrust settles the feet
        low = -float(est.position_ned_m[2]) - self._home_alt() < TOUCHDOWN_ALT_M
        still = abs(float(est.velocity_ned_mps[2])) < 0.15
        if not (low and still):
            self._touchdown_since = None
            self._touchdown = False
            return
        if self._touchdown_since is None:
            self._touchdown_since = now
        self._touchdown = now - self._touchdown_since >= int(TOUCHDOWN_S * 1e6)

    def _make_inputs(self, now: int) -> CommanderInputs:
        done = False
        if self._task is not None and self._task_mode in (FlightMode.AUTO_TAKEOFF,
                                                          FlightMode.AUTO_MISSION):
            done = self._task_done()
        off_age = None if self.offboard_time_us is None else (now - self.offboard_time_us) / 1e6
        rate = len(self._offboard_times)
        if self._offboard_wall is not None:
            off_age, rate = self._offboard_wall
        sp = self.offboard
        needs_pos = sp is not None and sp.trajectory is not None
        return CommanderInputs(
            estimate=self.estimate, landed_state=self.land_detector.last.landed_state,
            home_ned_m=self.home_ned_m, fence=self.mission.fence, battery=self.battery,
            gcs_link_age_s=self.gcs_link_age_s, offboard_setpoint_age_s=off_age,
            offboard_setpoint_rate_hz=float(rate), offboard_needs_position=needs_pos,
            mission_available=not self.mission.empty, auto_task_complete=done)

    def _task_done(self) -> bool:
        if self._task is self.racers:
            return self.racers.progress().finished
        return bool(self._task.done)

    def _ctx(self) -> NavContext:
        home = self.home_ned_m if self.home_ned_m is not None else np.zeros(3)
        return NavContext(self.mission, home, self.params, self.camera_frames or None,
                          self.mission.fence, self.camera_models or None)

    def camera_kinds(self) -> tuple[str, ...]:
        """The camera streams the navigator flying now looks at (none outside a race)."""
        return self.racers.camera_kinds(self.params) if self._task is self.racers else ()

    def _enter_mode(self, now: int, est: VehicleEstimate, mode: FlightMode) -> None:
        if self.flight_log is not None and mode is not self._task_mode:
            self.flight_log.event(now / 1e6, "mode", mode.px4_name)
        self._task_mode = mode
        self._mode_entered_us = now
        if mode is FlightMode.AUTO_TAKEOFF:
            self._task = Takeoff()
        elif mode is FlightMode.AUTO_MISSION and self.mission.race is not None:
            self.racers.reset(now, est, self._mission_start)
            self._mission_start = None
            self._task = self.racers
        elif mode is FlightMode.AUTO_MISSION:
            self._task = MissionRunner(progress=self._mission_start)
            self._mission_start = None
        elif mode is FlightMode.AUTO_RTL:
            self._task = ReturnToLaunch()
        elif mode is FlightMode.AUTO_LAND:
            self._task = Land()
        elif mode is FlightMode.OFFBOARD:
            self._task = "offboard"
        else:  # AUTO.LOITER, POSCTL, AUTO.READY and the rest: hold where we are
            self._task = Hold()

    def _navigate(self, now: int, est: VehicleEstimate, st: CommanderStatus) -> Setpoint:
        if not st.armed:
            return Setpoint(trajectory=TrajectorySetpoint(
                position_ned_m=est.position_ned_m.copy()))
        if self._task == "offboard":
            return self.offboard or Setpoint(trajectory=TrajectorySetpoint(
                velocity_ned_mps=np.zeros(3)))
        if self._task is self.racers:
            return self.racers.update(now, est, self._ctx())
        return Setpoint(trajectory=self._task.update(now, est, self._ctx()))

    def _set_home(self) -> None:
        if self.estimate is not None:
            self.home_ned_m = self.estimate.position_ned_m.copy()

    def _home_alt(self) -> float:
        return -float(self.home_ned_m[2]) if self.home_ned_m is not None else 0.0

    # ------------------------------------------------------------------ log
    def _log_row(self, now: int, est: VehicleEstimate, out: ActuatorOutputs) -> None:
        r, p, y = quat_to_euler(est.quat_wxyz)
        last = self.cascade.last
        row = {"time_s": now / 1e6, "armed": int(out.armed),
               "mode": self.status.mode.px4_name if self.status else "",
               "landed": self.land_detector.last.landed_state.name,
               "navigator": self.racers.active.name if self.racers.active else "",
               "est_north_m": est.position_ned_m[0], "est_east_m": est.position_ned_m[1],
               "est_down_m": est.position_ned_m[2], "est_vn_mps": est.velocity_ned_mps[0],
               "est_ve_mps": est.velocity_ned_mps[1], "est_vd_mps": est.velocity_ned_mps[2],
               "est_roll_deg": math.degrees(r), "est_pitch_deg": math.degrees(p),
               "est_yaw_deg": math.degrees(y),
               "p_radps": est.rates_frd_radps[0], "q_radps": est.rates_frd_radps[1],
               "r_radps": est.rates_frd_radps[2], "thrust_norm": last.thrust_norm,
               "gps_test_ratio": est.health.gps_pos_test_ratio}
        for i, m in enumerate(out.motors[:4]):
            row[f"m{i + 1}"] = m
        sp = self.setpoint.trajectory
        if sp is not None and sp.position_ned_m is not None:
            row.update(sp_north_m=sp.position_ned_m[0], sp_east_m=sp.position_ned_m[1],
                       sp_down_m=sp.position_ned_m[2])
        if last.velocity_sp_ned_mps is not None:
            row.update(sp_vn_mps=last.velocity_sp_ned_mps[0], sp_ve_mps=last.velocity_sp_ned_mps[1],
                       sp_vd_mps=last.velocity_sp_ned_mps[2])
        sr, spp, sy = quat_to_euler(np.array(last.attitude_sp_wxyz))
        row.update(sp_roll_deg=math.degrees(sr), sp_pitch_deg=math.degrees(spp),
                   sp_yaw_deg=math.degrees(sy), sp_p_radps=last.rates_sp_frd_radps[0],
                   sp_q_radps=last.rates_sp_frd_radps[1], sp_r_radps=last.rates_sp_frd_radps[2])
        t = self.last_truth
        origin = self.estimator.origin
        if t is not None and origin is not None:
            pos = geodetic_to_ned(t.lat_deg, t.lon_deg, t.alt_amsl_m, *origin)
            tr, tp, ty = quat_to_euler(t.quat_wxyz)
            row.update(true_north_m=pos[0], true_east_m=pos[1], true_down_m=pos[2],
                       true_vn_mps=t.velocity_ned_mps[0], true_ve_mps=t.velocity_ned_mps[1],
                       true_vd_mps=t.velocity_ned_mps[2], true_roll_deg=math.degrees(tr),
                       true_pitch_deg=math.degrees(tp), true_yaw_deg=math.degrees(ty))
        prog = self.racers.progress() if self._task is self.racers else None
        if prog is not None:
            row.update(gate=prog.item_index, lap=prog.lap)
        self.flight_log.row(row)

    def close(self) -> None:
        if self.flight_log is not None:
            self.flight_log.close()
