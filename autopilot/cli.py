"""``mavrace-autopilot``: the flight stack, connected to a simulator like PX4 is.

    mavrace-autopilot --sim tcp:127.0.0.1:4560 [--params FILE] [--log DIR]
                      [--mission COURSE] [--auto-race] [--params-file FILE]
                      [--gcs-host HOST] [--gcs-api-port 14540] [--gcs-port 14550] [--no-gcs]
                      [--signing-key FILE]

The MAVLink endpoint sends, as PX4 SITL does, to HOST:14540 (API) and HOST:14550 (ground
station); MAVSDK and MAVProxy listen there (``udpin://0.0.0.0:14540``). ``--params-file``
keeps the parameters set over MAVLink (non-default values, saved atomically on change and on
exit) and loads them at start, between the airframe defaults and ``--params``.

``--signing-key FILE`` turns MAVLink 2 signing on when the file holds a key (32 bytes,
optionally followed by the 8-byte timestamp, or 64 hex digits); a SETUP_SIGNING received
later is saved there. See docs/mavlink.md.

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
import time
from pathlib import Path

from autopilot.camlink import CameraLink, CameraLinkError
from autopilot.control.airframes import AirframeParamsError, airframe_params
from autopilot.mavlink.signing import SigningKeyError, load_key_file  # declares MAV_SIGN_CFG
from autopilot.mission import race_mission_from_course
from autopilot.params import ParamError, ParamStore
from autopilot.paramfile import ParamFileError, load_param_file, remove_stale_temp_files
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
    p.add_argument("--gcs-host", default="127.0.0.1",
                   help="where the MAVLink links send (default: %(default)s)")
    p.add_argument("--gcs-api-port", type=int, default=14540,
                   help="MAVLink API/offboard port on --gcs-host (default: %(default)s)")
    p.add_argument("--gcs-port", type=int, default=14550,
                   help="MAVLink ground-station port on --gcs-host (default: %(default)s)")
    p.add_argument("--gcs-local-ports", default="14580,18570",
                   help="our own UDP ports for the two links, 0 = any (default: %(default)s)")
    p.add_argument("--no-gcs", action="store_true", help="no MAVLink endpoint")
    p.add_argument("--camera-port", type=int, default=None,
                   help="the SITL's camera stream (default: the simulator port + 40)")
    p.add_argument("--no-camera", action="store_true",
                   help="do not connect to the camera stream (navigators that look fly blind)")
    p.add_argument("--params-file", type=Path, default=None,
                   help="persist parameters set over MAVLink here (loaded at start)")
    p.add_argument("--signing-key", type=Path, default=None,
                   help="MAVLink 2 signing key file: signing is required once it holds a "
                        "key; SETUP_SIGNING saves its key here")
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
        if args.params_file is not None:
            if remove_stale_temp_files(args.params_file):  # left by a kill during a save
                logging.getLogger("mavrace.autopilot").info("stale parameter temp files removed")
            if args.params_file.exists():
                _apply_persisted(params, load_param_file(args.params_file))
        if args.params is not None:
            for name, value in load_param_file(args.params).items():
                params.set(name, value)
        course = load_course(args.mission) if args.mission else None
        if args.signing_key is not None and args.signing_key.exists():
            load_key_file(args.signing_key)  # a bad key file is bad input: exit 2 here
        local_ports = tuple(int(x) for x in args.gcs_local_ports.split(","))
        if len(local_ports) != 2 or not all(0 <= x < 65536 for x in local_ports):
            raise ValueError(f"--gcs-local-ports: two ports expected, got "
                             f"{args.gcs_local_ports!r}")
    except SigningKeyError as e:
        return _fail(f"--signing-key {e}")
    except (ValueError, ParamError, ParamFileError, CourseError, AirframeParamsError) as e:
        return _fail(str(e))
    if args.auto_race and course is None:
        return _fail("--auto-race needs --mission COURSE")

    autopilot = Autopilot(params, log_dir=args.log)
    if course is not None:
        autopilot.set_origin(course.origin.lat_deg, course.origin.lon_deg, course.origin.alt_m)
        autopilot.set_mission(race_mission_from_course(course))
    sequencer = RaceSequencer(autopilot) if args.auto_race else None
    camera = None
    if not args.no_camera:  # first: the SITL accepts it only while no flyer is connected
        cam_port = args.camera_port if args.camera_port is not None else port + 40
        try:
            camera = CameraLink(host, cam_port, args.connect_timeout)
        except CameraLinkError as e:
            return _fail(f"{e} (--no-camera to fly without it)", 1)
        autopilot.camera_models.update(camera.models)
    try:
        link = _connect(host, port, args.connect_timeout)
    except SimLinkError as e:
        if camera is not None:
            camera.close()
        return _fail(str(e), 1)
    endpoint = None
    if not args.no_gcs:
        from autopilot.mavlink import MavlinkEndpoint
        try:
            endpoint = MavlinkEndpoint(autopilot, args.gcs_host,
                                       (args.gcs_api_port, args.gcs_port), local_ports,
                                       params_file=args.params_file,
                                       signing_key_file=args.signing_key)
        except SigningKeyError as e:
            link.close()
            return _fail(f"--signing-key {e}")
        except OSError as e:
            link.close()
            return _fail(f"MAVLink endpoint: {e}", 1)
        endpoint.enable_missions()
        endpoint.enable_offboard()
        if course is not None:  # a download returns the preloaded mission
            try:
                endpoint.missions.load_mission(autopilot.mission)
            except ValueError as e:
                logging.getLogger("mavrace.autopilot").warning(
                    "preloaded mission not stored for download: %s", e)
    stop = {"now": False}
    code = 0
    next_poll = 0.0

    def _stop(signum, frame):
        stop["now"] = True
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        while not stop["now"]:
            cycle = link.next_cycle()
            if cycle is None:
                break
            if camera is not None:
                for frame in camera.frames_for(cycle.time_us, wait=False):
                    autopilot.camera_frames[frame.kind] = frame
            out = autopilot.step(cycle)
            if camera is not None:  # before the actuators: see autopilot/camlink.py
                kinds = camera.request(autopilot.camera_kinds())
                if kinds is not None:
                    link.send_camera_request(cycle.time_us, kinds)
            link.send_actuators(cycle.time_us, out.motors, out.armed)
            if endpoint is not None:
                endpoint.note_gps(cycle.gps)
                wall = time.monotonic()
                if wall >= next_poll:  # at most 500 Hz: cheap beside a fast lockstep
                    endpoint.poll(wall, time.time())
                    # counted from the end of the poll: a flood of datagrams (each poll
                    # stops at its time budget) takes at most half of the loop's time
                    next_poll = time.monotonic() + 0.002
            if sequencer is not None:
                sequencer.update(cycle.time_us)
                if sequencer.done:
                    print(sequencer.summary(), flush=True)
                    if args.exit_after_race:
                        code = 0 if sequencer.phase.name == "DONE" else 1
                        break
                    sequencer = None
    except CameraLinkError as e:
        code = _fail(str(e), 1)
    finally:
        link.close()
        if camera is not None:
            camera.close()
        if endpoint is not None:
            endpoint.close()
        autopilot.close()
    return code


def _apply_persisted(params: ParamStore, values: dict[str, float]) -> None:
    """Persisted values that no longer validate (renamed, range changed) are skipped."""
    for name, value in values.items():
        try:
            params.set(name, value)
        except ParamError as e:
            logging.getLogger("mavrace.autopilot").warning("persisted parameter skipped: %s", e)


def _connect(host: str, port: int, timeout_s: float) -> TcpSimLink:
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
