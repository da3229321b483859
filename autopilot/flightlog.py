"""The autopilot's flight log: CSV files that a spreadsheet, pandas or ``mavrace log plot`` read.

``flight.csv`` holds one row per logged cycle (``LOG_RATE_HZ``, default 50 Hz of sim time):
estimate beside ground truth (from HIL_STATE_QUATERNION, logging only), setpoints at every
level of the cascade, the measured rates and the actuator outputs. ``events.csv`` holds mode
changes, arming, failsafes and every other commander message with their time.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

from autopilot.params import declare

LOG_RATE_HZ = declare("LOG_RATE_HZ", 50.0, unit="Hz", min=1.0, max=250.0,
                      description="Rate of rows in the flight log (sim time)")

COLUMNS = (
    "time_s", "mode", "armed", "landed", "navigator",
    "est_north_m", "est_east_m", "est_down_m", "est_vn_mps", "est_ve_mps", "est_vd_mps",
    "est_roll_deg", "est_pitch_deg", "est_yaw_deg",
    "true_north_m", "true_east_m", "true_down_m", "true_vn_mps", "true_ve_mps", "true_vd_mps",
    "true_roll_deg", "true_pitch_deg", "true_yaw_deg",
    "sp_north_m", "sp_east_m", "sp_down_m", "sp_vn_mps", "sp_ve_mps", "sp_vd_mps",
    "sp_roll_deg", "sp_pitch_deg", "sp_yaw_deg", "sp_p_radps", "sp_q_radps", "sp_r_radps",
    "p_radps", "q_radps", "r_radps", "thrust_norm", "m1", "m2", "m3", "m4",
    "gps_test_ratio", "gate", "lap",
)


class FlightLog:
    def __init__(self, directory: Path):
        directory.mkdir(parents=True, exist_ok=True)
        self.dir = directory
        self._f = open(directory / "flight.csv", "w", newline="", buffering=1 << 16)
        self._w = csv.writer(self._f)
        self._w.writerow(COLUMNS)
        self._ef = open(directory / "events.csv", "w", newline="", buffering=1)
        self._ew = csv.writer(self._ef)
        self._ew.writerow(("time_s", "kind", "text"))

    def row(self, values: dict) -> None:
        out = []
        for c in COLUMNS:
            v = values.get(c, "")
            if isinstance(v, float):
                v = "" if math.isnan(v) else f"{v:.5g}"
            out.append(v)
        self._w.writerow(out)

    def event(self, time_s: float, kind: str, text: str) -> None:
        self._ew.writerow((f"{time_s:.3f}", kind, text))

    def close(self) -> None:
        for f in (self._f, self._ef):
            if not f.closed:
                f.close()
