"""``mavrace``: the ground-control command. It talks to the autopilot only through MAVLink
(MAVSDK), reads race verdicts from the referee's channel, and can start the simulated vehicle.

Exit codes: 0 success; 1 the vehicle, a link or a child process failed (one sentence on
stderr); 2 bad input (a course, plan or parameter file, a name, an option); 3 a race was
flown but the referee did not declare it completed; 130 interrupted. Only this module prints
errors, and no traceback reaches the user (``--debug`` shows one).
"""
from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from gcs.commands import (DEFAULT_COURSE, EXIT_FAIL, EXIT_INPUT, EXIT_INTERRUPTED, InputError,
                          Interrupted)


def _interrupt(signum, frame):
    """The first SIGINT/SIGTERM unwinds (every ``finally`` stops what was started); later ones
    are ignored so that the teardown completes. The children die with us in any case."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)
    raise Interrupted(signal.Signals(signum).name)


# --------------------------------------------------------------------------- parser
def _conn_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("vehicle link")
    g.add_argument("--instance", type=int, default=0,
                   help="vehicle instance N: MAVLink on UDP 14540+N / 14550+N, simulator "
                        "TCP 4560+N (default 0)")
    g.add_argument("--connect", metavar="URL", default=None,
                   help="MAVSDK connection URL (default: listen on the instance's API port, "
                        "or its ground-station port when that one is taken)")
    g.add_argument("--api-port", type=int, default=None, help="MAVLink API port (14540+N)")
    g.add_argument("--gcs-port", type=int, default=None,
                   help="MAVLink ground-station port (14550+N)")
    g.add_argument("--sim-port", type=int, default=None,
                   help="simulator port (4560+N); the referee listens at +80")
    g.add_argument("--timeout", type=float, default=10.0,
                   help="seconds to wait for the vehicle to answer (default: %(default)s)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mavrace", description="The mavrace ground-control "
                                "command: a MAVLink ground station on MAVSDK.")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    up = sub.add_parser("up", help="start mavrace-sitl and mavrace-autopilot, wait until "
                                   "healthy, run until Ctrl-C")
    _stack_options(up, default_speed=1.0)
    up.add_argument("--instances", type=int, default=1, help="how many vehicles (default 1)")
    up.add_argument("--params-file", type=Path, default=None,
                    help="persist parameters set over MAVLink here (instance N: FILE.N)")
    up.add_argument("--ready-timeout", type=float, default=60.0)

    st = sub.add_parser("status", help="mode, armed state, health, position, battery, "
                                       "navigator")
    _conn_options(st)

    pa = sub.add_parser("param", help="parameters: get, set, list, save, load")
    psub = pa.add_subparsers(dest="action", metavar="ACTION", required=True)
    g = psub.add_parser("get")
    g.add_argument("name")
    s = psub.add_parser("set")
    s.add_argument("name")
    s.add_argument("value", type=float)
    ls = psub.add_parser("list")
    ls.add_argument("pattern", nargs="?", default="", help="only names containing this")
    sv = psub.add_parser("save", help="write every parameter to a NAME VALUE file")
    sv.add_argument("file", type=Path)
    ld = psub.add_parser("load", help="set the parameters of a NAME VALUE file")
    ld.add_argument("file", type=Path)
    for x in (g, s, ls, sv, ld):
        _conn_options(x)

    po = sub.add_parser("policy", help="navigators: list, set NAME (NAV_RACER), in flight too")
    posub = po.add_subparsers(dest="action", metavar="ACTION", required=True)
    pl = posub.add_parser("list")
    ps = posub.add_parser("set")
    ps.add_argument("name", help="a navigator name (policy list) or a NAV_RACER number")
    for x in (pl, ps):
        _conn_options(x)

    mi = sub.add_parser("mission", help="race missions and fences: upload, download, clear; "
                                        ".plan export")
    msub = mi.add_subparsers(dest="action", metavar="ACTION", required=True)
    mu = msub.add_parser("upload", help="upload a course (YAML or shipped name) or a .plan")
    mu.add_argument("source")
    md = msub.add_parser("download", help="show the vehicle's mission and fence")
    md.add_argument("--plan", type=Path, default=None, help="also write them as a .plan")
    mc = msub.add_parser("clear", help="clear the mission and the fence")
    me = msub.add_parser("export", help="write a course as a QGroundControl .plan (offline)")
    me.add_argument("course")
    me.add_argument("plan", type=Path)
    for x in (mu, md, mc):
        _conn_options(x)

    ra = sub.add_parser("race", help="fly a race and print the referee's verdict")
    ra.add_argument("course", help="course file or shipped name")
    _race_options(ra)

    de = sub.add_parser("demo", help=f"race {DEFAULT_COURSE} with the best navigator, write a "
                                     "report and a plot")
    de.add_argument("--seed", type=int, default=0)
    de.add_argument("--speed", type=float, default=0.0,
                    help="0 = as fast as possible (default), K = K times real time")
    de.add_argument("--log-dir", type=Path, default=Path("runs"))

    lo = sub.add_parser("log", help="the autopilot's flight logs: list, plot")
    lsub = lo.add_subparsers(dest="action", metavar="ACTION", required=True)
    ll = lsub.add_parser("list")
    ll.add_argument("--dir", type=Path, default=Path("runs"))
    lp = lsub.add_parser("plot", help="estimate vs ground truth, setpoint vs response")
    lp.add_argument("run", nargs="?", default=None,
                    help="a run directory, its autopilot/ directory or a flight.csv "
                         "(default: the newest under --dir)")
    lp.add_argument("--dir", type=Path, default=Path("runs"))
    lp.add_argument("--out", type=Path, default=None, help="PNG (default: beside flight.csv)")

    for name in ("train", "eval"):
        sub.add_parser(name, help=f"policy {name}ing (policy/cli.py), arguments passed on",
                       add_help=False)
    sub.add_parser("tune", help="tune a racer: 'tune ga ...' runs the genetic algorithm "
                                "(policy/ga/cli.py), arguments passed on", add_help=False)
    return p


def _stack_options(p: argparse.ArgumentParser, default_speed: float) -> None:
    g = p.add_argument_group("simulated vehicle")
    g.add_argument("--course", default=DEFAULT_COURSE,
                   help="course file or shipped name (default: %(default)s)")
    g.add_argument("--airframe", default="racer5", help="racer5 or camquad")
    g.add_argument("--speed", type=float, default=default_speed,
                   help=f"0 = lockstep as fast as possible, K = K times real time "
                        f"(default {default_speed:g})")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--instance", type=int, default=0, help="first instance number N")
    g.add_argument("--sim-port", type=int, default=None)
    g.add_argument("--api-port", type=int, default=None)
    g.add_argument("--gcs-port", type=int, default=None)
    g.add_argument("--log-dir", type=Path, default=Path("runs"),
                   help="run directories go here (default: %(default)s)")


def _race_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--nav", default=None, help="navigator name or NAV_RACER number "
                                               "(default: the vehicle's current)")
    p.add_argument("--laps", type=int, default=None)
    p.add_argument("--report", type=Path, default=None, help="write the verdict as JSON")
    p.add_argument("--plot", type=Path, default=None, help="write the race from above (PNG)")
    p.add_argument("--seed", type=int, default=0, help="seed of a SITL this race starts")
    p.add_argument("--speed", type=float, default=0.0,
                   help="speed of a SITL this race starts (0 = as fast as possible)")
    p.add_argument("--airframe", default="racer5")
    p.add_argument("--log-dir", type=Path, default=Path("runs"))
    p.add_argument("--ready-timeout", type=float, default=60.0)
    p.add_argument("--race-timeout", type=float, default=300.0,
                   help="wall-clock seconds for the race itself (default: %(default)s)")
    _conn_options(p)


# --------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("train", "eval"):
        return _forward_policy(argv)
    if argv and argv[0] == "tune":
        return _forward_tune(argv[1:])
    args = build_parser().parse_args(argv)
    old = {s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        from gcs import commands
        return commands.dispatch(args)
    except Interrupted as e:
        print(f"mavrace: interrupted ({e}); stopped", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:  # noqa: BLE001 - the one place errors become messages
        code = _exit_code(e)
        if code is None:
            if args.debug:
                raise
            print(f"mavrace: internal error: {type(e).__name__}: {e} (run with --debug for "
                  "details)", file=sys.stderr)
            return EXIT_FAIL
        print(f"mavrace: {e}", file=sys.stderr)
        return code
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _exit_code(e: Exception) -> int | None:
    from autopilot.paramfile import ParamFileError
    from gcs.link import LinkError
    from gcs.navigators import NavigatorNameError
    from gcs.plot import PlotError
    from gcs.qgc_plan import PlanError
    from gcs.referee import RefereeError
    from gcs.stack import StackError
    from missions.course import CourseError
    if isinstance(e, (CourseError, PlanError, ParamFileError, NavigatorNameError)):
        return EXIT_INPUT
    if isinstance(e, (LinkError, StackError, RefereeError, PlotError)):
        return EXIT_FAIL
    if isinstance(e, InputError):
        return EXIT_INPUT
    return None


def _forward_policy(argv: list[str]) -> int:
    """``mavrace train|eval ...`` -> ``policy.cli.main(["train"|"eval", ...])``."""
    import importlib.util
    if importlib.util.find_spec("policy.cli") is None:
        print("mavrace: policy training not installed (policy/cli.py is missing)",
              file=sys.stderr)
        return EXIT_FAIL
    from policy.cli import main as policy_main
    return int(policy_main(argv) or 0)


def _forward_tune(argv: list[str]) -> int:
    """``mavrace tune ga ...`` -> ``policy.ga.cli.main([...])``."""
    if not argv or argv[0] != "ga":
        print("mavrace tune: the tuner to run is 'ga' (mavrace tune ga --help)",
              file=sys.stderr)
        return EXIT_INPUT
    from policy.ga.cli import main as ga_main
    return int(ga_main(argv[1:]) or 0)


if __name__ == "__main__":
    sys.exit(main())
