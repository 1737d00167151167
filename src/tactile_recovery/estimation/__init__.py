"""Estimation: the impulse model (Eqs. 2-5) and the collision-aware Kalman filter."""

from .filter import CollisionAwareFilter
from .impulse import IMPULSE_MODELS, impulse_batch, predict_impulse
from .kf import EstimatorParams

__all__ = ["CollisionAwareFilter", "EstimatorParams", "IMPULSE_MODELS", "impulse_batch",
           "predict_impulse"]
