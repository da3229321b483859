"""MAVProxy (headless, driven with pexpect) against the endpoint: params load, mode, arm."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO, sitl_process
from test_mavlink_endpoint import _free_udp_port

pexpect = pytest.importorskip("pexpect")
MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")


@pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="MAVProxy not installed")
def test_mavproxy_params_mode_arm_disarm(tmp_path):
    gcs = _free_udp_port()
    with sitl_process() as (_, port):
        ap = subprocess.Popen([sys.executable, "-m", "autopilot.cli", "--sim",
                               f"tcp:127.0.0.1:{port}", "--gcs-api-port", str(_free_udp_port()),
                               "--gcs-port", str(gcs), "--gcs-local-ports", "0,0"], cwd=REPO,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        child = pexpect.spawn(sys.executable, [MAVPROXY, f"--master=udpin:127.0.0.1:{gcs}",
                                               "--state-basedir", str(tmp_path)],
                              cwd=str(tmp_path), encoding="utf-8", timeout=40)
        try:
            child.expect(r"Received \d+ parameters")
            child.sendline("param show MIS_TAKEOFF_ALT")
            child.expect(r"MIS_TAKEOFF_ALT\s+2\.5")
            child.sendline("mode POSCTL")
            child.expect("POSCTL")
            child.sendline("mode LOITER")
            child.expect("LOITER")
            for _ in range(20):  # until the estimator has converged and arming is allowed
                child.sendline("arm throttle")
                if child.expect([r"(?<!DIS)ARMED", "denied|Arming|not", pexpect.TIMEOUT], timeout=3) == 0:
                    break
            child.sendline("disarm")
            child.expect("DISARMED")
        finally:
            child.terminate(force=True)
            ap.terminate()
            ap.wait(timeout=10)
