"""Race sequencing through the autopilot's own commands: arm, take off, race, land, disarm.

This is what a ground station does over MAVLink (``mavrace race`` will); it lives here so that
the in-process runner, ``mavrace-autopilot --auto-race`` and the tests can fly a whole race
without one. It only calls the public commands of :class:`autopilot.vehicle.Autopilot`.
"""
from __future__ import annotations

from enum import Enum

from autopilot.commander import FlightMode
from autopilot.vehicle import Autopilot


class Phase(Enum):
    WAIT_ARMABLE = "waiting until armable"
    TAKEOFF = "taking off"
    RACE = "racing"
    LAND = "landing"
    DONE = "done"
    FAILED = "failed"


class RaceSequencer:
    def __init__(self, autopilot: Autopilot, armable_timeout_s: float = 30.0,
                 race_timeout_s: float = 300.0):
        self.ap = autopilot
        self.phase = Phase.WAIT_ARMABLE
        self.reason = ""
        self.t_phase_us: int | None = None
        self.armable_timeout_s = armable_timeout_s
        self.race_timeout_s = race_timeout_s
        self.times_s: dict[str, float] = {}
        self._in_mission = False

    @property
    def done(self) -> bool:
        return self.phase in (Phase.DONE, Phase.FAILED)

    def _go(self, phase: Phase, now_us: int) -> None:
        self.phase, self.t_phase_us = phase, now_us
        self.times_s[phase.name.lower()] = now_us / 1e6

    def _fail(self, why: str, now_us: int) -> None:
        self.reason = why
        self._go(Phase.FAILED, now_us)

    def update(self, now_us: int) -> None:
        st = self.ap.status
        if st is None or self.done:
            return
        if self.t_phase_us is None:
            self.t_phase_us = now_us
        elapsed = (now_us - self.t_phase_us) / 1e6
        if self.phase is Phase.WAIT_ARMABLE:
            if st.armable and st.position_valid:
                r = self.ap.arm()
                if not r.ok:
                    return self._fail(r.reason, now_us)
                r = self.ap.takeoff()
                if not r.ok:
                    return self._fail(r.reason, now_us)
                self._go(Phase.TAKEOFF, now_us)
            elif elapsed > self.armable_timeout_s:
                self._fail("not armable: " + "; ".join(st.prearm_failures), now_us)
        elif self.phase is Phase.TAKEOFF:
            if st.mode is FlightMode.AUTO_LOITER and st.armed:
                r = self.ap.set_mode(FlightMode.AUTO_MISSION)
                if not r.ok:
                    return self._fail(r.reason, now_us)
                self._go(Phase.RACE, now_us)
            elif elapsed > 30:
                self._fail("take-off did not complete in 30 s", now_us)
        elif self.phase is Phase.RACE:
            if not self._in_mission:
                self._in_mission = st.mode is FlightMode.AUTO_MISSION
                if not self._in_mission and elapsed > 2.0:
                    self._fail(f"AUTO.MISSION not entered (mode {st.mode})", now_us)
                return
            finished = self.ap.racers.progress().finished
            if finished or st.mode is FlightMode.AUTO_LOITER:
                self.ap.land()
                self._go(Phase.LAND, now_us)
            elif st.mode is not FlightMode.AUTO_MISSION:
                self._fail(f"left the mission: mode {st.mode}"
                           + (f" ({st.failsafe_cause})" if st.failsafe_cause else ""), now_us)
            elif elapsed > self.race_timeout_s:
                self._fail("race timed out", now_us)
        elif self.phase is Phase.LAND:
            if not st.armed:
                self._go(Phase.DONE, now_us)
            elif elapsed > 60:
                self._fail("landing did not complete in 60 s", now_us)

    def summary(self) -> str:
        if self.phase is Phase.FAILED:
            return f"race sequence failed: {self.reason}"
        return "race sequence done: " + ", ".join(f"{k} at {v:.1f} s"
                                                  for k, v in self.times_s.items())
