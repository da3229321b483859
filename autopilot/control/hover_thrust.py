"""Hover thrust estimator: a one-state extended Kalman filter (PX4
``mc_hover_thrust_estimator/zero_order_hover_thrust_ekf``).

State ``x``: the normalized collective thrust that holds the vehicle in hover (a random walk).
Measurement: the vertical acceleration (NED "up" positive) together with the vertical part of
the thrust that produced it, related by::

    a_up = g * T_up / x - g                                   (h(x), the measurement model)

Symbols are the textbook ones (filterpy's): x, P, Q, R, H, y, S, K. Written out for one state
instead of with ``filterpy.kalman.KalmanFilter``: a filterpy update is numpy matrix code of
about 30 us, most of the whole cascade's 40 us budget, and this is 1-2 us.

The measurement noise R is learnt from the residuals (PX4 does the same), so the filter
works on truth-derived accelerations and on a noisy estimator alike. Measurements whose
innovation fails the gate (HTE_ACC_GATE standard deviations) are rejected; after half a second
of rejections in a row the filter admits it is lost and resets its variance.
"""
from __future__ import annotations

import math

from autopilot.params import ParamStore, declare
from missions.frames import GRAVITY_MPS2

G = GRAVITY_MPS2

HTE_HT_NOISE = declare("HTE_HT_NOISE", 0.01, unit="1/sqrt(s)", min=0.0001, max=1.0,
                       description="Hover thrust random walk: std growth per sqrt(second)")
HTE_ACC_GATE = declare("HTE_ACC_GATE", 3.0, unit="SD", min=1.0, max=10.0,
                       description="Gate on the acceleration innovation, in standard "
                                   "deviations")
HTE_HT_ERR_INIT = declare("HTE_HT_ERR_INIT", 0.1, unit="", min=0.0, max=0.5,
                          description="1-sigma initial hover thrust uncertainty")
HTE_VXY_THR = declare("HTE_VXY_THR", 10.0, unit="m/s", min=0.0, max=20.0,
                      description="Horizontal speed above which the estimator pauses "
                                  "(drag spoils the model)")
HTE_VZ_THR = declare("HTE_VZ_THR", 1.0, unit="m/s", min=0.0, max=10.0,
                     description="Vertical speed above which the estimator pauses")

HOVER_MIN, HOVER_MAX = 0.05, 0.8  # MPC_THR_HOVER's range
R_MIN, R_MAX = 0.01, 100.0  # bounds of the learnt acceleration noise variance, (m/s^2)^2
NOISE_LEARNING_TAU_S = 2.0
LOST_AFTER_S = 0.5
VALID_SIGMA = 0.01  # normalized thrust


class HoverThrustEstimator:
    """Pure core: ``reset(x0)``, then ``predict(dt)`` and ``fuse(acc_up, thrust_up, dt)`` each
    step the vehicle is in the air; read ``x`` (estimate), ``P`` (variance), ``valid``."""

    __slots__ = ("x", "P", "R", "q", "gate", "var0", "y", "S", "K", "H", "test_ratio",
                 "rejected_s", "accepted", "_res_lpf")

    def __init__(self, hover_thrust: float = 0.5, ht_noise: float = 0.01,
                 acc_gate: float = 3.0, ht_err_init: float = 0.1):
        self.set_noise(ht_noise, acc_gate, ht_err_init)
        self.reset(hover_thrust)

    @classmethod
    def from_params(cls, params: ParamStore, hover_thrust: float) -> "HoverThrustEstimator":
        return cls(hover_thrust, params[HTE_HT_NOISE], params[HTE_ACC_GATE],
                   params[HTE_HT_ERR_INIT])

    def configure(self, params: ParamStore) -> None:
        """Noise figures from the parameters; the estimate itself is kept."""
        self.set_noise(params[HTE_HT_NOISE], params[HTE_ACC_GATE], params[HTE_HT_ERR_INIT])

    def set_noise(self, ht_noise: float, acc_gate: float, ht_err_init: float) -> None:
        self.q = ht_noise * ht_noise
        self.gate = acc_gate
        self.var0 = ht_err_init * ht_err_init

    def reset(self, hover_thrust: float) -> None:
        self.x = float(hover_thrust)
        self.P = self.var0
        self.R = 5.0  # PX4's initial acceleration variance
        self.y = self.S = self.K = self.H = self.test_ratio = 0.0
        self.rejected_s = 0.0
        self.accepted = 0
        self._res_lpf = 0.0

    @property
    def valid(self) -> bool:
        """True once the estimate has converged (1-sigma below VALID_SIGMA)."""
        return self.accepted > 0 and self.P < VALID_SIGMA * VALID_SIGMA

    def predict(self, dt_s: float) -> None:
        # x' = x (zero order); P' = P + Q dt
        self.P += self.q * dt_s

    def fuse(self, acc_up_mps2: float, thrust_up: float, dt_s: float) -> bool:
        """One vertical-acceleration measurement; returns whether it was accepted."""
        x, P, R = self.x, self.P, self.R
        # H = dh/dx = -g T / x^2
        H = -G * thrust_up / (x * x)
        # y = z - h(x)
        y = acc_up_mps2 - (G * thrust_up / x - G)
        # S = H P H' + R
        S = H * P * H + R
        ratio = y * y / (self.gate * self.gate * S)
        self.H, self.y, self.S, self.test_ratio = H, y, S, ratio
        accepted = ratio <= 1.0
        if accepted:
            # K = P H' / S
            K = P * H / S
            # x = x + K y
            x = min(max(x + K * y, HOVER_MIN), HOVER_MAX)
            # P = (1 - K H) P (1 - K H)' + K R K'  (Joseph form: stays positive)
            a = 1.0 - K * H
            P = a * a * P + K * K * R
            self.x, self.P, self.K = x, P, K
            self.rejected_s = 0.0
            self.accepted += 1
            residual = acc_up_mps2 - (G * thrust_up / x - G)
        else:
            self.rejected_s += dt_s
            if self.rejected_s > LOST_AFTER_S:
                self.P = self.var0  # lost: open up again
                self.rejected_s = 0.0
            residual = y
        # Learn R from the de-biased residual (first-order low-pass, PX4 updateMeasurementNoise)
        alpha = dt_s / (NOISE_LEARNING_TAU_S + dt_s)
        self._res_lpf += alpha * (residual - self._res_lpf)
        r = residual - self._res_lpf
        R = (1.0 - alpha) * R + alpha * (r * r + H * self.P * H)
        self.R = R_MIN if R < R_MIN else (R_MAX if R > R_MAX else R)
        return accepted

    def __repr__(self) -> str:
        return (f"HoverThrustEstimator(x={self.x:.4f}, sigma={math.sqrt(self.P):.4f}, "
                f"R={self.R:.3g}, Q={self.q:.3g}/s, gate={self.gate})")
