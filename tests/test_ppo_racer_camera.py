"""The PPO racer's use of the camera and its finish (autopilot/navigator/ppo_racer.py): the
first gate located before the policy flies, the correction carried to the gates not seen,
the stop point after the finish (inside the fence, above the gates), and a full race with
landing on circle8, judged by the referee on ground truth."""
from __future__ import annotations

import numpy as np

from autopilot.control.airframes import airframe_params
from autopilot.mission import race_mission_from_course
from autopilot.navigator.base import NavContext
from autopilot.navigator.ppo_racer import BRAKE_MPS2, CLEAR_M, FENCE_MARGIN_M, PpoRacer
from autopilot.params import ParamStore
from autopilot.racing import RaceSequencer
from autopilot.runner import InProcessRunner
from missions.course import Fence, load_course
from sitl.airframe import load_airframe
from sitl.sim import SimConfig


def test_stop_point_brakes_climbs_and_stays_inside_the_fence():
    course = load_course("circle8")
    mission = race_mission_from_course(course)
    nav = PpoRacer()
    nav._bind(mission.race)
    params = ParamStore(airframe_params("racer5"))
    top = min(g.position_ned_m[2] - g.height_m / 2 for g in mission.race.gates)
    ctx = NavContext(mission=mission, home_ned_m=np.zeros(3), params=params)
    # no fence: where braking at BRAKE_MPS2 ends, CLEAR_M above the highest top bar
    stop = nav._stop_point(np.array([0.0, 0.0, -2.5]), np.array([20.0, 0.0, 1.0]), ctx)
    np.testing.assert_allclose(stop[:2], [400.0 / (2 * BRAKE_MPS2), 0.0])
    assert stop[2] <= top - CLEAR_M
    # a fence 10 m ahead: pulled back along the way to FENCE_MARGIN_M inside it
    fence = Fence(polygon_ne_m=((-30.0, -30.0), (-30.0, 30.0), (10.0, 30.0), (10.0, -30.0)),
                  min_alt_m=0.0, max_alt_m=15.0)
    ctx = NavContext(mission=mission, home_ned_m=np.zeros(3), params=params, fence=fence)
    stop = nav._stop_point(np.array([0.0, 0.0, -2.5]), np.array([20.0, 0.0, 0.0]), ctx)
    assert abs(stop[0] - (10.0 - FENCE_MARGIN_M)) < 0.05 and abs(stop[1]) < 1e-9
    assert stop[2] <= top - CLEAR_M


def test_full_race_looks_first_flies_clean_stops_and_lands():
    """circle8, seed 0: the racer holds until the camera has located gate 0, flies every gate
    without a collision, reports the mission complete only once stopped, and lands."""
    params = ParamStore(airframe_params("racer5"))
    params.set("NAV_RACER", 1)
    course = load_course("circle8")
    r = InProcessRunner(course, load_airframe("racer5"), SimConfig(seed=0), params=params)
    seq = RaceSequencer(r.autopilot)
    first_flown = offset_then = None
    complete_speed = None
    try:
        while not seq.done and r.time_s < 60.0:
            r.step()
            seq.update(r.sim.time_us)
            nav = r.autopilot.racers.active
            if not isinstance(nav, PpoRacer) or nav._refiner is None:
                continue
            if first_flown is None and nav._launched:
                first_flown = nav._refiner.observations[0]
                # the estimate's offset from the truth when the policy starts
                offset_then = r.autopilot.estimate.position_ned_m - r.sim.state.position_ned_m
                refined = [np.array([g.north_m, g.east_m, g.down_m]) for g in nav._gates]
            if complete_speed is None and nav.progress().finished:
                complete_speed = float(np.linalg.norm(r.sim.state.velocity_ned_mps))
        res = r.sim.referee.result()
    finally:
        r.close()
    assert first_flown is not None and first_flown >= 3  # gate 0 located before flying
    # Every gate moved by the camera toward where the estimate's frame puts it: the
    # correction is nearer the estimate's own offset than no correction at all.
    mapped = [np.array(g.position_ned_m) for g in race_mission_from_course(course).race.gates]
    corr = refined[1] - mapped[1]
    assert np.linalg.norm(corr - offset_then) < np.linalg.norm(offset_then)
    assert res.gates_passed == res.gates_total == 8 and res.collisions == 0, res
    assert complete_speed is not None and complete_speed < 1.5  # complete once stopped
    assert seq.phase.name == "DONE", seq.summary()  # landed and disarmed


def test_eval_sitl_command_writes_seed_002s_measures(tmp_path, capsys):
    """``mavrace eval ppo --sitl``: races through the autopilot and SITL, the JSON has the
    keys the vectorized evaluation writes; a bad checkpoint is one clear error."""
    import json

    from policy.cli import main
    out = tmp_path / "sitl.json"
    assert main(["eval", "ppo", "--course", "circle8", "--sitl", "--episodes", "1",
                 "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["mode"] == "sitl" and data["episodes"] == 1
    assert data["completion_rate"] == 1.0 and data["mean_gates_passed"] == 8
    assert 4.0 < data["mean_race_time_s"] < 9.0  # lift-off to the last gate
    assert "| circle8 | 1/1 |" in capsys.readouterr().out
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["eval", "ppo", "--course", "circle8", "--sitl", "--checkpoint", str(bad)]) == 2
    assert "bad.pt" in capsys.readouterr().err


def test_param_assignments_of_the_evaluation_commands():
    """``--param NAME=VALUE`` of autopilot.evaluate, policy.sitl_races and the vision
    evaluation: one parser, one error naming the item."""
    import pytest

    from autopilot.params import ParamError, parse_assignments
    assert parse_assignments(["EKF2_GPS_V_GATE=8", " RACE_VEL_MAX = 5.5"]) == {
        "EKF2_GPS_V_GATE": 8.0, "RACE_VEL_MAX": 5.5}
    for bad in ("RACE_VEL_MAX", "=3", "RACE_VEL_MAX=fast"):
        with pytest.raises(ParamError, match=repr(bad).replace("'", ".")):
            parse_assignments([bad])
