"""Multicopter control: position, attitude and rate controllers, the quad-X mixer with its
thrust curve, the hover thrust estimator, and the cascade that runs them (PX4's
mc_pos_control, mc_att_control, mc_rate_control, control_allocator and
mc_hover_thrust_estimator, as pure cores: no clock, no I/O, ``dt`` passed in).

Parameters are declared in the module that reads them; per-airframe overrides (like PX4's
airframe files) are in ``airframes/<name>.yaml`` and loaded by :func:`airframe_params`.
"""
from autopilot.control.airframes import airframe_params
from autopilot.control.cascade import CascadeStatus, ControlCascade, ControlError

__all__ = ["ControlCascade", "CascadeStatus", "ControlError", "airframe_params"]
