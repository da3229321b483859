"""Rigid-body multirotor dynamics on JSBSim.

:class:`Multirotor` owns one ``FGFDMExec``. It is driven by per-motor commands in [0, 1]
(throttle of each brushless motor, PX4 quad-X order) and reports the true state in mavrace's
frames (NED world, FRD body, quaternion w-x-y-z; see :mod:`missions.frames`).

JSBSim integrates the 6-DoF equations, the brushless-motor and propeller models (thrust and
torque from the C_THRUST/C_POWER tables, rotor inertia gives the spin-up lag), body drag and the
ground contacts. Wind is set as JSBSim's wind vector; the gusts are a first-order Gauss-Markov
process seeded by the simulator so a run is reproducible.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import jsbsim
import numpy as np

from missions.frames import euler_to_quat, quat_to_rotmat
from missions.course import Pose, Wind
from sitl.airframe import Airframe

FT = 0.3048  # metres per foot
LBF = 4.4482216152605  # newtons per pound-force
SLUG = 14.59390294  # kilograms per slug
# WGS-84, for placing the vehicle and turning JSBSim's ECEF into local NED.
WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3

jsbsim.FGJSBBase().debug_lvl = 0  # silence JSBSim's start-up banner process-wide


@dataclass(frozen=True)
class TrueState:
    """Ground truth at ``time_us``. World NED, body FRD."""
    time_us: int
    position_ned_m: np.ndarray  # (3,)
    velocity_ned_mps: np.ndarray  # (3,) relative to the ground
    quat_wxyz: np.ndarray  # (4,) body -> world
    rates_frd_radps: np.ndarray  # (3,) body angular rate p, q, r
    specific_force_frd_mps2: np.ndarray  # (3,) what an ideal accelerometer reads
    motor_rpm: np.ndarray  # (n,)
    motor_current_a: np.ndarray  # (n,)
    on_ground: bool


def _geodetic_to_ecef(lat_rad: float, lon_rad: float, h_m: float) -> np.ndarray:
    n = WGS84_A / math.sqrt(1 - WGS84_E2 * math.sin(lat_rad) ** 2)
    return np.array([(n + h_m) * math.cos(lat_rad) * math.cos(lon_rad),
                     (n + h_m) * math.cos(lat_rad) * math.sin(lon_rad),
                     (n * (1 - WGS84_E2) + h_m) * math.sin(lat_rad)])


def _ecef_to_ned_rotation(lat_rad: float, lon_rad: float) -> np.ndarray:
    sl, cl = math.sin(lat_rad), math.cos(lat_rad)
    so, co = math.sin(lon_rad), math.cos(lon_rad)
    return np.array([[-sl * co, -sl * so, cl], [-so, co, 0.0], [-cl * co, -cl * so, -sl]])


class Multirotor:
    """A JSBSim multirotor placed on a course's start pose.

    ``step(motor_cmd, n)`` advances ``n`` physics steps of ``1 / physics_hz`` seconds.
    """

    def __init__(self, airframe: Airframe, origin_lat_deg: float, origin_lon_deg: float,
                 origin_alt_m: float, start: Pose, physics_hz: float = 500.0,
                 wind: Wind | None = None, seed: int = 0):
        if physics_hz < 400:
            raise ValueError(f"physics_hz must be >= 400, got {physics_hz}")
        self.airframe = airframe
        self.dt_s = 1.0 / physics_hz
        self.n_motors = airframe.motor_count
        self.wind = wind or Wind()
        self.rng = np.random.default_rng(seed)
        self.gust_ned_mps = np.zeros(3)

        fdm = jsbsim.FGFDMExec(None)
        fdm.set_debug_level(0)
        root = str(airframe.model_dir.parent)
        if not fdm.load_model_with_paths(airframe.name, root, str(airframe.engine_dir), root):
            raise RuntimeError(f"JSBSim could not load airframe {airframe.name!r}")
        fdm.set_dt(self.dt_s)
        self.fdm = fdm

        # Place the start pose: a local tangent offset from the course origin (WGS-84 radii).
        lat0 = math.radians(origin_lat_deg)
        rn = WGS84_A / math.sqrt(1 - WGS84_E2 * math.sin(lat0) ** 2)
        rm = rn * (1 - WGS84_E2) / (1 - WGS84_E2 * math.sin(lat0) ** 2)
        lat = origin_lat_deg + math.degrees(start.north_m / rm)
        lon = origin_lon_deg + math.degrees(start.east_m / (rn * math.cos(lat0)))
        self._terrain_ft = origin_alt_m / FT
        self._start_ned = np.array([start.north_m, start.east_m, start.down_m])
        self._place(lat, lon, start.yaw_deg, -start.down_m)
        pm = fdm.get_property_manager()
        node = lambda name: pm.get_node(name, False)  # noqa: E731 - property handles
        self._throttle_nodes = [node(f"fcs/throttle-cmd-norm[{i}]")
                                for i in range(self.n_motors)]
        # Read every step of the state through node handles (a name lookup costs ~8x more).
        self._state_nodes = [node(n) for n in (
            "position/ecef-x-ft", "position/ecef-y-ft", "position/ecef-z-ft",
            "velocities/v-north-fps", "velocities/v-east-fps", "velocities/v-down-fps",
            "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
            "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
            "forces/fbx-total-lbs", "forces/fby-total-lbs", "forces/fbz-total-lbs",
            "forces/fbz-gear-lbs", "inertia/mass-slugs")]
        self._motor_nodes = [node(f"propulsion/engine[{i}]/propeller-rpm")
                             for i in range(self.n_motors)] + \
            [node(f"propulsion/engine[{i}]/current-amperes") for i in range(self.n_motors)]
        self._cmd = [0.0] * self.n_motors
        self.time_us = 0
        self.resets = 0
        self._rm, self._rn, self._lat0_deg, self._lon0_deg = rm, rn, origin_lat_deg, origin_lon_deg

        # Local NED frame anchored at the start point, rotated at the start's latitude.
        lat_r, lon_r = math.radians(lat), math.radians(lon)
        self._r_ecef_ned = _ecef_to_ned_rotation(lat_r, lon_r)
        self._ecef0 = _geodetic_to_ecef(lat_r, lon_r, origin_alt_m - start.down_m)
        if start.down_m >= -0.05:
            self._settle()
        self._apply_wind()

    def _place(self, lat_deg: float, lon_deg: float, yaw_deg: float, height_m: float) -> None:
        fdm = self.fdm
        fdm["ic/lat-geod-deg"] = lat_deg
        fdm["ic/long-gc-deg"] = lon_deg
        fdm["ic/terrain-elevation-ft"] = self._terrain_ft
        fdm["ic/psi-true-deg"] = yaw_deg % 360.0
        fdm["ic/theta-deg"] = 0.0
        fdm["ic/phi-deg"] = 0.0
        fdm["ic/u-fps"] = fdm["ic/v-fps"] = fdm["ic/w-fps"] = 0.0
        fdm["ic/p-rad_sec"] = fdm["ic/q-rad_sec"] = fdm["ic/r-rad_sec"] = 0.0
        fdm["ic/h-agl-ft"] = (height_m if height_m > 0.05 else 0.0) / FT
        if not fdm.run_ic():
            raise RuntimeError("JSBSim rejected the initial conditions")
        fdm["propulsion/set-running"] = -1

    def diverged(self) -> bool:
        """True once the integration has left physical ground (NaN, or body rates beyond
        anything a rigid quadrotor survives): only a wreck tumbling on stiff contacts does it."""
        v = [n.get_double_value() for n in self._state_nodes[3:12]]
        return not all(math.isfinite(x) for x in v) or max(abs(x) for x in v[6:9]) > 150.0 \
            or max(abs(x) for x in v[0:3]) > 500.0

    def reset_on_ground(self) -> None:
        """Put a wreck back at rest on the ground where it lies, motors stopped."""
        pos = self.position_ned_m()
        if not np.all(np.isfinite(pos)):
            pos = self._start_ned.copy()
        lat = self._lat0_deg + math.degrees(pos[0] / self._rm)
        lon = self._lon0_deg + math.degrees(pos[1] / (self._rn * math.cos(
            math.radians(self._lat0_deg))))
        self._cmd = [0.0] * self.n_motors
        self._place(lat, lon, 0.0, 0.0)
        self._settle()
        self.resets += 1

    # ------------------------------------------------------------------ stepping
    def _settle(self) -> None:
        """Let the feet take the weight before time zero, so the vehicle starts at rest."""
        for _ in range(int(1.0 / self.dt_s)):
            self._set_throttles()
            self.fdm.run()

    def _set_throttles(self) -> None:
        for node, c in zip(self._throttle_nodes, self._cmd):
            node.set_double_value(c)

    def _apply_wind(self) -> None:
        w = self.wind
        if w.gust_std_mps > 0:
            # First-order Gauss-Markov gust: g' = -g/tau + sigma*sqrt(2/tau)*white
            a = math.exp(-self.dt_s / w.gust_tau_s)
            self.gust_ned_mps = a * self.gust_ned_mps + w.gust_std_mps * math.sqrt(1 - a * a) \
                * self.rng.standard_normal(3)
        total = np.asarray(w.mean_ned_mps) + self.gust_ned_mps
        if w.gust_std_mps > 0 or any(w.mean_ned_mps):
            self.fdm["atmosphere/wind-north-fps"] = total[0] / FT
            self.fdm["atmosphere/wind-east-fps"] = total[1] / FT
            self.fdm["atmosphere/wind-down-fps"] = total[2] / FT

    def set_motors(self, motor_cmd) -> None:
        """Per-motor commands in [0, 1], already validated and clamped by the caller."""
        self._cmd = [float(c) for c in motor_cmd]

    def step(self, n: int = 1) -> None:
        fdm = self.fdm
        for _ in range(n):
            self._set_throttles()  # JSBSim's FCS may rewrite inputs every frame; set each time
            fdm.run()
            if self.wind.gust_std_mps > 0:
                self._apply_wind()
        self.time_us += int(round(n * self.dt_s * 1e6))

    # ------------------------------------------------------------------ state
    def position_ned_m(self) -> np.ndarray:
        ecef = np.array([n.get_double_value() for n in self._state_nodes[:3]]) * FT
        return self._start_ned + self._r_ecef_ned @ (ecef - self._ecef0)

    def state(self) -> TrueState:
        v = [n.get_double_value() for n in self._state_nodes]
        m = [n.get_double_value() for n in self._motor_nodes]
        ecef = np.array(v[0:3]) * FT
        k = LBF / (v[16] * SLUG)  # pound-force to specific force
        return TrueState(
            time_us=self.time_us,
            position_ned_m=self._start_ned + self._r_ecef_ned @ (ecef - self._ecef0),
            velocity_ned_mps=np.array(v[3:6]) * FT,
            quat_wxyz=euler_to_quat(v[6], v[7], v[8]),
            rates_frd_radps=np.array(v[9:12]),
            specific_force_frd_mps2=np.array(v[12:15]) * k,
            motor_rpm=np.array(m[:self.n_motors]),
            motor_current_a=np.array(m[self.n_motors:]),
            on_ground=abs(v[15]) > 1e-6,
        )

    def rotation(self) -> np.ndarray:
        return quat_to_rotmat(self.state().quat_wxyz)
