"""Tests of the camera side of the autopilot: the classical gate detector and locator
(autopilot/perception/), the gate-map refiner (autopilot/navigator/gate_refiner.py), the camera
stream client against a real SITL process (autopilot/camlink.py), and the waypoint racer
correcting a noisy map with its camera."""
from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from autopilot.camlink import CameraLink
from autopilot.control.airframes import airframe_params
from autopilot.mission import RaceGate, race_mission_from_course
from autopilot.navigator.gate_refiner import REACQUIRE_N, GateRefiner
from autopilot.params import ParamStore
from autopilot.perception import GateObservation, could_locate_near, detect_gates, locate_gate
from autopilot.perception.gate_detector import diagonal_intersection, order_corners
from autopilot.runner import fly_race
from conftest import sitl_process
from missions.course import load_course
from missions.frames import euler_to_quat
from sitl.airframe import load_airframe
from sitl.camera import CameraFrame, RgbRenderer, camera_pose
from sitl.sim import SimConfig, Simulation


@pytest.fixture(scope="module")
def godrones():
    course = load_course("godrones")
    sim = Simulation(course, load_airframe("racer5"), SimConfig(seed=0))
    cam = sim.camera_model("rgb")
    return course, cam, RgbRenderer(sim.world, cam)


def _centre(g) -> np.ndarray:
    return np.array([g.north_m, g.east_m, g.down_m])


def _normal(g) -> np.ndarray:
    y = math.radians(g.yaw_deg)
    return np.array([math.cos(y), math.sin(y), 0.0])


def _approach_pose(g, dist_m, rng):
    pos = _centre(g) - dist_m * _normal(g) + rng.uniform(-1, 1, 3) * [1.0, 1.0, 0.4]
    q = euler_to_quat(rng.uniform(-0.2, 0.2), rng.uniform(-0.3, 0.1),
                      math.radians(g.yaw_deg) + rng.uniform(-0.3, 0.3))
    return pos, q


# ----------------------------------------------------------------------- pure geometry
def test_order_corners_and_diagonal_intersection():
    sq = np.array([[10.0, 0.0], [0.0, 10.0], [0.0, 0.0], [10.0, 10.0]])  # shuffled
    np.testing.assert_allclose(order_corners(sq), [[0, 0], [10, 0], [10, 10], [0, 10]])
    np.testing.assert_allclose(diagonal_intersection(order_corners(sq)), [5.0, 5.0])
    # a perspective quad: the diagonals cross where the centre projects, not at the mean
    quad = np.array([[0.0, 0.0], [8.0, 1.0], [8.0, 5.0], [0.0, 6.0]])
    c = diagonal_intersection(quad)
    assert c[0] > 4.0 and 2.9 < c[1] < 3.1


def test_detector_refuses_a_wrong_image():
    with pytest.raises(ValueError, match="uint8 BGR"):
        detect_gates(np.zeros((10, 10), np.float32))
    assert detect_gates(np.zeros((240, 320, 3), np.uint8)) == []


# ----------------------------------------------------------------------- detector + PnP
def test_detector_locates_rendered_gates(godrones):
    """Rendered godrones gates from 2-12 m, off-axis and tilted, with the true pose: the
    located centre is within a few centimetres at close range."""
    course, cam, render = godrones
    rng = np.random.default_rng(1)
    errs = {(2, 5): [], (5, 8): [], (8, 12): []}
    tries = {k: 0 for k in errs}
    for g in course.gates:
        for _ in range(5):
            d = rng.uniform(2, 12)
            pos, q = _approach_pose(g, d, rng)
            band = next(k for k in errs if k[0] <= d < k[1])
            tries[band] += 1
            obs = [locate_gate(det, cam, pos, q, g.width_m, g.height_m, g.thickness_m)
                   for det in detect_gates(render.render(pos, q)) if det.complete]
            near = [np.linalg.norm(o.center_ned_m - _centre(g)) for o in obs if o is not None]
            near = [e for e in near if e < 3.0]
            if near:
                errs[band].append(min(near))
    found = sum(len(v) for v in errs.values()) / sum(tries.values())
    summary = {f"{k[0]}-{k[1]} m": (len(v), tries[k], round(float(np.median(v)), 3),
                                    round(float(np.max(v)), 3)) for k, v in errs.items()}
    print("\nfound, tries, median and max centre error (m):", summary)
    assert found >= 0.75  # the rest: gate partly outside the image or overlapping another
    assert np.median(errs[(2, 5)]) <= 0.12 and np.median(errs[(5, 8)]) <= 0.12
    assert np.median(errs[(8, 12)]) <= 0.2
    assert max(max(v) for v in errs.values()) <= 0.5


def test_pnp_is_skipped_only_where_no_located_centre_could_qualify(godrones):
    """``could_locate_near`` (the refiner's test before each PnP) says no only when the
    located centre is in fact farther than the radius from the query point or beyond the
    range: checked on every detection of 60 rendered views against query points on and
    around the gates, and it does skip a good share of the PnP calls."""
    course, cam, render = godrones
    rng = np.random.default_rng(7)
    skipped = total = 0
    for k in range(60):
        g = course.gates[k % len(course.gates)]
        pos, q = _approach_pose(g, rng.uniform(2, 14), rng)
        pose = camera_pose(cam, pos, q)
        dets = [d for d in detect_gates(render.render(pos, q)) if d.complete]
        points = [_centre(h) + rng.normal(0, 2.0, 3) for h in course.gates]
        for d in dets:
            o = locate_gate(d, cam, pos, q, g.width_m, g.height_m, g.thickness_m)
            assert o is None or o.center_ned_m.tolist() == locate_gate(
                d, cam, pos, q, g.width_m, g.height_m, g.thickness_m,
                pose=pose).center_ned_m.tolist()
            near = []
            if o is not None and o.range_m <= 14.0:  # within the radius: never skipped
                u = rng.normal(size=(8, 3))
                near = [o.center_ned_m + 4.99 * v / np.linalg.norm(v) for v in u]
            for p in near:
                assert could_locate_near(d, cam, pose, p, 5.0, 14.0)
            for p in points:
                total += 1
                if could_locate_near(d, cam, pose, p, 5.0, 14.0):
                    continue
                skipped += 1
                assert o is None or (np.linalg.norm(o.center_ned_m - p) >= 5.0
                                     or o.range_m > 14.0)
    print(f"\nPnP skipped for {skipped} of {total} detection-point pairs")
    assert total > 200 and skipped > 0.3 * total


def test_locator_normal_points_along_the_flight_direction(godrones):
    course, cam, render = godrones
    g = course.gates[2]
    rng = np.random.default_rng(3)
    pos, q = _approach_pose(g, 5.0, rng)
    obs = [locate_gate(d, cam, pos, q, g.width_m, g.height_m, g.thickness_m)
           for d in detect_gates(render.render(pos, q)) if d.complete]
    best = min((o for o in obs if o is not None),
               key=lambda o: np.linalg.norm(o.center_ned_m - _centre(g)))
    assert abs(best.range_m - np.linalg.norm(_centre(g) - pos)) < 0.3
    assert float(best.normal_ned @ _normal(g)) > math.cos(math.radians(15))


# ----------------------------------------------------------------------- refiner
def test_refiner_moves_a_wrong_map_entry_onto_the_seen_gate(godrones):
    """A gate mapped 2.5 m off is refined to within 0.15 m of the true centre over an
    approach; the gate not looked for keeps its mapped centre."""
    course, cam, render = godrones
    mission = race_mission_from_course(course, noisy_map=False)
    gates = list(mission.race.gates)
    true_c = gates[3].position_ned_m.copy()
    gates[3] = replace(gates[3], position_ned_m=true_c + np.array([1.5, -2.0, 0.3]))
    ref = GateRefiner(tuple(gates))
    g = course.gates[3]
    for k, d in enumerate(np.linspace(9.0, 2.5, 25)):
        pos = _centre(g) - d * _normal(g)
        q = euler_to_quat(0.0, 0.0, math.radians(g.yaw_deg))
        frame = CameraFrame.from_image(1000 * (k + 1), render.render(pos, q))
        ref.observe(frame, cam, pos, q, targets=(3,))
    assert ref.observations[3] >= 15
    err = float(np.linalg.norm(ref.centre(3) - true_c))
    print(f"\nrefined gate 3: {ref.observations[3]} observations, error {err:.3f} m "
          f"(mapped 2.55 m off)")
    assert err <= 0.15
    np.testing.assert_array_equal(ref.centre(4), gates[4].position_ned_m)
    # the same frame twice is used once
    n = ref.observations[3]
    ref.observe(frame, cam, pos, q, targets=(3,))
    assert ref.observations[3] == n


def test_refiner_does_not_locate_detections_with_guessed_corners(godrones):
    """A detection whose corners a network regressed (``corners_fit`` False) is never put
    through PnP; the same detection with fitted corners is."""
    course, cam, render = godrones
    mission = race_mission_from_course(course, noisy_map=False)
    g = course.gates[3]
    pos = _centre(g) - 6.0 * _normal(g)
    q = euler_to_quat(0.0, 0.0, math.radians(g.yaw_deg))
    dets = [d for d in detect_gates(render.render(pos, q)) if d.complete]
    assert dets and all(d.corners_fit for d in dets)
    guessed = [replace(d, corners_fit=False) for d in dets]
    ref = GateRefiner(mission.race.gates)
    assert ref.observe_detections(guessed, 1000, cam, pos, q, targets=(3,)) == {}
    assert ref.observations[3] == 0
    found = ref.observe_detections(dets, 2000, cam, pos, q, targets=(3,))
    assert 3 in found and found[3][1] and ref.observations[3] == 1


def _obs(centre, range_m=12.0):
    return GateObservation(0, np.array(centre, float), np.array([1.0, 0.0, 0.0]), range_m)


def test_refiner_recovers_from_bad_first_observations():
    """Three bad first sightings (a far gate seen through a near one, PnP metres short) no
    longer lock the gate: the good sightings after them are outliers at first, and the fifth
    consistent one in a row restarts the gate from the map and those five. Scattered
    outliers do not restart it."""
    true_c = np.array([17.0, 2.0, -3.0])
    mapped = RaceGate(true_c + np.array([-1.0, 0.5, 0.2]), 0.33, 1.6, 1.6)
    ref = GateRefiner((mapped,))
    for c in ([13.9, 2.8, -1.6], [11.7, 2.3, -1.6], [13.9, 2.9, -4.6]):  # seen on a flight
        assert ref.fuse(0, _obs(c)) is True
    locked = ref.centre(0).copy()
    assert np.linalg.norm(locked - true_c) > 2.5
    rng = np.random.default_rng(0)
    good = [true_c + rng.normal(0, 0.15, 3) for _ in range(REACQUIRE_N)]
    for c in good[:-1]:
        assert ref.fuse(0, _obs(c)) is False  # outliers of the locked centre
        np.testing.assert_array_equal(ref.centre(0), locked)
    assert ref.fuse(0, _obs(good[-1])) is True
    assert ref.reacquired[0] == 1 and ref.observations[0] == REACQUIRE_N
    assert np.linalg.norm(ref.centre(0) - true_c) < 0.2
    # from there on the good centre holds, and scattered outliers never restart it
    kept = ref.centre(0).copy()
    for k in range(3 * REACQUIRE_N):
        far = true_c + np.array([-4.0, 0.0, 0.0]) + np.array([0.0, 3.0 * (-1) ** k, 0.0])
        assert ref.fuse(0, _obs(far)) is False
    assert ref.reacquired[0] == 1
    np.testing.assert_array_equal(ref.centre(0), kept)


# ----------------------------------------------------------------------- camera stream
def _idle_lockstep(port: int, cam: CameraLink, n: int, rgb_from: int, on_cycle) -> int:
    """Answer ``n`` HIL_SENSORs of a SITL with motors off, asking for the rgb stream from
    cycle ``rgb_from`` on; ``on_cycle(time_us, None)`` takes the frames first. The cycles
    answered."""
    from autopilot.simlink import TcpSimLink
    link = TcpSimLink("127.0.0.1", port, 10.0)
    cycles = 0
    try:
        while cycles < n:
            cycle = link.next_cycle()
            if cycle is None:
                break
            on_cycle(cycle.time_us, None)
            kinds = cam.request(("rgb",) if cycles >= rgb_from else ())
            if kinds is not None:  # in band, before the actuators
                link.send_camera_request(cycle.time_us, kinds)
            link.send_actuators(cycle.time_us, [0.0] * 4, False)
            cycles += 1
    finally:
        link.close()
        cam.close()
    return cycles


def test_camera_link_gets_only_the_requested_stream_in_lockstep():
    """Against a real SITL: the description carries the camera model; nothing reaches the
    flyer before it asks; after it asks for rgb (in band, on the simulator link) every due
    rgb frame comes with its HIL_SENSOR and no depth frame comes at all."""
    with sitl_process("--course", "circle8", "--duration", "3") as (_proc, port):
        cam = CameraLink("127.0.0.1", port + 40, 10.0)
        assert cam.models["rgb"].width_px == 320 and cam.models["depth"].width_px == 256
        assert cam.models["rgb"].mount_pitch_deg == pytest.approx(
            load_airframe("racer5").camera_pitch_deg)
        got, polls = [], []
        poll = cam.poll
        cam.poll = lambda: (polls.append(1), poll())[1]
        cycles = _idle_lockstep(port, cam, 200, 50, lambda t, frames: got.extend(
            (f.kind, f.time_us, t) for f in cam.frames_for(t)))
    assert cycles == 200
    # the socket is read only at the times a stream is due (rgb 30 Hz, depth 15 Hz, both
    # from time 0: 24 and 12 times in 0.8 s, many on the same cycle), not on every HIL_SENSOR
    print(f"\ncamera socket read on {len(polls)} of {cycles} cycles")
    assert 24 <= len(polls) <= 36, len(polls)
    kinds = {k for k, _, _ in got}
    assert kinds == {"rgb"}
    # 150 cycles of 4 ms after the request at 30 Hz: 17-18 frames, each stamped with the
    # HIL_SENSOR it came with
    assert 17 <= len(got) <= 19
    assert all(t_frame == t_cycle for _, t_frame, t_cycle in got)
    assert min(t for _, t, _ in got) > 50 * 4000


def test_camera_link_hands_out_pending_frames_that_wait_only_when_read():
    """``frames_for(wait=False)``: a due frame that has not come yet (the SITL renders it
    after the HIL_SENSOR) is a DeferredFrame with its time and size; reading its pixels waits
    for it and gives exactly the frame the SITL rendered, and frames never read do not hold
    the lockstep up (checked against the same simulation stepped in process)."""
    from sitl.camera import DeferredFrame
    with sitl_process("--course", "circle8", "--seed", "2", "--duration", "3") as (_p, port):
        cam = CameraLink("127.0.0.1", port + 40, 10.0)
        got, pending = [], []

        def take(t, _):
            for f in cam.frames_for(t, wait=False):
                assert f.time_us == t and f.kind == "rgb" and (f.width_px, f.height_px) == (
                    320, 240)
                pending.append(isinstance(f, DeferredFrame))
                # every other frame is read, the rest dropped
                got.append((t, f.data if len(got) % 2 == 0 else None))
        cycles = _idle_lockstep(port, cam, 120, 10, take)
    pending = sum(pending)
    # whether a frame has come before its HIL_SENSOR is read depends on the machine's timing
    print(f"\n{pending} of {len(got)} frames were still pending at their HIL_SENSOR")
    assert cycles == 120 and 12 <= len(got) <= 14
    sim = Simulation(load_course("circle8"), load_airframe("racer5"), SimConfig(seed=2))
    read = dict(got)
    checked = 0
    while sim.time_us <= max(read):
        if read.get(sim.time_us) is not None:
            np.testing.assert_array_equal(read[sim.time_us], sim.render("rgb").data)
            checked += 1
        sim.advance([0.0] * 4)
    assert checked == sum(d is not None for _, d in got) >= 6


def test_pending_frame_waits_for_its_frame_and_is_not_handed_out_twice():
    """A scripted camera stream on a real socket, so that frames come exactly when the test
    says: a due frame not yet sent is a DeferredFrame; a frame that comes during a later
    ``frames_for`` fills it and is not returned again; reading a still pending frame waits
    for it (later frames are kept for the next ``frames_for``)."""
    import json
    import socket
    import threading
    from sitl.camera import DeferredFrame
    from sitl.camera import encode_frame
    srv = socket.create_server(("127.0.0.1", 0))
    hello = {"streams": [{"kind": "rgb", "rate_hz": 250.0, "width_px": 8, "height_px": 6}]}
    peer = {}

    def accept():
        peer["conn"] = srv.accept()[0]
        peer["conn"].sendall((json.dumps(hello) + "\n").encode())
    t = threading.Thread(target=accept)
    t.start()

    def frame(t_us, v):
        return CameraFrame(t_us, "rgb", 8, 6, np.full((6, 8, 3), v, np.uint8))

    def send(*frames):
        peer["conn"].sendall(b"".join(encode_frame(f) for f in frames))

    cam = CameraLink("127.0.0.1", srv.getsockname()[1], 5.0)
    t.join()
    try:
        assert cam.request(("rgb",)) == ("rgb",)
        (p0,) = cam.frames_for(0, wait=False)  # due at 0 (every 4 ms), nothing sent
        assert isinstance(p0, DeferredFrame) and (p0.time_us, p0.width_px) == (0, 8)
        send(frame(0, 10))
        time.sleep(0.05)
        (p1,) = cam.frames_for(4000, wait=False)  # frame 0 came: it fills p0, not returned
        assert isinstance(p1, DeferredFrame) and p1.time_us == 4000
        assert int(p0.data[0, 0, 0]) == 10
        threading.Timer(0.1, send, (frame(4000, 20), frame(8000, 30))).start()
        assert int(p1.data[0, 0, 0]) == 20  # waited for; frame 8000 kept
        (f2,) = cam.frames_for(8000, wait=False)
        assert not isinstance(f2, DeferredFrame) and int(f2.data[0, 0, 0]) == 30
    finally:
        cam.close()
        peer["conn"].close()
        srv.close()


# ----------------------------------------------------------------------- racer
def test_waypoint_racer_flies_godrones_noisy_map_with_its_camera():
    """godrones hands the flyer a map off by up to 3.8 m. With the camera (RACE_GATE_CAM 1,
    the default) the racer completes it; flying the map alone it cannot."""
    course, frame = load_course("godrones"), load_airframe("racer5")
    results = {}
    for cam in (1, 0):
        params = ParamStore(airframe_params("racer5"))
        params.set("RACE_GATE_CAM", cam)
        out = fly_race(course, frame, seed=4, params=params, max_sim_s=80.0)
        results[cam] = out.result
    print("\ngodrones seed 4, camera on:", {k: results[1][k] for k in
                                           ("completed", "gates_passed", "collisions")},
          "camera off:", {k: results[0][k] for k in ("completed", "gates_passed",
                                                      "collisions")})
    assert results[1]["completed"] and results[1]["collisions"] == 0
    assert not results[0]["completed"]


def test_waypoint_racer_reads_at_most_race_cam_hz_frames(monkeypatch):
    """The refinement reads (draws, searches, locates) at most RACE_CAM_HZ frames a second
    of the race; the navigator ticks at 25 Hz, so 25 reads every tick, 12.5 every other one
    and 6.25 (the default) every fourth. It asks for the RGB stream only just before each
    look, so the SITL draws one or two frames per look; frames it does not read are never
    drawn in process."""
    course, frame = load_course("circle4"), load_airframe("racer5")
    seen: list[int] = []
    observe = GateRefiner.observe

    def counting(self, rgb, *a, **k):
        seen.append(int(rgb.time_us))
        return observe(self, rgb, *a, **k)
    monkeypatch.setattr(GateRefiner, "observe", counting)

    def racing_7s(r) -> bool:  # the race itself starts 2 s after lift-off
        start = r.sim.referee.start_us
        return start is not None and r.sim.time_us - start > 7_000_000

    wired: list[int] = []  # RGB outputs the racer asked for (each a frame the SITL draws)
    render_later = Simulation.render_later

    def counting_wired(self, kind):
        if kind == "rgb":
            wired.append(self.time_us)
        return render_later(self, kind)
    monkeypatch.setattr(Simulation, "render_later", counting_wired)

    rates = {}
    for hz in (6.25, 12.5, 25.0):
        seen.clear()
        wired.clear()
        params = ParamStore(airframe_params("racer5"))
        params.set("RACE_CAM_HZ", hz)
        fly_race(course, frame, seed=0, params=params, max_sim_s=30.0, runner_hook=racing_7s)
        span_s = (seen[-1] - seen[0]) * 1e-6
        assert span_s > 4.0, seen[:5]
        rates[hz] = (len(seen) - 1) / span_s
        # the stream is asked for only in the CAM_LEAD_US before each look: one or two of
        # the 30 Hz frames per look (at 25 Hz, every frame)
        in_race = [t for t in wired if seen[0] <= t <= seen[-1]]
        per_look = len(in_race) / (len(seen) - 1)
        print(f"{hz} Hz: {per_look:.2f} frames drawn per look")
        assert set(seen) <= set(wired)
        assert per_look <= (2.0 if hz < 12.5 else 30.0 / hz + 0.1), per_look
        gaps = np.diff(seen) * 1e-3
        # frames come every 33.3 ms, looks on 40 ms ticks: the frame read can be one older
        assert gaps.min() >= 1e3 / hz - 40.0, (hz, gaps.min())
    print("\nframes read per second:", {k: round(v, 1) for k, v in rates.items()})
    assert 5.8 <= rates[6.25] <= 6.6  # the ends of the span are frame times
    assert 11.5 <= rates[12.5] <= 13.0
    assert 23.0 <= rates[25.0] <= 26.0
