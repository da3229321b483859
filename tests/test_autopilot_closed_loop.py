"""Closed loop: the real autopilot (estimator on noisy sensors, cascade, commander, navigator)
flying the JSBSim SITL through the in-process runner. Figures are judged on ground truth."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.commander import FlightMode
from autopilot.control.airframes import airframe_params
from autopilot.messages import Setpoint, TrajectorySetpoint
from autopilot.params import ParamStore
from autopilot.runner import InProcessRunner, fly_race
from missions.course import load_course
from missions.frames import quat_to_euler
from sitl.airframe import load_airframe
from sitl.sim import SimConfig


def _airborne_runner(airframe: str, seed: int = 1, alt_m: float = 5.0) -> InProcessRunner:
    params = ParamStore(airframe_params(airframe))
    params.set("MIS_TAKEOFF_ALT", alt_m)
    r = InProcessRunner(load_course("circle8"), load_airframe(airframe), SimConfig(seed=seed),
                        params=params)
    ap = r.autopilot
    assert r.run_until(lambda: ap.status is not None and ap.status.armable
                       and ap.status.position_valid, 15)
    assert ap.arm().ok and ap.takeoff().ok
    assert r.run_until(lambda: ap.status.mode is FlightMode.AUTO_TAKEOFF, 1)
    assert r.run_until(lambda: ap.status.mode is FlightMode.AUTO_LOITER, 20)
    return r


def _sample(r: InProcessRunner, seconds: float, each=None) -> np.ndarray:
    """(time, n, e, d, roll, pitch, p, q, r) of the true state and the estimated (n, e, d)
    at every cycle."""
    rows = []
    end = r.sim.time_us + int(seconds * 1e6)
    while r.sim.time_us < end:
        if each is not None:
            each(r)
        r.step()
        s = r.sim.state
        roll, pitch, _ = quat_to_euler(s.quat_wxyz)
        rows.append((s.time_us / 1e6, *s.position_ned_m, roll, pitch, *s.rates_frd_radps,
                     *r.autopilot.estimate.position_ned_m))
    return np.array(rows)


@pytest.mark.parametrize("airframe", ["racer5", "camquad"])
def test_hover_20s_at_5m_and_10m_step(airframe):
    r = _airborne_runner(airframe)
    ap = r.autopilot
    _sample(r, 3.0)  # settle after the take-off
    hold = ap.setpoint.trajectory.position_ned_m.copy()
    assert hold[2] - ap.home_ned_m[2] == pytest.approx(-5.0, abs=0.5)  # NAV_ACC_RAD
    h = _sample(r, 20.0)
    # Position error of the hover, two ways: the autopilot's own (estimate vs setpoint: the
    # control loop's tracking) and on ground truth about its mean (steadiness of the real
    # vehicle; the constant offset between the two frames is the estimator's bias, reported
    # by tests/test_estimator.py and docs/results.md).
    for err in (h[:, 9:12] - hold, h[:, 1:4] - h[:, 1:4].mean(axis=0)):
        rms_h = math.sqrt(np.mean(err[:, 0] ** 2 + err[:, 1] ** 2))
        rms_v = math.sqrt(np.mean(err[:, 2] ** 2))
        assert rms_h < 0.2 and rms_v < 0.2, (rms_h, rms_v)
    # No oscillation in the attitude or rate loops: small, noise-like attitude and rates.
    assert np.degrees(h[:, 4:6].std(axis=0)).max() < 1.5
    assert h[:, 6:9].std(axis=0).max() < 0.15

    # A 10 m step east in OFFBOARD position control.
    target = hold + np.array([0.0, 10.0, 0.0])
    sp = Setpoint(trajectory=TrajectorySetpoint(position_ned_m=target, yaw_rad=0.0))
    stream = lambda runner: runner.autopilot.set_offboard_setpoint(sp)  # noqa: E731
    _sample(r, 0.6, stream)  # the setpoint stream must exist before OFFBOARD
    assert ap.set_mode(FlightMode.OFFBOARD).ok
    s = _sample(r, 12.0, stream)
    east = s[:, 2] - hold[1]
    overshoot = (east.max() - 10.0) / 10.0
    assert overshoot < 0.10, overshoot
    assert abs(east[-250:].mean() - 10.0) < 0.2  # settled on target
    assert ap.status.mode is FlightMode.OFFBOARD


def test_waypoint_racer_flies_circle8_with_estimator_and_lands():
    out = fly_race(load_course("circle8"), load_airframe("racer5"), seed=4)
    res = out.result
    assert out.sequence_ok, out.sequence
    assert res["completed"] and res["gates_passed"] == 8 and res["collisions"] == 0
    assert res["fence_exits"] == 0
    assert 5.0 < res["race_time_s"] < 40.0
