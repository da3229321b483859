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

import jsbsim
import numpy as np

from missions.frames import quat_to_rotmat
from missions.course import Pose, Wind
from sitl.airframe import Airframe

FT = 0.3048  # metres per foot
LBF = 4.4482216152605  # newtons per pound-force
SLUG = 14.59390294  # kilograms per slug
# WGS-84, for placing the vehicle and turning JSBSim's ECEF into local NED.
WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3

jsbsim.FGJSBBase().debug_lvl = 0  # silence JSBSim's start-up banner process-wide
_new = object.__new__


def floats(v) -> tuple[float, ...]:
    """A vector (numpy array or sequence) as a tuple of Python floats."""
    return tuple(v.tolist()) if type(v) is np.ndarray else tuple(float(x) for x in v)


def vector_property(name: str, doc: str) -> property:
    """Read-only attribute ``name`` of a record (:class:`TrueState`, the IMU sample) that holds
    a vector as a tuple of floats in slot ``_name`` and shows it as a numpy array, made on first
    access and kept in slot ``_name_array``. Those records are built at the IMU rate and read
    mostly by scalar code (sensors, referee, link), which takes ``_name`` and so never pays for
    an array it does not need."""
    tup, arr = f"_{name}", f"_{name}_array"

    def get(self):
        a = getattr(self, arr, None)
        if a is None:
            a = np.array(getattr(self, tup))
            setattr(self, arr, a)
        return a
    return property(get, doc=doc)


def vector_slots(names: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(f"_{n}" for n in names) + tuple(f"_{n}_array" for n in names)


class TrueState:
    """Ground truth at ``time_us``. World NED, body FRD.

    Fields, in constructor order: ``time_us``; the vectors ``position_ned_m`` (3,),
    ``velocity_ned_mps`` (3,) relative to the ground, ``quat_wxyz`` (4,) body -> world,
    ``rates_frd_radps`` (3,) body rates p, q, r, ``specific_force_frd_mps2`` (3,) what an ideal
    accelerometer reads, ``motor_rpm`` (n,), ``motor_current_a`` (n,); ``on_ground``.

    The vectors read as numpy arrays (made on first access: see :func:`vector_property`); the
    same values as tuples of floats are ``_position_ned_m`` and so on. Immutable by convention:
    one is built per IMU period and shared by the sensors, the referee and the link, so never
    modify it or its arrays. ``FIELDS`` lists the fields (it has slots, no ``vars()``).
    """
    FIELDS = ("time_us", "position_ned_m", "velocity_ned_mps", "quat_wxyz", "rates_frd_radps",
              "specific_force_frd_mps2", "motor_rpm", "motor_current_a", "on_ground")
    VECTORS = FIELDS[1:-1]
    __slots__ = ("time_us", "on_ground") + vector_slots(VECTORS)

    position_ned_m = vector_property("position_ned_m", "(3,) NED, metres")
    velocity_ned_mps = vector_property("velocity_ned_mps", "(3,) NED, relative to the ground")
    quat_wxyz = vector_property("quat_wxyz", "(4,) body -> world")
    rates_frd_radps = vector_property("rates_frd_radps", "(3,) body angular rate p, q, r")
    specific_force_frd_mps2 = vector_property("specific_force_frd_mps2",
                                              "(3,) what an ideal accelerometer reads")
    motor_rpm = vector_property("motor_rpm", "(n,)")
    motor_current_a = vector_property("motor_current_a", "(n,)")

    def __init__(self, time_us: int, position_ned_m, velocity_ned_mps, quat_wxyz,
                 rates_frd_radps, specific_force_frd_mps2, motor_rpm, motor_current_a,
                 on_ground: bool):
        self.time_us, self.on_ground = time_us, on_ground
        for name, value in zip(self.VECTORS, (position_ned_m, velocity_ned_mps, quat_wxyz,
                                              rates_frd_radps, specific_force_frd_mps2,
                                              motor_rpm, motor_current_a)):
            setattr(self, f"_{name}", floats(value))
            setattr(self, f"_{name}_array", value)  # read back as given

    def __repr__(self) -> str:
        vectors = ", ".join(f"{n}={getattr(self, n)!r}" for n in self.VECTORS)
        return f"TrueState(time_us={self.time_us!r}, {vectors}, on_ground={self.on_ground!r})"


def _diverged(v: list[float]) -> bool:
    """:meth:`Multirotor.diverged` of node values ``v`` (:meth:`Multirotor.read`): a velocity
    component beyond 500 ft/s, a body rate beyond 150 rad/s, or any of them or of the Euler
    angles not finite (a range test is False for NaN, so it also catches those)."""
    _, _, _, vn, ve, vd, phi, theta, psi, p, q, r = v[:12]
    return not (-500.0 <= vn <= 500.0 and -500.0 <= ve <= 500.0 and -500.0 <= vd <= 500.0
                and -150.0 <= p <= 150.0 and -150.0 <= q <= 150.0 and -150.0 <= r <= 150.0
                and math.isfinite(phi) and math.isfinite(theta) and math.isfinite(psi))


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
        # Bound methods of the node handles: the per-step loops call them directly.
        self._throttle_setters = [n.set_double_value for n in self._throttle_nodes]
        self._getters = [n.get_double_value for n in self._state_nodes + self._motor_nodes]
        self._wind_setters = [node(f"atmosphere/wind-{d}-fps").set_double_value
                              for d in ("north", "east", "down")]
        self._cmd = [0.0] * self.n_motors
        self._dt_us = int(round(self.dt_s * 1e6))  # what step(1) adds to time_us
        self.time_us = 0
        self.resets = 0
        self._rm, self._rn, self._lat0_deg, self._lon0_deg = rm, rn, origin_lat_deg, origin_lon_deg

        # Local NED frame anchored at the start point, rotated at the start's latitude.
        lat_r, lon_r = math.radians(lat), math.radians(lon)
        self._r_ecef_ned = _ecef_to_ned_rotation(lat_r, lon_r)
        self._ecef0 = _geodetic_to_ecef(lat_r, lon_r, origin_alt_m - start.down_m)
        self._ecef0_list, self._start_list = self._ecef0.tolist(), self._start_ned.tolist()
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

    def diverged(self, values: list[float] | None = None) -> bool:
        """True once the integration has left physical ground (NaN, or body rates beyond
        anything a rigid quadrotor survives): only a wreck tumbling on stiff contacts does it.
        ``values``: what :meth:`read` returned now, if the caller has it."""
        return _diverged(values if values is not None else [g() for g in self._getters])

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
        # Runs every physics step when gusty: scalar arithmetic (the same bits as numpy's
        # element-wise) and property handles instead of name lookups.
        w = self.wind
        g = self.gust_ned_mps.tolist()
        if w.gust_std_mps > 0:
            # First-order Gauss-Markov gust: g' = -g/tau + sigma*sqrt(2/tau)*white
            a = math.exp(-self.dt_s / w.gust_tau_s)
            c = w.gust_std_mps * math.sqrt(1 - a * a)
            z = self.rng.standard_normal(3).tolist()
            g = [a * g[0] + c * z[0], a * g[1] + c * z[1], a * g[2] + c * z[2]]
            self.gust_ned_mps = np.array(g)
        if w.gust_std_mps > 0 or any(w.mean_ned_mps):
            mean = w.mean_ned_mps
            for set_value, m, gi in zip(self._wind_setters, mean, g):
                set_value((m + gi) / FT)

    def set_motors(self, motor_cmd) -> None:
        """Per-motor commands in [0, 1], already validated and clamped by the caller."""
        self._cmd = [float(c) for c in motor_cmd]

    def step(self, n: int = 1) -> None:
        self._run(n)
        self.time_us += int(round(n * self.dt_s * 1e6))

    def step_each(self, n: int) -> None:
        """``n`` calls of ``step(1)``: the same physics, and time advanced by ``n`` rounded
        steps (which differs from ``step(n)`` when a step is not a whole microsecond)."""
        self._run(n)
        self.time_us += n * self._dt_us

    def _run(self, n: int) -> None:
        run, setters, cmd = self.fdm.run, self._throttle_setters, self._cmd
        gusty = self.wind.gust_std_mps > 0
        for _ in range(n):
            # JSBSim's FCS may rewrite inputs every frame; set each time.
            for set_value, c in zip(setters, cmd):
                set_value(c)
            run()
            if gusty:
                self._apply_wind()

    # ------------------------------------------------------------------ state
    def position_ned_m(self) -> np.ndarray:
        ecef = np.array([n.get_double_value() for n in self._state_nodes[:3]]) * FT
        return self._start_ned + self._r_ecef_ned @ (ecef - self._ecef0)

    def read(self) -> list[float]:
        """Every state and motor node value, in the order :meth:`state_from` expects."""
        return [g() for g in self._getters]

    def state(self) -> TrueState:
        return self.state_from([g() for g in self._getters])

    def state_from(self, v: list[float]) -> TrueState:
        """The :class:`TrueState` of node values ``v`` read by :meth:`read` at this time.

        Scalar arithmetic replaces numpy's where the result is the same to the bit (element-
        wise IEEE operations); the ECEF-to-NED product stays a numpy matmul, whose BLAS kernel
        rounds differently from a scalar dot product.
        """
        # Reading order: ECEF position (ft), NED velocity (ft/s), Euler angles, body rates,
        # total body forces (lbf), gear force, mass (slugs), then rpm and current per motor.
        ecef0 = self._ecef0_list
        d = np.array((v[0] * FT - ecef0[0], v[1] * FT - ecef0[1], v[2] * FT - ecef0[2]))
        k = LBF / (v[16] * SLUG)  # pound-force to specific force
        # missions.frames.euler_to_quat, inlined with its products shared (same rounding).
        cr, sr = math.cos(v[6] / 2), math.sin(v[6] / 2)
        cp, sp = math.cos(v[7] / 2), math.sin(v[7] / 2)
        cy, sy = math.cos(v[8] / 2), math.sin(v[8] / 2)
        crcp, srsp, srcp, crsp = cr * cp, sr * sp, sr * cp, cr * sp
        n = self.n_motors
        ned = (self._r_ecef_ned @ d).tolist()
        s0 = self._start_list
        st = _new(TrueState)  # without __init__: the float tuples only
        st.time_us = self.time_us
        st._position_ned_m = (s0[0] + ned[0], s0[1] + ned[1], s0[2] + ned[2])
        st._velocity_ned_mps = (v[3] * FT, v[4] * FT, v[5] * FT)
        st._quat_wxyz = (crcp * cy + srsp * sy, srcp * cy - crsp * sy, crsp * cy + srcp * sy,
                         crcp * sy - srsp * cy)
        st._rates_frd_radps = tuple(v[9:12])
        st._specific_force_frd_mps2 = (v[12] * k, v[13] * k, v[14] * k)
        st._motor_rpm = tuple(v[17:17 + n])
        st._motor_current_a = tuple(v[17 + n:17 + 2 * n])
        st.on_ground = abs(v[15]) > 1e-6
        return st

    def rotation(self) -> np.ndarray:
        return quat_to_rotmat(self.state().quat_wxyz)
