"""``mavrace race``: fly one race through MAVLink and collect the referee's verdict.

The flow is what any ground station would do: connect, upload the fence and the race mission,
set ``NAV_RACER``, arm, take off, start the mission, watch it (telemetry + the referee's JSON
lines), land and wait for the disarm. If no SITL answers on the referee port, the race starts
its own ``mavrace-sitl`` + ``mavrace-autopilot`` pair (:mod:`gcs.stack`) and stops it
afterwards; that SITL then also sends its full result (with the speed statistics) and its
ground-truth log gives the trajectory. On a running stack the verdict is rebuilt from the
referee's events and the trajectory is the vehicle's estimate from telemetry.

The referee judges one race per SITL run (its progress is never reset), so a second race on
the same running SITL gets no gate events; that is reported, not hidden.
"""
from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import yaml

from gcs import mission as gm
from gcs import navigators
from gcs.link import CommandDenied, LinkError, LinkTimeout, Vehicle, listen_url, until
from gcs.progress import ProgressDisplay
from gcs.referee import RefereeListener, Verdict, referee_running, verdict_from_events
from gcs.runs import new_run_dir, write_run_info
from gcs.stack import Ports, Stack, StackConfig, StackError
from missions.course import Course, load_course

MSG_HEARTBEAT, MSG_EXTENDED_SYS_STATE, MSG_LOCAL_POSITION_NED = 0, 245, 32
FAST_RATE_HZ = 50.0  # mode changes are seen within 20 ms of wall time
FAST_STREAMS = (MSG_HEARTBEAT, MSG_EXTENDED_SYS_STATE, MSG_LOCAL_POSITION_NED)


class RaceError(LinkError):
    pass


@dataclass(frozen=True)
class RaceOptions:
    course: str
    nav: str | None = None  # None: whatever NAV_RACER the vehicle has
    laps: int | None = None
    seed: int = 0
    speed: float = 0.0
    airframe: str = "racer5"
    ports: Ports = field(default_factory=lambda: Ports.for_instance(0))
    connect_url: str | None = None
    log_root: Path = Path("runs")
    connect_timeout_s: float = 10.0
    ready_timeout_s: float = 60.0
    race_timeout_s: float = 300.0
    land_timeout_s: float = 60.0
    start_stack: bool | None = None  # None: only when no SITL answers
    free_ports_if_busy: bool = True  # an own stack moves to free ports if these are taken


@dataclass
class Sample:
    """One telemetry sample: sim time, estimated NED position and speed."""
    time_s: float
    north_m: float
    east_m: float
    down_m: float
    speed_mps: float


@dataclass
class RaceOutcome:
    course: Course
    navigator: str
    nav_id: int
    verdict: Verdict
    run_dir: Path | None
    own_stack: bool
    flight_ok: bool
    reason: str  # why the flight ended ("mission complete", a failsafe text, ...)
    wall_time_s: float
    samples: list[Sample]
    truth_csv: Path | None
    options: RaceOptions
    referee_note: str = ""
    events: list[dict] = field(default_factory=list)  # the referee's, as received


# --------------------------------------------------------------------------- course
def prepare_course(opts: RaceOptions, run_dir: Path | None) -> tuple[Course, str]:
    """(course, what to pass to mavrace-sitl). ``--laps`` writes a copy with those laps."""
    course = load_course(opts.course)  # CourseError names the file and field
    if opts.laps is None or opts.laps == course.laps:
        return course, opts.course
    if opts.laps < 1:
        raise RaceError(f"--laps must be at least 1, got {opts.laps}")
    if run_dir is None:
        raise RaceError(f"--laps {opts.laps}: the running SITL judges the course's own "
                        f"{course.laps} lap(s); stop it or race without --laps")
    from missions.course import resolve_course_path
    data = yaml.safe_load(resolve_course_path(opts.course).read_text(encoding="utf-8"))
    data["laps"] = int(opts.laps)
    copy = run_dir / "course.yaml"
    copy.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return load_course(copy), str(copy)


# --------------------------------------------------------------------------- the race
def run_race(opts: RaceOptions, display: ProgressDisplay) -> RaceOutcome:
    """Fly one race. Raises CourseError, LinkError (CommandDenied, VehicleUnreachable,
    LinkTimeout), StackError, RaceError; an own stack is stopped whatever happens."""
    wall0 = time.monotonic()
    base_course = load_course(opts.course)  # a bad file fails before anything starts
    nav_id = None
    if opts.nav is not None:
        nav_id, _ = navigators.resolve(opts.nav)
    ports = opts.ports
    own = opts.start_stack if opts.start_stack is not None else not referee_running(
        ports.referee)
    stack, run_dir, listener = None, None, None
    if own:
        if opts.free_ports_if_busy and ports.busy():
            ports = Ports.free()
            display.note(f"the instance ports are taken; using free ports (simulator "
                         f"tcp:{ports.sim}, MAVLink udp:{ports.api}/{ports.gcs})")
        opts = replace(opts, ports=ports, connect_url=None)
        run_dir = new_run_dir(opts.log_root, base_course.name)
        write_run_info(run_dir, {"command": "race", "course": base_course.name,
                                 "seed": opts.seed, "speed": opts.speed,
                                 "airframe": opts.airframe})
    course, sitl_course = prepare_course(opts, run_dir)
    gates_total = len(course.gates) * course.laps
    display.state.laps, display.state.gates_total = course.laps, gates_total
    try:
        if own:
            display.phase(f"starting mavrace-sitl ({course.name}, seed {opts.seed}, speed "
                          f"{'max' if opts.speed == 0 else f'{opts.speed:g}x'}) and "
                          f"mavrace-autopilot; logs in {run_dir}")
            stack = Stack(StackConfig(course=sitl_course, airframe=opts.airframe,
                                      speed=opts.speed, seed=opts.seed, ports=ports,
                                      log_dir=run_dir)).start()
        listener = RefereeListener(ports.referee, on_event=display.event)
        hello = listener.hello()
        if hello.get("course") != course.name:
            raise RaceError(f"the SITL at tcp:127.0.0.1:{ports.referee} simulates "
                            f"{hello.get('course')!r}, not {course.name!r}: stop it "
                            "(Ctrl-C on `mavrace up`) or race that course")
        if int(hello.get("gates_total", gates_total)) != gates_total:
            raise RaceError(f"the running SITL judges {hello.get('gates_total')} gate passages,"
                            f" this race has {gates_total}; race without --laps")
        url = opts.connect_url or listen_url((ports.api, ports.gcs))
        flight = asyncio.run(_fly(opts, url, course, nav_id, listener, display, stack))
    finally:
        display.close()
        if stack is not None:
            stack.stop()  # the SITL sends its result line as it stops
            if listener is not None:
                listener.wait_for("result", 10.0)
        if listener is not None:
            listener.close()
    events = listener.events()
    verdict = verdict_from_events(events, course.name, gates_total)
    note = ""
    if not any(e.get("event") in ("race_start", "gate_passed", "gate_missed") for e in events) \
            and not own:
        note = ("the referee reported no race events: this SITL already judged a race (it "
                "judges one per run); restart `mavrace up` for a fresh verdict")
    truth = run_dir / "sitl" / "truth.csv" if run_dir is not None else None
    out = RaceOutcome(course, flight["navigator"], flight["nav_id"], verdict, run_dir, own,
                      flight["ok"], flight["reason"], time.monotonic() - wall0,
                      flight["samples"], truth if truth is not None and truth.exists() else None,
                      opts, note, events)
    if run_dir is not None:
        write_run_info(run_dir, {"navigator": out.navigator, "completed": verdict.completed})
    return out


async def _fly(opts: RaceOptions, url: str, course: Course, nav_id: int | None,
               listener: RefereeListener, display: ProgressDisplay,
               stack: Stack | None) -> dict:
    async with Vehicle(url, opts.connect_timeout_s) as v:
        try:
            return await _fly_connected(v, opts, url, course, nav_id, listener, display, stack)
        finally:  # the rates are per link: leave it as we found it
            try:
                await asyncio.wait_for(_default_rates(v), 2.0)
            except (asyncio.TimeoutError, LinkError):  # the link is gone: nothing to undo
                pass


async def fast_streams(v: Vehicle) -> None:
    """FAST_STREAMS at FAST_RATE_HZ on this link."""
    for msg_id in FAST_STREAMS:
        await v.set_message_rate(msg_id, FAST_RATE_HZ)


async def _default_rates(v: Vehicle) -> None:
    for msg_id in FAST_STREAMS:
        await v.set_message_rate(msg_id, 0.0, default=True)


async def _fly_connected(v: Vehicle, opts: RaceOptions, url: str, course: Course,
                         nav_id: int | None, listener: RefereeListener,
                         display: ProgressDisplay, stack: Stack | None) -> dict:
    tel = v.telemetry
    await fast_streams(v)
    display.phase(f"connected to the vehicle at {url}")
    if await tel.armed():
        raise RaceError("the vehicle is already armed; land and disarm it first")
    armed = await _wait_ready(v, opts.ready_timeout_s, stack)
    if nav_id is not None:
        await navigators.select(v, str(nav_id))
    active = await navigators.active(v)
    nav_name = navigators.name_of(active)
    ms = gm.course_items(course)
    await gm.upload(v, ms)
    display.phase(f"uploaded {len(ms.items)} mission items and {len(ms.fence)} fence "
                  f"vertices; navigator {nav_name} (NAV_RACER {active})")
    display.phase("arming and taking off")
    if not armed:
        await v.command("arm", v.action.arm, keywords=("arm",))
    # MAVSDK's action plugin, on its first use above, asks for EXTENDED_SYS_STATE at 1 Hz on
    # this link and so undoes the fast rate: ask again (a lockstep race can be over within
    # one wall-clock second, and the landed state seen here would still be the ground's)
    await fast_streams(v)
    await v.command("takeoff", v.action.takeoff, keywords=("takeoff",))
    await until(tel.armed, 5.0, "the heartbeat to show the vehicle armed", period_s=0.01)
    await _wait_takeoff(v, 60.0, stack)
    await v.command("mission start", v.mission_raw.start_mission,
                    keywords=("mission", "mode"))
    display.phase("racing")
    ok, reason, samples = await _watch(v, listener, display, opts.race_timeout_s, stack)
    if ok:
        await _settle(v, SETTLE_TIMEOUT_S)
    display.phase(f"{reason}; landing")
    await _land(v, opts.land_timeout_s)
    display.phase("landed and disarmed")
    return {"ok": ok, "reason": reason, "samples": samples, "navigator": nav_name,
            "nav_id": active}


async def _wait_ready(v: Vehicle, timeout_s: float, stack: Stack | None) -> bool:
    """Wait until armable; True when that wait ended by arming (to learn why it was not)."""
    tel = v.telemetry

    async def ready():
        if stack is not None:
            stack.check_alive()
        h = await tel.health()
        return h.is_armable and h.is_global_position_ok and h.is_home_position_ok
    try:
        await until(ready, timeout_s, "the vehicle to become armable")
        return False
    except LinkTimeout:
        # Ask anyway: a refusal carries the autopilot's pre-arm reasons.
        await v.command("arm", v.action.arm, keywords=("arm",))
        return True


async def _wait_takeoff(v: Vehicle, timeout_s: float, stack: Stack | None) -> None:
    """Until the take-off is over: the mode went AUTO.TAKEOFF and then AUTO.LOITER (the
    vehicle was in AUTO.LOITER before, on the ground, so that alone says nothing). Should the
    TAKEOFF heartbeats be missed, LOITER in the air above 1 m counts too."""
    tel = v.telemetry
    seen = {"takeoff": False}

    async def done():
        if stack is not None:
            stack.check_alive()
        if not await tel.armed():
            raise RaceError("the vehicle disarmed during the take-off" + _texts_hint(v))
        mode = (await tel.flight_mode()).name
        if mode == "TAKEOFF":
            seen["takeoff"] = True
            return False
        if mode != "HOLD":
            return False
        if seen["takeoff"]:
            return True
        return await tel.in_air() and (await tel.position()).relative_altitude_m > 1.0
    await until(done, timeout_s, "the end of the take-off (AUTO.TAKEOFF, then AUTO.LOITER)",
                period_s=0.005)


def _texts_hint(v: Vehicle) -> str:
    warn = [t.text for t in list(v.texts)[-5:] if t.severity not in ("INFO", "DEBUG")]
    return f" ({'; '.join(warn)})" if warn else ""


async def _watch(v: Vehicle, listener: RefereeListener, display: ProgressDisplay,
                 timeout_s: float, stack: Stack | None) -> tuple[bool, str, list[Sample]]:
    """Until the referee says finished, the mission completes, the mode leaves MISSION (a
    failsafe) or the vehicle disarms. Returns (ok, reason, samples)."""
    tel, mr = v.telemetry, v.mission_raw
    samples: list[Sample] = []
    deadline = time.monotonic() + timeout_s
    in_mission = False
    while True:
        if stack is not None:
            stack.check_alive()
        now = time.monotonic()
        pv = await tel.position_velocity_ned()
        att = await tel.attitude_euler()
        mode = (await tel.flight_mode()).name
        sim_s = att.timestamp_us / 1e6 if att.timestamp_us else None
        vel = pv.velocity
        speed = math.sqrt(vel.north_m_s ** 2 + vel.east_m_s ** 2 + vel.down_m_s ** 2)
        if sim_s is not None and math.isfinite(pv.position.north_m) and (
                not samples or sim_s > samples[-1].time_s):
            samples.append(Sample(sim_s, pv.position.north_m, pv.position.east_m,
                                  pv.position.down_m, speed))
        display.tick(now, sim_s, speed, _PX4_NAMES.get(mode, mode))
        if listener.wait_for("finished", 0) is not None:
            return True, "the referee declared the race finished", samples
        if mode == "MISSION":
            in_mission = True
            if await mr.is_mission_finished():
                return True, "mission complete", samples
        elif in_mission or now > deadline - timeout_s + 5.0:
            if not await tel.armed():
                return False, "the vehicle disarmed during the race" + _texts_hint(v), samples
            return False, (f"the vehicle left the mission (mode {_PX4_NAMES.get(mode, mode)})"
                           + _texts_hint(v)), samples
        if now > deadline:
            return False, f"the race did not finish within {timeout_s:g} s", samples
        await asyncio.sleep(0.02)


SETTLE_TIMEOUT_S = 10.0  # longest wait, after the finish, for the racer to stop


async def _settle(v: Vehicle, timeout_s: float) -> None:
    """After the finish, while the vehicle is still in its mission, wait for the mission to
    complete: a racer that crosses the line at speed (the PPO racer) completes it only once it
    has braked to a stop, and a landing started at 20 m/s would overshoot by 15 m or more."""
    tel, mr = v.telemetry, v.mission_raw
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if (await tel.flight_mode()).name != "MISSION" or await mr.is_mission_finished():
            return
        await asyncio.sleep(0.05)


async def _land(v: Vehicle, timeout_s: float) -> None:
    tel = v.telemetry
    if not await tel.armed():
        return
    # Armed: land, whatever the landed state last seen says (it can be a message old; on the
    # ground AUTO.LAND is accepted too and ends disarmed)
    await v.command("land", v.action.land, keywords=("land",))

    async def disarmed():
        return not await tel.armed()
    try:
        await until(disarmed, timeout_s, "the landing and auto-disarm", period_s=0.05)
    except LinkTimeout:
        if (await tel.landed_state()).name == "ON_GROUND":
            await v.command("disarm", v.action.disarm, keywords=("disarm",))
        else:
            raise


_PX4_NAMES = {"READY": "AUTO.READY", "TAKEOFF": "AUTO.TAKEOFF", "HOLD": "AUTO.LOITER",
              "MISSION": "AUTO.MISSION", "RETURN_TO_LAUNCH": "AUTO.RTL", "LAND": "AUTO.LAND",
              "OFFBOARD": "OFFBOARD", "MANUAL": "MANUAL", "ALTCTL": "ALTCTL",
              "POSCTL": "POSCTL", "ACRO": "ACRO", "STABILIZED": "STABILIZED"}


def px4_mode_name(mavsdk_name: str) -> str:
    return _PX4_NAMES.get(mavsdk_name, mavsdk_name)


__all__ = ["RaceError", "RaceOptions", "RaceOutcome", "Sample", "run_race", "px4_mode_name",
           "CommandDenied", "StackError"]
