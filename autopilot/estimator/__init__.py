"""State estimation: an error-state EKF on filterpy fusing IMU, GPS, barometer and compass.

* :mod:`.estimator` -- :class:`Estimator`, the runner (parameters, origin, alignment, gating
  bookkeeping, health): messages in, :class:`autopilot.messages.VehicleEstimate` out.
* :mod:`.ekf` -- the pure filter core: nominal propagation, covariance prediction, fusion.
* :mod:`.history` -- time of validity of delayed measurements and the state history.
* :mod:`.alignment` -- leveling from the accelerometer, heading from the compass.
* :mod:`.gating` -- PX4 innovation test ratios.
"""
from autopilot.estimator.ekf import EkfConfig, ErrorStateEkf
from autopilot.estimator.estimator import Estimator

__all__ = ["Estimator", "ErrorStateEkf", "EkfConfig"]
