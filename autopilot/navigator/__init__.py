"""The navigator: what flies AUTO modes. Racers (selected by ``NAV_RACER``) fly race missions;
tasks fly take-off, hold, land, return and plain waypoint missions.

Public API::

    from autopilot.navigator import (NavContext, NavProgress, Navigator, NavigatorSwitcher,
                                     REGISTRY, WaypointRacer, SectionParams, Takeoff, Hold,
                                     Land, ReturnToLaunch, MissionRunner, CruiseSpeed)
"""
from autopilot.navigator.base import (NAV_RACER, REGISTRY, NavContext, Navigator,
                                      NavigatorError, NavigatorRegistry, NavProgress)
from autopilot.navigator.switcher import NAV_SW_BLEND, NavigatorSwitcher
from autopilot.navigator.tasks import (CruiseSpeed, Hold, Land, MissionRunner, ReturnToLaunch,
                                       RtlPhase, Takeoff, Task)
from autopilot.navigator.waypoint_racer import SectionParams, WaypointRacer
from autopilot.navigator import dqn_racer as _dqn_racer  # noqa: F401  (NAV_DQN_* params)
from autopilot.navigator import ppo_racer as _ppo_racer  # noqa: F401  (PPO_* params)
from autopilot.perception import cnn_detector as _cnn  # noqa: F401  (VIS_CNN_* params)
from autopilot.navigator import vision_racer as _vision_racer  # noqa: F401  (VIS_* params)

__all__ = ["NAV_RACER", "NAV_SW_BLEND", "REGISTRY", "CruiseSpeed", "Hold", "Land",
           "MissionRunner", "NavContext", "NavProgress", "Navigator", "NavigatorError",
           "NavigatorRegistry", "NavigatorSwitcher", "ReturnToLaunch", "RtlPhase",
           "SectionParams", "Takeoff", "Task", "WaypointRacer"]
