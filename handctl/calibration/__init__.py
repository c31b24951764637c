"""Calibration of one physical hand: current sensors, torque thresholds, servo pulse ranges.

A calibration belongs to a physical hand (its ``hand_id``, e.g. ``lab-h2-left``) built to one
profile, and is tied to that profile's digest: change the profile and every calibration made
for it is stale and refused, as is a calibration made for another profile. Files live in
``calibration/<hand-id>.json`` (see calibration/README.md for the format).
"""

from handctl.calibration.model import (
    SCHEMA_VERSION,
    Calibration,
    CalibrationError,
    CurrentCal,
    ServoRange,
    ThresholdStat,
    calibration_dir,
    load_calibration,
    resolve_calibration,
)

__all__ = [
    "SCHEMA_VERSION",
    "Calibration",
    "CalibrationError",
    "CurrentCal",
    "ServoRange",
    "ThresholdStat",
    "calibration_dir",
    "load_calibration",
    "resolve_calibration",
]
