"""The recovery reflex (paper section 4.2.1, Eq. 11) and the three controller presets.

On a trigger the position reference jumps to ``p_rec = p - alpha n_c`` with
``alpha = alpha_gain * sqrt(|v|)`` (Eq. 11; ``p`` the controller's position estimate at the
trigger, ``|v|`` its speed estimate just before the step that brought the news, i.e. the
collision speed rather than a velocity the collision jump has begun to reverse) and
``n_c`` the direction from the vehicle toward the contact, and is held, with zero velocity
reference, until the vehicle has settled: speed below ``settle_speed`` and
tilt below ``settle_tilt_deg`` for ``settle_time`` (or ``timeout`` passed). Then the reflex
ends and is reported (time, touched vertices, contact location); with ``after = "hold"``
the reference stays at ``p_rec``, with ``"resume"`` control returns to the path. With
``level_retreat`` a side contact (``|n_c,z|`` below its horizontal part) backs off level:
``n_c`` loses its vertical part (the one reported).

Triggers (SPEC section 2):

* ``"tactile"``: a contact event -- any instrumented vertex's signal rising (after the
  sensors' latency); ``n_c`` is the mean of the touched vertices' rod directions.
* ``"accelerometer"``: the measured specific force departs from the commanded one
  (collective thrust along body z) by more than ``accel_threshold``; ``n_c`` is opposite
  the measured excess.
* ``"none"``: no reflex.

Presets (:data:`PRESETS`): ``agnostic`` (the collision-agnostic filter, no reflex),
``accelerometer`` (agnostic filter, accelerometer-triggered reflex), ``tactile``
(collision-inclusive filter, tactile-triggered reflex: the paper's method).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._checks import require_finite

TRIGGERS = ("none", "tactile", "accelerometer")
AFTER = ("hold", "resume")
#: preset -> (estimator.collision_jump, reflex.trigger)
PRESETS = {
    "agnostic": (False, "none"),
    "accelerometer": (False, "accelerometer"),
    "tactile": (True, "tactile"),
}
MAX_EVENTS = 16


@dataclass
class ReflexParams:
    """Reflex trigger, back-off and settling (SI units)."""

    trigger: str = "none"
    #: Excess specific force that triggers the accelerometer reflex, m/s^2.
    accel_threshold: float = 15.0
    #: alpha = alpha_gain * sqrt(|v|) (Eq. 11 has 1).
    alpha_gain: float = 1.0
    settle_speed: float = 0.3
    settle_tilt_deg: float = 10.0
    settle_time: float = 0.2
    timeout: float = 3.0
    after: str = "hold"
    #: A side contact (``n_c`` more horizontal than vertical) backs off level, ``n_c`` with
    #: its vertical part dropped: a banked body tilts the rods' directions, so a vertical
    #: surface reads as partly above or below and Eq. 11 would climb or dive (by up to
    #: ``alpha``, 2 m at 4 m/s). False = Eq. 11 as printed.
    level_retreat: bool = False

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if self.trigger not in TRIGGERS:
            raise ValueError(f"reflex.trigger: {self.trigger!r} is not one of {list(TRIGGERS)}")
        if self.after not in AFTER:
            raise ValueError(f"reflex.after: {self.after!r} is not one of {list(AFTER)}")
        require_finite(self, "reflex", positive=("accel_threshold", "alpha_gain", "settle_speed",
                                                 "settle_time", "timeout"))
        if not isinstance(self.level_retreat, (bool, np.bool_)):
            raise ValueError(f"reflex.level_retreat: must be true or false, got {self.level_retreat!r}")
        if not 0 < self.settle_tilt_deg < 90:
            raise ValueError(f"reflex.settle_tilt_deg: must be in (0, 90), got {self.settle_tilt_deg}")

    def as_array(self, dt: float) -> np.ndarray:
        """``[trigger, accel_thr, alpha_gain, settle_speed, cos(settle_tilt), settle_steps,
        timeout_steps, resume, level_retreat]``."""
        return np.array([
            TRIGGERS.index(self.trigger), self.accel_threshold, self.alpha_gain,
            self.settle_speed, math.cos(math.radians(self.settle_tilt_deg)),
            max(1, round(self.settle_time / dt)), max(1, round(self.timeout / dt)),
            1.0 if self.after == "resume" else 0.0,
            1.0 if self.level_retreat else 0.0,
        ])
