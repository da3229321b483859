"""``mavrace-sitl``: the JSBSim multirotor simulator on PX4's simulator protocol.

Exit codes: 0 success, 2 bad input (course, airframe, options), 1 anything else. Errors are one
line on stderr, never a traceback.
"""
from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
from pathlib import Path

import yaml

from missions.course import CourseError, load_course
from sitl.airframe import DEFAULT_AIRFRAME, AirframeError, available_airframes, load_airframe
from sitl.sensors import SensorConfig, SensorConfigError
from sitl.server import (CAMERA_PORT_BASE, REFEREE_PORT_BASE, SIM_PORT_BASE, ServerConfig,
                         SitlServer)
from sitl.sim import SimConfig, SimConfigError, Simulation

DEFAULT_COURSE = "circle8"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mavrace-sitl", description=__doc__.splitlines()[0])
    p.add_argument("--course", default=DEFAULT_COURSE,
                   help="course file or shipped course name (default: %(default)s)")
    p.add_argument("--airframe", default=DEFAULT_AIRFRAME,
                   help=f"one of {', '.join(available_airframes())} (default: %(default)s)")
    p.add_argument("--speed", type=float, default=0.0,
                   help="0 = lockstep as fast as possible; K = K times real time")
    p.add_argument("--seed", type=int, default=0, help="seed of every random source")
    p.add_argument("--instance", type=int, default=0,
                   help="instance N serves TCP 4560+N, cameras 4600+N, referee 4640+N")
    p.add_argument("--port", type=int, default=None,
                   help="simulator port (default 4560 + instance); cameras +40, referee +80")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback)")
    p.add_argument("--physics-hz", type=float, default=500.0, help="JSBSim rate (>= 400)")
    p.add_argument("--imu-hz", type=float, default=250.0, help="HIL_SENSOR rate (>= 250)")
    p.add_argument("--sensors", type=Path, default=None,
                   help="YAML file overriding sensor noise/bias/latency fields (docs/sensors.md)")
    p.add_argument("--ideal-sensors", action="store_true", help="no sensor noise, bias or lag")
    p.add_argument("--drones", type=int, default=None,
                   help="override the course's random-drone count (seed 003's scenarios)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many sim s")
    p.add_argument("--exit-on-finish", action="store_true",
                   help="stop when the referee declares the race finished")
    p.add_argument("--log", type=Path, default=None,
                   help="directory for ground truth, referee events and result.json")
    p.add_argument("--check", metavar="FILE", default=None,
                   help="validate a course file and exit (2 on error)")
    p.add_argument("--demo", action="store_true",
                   help="start a SITL, fly the course with the autopilot (or --demo-flyer "
                        "test: the built-in test controller) and print what the referee saw")
    p.add_argument("--demo-flyer", choices=("autopilot", "test"), default="autopilot")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _fail(msg: str, code: int = 2) -> int:
    print(f"mavrace-sitl: {msg}", file=sys.stderr)
    return code


def _sensor_config(args) -> SensorConfig:
    cfg = SensorConfig.ideal() if args.ideal_sensors else SensorConfig()
    if args.sensors is not None:
        try:
            data = yaml.safe_load(args.sensors.read_text())
        except (OSError, yaml.YAMLError) as e:
            raise SensorConfigError(f"{args.sensors}: cannot be read as YAML ({e})") from None
        if data is not None and not isinstance(data, dict):
            raise SensorConfigError(f"{args.sensors}: must be a mapping of sensor fields")
        try:
            cfg = SensorConfig.from_mapping(data or {}, cfg)
        except SensorConfigError as e:
            raise SensorConfigError(f"{args.sensors}: {e}") from None
    from dataclasses import replace
    return replace(cfg, imu_hz=args.imu_hz)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.check is not None:
        try:
            course = load_course(args.check)
        except CourseError as e:
            return _fail(str(e))
        print(f"{args.check}: ok ({course.name}: {len(course.gates)} gates, "
              f"{len(course.obstacles)} obstacles, {course.laps} lap(s))")
        return 0
    try:
        course = load_course(args.course)
        if args.drones is not None:
            if not 0 <= args.drones <= 64:
                return _fail(f"--drones must be in 0..64, got {args.drones}")
            if args.drones and not course.random_drones.regions:
                return _fail(f"{args.course}: field 'random_drones.regions': the course has no "
                             "drone regions, so --drones cannot add drones")
            course = course.with_drones(args.drones)
        airframe = load_airframe(args.airframe)
        sim_cfg = SimConfig(physics_hz=args.physics_hz, seed=args.seed,
                            sensors=_sensor_config(args))
        sim_cfg.validate()
    except (CourseError, AirframeError, SensorConfigError, SimConfigError) as e:
        return _fail(str(e))
    if args.demo:
        from sitl.demo import run_demo
        return run_demo(course, airframe, sim_cfg, flyer=args.demo_flyer)

    sim = Simulation(course, airframe, sim_cfg)
    port = args.port if args.port is not None else SIM_PORT_BASE + args.instance
    cfg = ServerConfig(host=args.host, sim_port=port,
                       camera_port=port + (CAMERA_PORT_BASE - SIM_PORT_BASE),
                       referee_port=port + (REFEREE_PORT_BASE - SIM_PORT_BASE),
                       speed=args.speed, duration_s=args.duration,
                       exit_on_finish=args.exit_on_finish, log_dir=args.log)
    try:
        server = SitlServer(sim, cfg)
    except OSError as e:
        return _fail(f"cannot listen on {args.host}:{port} ({e.strerror})", 1)

    def _stop(signum, frame):
        server.stop_requested = True
        if server.flyer is not None:  # unblock a recv waiting on the flyer
            try:
                server.flyer.shutdown(2)
            except OSError:
                pass
    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(f"mavrace-sitl: {course.name} on {args.airframe}, simulator tcp:{args.host}:{port}, "
          f"cameras tcp:{cfg.camera_port}, referee tcp:{cfg.referee_port}", flush=True)
    result = server.run()
    print(json.dumps({k: result[k] for k in ("course", "gates_passed", "gates_total",
                                              "collisions", "completed", "sim_time_s")
                      if k in result}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
