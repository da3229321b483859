"""The control cascade: setpoint + estimate -> motor commands, one call per control step.

Which stages run depends on the setpoint's level (``Setpoint.kind``)::

    trajectory: PositionControl -> AttitudeControl -> RateControl -> QuadXMixer
    attitude:                      AttitudeControl -> RateControl -> QuadXMixer
    rates:                                            RateControl -> QuadXMixer

PositionControl runs every ``CTRL_MPC_DIV`` steps (125 Hz in the 250 Hz loop, as PX4 runs
mc_pos_control at about 100 Hz below its attitude and rate loops), integrating over the time
since it last ran; in between the attitude loop tracks its last attitude setpoint.

The hover thrust estimator runs beside them in every mode while the vehicle is armed, in the
air and in quasi-steady flight (a second after lift-off, slow, not accelerating hard), on
0.2 s averages of thrust and vertical acceleration. While it converges its estimate replaces
the position controller's hover thrust directly; once converged it is handed over without a
thrust step (the vertical integrator absorbs the change).

Rules:

* Disarmed: motors 0 and every core reset, so that arming starts from scratch.
* Landed: the rate and velocity integrators are held at zero, the hover thrust estimator
  pauses, and the minimum collective thrust is 0 (so the motors can spool from zero).
* Bumpless switching between setpoint levels: nothing is re-initialized on a switch. The rate
  integrators, the derivative filters and the hover thrust estimate run continuously; the
  velocity integrator (the disturbance estimate) is frozen while another level flies and
  picked up again unchanged; a trajectory setpoint without a yaw latches the heading at the
  moment of the switch, never an old one. What the controller outputs after a switch is then
  only what the new setpoint itself asks for.

Time is an argument: ``update(now_us, dt_s, ...)``; ``now_us`` only stamps the output.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.control.attitude import AttitudeControl
from autopilot.control.hover_thrust import HTE_VXY_THR, HTE_VZ_THR, HoverThrustEstimator
from autopilot.control.mixer import QuadXMixer
from autopilot.control.position import MPC_THR_HOVER, MPC_THR_MIN, PositionControl
from autopilot.control.quat import yaw_of
from autopilot.control.rate import RateControl
from autopilot.messages import ActuatorOutputs, Setpoint, VehicleEstimate
from autopilot.params import ParamStore, declare

MPC_VELD_LP = declare("MPC_VELD_LP", 5.0, unit="Hz", min=0.0, max=10.0,
                      description="Low-pass cutoff of the numerical velocity derivative "
                                  "(velocity D term and hover thrust estimator); 0 = off")

CTRL_MPC_DIV = declare("CTRL_MPC_DIV", 2, min=1, max=5, is_int=True,
                       description="mavrace: run the position and velocity loops every N "
                                   "control steps (2 at 250 Hz = 125 Hz; PX4's mc_pos_control "
                                   "runs at about 100 Hz on EKF2's local position, attitude "
                                   "and rates faster); the attitude loop tracks the last "
                                   "attitude setpoint in between")

_MOTORS_OFF = (0.0, 0.0, 0.0, 0.0)
HTE_SETTLE_S = 1.0  # the hover thrust estimator waits this long after lift-off
HTE_ACC_MAX_MPS2 = 3.0  # and fuses only while the vertical acceleration is below this
HTE_WINDOW_S = 0.2  # averaging window of one hover thrust measurement


def _floats3(v, what: str) -> tuple:
    """numpy (3,) -> a tuple of floats (numpy scalars would slow every later step)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    if not math.isfinite(x + y + z):
        raise ControlError(f"non-finite {what} in the setpoint: {(x, y, z)}")
    return (x, y, z)


def _trajectory_floats(t) -> tuple:
    ps, vs, acs = t.position_ned_m, t.velocity_ned_mps, t.acceleration_ned_mps2
    out = (None if ps is None else _floats3(ps, "position"),
           None if vs is None else _floats3(vs, "velocity"),
           None if acs is None else _floats3(acs, "acceleration"),
           None if t.yaw_rad is None else float(t.yaw_rad))
    for name, v in (("yaw", t.yaw_rad), ("yawspeed", t.yawspeed_radps),
                    ("max_speed", t.max_speed_mps), ("max_accel", t.max_accel_mps2)):
        if v is not None and not math.isfinite(v):
            raise ControlError(f"non-finite {name} in the setpoint: {v}")
    return out


class ControlError(RuntimeError):
    """The cascade produced a non-finite command: an input was NaN or infinite."""


@dataclass(slots=True)
class CascadeStatus:
    """Intermediate values of the last step, for logging. Frames as in the messages:
    NED world, FRD body, quaternion w-x-y-z; thrust normalized [0, 1]."""
    time_us: int = 0
    kind: str = "off"  # "off" (disarmed), "trajectory", "attitude" or "rates"
    attitude_sp_wxyz: tuple = (1.0, 0.0, 0.0, 0.0)  # attitude loop's setpoint (rates: current)
    rates_sp_frd_radps: tuple = (0.0, 0.0, 0.0)
    thrust_norm: float = 0.0  # collective thrust asked of the mixer
    torque_frd: tuple = (0.0, 0.0, 0.0)  # normalized torque asked of the mixer
    motors: tuple = _MOTORS_OFF
    velocity_sp_ned_mps: tuple | None = None  # trajectory level only
    acceleration_sp_ned_mps2: tuple | None = None
    thrust_sp_ned: tuple | None = None
    hover_thrust: float = 0.0
    saturated: bool = False


class ControlCascade:
    """Position -> attitude -> rate -> mixer, with the hover thrust estimator."""

    def __init__(self, params: ParamStore):
        self.params = params
        self.position = PositionControl()
        self.attitude = AttitudeControl()
        self.rate = RateControl()
        self.mixer = QuadXMixer()
        self.hover = HoverThrustEstimator()
        self.last = CascadeStatus()
        self.configure()
        self.reset()
        params.on_change(self._on_param)

    # ------------------------------------------------------------------ parameters
    def configure(self) -> None:
        p = self.params
        self.position.configure(p)
        self.attitude.configure(p)
        self.rate.configure(p)
        self.mixer = QuadXMixer.from_params(p)
        self._thr_min = p[MPC_THR_MIN]
        self._veld_lp = p[MPC_VELD_LP]
        self._mpc_div = int(p[CTRL_MPC_DIV])
        self._hte_vxy2 = p[HTE_VXY_THR] ** 2
        self._hte_vz = p[HTE_VZ_THR]
        self.hover.configure(p)

    def _on_param(self, name: str, value: float) -> None:
        self.configure()
        if name == MPC_THR_HOVER:
            self.hover.reset(value)
            self.position.update_hover_thrust(value)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything learnt in flight (integrators, filters, hover thrust)."""
        h = self.params[MPC_THR_HOVER]
        self.position.reset_integral()
        self.position.hover_thrust = h
        self.position.acc_sp = (0.0, 0.0, 0.0)
        self.rate.reset()
        self.hover.reset(h)
        self._vel_prev = None
        self._vel_dot = [0.0, 0.0, 0.0]
        self._hte_t = -1.0  # time into the current averaging window; < 0: none open
        self._hte_thr = self._hte_vz0 = self._hte_gap_s = 0.0
        self._yaw_hold = None
        self._traj_src = self._traj = None
        self._mpc_left = 0  # control steps until the position loop runs again
        self._mpc_dt_s = 0.0  # time since it last ran
        self._airborne_s = 0.0
        self._kind = "off"
        self._armed = False

    # ------------------------------------------------------------------ the step
    def update(self, now_us: int, dt_s: float, est: VehicleEstimate, sp: Setpoint,
               armed: bool, landed: bool) -> ActuatorOutputs:
        """One control step of ``dt_s`` seconds; ``now_us`` stamps the output."""
        try:
            return self._update(now_us, dt_s, est, sp, armed, landed)
        except (ArithmeticError, ValueError) as e:  # a NaN or Inf got in
            raise ControlError(f"control step failed on a non-finite input: {e}") from e

    def _update(self, now_us: int, dt_s: float, est: VehicleEstimate, sp: Setpoint,
                armed: bool, landed: bool) -> ActuatorOutputs:
        last = self.last
        last.time_us = now_us
        if not armed:
            if self._armed or self._kind != "off":
                self.reset()
            last.kind, last.motors, last.thrust_norm, last.saturated = "off", _MOTORS_OFF, \
                0.0, False
            return ActuatorOutputs(now_us, _MOTORS_OFF, False, False)
        self._armed = True
        vel = est.velocity_ned_mps.tolist()
        qa = est.quat_wxyz.tolist()
        q = (qa[0], qa[1], qa[2], qa[3])
        rates = est.rates_frd_radps.tolist()
        pos = est.position_ned_m.tolist()
        if not math.isfinite(sum(vel) + sum(qa) + sum(rates) + sum(pos)):  # NaN and Inf spread
            raise ControlError(f"non-finite estimate at {est.time_us} us")
        # Velocity derivative: finite difference, low-passed (runs in every mode).
        vd = self._vel_dot
        vp = self._vel_prev
        if vp is not None and dt_s > 0.0:
            fc = self._veld_lp
            a = dt_s / (dt_s + 1.0 / (2.0 * math.pi * fc)) if fc > 0.0 else 1.0
            inv = 1.0 / dt_s
            vd[0] += a * ((vel[0] - vp[0]) * inv - vd[0])
            vd[1] += a * ((vel[1] - vp[1]) * inv - vd[1])
            vd[2] += a * ((vel[2] - vp[2]) * inv - vd[2])
        self._vel_prev = vel

        kind = sp.kind
        pc = self.position
        if kind == "trajectory":
            t = sp.trajectory
            if self._kind != "trajectory":  # entering the level: run at once
                self._mpc_left, self._mpc_dt_s = 0, 0.0
            self._mpc_dt_s += dt_s
            if self._mpc_left <= 0:
                self._mpc_left = self._mpc_div
                yaw = yaw_of(q)
                if t.yaw_rad is not None or t.yawspeed_radps is not None or landed:
                    self._yaw_hold = None
                    yaw_sp = t.yaw_rad
                else:
                    if self._yaw_hold is None or self._kind != "trajectory":
                        self._yaw_hold = yaw
                    yaw_sp = self._yaw_hold
                pc.thr_min = 0.0 if landed else self._thr_min
                pc.set_state(pos, vel, vd, yaw)
                if t is not self._traj_src:  # a new setpoint object: convert, check it once
                    self._traj_src, self._traj = t, _trajectory_floats(t)
                ps, vs, acs, ys = self._traj
                ysp = t.yawspeed_radps
                pc.set_setpoint(ps, vs, acs, ys if yaw_sp is t.yaw_rad else yaw_sp,
                                None if ysp is None else float(ysp), t.max_speed_mps,
                                t.max_accel_mps2)
                pc.update(self._mpc_dt_s, integrate=not landed)
                self._mpc_dt_s = 0.0
            self._mpc_left -= 1
            q_sp, thrust = pc.q_sp, pc.collective
            self.attitude.set_setpoint(q_sp, pc.yawspeed_sp)
            rates_sp = self.attitude.update(q)
            last.velocity_sp_ned_mps, last.acceleration_sp_ned_mps2 = pc.vel_sp, pc.acc_sp
            last.thrust_sp_ned = pc.thrust_ned
        else:
            if landed:
                pc.reset_integral()
            if kind == "attitude":
                s = sp.attitude
                qs = s.quat_wxyz
                w, x, y, z = float(qs[0]), float(qs[1]), float(qs[2]), float(qs[3])
                thrust, ff = float(s.thrust_norm), float(s.yawspeed_ff_radps)
                n = w * w + x * x + y * y + z * z
                if not (math.isfinite(n + thrust + ff) and n > 1e-6):
                    raise ControlError(f"invalid attitude setpoint {s}")
                n = 1.0 / math.sqrt(n)
                q_sp = (w * n, x * n, y * n, z * n)
                self.attitude.set_setpoint(q_sp, ff)
                rates_sp = self.attitude.update(q)
            else:
                s = sp.rates
                q_sp, thrust = None, float(s.thrust_norm)
                r = s.rates_frd_radps
                rates_sp = (float(r[0]), float(r[1]), float(r[2]))
                if not math.isfinite(thrust + rates_sp[0] + rates_sp[1] + rates_sp[2]):
                    raise ControlError(f"non-finite rates setpoint {s}")
            last.velocity_sp_ned_mps = last.acceleration_sp_ned_mps2 = None
            last.thrust_sp_ned = None
        self._kind = kind

        torque = self.rate.update(rates, rates_sp, dt_s, landed)
        mixer = self.mixer
        motors = mixer.mix(thrust, torque[0], torque[1], torque[2])
        self.rate.set_saturation(mixer.sat_pos, mixer.sat_neg)
        if not (math.isfinite(motors[0]) and math.isfinite(motors[1])
                and math.isfinite(motors[2]) and math.isfinite(motors[3])):
            raise ControlError(f"non-finite motor command {motors} (estimate or setpoint "
                               f"not finite?)")

        # Hover thrust estimator, fed over windows of HTE_WINDOW_S: the mean vertical thrust
        # actually produced (the mixer's, projected on the vertical) against the mean vertical
        # acceleration (velocity change over the window). Averaging keeps velocity noise, and
        # the controller's own reaction to it, from biasing the estimate.
        if landed:
            self._airborne_s = 0.0
            self._hte_t = -1.0
        else:
            self._airborne_s += dt_s
            self._hte_gap_s += dt_s  # time since the last fusion: the filter's prediction
            if (self._airborne_s > HTE_SETTLE_S and abs(vd[2]) < HTE_ACC_MAX_MPS2
                    and vel[0] * vel[0] + vel[1] * vel[1] < self._hte_vxy2
                    and abs(vel[2]) < self._hte_vz):
                if self._hte_t < 0.0:  # open a window
                    self._hte_t, self._hte_thr, self._hte_vz0 = 0.0, 0.0, vel[2]
                else:
                    self._hte_t += dt_s
                    self._hte_thr += dt_s * mixer.achieved[0] * \
                        (1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))
                    if self._hte_t >= HTE_WINDOW_S:
                        hte, w = self.hover, self._hte_t
                        hte.predict(self._hte_gap_s)
                        self._hte_gap_s = 0.0
                        if hte.fuse((self._hte_vz0 - vel[2]) / w, self._hte_thr / w, w):
                            if hte.valid:  # converged: follow its drift without a step
                                pc.update_hover_thrust(hte.x)
                            else:  # still converging: better than what the integrator holds
                                pc.hover_thrust = hte.x
                        self._hte_t, self._hte_thr, self._hte_vz0 = 0.0, 0.0, vel[2]
            else:
                self._hte_t = -1.0

        last.kind = kind
        last.attitude_sp_wxyz = q_sp if q_sp is not None else q
        last.rates_sp_frd_radps = rates_sp
        last.thrust_norm = thrust
        last.torque_frd = torque
        last.motors = motors
        last.hover_thrust = pc.hover_thrust
        last.saturated = mixer.saturated
        return ActuatorOutputs(now_us, motors, True, mixer.saturated)
