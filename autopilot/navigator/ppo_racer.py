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

Gate progress, from the estimate and the map only: the next gate is done when the vehicle
crosses its plane forward within the opening plus ``PASS_WINDOW_M``, as the waypoint racer
judges. After the last gate the racer brakes at ``BRAKE_MPS2`` and holds where it stops (the
commander lands).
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

log = logging.getLogger("mavrace.navigator")

PPO_RACER_ID = 1
WEIGHTS_DIR = Path(__file__).resolve().parents[2] / "policy" / "weights"
MATCH_TOL_M = 0.5
PASS_WINDOW_M = 1.0
BRAKE_MPS2 = 9.0  # after the finish: stop at this deceleration, then hold
_CACHE: dict[str, object] = {}  # checkpoint path -> loaded policy (shared by instances)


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
        self._reached, self._missed = list(p.items_reached), list(p.items_missed)
        self._last_action = np.zeros(4, np.float32)
        self._plane_prev: float | None = None
        self._hold: np.ndarray | None = None
        self._n = p.items_per_lap
        self._laps = p.laps

    def progress(self) -> NavProgress:
        return NavProgress(item_index=self._gate, lap=self._lap, laps=self._laps,
                           items_per_lap=self._n, finished=self._finished,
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
        log.info("PPO racer flies %s (trained on %s)", pol.path, pol.meta["course"]["name"])

    def update(self, now_us: int, est: VehicleEstimate, ctx: NavContext) -> Setpoint:
        race = ctx.mission.race
        if race is None or not race.gates:
            raise NavigatorError("the PPO racer needs a race mission with gates")
        self._bind(race)
        p = np.asarray(est.position_ned_m, float)
        if not self._finished:
            self._check_gate(race, p)
        if self._finished:
            if self._hold is None:  # stop where braking at BRAKE_MPS2 ends, level
                v = np.asarray(est.velocity_ned_mps, float) * [1.0, 1.0, 0.0]
                self._hold = p + v * float(np.linalg.norm(v)) / (2 * BRAKE_MPS2)
            return Setpoint(trajectory=TrajectorySetpoint(
                position_ned_m=self._hold.copy(), velocity_ned_mps=np.zeros(3),
                max_accel_mps2=BRAKE_MPS2))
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

    def _check_gate(self, race: RaceMission, p: np.ndarray) -> None:
        g = race.gates[self._gate]
        rel = p - g.position_ned_m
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
