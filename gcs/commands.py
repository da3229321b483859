"""The subcommands of ``mavrace``: each turns parsed arguments into calls of the library
modules and prints the outcome. Failures propagate as typed exceptions to :mod:`gcs.cli`,
which prints them.
"""
from __future__ import annotations

import asyncio
import fnmatch
import signal
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from gcs import mission as gm
from gcs import navigators, params
from gcs.link import Vehicle
from gcs.stack import Ports

EXIT_OK, EXIT_FAIL, EXIT_INPUT, EXIT_NOT_COMPLETED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
DEFAULT_COURSE = "circle8"


class InputError(ValueError):
    """A bad option value (not a file problem: those have their own errors)."""


class Interrupted(Exception):
    """SIGINT or SIGTERM (raised by the CLI's signal handler): unwind through every
    ``finally`` (teardown), then exit 130 (``mavrace up`` ends with 0: that is how it stops)."""


def ports_of(args) -> Ports:
    from gcs.stack import StackError
    try:
        base = Ports.for_instance(args.instance)
    except StackError as e:
        raise InputError(f"--instance: {e}") from None
    sim = args.sim_port if getattr(args, "sim_port", None) is not None else base.sim
    api = args.api_port if getattr(args, "api_port", None) is not None else base.api
    gcs = args.gcs_port if getattr(args, "gcs_port", None) is not None else base.gcs
    custom = (sim, api, gcs) != (base.sim, base.api, base.gcs)
    return Ports(sim, api, gcs, (0, 0) if custom else base.local)


def url_of(args) -> str:
    from gcs.link import listen_url
    if args.connect:
        return args.connect
    p = ports_of(args)
    return listen_url((p.api, p.gcs))


def run_async(coro):
    return asyncio.run(coro)


def out(text: str = "") -> None:
    print(text, flush=True)


def dispatch(args) -> int:
    handler = {"up": cmd_up, "status": cmd_status, "param": cmd_param, "policy": cmd_policy,
               "mission": cmd_mission, "race": cmd_race, "demo": cmd_demo,
               "log": cmd_log}[args.command]
    return handler(args)


@contextmanager
def _shielded():
    """Teardown must not be cut short by a second Ctrl-C."""
    old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


# --------------------------------------------------------------------------- up
def cmd_up(args) -> int:
    from gcs.runs import new_run_dir, write_run_info
    from gcs.stack import MAX_INSTANCES, Ports, Stack, StackConfig
    from gcs.link import listen_url
    from gcs.status import wait_healthy
    from missions.course import load_course
    n = args.instances
    if not 1 <= n <= MAX_INSTANCES or not 0 <= args.instance <= MAX_INSTANCES - n:
        raise InputError(f"--instance {args.instance} --instances {n}: instances must lie in "
                         f"0..{MAX_INSTANCES - 1}")
    custom = any(x is not None for x in (args.sim_port, args.api_port, args.gcs_port))
    if custom and n > 1:
        raise InputError("--sim-port/--api-port/--gcs-port need --instances 1")
    course = load_course(args.course)
    stacks: list[Stack] = []
    t0 = time.monotonic()
    try:
        for i in range(args.instance, args.instance + n):
            ports = ports_of(args) if custom else Ports.for_instance(i)
            run_dir = new_run_dir(args.log_dir, course.name if n == 1 else f"{course.name}-i{i}")
            pf = None
            if args.params_file is not None:
                pf = args.params_file if n == 1 else args.params_file.with_name(
                    f"{args.params_file.name}.{i}")
            cfg = StackConfig(course=args.course, airframe=args.airframe, speed=args.speed,
                              seed=args.seed, ports=ports, log_dir=run_dir, params_file=pf)
            stack = Stack(cfg)
            stacks.append(stack)
            stack.start()
            write_run_info(run_dir, {"command": "up", "course": course.name, "instance": i,
                                     "seed": args.seed, "speed": args.speed,
                                     "airframe": args.airframe})
            out(f"instance {i}: mavrace-sitl pid {stack.sitl.pid} (simulator tcp:{ports.sim}, "
                f"referee tcp:{ports.referee}), mavrace-autopilot pid {stack.autopilot.pid} "
                f"(MAVLink udp:{ports.api} and udp:{ports.gcs}); logs {run_dir}")
        for stack in stacks:
            p = stack.ports

            async def healthy(url):
                async with Vehicle(url, 20.0) as v:
                    await wait_healthy(v, args.ready_timeout)
            run_async(healthy(listen_url((p.api, p.gcs))))
            stack.check_alive()
        out(f"ready: {n} vehicle(s) on {course.name} healthy after "
            f"{time.monotonic() - t0:.1f} s; Ctrl-C or SIGTERM stops everything")
        while True:
            for stack in stacks:
                stack.check_alive()
            time.sleep(0.2)
    except Interrupted:
        return EXIT_OK
    finally:
        with _shielded():
            for stack in reversed(stacks):
                stack.stop()
            if stacks:
                out(f"stopped: {len(stacks)} vehicle(s), processes "
                    f"{', '.join(str(pid) for s in stacks for pid in s.pids)} ended")


# --------------------------------------------------------------------------- status
def cmd_status(args) -> int:
    from gcs.status import vehicle_status

    async def go():
        async with Vehicle(url_of(args), args.timeout) as v:
            return await vehicle_status(v)
    for line in run_async(go()).lines():
        out(line)
    return EXIT_OK


# --------------------------------------------------------------------------- param
def cmd_param(args) -> int:
    async def go():
        async with Vehicle(url_of(args), args.timeout) as v:
            if args.action == "get":
                p = await params.get(v, args.name)
                out(f"{p.name} {p.text()}")
            elif args.action == "set":
                old, new = await params.set_value(v, args.name, args.value)
                out(f"{new.name} {old.text()} -> {new.text()}")
            elif args.action == "list":
                values = await params.list_all(v)
                pat = args.pattern.upper()
                shown = [p for n, p in values.items()
                         if not pat or pat in n or fnmatch.fnmatch(n, pat)]
                w = max((len(p.name) for p in shown), default=0)
                for p in shown:
                    out(f"{p.name:<{w}}  {p.text():>12}  {'int' if p.is_int else 'float'}")
                out(f"{len(shown)} of {len(values)} parameters")
            elif args.action == "save":
                count = await params.save(v, args.file)
                out(f"saved {count} parameters to {args.file}")
            elif args.action == "load":
                changes, errors = await params.load(v, args.file)
                for old, new in changes:
                    out(f"{new.name} {old.text()} -> {new.text()}")
                out(f"loaded {args.file}: {len(changes)} changed")
                if errors:
                    raise params.ParamCommandError(
                        f"{len(errors)} parameter(s) not set: {'; '.join(errors)}")
    run_async(go())
    return EXIT_OK


# --------------------------------------------------------------------------- policy
def cmd_policy(args) -> int:
    if args.action == "set":
        navigators.resolve(args.name)  # a bad name fails before connecting

    async def go():
        async with Vehicle(url_of(args), args.timeout) as v:
            if args.action == "list":
                current = await navigators.active(v)
                out("   NAV_RACER  navigator")
                for i, name in navigators.registry().items():
                    out(f"{'*' if i == current else ' '}  {i:>9}  {name}")
                if current not in navigators.registry():
                    out(f"*  {current:>9}  not registered: the autopilot flies "
                        f"{navigators.name_of(current).split(' ')[0]}")
                return
            t0 = time.monotonic()
            old, new = await navigators.select(v, args.name)
            out(f"NAV_RACER {old} -> {new}: {navigators.name_of(new)}")
            if await v.telemetry.armed():  # in flight the switch is at once; show any notice
                reason = await v._reason_since(t0, "", keywords=("nav_racer", "navigator"),
                                               any_warning=False)
                if reason:
                    out(f"autopilot: {reason}")
    run_async(go())
    return EXIT_OK


# --------------------------------------------------------------------------- mission
def cmd_mission(args) -> int:
    from gcs.qgc_plan import write_plan
    from missions.course import load_course
    if args.action == "export":
        course = load_course(args.course)
        ms = gm.course_items(course)
        o = course.origin
        write_plan(args.plan, ms.items, ms.fence, (o.lat_deg, o.lon_deg, o.alt_m))
        out(f"wrote {args.plan}: {len(ms.items)} mission items, {len(ms.fence)} fence vertices "
            f"({course.name})")
        return EXIT_OK
    ms = gm.load_mission_source(args.source) if args.action == "upload" else None

    async def go():
        async with Vehicle(url_of(args), args.timeout) as v:
            if args.action == "upload":
                await gm.upload(v, ms)
                out(f"uploaded {len(ms.items)} mission items and {len(ms.fence)} fence vertices "
                    f"from {ms.source}")
            elif args.action == "clear":
                await gm.clear(v)
                out("cleared the mission and the fence")
                return
            items, fence = await gm.download(v)
            home = await _home(v)
            for line in gm.describe(items, fence, home):
                out(line)
            if args.action == "download" and args.plan is not None:
                write_plan(args.plan, items, fence, home)
                out(f"wrote {args.plan}")
    run_async(go())
    return EXIT_OK


async def _home(v: Vehicle) -> tuple[float, float, float]:
    import math
    from gcs.link import until

    async def known():
        h = await gm.home_of(v)
        return h if all(math.isfinite(x) for x in h) else None
    return await until(known, 10.0, "the vehicle's home position")


# --------------------------------------------------------------------------- race
def cmd_race(args) -> int:
    from gcs.race import RaceOptions
    if args.laps is not None and args.laps < 1:
        raise InputError(f"--laps must be at least 1, got {args.laps}")
    opts = RaceOptions(course=args.course, nav=args.nav, laps=args.laps, seed=args.seed,
                       speed=args.speed, airframe=args.airframe, ports=ports_of(args),
                       connect_url=args.connect, log_root=args.log_dir,
                       connect_timeout_s=args.timeout, ready_timeout_s=args.ready_timeout,
                       race_timeout_s=args.race_timeout,
                       free_ports_if_busy=all(x is None for x in (args.sim_port, args.api_port,
                                                                  args.gcs_port)))
    return _race_and_report(opts, args.report, args.plot)


def cmd_demo(args) -> int:
    from gcs.race import RaceOptions
    nav = navigators.best_available()
    out(f"mavrace demo: racing {DEFAULT_COURSE} with the {nav} navigator")
    opts = RaceOptions(course=DEFAULT_COURSE, nav=nav, seed=args.seed, speed=args.speed,
                       log_root=args.log_dir, start_stack=True)
    return _race_and_report(opts, "run", "run", demo=True)


def _race_and_report(opts, report_path, plot_path, demo: bool = False) -> int:
    from gcs.progress import ProgressDisplay
    from gcs.race import run_race
    from gcs.report import report_dict, result_table, write_report
    outcome = run_race(opts, ProgressDisplay())
    if report_path == "run":
        report_path = outcome.run_dir / "report.json"
        plot_path = outcome.run_dir / "race.png"
    if plot_path is not None:
        _race_plot(outcome, plot_path)
    data = report_dict(outcome, plot_path)
    out()
    out(result_table(data))
    if report_path is not None:
        write_report(report_path, data)
    if demo or report_path is not None or plot_path is not None:
        out()
    if report_path is not None:
        out(f"report: {report_path}")
    if plot_path is not None:
        out(f"plot:   {plot_path}")
    if outcome.run_dir is not None:
        out(f"logs:   {outcome.run_dir} (mavrace log plot {outcome.run_dir})")
    return EXIT_OK if data["completed"] else EXIT_NOT_COMPLETED


def _race_plot(outcome, path: Path) -> None:
    from gcs.plot import race_plot, read_truth_csv
    from gcs.report import samples_to_rows
    if outcome.truth_csv is not None:
        traj, source = read_truth_csv(outcome.truth_csv), "ground truth (SITL)"
    else:
        traj, source = np.array(samples_to_rows(outcome.samples)).reshape(-1, 5), \
            "estimate (telemetry)"
    v = outcome.verdict
    title = (f"{outcome.course.name}, {outcome.navigator}: "
             f"{'completed' if v.completed else 'not completed'}, gates {v.gates_passed}/"
             f"{v.gates_total}, collisions {v.collisions}"
             + (f", race {v.race_time_s:.2f} s" if v.race_time_s is not None else ""))
    race_plot(path, outcome.course, traj, title, source, outcome.events)


# --------------------------------------------------------------------------- log
def cmd_log(args) -> int:
    from gcs.plot import PlotError, log_plot
    from gcs.runs import describe_flight_log, find_flight_logs
    if args.action == "list":
        logs = find_flight_logs(args.dir)
        if not logs:
            out(f"no flight logs under {args.dir} (mavrace up/race write them there)")
            return EXIT_OK
        rows = [("directory", "course", "sim s", "rows", "navigator", "modes")]
        for lg in logs:
            rows.append((str(lg.directory), str(lg.info.get("course", "-")),
                         f"{lg.duration_s:.1f}" if lg.duration_s is not None else "-",
                         str(lg.rows), ",".join(lg.navigators) or "-",
                         " ".join(lg.modes) or "-"))
        w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
        for r in rows:
            out("  ".join(f"{c:<{w[i]}}" for i, c in enumerate(r[:-1])) + "  " + r[-1])
        return EXIT_OK
    if args.run is None:
        logs = find_flight_logs(args.dir)
        if not logs:
            raise PlotError(f"no flight logs under {args.dir}")
        directory = logs[-1].directory
    else:
        p = Path(args.run)
        if p.is_file():
            p = p.parent
        directory = p / "autopilot" if (p / "autopilot" / "flight.csv").exists() else p
        if not (directory / "flight.csv").exists():
            raise PlotError(f"{args.run}: no flight.csv there (nor in its autopilot/)")
    lg = describe_flight_log(directory)
    target = args.out or directory / "flight.png"
    stats = log_plot(target, directory / "flight.csv",
                     f"{lg.info.get('course', directory)}: flight log {directory}")
    rmse = stats["horizontal_rmse_m"]
    out(f"plot: {target} ({stats['rows']} rows"
        + (f", horizontal position RMSE {rmse:.3f} m" if rmse is not None else "") + ")")
    return EXIT_OK


__all__ = ["dispatch", "InputError", "Interrupted"]
