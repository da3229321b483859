"""The CNN detector's box rescorer: its features on painted masks, its forward pass against
torch's, the training command end to end on a tiny budget, and the committed checkpoint's
rescorer on fresh held-out frames."""
from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from autopilot.perception import cnn_detector as cd
from autopilot.perception.rescore import (FEATURE_NAMES, N_FEATURES, Rescorer, features,
                                          side_support)
from policy.detector import dataset as ds
from policy.detector import rescore as rs
from policy.detector.metrics import evaluate

F = {name: i for i, name in enumerate(FEATURE_NAMES)}


def _frame_mask(x0, y0, x1, y1, bar, shape=(240, 320)):
    """A square gate frame of bars ``bar`` px wide painted on an empty mask."""
    m = np.zeros(shape, np.uint8)
    m[y0:y1, x0:x1] = 255
    m[y0 + bar:y1 - bar, x0 + bar:x1 - bar] = 0
    return m


def test_a_gate_lines_all_four_sides_and_a_box_inside_its_opening_does_not():
    m = _frame_mask(100, 60, 200, 160, 10)
    sides, fill, centre = side_support(m, np.array([100.0, 60.0, 200.0, 160.0]))
    assert sides == [1.0, 1.0, 1.0, 1.0]
    assert fill == pytest.approx(1 - 80 * 80 / 100 ** 2) and centre == 0.0
    # a box between the frame and a gate seen through it: its top and left reach the bars,
    # its bottom and right hang in the opening
    sides, _, _ = side_support(m, np.array([105.0, 65.0, 170.0, 130.0]))
    assert sides[0] == 1.0 and sides[2] == 1.0
    assert sides[1] < 0.3 and sides[3] < 0.3
    # a side on the image border cannot be judged: it counts as lined
    sides, _, _ = side_support(np.zeros((240, 320), np.uint8), np.array([0.0, 0.0, 40.0, 240.0]))
    assert sides[0] == sides[1] == sides[2] == 1.0 and sides[3] == 0.0


def test_features_of_a_nested_pair_and_their_order():
    m = _frame_mask(100, 60, 200, 160, 10) | _frame_mask(135, 95, 165, 125, 3)
    boxes = np.array([[100.0, 60, 200, 160], [135, 95, 165, 125], [110, 70, 180, 150]])
    scores = np.array([0.9, 0.6, 0.7])
    f = features(m, boxes, scores, np.array([True, True, False]), np.array([True] * 3))
    assert f.shape == (3, N_FEATURES) and f.dtype == np.float32
    assert f[0, F["score_logit"]] == pytest.approx(np.log(9.0), rel=1e-5)
    assert f[0, F["boxes_inside"]] == 2 and f[1, F["boxes_inside"]] == 0
    assert f[1, F["inside_better"]] == pytest.approx(1.0)  # all of it inside gate 0's box
    assert f[0, F["iou_with_better"]] == 0.0 and f[0, F["rank"]] == 0.0
    assert f[1, F["rank"]] == pytest.approx(0.2) and f[2, F["rank"]] == pytest.approx(0.1)
    assert f[0, F["side1"]] == 1.0 and f[2, F["side1"]] < 0.5  # sides sorted, weakest first
    assert np.all(np.diff(f[:, F["side1"]:], axis=1) >= 0)
    assert features(m, np.zeros((0, 4)), np.zeros(0), np.zeros(0), np.zeros(0)).shape == \
        (0, N_FEATURES)


def test_numpy_forward_pass_is_torch_s():
    torch.manual_seed(3)
    net = torch.nn.Sequential(torch.nn.Linear(N_FEATURES, 8), torch.nn.ReLU(),
                              torch.nn.Linear(8, 8), torch.nn.ReLU(), torch.nn.Linear(8, 1))
    mean, std = np.random.default_rng(0).normal(size=(2, N_FEATURES))
    std = np.abs(std) + 0.5
    state = {"mean": mean.tolist(), "std": std.tolist(),
             "layers": [(m.weight.detach().numpy().tolist(), m.bias.detach().numpy().tolist())
                        for m in net if isinstance(m, torch.nn.Linear)]}
    x = np.random.default_rng(1).normal(size=(7, N_FEATURES)).astype(np.float32)
    want = torch.sigmoid(net(torch.tensor((x - mean) / std, dtype=torch.float32))[:, 0])
    np.testing.assert_allclose(Rescorer(state)(x), want.detach().numpy(), rtol=1e-5)
    with pytest.raises(ValueError, match="rescorer"):
        Rescorer({"mean": [0.0] * 3, "std": [1.0] * 3, "layers": [([[0.0] * 3], [0.0])]})
    with pytest.raises(ValueError, match="rescorer"):
        Rescorer({"layers": []})


@pytest.mark.skipif(not cd.DEFAULT_WEIGHTS.exists(), reason="no committed CNN weights")
def test_training_command_end_to_end(tmp_path):
    w = tmp_path / "gate.pt"
    shutil.copy(cd.DEFAULT_WEIGHTS, w)
    held = tmp_path / "heldout.npz"
    ds.save(held, ds.render_split("heldout", 6, seed_offset=77))
    assert rs.main(["--weights", str(w), "--frames", "24", "--seed-offset", "91",
                    "--epochs", "2", "--heldout", str(held)]) == 0
    assert not [p for p in tmp_path.iterdir() if "tmp" in p.name]  # renamed into place
    det = cd.CnnGateDetector(w)
    meta = det.meta["rescorer"]
    assert det.rescorer is not None and meta["frames"] == 24 and meta["seed_offset"] == 91
    assert len(meta["heldout"]["map50"]) == 2
    plain = cd.CnnGateDetector(w, rescore=False)
    assert plain.rescorer is None
    img = ds.load(held)["images"][0]
    a, b = det.detect(img, 0.05), plain.detect(img, 0.05)
    assert len(a) > 0 and [d.box_px.tolist() for d in a] == [d.box_px.tolist() for d in b]
    assert [d.score for d in a] != [d.score for d in b]
    # a checkpoint whose rescorer is damaged is refused with the file named
    ckpt = torch.load(w, weights_only=False)
    ckpt["meta"]["rescorer"]["mean"] = [0.0]
    torch.save(ckpt, tmp_path / "bad.pt")
    with pytest.raises(cd.DetectorError, match="bad.pt"):
        cd.CnnGateDetector(tmp_path / "bad.pt")
    assert rs.main(["--weights", str(tmp_path / "none.pt")]) == 2


@pytest.fixture(scope="module")
def fresh_heldout():
    return ds.render_split("heldout", 120, seed_offset=2026)


@pytest.mark.skipif(not cd.DEFAULT_WEIGHTS.exists(), reason="no committed CNN weights")
def test_committed_rescorer_ranks_fresh_heldout_boxes_better(fresh_heldout):
    data = fresh_heldout
    det, plain = cd.CnnGateDetector(), cd.CnnGateDetector(rescore=False)
    assert det.rescorer is not None
    with_r, without, gts = [], [], []
    for n in range(len(data["images"])):
        for d, out in ((det, with_r), (plain, without)):
            dd = d.detect(data["images"][n], 0.05)
            out.append((np.array([x.box_px for x in dd]).reshape(-1, 4),
                        np.array([x.score for x in dd])))
        sel = data["frame"] == n
        gts.append((data["boxes_px"][sel], data["ignore"][sel]))
    a, b = evaluate(with_r, gts), evaluate(without, gts)
    assert a.n_gt > 200
    assert a.map50_95 > b.map50_95 and a.map50 >= b.map50 - 0.005, (a, b)


def test_cli_names_a_missing_weights_file(tmp_path, capsys):
    from policy.cli import main
    assert main(["train", "rescorer", "--weights", str(tmp_path / "nothing.pt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nothing.pt" in err[0] and "Traceback" not in err[0]
