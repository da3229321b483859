"""``mavrace`` where no vehicle is needed or none answers: .plan conversion, bad input, an
unreachable vehicle, and the forwarding of ``train``/``eval`` to the policy package."""
from __future__ import annotations

import json
import math

import pytest

from autopilot.mavlink.missions import FENCE
from conftest import REPO
from gcs import mission as gm
from gcs.qgc_plan import PlanError, items_from_plan, plan_from_items, read_plan
from gcs.stack import free_udp_port
from gcs_helpers import mavrace
from missions.course import load_course, shipped_courses


@pytest.mark.parametrize("path", shipped_courses(), ids=lambda p: p.stem)
def test_plan_round_trip_keeps_every_item(path):
    """Course -> items -> .plan JSON text -> items: identical, including NaN params, the
    DO_JUMP of the laps and the fence's altitude band."""
    course = load_course(path)
    ms = gm.course_items(course)
    o = course.origin
    doc = json.loads(json.dumps(plan_from_items(ms.items, ms.fence,
                                                (o.lat_deg, o.lon_deg, o.alt_m))))
    assert doc["mission"]["plannedHomePosition"] == [o.lat_deg, o.lon_deg, o.alt_m]
    items, fence = items_from_plan(doc)
    assert items == ms.items and fence == ms.fence
    if course.laps > 1:
        jump = doc["mission"]["items"][-1]
        assert jump["command"] == 177 and jump["params"][0] == 1  # doJumpId of gate 0
    if fence:
        assert fence[0].mission_type == FENCE
        assert doc["geoFence"]["polygons"][0]["inclusion"] is True


def test_plan_written_by_qgc_without_band_or_int_frames():
    """A QGC-style plan: relative-altitude items (frame 3), fence without a band."""
    doc = {"fileType": "Plan", "version": 1,
           "mission": {"items": [
               {"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True,
                "doJumpId": 1, "params": [0, 1.0, 0, None, 47.3977, 8.5456, 5.0]}]},
           "geoFence": {"polygons": [{"inclusion": True, "polygon": [
               [47.3976, 8.5454], [47.3979, 8.5454], [47.3979, 8.5458]]}]}}
    items, fence = items_from_plan(doc)
    assert items[0].frame == 6 and math.isnan(items[0].param4) and items[0].z == 5.0
    assert items[0].x == 473977000 and items[0].current == 1
    assert len(fence) == 3 and (fence[0].param3, fence[0].param4) == (0.0, 0.0)


@pytest.mark.parametrize("doc, needle", [
    ({"fileType": "Mission"}, "not a QGroundControl plan"),
    ({"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem"}]}}, "only SimpleItem"),
    ({"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "command": 16,
                                                 "frame": 3, "params": [0, 0]}]}},
     "params must be a list of 7"),
    ({"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "command": 177,
                                                 "frame": 2, "doJumpId": 1,
                                                 "params": [9, 1, 0, 0, 0, 0, 0]}]}},
     "DO_JUMP to unknown doJumpId"),
    ({"fileType": "Plan", "geoFence": {"circles": [{"radius": 5}]}}, "circles"),
    ({"fileType": "Plan", "geoFence": {"polygons": [{"inclusion": True,
                                                     "polygon": [[1, 2], [3, 4]]}]}},
     "3 vertices"),
])
def test_bad_plans_name_the_problem(doc, needle):
    with pytest.raises(PlanError, match=needle):
        items_from_plan(doc, "x.plan")


def test_plan_file_errors(tmp_path):
    p = tmp_path / "broken.plan"
    p.write_text("{not json")
    with pytest.raises(PlanError, match="broken.plan: not valid JSON"):
        read_plan(p)
    with pytest.raises(PlanError, match="cannot be read"):
        read_plan(tmp_path / "missing.plan")


def test_mission_export_writes_a_plan(tmp_path):
    out = tmp_path / "s5.plan"
    r = mavrace("mission", "export", "s5", str(out))
    assert r.returncode == 0 and "5 mission items, 4 fence vertices" in r.stdout
    assert read_plan(out) == (gm.course_items(load_course("s5")).items,
                              gm.course_items(load_course("s5")).fence)


def test_bad_course_file_gives_the_validation_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    text = (REPO / "missions" / "circle4.yaml").read_text().replace("laps: 2", "laps: -1")
    bad.write_text(text)
    r = mavrace("race", str(bad), "--timeout", "1")
    assert r.returncode == 2
    assert r.stderr.strip() == f"mavrace: {bad}: field 'laps': " + \
        r.stderr.split("field 'laps': ")[1].strip()
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    r = mavrace("mission", "upload", str(tmp_path / "none.yaml"))
    assert r.returncode == 2 and "no such file" in r.stderr


@pytest.mark.parametrize("argv", [["status"], ["mission", "download"]])
def test_unreachable_vehicle_is_one_sentence_naming_the_address(argv):
    api, gcs = free_udp_port(), free_udp_port()
    r = mavrace(*argv, "--api-port", str(api), "--gcs-port", str(gcs), "--timeout", "1")
    assert r.returncode == 1
    assert r.stderr == (f"mavrace: no vehicle answered at udpin://0.0.0.0:{api} within 1 s "
                        "(is `mavrace up` running?)\n")


def test_unknown_navigator_fails_before_connecting():
    r = mavrace("race", "circle8", "--nav", "no-such-racer", "--timeout", "1")
    assert r.returncode == 2 and "no navigator named 'no-such-racer'" in r.stderr


def test_train_and_eval_are_forwarded_to_the_policy_package(capsys):
    """``mavrace train|eval ARGS`` is ``policy.cli.main(["train"|"eval", *ARGS])``: the same
    exit code and the same message as the policy CLI's own."""
    policy_cli = pytest.importorskip("policy.cli")
    from gcs import cli
    for argv in (["train", "ppo", "--course", "no-such-course"],
                 ["eval", "ppo", "--course", "no-such-course"]):
        ours = cli.main(list(argv))
        ours_err = capsys.readouterr().err
        theirs = policy_cli.main(list(argv))
        theirs_err = capsys.readouterr().err
        assert ours == theirs != 0
        assert ours_err == theirs_err and "no-such-course" in ours_err


def test_missing_policy_package_is_a_clear_error(monkeypatch, capsys):
    """Where policy/cli.py is absent (it cannot be removed here, so the lookup is)."""
    import importlib.util

    from gcs import cli
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "policy.cli" else real(name, *a))
    assert cli.main(["train", "ppo"]) == 1
    assert capsys.readouterr().err == \
        "mavrace: policy training not installed (policy/cli.py is missing)\n"
