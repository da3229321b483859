"""``mavrace up``: it starts the real SITL and autopilot, waits until the vehicle reports
healthy over MAVLink, and SIGTERM, Ctrl-C (SIGINT) or even SIGKILL of ``mavrace`` leaves no
process and no bound port behind."""
from __future__ import annotations

import re
import signal
import subprocess
import sys

import pytest

from conftest import REPO
from gcs.stack import Ports
from gcs_helpers import (LineReader, all_dead, link_args, pid_alive, ports_released,
                         processes_on_port)


def _up(tmp_path, ports: Ports, *extra: str):
    cmd = [sys.executable, "-m", "gcs.cli", "up", *link_args(ports), "--speed", "0",
           "--log-dir", str(tmp_path), *extra]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    return proc, LineReader(proc)


def _children(reader: LineReader) -> list[int]:
    return [int(x) for x in re.findall(r"pid (\d+)", "\n".join(reader.lines))]


def test_up_reports_healthy_and_ctrl_c_stops_cleanly(tmp_path):
    """Ctrl-C in a terminal is SIGINT to mavrace (its children run in their own session and
    are stopped by it, autopilot first). SIGTERM: test_up_two_instances."""
    sig = signal.SIGINT
    ports = Ports.free()
    proc, reader = _up(tmp_path, ports)
    try:
        reader.wait_for("ready:", 90)
        pids = _children(reader)
        assert len(pids) == 2 and all(pid_alive(p) for p in pids)
        assert "healthy" in reader.wait_for("ready:", 1)
        proc.send_signal(sig)
        assert proc.wait(timeout=30) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = reader.text()
    assert "stopped: 1 vehicle(s)" in text
    assert "Traceback" not in proc.stderr.read()
    assert all_dead(pids)
    assert processes_on_port(ports.sim) == []
    assert ports_released(ports)
    run_dirs = list(tmp_path.glob("*-circle8"))
    assert len(run_dirs) == 1 and (run_dirs[0] / "autopilot" / "flight.csv").exists()


def test_up_killed_hard_leaves_no_orphans(tmp_path):
    """SIGKILL gives mavrace no chance to clean up: the children die with it
    (PR_SET_PDEATHSIG) and release their ports."""
    ports = Ports.free()
    proc, reader = _up(tmp_path, ports)
    try:
        reader.wait_for("instance 0:", 60)
        pids = _children(reader)
        assert len(pids) == 2
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert ports_released(ports, timeout_s=20)
    assert all_dead(pids)


def test_up_two_instances(tmp_path):
    """--instances 2: instance N on 4560+N, MAVLink 14540+N / 14550+N (instances 8 and 9)."""
    sets = [Ports.for_instance(n) for n in (8, 9)]
    if not all(ports_released(p, timeout_s=0) for p in sets):
        pytest.skip("the ports of instances 8 and 9 are in use on this machine")
    cmd = [sys.executable, "-m", "gcs.cli", "up", "--instance", "8", "--instances", "2",
           "--speed", "0", "--course", "circle4", "--log-dir", str(tmp_path)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    reader = LineReader(proc)
    try:
        line = reader.wait_for("ready:", 120)
        assert "2 vehicle(s) on circle4 healthy" in line
        assert "simulator tcp:4568" in reader.text_so_far() and \
            "udp:14549 and udp:14559" in reader.text_so_far()
        pids = _children(reader)
        assert len(pids) == 4
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert all_dead(pids)
    assert all(ports_released(p) for p in sets)


def test_up_bad_course_is_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema: mavrace-course/1\nname: x\n")
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "up", "--course", str(bad)], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and str(bad) in r.stderr and "Traceback" not in r.stderr
