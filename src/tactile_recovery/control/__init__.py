"""Control: the cascaded position/attitude/rate controller, the recovery controller, the
mixer and the reflex."""

from .cascade import ControllerParams, cascade_control, mix, recovery_control
from .reflex import PRESETS, Reflex, ReflexParams

__all__ = ["ControllerParams", "PRESETS", "Reflex", "ReflexParams", "cascade_control", "mix",
           "recovery_control"]
