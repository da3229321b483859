"""NavigatorSwitcher: flies the racer that ``NAV_RACER`` selects and swaps it mid-flight.

On a change of ``NAV_RACER`` (read from the context's parameters on every update) the new
racer is created from the registry, reset from the current estimate with the old racer's
progress (same next gate, lap and reached list), and for ``NAV_SW_BLEND`` seconds both racers
run: the output blends from the old one's setpoint to the new one's with a smoothstep weight
``w = 3 x^2 - 2 x^3``, ``x = (t - t_switch) / NAV_SW_BLEND``. The first setpoint after the
switch is therefore the old racer's own next setpoint to within ``w(dt / T)`` of the
difference (0.5 % at 50 Hz and 0.5 s), and the blend has no step in rate either. Progress
belongs to the new racer from the switch on.

Blending needs both setpoints at the trajectory level; a switch to or from a racer that emits
attitude or rates setpoints takes effect at once (the controller's own state keeps that
continuous). An id that is not registered keeps (or starts) the fallback racer, with a warning
that :meth:`NavigatorSwitcher.pop_notices` hands to the commander for a STATUSTEXT.
"""
from __future__ import annotations

import logging
import math

import numpy as np

from autopilot.messages import Setpoint, TrajectorySetpoint, VehicleEstimate
from autopilot.navigator.base import (NAV_RACER, REGISTRY, Navigator, NavContext,
                                      NavigatorRegistry, NavProgress)
from autopilot.params import declare
from missions.frames import wrap_pi

log = logging.getLogger("mavrace.navigator")

NAV_SW_BLEND = declare("NAV_SW_BLEND", 0.5, unit="s", min=0.0, max=5.0,
                       description="Time over which the setpoint blends from the old racer "
                                   "to the new one after NAV_RACER changes in flight")


def smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def _mix_vec(a, b, w: float, zero_if_none: bool):
    if a is None and b is None:
        return None
    if a is None:
        a = np.zeros(3) if zero_if_none else b
    if b is None:
        b = np.zeros(3) if zero_if_none else a
    return (1.0 - w) * np.asarray(a, float) + w * np.asarray(b, float)


def _mix_opt(a, b, w: float):
    if a is None or b is None:
        return b if a is None else a
    return (1.0 - w) * a + w * b


def blend_trajectory(a: TrajectorySetpoint, b: TrajectorySetpoint, w: float) -> TrajectorySetpoint:
    """``(1 - w) a + w b`` field by field; yaw along the shorter way round. A field missing on
    one side takes the other's value (feed-forwards count as zero)."""
    yaw = a.yaw_rad if b.yaw_rad is None else (
        b.yaw_rad if a.yaw_rad is None else a.yaw_rad + w * wrap_pi(b.yaw_rad - a.yaw_rad))
    return TrajectorySetpoint(
        position_ned_m=_mix_vec(a.position_ned_m, b.position_ned_m, w, zero_if_none=False),
        velocity_ned_mps=_mix_vec(a.velocity_ned_mps, b.velocity_ned_mps, w, True),
        acceleration_ned_mps2=_mix_vec(a.acceleration_ned_mps2, b.acceleration_ned_mps2, w,
                                       True),
        yaw_rad=None if yaw is None else wrap_pi(yaw),
        yawspeed_radps=_mix_opt(a.yawspeed_radps, b.yawspeed_radps, w),
        max_speed_mps=_mix_opt(a.max_speed_mps, b.max_speed_mps, w),
        max_accel_mps2=_mix_opt(a.max_accel_mps2, b.max_accel_mps2, w))


class NavigatorSwitcher:
    """Owns the active racer; see the module docstring. Pure: time is ``now_us``."""

    def __init__(self, registry: NavigatorRegistry = REGISTRY):
        self.registry = registry
        self.active: Navigator | None = None
        self.active_id: int | None = None  # the id actually flying
        self.requested_id: int | None = None  # the NAV_RACER value last seen
        self._pending: tuple[int, VehicleEstimate, NavProgress | None] | None = None
        self._old: Navigator | None = None
        self._blend_t0_us = 0
        self._blend_s = 0.0
        self._notices: list[str] = []
        self.switches = 0

    def reset(self, now_us: int, est: VehicleEstimate,
              progress: NavProgress | None = None) -> None:
        """Start (again) at the next update with the racer NAV_RACER selects then."""
        self.active = self._old = None
        self.active_id = self.requested_id = None
        self._pending = (int(now_us), est, progress)

    def progress(self) -> NavProgress:
        if self.active is not None:
            return self.active.progress()
        return self._pending[2] if self._pending and self._pending[2] else NavProgress()

    def camera_kinds(self, params) -> tuple[str, ...]:
        return self.active.camera_kinds(params) if self.active is not None else ()

    def pop_notices(self) -> list[str]:
        out, self._notices = self._notices, []
        return out

    @property
    def blending(self) -> bool:
        return self._old is not None

    def update(self, now_us: int, est: VehicleEstimate, ctx: NavContext) -> Setpoint:
        wanted = int(ctx.params[NAV_RACER])
        if self.active is None:
            if self._pending is None:
                self._pending = (int(now_us), est, None)
            _, _, progress = self._pending
            self._pending = None
            self.requested_id = wanted
            self.active_id, self.active = self._create(wanted)
            self.active.reset(now_us, est, progress)
        elif wanted != self.requested_id:
            self.requested_id = wanted
            self._switch(now_us, est, ctx, wanted)
        try:
            sp = self.active.update(now_us, est, ctx)
        except Exception as e:  # noqa: BLE001 - a failing racer must not take the vehicle down
            if self.active_id == self.registry.fallback_id:
                raise
            sp = self._fall_back(now_us, est, ctx, e)
        if self._old is None:
            return sp
        x = (now_us - self._blend_t0_us) * 1e-6 / self._blend_s if self._blend_s > 0 else 1.0
        if x >= 1.0:
            self._old = None
            return sp
        try:
            old_sp = self._old.update(now_us, est, ctx)
        except Exception as e:  # a failing old racer is dropped, not allowed to fail the new
            log.warning("navigator %s failed while blending out (%s); dropped", self._old, e)
            self._old = None
            return sp
        if old_sp.trajectory is None or sp.trajectory is None:
            self._old = None
            return sp
        return Setpoint(trajectory=blend_trajectory(old_sp.trajectory, sp.trajectory,
                                                    smoothstep(x)))

    # ----------------------------------------------------------------- internals
    def _fall_back(self, now_us: int, est: VehicleEstimate, ctx: NavContext,
                   error: Exception) -> Setpoint:
        """The active racer failed: the fallback racer takes over its progress at once."""
        name = self.active.name
        text = f"{name} racer cannot fly this race ({error}); flying the " \
               f"{self.registry.ids()[self.registry.fallback_id]} racer"
        log.warning(text)
        self._notices.append(text)
        progress = self.active.progress()
        new = self.registry.instantiate(self.registry.fallback_id)
        new.reset(now_us, est, progress if progress.items_per_lap else None)
        self._old = None
        self.active, self.active_id = new, self.registry.fallback_id
        return new.update(now_us, est, ctx)

    def outer_div(self) -> int | None:
        """The sensor cycles between updates the active racer wants (None: CTRL_POS_DIV)."""
        return getattr(self.active, "outer_div", None) if self.active is not None else None

    def _create(self, wanted: int) -> tuple[int, Navigator]:
        got, warning = self.registry.resolve(wanted)
        if warning:
            log.warning(warning)
            self._notices.append(warning)
        return got, self.registry.instantiate(got)

    def _switch(self, now_us: int, est: VehicleEstimate, ctx: NavContext, wanted: int) -> None:
        got, warning = self.registry.resolve(wanted)
        if warning:
            log.warning(warning)
            self._notices.append(warning)
        if got == self.active_id:
            return
        new = self.registry.instantiate(got)
        new.reset(now_us, est, self.active.progress())
        self._old, self.active, self.active_id = self.active, new, got
        self._blend_t0_us = int(now_us)
        self._blend_s = float(ctx.params[NAV_SW_BLEND])
        self.switches += 1
        log.info("navigator switched to %s (NAV_RACER %d)", new.name, wanted)
        if not math.isfinite(self._blend_s) or self._blend_s <= 0:
            self._old = None
