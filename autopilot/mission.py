"""Missions as the autopilot holds them: plain waypoint missions and race missions.

A race course reaches the autopilot as a mission (gates in order with their yaw and size, and
the number of laps) plus a fence; the MAVLink endpoint turns uploaded items into these types
and back. Positions are in the estimator's local NED frame (metres).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from missions.course import Course, Fence
from missions.gatemap import flyer_gates


@dataclass(frozen=True)
class RaceGate:
    position_ned_m: np.ndarray  # (3,) gate centre as given by the map
    yaw_rad: float  # direction of flight through the gate
    width_m: float
    height_m: float

    @property
    def normal_ned(self) -> np.ndarray:
        return np.array([math.cos(self.yaw_rad), math.sin(self.yaw_rad), 0.0])


@dataclass(frozen=True)
class Waypoint:
    position_ned_m: np.ndarray  # (3,)
    yaw_rad: float | None = None
    acceptance_radius_m: float = 1.0


@dataclass(frozen=True)
class RaceMission:
    gates: tuple[RaceGate, ...]
    laps: int = 1
    takeoff_alt_m: float | None = None  # None: MIS_TAKEOFF_ALT
    goal_ned_m: np.ndarray | None = None  # (3,) a course's goal (seed 003), flown after the gates
    goal_radius_m: float = 0.0  # the goal counts as reached within this distance
    goal_yaw_rad: float | None = None  # heading held on the way to the goal (the course's start)

    def sequence(self) -> list[tuple[int, int]]:
        """(lap, gate index) in flight order."""
        return [(lap, i) for lap in range(self.laps) for i in range(len(self.gates))]


@dataclass(frozen=True)
class Mission:
    """What AUTO.MISSION flies: a race, or plain waypoints. ``fence`` is the inclusion fence."""
    race: RaceMission | None = None
    waypoints: tuple[Waypoint, ...] = ()
    fence: Fence | None = None

    @property
    def empty(self) -> bool:
        return self.race is None and not self.waypoints


def race_mission_from_course(course: Course, noisy_map: bool = True) -> Mission:
    """The mission a ground station would upload for ``course``: the flyer's gate map (with
    the course's map noise when ``noisy_map``), the laps and the fence; on a course with a goal
    also the goal (in process only: the MAVLink race encoding carries gates, not a goal)."""
    gates = tuple(RaceGate(np.array(g.center_ned_m, dtype=float), math.radians(g.yaw_deg),
                           g.width_m, g.height_m) for g in flyer_gates(course, noisy_map))
    goal = course.goal
    if goal is None:
        return Mission(race=RaceMission(gates, course.laps), fence=course.fence)
    # a goal course (the neighbourhood) takes off to the goal's altitude and flies to the goal
    return Mission(race=RaceMission(gates, course.laps, takeoff_alt_m=-goal.down_m,
                                    goal_ned_m=np.array([goal.north_m, goal.east_m, goal.down_m]),
                                    goal_radius_m=goal.radius_m,
                                    goal_yaw_rad=math.radians(course.start.yaw_deg)),
                   fence=course.fence)
