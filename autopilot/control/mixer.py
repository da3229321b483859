"""Quad-X mixer with sequential desaturation and the thrust curve.

Input: collective thrust ``thrust`` in [0, 1] (of the maximum) and normalized torques ``roll``,
``pitch``, ``yaw`` (FRD: +roll right side down, +pitch nose up, +yaw clockwise seen from
above). Output: per-motor commands u in [0, 1], PX4 quad-X order
(1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW).

Mixing is done in *thrust space*. Motor i's normalized thrust t_i in [0, 1] is::

    t_i = thrust + R_i * roll + P_i * pitch + Y_i * yaw
    R = (-1, +1, +1, -1), P = (+1, -1, +1, -1), Y = (+1, +1, -1, -1)

(the signs of ``sitl.testflyer.mix_quad_x``; CCW props faster => +yaw). A torque of 1 is a
full-scale differential of one motor's thrust range. The saturation priorities are PX4's
``ControlAllocationSequentialDesaturation`` in airmode "roll/pitch"
(``mixAirmodeRP``): roll and pitch are mixed with thrust and desaturated *along the thrust
axis* (thrust is given up, in either direction, to keep the roll/pitch torque), then yaw is
added and desaturated *along the yaw axis* (yaw is dropped first, with a 15 % headroom above
full scale), and finally thrust may only be *reduced* to absorb what yaw still saturates.
PX4 finds each desaturation gain with a two-pass approximation; for quad-X the bounds are
linear in the gain and are solved exactly here, so yaw never cuts into roll or pitch. When
roll and pitch alone do not fit, both are scaled down together (the tilt direction is kept).

The thrust curve (PX4 ``THR_MDL_FAC``) turns t_i into the motor command u_i::

    t = (1 - k) * u + k * u^2     =>     u = (-(1 - k) + sqrt((1 - k)^2 + 4 k t)) / (2 k)

Identification of k for racer5 (checked by
``tests/test_control.py::test_thr_mdl_fac_fits_the_racer5_static_thrust``): JSBSim's static
thrust of racer5, measured on the ground with the mass raised so that it cannot lift off, is
0.56/2.30/5.11/8.92/13.63/19.20/25.55/32.64/40.42/48.84 N at u = 0.1, 0.2, ... 1.0. A least
squares fit of t = T/T(1) over u in [0.15, 1) gives k = 0.88: within 1.2 % of full thrust
for u >= 0.2 (rms 0.75 %). The figures 5.1/13.3/22.5/35.9 N at u = 0.3/0.5/0.7/1.0 quoted for
racer5 were taken in free flight, climbing (the propeller's C_T falls with the advance ratio,
and most at full throttle, where the climb is fastest); fitting them gives k = 0.54 with a
35.9 N maximum, which is up to 8.8 % of full thrust off the static curve (near hover,
u = 0.4). PX4 identifies THR_MDL_FAC on a static thrust stand, so the default is the static
fit, 0.88. camquad's static fit is k = 0.76 (its airframe file sets it).
"""
from __future__ import annotations

import math

from autopilot.params import ParamStore, declare

THR_MDL_FAC = declare(
    "THR_MDL_FAC", 0.88, unit="", min=0.0, max=1.0,
    description="Thrust curve factor k: motor thrust = (1-k)*u + k*u^2 of the maximum, "
                "identified on racer5's static thrust")

MINIMUM_YAW_MARGIN = 0.15  # PX4: yaw may push a motor 15 % above full scale before thrust drops
_EPS = 1e-4  # torque shortfall that counts as saturation (normalized)


class QuadXMixer:
    """Pure core: ``configure`` once, then ``mix`` each step; saturation is read back from
    ``sat_pos`` / ``sat_neg`` (roll, pitch, yaw: the demand could not be met upwards /
    downwards), ``thrust_sat`` and ``achieved`` (thrust, roll, pitch, yaw actually produced)."""

    __slots__ = ("k", "_a", "_b2", "sat_pos", "sat_neg", "thrust_sat", "saturated",
                 "achieved", "motor_thrust")

    def __init__(self, thr_mdl_fac: float = 0.88):
        self.configure(thr_mdl_fac)
        self.sat_pos = (False, False, False)
        self.sat_neg = (False, False, False)
        self.thrust_sat = False
        self.saturated = False
        self.achieved = (0.0, 0.0, 0.0, 0.0)
        self.motor_thrust = (0.0, 0.0, 0.0, 0.0)

    @classmethod
    def from_params(cls, params: ParamStore) -> "QuadXMixer":
        return cls(params[THR_MDL_FAC])

    def configure(self, thr_mdl_fac: float) -> None:
        if not 0.0 <= thr_mdl_fac <= 1.0:
            raise ValueError(f"THR_MDL_FAC must be in [0, 1], got {thr_mdl_fac}")
        self.k = float(thr_mdl_fac)
        self._a = 1.0 - self.k
        self._b2 = 2.0 * self.k

    # ------------------------------------------------------------------ thrust curve
    def thrust_to_command(self, t: float) -> float:
        """Normalized motor thrust in [0, 1] -> motor command u in [0, 1]."""
        if t <= 0.0:
            return 0.0
        if t >= 1.0:
            return 1.0
        if self.k < 1e-6:
            return t
        a = self._a
        return (-a + math.sqrt(a * a + 2.0 * self._b2 * t)) / self._b2

    def command_to_thrust(self, u: float) -> float:
        """Motor command u -> normalized thrust (the model the inverse above undoes)."""
        return self._a * u + self.k * u * u

    # ------------------------------------------------------------------ mixing
    def mix(self, thrust: float, roll: float, pitch: float, yaw: float) -> tuple:
        """Returns the four motor commands u in [0, 1]."""
        # 1) Roll and pitch with thrust. If their spread fits in [0, 1], move along the thrust
        #    axis until it is inside (up or down: airmode RP); if not, roll and pitch are
        #    scaled down together about mid thrust (their ratio, the tilt direction, is kept).
        t1 = thrust - roll + pitch
        t2 = thrust + roll - pitch
        t3 = thrust + roll + pitch
        t4 = thrust - roll - pitch
        hi = max(t1, t2, t3, t4)
        lo = min(t1, t2, t3, t4)
        spread = hi - lo
        if spread > 1.0:
            f = 1.0 / spread
            r, p = roll * f, pitch * f
            t1, t2, t3, t4 = 0.5 - r + p, 0.5 + r - p, 0.5 + r + p, 0.5 - r - p
        elif hi > 1.0:
            g = 1.0 - hi
            t1 += g; t2 += g; t3 += g; t4 += g  # noqa: E702 - four motors, one line
        elif lo < 0.0:
            g = -lo
            t1 += g; t2 += g; t3 += g; t4 += g  # noqa: E702
        # 2) Yaw, cut to what fits: every motor in [0, 1 + margin] and a spread <= 1, so that
        #    step 3 can always take the margin back out of thrust without touching roll/pitch.
        #    Motors 1, 2 move with +yaw, motors 3, 4 against it.
        a_hi, a_lo = (t1, t2) if t1 > t2 else (t2, t1)
        b_hi, b_lo = (t3, t4) if t3 > t4 else (t4, t3)
        top = 1.0 + MINIMUM_YAW_MARGIN
        y_max = min(top - a_hi, b_lo, 0.5 * (1.0 - a_hi + b_lo))
        y_min = max(-a_lo, b_hi - top, 0.5 * (b_hi - a_lo - 1.0))
        if y_min > y_max:
            y = 0.0  # roll/pitch already fill the range
        else:
            y = y_max if yaw > y_max else (y_min if yaw < y_min else yaw)
        t1 += y; t2 += y; t3 -= y; t4 -= y  # noqa: E702
        # 3) Thrust may only go down now, to take the yaw margin back below full scale.
        hi = max(t1, t2, t3, t4)
        if hi > 1.0:
            g = 1.0 - hi
            t1 += g; t2 += g; t3 += g; t4 += g  # noqa: E702
        # 4) Clip (rounding only) and see what was actually produced.
        t1 = 0.0 if t1 < 0.0 else (1.0 if t1 > 1.0 else t1)
        t2 = 0.0 if t2 < 0.0 else (1.0 if t2 > 1.0 else t2)
        t3 = 0.0 if t3 < 0.0 else (1.0 if t3 > 1.0 else t3)
        t4 = 0.0 if t4 < 0.0 else (1.0 if t4 > 1.0 else t4)
        ta = 0.25 * (t1 + t2 + t3 + t4)
        ra = 0.25 * (-t1 + t2 + t3 - t4)
        pa = 0.25 * (t1 - t2 + t3 - t4)
        ya = 0.25 * (t1 + t2 - t3 - t4)
        self.achieved = (ta, ra, pa, ya)
        self.motor_thrust = (t1, t2, t3, t4)
        dr, dp, dy = roll - ra, pitch - pa, yaw - ya
        sp = self.sat_pos = (dr > _EPS, dp > _EPS, dy > _EPS)
        sn = self.sat_neg = (dr < -_EPS, dp < -_EPS, dy < -_EPS)
        self.thrust_sat = ts = abs(thrust - ta) > _EPS
        self.saturated = ts or sp[0] or sp[1] or sp[2] or sn[0] or sn[1] or sn[2]
        k = self.k
        if k < 1e-6:
            return (t1, t2, t3, t4)
        a, b2 = self._a, self._b2  # the thrust curve's inverse, inlined (4 calls a step)
        a2, c = a * a, 2.0 * b2
        u1, u2 = (math.sqrt(a2 + c * t1) - a) / b2, (math.sqrt(a2 + c * t2) - a) / b2
        u3, u4 = (math.sqrt(a2 + c * t3) - a) / b2, (math.sqrt(a2 + c * t4) - a) / b2
        # t = 1 can round to 1 + 2e-16
        return (u1 if u1 < 1.0 else 1.0, u2 if u2 < 1.0 else 1.0, u3 if u3 < 1.0 else 1.0,
                u4 if u4 < 1.0 else 1.0)
