"""Touch conditioning: what the method takes for a contact, from the domes and the IMU.

Two rules between the tactile signal and the collision-aware filter and reflex (both on by
default; ``estimator.stuck_time = 0`` and ``touch_confirm = 0`` restore the paper's
behaviour; docs/faults.md). The simulator's loop applies them; in one's own loop apply
them to the signal before ``CollisionAwareFilter.contact`` and ``Reflex.trigger_tactile``:

* **a stuck dome is left out** (:func:`drop_stuck`, ``estimator.stuck_time``): a dome that
  has read "touch" for longer than any real contact of a vehicle backing off after its
  reflex is taken for stuck and dropped from the contact signal until it reads "no
  touch" again; the others keep working (a stuck dome left in would hold the signal on and
  hide every later contact);
* **a touch is confirmed by the accelerometer** (:func:`touch_confirmed`,
  ``estimator.touch_confirm``, ``touch_confirm_accel``): an impact pushes the vehicle,
  so within a few milliseconds the measured specific force departs from the thrust's;
  a touch without that push (a false touch, a vibrating dome) is rejected and neither
  jumps the filter nor starts a reflex. The tactile signal and the accelerometer sample
  the same step's contact force, so an impact strong enough confirms on the step it is
  felt: the cost in latency is paid only by gentle touches.

:func:`specific_force_excess` is the one rule for "the specific force departs from the
thrust's", shared with the accelerometer-triggered reflex (control.reflex).
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, error_model="numpy", inline="always")
def specific_force_excess(accel, thrust_accel):
    """``|accel - thrust_accel e_z|^2``: how far the measured specific force (body) departs
    from the commanded thrust's (along body z), squared."""
    e2 = accel[2] - thrust_accel
    return accel[0] * accel[0] + accel[1] * accel[1] + e2 * e2


@njit(cache=True, error_model="numpy")
def drop_stuck(active, on_steps, dropped, stuck_steps):
    """Count each dome's steps on in a row (``on_steps``); a dome on for more than
    ``stuck_steps`` is ``dropped`` (until it reads off) and cleared from ``active``.
    Returns the first dome newly dropped this step, or -1."""
    first = -1
    for i in range(active.shape[0]):
        if active[i]:
            on_steps[i] += 1
            if on_steps[i] > stuck_steps and not dropped[i]:
                dropped[i] = True
                if first < 0:
                    first = i
        else:
            on_steps[i] = 0
            dropped[i] = False
        if dropped[i]:
            active[i] = False
    return first


@njit(cache=True, error_model="numpy", inline="always")
def touch_confirmed(accel, thrust_accel, threshold):
    """Does the accelerometer confirm a touch: its specific force off the thrust's by more
    than ``threshold``?"""
    return specific_force_excess(accel, thrust_accel) > threshold * threshold
