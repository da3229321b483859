"""The in-process runner: the simulator and the autopilot stepped in one process, no sockets.

It exists for tests, evaluation and the genetic algorithm. The simulator's sensor messages
are the SITL server's (:meth:`sitl.link.HilEncoder.messages`), and they reach the autopilot's
decoder, as the autopilot's HIL_ACTUATOR_CONTROLS reach the simulator, with exactly the
values a peer reads off the wire (:func:`sitl.protocol.roundtrip`: float32 rounding and
integer widths) but without framing them into bytes and parsing them back; ``wire=True``
does that too. Either way, for the same seed this path and the socket path (``mavrace-sitl``
+ ``mavrace-autopilot``) produce the same trajectory bit for bit. Only the transport differs.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from autopilot.control.airframes import airframe_params
from autopilot.mission import Mission, race_mission_from_course
from autopilot.params import ParamStore
from autopilot.simlink import HilDecoder, SensorCycle
from autopilot.vehicle import Autopilot
from missions.course import Course
from sitl.airframe import Airframe
from sitl.link import MAV_MODE_FLAG_SAFETY_ARMED, HilEncoder
from sitl.protocol import HIL_ACTUATOR_CONTROLS, FrameParser, roundtrip
from sitl.sim import SimConfig, Simulation, StepOutput


@dataclass
class RunRecord:
    """What a run leaves behind: the referee's events and result, and a trajectory sample."""
    events: list = field(default_factory=list)
    truth: list = field(default_factory=list)  # (time_s, north, east, down, speed)


class InProcessRunner:
    def __init__(self, course: Course, airframe: Airframe, sim_config: SimConfig | None = None,
                 params: ParamStore | None = None, mission: Mission | None = None,
                 log_dir=None, record_every: int = 25, wire: bool = False):
        self.sim = Simulation(course, airframe, sim_config or SimConfig())
        self.encoder = HilEncoder(course.origin)
        self.decoder = HilDecoder()
        self.server_parser = FrameParser([HIL_ACTUATOR_CONTROLS])
        self.wire = wire  # frame every message into MAVLink bytes and parse it back
        if params is None:
            params = ParamStore(airframe_params(airframe.name))
        self.params = params
        self.autopilot = Autopilot(self.params, log_dir=log_dir)
        self.autopilot.set_origin(course.origin.lat_deg, course.origin.lon_deg,
                                  course.origin.alt_m)
        self.autopilot.set_mission(mission or race_mission_from_course(course))
        self.record = RunRecord()
        self._record_every = record_every
        self._n = 0
        self.out: StepOutput = self.sim.first_output()

    @property
    def time_s(self) -> float:
        return self.sim.time_us / 1e6

    def step(self) -> SensorCycle | None:
        """One lockstep exchange: sensors to the autopilot, its motors to the simulator.
        Camera frames that are due are taken first (the frames of the HIL_SENSOR of the
        same time, as the socket path hands them out), but only the streams the navigator
        looks at, and each is drawn only if the navigator reads it before the next one
        replaces it."""
        out = self.out
        if out.rgb_due or out.depth_due:
            for kind in self.autopilot.camera_kinds():
                if (out.rgb_due if kind == "rgb" else out.depth_due):
                    self.autopilot.camera_frames[kind] = self.sim.render_later(kind)
                    if kind not in self.autopilot.camera_models:
                        self.autopilot.camera_models[kind] = self.sim.camera_model(kind)
        if self.wire:
            cycles = self.decoder.feed(self.encoder.encode(out))
        else:
            cycles = self.decoder.feed_messages(
                [(spec, roundtrip(spec, v)) for spec, v in self.encoder.messages(out)])
        motors = [0.0, 0.0, 0.0, 0.0]
        cycle = None
        for cycle in cycles:
            act = self.autopilot.step(cycle)
            if self.wire:
                wire = self.decoder.actuator_bytes(cycle.time_us, act.motors, act.armed)
                got = [v for _spec, _s, _c, v in self.server_parser.feed(wire)]
            else:
                got = [roundtrip(HIL_ACTUATOR_CONTROLS, self.decoder.actuator_values(
                    cycle.time_us, act.motors, act.armed))]
            for v in got:
                motors = list(v[2:6]) if v[18] & MAV_MODE_FLAG_SAFETY_ARMED else [0.0] * 4
        self.out = self.sim.advance(motors)
        for ev in self.out.events:
            self.record.events.append(ev.to_json_dict())
        self._n += 1
        if self._n % self._record_every == 0:
            st = self.out.state
            v = st.velocity_ned_mps
            self.record.truth.append((st.time_us / 1e6, *map(float, st.position_ned_m),
                                      float((v @ v) ** 0.5)))
        return cycle

    def run_until(self, predicate, timeout_s: float) -> bool:
        """Step until ``predicate()`` is true or ``timeout_s`` of sim time has passed."""
        end = self.sim.time_us + int(timeout_s * 1e6)
        while self.sim.time_us < end:
            self.step()
            if predicate():
                return True
        return False

    def close(self) -> None:
        self.autopilot.close()


@dataclass(frozen=True)
class RaceOutcome:
    """One race flown in process: the referee's result and how the sequence ended."""
    course: str
    airframe: str
    seed: int
    result: dict  # the referee's RaceResult.to_json_dict()
    sequence: str  # RaceSequencer summary
    sequence_ok: bool
    sim_time_s: float
    wall_time_s: float
    trajectory: list  # (time_s, north, east, down, speed) at 10 Hz


def fly_race(course: Course, airframe: Airframe, seed: int = 0, params: ParamStore | None = None,
             sim_config: SimConfig | None = None, max_sim_s: float = 300.0,
             log_dir=None, runner_hook=None) -> RaceOutcome:
    """Arm, take off, race and land one course in process, as a ground station would.
    ``runner_hook(runner)`` is called after every step; a true return ends the flight there
    (the genetic algorithm stops a race once it cannot beat the best time)."""
    import time

    from autopilot.racing import RaceSequencer
    cfg = sim_config or SimConfig(seed=seed)
    r = InProcessRunner(course, airframe, cfg, params=params, log_dir=log_dir)
    seq = RaceSequencer(r.autopilot)
    t0 = time.perf_counter()
    try:
        while not seq.done and r.time_s < max_sim_s:
            r.step()
            seq.update(r.sim.time_us)
            if runner_hook is not None and runner_hook(r):
                break
    finally:
        r.close()
    wall = time.perf_counter() - t0
    return RaceOutcome(course.name, airframe.name, cfg.seed,
                       r.sim.referee.result().to_json_dict(), seq.summary(),
                       seq.phase.name == "DONE", r.time_s, wall, r.record.truth)
