"""Estimation: the impulse model (Eqs. 2-5) and the collision-aware Kalman filter."""

from .impulse import IMPULSE_MODELS, impulse_batch, predict_impulse

__all__ = ["IMPULSE_MODELS", "impulse_batch", "predict_impulse"]
