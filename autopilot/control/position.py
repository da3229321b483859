"""Position controller: position P -> velocity PID -> acceleration -> thrust vector ->
attitude setpoint and collective thrust (PX4 ``mc_pos_control/PositionControl``).

World frame NED, metres, seconds; thrust normalized to [0, 1] of the maximum (the thrust
*vector* points up, so its z is negative while flying). The pure core has no clock: set
gains, limits, the hover thrust, the state and the setpoint, call ``update(dt)``, read
``thrust_ned``, ``q_sp``, ``collective``, ``yaw_sp``, ``yawspeed_sp``.

Stages (PX4 equation in each comment in the code):

1. velocity setpoint = MPC_{XY,Z}_P * (p_sp - p) + v_ff, the P part turning into a square
   root far from the setpoint (beyond accel / P^2) so that the vehicle can brake within 70 %
   of its acceleration limit however high the speed limit. Horizontally it is limited to the
   speed limit, keeping the position part first (PX4 ``constrainXY``); the limit is
   MPC_XY_CRUISE for a position-only setpoint, MPC_XY_VEL_MAX otherwise, or the setpoint's
   ``max_speed_mps`` (never above MPC_XY_VEL_MAX). Vertically MPC_Z_VEL_MAX_UP/DN (and
   ``max_speed_mps`` when smaller).
2. acceleration = PID on the velocity error (D on its rate, a_ff - a) + a_ff, limited
   to MPC_ACC_HOR_MAX horizontally (or ``max_accel_mps2``) and MPC_ACC_UP_MAX /
   MPC_ACC_DOWN_MAX vertically (or ``max_accel_mps2`` when smaller). An acceleration-only
   setpoint skips the PID but keeps the (frozen) integrator, the current disturbance
   estimate.
3. thrust direction from the horizontal acceleration and gravity (PX4's decoupled mode), tilt
   limited to MPC_TILTMAX_AIR; collective = vertical thrust / cos(tilt), at least
   MPC_THR_MIN; vertical thrust is given priority up to MPC_THR_MAX with a horizontal margin
   (MPC_THR_XY_MARG), then horizontal thrust takes what is left.
4. anti-windup: the integrator is clamped (vertical +-g, horizontal +-MPC_ACC_HOR_MAX) and
   frozen in each direction in which the acceleration, tilt or thrust limits cut the demand.
5. attitude setpoint from the thrust direction and the yaw setpoint (``bodyzToAttitude``).
"""
from __future__ import annotations

import math

from autopilot.control.quat import bodyz_yaw_to_quat
from autopilot.params import ParamStore, declare
from missions.frames import GRAVITY_MPS2

G = GRAVITY_MPS2

MPC_XY_P = declare("MPC_XY_P", 0.95, unit="1/s", min=0.0, max=2.0,
                   description="Proportional gain for horizontal position error")
MPC_Z_P = declare("MPC_Z_P", 1.2, unit="1/s", min=0.0, max=2.0,
                  description="Proportional gain for vertical position error")
MPC_XY_VEL_P_ACC = declare("MPC_XY_VEL_P_ACC", 3.0, unit="1/s", min=1.2, max=10.0,
                           description="Horizontal velocity P gain (acceleration per m/s)")
MPC_XY_VEL_I_ACC = declare("MPC_XY_VEL_I_ACC", 0.8, unit="1/s^2", min=0.0, max=60.0,
                           description="Horizontal velocity I gain (acceleration per m)")
MPC_XY_VEL_D_ACC = declare("MPC_XY_VEL_D_ACC", 0.1, unit="", min=0.0, max=2.0,
                           description="Horizontal velocity D gain on the measured "
                                       "acceleration")
MPC_Z_VEL_P_ACC = declare("MPC_Z_VEL_P_ACC", 6.0, unit="1/s", min=2.0, max=15.0,
                          description="Vertical velocity P gain (acceleration per m/s)")
MPC_Z_VEL_I_ACC = declare("MPC_Z_VEL_I_ACC", 1.5, unit="1/s^2", min=0.2, max=8.0,
                          description="Vertical velocity I gain (acceleration per m)")
MPC_Z_VEL_D_ACC = declare("MPC_Z_VEL_D_ACC", 0.0, unit="", min=0.0, max=2.0,
                          description="Vertical velocity D gain on the measured acceleration")
MPC_XY_VEL_MAX = declare("MPC_XY_VEL_MAX", 20.0, unit="m/s", min=0.0, max=40.0,
                         description="Absolute horizontal speed limit (also caps "
                                     "max_speed_mps overrides)")
MPC_XY_CRUISE = declare("MPC_XY_CRUISE", 5.0, unit="m/s", min=0.0, max=40.0,
                        description="Horizontal speed when flying to a position setpoint "
                                    "with no velocity and no max_speed_mps")
MPC_Z_VEL_MAX_UP = declare("MPC_Z_VEL_MAX_UP", 3.0, unit="m/s", min=0.5, max=20.0,
                           description="Maximum climb rate")
MPC_Z_VEL_MAX_DN = declare("MPC_Z_VEL_MAX_DN", 2.0, unit="m/s", min=0.5, max=20.0,
                           description="Maximum descent rate")
# PX4 has both: MPC_ACC_HOR is the AUTO trajectories' acceleration (the navigator's,
# autopilot/navigator/tasks.py), MPC_ACC_HOR_MAX the limit the position controller applies.
MPC_ACC_HOR_MAX = declare("MPC_ACC_HOR_MAX", 10.0, unit="m/s^2", min=2.0, max=40.0,
                          description="Maximum horizontal acceleration the position "
                                      "controller commands (max_accel_mps2 overrides it)")
MPC_ACC_UP_MAX = declare("MPC_ACC_UP_MAX", 6.0, unit="m/s^2", min=2.0, max=40.0,
                         description="Maximum upward acceleration")
MPC_ACC_DOWN_MAX = declare("MPC_ACC_DOWN_MAX", 4.0, unit="m/s^2", min=2.0, max=15.0,
                           description="Maximum downward acceleration")
MPC_TILTMAX_AIR = declare("MPC_TILTMAX_AIR", 55.0, unit="deg", min=20.0, max=89.0,
                          description="Maximum tilt angle in air")
MPC_THR_HOVER = declare("MPC_THR_HOVER", 0.16, unit="", min=0.05, max=0.8,
                        description="Hover thrust (normalized); the initial value of the "
                                    "hover thrust estimator")
MPC_THR_MIN = declare("MPC_THR_MIN", 0.05, unit="", min=0.0, max=0.5,
                      description="Minimum collective thrust in air (normalized)")
MPC_THR_MAX = declare("MPC_THR_MAX", 1.0, unit="", min=0.0, max=1.0,
                      description="Maximum collective thrust (normalized)")
MPC_THR_XY_MARG = declare("MPC_THR_XY_MARG", 0.3, unit="", min=0.0, max=0.5,
                          description="Horizontal thrust kept in reserve when vertical "
                                      "thrust saturates")


BRAKE_FRACTION = 0.7  # of the acceleration limit, planned for braking (the rest is margin)


def sqrt_controller(error: float, p: float, accel: float) -> float:
    """Velocity for a position error: ``p * error`` near the target and, beyond the linear
    distance accel / p^2, ``sqrt(2 accel (|e| - accel / (2 p^2)))``: the fastest approach that
    can still brake at ``accel`` (ArduPilot's ``sqrt_controller``; continuous with a continuous
    slope where the two meet)."""
    if p <= 0.0 or accel <= 0.0:
        return p * error
    lin = accel / (p * p)
    if error > lin:
        return math.sqrt(2.0 * accel * (error - 0.5 * lin))
    if error < -lin:
        return -math.sqrt(2.0 * accel * (-error - 0.5 * lin))
    return p * error


def constrain_xy(v0x: float, v0y: float, v1x: float, v1y: float, vmax: float) -> tuple:
    """PX4 ``ControlMath::constrainXY``: v0 + v1 limited to |.| <= vmax, v0 first."""
    sx, sy = v0x + v1x, v0y + v1y
    if sx * sx + sy * sy <= vmax * vmax:
        return sx, sy
    if vmax <= 1e-9:
        return 0.0, 0.0
    n0 = math.sqrt(v0x * v0x + v0y * v0y)
    if n0 >= vmax:
        return v0x / n0 * vmax, v0y / n0 * vmax
    dx, dy = v1x - v0x, v1y - v0y
    if dx * dx + dy * dy < 1e-6:
        return v0x / n0 * vmax, v0y / n0 * vmax
    n1 = math.sqrt(v1x * v1x + v1y * v1y)
    if n0 < 1e-3:
        return v1x / n1 * vmax, v1y / n1 * vmax
    # v0 + s * u1 on the circle |.| = vmax, s > 0.
    ux, uy = v1x / n1, v1y / n1
    m = ux * v0x + uy * v0y
    c = v0x * v0x + v0y * v0y - vmax * vmax
    s = -m + math.sqrt(m * m - c)
    return v0x + ux * s, v0y + uy * s


class PositionControl:
    """Pure core; see the module docstring. Vectors are 3-tuples (or sequences) of floats."""

    __slots__ = (
        # gains
        "pos_p", "vel_p", "vel_i", "vel_d",
        # limits
        "vel_max_xy", "vel_cruise", "vel_max_up", "vel_max_dn", "acc_max_xy", "acc_max_up",
        "acc_max_dn", "tilt_max", "thr_min", "thr_max", "thr_xy_margin", "hover_thrust",
        # state and setpoint
        "pos", "vel", "vel_dot", "yaw", "pos_sp", "vel_ff", "acc_ff", "yaw_sp_in",
        "yawspeed_in", "max_speed", "max_accel",
        # internal and outputs
        "vel_int", "vel_sp", "acc_sp", "thrust_ned", "q_sp", "collective", "yaw_sp",
        "yawspeed_sp", "saturated_xy", "saturated_z",
    )

    def __init__(self):
        self.pos_p = (1.0, 1.0, 1.0)
        self.vel_p = (1.0, 1.0, 1.0)
        self.vel_i = (0.0, 0.0, 0.0)
        self.vel_d = (0.0, 0.0, 0.0)
        self.vel_max_xy = self.vel_cruise = 5.0
        self.vel_max_up = self.vel_max_dn = 2.0
        self.acc_max_xy = 5.0
        self.acc_max_up = self.acc_max_dn = 4.0
        self.tilt_max = math.radians(45.0)
        self.thr_min, self.thr_max, self.thr_xy_margin = 0.05, 1.0, 0.3
        self.hover_thrust = 0.5
        self.pos = self.vel = self.vel_dot = (0.0, 0.0, 0.0)
        self.yaw = 0.0
        self.set_setpoint()
        self.vel_int = [0.0, 0.0, 0.0]
        self.vel_sp = self.acc_sp = (0.0, 0.0, 0.0)
        self.thrust_ned = (0.0, 0.0, 0.0)
        self.q_sp = (1.0, 0.0, 0.0, 0.0)
        self.collective = 0.0
        self.yaw_sp = 0.0
        self.yawspeed_sp = 0.0
        self.saturated_xy = self.saturated_z = False

    # ------------------------------------------------------------------ configuration
    @classmethod
    def from_params(cls, params: ParamStore) -> "PositionControl":
        pc = cls()
        pc.configure(params)
        pc.hover_thrust = params[MPC_THR_HOVER]
        return pc

    def configure(self, params: ParamStore) -> None:
        """Gains and limits from the parameters (the hover thrust is left alone: it is the
        estimator's)."""
        xy, z = params[MPC_XY_P], params[MPC_Z_P]
        self.pos_p = (xy, xy, z)
        p, i, d = params[MPC_XY_VEL_P_ACC], params[MPC_XY_VEL_I_ACC], params[MPC_XY_VEL_D_ACC]
        self.vel_p = (p, p, params[MPC_Z_VEL_P_ACC])
        self.vel_i = (i, i, params[MPC_Z_VEL_I_ACC])
        self.vel_d = (d, d, params[MPC_Z_VEL_D_ACC])
        self.vel_max_xy = params[MPC_XY_VEL_MAX]
        self.vel_cruise = min(params[MPC_XY_CRUISE], self.vel_max_xy)
        self.vel_max_up, self.vel_max_dn = params[MPC_Z_VEL_MAX_UP], params[MPC_Z_VEL_MAX_DN]
        self.acc_max_xy = params[MPC_ACC_HOR_MAX]
        self.acc_max_up, self.acc_max_dn = params[MPC_ACC_UP_MAX], params[MPC_ACC_DOWN_MAX]
        self.tilt_max = math.radians(params[MPC_TILTMAX_AIR])
        self.thr_min, self.thr_max = params[MPC_THR_MIN], params[MPC_THR_MAX]
        self.thr_xy_margin = params[MPC_THR_XY_MARG]

    def set_thrust_limits(self, thr_min: float, thr_max: float) -> None:
        self.thr_min, self.thr_max = thr_min, thr_max

    def update_hover_thrust(self, hover_thrust: float) -> None:
        """Take a new hover thrust without a thrust step: the vertical integrator absorbs the
        change (PX4 ``updateHoverThrust``): a' = (a - g) * Th / Th' + g keeps
        T = (a - g) * Th / g. Not while the vertical demand is saturated: the integrator did
        not take part in the output then, and moving it would wind it up."""
        old = self.hover_thrust
        self.hover_thrust = hover_thrust
        if not self.saturated_z:
            az = self.acc_sp[2]
            iz = self.vel_int[2] + (az - G) * old / hover_thrust + G - az
            self.vel_int[2] = G if iz > G else (-G if iz < -G else iz)

    def reset_integral(self) -> None:
        self.vel_int = [0.0, 0.0, 0.0]

    # ------------------------------------------------------------------ inputs
    def set_state(self, pos, vel, vel_dot, yaw_rad: float) -> None:
        self.pos, self.vel, self.vel_dot, self.yaw = pos, vel, vel_dot, yaw_rad

    def set_setpoint(self, pos=None, vel=None, acc=None, yaw_rad=None, yawspeed_radps=None,
                     max_speed_mps=None, max_accel_mps2=None) -> None:
        """Each part optional (None = not commanded). yaw None: no yaw control (the current
        yaw is the setpoint)."""
        self.pos_sp, self.vel_ff, self.acc_ff = pos, vel, acc
        self.yaw_sp_in, self.yawspeed_in = yaw_rad, yawspeed_radps
        self.max_speed, self.max_accel = max_speed_mps, max_accel_mps2

    # ------------------------------------------------------------------ the loop
    def update(self, dt_s: float, integrate: bool = True) -> None:
        """One step. ``integrate`` False holds the integrator (landed)."""
        px, py, pz = self.pos
        vx, vy, vz = self.vel
        ps, vf, af = self.pos_sp, self.vel_ff, self.acc_ff
        ms, ma = self.max_speed, self.max_accel
        # -- limits for this setpoint
        if ms is not None:
            vxy_lim = min(ms, self.vel_max_xy)
            vup, vdn = min(ms, self.vel_max_up), min(ms, self.vel_max_dn)
        else:
            vxy_lim = self.vel_cruise if vf is None else self.vel_max_xy
            vup, vdn = self.vel_max_up, self.vel_max_dn
        if ma is not None:
            axy_lim, aup, adn = ma, min(ma, self.acc_max_up), min(ma, self.acc_max_dn)
        else:
            axy_lim, aup, adn = self.acc_max_xy, self.acc_max_up, self.acc_max_dn
        integ = self.vel_int
        # -- 1) position P -> velocity setpoint
        have_vel = ps is not None or vf is not None
        if have_vel:
            if ps is not None:
                kp = self.pos_p
                ex, ey, ez = ps[0] - px, ps[1] - py, ps[2] - pz
                # P, and beyond a/Kp^2 the square-root law that can still stop in time
                exy = math.sqrt(ex * ex + ey * ey)
                s = sqrt_controller(exy, kp[0], BRAKE_FRACTION * axy_lim)
                p0x, p0y = (ex * s / exy, ey * s / exy) if exy > 1e-9 else (0.0, 0.0)
                # vertically, stopping a climb takes the downward limit and vice versa
                p0z = sqrt_controller(ez, kp[2], BRAKE_FRACTION * (adn if ez < 0.0 else aup))
            else:
                p0x = p0y = p0z = 0.0
            if vf is not None:
                f0x, f0y, f0z = vf[0], vf[1], vf[2]
            else:
                f0x = f0y = f0z = 0.0
            vsx, vsy = constrain_xy(p0x, p0y, f0x, f0y, vxy_lim)
            vsz = p0z + f0z
            vsz = -vup if vsz < -vup else (vdn if vsz > vdn else vsz)
            self.vel_sp = (vsx, vsy, vsz)
            # -- 2) velocity PID + feed-forward. D on the velocity error's rate, taking the
            # acceleration feed-forward as the setpoint's rate: d/dt (v_sp - v) = a_ff - a.
            # (PX4 differentiates the measurement alone, -kd a, which in a steady turn
            # cancels kd x the centripetal feed-forward: 10 % of it at kd 0.1, 0.2 m of
            # cross-track error on circle4.)
            ex, ey, ez = vsx - vx, vsy - vy, vsz - vz
            kp, kd = self.vel_p, self.vel_d
            ad = self.vel_dot
            if af is not None:
                ad = (ad[0] - af[0], ad[1] - af[1], ad[2] - af[2])
            ax = kp[0] * ex + integ[0] - kd[0] * ad[0]
            ay = kp[1] * ey + integ[1] - kd[1] * ad[1]
            az = kp[2] * ez + integ[2] - kd[2] * ad[2]
        else:
            self.vel_sp = (vx, vy, vz)
            ex = ey = ez = 0.0
            ax, ay, az = integ[0], integ[1], integ[2]
        if af is not None:
            ax += af[0]
            ay += af[1]
            az += af[2]
        # acceleration limits
        sat_xy = sat_z = False
        axy2 = ax * ax + ay * ay
        ux = uy = 0.0  # direction of the horizontal demand
        if axy2 > 1e-12:
            n = math.sqrt(axy2)
            ux, uy = ax / n, ay / n
            if n > axy_lim:
                ax, ay = ux * axy_lim, uy * axy_lim
                sat_xy = True
        if az < -aup:
            az, sat_z = -aup, ez < 0.0
        elif az > adn:
            az, sat_z = adn, ez > 0.0
        self.acc_sp = (ax, ay, az)
        # -- 3) thrust direction (decoupled: from gravity only), tilt limit, collective
        h = self.hover_thrust
        bx, by, bz = -ax, -ay, G
        nb = math.sqrt(bx * bx + by * by + bz * bz)
        bx, by, bz = bx / nb, by / nb, bz / nb
        if bz < math.cos(self.tilt_max):  # PX4 limitTilt about world z (down)
            rn = math.sqrt(bx * bx + by * by)
            s, c = math.sin(self.tilt_max), math.cos(self.tilt_max)
            bx, by, bz = s * bx / rn, s * by / rn, c
            sat_xy = True
        thr_z_ned = az * h / G - h  # vertical thrust (negative = up)
        coll = thr_z_ned / bz
        if coll > -self.thr_min:
            coll = -self.thr_min
            if ez > 0.0:
                sat_z = True
        tx, ty, tz = bx * coll, by * coll, bz * coll
        # vertical priority with a horizontal margin, then what is left horizontally
        tmax = self.thr_max
        txy = math.sqrt(tx * tx + ty * ty)
        alloc_h = txy if txy < self.thr_xy_margin else self.thr_xy_margin
        tz_max2 = tmax * tmax - alloc_h * alloc_h
        tz_lim = -math.sqrt(tz_max2) if tz_max2 > 0.0 else 0.0
        if tz < tz_lim:
            tz = tz_lim
            if ez < 0.0:
                sat_z = True
        txy_max2 = tmax * tmax - tz * tz
        txy_max = math.sqrt(txy_max2) if txy_max2 > 0.0 else 0.0
        if txy > txy_max:
            f = txy_max / txy
            tx, ty = tx * f, ty * f
            sat_xy = True
        self.thrust_ned = (tx, ty, tz)
        self.saturated_xy, self.saturated_z = sat_xy, sat_z
        # -- 4) integrator: frozen along saturated directions, clamped
        if have_vel and integrate:
            if sat_xy:
                # drop the part of the error that pushes further into the limit
                d = ex * ux + ey * uy
                if d > 0.0:
                    ex -= d * ux
                    ey -= d * uy
            ki = self.vel_i
            ix = integ[0] + ki[0] * ex * dt_s
            iy = integ[1] + ki[1] * ey * dt_s
            n2 = ix * ix + iy * iy
            lim = self.acc_max_xy
            if n2 > lim * lim:
                f = lim / math.sqrt(n2)
                ix, iy = ix * f, iy * f
            integ[0], integ[1] = ix, iy
            if not sat_z:
                iz = integ[2] + ki[2] * ez * dt_s
                integ[2] = G if iz > G else (-G if iz < -G else iz)
        elif not integrate:
            integ[0] = integ[1] = integ[2] = 0.0
        # -- 5) attitude setpoint and collective thrust
        yaw_sp = self.yaw_sp_in if self.yaw_sp_in is not None else self.yaw
        self.yaw_sp = yaw_sp
        self.yawspeed_sp = self.yawspeed_in if self.yawspeed_in is not None else 0.0
        self.collective = math.sqrt(tx * tx + ty * ty + tz * tz)
        self.q_sp = bodyz_yaw_to_quat((-tx, -ty, -tz), yaw_sp)

    def __repr__(self) -> str:
        return (f"PositionControl(pos_p={self.pos_p}, vel_pid={self.vel_p}/{self.vel_i}/"
                f"{self.vel_d}, vel_max_xy={self.vel_max_xy}, cruise={self.vel_cruise}, "
                f"vel_up/dn={self.vel_max_up}/{self.vel_max_dn}, acc_xy={self.acc_max_xy}, "
                f"acc_up/dn={self.acc_max_up}/{self.acc_max_dn}, "
                f"tilt_max_deg={math.degrees(self.tilt_max):.1f}, thr={self.thr_min}.."
                f"{self.thr_max}, hover={self.hover_thrust:.3f})")
