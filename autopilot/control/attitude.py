"""Attitude controller: quaternion error -> body-rate setpoint (PX4
``mc_att_control/AttitudeControl``; Brescianini, Hehn, D'Andrea, "Nonlinear quadrocopter
attitude control", ETH 2013, section 3.1).

With q the attitude and q_d the setpoint (w-x-y-z, body FRD -> world NED):

1. reduced attitude: q_red = Quat(e_z, e_z_d) * q, the smallest turn that aligns the thrust
   axes, ignoring yaw (eq. 21-23 of the paper);
2. the yaw part left over, q_mix = q_red^-1 * q_d, is kept only by the fraction MC_YAW_WEIGHT,
   so roll and pitch are corrected first: q_d' = q_red * (cos(w acos q_mix.w), 0, 0,
   sin(w asin q_mix.z));
3. q_e = q^-1 * q_d', rate setpoint = 2 sign(q_e.w) * imag(q_e) .* (P_roll, P_pitch, P_yaw / w);
4. the yaw-rate feed-forward is about the world z axis, turned into the body frame;
5. each axis is limited to MC_xRATE_MAX.
"""
from __future__ import annotations

import math

from autopilot.control.quat import from_two_vectors
from autopilot.params import ParamStore, declare

MC_ROLL_P = declare("MC_ROLL_P", 9.0, unit="1/s", min=0.0, max=20.0,
                    description="Roll attitude P gain: rate setpoint per unit attitude error")
MC_PITCH_P = declare("MC_PITCH_P", 9.0, unit="1/s", min=0.0, max=20.0,
                     description="Pitch attitude P gain: rate setpoint per unit attitude error")
MC_YAW_P = declare("MC_YAW_P", 4.0, unit="1/s", min=0.0, max=10.0,
                   description="Yaw attitude P gain: rate setpoint per unit attitude error")
MC_YAW_WEIGHT = declare(
    "MC_YAW_WEIGHT", 0.4, unit="", min=0.0, max=1.0,
    description="Weight of yaw in the attitude error (1 = full attitude, 0 = reduced only)")
MC_ROLLRATE_MAX = declare("MC_ROLLRATE_MAX", 720.0, unit="deg/s", min=0.0, max=1800.0,
                          description="Largest roll rate the attitude loop commands")
MC_PITCHRATE_MAX = declare("MC_PITCHRATE_MAX", 720.0, unit="deg/s", min=0.0, max=1800.0,
                           description="Largest pitch rate the attitude loop commands")
MC_YAWRATE_MAX = declare("MC_YAWRATE_MAX", 300.0, unit="deg/s", min=0.0, max=1800.0,
                         description="Largest yaw rate the attitude loop commands")


class AttitudeControl:
    """Pure core: set gains, limits and the setpoint, then ``update(q)`` -> rates setpoint."""

    __slots__ = ("gain", "yaw_weight", "rate_limit", "q_sp", "yawspeed_ff")

    def __init__(self):
        self.gain = (0.0, 0.0, 0.0)
        self.yaw_weight = 1.0
        self.rate_limit = (0.0, 0.0, 0.0)
        self.q_sp = (1.0, 0.0, 0.0, 0.0)
        self.yawspeed_ff = 0.0

    @classmethod
    def from_params(cls, params: ParamStore) -> "AttitudeControl":
        ac = cls()
        ac.configure(params)
        return ac

    def configure(self, params: ParamStore) -> None:
        self.set_gains((params[MC_ROLL_P], params[MC_PITCH_P], params[MC_YAW_P]),
                       params[MC_YAW_WEIGHT])
        self.rate_limit = (math.radians(params[MC_ROLLRATE_MAX]),
                           math.radians(params[MC_PITCHRATE_MAX]),
                           math.radians(params[MC_YAWRATE_MAX]))

    def set_gains(self, p, yaw_weight: float) -> None:
        w = min(max(float(yaw_weight), 0.0), 1.0)
        self.yaw_weight = w
        # The yaw weight shrinks the yaw error; scale the gain back (PX4 setProportionalGain).
        self.gain = (p[0], p[1], p[2] / w if w > 1e-4 else p[2])

    def set_setpoint(self, q_sp, yawspeed_ff_radps: float = 0.0) -> None:
        self.q_sp = (q_sp[0], q_sp[1], q_sp[2], q_sp[3])
        self.yawspeed_ff = yawspeed_ff_radps

    def update(self, q) -> tuple:
        """q: (4,) attitude. Returns the FRD body-rate setpoint (rad/s).

        Written out in scalars (the products and axes of :mod:`autopilot.control.quat`,
        inlined: this runs every step); ``tests/test_control.py`` checks it against the
        same law composed from the kernels."""
        w, x, y, z = q[0], q[1], q[2], q[3]
        dw, dx, dy, dz = self.q_sp
        # 1) Reduced attitude: the turn taking the body z axis e_z onto the desired e_z_d.
        ax, ay, az = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
        bx, by = 2.0 * (dx * dz + dw * dy), 2.0 * (dy * dz - dw * dx)
        bz = 1.0 - 2.0 * (dx * dx + dy * dy)
        cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        dot = ax * bx + ay * by + az * bz
        if cx * cx + cy * cy + cz * cz < 1e-10 and dot < 0.0:  # opposite thrust axes (rare)
            tw, tx, ty, tz = from_two_vectors((ax, ay, az), (bx, by, bz))
        else:
            rw = dot + 1.0  # half-way quaternion between two unit vectors
            n = 1.0 / math.sqrt(rw * rw + cx * cx + cy * cy + cz * cz)
            tw, tx, ty, tz = rw * n, cx * n, cy * n, cz * n
        if abs(tx) > 1.0 - 1e-5 or abs(ty) > 1.0 - 1e-5:
            # a half turn about a horizontal axis: full attitude control is as good
            rw, rx, ry, rz = dw, dx, dy, dz
        else:  # q_red = q_turn * q
            rw = tw * w - tx * x - ty * y - tz * z
            rx = tw * x + tx * w + ty * z - tz * y
            ry = tw * y - tx * z + ty * w + tz * x
            rz = tw * z + tx * y - ty * x + tz * w
        # 2) The yaw left over, q_mix = q_red^-1 * q_d, kept by the fraction yaw_weight.
        mw = rw * dw + rx * dx + ry * dy + rz * dz
        mz = rw * dz - rx * dy + ry * dx - rz * dw
        if mw < 0.0:
            mw, mz = -mw, -mz
        yw = self.yaw_weight
        mw = 1.0 if mw > 1.0 else mw
        mz = 1.0 if mz > 1.0 else (-1.0 if mz < -1.0 else mz)
        cw, sz = math.cos(yw * math.acos(mw)), math.sin(yw * math.asin(mz))
        # q_d' = q_red * (cw, 0, 0, sz)
        pw, px = rw * cw - rz * sz, rx * cw + ry * sz
        py, pz = ry * cw - rx * sz, rz * cw + rw * sz
        # 3) q_e = q^-1 * q_d'; rate = 2 sign(q_e.w) imag(q_e) .* gain
        ew = w * pw + x * px + y * py + z * pz
        ex = w * px - x * pw - y * pz + z * py
        ey = w * py + x * pz - y * pw - z * px
        ez = w * pz - x * py + y * px - z * pw
        s = 2.0 if ew >= 0.0 else -2.0
        g = self.gain
        r0, r1, r2 = s * ex * g[0], s * ey * g[1], s * ez * g[2]
        # 4) Yaw-rate feed-forward about world z, in body axes (third row of R(q)).
        ff = self.yawspeed_ff
        if ff != 0.0:
            r0 += 2.0 * (x * z - w * y) * ff
            r1 += 2.0 * (y * z + w * x) * ff
            r2 += (1.0 - 2.0 * (x * x + y * y)) * ff
        # 5) Rate limits.
        lim = self.rate_limit
        r0 = lim[0] if r0 > lim[0] else (-lim[0] if r0 < -lim[0] else r0)
        r1 = lim[1] if r1 > lim[1] else (-lim[1] if r1 < -lim[1] else r1)
        r2 = lim[2] if r2 > lim[2] else (-lim[2] if r2 < -lim[2] else r2)
        return (r0, r1, r2)

    def __repr__(self) -> str:
        return (f"AttitudeControl(P={self.gain}, yaw_weight={self.yaw_weight}, "
                f"rate_limit_radps={self.rate_limit})")
