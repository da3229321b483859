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

from autopilot.control.quat import dcm_z, from_two_vectors, qconj, qmul, world_z_in_body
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
        """q: (4,) attitude. Returns the FRD body-rate setpoint (rad/s)."""
        q = (q[0], q[1], q[2], q[3])
        qd = self.q_sp
        # 1) Reduced attitude: turn the current thrust axis onto the desired one.
        e_z, e_z_d = dcm_z(q), dcm_z(qd)
        qd_red = from_two_vectors(e_z, e_z_d)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd  # opposite thrust axes: full attitude control is as good
        else:
            qd_red = qmul(qd_red, q)
        # 2) Keep only a fraction of the remaining yaw.
        qm = qmul(qconj(qd_red), qd)
        if qm[0] < 0.0:
            qm = (-qm[0], -qm[1], -qm[2], -qm[3])
        w = self.yaw_weight
        mw = min(max(qm[0], -1.0), 1.0)
        mz = min(max(qm[3], -1.0), 1.0)
        qd = qmul(qd_red, (math.cos(w * math.acos(mw)), 0.0, 0.0, math.sin(w * math.asin(mz))))
        # 3) Error quaternion and the proportional law on its (canonical) vector part.
        qe = qmul(qconj(q), qd)
        s = 2.0 if qe[0] >= 0.0 else -2.0
        g = self.gain
        r0, r1, r2 = s * qe[1] * g[0], s * qe[2] * g[1], s * qe[3] * g[2]
        # 4) Yaw-rate feed-forward about world z, in body axes.
        ff = self.yawspeed_ff
        if ff != 0.0:
            zb = world_z_in_body(q)
            r0 += zb[0] * ff
            r1 += zb[1] * ff
            r2 += zb[2] * ff
        # 5) Rate limits.
        lim = self.rate_limit
        r0 = lim[0] if r0 > lim[0] else (-lim[0] if r0 < -lim[0] else r0)
        r1 = lim[1] if r1 > lim[1] else (-lim[1] if r1 < -lim[1] else r1)
        r2 = lim[2] if r2 > lim[2] else (-lim[2] if r2 < -lim[2] else r2)
        return (r0, r1, r2)

    def __repr__(self) -> str:
        return (f"AttitudeControl(P={self.gain}, yaw_weight={self.yaw_weight}, "
                f"rate_limit_radps={self.rate_limit})")
