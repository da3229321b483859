"""The simulator core: physics, world, referee, sensors and cameras, with no sockets.

:class:`Simulation` is what both the TCP server (:mod:`sitl.server`) and the in-process runner
step. One call to :meth:`Simulation.advance` applies the motor commands, runs
``physics_hz / imu_hz`` physics steps (the world and the referee move with each one) and returns
the sensor samples and referee events due at the new time. Deterministic for a given seed.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from missions.course import Course
from sitl.airframe import Airframe
from sitl.physics import Multirotor, TrueState
from sitl.referee import Referee
from sitl.sensors import SensorConfig, SensorSuite
from sitl.world import World

log = logging.getLogger("mavrace.sitl")


class SimConfigError(ValueError):
    """Inconsistent simulator rates or options."""


@dataclass(frozen=True)
class SimConfig:
    physics_hz: float = 500.0
    state_hz: float = 50.0  # HIL_STATE_QUATERNION (ground truth, for comparing estimates)
    rgb_hz: float = 30.0
    depth_hz: float = 15.0
    seed: int = 0
    sensors: SensorConfig = field(default_factory=SensorConfig)

    def validate(self) -> None:
        if self.physics_hz < 400:
            raise SimConfigError(f"physics rate must be >= 400 Hz, got {self.physics_hz:g}")
        ratio = self.physics_hz / self.sensors.imu_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise SimConfigError(f"physics rate {self.physics_hz:g} Hz must be an integer "
                                 f"multiple of the IMU rate {self.sensors.imu_hz:g} Hz")
        if self.sensors.imu_hz < 250:
            raise SimConfigError(f"IMU rate must be >= 250 Hz, got {self.sensors.imu_hz:g}")


@dataclass
class StepOutput:
    """What became due at ``time_us``. Immutable by convention (not ``frozen``: that costs an
    ``object.__setattr__`` per field, once per IMU period)."""
    time_us: int
    state: TrueState
    sensors: dict  # name -> list of samples (imu, mag, baro, gps, battery)
    events: list  # referee events since the previous step
    send_state: bool  # HIL_STATE_QUATERNION due
    rgb_due: bool
    depth_due: bool


def periodic_due(now_us: int, next_us: list, i: int, period_us: int) -> bool:
    """Whether output ``i`` (state, rgb, depth) is due at ``now_us``; advances ``next_us[i]``.
    The rule every output time of the lockstep goes through, from time 0 on; a camera reader
    that applies it to each HIL_SENSOR knows which frames belong to it
    (:mod:`autopilot.camlink`)."""
    if now_us < next_us[i]:
        return False
    next_us[i] += period_us
    if next_us[i] <= now_us:
        next_us[i] = now_us + period_us
    return True


class Simulation:
    def __init__(self, course: Course, airframe: Airframe, config: SimConfig | None = None):
        cfg = config or SimConfig()
        cfg.validate()
        self.course, self.airframe, self.config = course, airframe, cfg
        self.rng = np.random.default_rng(cfg.seed)
        o = course.origin
        self.vehicle = Multirotor(airframe, o.lat_deg, o.lon_deg, o.alt_m, course.start,
                                  cfg.physics_hz, course.wind, seed=int(self.rng.integers(2**31)))
        self.world = World(course, seed=cfg.seed)
        self.referee = Referee(course, self.world, airframe.collision_radius_m)
        self.sensors = SensorSuite(cfg.sensors, np.random.default_rng(self.rng.integers(2**31)),
                                   o.alt_m, airframe.battery.cells, airframe.battery.capacity_mah,
                                   airframe.battery.internal_resistance_ohm)
        self.steps_per_imu = int(round(cfg.physics_hz / cfg.sensors.imu_hz))
        self.dt_s = 1.0 / cfg.physics_hz
        self._imu_dt_s = self.steps_per_imu * self.dt_s  # what the world advances per call
        # Periods and next due times (us) of HIL_STATE_QUATERNION, the RGB and depth cameras.
        self._periods = [int(round(1e6 / hz)) for hz in (cfg.state_hz, cfg.rgb_hz, cfg.depth_hz)]
        self._next = [0, 0, 0]
        self.state = self.vehicle.state()
        self.clamped_commands = 0
        self._rgb = self._depth = None
        self.referee.update(self.state.time_us, self.state.position_ned_m,
                            self.state.velocity_ned_mps, self.state.on_ground)

    @property
    def time_us(self) -> int:
        return self.vehicle.time_us

    def sanitize_motors(self, motor_cmd) -> list[float]:
        """Clamp to [0, 1]; NaN and Inf become 0. Counts every value that had to change."""
        n = self.vehicle.n_motors
        if len(motor_cmd) >= n:
            cmd = list(motor_cmd[:n])
            for c in cmd:
                if not 0.0 <= c <= 1.0:  # NaN fails the comparison too
                    break
            else:
                return cmd  # the common case
        out = []
        for i in range(n):
            c = float(motor_cmd[i]) if i < len(motor_cmd) else 0.0
            if not math.isfinite(c):
                self.clamped_commands += 1
                c = 0.0
            elif c < 0.0 or c > 1.0:
                self.clamped_commands += 1
                c = min(max(c, 0.0), 1.0)
            out.append(c)
        return out

    def first_output(self) -> StepOutput:
        """The output at time zero, before any command (what the link sends first)."""
        return self._output([])

    def advance(self, motor_cmd) -> StepOutput:
        """Apply ``motor_cmd`` (per motor, [0, 1]) and advance one IMU period."""
        out = self.advance_unjudged(motor_cmd)
        self.judge(out)
        return out

    def advance_unjudged(self, motor_cmd) -> StepOutput:
        """:meth:`advance` without the referee: the physics, the world and the sensors, with
        ``events`` left empty until :meth:`judge`. The SITL server sends the HIL_SENSOR in
        between, so the flyer works on it while the referee judges; the referee reads the
        state and never acts on the physics, so the flight is the same."""
        vehicle = self.vehicle
        vehicle.set_motors(self.sanitize_motors(motor_cmd))
        vehicle.step_each(self.steps_per_imu)
        v = vehicle.read()  # read once: the divergence test and the state share it
        if vehicle.diverged(v):
            log.warning("physics diverged at t=%.3f s (a wreck tumbling on the ground); the "
                        "vehicle is put back at rest where it lies", self.time_us / 1e6)
            vehicle.reset_on_ground()
            v = vehicle.read()
        self.world.step(self._imu_dt_s)
        self.state = vehicle.state_from(v)
        return self._output([])

    def judge(self, out: StepOutput) -> list:
        """The referee's events at ``out``'s time (from :meth:`advance_unjudged`, once),
        also appended to ``out.events``."""
        # The referee judges at the IMU rate on the swept segment since its last update: at
        # 20 m/s that is 8 cm, far less than a collision sphere's diameter.
        st = out.state
        events = self.referee.judge(st.time_us, st._position_ned_m, st._velocity_ned_mps,
                                    st.on_ground)
        out.events.extend(events)
        return events

    def _output(self, events: list) -> StepOutput:
        now = self.vehicle.time_us
        nxt, periods = self._next, self._periods
        due = [False, False, False]  # state, rgb, depth
        for i in (0, 1, 2):
            due[i] = periodic_due(now, nxt, i, periods[i])
        return StepOutput(now, self.state, self.sensors.sample(self.state), events, *due)

    # -------------------------------------------------------------- cameras
    def render(self, kind: str):
        """Render the forward ``rgb`` or ``depth`` camera at the current state."""
        from sitl import camera  # imported lazily: headless tests of physics skip OpenCV
        img = self._renderer(kind).render(self.state.position_ned_m, self.state.quat_wxyz)
        return camera.CameraFrame(self.time_us, kind, img.shape[1], img.shape[0], img)

    def render_later(self, kind: str):
        """The frame :meth:`render` would give now, rendered only when its ``data`` is first
        read (the in-process runner: a navigator running slower than the camera skips
        frames, and those are never drawn). Same pixels: the pose and the moving drones are
        kept as they are now."""
        from sitl.camera import DeferredFrame
        st = self.state
        drones = self.world.drones.positions_ned_m.copy()
        renderer = self._renderer(kind)
        m = renderer.model
        return DeferredFrame(self.time_us, kind, m.width_px, m.height_px,
                             lambda: renderer.render(st.position_ned_m, st.quat_wxyz, drones))

    def _renderer(self, kind: str):
        from sitl import camera
        if kind == "rgb":
            if self._rgb is None:
                self._rgb = camera.RgbRenderer(self.world, self._camera_model("rgb"))
            return self._rgb
        if self._depth is None:
            self._depth = camera.DepthRenderer(self.world, self._camera_model("depth"))
        return self._depth

    def camera_model(self, kind: str):
        """The ``rgb`` or ``depth`` camera's :class:`sitl.camera.CameraModel` (the airframe's
        mount)."""
        return self._camera_model(kind)

    def _camera_model(self, kind: str):
        from sitl import camera
        af = self.airframe
        if kind == "rgb":
            return camera.CameraModel(320, 240, 90.0, af.camera_position_frd_m,
                                      af.camera_pitch_deg)
        return camera.CameraModel(256, 144, 90.0, af.camera_position_frd_m, af.camera_pitch_deg,
                                  max_range_m=20.0)

