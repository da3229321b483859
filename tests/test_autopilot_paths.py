"""The autopilot over TCP against a SITL process, and the in-process runner: same flight."""
from __future__ import annotations

import subprocess
import sys

from conftest import REPO, sitl_process
from autopilot.runner import fly_race
from missions.course import load_course
from sitl.airframe import load_airframe
from sitl.sim import SimConfig


def test_socket_path_and_in_process_runner_fly_the_same_trajectory(tmp_path):
    seed = "3"
    with sitl_process("--course", "circle8", "--seed", seed, "--duration", "25",
                      log_dir=tmp_path / "sitl") as (proc, port):
        ap = subprocess.run(
            [sys.executable, "-m", "autopilot.cli", "--sim", f"tcp:127.0.0.1:{port}",
             "--mission", "circle8", "--auto-race", "--log", str(tmp_path / "socket")],
            cwd=REPO, capture_output=True, text=True, timeout=300)
        assert ap.returncode == 0, ap.stderr
        assert proc.wait(timeout=30) == 0
    fly_race(load_course("circle8"), load_airframe("racer5"), params=None,
             sim_config=SimConfig(seed=int(seed)), max_sim_s=25.0,
             log_dir=tmp_path / "inproc")
    socket_rows = (tmp_path / "socket" / "flight.csv").read_text().splitlines()
    inproc_rows = (tmp_path / "inproc" / "flight.csv").read_text().splitlines()
    n = min(len(socket_rows), len(inproc_rows))
    assert n > 1000  # 20+ s at 50 Hz
    assert socket_rows[:n] == inproc_rows[:n]
    # The flight got somewhere: armed, raced and through gates.
    assert any(",AUTO.MISSION," in row for row in inproc_rows)


def test_in_process_runner_hands_over_what_the_wire_would_carry():
    """Without framing (the default) and through MAVLink bytes: the same flight, bit for bit."""
    from autopilot.racing import RaceSequencer
    from autopilot.runner import InProcessRunner
    runs = []
    for wire in (False, True):
        r = InProcessRunner(load_course("circle8"), load_airframe("racer5"),
                            SimConfig(seed=5), wire=wire)
        seq = RaceSequencer(r.autopilot)
        while r.time_s < 8.0:
            r.step()
            seq.update(r.sim.time_us)
        st = r.out.state
        runs.append((st.position_ned_m.tolist(), st.velocity_ned_mps.tolist(),
                     r.autopilot.estimator.estimate().position_ned_m.tolist(), r.record.truth))
        r.close()
    assert runs[0] == runs[1]
    assert runs[0][0][2] < -1.0  # it took off
