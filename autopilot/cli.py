"""``mavrace-autopilot``: the flight stack, connected to a simulator like PX4 is.

    mavrace-autopilot --sim tcp:127.0.0.1:4560 [--params FILE] [--log DIR]
                      [--mission COURSE] [--auto-race]

``--mission COURSE`` preloads the course's race mission and fence as if a ground station had
uploaded them; ``--auto-race`` then arms, takes off, races and lands by itself (for scripts
and tests before a ground station is attached). Exit codes: 0 success, 2 bad input, 1 link
failure. Errors are one line, never a traceback.
"""
from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path

from autopilot.control.airframes import AirframeParamsError, airframe_params
from autopilot.mission import race_mission_from_course
from autopilot.params import ParamError, ParamStore
from autopilot.paramfile import ParamFileError, load_param_file
from autopilot.racing import RaceSequencer
from autopilot.simlink import SimLinkError, TcpSimLink, parse_sim_address
from autopilot.vehicle import Autopilot
from missions.course import CourseError, load_course


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mavrace-autopilot", description=__doc__.splitlines()[0])
    p.add_argument("--sim", default="tcp:127.0.0.1:4560",
                   help="simulator address, tcp:HOST:PORT (default: %(default)s)")
    p.add_argument("--airframe", default="racer5",
                   help="airframe whose parameter set to start from (like PX4's "
                        "SYS_AUTOSTART): racer5 or camquad (default: %(default)s)")
    p.add_argument("--params", type=Path, default=None,
                   help="parameter file (NAME VALUE lines) applied at start")
    p.add_argument("--log", type=Path, default=None, help="directory for the flight log")
    p.add_argument("--mission", default=None,
                   help="preload a course's race mission and fence (file or shipped name)")
    p.add_argument("--auto-race", action="store_true",
                   help="with --mission: arm, take off, race and land without a ground station")
    p.add_argument("--exit-after-race", action="store_true",
                   help="with --auto-race: exit once landed and disarmed (exit 1 if the "
                        "sequence failed)")
    p.add_argument("--connect-timeout", type=float, default=20.0,
                   help="seconds to keep trying to reach the simulator")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _fail(msg: str, code: int = 2) -> int:
    print(f"mavrace-autopilot: {msg}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        host, port = parse_sim_address(args.sim)
        params = ParamStore(airframe_params(args.airframe))
        if args.params is not None:
            for name, value in load_param_file(args.params).items():
                params.set(name, value)
        course = load_course(args.mission) if args.mission else None
    except (ValueError, ParamError, ParamFileError, CourseError, AirframeParamsError) as e:
        return _fail(str(e))
    if args.auto_race and course is None:
        return _fail("--auto-race needs --mission COURSE")

    autopilot = Autopilot(params, log_dir=args.log)
    if course is not None:
        autopilot.set_origin(course.origin.lat_deg, course.origin.lon_deg, course.origin.alt_m)
        autopilot.set_mission(race_mission_from_course(course))
    sequencer = RaceSequencer(autopilot) if args.auto_race else None
    try:
        link = _connect(host, port, args.connect_timeout)
    except SimLinkError as e:
        return _fail(str(e), 1)
    stop = {"now": False}
    code = 0

    def _stop(signum, frame):
        stop["now"] = True
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        while not stop["now"]:
            cycle = link.next_cycle()
            if cycle is None:
                break
            out = autopilot.step(cycle)
            link.send_actuators(cycle.time_us, out.motors, out.armed)
            if sequencer is not None:
                sequencer.update(cycle.time_us)
                if sequencer.done:
                    print(sequencer.summary(), flush=True)
                    if args.exit_after_race:
                        code = 0 if sequencer.phase.name == "DONE" else 1
                        break
                    sequencer = None
    finally:
        link.close()
        autopilot.close()
    return code


def _connect(host: str, port: int, timeout_s: float) -> TcpSimLink:
    import time
    t0 = time.monotonic()
    while True:
        try:
            return TcpSimLink(host, port)
        except SimLinkError:
            if time.monotonic() - t0 > timeout_s:
                raise
            time.sleep(0.2)


if __name__ == "__main__":
    sys.exit(main())
