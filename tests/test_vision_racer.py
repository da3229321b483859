"""The vision racer of seeds 000/001: its pure parts (mask pooling, level view, Eq. 4, Eq. 6,
Eq. 1-3, yaw-centring), its per-course weights, and a real in-process flight through the first
gate of circle8 (SITL camera + autopilot)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from autopilot.navigator.vision_racer import (VisionRacer, approach_point, body_to_world,
                                              centring_yaw, course_key, online_path,
                                              rotate_yaw)
from autopilot.perception.gate_grid import (box_mask, corners_box, gate_corners_ned,
                                            level_corners, pool_grid, project_level)
from missions.frames import euler_to_quat
from policy.vision.actor import (ActorNet, OnlineLearner, load_actor, loss_o, online_target,
                                 save_actor)
from sitl.camera import CameraModel, project_points

CAM = CameraModel(320, 240, 90.0, (0.06, 0.0, -0.02), 20.0)  # racer5's RGB camera


# ------------------------------------------------------------------ mask and grid
def test_pool_grid_of_a_box_mask_is_the_cell_coverage():
    # cells are 64 x 48 px; the box covers cell (row 1, col 2) exactly, and half of (1, 3)
    mask = box_mask((128.0, 48.0, 224.0, 96.0), 320, 240)
    grid = pool_grid(mask).reshape(5, 5)
    assert grid[1, 2] == pytest.approx(1.0)
    assert grid[1, 3] == pytest.approx(0.5)
    assert grid.sum() == pytest.approx(1.5)
    assert mask.sum() == pytest.approx(96 * 48)


def test_pool_grid_handles_sizes_not_a_multiple_of_the_grid_and_clips_boxes():
    mask = box_mask((-50.0, -50.0, 400.0, 400.0), 33, 17)  # beyond the image: all ones
    assert np.allclose(pool_grid(mask), 1.0)
    assert pool_grid(box_mask((40.0, 40.0, 50.0, 50.0), 33, 17)).sum() == 0.0  # outside


def test_level_view_undoes_the_camera_pitch_and_the_vehicle_attitude():
    pos = np.array([4.0, 37.0, -3.3])
    q = euler_to_quat(0.15, -0.25, math.radians(-72.0))
    pts = np.array([[4.0, 27.0, -3.0], [5.0, 27.0, -4.0], [3.0, 28.0, -2.5]])
    uv, _ = project_points(CAM, pts, pos, q)
    cam_at_cg = CameraModel(320, 240, 90.0, (0.0, 0.0, 0.0), 20.0)
    uv0, _ = project_points(cam_at_cg, pts, pos, q)
    got = level_corners(uv0, cam_at_cg, q)
    want = project_level(pts, pos, math.radians(-72.0), cam_at_cg)
    assert np.allclose(got, want, atol=1e-6)
    assert level_corners(uv, CAM, q) is not None


# ------------------------------------------------------------------ Eq. 4 and Eq. 6
def test_eq4_rotates_by_yaw_about_the_origin():
    assert np.allclose(rotate_yaw((1.0, 0.0), math.pi / 2), [0.0, 1.0])
    assert np.allclose(rotate_yaw((2.0, 1.0), math.pi / 2, origin_xy=(1.0, 1.0)), [1.0, 2.0])
    v = rotate_yaw((3.0, 4.0), 0.7)
    assert np.linalg.norm(v) == pytest.approx(5.0)  # a rotation keeps lengths


def test_body_velocities_to_world():
    # forward at yaw 90 deg is east; right is south; up is -down
    assert np.allclose(body_to_world((0.0, 1.0, 0.0), math.pi / 2), [0.0, 1.0, 0.0], atol=1e-12)
    assert np.allclose(body_to_world((1.0, 0.0, 0.0), math.pi / 2), [-1.0, 0.0, 0.0],
                       atol=1e-12)
    assert np.allclose(body_to_world((0.0, 0.0, 1.0), 0.3), [0.0, 0.0, -1.0], atol=1e-12)


def test_eq6_approach_point():
    pos, gate = np.array([0.0, 0.0, -2.0]), np.array([10.0, -4.0, -3.0])
    assert np.allclose(approach_point(pos, gate, 0.0), pos)
    assert np.allclose(approach_point(pos, gate, 1.0), gate)
    assert np.allclose(approach_point(pos, gate, 0.5), [5.0, -2.0, -2.5])
    assert np.allclose(approach_point(pos, gate, 0.3), pos + 0.3 * (gate - pos))


# ------------------------------------------------------------------ Eq. 1-3
def test_online_targets_point_where_the_gate_went():
    prev = np.array([0.1, 0.5, 0.0])
    c = online_target(prev, np.array([240.0, 60.0]), (320, 240), 10.0, 9.0)
    assert c[0] == pytest.approx(0.1 + 80.0 / 320)  # gate right of centre: more right
    assert c[2] == pytest.approx(60.0 / 240)  # gate above centre: more up
    assert c[1] == pytest.approx(0.5 + 0.1)  # the distance shrank by 10 %: more forward
    assert np.all(online_target(np.ones(3), np.array([320.0, 0.0]), (320, 240), 5, 1) <= 1)


def test_an_adam_step_on_lo_reduces_the_loss_on_a_fixed_sample():
    torch.manual_seed(0)
    net = ActorNet()
    learner = OnlineLearner(net)
    grid = np.zeros(25, np.float32)
    grid[12] = 0.6
    assert not learner.observe(grid, net.act(grid), np.array([200.0, 100.0]), (320, 240), 8.0)
    assert learner.observe(grid, net.act(grid), np.array([200.0, 100.0]), (320, 240), 7.0)
    g = torch.as_tensor(np.stack([s[0] for s in learner.samples]))
    c = torch.as_tensor(np.stack([s[1] for s in learner.samples]).astype(np.float32))
    before = float(loss_o(net, g, c).detach())
    first = learner.step()
    after = float(loss_o(net, g, c).detach())
    assert first == pytest.approx(before)
    assert before > 0 and after < before
    assert learner.steps == 1 and not learner.samples and learner.step() is None


# ------------------------------------------------------------------ yaw-centring, f
def test_yaw_centring_turns_towards_the_side_the_gate_is_on():
    assert centring_yaw(0.2, 300.0, CAM) > 0.2  # gate at the right edge: yaw right (+)
    assert centring_yaw(0.2, 20.0, CAM) < 0.2
    assert centring_yaw(0.2, CAM.cx, CAM) == pytest.approx(0.2)
    # and it is the bearing of that column: after the turn the gate projects to the centre
    pos, yaw = np.zeros(3), 0.2
    gate = pos + 8.0 * np.array([math.cos(yaw + 0.6), math.sin(yaw + 0.6), 0.0])
    u = project_level(gate[None, :], pos, yaw, CAM)[0, 0]
    assert project_level(gate[None, :], pos, centring_yaw(yaw, u, CAM), CAM)[0, 0] == \
        pytest.approx(CAM.cx)


def test_the_committed_f_steers_towards_the_gate():
    net, meta = load_actor("policy/weights/vision/vision_f.pt")
    assert "pretrain" in meta["scheme"]
    for side in (-1.0, 1.0):
        corners = gate_corners_ned([6.0, 2.5 * side, -3.0], 0.0, 0.95, 0.95)
        box = corners_box(project_level(corners, np.array([0.0, 0.0, -3.0]), 0.0, CAM))
        out = net.act(pool_grid(box_mask(box, 320, 240)))
        assert np.sign(out[0]) == side and out[1] > 0.3
    corners = gate_corners_ned([8.0, 0.0, -3.0], 0.0, 0.95, 0.95)
    box = corners_box(project_level(corners, np.array([0.0, 0.0, -3.0]), 0.0, CAM))
    out = net.act(pool_grid(box_mask(box, 320, 240)))
    assert out[1] > 0.8 and abs(out[0]) < 0.2


def test_pretraining_smoke_run_learns(tmp_path):
    from policy.vision.pretrain import Args, pretrain
    _, short = pretrain(Args(samples=300, steps=5, seed=1), log=lambda *_: None)
    _, longer = pretrain(Args(samples=300, steps=120, seed=1), log=lambda *_: None)
    assert longer["val_mse"] < short["val_mse"]


# ------------------------------------------------------------------ per-course weights
def test_learned_f_is_kept_per_course_and_loaded_next_race(tmp_path, monkeypatch):
    from autopilot.control.airframes import airframe_params
    from autopilot.mission import race_mission_from_course
    from autopilot.params import ParamStore
    from missions.course import load_course
    monkeypatch.setenv("VIS_WEIGHTS_DIR", str(tmp_path))
    race = race_mission_from_course(load_course("circle8")).race
    other = race_mission_from_course(load_course("godrones")).race
    assert course_key(race) != course_key(other)
    params = ParamStore(airframe_params("racer5"))
    params.set("VIS_LEARN", 1)
    a = VisionRacer()
    a._bind(race, params)
    grid = np.full(25, 0.2, np.float32)
    a._learner.observe(grid, a._net.act(grid), np.array([250.0, 90.0]), (320, 240), 6.0)
    a._learner.observe(grid, a._net.act(grid), np.array([250.0, 90.0]), (320, 240), 5.0)
    a._save()
    assert online_path(race).exists() and not list(tmp_path.glob(".*.tmp"))
    params.set("VIS_LEARN", 2)
    b = VisionRacer()
    b._bind(race, params)
    assert b._learner is None
    assert np.allclose(b._net.act(grid), a._net.act(grid))
    save_actor(ActorNet(), tmp_path / "x.pt")  # a plain save round-trips
    assert load_actor(tmp_path / "x.pt")[0].hidden == 64


# ------------------------------------------------------------------ a real flight
def test_vision_racer_flies_through_the_first_gate_of_circle8():
    from autopilot.control.airframes import airframe_params
    from autopilot.params import ParamStore
    from autopilot.runner import fly_race
    from missions.course import load_course
    from sitl.airframe import load_airframe
    params = ParamStore(airframe_params("racer5"))
    params.set("NAV_RACER", 3)
    seen = {}

    def stop(r) -> bool:
        seen["nav"] = r.autopilot.racers.active or seen.get("nav")
        res = r.sim.referee.result()
        return res.gates_passed >= 1 or res.collisions > 0

    out = fly_race(load_course("circle8"), load_airframe("racer5"), seed=0, params=params,
                   max_sim_s=20.0, runner_hook=stop)
    assert out.result["gates_passed"] >= 1 and out.result["collisions"] == 0
    nav = seen["nav"]
    assert isinstance(nav, VisionRacer)
    assert nav.stats["fixes"] > 10 and nav.stats["vision_commands"] >= 1


def test_ga_cli_takes_the_vision_racer_by_name_and_its_genes_set_its_sections():
    from autopilot.control.airframes import airframe_params
    from autopilot.navigator.waypoint_racer import SectionParams
    from autopilot.params import ParamStore
    from policy.ga.cli import build_parser
    from policy.ga.tune import gene_params
    assert build_parser().parse_args(["--nav", "vision"]).nav == 3
    assert build_parser().parse_args(["--nav", "3"]).nav == 3
    params = ParamStore(airframe_params("racer5"))
    for name, value in gene_params(np.array([6.0, 9.0, 0.7, 4.0, 5.0, 1.1])).items():
        params.set(name, value)
    assert SectionParams.from_params(params, 1) == SectionParams(4.0, 5.0, 1.1)  # what the
    # vision racer flies section 1 with (vision_racer.VisionRacer.update)
