"""Control: the cascaded position/attitude/rate controller and the mixer."""

from .cascade import ControllerParams, cascade_control, mix

__all__ = ["ControllerParams", "cascade_control", "mix"]
