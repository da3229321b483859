"""The learned racing policy as a navigator (``NAV_RACER`` 1, ``ppo``).

It flies the PPO policies trained in :mod:`policy` unchanged: every update it builds the
training environment's observation with the environment's own function
(:func:`policy.env.observation.build_observation`) from the estimator's state (position,
velocity, attitude, bias-corrected body rates), the uploaded race's gates and the gate flown
to next, runs the policy's deterministic action, and emits it as a body-rate plus collective
thrust setpoint (:class:`autopilot.messages.RatesSetpoint`) with the scaling of the
checkpoint's action spec (:class:`policy.env.spec.ActionSpec`).

Which policy: the checkpoints in ``policy/weights/`` (``PPO_WEIGHTS_DIR`` overrides, for
tests and users' own runs) carry the course they were trained on; the racer takes the one
whose gates match the race mission's (every centre within ``MATCH_TOL_M``), so uploading
circle8 flies the circle8 policy. A race no policy was trained for is refused with a
:class:`NavigatorError`, which the switcher reports and answers by flying the waypoint racer.

Rate: the policies act every ``dt_s`` of their environment (20 ms); the vehicle runs this
navigator every ``outer_div`` sensor cycles (5 at 250 Hz: 50 Hz) instead of ``CTRL_POS_DIV``.

Gate map from the camera (``PPO_GATE_CAM`` 1): the observation's gate corners come from
the uploaded map with each centre refined by the RGB camera (:class:`GateRefiner`, as the
waypoint racer does). The observations are relative to the estimate, so flying them cancels
the GPS's slowly wandering offset (0.3-0.7 m; the policies were trained to tolerate 0.4 m)
as well as the map's error. Gates not seen yet are moved by the mean correction of those
seen: on the exact maps the policies are trained for, that correction is the estimate's own
offset, common to every gate over a race (the GPS wander's time constant is 60 s). A frame is used only while the body rates are below
``PPO_CAM_RATE`` (a fast rotation makes the estimated pose at the frame's time less
certain). At the start the racer holds where it is until the first gate has been
located ``MIN_OBS_START`` times or ``PPO_CAM_WAIT`` has passed (about 0.1 s: three
frames at 30 Hz).

Gate progress, from the estimate and the (refined) map: the next gate is done when the
vehicle crosses its plane forward within the opening plus ``PASS_WINDOW_M``, as the waypoint
racer judges. After the last gate the racer brakes at ``BRAKE_MPS2`` while climbing above
the gates, to a point inside the fence, and holds there; the mission is complete (what
``progress().finished`` and MISSION_CURRENT report) once it has stopped there, and the
ground station lands it.
"""
from __future__ import annotations

import logging
import math
import os
from pathlib import Path

import numpy as np

from autopilot.messages import RatesSetpoint, Setpoint, TrajectorySetpoint, VehicleEstimate
from autopilot.mission import RaceMission
from autopilot.navigator.base import NavContext, Navigator, NavigatorError, NavProgress
from autopilot.navigator.gate_refiner import GateRefiner
from autopilot.params import ParamStore, declare

log = logging.getLogger("mavrace.navigator")

PPO_RACER_ID = 1
WEIGHTS_DIR = Path(__file__).resolve().parents[2] / "policy" / "weights"
MATCH_TOL_M = 0.5
PASS_WINDOW_M = 1.0
BRAKE_MPS2 = 12.0  # after the finish: stop at this deceleration (MPC_TILTMAX_AIR 55 deg: 14)
CLEAR_M = 1.5  # ... climbing to this far above the highest gate's top bar
FENCE_MARGIN_M = 2.0  # ... at a stop point this far inside the fence
STOPPED_MPS, STOPPED_DIST_M = 1.0, 1.5  # stopped: this slow, this near the stop point
STOP_TIMEOUT_S = 8.0  # the mission completes this long after the finish in any case
MIN_OBS_START = 3  # locations of the first gate wanted before lift-off
_CACHE: dict[str, object] = {}  # checkpoint path -> loaded policy (shared by instances)

PPO_GATE_CAM = declare("PPO_GATE_CAM", 1, min=0, max=1, is_int=True,
                       description="PPO racer: refine the gate map with the RGB camera "
                                   "(relative to the estimate) before and during the race")
PPO_CAM_RATE = declare("PPO_CAM_RATE", 1.5, unit="rad/s", min=0.0, max=20.0,
                       description="PPO racer: use a camera frame only while the body rate "
                                   "is below this")
PPO_CAM_RANGE = declare("PPO_CAM_RANGE", 8.0, unit="m", min=1.5, max=14.0,
                        description="PPO racer: locate a gate by camera only from nearer "
                                    "than this (an attitude error of 1 deg puts a gate seen "
                                    "from 8 m 0.14 m off)")
PPO_CAM_WAIT = declare("PPO_CAM_WAIT", 0.5, unit="s", min=0.0, max=10.0,
                       description="PPO racer: longest hold at the start for the first gate "
                                   "to be located by the camera (0: do not wait)")


def weights_dir() -> Path:
    return Path(os.environ.get("PPO_WEIGHTS_DIR", WEIGHTS_DIR))


def _load(path: Path):
    from policy.checkpoint import load_checkpoint
    key = str(path.resolve())
    if key not in _CACHE:
        _CACHE[key] = load_checkpoint(path)
    return _CACHE[key]


def find_policy(race: RaceMission, directory: Path | None = None):
    """The loaded checkpoint trained on this race's gates, or None."""
    d = directory or weights_dir()
    centres = np.array([g.position_ned_m for g in race.gates])
    for path in sorted(d.glob("*.pt")):
        try:
            pol = _load(path)
        except Exception as e:  # a foreign or broken file in the folder is skipped
            log.warning("PPO weights %s not usable: %s", path, e)
            continue
        gates = pol.meta.get("course", {}).get("gates", [])
        if len(gates) != len(centres) or int(pol.meta["course"].get("laps", 1)) != race.laps:
            continue
        trained = np.array([[g["north_m"], g["east_m"], g["down_m"]] for g in gates])
        if float(np.max(np.linalg.norm(trained - centres, axis=1))) <= MATCH_TOL_M:
            return pol
    return None


class PpoRacer(Navigator):
    name = "ppo"
    nav_id = PPO_RACER_ID
    outer_div = 5  # 50 Hz at the 250 Hz sensor rate: the policies' 20 ms step

    def __init__(self):
        self._policy = None
        self._race: RaceMission | None = None
        self._gates = None  # course Gates in race order (every lap)
        self.reset(0, None)

    def reset(self, now_us: int, est: VehicleEstimate | None,
              progress: NavProgress | None = None) -> None:
        p = progress or NavProgress()
        self._gate, self._lap, self._finished = p.item_index, p.lap, p.finished
        self._stopped = p.finished  # after the finish: braked to a stop at the hold point
        self._finish_us: int | None = None
        self._reached, self._missed = list(p.items_reached), list(p.items_missed)
        self._last_action = np.zeros(4, np.float32)
        self._plane_prev: float | None = None
        self._hold: np.ndarray | None = None
        self._start_us: int | None = None  # first update, for PPO_CAM_WAIT
        self._wait_at: np.ndarray | None = None  # where it holds while looking
        self._launched = p.item_index > 0 or p.lap > 0  # a switch in flight: no waiting
        self._n = p.items_per_lap
        self._laps = p.laps

    def progress(self) -> NavProgress:
        # The mission completes once the vehicle has stopped after the finish (a ground
        # station lands it then), not at the last gate: landing from 20 m/s would overshoot.
        return NavProgress(item_index=self._gate, lap=self._lap, laps=self._laps,
                           items_per_lap=self._n, finished=self._finished and self._stopped,
                           items_reached=tuple(self._reached), items_missed=tuple(self._missed))

    def _bind(self, race: RaceMission) -> None:
        if race is self._race:
            return
        pol = find_policy(race)
        if pol is None:
            raise NavigatorError(f"no PPO policy in {weights_dir()} was trained on this race "
                                 f"({len(race.gates)} gates x {race.laps} laps)")
        if pol.config.action.mode != "rates":
            raise NavigatorError(f"{pol.path}: a {pol.config.action.mode!r} policy; the "
                                 f"autopilot takes body rates and thrust only")
        from missions.course import Gate
        self._policy, self._race = pol, race
        self._n, self._laps = len(race.gates), race.laps
        one = [Gate(*map(float, g.position_ned_m), math.degrees(g.yaw_rad), g.width_m,
                    g.height_m, 0.1) for g in race.gates]
        self._gates = one * race.laps
        self._refiner = GateRefiner(race.gates)
        self._centres = [np.array(g.position_ned_m, float) for g in race.gates]  # as flown
        log.info("PPO racer flies %s (trained on %s)", pol.path, pol.meta["course"]["name"])

    def update(self, now_us: int, est: VehicleEstimate, ctx: NavContext) -> Setpoint:
        race = ctx.mission.race
        if race is None or not race.gates:
            raise NavigatorError("the PPO racer needs a race mission with gates")
        self._bind(race)
        p = np.asarray(est.position_ned_m, float)
        if not self._finished:
            self._look(ctx, est)
            self._check_gate(race, p)
        if self._finished:
            if self._hold is None:
                self._hold = self._stop_point(p, est.velocity_ned_mps, ctx)
                self._finish_us = now_us
            slow = float(np.linalg.norm(est.velocity_ned_mps)) < STOPPED_MPS
            near = float(np.linalg.norm(p - self._hold)) < STOPPED_DIST_M
            if (slow and near) or (now_us - self._finish_us) / 1e6 > STOP_TIMEOUT_S:
                self._stopped = True
            return Setpoint(trajectory=TrajectorySetpoint(
                position_ned_m=self._hold.copy(), velocity_ned_mps=np.zeros(3),
                max_accel_mps2=BRAKE_MPS2))
        if not self._launched:
            if self._start_us is None:
                self._start_us = now_us
                self._wait_at = p.copy()
            seen = self._refiner.observations[0] >= MIN_OBS_START
            waited = (now_us - self._start_us) / 1e6 >= float(ctx.params[PPO_CAM_WAIT])
            moving = float(np.hypot(*est.velocity_ned_mps[:2])) > 1.0  # a switch in flight
            if not (seen or waited or moving or not int(ctx.params[PPO_GATE_CAM])):
                return Setpoint(trajectory=TrajectorySetpoint(
                    position_ned_m=self._wait_at.copy(), velocity_ned_mps=np.zeros(3)))
            self._launched = True
            log.info("PPO racer starts after %.2f s (first gate located %d times)",
                     (now_us - self._start_us) / 1e6, self._refiner.observations[0])
        from policy.env.observation import build_observation
        cfg = self._policy.config
        obs = build_observation(p, est.velocity_ned_mps, est.quat_wxyz, self._gates,
                                self._lap * self._n + self._gate, spec=cfg.obs,
                                rates_frd_radps=est.rates_frd_radps,
                                last_action=self._last_action)
        a = np.clip(self._policy.act(obs[None, :])[0], -1.0, 1.0).astype(np.float32)
        self._last_action = a
        spec = cfg.action
        thrust = float(((a[0] + 1.0) / 2.0) ** spec.thrust_exponent)
        rates = np.asarray(a[1:4], float) * np.asarray(spec.rate_max_radps, float)
        return Setpoint(rates=RatesSetpoint(rates, thrust))

    def _stop_point(self, p: np.ndarray, v_ned: np.ndarray, ctx: NavContext) -> np.ndarray:
        """Where to stop after the finish: where braking at ``BRAKE_MPS2`` ends, pulled back
        along the way to stay ``FENCE_MARGIN_M`` inside the fence, and ``CLEAR_M`` above the
        highest gate (a finish at 20 m/s needs about 17 m to stop; on circle8 the first gate
        is 12 m beyond the last one)."""
        from autopilot.commander.geofence import fence_breach
        v = np.asarray(v_ned, float) * [1.0, 1.0, 0.0]
        stop = p + v * float(np.linalg.norm(v)) / (2 * BRAKE_MPS2)
        top = min(float(g.position_ned_m[2]) - g.height_m / 2 for g in self._race.gates)
        stop[2] = min(p[2], top - 0.1 - CLEAR_M)
        fence = ctx.fence
        if fence is not None:
            stop[2] = max(stop[2], float(ctx.home_ned_m[2]) - fence.max_alt_m + FENCE_MARGIN_M)
            home_alt = -float(ctx.home_ned_m[2])

            def inside(q):
                return fence_breach(fence, q, home_alt, apply_floor=False).distance_m \
                    <= -FENCE_MARGIN_M
            if not inside(stop):
                lo, hi = 0.0, 1.0  # fraction of the way from p to stop; p itself is inside
                start = np.array([p[0], p[1], stop[2]])
                for _ in range(20):
                    mid = (lo + hi) / 2
                    lo, hi = (mid, hi) if inside(start + mid * (stop - start)) else (lo, mid)
                stop = start + lo * (stop - start)
        return stop

    def camera_kinds(self, params: ParamStore) -> tuple[str, ...]:
        return ("rgb",) if int(params[PPO_GATE_CAM]) else ()

    def _look(self, ctx: NavContext, est: VehicleEstimate) -> None:
        """Refine the next gate and the one after from the latest RGB frame (slow rates
        only), and put the refined centres into the observation's gate list."""
        frames, models = ctx.camera_frames, ctx.camera_models
        if (not int(ctx.params[PPO_GATE_CAM]) or not frames or not models
                or "rgb" not in frames or "rgb" not in models):
            return
        if float(np.linalg.norm(est.rates_frd_radps)) > float(ctx.params[PPO_CAM_RATE]):
            return
        if not self._refiner.observe(frames["rgb"], models["rgb"], est.position_ned_m,
                                     est.quat_wxyz, (self._gate,),
                                     float(ctx.params[PPO_CAM_RANGE])):
            return
        # Seen gates take their refined centre; the others move by the seen ones' mean
        # correction: with an exact map that is the estimate's own offset (GPS wander), the
        # same for every gate over a race.
        seen = [i for i in range(self._n) if self._refiner.observations[i] > 0]
        mapped = [np.asarray(g.position_ned_m, float) for g in self._race.gates]
        shift = np.mean([self._refiner.centre(i) - mapped[i] for i in seen], axis=0)
        for i in range(self._n):
            c = self._refiner.centre(i) if i in seen else mapped[i] + shift
            self._centres[i] = c
            for k in range(i, len(self._gates), self._n):  # the same gate in every lap
                g = self._gates[k]
                self._gates[k] = type(g)(float(c[0]), float(c[1]), float(c[2]), g.yaw_deg,
                                         g.width_m, g.height_m, g.thickness_m)

    def _check_gate(self, race: RaceMission, p: np.ndarray) -> None:
        g = race.gates[self._gate]
        rel = p - self._centres[self._gate]
        s_now = float(g.normal_ned @ rel)
        if self._plane_prev is not None and self._plane_prev < 0.0 <= s_now:
            lateral = float(np.linalg.norm(rel - s_now * g.normal_ned))
            if lateral <= max(g.width_m, g.height_m) / 2 + PASS_WINDOW_M:
                self._reached.append(self._gate)
                if self._gate == self._n - 1 and self._lap == self._laps - 1:
                    self._finished = True
                else:
                    self._gate += 1
                    if self._gate == self._n:
                        self._gate, self._lap = 0, self._lap + 1
                s_now = None
        self._plane_prev = s_now
