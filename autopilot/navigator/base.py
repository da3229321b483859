"""The navigator interface, its context and progress, and the registry of racers.

A navigator turns the vehicle estimate and the mission into one :class:`~autopilot.messages.
Setpoint` per update. It is a pure core: time is the ``now_us`` argument (the flyer's clock,
integer microseconds), parameters and mission arrive in the :class:`NavContext`, nothing is
read from a global. Frames are those of :mod:`missions.frames` (world NED).

Racers are chosen by the ``NAV_RACER`` parameter through :data:`REGISTRY`. A racer is
registered by id, name and either its class or a ``"module:Class"`` string (imported on first
use, so that a learned racer's heavy dependencies are loaded only when it is selected). Adding
one is one line at the bottom of this file::

    REGISTRY.register(1, "ppo", "autopilot.navigator.ppo_racer:PpoRacer")

An id that is not registered falls back to the waypoint racer (id 0) with a warning.
"""
from __future__ import annotations

import importlib
import logging
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Mapping

import numpy as np

from autopilot.messages import Setpoint, VehicleEstimate
from autopilot.mission import Mission
from autopilot.params import ParamStore, declare
from missions.course import Fence

log = logging.getLogger("mavrace.navigator")

NAV_RACER = declare("NAV_RACER", 0, min=0, max=15, is_int=True,
                    description="Racer flying AUTO.MISSION races: 0 waypoint, 1 ppo, 2 dqn, "
                                "3 vision (unknown ids fly the waypoint racer)")

WAYPOINT_RACER_ID = 0


class NavigatorError(ValueError):
    """A navigator or task was given something it cannot fly (bad section list, target
    outside the fence, no race in the mission)."""


# --------------------------------------------------------------------------- context
@dataclass(frozen=True)
class NavContext:
    """What a navigator sees besides the estimate, for one update.

    ``home_ned_m`` is the home position (where the vehicle armed, on the ground) in the
    estimator's NED frame. ``camera_frames`` maps a camera kind (``"rgb"``, ``"depth"``) to its
    latest frame (``sitl.camera.CameraFrame``), and ``camera_models`` to its intrinsics and mount,
    for the navigators that look; None when no camera is wired. ``fence``
    is the inclusion fence in force (None: no fence)."""
    mission: Mission
    home_ned_m: np.ndarray  # (3,)
    params: ParamStore
    camera_frames: Mapping[str, Any] | None = None
    fence: Fence | None = None
    camera_models: Mapping[str, Any] | None = None  # kind -> sitl.camera.CameraModel


@dataclass(frozen=True)
class NavProgress:
    """Where a navigator is in its mission; what MISSION_CURRENT and MISSION_ITEM_REACHED
    report, and what a navigator hands over to the one replacing it.

    ``item_index`` is the mission item (gate or waypoint, 0-based) being flown to, ``lap``
    the 0-based lap it belongs to. When ``finished``, ``item_index`` and ``lap`` name the last
    item. ``items_reached`` lists every item reached so far in order (gate indices repeat once
    per lap), ``items_missed`` those the navigator moved on from without passing them (its
    own judgement from its estimate and map; the referee's verdict may differ)."""
    item_index: int = 0
    lap: int = 0
    laps: int = 1
    items_per_lap: int = 0
    finished: bool = False
    items_reached: tuple[int, ...] = ()
    items_missed: tuple[int, ...] = ()

    @property
    def items_done(self) -> int:
        """Items done over all laps (reached or missed)."""
        return len(self.items_reached) + len(self.items_missed)


# --------------------------------------------------------------------------- interface
class Navigator(ABC):
    """A racer (or any AUTO.MISSION flyer): ``reset`` when it takes over, ``update`` once per
    control period, ``progress`` any time.

    ``reset`` starts the navigator from the current estimate; with ``progress`` it continues
    a mission another navigator had started (same next item, lap and reached list)."""
    name: ClassVar[str] = ""
    nav_id: ClassVar[int] = -1

    @abstractmethod
    def reset(self, now_us: int, est: VehicleEstimate,
              progress: NavProgress | None = None) -> None: ...

    @abstractmethod
    def update(self, now_us: int, est: VehicleEstimate, ctx: NavContext) -> Setpoint: ...

    @abstractmethod
    def progress(self) -> NavProgress: ...

    def camera_kinds(self, params: ParamStore) -> tuple[str, ...]:
        """The camera streams (``"rgb"``, ``"depth"``) this navigator looks at: the runner
        renders or receives only those. None by default."""
        return ()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, nav_id={self.nav_id})"


# --------------------------------------------------------------------------- registry
Factory = Callable[[], Navigator]


@dataclass
class _Entry:
    nav_id: int
    name: str
    target: Any  # a Navigator class/factory, or "module:Class"
    _factory: Factory | None = field(default=None, repr=False)

    def factory(self) -> Factory:
        if self._factory is None:
            if isinstance(self.target, str):
                module, _, attr = self.target.partition(":")
                self._factory = getattr(importlib.import_module(module), attr)
            else:
                self._factory = self.target
        return self._factory


class NavigatorRegistry:
    """Navigators by ``NAV_RACER`` id and by name."""

    def __init__(self, fallback_id: int = WAYPOINT_RACER_ID):
        self.fallback_id = fallback_id
        self._by_id: dict[int, _Entry] = {}

    def register(self, nav_id: int, name: str, target: Factory | str) -> None:
        if nav_id in self._by_id:
            raise ValueError(f"navigator id {nav_id} is already {self._by_id[nav_id].name!r}")
        if any(e.name == name for e in self._by_id.values()):
            raise ValueError(f"navigator name {name!r} is already registered")
        self._by_id[int(nav_id)] = _Entry(int(nav_id), name, target)

    def ids(self) -> dict[int, str]:
        return {i: e.name for i, e in sorted(self._by_id.items())}

    def id_of(self, name: str) -> int:
        for e in self._by_id.values():
            if e.name == name:
                return e.nav_id
        raise KeyError(f"no navigator named {name!r} (known: {', '.join(self.ids().values())})")

    def resolve(self, nav_id: int) -> tuple[int, str | None]:
        """The id that will fly for ``nav_id``, and a warning when it is not ``nav_id``."""
        if nav_id in self._by_id:
            return nav_id, None
        fb = self._by_id[self.fallback_id]
        return fb.nav_id, (f"NAV_RACER {nav_id} is not available (known: "
                           f"{', '.join(f'{i} {n}' for i, n in self.ids().items())}); "
                           f"flying the {fb.name} racer")

    def instantiate(self, nav_id: int) -> Navigator:
        """A new navigator of exactly ``nav_id`` (KeyError when it is not registered)."""
        return self._by_id[nav_id].factory()()

    def create(self, nav_id: int) -> Navigator:
        """A new navigator for ``nav_id``; unknown ids give the fallback, with a warning."""
        got, warning = self.resolve(nav_id)
        if warning:
            log.warning(warning)
        return self.instantiate(got)


REGISTRY = NavigatorRegistry()
REGISTRY.register(WAYPOINT_RACER_ID, "waypoint", "autopilot.navigator.waypoint_racer:WaypointRacer")
REGISTRY.register(1, "ppo", "autopilot.navigator.ppo_racer:PpoRacer")
REGISTRY.register(2, "dqn", "autopilot.navigator.dqn_racer:DqnRacer")
REGISTRY.register(3, "vision", "autopilot.navigator.vision_racer:VisionRacer")
