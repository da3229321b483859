"""Shared fixtures: real SITL processes on free loopback ports."""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def free_port_block() -> int:
    from sitl.demo import free_port_block as f
    return f()


@contextmanager
def sitl_process(*args: str, log_dir: Path | None = None):
    """Start ``mavrace-sitl`` on a free port block; yields (process, sim_port)."""
    port = free_port_block()
    cmd = [sys.executable, "-m", "sitl.cli", "--port", str(port), *args]
    if log_dir is not None:
        cmd += ["--log", str(log_dir)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    try:
        deadline = time.monotonic() + 20
        while True:  # wait until the simulator port accepts
            if proc.poll() is not None:
                raise RuntimeError(f"SITL exited early: {proc.stderr.read().decode()}")
            try:
                with socket.create_connection(("127.0.0.1", port + 80), timeout=0.5):
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        yield proc, port
    finally:
        stop_process(proc)


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGTERM, then SIGKILL if it has not exited within ``timeout_s`` (the ground
    station's own teardown)."""
    from gcs.stack import stop_process as stop
    stop(proc, timeout_s)


def read_json_lines(sock: socket.socket, until_event: str, timeout_s: float = 30.0) -> list[dict]:
    sock.settimeout(timeout_s)
    buf, out = b"", []
    while True:
        chunk = sock.recv(65536)
        if not chunk:
            return out
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            ev = json.loads(line)
            out.append(ev)
            if ev.get("event") == until_event:
                return out


@pytest.fixture
def sitl():
    return sitl_process
