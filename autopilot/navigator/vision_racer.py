"""The vision racer (``NAV_RACER`` 3, ``vision``) of seeds 000 and 001.

Per gate section (the leg flown to gate i, with the waypoint racer's per-section vel / acc /
dist, :class:`~autopilot.navigator.waypoint_racer.SectionParams`, so the genetic algorithm
tunes both racers through the same ``RACE_Sxx_*`` parameters):

1. Approach (seed 001, Eq. 6). Where the previous gate was passed (or the race began), Pos_n,
   the racer picks the point ``Pos_{n+1} = Pos_n + (G_{n+1} - Pos_n) * VIS_ETA`` on the way to
   the *mapped* (noisy) centre of gate i (or ``VIS_ENTRY_M`` before it along its mapped
   normal) and flies to it, facing the gate, until it is within the section's dist of it or
   level with it; with ``VIS_APP_SEEN`` 1 also as soon as the camera sees gate i ("this
   operation using the ground truth stops after the gate is detected", seed 001 II.C).
2. Vision (seed 000, section 3.1). Every RGB frame: gate detection (``VIS_DETECTOR``: the
   classical detector, or the CNN one), the target gate's box carried into the level view,
   a binary mask of it pooled to 5 x 5 (:mod:`autopilot.perception.gate_grid`), the actor
   network f (:mod:`policy.vision.actor`) -> body-frame velocities (x right, y forward, z up).
   A command is the position ``p + q * vel * VIS_STEP_S`` with q the velocities rotated to
   the world by the frame's yaw (Eq. 4) and normalised (f is trained on unit vectors), flown
   with the section's vel (also fed forward along q) and acc; it ends when the vehicle is within the section's dist of it (or level
   with it: went past farther than dist), and the next command is made from the latest
   frame. Yaw follows the command's direction (as moveOnSpline's does).
3. Yaw-centring (seed 001, II.C): a target box whose centre lies beyond ``VIS_EDGE`` of the
   half-width from the image centre stops the vehicle, which yaws towards the gate until it
   is within half that.
4. No target detected: within ``VIS_COMMIT_M`` of the gate the last command's direction is
   kept (the gate fills the view just before the crossing); farther out the racer falls back
   to the map: the approach point while it is ahead, else the gate's centre.

Which detection is the target: the gate map is corrected with the camera as the waypoint
racer does (:class:`~autopilot.navigator.gate_refiner.GateRefiner`, PnP on complete
detections); a complete detection located within the association radius of gate i's
corrected centre is gate i, else the largest box that contains the corrected centre's image.
Gate i is done when the vehicle crosses its corrected plane forward (within the opening plus
``PASS_WINDOW_M``: reached, else missed).

Online learning (``VIS_LEARN``, seed 000 Eq. 1-3, Adam at 5e-3): 1 gathers a sample per
command during the race, takes one step on L_o at the finish and keeps f per course (the
race's gate map names the file, written atomically, loaded at the next race); 2 flies the
kept f without learning; 0 flies the pre-trained f
(``policy/weights/vision/vision_f.pt``). ``VIS_WEIGHTS_DIR`` (environment) moves the
per-course files (default ``runs/vision_online/``), ``VIS_F_WEIGHTS`` the pre-trained file.
"""
from __future__ import annotations

import hashlib
import logging
import math
import os
import time
from pathlib import Path

import numpy as np

from autopilot.messages import Setpoint, TrajectorySetpoint, VehicleEstimate
from autopilot.mission import RaceMission
from autopilot.navigator.base import NavContext, Navigator, NavigatorError, NavProgress
from autopilot.navigator.gate_refiner import GateRefiner
from autopilot.navigator.waypoint_racer import SectionParams
from autopilot.params import ParamStore, declare
from autopilot.perception.cnn_detector import VIS_DETECTOR
from autopilot.perception.gate_grid import (box_grid, corners_box, level_corners,
                                            project_level)
from missions.frames import quat_to_euler

log = logging.getLogger("mavrace.navigator")

VISION_RACER_ID = 3
REPO = Path(__file__).resolve().parents[2]
PRETRAINED = REPO / "policy" / "weights" / "vision" / "vision_f.pt"
ONLINE_DIR = REPO / "runs" / "vision_online"

VIS_ETA = declare("VIS_ETA", 0.5, min=0.0, max=1.0,
                  description="Vision racer: approach point this fraction of the way from "
                              "the last gate to the next mapped gate (seed 001, Eq. 6)")
VIS_LEARN = declare("VIS_LEARN", 0, min=0, max=2, is_int=True,
                    description="Vision racer's f: 0 pre-trained, 1 learn online (Eq. 1-3) "
                                "and keep per course, 2 fly the kept per-course f")
VIS_STEP_S = declare("VIS_STEP_S", 0.25, unit="s", min=0.05, max=2.0,
                     description="Vision racer: a command's position is this many seconds "
                                 "ahead at the section's vel")
VIS_EDGE = declare("VIS_EDGE", 0.75, min=0.2, max=1.0,
                   description="Vision racer: a gate centre beyond this fraction of the "
                               "half-width from the image centre stops and yaws (centring)")
VIS_COMMIT_M = declare("VIS_COMMIT_M", 3.0, unit="m", min=0.0, max=10.0,
                       description="Vision racer: the gate lost this close, the last "
                                   "command's direction is kept")
VIS_APP_SEEN = declare("VIS_APP_SEEN", 1, min=0, max=1, is_int=True,
                       description="Vision racer: 1 the approach (Eq. 6) ends as soon as the "
                                   "gate is detected, 0 only at the approach point")
VIS_ENTRY_M = declare("VIS_ENTRY_M", 0.0, unit="m", min=0.0, max=10.0,
                      description="Vision racer: Eq. 6 aims this far before the mapped gate "
                                  "along its mapped normal (0: at the gate, as seed 001)")

PASS_WINDOW_M = 1.0
FIX_FRESH_S = 0.25  # a frame older than this does not make a command
BRAKE_MPS2 = 6.0


# --------------------------------------------------------------------------- pure helpers
def rotate_yaw(vec_xy, yaw_rad: float, origin_xy=(0.0, 0.0)) -> np.ndarray:
    """Eq. 4: the point p rotated by ``yaw`` about the origin o,
    q_x = o_x + cos(Yaw)(p_x - o_x) - sin(Yaw)(p_y - o_y),
    q_y = o_y + sin(Yaw)(p_x - o_x) + cos(Yaw)(p_y - o_y).
    With p = (forward, right) of the level body frame it gives (north, east)."""
    ox, oy = origin_xy
    px, py = float(vec_xy[0]) - ox, float(vec_xy[1]) - oy
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([ox + c * px - s * py, oy + s * px + c * py])  # Eq. 4


def approach_point(pos_n, gate_next, eta: float) -> np.ndarray:
    """Eq. 6: Pos_{n+1} = Pos_n + (G_{n+1} - Pos_n) * eta, per axis."""
    p = np.asarray(pos_n, float)
    return p + (np.asarray(gate_next, float) - p) * eta  # Eq. 6


def body_to_world(out_xyz, yaw_rad: float) -> np.ndarray:
    """f's (x right, y forward, z up) -> NED (Eq. 4 horizontally, up -> -down)."""
    ne = rotate_yaw((out_xyz[1], out_xyz[0]), yaw_rad)
    return np.array([ne[0], ne[1], -float(out_xyz[2])])


def centring_yaw(yaw_rad: float, u_px: float, cam) -> float:
    """The yaw that brings a level-view column ``u_px`` to the image centre."""
    return yaw_rad + math.atan((u_px - cam.cx) / cam.fx)


def _arrived(p: np.ndarray, target: np.ndarray, direction: np.ndarray,
             sec: SectionParams) -> bool:
    """A command ends within the section's dist of its position (seed 000), or once the
    vehicle is level with it along its unit ``direction`` (it went past at more than dist)."""
    return (float(np.linalg.norm(target - p)) <= sec.acc_dist_m
            or float(np.asarray(direction) @ (p - target)) >= 0.0)


def course_key(race: RaceMission) -> str:
    """A race's name for its per-course weights: a hash of its gate map and laps."""
    h = hashlib.sha1(str(race.laps).encode())
    for g in race.gates:
        h.update(np.round(np.asarray(g.position_ned_m, float), 1).tobytes())
    return h.hexdigest()[:12]


def online_path(race: RaceMission) -> Path:
    return Path(os.environ.get("VIS_WEIGHTS_DIR", ONLINE_DIR)) / f"{course_key(race)}.pt"


def _detector(params: ParamStore):
    """The gate detector ``VIS_DETECTOR`` selects (:mod:`autopilot.perception.cnn_detector`
    for 1, loaded now so that missing weights fail at the race start)."""
    if int(params[VIS_DETECTOR]) == 1:
        from autopilot.perception import cnn_detector
        try:
            cnn_detector.default_detector()
            det = cnn_detector.gate_detector(params)
        except cnn_detector.DetectorError as e:
            raise NavigatorError(f"VIS_DETECTOR 1: {e}") from None
        return det
    from autopilot.perception import detect_gates
    return detect_gates


class VisionRacer(Navigator):
    """See the module docstring."""
    name = "vision"
    nav_id = VISION_RACER_ID
    outer_div = 5  # 50 Hz at 250 Hz: every 30 Hz frame is used within 20 ms

    def __init__(self):
        self._race: RaceMission | None = None
        self._net = None
        self._learner = None
        self._mode = -1
        self.stats = {"frames": 0, "fixes": 0, "commands": 0, "vision_commands": 0,
                      "lag_s": [], "compute_s": 0.0, "centring": 0, "fallback": 0,
                      "loss": []}
        self.reset(0, None)

    # ----------------------------------------------------------------- Navigator
    def camera_kinds(self, params: ParamStore) -> tuple[str, ...]:
        return ("rgb",)

    def reset(self, now_us: int, est: VehicleEstimate | None,
              progress: NavProgress | None = None) -> None:
        p = progress or NavProgress()
        self._gate, self._lap, self._finished = p.item_index, p.lap, p.finished
        self._reached, self._missed = list(p.items_reached), list(p.items_missed)
        self._n, self._laps = p.items_per_lap, p.laps
        self._pos_n = None if est is None else np.asarray(est.position_ned_m, float).copy()
        self._approach: np.ndarray | None = None
        self._approach_dir: np.ndarray | None = None
        self._phase = "approach"
        self._cmd: tuple[np.ndarray, np.ndarray, float] | None = None  # (D, dir, yaw)
        self._fix = None  # latest target detection: dict
        self._last_frame_us: int | None = None
        self._plane_prev: float | None = None
        self._centring: np.ndarray | None = None  # where the vehicle stopped to yaw
        self._hold: np.ndarray | None = None
        self._learned_us: int | None = None
        self._yaw = 0.0 if est is None else float(quat_to_euler(est.quat_wxyz)[2])

    def progress(self) -> NavProgress:
        return NavProgress(item_index=self._gate, lap=self._lap, laps=self._laps,
                           items_per_lap=self._n, finished=self._finished,
                           items_reached=tuple(self._reached), items_missed=tuple(self._missed))

    def update(self, now_us: int, est: VehicleEstimate, ctx: NavContext) -> Setpoint:
        race = ctx.mission.race
        if race is None or not race.gates:
            raise NavigatorError("the vision racer needs a race mission with gates")
        self._bind(race, ctx.params)
        p = np.asarray(est.position_ned_m, float)
        if self._pos_n is None:
            self._pos_n = p.copy()
        if not self._finished:
            self._look(now_us, est, ctx)
            self._check_gate(p)
        if self._finished:
            return self._stop(est)
        sec = SectionParams.from_params(ctx.params, self._gate)
        if self._phase == "approach":
            return self._fly_approach(now_us, p, sec, ctx.params)
        return self._fly_vision(now_us, p, sec, ctx.params)

    # ----------------------------------------------------------------- set-up
    def _bind(self, race: RaceMission, params: ParamStore) -> None:
        mode = int(params[VIS_LEARN])
        if race is self._race and mode == self._mode:
            return
        from policy.vision.actor import OnlineLearner, VisionWeightsError, load_actor
        self._race, self._mode = race, mode
        self._n, self._laps = len(race.gates), race.laps
        self._refiner = GateRefiner(race.gates)
        self._detect = _detector(params)
        kept = online_path(race)
        path = kept if mode in (1, 2) and kept.exists() else \
            Path(os.environ.get("VIS_F_WEIGHTS", PRETRAINED))
        try:
            self._net, _ = load_actor(path)
        except VisionWeightsError as e:
            raise NavigatorError(f"vision racer: {e}") from None
        self._weights_path = path
        self._learner = OnlineLearner(self._net) if mode == 1 else None
        log.info("vision racer flies f from %s (VIS_LEARN %d)", path, mode)

    # ----------------------------------------------------------------- perception
    def _look(self, now_us: int, est: VehicleEstimate, ctx: NavContext) -> None:
        frames, models = ctx.camera_frames, ctx.camera_models
        if not frames or not models or "rgb" not in frames or "rgb" not in models:
            return
        frame, cam = frames["rgb"], models["rgb"]
        t = int(frame.time_us)
        if self._last_frame_us is not None and t <= self._last_frame_us:
            return
        self._last_frame_us = t
        t0 = time.perf_counter()
        self.stats["frames"] += 1
        dets = self._detect(frame.data)
        q = est.quat_wxyz
        nxt = (self._gate + 1) % self._n
        assoc = {i: k for i, (k, _fused) in self._refiner.observe_detections(
            dets, t, cam, est.position_ned_m, q, (self._gate, nxt)).items()}
        gate = self._refiner.gate(self._gate)
        yaw = float(quat_to_euler(q)[2])
        fix = None
        k = assoc.get(self._gate)
        cands = [k] if k is not None else self._containing(dets, cam, q, est, gate, assoc)
        for k in cands:
            lv = level_corners(dets[k].corners_px, cam, q)
            if lv is None:
                continue
            box = corners_box(lv)
            grid = box_grid(box, cam)
            fix = {"time_us": t, "yaw": yaw, "box": box, "grid": grid, "cam": cam,
                   "assoc": k == assoc.get(self._gate), "out": self._net.act(grid),
                   "centre_px": np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])}
            break
        if fix is not None:
            fix["d_m"] = float(np.linalg.norm(gate.position_ned_m - est.position_ned_m))
            self.stats["fixes"] += 1
            self._fix = fix
        self.stats["compute_s"] += time.perf_counter() - t0

    def _containing(self, dets, cam, q, est, gate, assoc) -> list[int]:
        """Detections not taken by another gate whose level box holds gate i's corrected
        centre's image, largest first."""
        uv = project_level(gate.position_ned_m[None, :], est.position_ned_m,
                           float(quat_to_euler(q)[2]), cam)
        if uv is None:
            return []
        taken = set(assoc.values())
        out = []
        for k, d in enumerate(dets):
            if k in taken or not d.complete:  # a box cut by the image border is biased
                continue
            lv = level_corners(d.corners_px, cam, q)
            if lv is None:
                continue
            u0, v0, u1, v1 = corners_box(lv)
            mu, mv = 0.25 * (u1 - u0) + 10.0, 0.25 * (v1 - v0) + 10.0
            if u0 - mu <= uv[0, 0] <= u1 + mu and v0 - mv <= uv[0, 1] <= v1 + mv:
                out.append(k)
        return out

    # ----------------------------------------------------------------- gates
    def _check_gate(self, p: np.ndarray) -> None:
        g = self._refiner.gate(self._gate)
        rel = p - g.position_ned_m
        s_now = float(g.normal_ned @ rel)
        if self._plane_prev is not None and self._plane_prev < 0.0 <= s_now:
            lateral = float(np.linalg.norm(rel - s_now * g.normal_ned))
            ok = lateral <= max(g.width_m, g.height_m) / 2 + PASS_WINDOW_M
            (self._reached if ok else self._missed).append(self._gate)
            self._next_section(p)
            return
        self._plane_prev = s_now

    def _next_section(self, p: np.ndarray) -> None:
        if self._gate == self._n - 1 and self._lap == self._laps - 1:
            self._finished = True
            self._save()
            return
        self._gate += 1
        if self._gate == self._n:
            self._gate, self._lap = 0, self._lap + 1
        self._pos_n, self._approach, self._phase = p.copy(), None, "approach"
        self._approach_dir = None
        self._plane_prev = None
        self._fix = None
        self._centring = None
        if self._learner is not None:
            self._learner.forget_previous()

    def _save(self) -> None:
        """At the finish: the race's step on L_o, and f kept for the course."""
        if self._learner is None:
            return
        loss = self._learner.step()
        if loss is None:
            return
        self.stats["loss"].append(loss)
        from policy.vision.actor import save_actor
        path = online_path(self._race)
        try:
            save_actor(self._net, path, {"from": str(self._weights_path),
                                         "online_steps": self._learner.steps})
        except OSError as e:  # the race goes on; only the learning is lost
            log.warning("vision racer: could not keep f in %s: %s", path, e)

    # ----------------------------------------------------------------- flying
    def _setpoint(self, pos, direction, speed: float, yaw: float, sec) -> Setpoint:
        return Setpoint(trajectory=TrajectorySetpoint(
            position_ned_m=np.asarray(pos, float), velocity_ned_mps=direction * speed,
            yaw_rad=yaw, max_speed_mps=sec.vel_max_mps, max_accel_mps2=sec.acc_max_mps2))

    def _fly_approach(self, now_us: int, p: np.ndarray, sec: SectionParams,
                      params) -> Setpoint:
        g = self._race.gates[self._gate]  # the noisy map (Eq. 6)
        mapped = g.position_ned_m - float(params[VIS_ENTRY_M]) * g.normal_ned
        if self._approach is None:
            self._approach = approach_point(self._pos_n, mapped, float(params[VIS_ETA]))
            chord = self._approach - self._pos_n
            n = float(np.linalg.norm(chord))
            self._approach_dir = chord / n if n > 1e-6 else None
        to = self._approach - p
        along = self._approach_dir if self._approach_dir is not None else \
            to / max(float(np.linalg.norm(to)), 1e-9)
        seen = self._fix is not None and self._fix["assoc"] and int(params[VIS_APP_SEEN])
        if seen or _arrived(p, self._approach, along, sec):
            self._phase, self._cmd = "vision", None
            return self._fly_vision(now_us, p, sec, params)
        look = self._refiner.gate(self._gate).position_ned_m - p
        if math.hypot(look[0], look[1]) > 0.5:
            self._yaw = math.atan2(look[1], look[0])
        return self._setpoint(self._approach, to / np.linalg.norm(to), sec.vel_max_mps,
                              self._yaw, sec)

    def _fly_vision(self, now_us: int, p: np.ndarray, sec: SectionParams,
                    params) -> Setpoint:
        fix = self._fix
        fresh = fix is not None and (now_us - fix["time_us"]) * 1e-6 <= FIX_FRESH_S
        if fresh and self._centre_yaw(p, fix, sec, params):
            return self._setpoint(self._centring, np.zeros(3), 0.0, self._yaw, sec)
        if self._cmd is None or _arrived(p, self._cmd[0], self._cmd[1], sec):
            self._command(now_us, p, sec, params, fix if fresh else None)
        d, direction, yaw = self._cmd
        self._yaw = yaw
        return self._setpoint(d, direction, sec.vel_max_mps, yaw, sec)

    def _centre_yaw(self, p, fix, sec, params) -> bool:
        """Yaw-centring: True while the vehicle stops and turns to the gate."""
        cam, (u0, _, u1, _) = fix["cam"], fix["box"]
        off = abs(fix["centre_px"][0] - cam.cx) / (cam.width_px / 2)
        edge = float(params[VIS_EDGE])
        small = (u1 - u0) < 0.5 * cam.width_px  # a near gate spans the view: no centring
        if self._centring is None and off > edge and small:
            self._centring = p.copy()
            self.stats["centring"] += 1
        elif self._centring is not None and (off < edge / 2 or not small):
            self._centring = None
            self._cmd = None
        if self._centring is None:
            return False
        self._yaw = centring_yaw(fix["yaw"], fix["centre_px"][0], cam)
        return True

    def _command(self, now_us, p, sec, params, fix) -> None:
        """A new command: from f on the latest frame, else kept or from the map."""
        step = sec.vel_max_mps * float(params[VIS_STEP_S])
        gate = self._refiner.gate(self._gate)
        self.stats["commands"] += 1
        if fix is not None:
            q = body_to_world(fix["out"], fix["yaw"])
            self.stats["vision_commands"] += 1
            if self._learner is not None and fix["time_us"] != self._learned_us:
                self._learned_us = fix["time_us"]  # one action of Eq. 1-3
                cam = fix["cam"]
                self._learner.observe(fix["grid"], fix["out"], fix["centre_px"],
                                      (cam.width_px, cam.height_px), fix["d_m"])
            self.stats["lag_s"].append((now_us - fix["time_us"]) * 1e-6)
        elif self._cmd is not None and float(np.linalg.norm(gate.position_ned_m - p)) \
                <= float(params[VIS_COMMIT_M]):
            q = self._cmd[1]
        else:
            self.stats["fallback"] += 1
            q = gate.position_ned_m - p
        if fix is None and self._learner is not None:
            self._learner.forget_previous()  # the next action does not follow from this one
        n = float(np.linalg.norm(q))
        direction = q / n if n > 1e-6 else gate.normal_ned
        yaw = math.atan2(direction[1], direction[0]) if math.hypot(*direction[:2]) > 0.3 \
            else self._yaw
        self._cmd = (p + direction * step, direction, yaw)

    def _stop(self, est: VehicleEstimate) -> Setpoint:
        p = np.asarray(est.position_ned_m, float)
        if self._hold is None:
            v = np.asarray(est.velocity_ned_mps, float) * [1.0, 1.0, 0.0]
            self._hold = p + v * float(np.linalg.norm(v)) / (2 * BRAKE_MPS2)
        return Setpoint(trajectory=TrajectorySetpoint(
            position_ned_m=self._hold.copy(), velocity_ned_mps=np.zeros(3), yaw_rad=self._yaw,
            max_accel_mps2=BRAKE_MPS2))
