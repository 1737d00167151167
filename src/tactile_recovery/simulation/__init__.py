"""The simulation loop: batched closed-loop trials with explicit per-trial status."""

from .loop import STATUS_NAMES
from .simulator import SimLog, SimOptions, hover_state, simulate

__all__ = ["STATUS_NAMES", "SimLog", "SimOptions", "hover_state", "simulate"]
