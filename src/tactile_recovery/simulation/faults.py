"""Faults injected into the simulated sensors and motors (``[faults]`` in a scenario).

Real touch domes stick, die, chatter and fire on vibration; motion capture drops out or
returns a wild pose; an IMU carries a bias and saturates; a motor weakens and the battery
sags. :class:`FaultParams` declares each fault once; the loop (:mod:`.loop`, stage 1 and
6) applies them to what the sensors deliver and to what the motors can give, through the
compiled rules below, and logs every injected fault (``SimLog.fault_events``: time, kind,
index, value; kinds :data:`FAULT_KINDS`). With the defaults nothing is injected and no
random number is drawn, so a trial is bit-identical to one without a ``[faults]`` table.

What each fault does (docs/faults.md):

* ``tactile_stuck_on``: those domes read "touch" from ``tactile_stuck_from`` on;
* ``tactile_dead``: those domes never read "touch";
* ``false_touch_rate``: false touches arrive at this rate (per second, the whole vehicle;
  each next one drawn from the end of the last: a Poisson process with the touch as dead
  time), each on a dome drawn uniformly from the instrumented ones and lasting a time
  drawn uniformly from ``false_touch_duration``;
* ``chatter_rate``: a real contact's signal flickers: it reads "no touch" in every other
  half-period of a square wave at this frequency (absolute time);
* ``mocap_outage = [start, duration]``: no pose is sampled in between;
* ``mocap_outlier = [time, offset]``: the first pose sampled from ``time`` on is off by
  ``offset`` metres in a direction drawn per trial;
* ``gyro_bias``: added to every gyroscope sample (body frame);
* ``accel_saturation``: every accelerometer axis clipped to +- this;
* ``motor_scale``: motor ``i`` gives at most ``motor_scale[i]`` of its thrust limit (the
  controller is not told);
* ``battery_sag``: every thrust limit falls linearly over the flight, to
  ``1 - battery_sag`` of itself at the scenario's duration;
* ``mocap_jitter``: each pose arrives a further 0 .. ``round(mocap_jitter / dt)`` control
  steps (uniform) after ``sensors.mocap_latency``, in order: never before the pose sent
  before it (the filter fuses it on arrival, as it does a pose of fixed latency).

Severities drawn per trial: every number above but the vertex lists and
``false_touch_duration`` (itself a range, drawn per touch) may be given as ``[lo, hi]``
(``false_touch_rate = [0.5, 2.0]``, ``motor_scale = [[0.5, 1.0], 1, 1, 1]``,
``mocap_outage = [[0.2, 0.8], 0.5]``). Each trial draws uniformly in it, from its own
stream (a hash of the scenario's seed and the trial's index, :func:`FaultParams.draws`), so
a trial's fault is the same however the campaign is split; the loop then reads one fault
record per trial, and ``SimLog.fault_draws`` keeps what each trial drew.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..errors import ConfigError
from ..parameters import block, param
from ..sensing.sensors import rand_normal, rand_uniform, trial_uniforms

#: The kinds of ``SimLog.fault_events`` (``kind`` is the index into this tuple): the faults
#: injected, then what the method did about them (sensing.touch, the filter's gate):
#: a dome dropped as stuck (index: the vertex), a touch the accelerometer did not confirm,
#: a run of poses the gate rejected (value: the first one's NIS, all 6 dof) and a pose
#: accepted whatever its NIS because the gate had rejected ``mocap_max_rejected`` in a row.
FAULT_KINDS = ("tactile_stuck_on", "tactile_dead", "false_touch", "mocap_outage",
               "mocap_outlier", "gyro_bias", "accel_saturation", "motor_scale", "battery_sag",
               "stuck_detected", "touch_rejected", "pose_rejected", "pose_reset")
(STUCK_ON, DEAD, FALSE_TOUCH, OUTAGE, OUTLIER, GYRO_BIAS, ACCEL_SATURATION, MOTOR_SCALE,
 BATTERY_SAG, STUCK_DETECTED, TOUCH_REJECTED, POSE_REJECTED, POSE_RESET) = range(len(FAULT_KINDS))
#: One injected fault: when, which kind, on what (a vertex, a motor, an axis; -1: none) and
#: its size (a false touch's duration, an outlier's offset, a motor's factor, ...).
FAULT_EVENT = np.dtype([("t", np.float64), ("kind", np.int64), ("index", np.int64),
                        ("value", np.float64)])
#: The stream of :func:`~..sensing.sensors.trial_uniforms` the ranges draw from.
FAULT_STREAM = 0xFA17
#: Fault events kept per trial (``SimLog.n_fault_events`` counts them all).
MAX_FAULT_EVENTS = 64


@block("faults")
class FaultParams:
    """Faults of the sensors and motors, all off by default (module docstring)."""

    tactile_stuck_on: tuple = param((), "", "domes (vertex indices, instrumented ones) that "
                                    "read touch from tactile_stuck_from on", kind="ints",
                                    lo=0, hi=10_000)
    tactile_stuck_from: float = param(0.0, "s", "when the stuck domes stick", lo=0, hi=1e6,
                                      ranged=True)
    tactile_dead: tuple = param((), "", "domes (vertex indices) that never read touch",
                                kind="ints", lo=0, hi=10_000)
    false_touch_rate: float = param(0.0, "1/s", "rate of false touches, each on a random "
                                    "instrumented dome (the next counted from the end of the "
                                    "last)", lo=0, hi=1000, ranged=True)
    false_touch_duration: tuple = param((0.002, 0.01), "s", "[shortest, longest] false "
                                        "touch, drawn uniformly", kind="floats", size=2,
                                        lo=0, hi=10)
    chatter_rate: float = param(0.0, "Hz", "a real contact's signal reads off in every other "
                                "half-period of a square wave at this rate (0: none)",
                                lo=0, hi=1e4, ranged=True)
    mocap_outage: tuple = param((0.0, 0.0), "s", "[start, duration] without motion-capture "
                                "poses (duration 0: none)", kind="floats", size=2, lo=0,
                                hi=1e6, ranged=True)
    mocap_outlier: tuple = param((0.0, 0.0), "", "[time s, offset m]: the first pose from "
                                 "time on is off by offset in a random direction (0: none)",
                                 kind="floats", size=2, lo=0, hi=1e6, ranged=True)
    gyro_bias: tuple = param((0.0, 0.0, 0.0), "rad/s", "added to every gyroscope sample",
                             kind="floats", size=3, lo=-100, hi=100, ranged=True)
    accel_saturation: float = param(0.0, "m/s^2", "accelerometer axes clipped to +- this "
                                    "(0: none)", lo=0, hi=1e4, ranged=True)
    motor_scale: tuple = param((1.0, 1.0, 1.0, 1.0), "", "each motor's thrust limit scaled "
                               "by this (the controller is not told)", kind="floats", size=4,
                               lo=0, hi=1, lo_open=True, ranged=True)
    mocap_jitter: float = param(0.0, "s", "each pose arrives up to this much later than "
                                "sensors.mocap_latency (uniform in whole control steps, in "
                                "order: never before the previous pose)", lo=0, hi=1.0,
                                ranged=True)
    battery_sag: float = param(0.0, "", "every thrust limit falls linearly to (1 - this) of "
                               "itself at the end of the flight", lo=0, hi=1, hi_open=True,
                               ranged=True)

    def check(self) -> None:
        lo, hi = self.false_touch_duration
        if lo > hi:
            raise ConfigError(f"faults.false_touch_duration: [shortest, longest], got "
                              f"{list(self.false_touch_duration)}")
        both = set(self.tactile_stuck_on) & set(self.tactile_dead)
        if both:
            raise ConfigError(f"faults.tactile_stuck_on / tactile_dead: a dome cannot be both "
                              f"stuck on and dead, got {sorted(both)} in both")

    @property
    def any(self) -> bool:
        """Whether any fault is configured."""
        return self != FaultParams()

    def masks(self, instrumented: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(stuck, dead)`` per vertex of a vehicle whose domes are ``instrumented``
        (bool, (V,)); a stuck or dead dome must be one of them."""
        V = instrumented.shape[0]
        out = []
        for key in ("tactile_stuck_on", "tactile_dead"):
            idx = list(getattr(self, key))
            bad = [i for i in idx if i >= V or not instrumented[i]]
            if bad:
                have = np.flatnonzero(instrumented).tolist()
                raise ConfigError(f"faults.{key}: {bad} carry no tactile sensor (the "
                                  f"instrumented vertices are {have}, sensors.tactile_vertices)")
            m = np.zeros(V, dtype=np.bool_)
            m[idx] = True
            out.append(m)
        return out[0], out[1]

    def ranges(self) -> list[tuple[str, float, float]]:
        """Every number given as ``[lo, hi]``, in declaration order: ``(label, lo, hi)``,
        the label ``key`` or ``key[i]`` (an element of a list)."""
        out = []
        for name, p in self.PARAMS.items():
            if not p.ranged:
                continue
            v = getattr(self, name)
            if p.kind == "float":
                if isinstance(v, tuple):
                    out.append((name, *v))
            else:
                out.extend((f"{name}[{i}]", *x) for i, x in enumerate(v) if isinstance(x, tuple))
        return out

    def max_jitter_steps(self, dt: float) -> int:
        """The most control steps of ``mocap_jitter`` any trial can draw (its range's top)."""
        v = self.mocap_jitter
        return int(np.rint((v[1] if isinstance(v, tuple) else v) / dt))

    def draws(self, seed: int, first: int, n: int) -> np.ndarray | None:
        """What trials ``first .. first + n - 1`` of ``seed`` draw for each range (uniform;
        a function of the seed and the trial's index alone, its own stream): ``(n,)``
        structured, one float field per label of :meth:`ranges`; None without ranges."""
        rs = self.ranges()
        if not rs:
            return None
        u = trial_uniforms(seed, first, n, FAULT_STREAM, len(rs))
        out = np.empty(n, dtype=[(label, np.float64) for label, _, _ in rs])
        for j, (label, lo, hi) in enumerate(rs):
            out[label] = lo + (hi - lo) * u[:, j]
        return out

    def _value(self, name: str, draws, n: int) -> np.ndarray:
        """Key ``name`` per trial: ``(n,)``, or ``(n, size)`` for a list; ranges read from
        ``draws``."""
        v = getattr(self, name)
        if self.PARAMS[name].kind == "float":
            return draws[name].copy() if isinstance(v, tuple) else np.full(n, float(v))
        cols = [draws[f"{name}[{i}]"] if isinstance(x, tuple) else np.full(n, float(x))
                for i, x in enumerate(v)]
        return np.stack(cols, axis=1)

    def records(self, dt: float, duration: float, draws: np.ndarray | None = None) -> np.ndarray:
        """What the loop reads (``dt``: the control step; ``duration``: the flight's): one
        record, in a ``(1,)`` array, without ranges; with them one per trial of ``draws``
        (:meth:`draws`), ``(n,)``."""
        if draws is None and self.ranges():
            raise ValueError("faults: ranges given; pass the trials' draws (FaultParams.draws)")
        n = 1 if draws is None else draws.shape[0]
        val = lambda name: self._value(name, draws, n)
        start, length = val("mocap_outage").T
        outlier = val("mocap_outlier")
        sag = val("battery_sag")
        fields = dict(
            on=np.full(n, self.any), stuck=np.full(n, bool(self.tactile_stuck_on)),
            stuck_from=val("tactile_stuck_from"), dead=np.full(n, bool(self.tactile_dead)),
            false_rate=val("false_touch_rate"),
            false_min=np.full(n, self.false_touch_duration[0]),
            false_max=np.full(n, self.false_touch_duration[1]),
            chatter_rate=val("chatter_rate"), outage_start=start,
            outage_end=np.where(length > 0, start + length, -1.0),
            outlier_time=outlier[:, 0], outlier_offset=outlier[:, 1],
            gyro_bias=val("gyro_bias"), accel_saturation=val("accel_saturation"),
            motor_scale=val("motor_scale"), sag=sag,
            sag_per_s=sag / duration if duration > 0 else np.zeros(n),
            jitter_steps=np.rint(val("mocap_jitter") / dt).astype(np.int64),
            dt=np.full(n, dt))
        out = np.zeros(n, dtype=[(k, a.dtype, a.shape[1:]) for k, a in fields.items()])
        for k, a in fields.items():
            out[k] = a
        return out

    def record(self, dt: float, duration: float) -> np.record:
        """The one record of :meth:`records` (faults without ranges), its fields read by name."""
        return self.records(dt, duration).view(np.recarray)[0]


def empty_fault_events(n_trials: int, width: int = MAX_FAULT_EVENTS) -> np.ndarray:
    """``(n_trials, width)`` fault events, every field unset (t NaN, kind -1)."""
    ev = np.zeros((n_trials, width), dtype=FAULT_EVENT)
    ev["t"] = np.nan
    ev["kind"] = -1
    ev["index"] = -1
    ev["value"] = np.nan
    return ev


def kept_fault_events(events: np.ndarray, n_events: np.ndarray) -> np.ndarray:
    """The events a batch kept, as the log holds them: ``(B, K)``, ``K`` the most any trial
    kept (at most MAX_FAULT_EVENTS), the slots past a trial's count unset. (The loop's
    ``(B, MAX_FAULT_EVENTS)`` buffer is left uninitialised: 2 kB a trial that most trials
    never touch.)"""
    kept = np.minimum(n_events, events.shape[1])
    K = int(kept.max()) if kept.size else 0
    out = empty_fault_events(events.shape[0], K)
    used = np.arange(K)[None, :] < kept[:, None]
    out[used] = events[:, :K][used]
    return out


# --- the rules the loop applies (compiled) ----------------------------------------------
@njit(cache=True, error_model="numpy")
def log_fault(events, n_events, b, t, kind, index, value, counts):
    """Record one injected fault (or detection) of trial ``b``: counted per kind in
    ``counts`` (its row, (len(FAULT_KINDS),)) always, kept in ``events`` while it has room
    (the first MAX_FAULT_EVENTS)."""
    counts[kind] += 1
    e = n_events[b]
    if e < events.shape[0]:
        events[e].t = t
        events[e].kind = kind
        events[e].index = index
        events[e].value = value
    n_events[b] = e + 1


@njit(cache=True, error_model="numpy")
def faults_start(fr, instrumented, stuck, dead, rng, st, events, n_events, b, counts):
    """Trial ``b`` before its first step: the faults present from the start are logged and
    the first false touch is drawn."""
    if not fr.on:
        return
    for i in range(dead.shape[0]):
        if dead[i]:
            log_fault(events, n_events, b, 0.0, DEAD, i, 0.0, counts)
    for i in range(3):
        if fr.gyro_bias[i] != 0.0:
            log_fault(events, n_events, b, 0.0, GYRO_BIAS, i, fr.gyro_bias[i], counts)
    for i in range(4):
        if fr.motor_scale[i] != 1.0:
            log_fault(events, n_events, b, 0.0, MOTOR_SCALE, i, fr.motor_scale[i], counts)
    if fr.sag_per_s > 0.0:
        log_fault(events, n_events, b, 0.0, BATTERY_SAG, -1, fr.sag, counts)
    st.ft_end = -1.0
    st.ft_vertex = -1
    st.ft_next = np.inf
    if fr.false_rate > 0.0:
        st.ft_next = -math.log(1.0 - rand_uniform(rng)) / fr.false_rate


@njit(cache=True, error_model="numpy")
def tactile_faults(t, fr, instrumented, stuck, dead, rng, st, signal, events, n_events, b,
                   counts):
    """The domes' signal ``signal`` (bool, (V,)), read at time ``t``, as the faults leave it:
    a chattering contact off in every other half-period, a false touch on, stuck domes on,
    dead domes off (last). False touches arrive at ``false_rate`` counted from the end of
    the previous one (a renewal process with the touch's length as dead time; below
    ~10 per second within a few per cent of Poisson)."""
    V = signal.shape[0]
    if fr.chatter_rate > 0.0 and math.floor(2.0 * fr.chatter_rate * t) % 2 == 1:
        for i in range(V):
            signal[i] = False
    if fr.false_rate > 0.0:
        if t >= st.ft_next:  # a new false touch
            n = 0
            for i in range(V):
                if instrumented[i]:
                    n += 1
            pick = min(int(rand_uniform(rng) * n), n - 1)
            for i in range(V):
                if instrumented[i]:
                    if pick == 0:
                        st.ft_vertex = i
                        break
                    pick -= 1
            length = fr.false_min + (fr.false_max - fr.false_min) * rand_uniform(rng)
            length = max(length, fr.dt)  # at least one control step
            st.ft_end = t + length
            st.ft_next = st.ft_end - math.log(1.0 - rand_uniform(rng)) / fr.false_rate
            log_fault(events, n_events, b, t, FALSE_TOUCH, st.ft_vertex, length, counts)
        if t < st.ft_end and st.ft_vertex >= 0:
            signal[st.ft_vertex] = True
    if fr.stuck and t >= fr.stuck_from:
        if not st.stuck_logged:
            st.stuck_logged = True
            for i in range(V):
                if stuck[i]:
                    log_fault(events, n_events, b, t, STUCK_ON, i, 0.0, counts)
        for i in range(V):
            if stuck[i]:
                signal[i] = True
    if fr.dead:  # last: a dead dome reads nothing, whatever else happens to it
        for i in range(V):
            if dead[i]:
                signal[i] = False


@njit(cache=True, error_model="numpy")
def mocap_available(t, fr, st, events, n_events, b, counts):
    """Whether a motion-capture pose can be sampled at ``t`` (not during an outage; the
    outage's start is logged once)."""
    if fr.outage_end > 0.0 and fr.outage_start <= t < fr.outage_end:
        if not st.outage_logged:
            st.outage_logged = True
            log_fault(events, n_events, b, t, OUTAGE, -1, fr.outage_end - fr.outage_start, counts)
        return False
    return True


@njit(cache=True, error_model="numpy")
def mocap_faults(t, fr, rng, st, z, events, n_events, b, counts):
    """A pose ``z`` sampled at ``t``: the outlier, once, from its time on."""
    if fr.outlier_offset > 0.0 and not st.outlier_done and t >= fr.outlier_time:
        st.outlier_done = True
        d0, d1, d2 = rand_normal(rng), rand_normal(rng), rand_normal(rng)
        norm = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) + 1e-300
        z[0] += fr.outlier_offset * d0 / norm
        z[1] += fr.outlier_offset * d1 / norm
        z[2] += fr.outlier_offset * d2 / norm
        log_fault(events, n_events, b, t, OUTLIER, -1, fr.outlier_offset, counts)


@njit(cache=True, error_model="numpy")
def imu_faults(t, fr, st, gyro, accel, events, n_events, b, counts):
    """The IMU's samples as the faults leave them: the gyroscope biased, the accelerometer
    saturated (its first clip logged)."""
    for i in range(3):
        gyro[i] += fr.gyro_bias[i]
    a = fr.accel_saturation
    if a > 0.0:
        for i in range(3):
            if accel[i] > a or accel[i] < -a:
                accel[i] = a if accel[i] > 0.0 else -a
                if not st.sat_logged:
                    st.sat_logged = True
                    log_fault(events, n_events, b, t, ACCEL_SATURATION, i, a, counts)


@njit(cache=True, error_model="numpy")
def motor_faults(t, fr, thrust_min, thrust_max, f_cmd, f_out):
    """What the motors can give of the command ``f_cmd``: each limit scaled by its motor's
    factor and the battery's sag at ``t`` (never below the motor's minimum)."""
    sag = 1.0 - fr.sag_per_s * t
    for i in range(4):
        top = max(thrust_min[i], thrust_max[i] * fr.motor_scale[i] * sag)
        f_out[i] = min(f_cmd[i], top)
