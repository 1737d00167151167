"""The simulation loop: batched closed-loop trials with explicit per-trial status."""

from .loop import STATUS_NAMES
from .simulator import Batch, LogBuffer, SimLog, SimOptions, hover_state, simulate

__all__ = ["STATUS_NAMES", "Batch", "LogBuffer", "SimLog", "SimOptions", "hover_state", "simulate"]
