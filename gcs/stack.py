"""Launch and tear down the simulated vehicle: ``mavrace-sitl`` and ``mavrace-autopilot`` as
child processes on loopback ports.

Instance ``N`` uses PX4 SITL's port layout (see README "Processes and ports"):

| port | what |
|---|---|
| TCP 4560+N | simulator (HIL, lockstep); camera at +40, referee JSON lines at +80 |
| UDP 14540+N | MAVLink API link (the autopilot sends here) |
| UDP 14550+N | MAVLink ground-station link (the autopilot sends here) |
| UDP 14580+N, 18570+N | the autopilot's own ends of those two links |

:class:`Stack` starts the pair, waits until both are up, and stops them: SIGTERM to the
autopilot, then to the simulator, SIGKILL after a grace period. The children are asked to die
with their parent (``PR_SET_PDEATHSIG``), so even a killed ``mavrace`` leaves no orphans.
Library code: errors are :class:`StackError`, nothing is printed here.
"""
from __future__ import annotations

import ctypes
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

SIM_PORT_BASE = 4560
CAMERA_OFFSET = 40
REFEREE_OFFSET = 80
API_PORT_BASE = 14540
GCS_PORT_BASE = 14550
LOCAL_PORT_BASES = (14580, 18570)
MAX_INSTANCES = 10  # 14540+N must stay below 14550


class StackError(RuntimeError):
    """The simulator or the autopilot could not be started (or died)."""


# --------------------------------------------------------------------------- ports
def tcp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    """Whether a listener could bind ``port`` now (with SO_REUSEADDR, as the SITL binds, so
    connections still in TIME_WAIT do not count)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def udp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_port_block() -> int:
    """A base port p with p, p+40 and p+80 free on loopback (TCP)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            p = s.getsockname()[1]
        if p + REFEREE_OFFSET > 65535:
            continue
        if all(tcp_port_free(q) for q in (p, p + CAMERA_OFFSET, p + REFEREE_OFFSET)):
            return p
    raise StackError("no free block of TCP ports on loopback")


@dataclass(frozen=True)
class Ports:
    """Every port one simulated vehicle uses. ``local`` are the autopilot's own UDP ports
    (0 = any)."""
    sim: int
    api: int
    gcs: int
    local: tuple[int, int]

    @property
    def camera(self) -> int:
        return self.sim + CAMERA_OFFSET

    @property
    def referee(self) -> int:
        return self.sim + REFEREE_OFFSET

    @classmethod
    def for_instance(cls, n: int) -> "Ports":
        if not 0 <= n < MAX_INSTANCES:
            raise StackError(f"instance must be in 0..{MAX_INSTANCES - 1}, got {n}")
        return cls(SIM_PORT_BASE + n, API_PORT_BASE + n, GCS_PORT_BASE + n,
                   (LOCAL_PORT_BASES[0] + n, LOCAL_PORT_BASES[1] + n))

    @classmethod
    def free(cls) -> "Ports":
        """Ports nobody uses now (for tests and for a second stack beside a running one)."""
        api = free_udp_port()
        gcs = free_udp_port()
        while gcs == api:
            gcs = free_udp_port()
        return cls(free_port_block(), api, gcs, (0, 0))

    def busy(self) -> list[str]:
        """The ports of this set that something else holds now."""
        out = [f"TCP {p}" for p in (self.sim, self.camera, self.referee) if not tcp_port_free(p)]
        out += [f"UDP {p}" for p in (*self.local,) if p and not udp_port_free(p)]
        return out


# --------------------------------------------------------------------------- config
@dataclass(frozen=True)
class StackConfig:
    """What to launch. ``course`` is a file or a shipped course name; ``speed`` 0 runs the
    lockstep as fast as both processes allow, K paces it to K times real time."""
    course: str = "circle8"
    airframe: str = "racer5"
    speed: float = 0.0
    seed: int = 0
    ports: Ports = field(default_factory=lambda: Ports.for_instance(0))
    log_dir: Path | None = None  # sitl/ and autopilot/ logs go below it
    duration_s: float | None = None  # SITL stops after this much sim time
    autopilot_args: tuple[str, ...] = ()  # e.g. ("--mission", "circle8", "--auto-race")
    params_file: Path | None = None

    def sitl_command(self) -> list[str]:
        cmd = [sys.executable, "-m", "sitl.cli", "--course", self.course, "--airframe",
               self.airframe, "--port", str(self.ports.sim), "--seed", str(self.seed),
               "--speed", f"{self.speed:g}"]
        if self.duration_s is not None:
            cmd += ["--duration", f"{self.duration_s:g}"]
        if self.log_dir is not None:
            cmd += ["--log", str(self.log_dir / "sitl")]
        return cmd

    def autopilot_command(self) -> list[str]:
        p = self.ports
        cmd = [sys.executable, "-m", "autopilot.cli", "--sim", f"tcp:127.0.0.1:{p.sim}",
               "--airframe", self.airframe, "--gcs-api-port", str(p.api), "--gcs-port",
               str(p.gcs), "--gcs-local-ports", f"{p.local[0]},{p.local[1]}"]
        if self.log_dir is not None:
            cmd += ["--log", str(self.log_dir / "autopilot")]
        if self.params_file is not None:
            cmd += ["--params-file", str(self.params_file)]
        return cmd + list(self.autopilot_args)


# --------------------------------------------------------------------------- processes
try:  # loaded here, not in the child: a dlopen between fork and exec could deadlock
    _PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") \
        else None
except (OSError, AttributeError):  # pragma: no cover - not Linux
    _PRCTL = None
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    _PRCTL(PR_SET_PDEATHSIG, int(signal.SIGTERM))


def spawn(cmd: list[str], cwd: Path | None = None,
          stdout=subprocess.DEVNULL) -> subprocess.Popen:
    """A child in its own session (a terminal's Ctrl-C reaches only us, and we stop it in
    order) that gets SIGTERM if we die. Its stderr goes to an unnamed temporary file (a pipe
    nobody reads would fill up and stall it); :func:`stderr_tail` reads it back. Call it from
    the main thread: the death signal follows the thread that forked."""
    kw = {"preexec_fn": _die_with_parent} if _PRCTL is not None else {}
    err = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=stdout, stderr=err, text=True,
                            start_new_session=True, **kw)
    proc.stderr_file = err  # type: ignore[attr-defined]
    return proc


def stop_process(proc: subprocess.Popen | None, timeout_s: float = 10.0) -> int | None:
    """SIGTERM, then SIGKILL after ``timeout_s``; returns the exit code."""
    if proc is None:
        return None
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def stderr_tail(proc: subprocess.Popen) -> str:
    """The last line the child wrote to stderr (or its exit code)."""
    f = getattr(proc, "stderr_file", None)
    try:
        f.seek(0)
        text = f.read()
    except (AttributeError, OSError, ValueError):
        text = ""
    lines = [x for x in (text or "").strip().splitlines() if x.strip()]
    return lines[-1] if lines else f"exit code {proc.returncode}"


class Stack:
    """One simulator and one autopilot process. Use as a context manager or call
    :meth:`start` and :meth:`stop`."""

    def __init__(self, config: StackConfig, cwd: Path | None = None):
        self.config = config
        self.cwd = cwd
        self.sitl: subprocess.Popen | None = None
        self.autopilot: subprocess.Popen | None = None

    @property
    def ports(self) -> Ports:
        return self.config.ports

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in (self.sitl, self.autopilot) if p is not None]

    def start(self, timeout_s: float = 30.0, autopilot_stdout=subprocess.DEVNULL) -> "Stack":
        """Start the simulator, wait for its referee port, then start the autopilot."""
        self.start_sitl(timeout_s)
        self.start_autopilot(autopilot_stdout)
        return self

    def start_sitl(self, timeout_s: float = 30.0) -> None:
        """The simulator alone, up to its referee port accepting (a caller that wants every
        referee event connects now, before the flyer starts)."""
        busy = self.ports.busy()
        if busy:
            raise StackError(f"cannot start the simulator: {', '.join(busy)} already in use "
                             "(is another mavrace stack running? try another --instance)")
        if self.config.log_dir is not None:
            self.config.log_dir.mkdir(parents=True, exist_ok=True)
        self.sitl = spawn(self.config.sitl_command(), self.cwd)
        try:
            self._await_tcp(self.ports.referee, self.sitl, "mavrace-sitl", timeout_s)
        except BaseException:
            self.stop()
            raise

    def start_autopilot(self, stdout=subprocess.DEVNULL) -> None:
        try:
            self.autopilot = spawn(self.config.autopilot_command(), self.cwd, stdout=stdout)
        except BaseException:
            self.stop()
            raise

    def _await_tcp(self, port: int, proc: subprocess.Popen, name: str, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while True:
            if proc.poll() is not None:
                raise StackError(f"{name} exited at start: {stderr_tail(proc)}")
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                    return
            except OSError:
                if time.monotonic() > deadline:
                    raise StackError(f"{name} did not open TCP {port} within {timeout_s:g} s")
                time.sleep(0.05)

    def check_alive(self) -> None:
        """Raise StackError when a child has exited."""
        for proc, name in ((self.sitl, "mavrace-sitl"), (self.autopilot, "mavrace-autopilot")):
            if proc is not None and proc.poll() is not None:
                raise StackError(f"{name} exited: {stderr_tail(proc)}")

    def stop(self, timeout_s: float = 10.0) -> None:
        """Autopilot first (it disconnects from the simulator), then the simulator, which
        then reports its result on the referee port."""
        stop_process(self.autopilot, timeout_s)
        stop_process(self.sitl, timeout_s)
        for p in (self.autopilot, self.sitl):
            f = getattr(p, "stderr_file", None)
            if f is not None:
                f.close()

    def stop_sitl(self, timeout_s: float = 10.0) -> int | None:
        return stop_process(self.sitl, timeout_s)

    def __enter__(self) -> "Stack":
        if self.sitl is None:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def with_ports(config: StackConfig, ports: Ports) -> StackConfig:
    return replace(config, ports=ports)
