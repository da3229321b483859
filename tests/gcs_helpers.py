"""Helpers of the ``mavrace`` tests: run the real command, pick free ports, check teardown."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

from conftest import REPO
from gcs.stack import Ports, tcp_port_free, udp_port_free


def mavrace(*args: str, timeout_s: float = 240.0, cwd=REPO) -> subprocess.CompletedProcess:
    """``mavrace ARGS`` as its own process, as a user runs it."""
    return subprocess.run([sys.executable, "-m", "gcs.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout_s)


def link_args(ports: Ports) -> list[str]:
    return ["--sim-port", str(ports.sim), "--api-port", str(ports.api), "--gcs-port",
            str(ports.gcs)]


def ports_released(ports: Ports, timeout_s: float = 10.0) -> bool:
    """Every TCP and UDP port of ``ports`` can be bound again (waits a little)."""
    deadline = time.monotonic() + timeout_s
    while True:
        ok = all(tcp_port_free(p) for p in (ports.sim, ports.camera, ports.referee)) and \
            all(udp_port_free(p) for p in (ports.api, ports.gcs))
        if ok or time.monotonic() > deadline:
            return ok
        time.sleep(0.1)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie is dead for our purpose
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def all_dead(pids, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while any(pid_alive(p) for p in pids):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def processes_on_port(port: int) -> list[str]:
    """Command lines of processes started with ``--port P`` / ``tcp:127.0.0.1:P``."""
    out = subprocess.run(["pgrep", "-af", f"(--port {port}|tcp:127.0.0.1:{port})( |$)"],
                         capture_output=True, text=True).stdout
    return [x for x in out.splitlines() if "pgrep" not in x]


class LineReader:
    """Collects a process's stdout lines on a thread; :meth:`wait_for` a line with a text."""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_for(self, needle: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for line in self.lines:
                    if needle in line:
                        return line
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._t.is_alive()):
                    raise AssertionError(f"no line with {needle!r} within {timeout_s} s; got:\n"
                                         + "\n".join(self.lines))
                self._cond.wait(min(left, 0.2))

    def text_so_far(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def text(self) -> str:
        """Everything, once the process has closed its stdout."""
        self._t.join(timeout=10)
        return self.text_so_far()
