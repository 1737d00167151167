"""Sensing: tactile domes (Eq. 27), motion capture and IMU, with per-trial noise streams."""

from .sensors import SensorParams, tactile_false_positive_rate, trial_seeds

__all__ = ["SensorParams", "tactile_false_positive_rate", "trial_seeds"]
