"""The CNN gate detector: dataset labels against the camera model and the renderer, the
committed weights on freshly rendered held-out frames, the inference wrapper's interface, and a
tiny-budget training run end to end (dataset command, training command, loading)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.params import ParamStore
from autopilot.perception import cnn_detector
from autopilot.perception.cnn_detector import (DEFAULT_WEIGHTS, VIS_DETECTOR, CnnGateDetection,
                                               CnnGateDetector, gate_detector)
from autopilot.perception.gate_detector import GateDetection, detect_gates, gate_mask
from missions.course import load_course
from missions.frames import euler_to_quat
from policy.detector import dataset as ds
from policy.detector import train as tr
from policy.detector.metrics import evaluate
from sitl.camera import CameraModel, RgbRenderer
from sitl.world import World

# the committed weights' own boxes measured mAP@0.5 0.917 on the 1,500 held-out frames
# (docs/results.md) and 0.926 on the fresh 120 frames rendered here; the check allows a few
# points below that
MIN_MAP50 = 0.88


def _facing_pose(gate, dist_m: float):
    yaw = math.radians(gate.yaw_deg)
    c = np.array(gate.center_ned_m)
    return c - dist_m * np.array([math.cos(yaw), math.sin(yaw), 0.0]), euler_to_quat(0, 0, yaw)


def test_label_of_a_gate_straight_ahead_matches_the_pinhole_projection():
    course = load_course("s5")
    gate = course.gates[0]
    world = World(course)
    cam = CameraModel.rgb()
    pos, quat = _facing_pose(gate, 5.0)
    ids = ds.GateIdRenderer(world, cam).render_ids(pos, quat)
    lab = ds.label_frame(course, cam, ids, pos, quat)
    k = int(np.flatnonzero(lab.gate_index == 0)[0])
    half = gate.width_m / 2 + gate.thickness_m  # outer half-size of the square frame
    near_face = 5.0 - gate.thickness_m / 2
    expect_box = [160 - cam.fx * half / near_face, 120 - cam.fy * half / near_face,
                  160 + cam.fx * half / near_face, 120 + cam.fy * half / near_face]
    np.testing.assert_allclose(lab.boxes_px[k], expect_box, atol=1e-9)
    r = cam.fx * half / 5.0
    np.testing.assert_allclose(lab.corners_px[k], [[160 - r, 120 - r], [160 + r, 120 - r],
                                                   [160 + r, 120 + r], [160 - r, 120 + r]],
                               atol=1e-9)
    ro = cam.fx * (gate.width_m / 2) / 5.0
    np.testing.assert_allclose(lab.opening_px[k][0], [160 - ro, 120 - ro], atol=1e-9)
    assert lab.complete[k] and not lab.ignore[k]


def test_rendered_gate_pixels_lie_inside_their_label_boxes():
    data = ds.render_split("heldout", 40, seed_offset=11)
    n_checked = 0
    for n in range(40):
        img = data["images"][n]
        sel = data["frame"] == n
        boxes = data["boxes_px"][sel]
        inside = np.zeros(img.shape[:2], bool)
        rows, cols = np.mgrid[0:240, 0:320] + 0.5  # pixel centres
        for b in boxes:  # OpenCV also paints the pixels a polygon's outline crosses: 1 px slack
            inside |= (cols >= b[0] - 1.0) & (cols <= b[2] + 1.0) & (rows >= b[1] - 1.0) \
                & (rows <= b[3] + 1.0)
        orange = gate_mask(img) > 0
        assert not np.any(orange & ~inside), f"frame {n}: gate pixels outside every box"
        n_checked += int(orange.sum())
    assert n_checked > 1000


def test_id_render_counts_the_pixels_of_each_gate():
    course = load_course("s5")
    world = World(course)
    cam = CameraModel.rgb()
    pos, quat = _facing_pose(course.gates[0], 4.0)
    ids = ds.GateIdRenderer(world, cam).render_ids(pos, quat)
    img = RgbRenderer(world, cam).render(pos, quat)
    orange = gate_mask(img) > 0
    gates = (ids > 0) & (ids < 255)
    assert np.array_equal(gates, orange)  # the same painter, pixel for pixel
    assert (ids == 1).sum() > 1000 and set(np.unique(ids)) == {0, 1, 2}  # gate 1 is in view


@pytest.fixture(scope="module")
def fresh_heldout():
    return ds.render_split("heldout", 120, seed_offset=2026)


@pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="no committed CNN weights")
def test_committed_cnn_reaches_its_map_on_fresh_heldout_frames(fresh_heldout):
    det = CnnGateDetector()
    data = fresh_heldout
    dets, gts = [], []
    for n in range(len(data["images"])):
        r = det.raw(data["images"][n], 0.05)
        dets.append((r["boxes"], r["scores"]))
        sel = data["frame"] == n
        gts.append((data["boxes_px"][sel], data["ignore"][sel]))
    score = evaluate(dets, gts)
    assert score.n_gt > 200
    assert score.map50 >= MIN_MAP50, score


@pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="no committed CNN weights")
def test_wrapper_returns_the_classical_records_and_the_parameter_picks(fresh_heldout):
    det = CnnGateDetector()
    img = fresh_heldout["images"][0]
    out = det.detect(img)
    assert all(isinstance(d, CnnGateDetection) and isinstance(d, GateDetection) for d in out)
    assert [d.area_px for d in out] == sorted((d.area_px for d in out), reverse=True)
    for d in out:
        assert d.corners_px.shape == (4, 2) and 0.0 < d.score <= 1.0
        assert d.center_px.shape == (2,)
    assert gate_detector(ParamStore()) is detect_gates  # classical by default
    cnn = gate_detector(ParamStore({VIS_DETECTOR: 1}))
    assert len(cnn(img)) == len(out)
    assert len(cnn_detector.detect_gates(img)) == len(out)
    with pytest.raises(ValueError):
        det.detect(np.zeros((120, 160, 3), np.uint8))


def test_missing_weights_raise_a_typed_error(tmp_path):
    with pytest.raises(cnn_detector.DetectorError):
        CnnGateDetector(tmp_path / "none.pt")


def test_tiny_training_run_end_to_end(tmp_path):
    assert ds.main(["--out", str(tmp_path), "--frames", "24", "--split", "train"]) == 0
    assert ds.main(["--out", str(tmp_path), "--frames", "8", "--split", "heldout"]) == 0
    save = tmp_path / "gate.pt"
    assert tr.main(["--data", str(tmp_path), "--steps", "3", "--batch-size", "4",
                    "--time-budget-s", "0", "--save", str(save)]) == 0
    det = CnnGateDetector(save)
    assert det.meta["steps"] == 3 and "heldout" in det.meta
    out = det.detect(ds.load(tmp_path / "heldout.npz")["images"][0], 0.01)
    assert isinstance(out, list)
    assert tr.main(["--data", str(tmp_path / "nothing")]) == 2
    # a second stage with a full-resolution stem, started from the downsampling model
    save2 = tmp_path / "gate_full.pt"
    assert tr.main(["--data", str(tmp_path), "--steps", "2", "--batch-size", "4",
                    "--time-budget-s", "0", "--full-res", "8", "--init", str(save),
                    "--save", str(save2)]) == 0
    det2 = CnnGateDetector(save2)
    assert det2.model.full_res == 8 and det2.meta["init_meta"]["steps"] == 3
    assert isinstance(det2.detect(ds.load(tmp_path / "heldout.npz")["images"][0], 0.01), list)


def test_full_resolution_stem_starts_as_the_area_average():
    import torch
    from policy.detector.model import GateNet, to_input
    half = GateNet()
    full = GateNet(full_res=8)
    tr.init_from(full, half.state_dict())
    np.testing.assert_array_equal(full.stem[0][0].weight[:, :3].detach(),
                                  half.stem[0][0].weight.detach())
    assert float(full.stem[0][0].weight[:, 3:].detach().abs().sum()) == 0.0  # new channels unread
    img = np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    x = torch.from_numpy(img).permute(2, 0, 1)[None].float() / 255.0 - 0.5
    conv = full.full[0](x)[0, :3].detach().numpy()  # before its BatchNorm
    avg = to_input(img).astype(float).transpose(2, 0, 1) / 255.0 - 0.5
    np.testing.assert_allclose(conv, avg, atol=2e-3)  # to_input rounds to uint8


def test_box_nms_keeps_a_second_gate_one_cell_away():
    import torch
    from policy.detector.model import N_OUT, decode, grid_shapes
    outs = [torch.full((1, N_OUT, r, c), -8.0) for r, c in grid_shapes()]
    for o in outs:
        o[:, 1:] = 0.0  # centre offsets 0, size one cell (log 0)
    # two 16-px gates whose centres fall in neighbouring stride-8 cells
    outs[0][0, 0, 10, 10], outs[0][0, 0, 10, 12] = 3.0, 2.0
    outs[0][0, 3:5, 10, [10, 12]] = float(np.log(2.0))
    outs[0][0, 0, 10, 11] = 2.5  # the ridge between them: the first gate's box again
    outs[0][0, 1, 10, 11], outs[0][0, 3:5, 10, 11] = -1.0, float(np.log(2.0))
    assert len(decode(outs, peak_window=3, nms_iou=0.6)[0]["boxes"]) == 1  # CenterNet peaks
    boxes = decode(outs)[0]["boxes"]  # every cell, box NMS at IoU 0.5
    assert len(boxes) == 2
    np.testing.assert_allclose(sorted(boxes[:, 0]), [72.0, 88.0])


def test_soft_nms_lowers_an_overlapping_box_and_drops_a_duplicate():
    from policy.detector.model import soft_nms
    boxes = np.array([[0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 10.0, 9.0],  # IoU 0.9: dropped
                      [5.0, 0.0, 15.0, 10.0],  # IoU 1/3 with the first: score x 2/3
                      [50.0, 50.0, 60.0, 60.0]])  # apart: untouched
    keep, scores = soft_nms(boxes, np.array([0.9, 0.8, 0.75, 0.6]))
    assert keep.tolist() == [0, 3, 2]
    np.testing.assert_allclose(scores, [0.9, 0.6, 0.75 * (1 - 1 / 3)])


def test_box_snaps_to_the_gate_pixels_and_keeps_hidden_edges():
    mask = np.zeros((240, 320), np.uint8)
    mask[100:140, 50:90] = 255
    mask[110:130, 60:80] = 0  # a square gate frame, pixels 50..89 x 100..139
    snapped = cnn_detector.snap_box(mask, np.array([48.5, 101.0, 91.5, 138.0]))
    np.testing.assert_allclose(snapped, [50.5, 100.5, 89.5, 139.5])  # half a pixel inside
    # the right part hidden: the right edge keeps the network's guess
    hidden = mask.copy()
    hidden[:, 80:] = 0
    snapped = cnn_detector.snap_box(hidden, np.array([48.5, 101.0, 91.5, 138.0]))
    np.testing.assert_allclose(snapped, [50.5, 100.5, 91.5, 139.5])
    # nothing of the gate's colour in the window: unchanged
    box = np.array([200.0, 20.0, 230.0, 50.0])
    np.testing.assert_array_equal(cnn_detector.snap_box(mask, box), box)


def test_encoded_targets_put_each_gate_on_its_level():
    boxes = np.array([[10.0, 10.0, 30.0, 30.0], [100.0, 50.0, 170.0, 120.0],
                      [0.0, 0.0, 320.0, 200.0]])
    corners = np.stack([np.array([[b[0], b[1]], [b[2], b[1]], [b[2], b[3]], [b[0], b[3]]])
                        for b in boxes])
    lv = tr.encode(boxes, np.zeros(3, bool), corners, np.array([True, True, False]),
                   np.array([50, 50, 50]))
    assert [int((L["heat"] == 1.0).sum()) for L in lv] == [1, 1, 1]  # one centre per level
    assert lv[0]["heat"][2, 2] == 1.0  # centre (20, 20) in 8-px cells
    assert lv[0]["reg"][0, 2, 2] == pytest.approx(0.5)
    assert [int(L["reg_mask"].sum()) for L in lv] == [1, 1, 1]  # regressed at the centre only
    assert lv[1]["reg"][2, 5, 8] == pytest.approx(math.log(70 / 16))
    np.testing.assert_allclose(lv[1]["reg"][4:6, 5, 8], [-0.5, -0.5])  # TL corner, in box sizes
    assert lv[2]["corner_mask"].sum() == 0  # clipped gate: no corner targets


def test_neighbour_cells_learn_the_same_box_unless_another_gate_owns_them():
    boxes = np.array([[10.0, 10.0, 30.0, 30.0], [26.0, 10.0, 46.0, 30.0]])  # centres 2 cells apart
    corners = np.stack([np.array([[b[0], b[1]], [b[2], b[1]], [b[2], b[3]], [b[0], b[3]]])
                        for b in boxes])
    lv = tr.encode(boxes, np.zeros(2, bool), corners, np.ones(2, bool), np.array([50, 60]),
                   neighbours=0.5)[0]
    assert lv["reg_mask"][2, 2] == 1.0 and lv["reg_mask"][2, 4] == 1.0  # the two centres
    assert lv["reg_mask"].sum() == 2 + 13 * 0.5  # the 3 x 5 cells round them, centres 1
    # a neighbour's offset points back to its gate's centre (20, 20) in cells of 8 px
    assert lv["reg"][0, 2, 1] == pytest.approx(20 / 8 - 1)
    assert lv["reg"][1, 1, 2] == pytest.approx(20 / 8 - 1)
    np.testing.assert_allclose(lv["reg"][2:, 3, 1], lv["reg"][2:, 2, 2])  # same size, corners
    # the shared column between them goes to the more visible gate (the second)
    assert lv["reg"][0, 2, 3] == pytest.approx(36 / 8 - 3)
    assert tr.encode(boxes, np.zeros(2, bool), corners, np.ones(2, bool),
                     np.array([50, 60]))[0]["reg_mask"].sum() == 2  # default: centres only


def test_corner_refinement_snaps_to_the_rendered_gate():
    course = load_course("s5")
    world = World(course)
    cam = CameraModel.rgb()
    pos, quat = _facing_pose(course.gates[0], 5.0)
    img = RgbRenderer(world, cam).render(pos, quat)
    lab = ds.label_frame(course, cam, ds.GateIdRenderer(world, cam).render_ids(pos, quat),
                         pos, quat)
    k = int(np.flatnonzero(lab.gate_index == 0)[0])
    rough = lab.boxes_px[k] + np.array([-2.0, 1.5, 2.5, -1.0])  # a CNN box a few px off
    fit = cnn_detector.refine_in_box(img, rough)
    assert fit is not None and fit.opening_px is not None
    assert np.abs(fit.corners_px - lab.corners_px[k]).max() < 1.0
    assert np.abs(fit.opening_px - lab.opening_px[k]).max() <= 1.0  # contour pixel steps
    # a box that does not frame the gate is not refined
    assert cnn_detector.refine_in_box(img, np.array([10.0, 10.0, 60.0, 60.0])) is None
