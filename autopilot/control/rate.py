"""Body-rate controller: PID with derivative on measurement and anti-windup (PX4
``mc_rate_control/RateControl``).

Per axis i (roll, pitch, yaw; FRD body rates in rad/s)::

    torque_i = K_i * (P_i * e_i + int_i - D_i * d(omega_i)/dt) + FF_i * sp_i,   e = sp - omega

The derivative acts on the measured rate (a setpoint step does not kick), taken by finite
difference and low-passed at MC_DTERM_CUTOFF. The integrator:

* is frozen in the direction in which the mixer reports the torque saturated (``set_saturation``);
* has its rate scaled by PX4's i-factor ``max(0, 1 - (e / 400 deg/s)^2)``, which keeps it from
  charging during flips;
* is clamped to +-MC_xR_INT_LIM;
* is held at zero while landed.

The output is normalized torque (see :mod:`autopilot.control.mixer`: 1 = a full-scale
differential of one motor's thrust).
"""
from __future__ import annotations

import math

from autopilot.params import ParamStore, declare

_AXES = (("ROLL", "RR"), ("PITCH", "PR"), ("YAW", "YR"))
# Defaults are tuned for racer5 (camquad's airframe file raises P, I and D about 4x).
_DEFAULTS = {"ROLL": (0.030, 0.040, 0.00050, 0.0, 1.0, 0.10),
             "PITCH": (0.032, 0.045, 0.00055, 0.0, 1.0, 0.10),
             "YAW": (0.15, 0.20, 0.0, 0.010, 1.0, 0.15)}
for _ax, _short in _AXES:
    _p, _i, _d, _ff, _k, _lim = _DEFAULTS[_ax]
    _name = _ax.lower()
    declare(f"MC_{_ax}RATE_P", _p, unit="1/(rad/s)", min=0.0, max=2.0,
            description=f"{_name.capitalize()} rate P gain (normalized torque per rad/s)")
    declare(f"MC_{_ax}RATE_I", _i, unit="1/rad", min=0.0, max=10.0,
            description=f"{_name.capitalize()} rate I gain (normalized torque per rad)")
    declare(f"MC_{_ax}RATE_D", _d, unit="s^2/rad", min=0.0, max=0.1,
            description=f"{_name.capitalize()} rate D gain on the measured angular "
                        "acceleration (normalized torque per rad/s^2)")
    declare(f"MC_{_ax}RATE_FF", _ff, unit="1/(rad/s)", min=0.0, max=2.0,
            description=f"{_name.capitalize()} rate feed-forward (normalized torque per rad/s)")
    declare(f"MC_{_ax}RATE_K", _k, unit="", min=0.01, max=5.0,
            description=f"{_name.capitalize()} rate controller gain, scales P, I and D")
    declare(f"MC_{_short}_INT_LIM", _lim, unit="", min=0.0, max=1.0,
            description=f"{_name.capitalize()} rate integrator limit (normalized torque)")
MC_DTERM_CUTOFF = declare(
    "MC_DTERM_CUTOFF", 40.0, unit="Hz", min=5.0, max=200.0,
    description="Low-pass cutoff of the angular acceleration used by the rate D term")

I_FACTOR_RATE_RADPS = math.radians(400.0)  # PX4's i-factor reference rate error


class RateControl:
    """Pure core: set gains and limits, then ``update(rates, rates_sp, dt, landed)`` each step
    and read the torque it returns; ``integral`` and ``angular_accel`` are there to inspect."""

    __slots__ = ("gain_p", "gain_i", "gain_d", "gain_ff", "lim_int", "cutoff_hz",
                 "integral", "angular_accel", "_prev", "_sat_pos", "_sat_neg")

    def __init__(self):
        self.gain_p = self.gain_i = self.gain_d = self.gain_ff = (0.0, 0.0, 0.0)
        self.lim_int = (0.0, 0.0, 0.0)
        self.cutoff_hz = 40.0
        self._sat_pos = self._sat_neg = (False, False, False)
        self.reset()

    @classmethod
    def from_params(cls, params: ParamStore) -> "RateControl":
        rc = cls()
        rc.configure(params)
        return rc

    def configure(self, params: ParamStore) -> None:
        k = [params[f"MC_{a}RATE_K"] for a, _ in _AXES]
        self.set_gains(tuple(k[i] * params[f"MC_{a}RATE_P"] for i, (a, _) in enumerate(_AXES)),
                       tuple(k[i] * params[f"MC_{a}RATE_I"] for i, (a, _) in enumerate(_AXES)),
                       tuple(k[i] * params[f"MC_{a}RATE_D"] for i, (a, _) in enumerate(_AXES)),
                       tuple(params[f"MC_{a}RATE_FF"] for a, _ in _AXES))
        self.lim_int = tuple(params[f"MC_{s}_INT_LIM"] for _, s in _AXES)
        self.cutoff_hz = params[MC_DTERM_CUTOFF]

    def set_gains(self, p, i, d, ff=(0.0, 0.0, 0.0)) -> None:
        self.gain_p, self.gain_i, self.gain_d = tuple(p), tuple(i), tuple(d)
        self.gain_ff = tuple(ff)

    def set_saturation(self, positive, negative) -> None:
        """Per axis: the mixer could not produce more (less) torque than asked."""
        self._sat_pos, self._sat_neg = positive, negative

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]
        self.angular_accel = [0.0, 0.0, 0.0]
        self._prev = None

    def reset_integral(self) -> None:
        self.integral = [0.0, 0.0, 0.0]

    def update(self, rates, rates_sp, dt_s: float, landed: bool) -> tuple:
        """rates, rates_sp: (3,) FRD rad/s. Returns the normalized torque (roll, pitch, yaw)."""
        acc = self.angular_accel
        if self._prev is not None and dt_s > 0.0:
            # First-order low-pass of the finite-difference derivative.
            alpha = dt_s / (dt_s + 1.0 / (2.0 * math.pi * self.cutoff_hz))
            prev = self._prev
            for j in range(3):
                acc[j] += alpha * ((rates[j] - prev[j]) / dt_s - acc[j])
        self._prev = (rates[0], rates[1], rates[2])
        gp, gi, gd, gff = self.gain_p, self.gain_i, self.gain_d, self.gain_ff
        integ = self.integral
        out = [0.0, 0.0, 0.0]
        for j in range(3):
            e = rates_sp[j] - rates[j]
            out[j] = gp[j] * e + integ[j] - gd[j] * acc[j] + gff[j] * rates_sp[j]
            if landed:
                integ[j] = 0.0
                continue
            if self._sat_pos[j] and e > 0.0:
                e = 0.0
            if self._sat_neg[j] and e < 0.0:
                e = 0.0
            f = e / I_FACTOR_RATE_RADPS
            f = 1.0 - f * f
            if f > 0.0:
                v = integ[j] + f * gi[j] * e * dt_s
                lim = self.lim_int[j]
                integ[j] = lim if v > lim else (-lim if v < -lim else v)
        return (out[0], out[1], out[2])

    def __repr__(self) -> str:
        return (f"RateControl(P={self.gain_p}, I={self.gain_i}, D={self.gain_d}, "
                f"FF={self.gain_ff}, int_lim={self.lim_int}, dterm_cutoff={self.cutoff_hz} Hz)")
