"""Perception on the companion computer: finding race gates in the FPV camera.

:mod:`.gate_detector` is the classical OpenCV pipeline (colour threshold, contours, quad fit)
on the RGB image; :mod:`.gate_locator` turns a detected quad into a gate centre in the
estimator's NED frame with the gate's known size (PnP) and the estimated camera pose.
"""
from autopilot.perception.gate_detector import GateDetection, detect_gates
from autopilot.perception.gate_locator import GateObservation, could_locate_near, locate_gate

__all__ = ["GateDetection", "detect_gates", "GateObservation", "could_locate_near",
           "locate_gate"]
