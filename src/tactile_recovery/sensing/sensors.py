"""Sensors: tactile (Hall-effect domes, Eq. 27), motion capture and IMU, batched and seeded.

Randomness is per trial: each trial owns a xoroshiro128+ stream seeded from
``(seed, trial index)``, so a trial's noise is the same alone or in any batch. Gaussian
draws come from it by the ziggurat (:func:`rand_normal`; a quarter of Box-Muller's cost).

* **Tactile** (Eq. 27 with its inequality the right way round; docs/deviations.md): the contact force ``f_i`` on vertex ``i``
  displaces its dome's magnet; the Hall sensor sees the field deviation
  ``dB_i = gain * f_i + noise`` (3 axes, Gaussian ``noise_std`` each) and reports contact
  when ``|dB_i| > threshold``. A false positive happens when the noise alone exceeds the
  threshold: ``p = P(chi_3 > threshold / noise_std)`` per sample
  (:func:`tactile_false_positive_rate`). Only the ``tactile_vertices`` carry a sensor; the
  signal reaches the estimator ``tactile_latency`` later.
* **Motion capture**: position and attitude at ``mocap_rate`` with Gaussian position noise
  and a Gaussian rotation-vector attitude noise, ``mocap_latency`` late.
* **IMU** at the control rate: gyroscope ``omega + noise`` (body) and accelerometer
  ``R^T (f_thrust + f_contact) / m + noise`` (the specific force, contact included).
"""

from __future__ import annotations

import math
import numpy as np
from numba import njit

from ..errors import ConfigError
from ..math3d import quat_mul_exp
from ..parameters import block, param, record

_U64 = np.uint64


#: Longest sensor latency, s: far beyond any touch sensor or motion-capture system (a few ms).
MAX_LATENCY = 0.25


@block("sensors")
class SensorParams:
    """Noise, rates and latencies of the sensors (SI units; magnetic fields in mT)."""

    tactile_vertices: tuple | None = param(None, "", "vertices that carry a tactile sensor "
                                           "(default: every vertex of the shell; the "
                                           "prototype: [1, 3])", kind="ints", lo=0,
                                           hi=10_000, optional=True)
    tactile_gain: float = param(1.0, "mT/N", "field deviation per newton of contact force",
                                lo=0, hi=1e6, lo_open=True)
    tactile_noise_std: float = param(0.05, "mT", "Hall-sensor noise per axis", lo=0, hi=1e6)
    tactile_threshold: float = param(0.5, "mT", "contact when the deviation exceeds it "
                                     "(Eq. 27; 0.5 mT ~ 0.5 N)", lo=0, hi=1e6, lo_open=True)
    tactile_latency: float = param(0.0, "s", "delay from contact to the estimator (0 "
                                   "idealised; a few ms for the prototype)",
                                   lo=0, hi=MAX_LATENCY)
    mocap_rate: float = param(200.0, "Hz", "motion-capture pose rate, at most the control "
                              "rate", lo=0, hi=1e4, lo_open=True)
    mocap_position_std: float = param(0.001, "m", "motion-capture position noise", lo=0, hi=10)
    mocap_attitude_std_deg: float = param(0.5, "deg", "motion-capture attitude noise",
                                          lo=0, hi=90)
    mocap_latency: float = param(0.0, "s", "delay of a motion-capture pose",
                                 lo=0, hi=MAX_LATENCY)
    gyro_noise_std: float = param(0.01, "rad/s", "gyroscope noise", lo=0, hi=100)
    accel_noise_std: float = param(0.1, "m/s^2", "accelerometer noise", lo=0, hi=1000)

    def false_positive_rate(self) -> float:
        """Probability per sample that noise alone fires one tactile sensor."""
        return tactile_false_positive_rate(self.tactile_threshold, self.tactile_noise_std)

    def instrumented(self, n_vertices: int) -> np.ndarray:
        """Per vertex of a shell of ``n_vertices``: does it carry a tactile sensor (every
        vertex when ``tactile_vertices`` is left to ``None``)."""
        if self.tactile_vertices is None:
            return np.ones(n_vertices, dtype=np.bool_)
        if max(self.tactile_vertices, default=0) >= n_vertices:
            raise ConfigError(f"sensors.tactile_vertices: must be distinct vertex indices in "
                              f"[0, {n_vertices - 1}] (the vehicle's {n_vertices}), got "
                              f"{list(self.tactile_vertices)}")
        mask = np.zeros(n_vertices, dtype=np.bool_)
        mask[list(self.tactile_vertices)] = True
        return mask

    def record(self, dt: float) -> np.record:
        """What the sensor kernels read at control step ``dt``: latencies in steps, the
        motion-capture samples per step, the attitude noise in radians."""
        if self.mocap_rate * dt > 1.0:
            raise ConfigError(f"sensors.mocap_rate: at most the control rate {1 / dt:g} Hz")
        return record(
            tactile_gain=self.tactile_gain, tactile_noise_std=self.tactile_noise_std,
            tactile_threshold=self.tactile_threshold,
            tactile_delay_steps=int(round(self.tactile_latency / dt)),
            mocap_per_step=self.mocap_rate * dt, mocap_position_std=self.mocap_position_std,
            mocap_attitude_std=math.radians(self.mocap_attitude_std_deg),
            mocap_delay_steps=int(round(self.mocap_latency / dt)),
            gyro_noise_std=self.gyro_noise_std, accel_noise_std=self.accel_noise_std,
            false_positive_rate=self.false_positive_rate())


def tactile_false_positive_rate(threshold: float, noise_std: float) -> float:
    """``P(|n| > threshold)`` for ``n ~ N(0, noise_std^2 I_3)`` (a chi distribution, 3 dof)."""
    if noise_std == 0:
        return 0.0
    x = threshold / noise_std
    return math.erfc(x / math.sqrt(2)) + math.sqrt(2 / math.pi) * x * math.exp(-x * x / 2)


def trial_seeds(seed: int, first: int, n: int) -> np.ndarray:
    """``(n, 2)`` uint64 xoroshiro states for trials ``first .. first + n - 1`` of ``seed``:
    two words of :func:`trial_uniforms`' hash (SplitMix64, the seeding its authors
    recommend for xoroshiro), never both zero. Vectorised."""
    out = _trial_hash(seed, first, n, 0x7AC7, 2)
    out[(out == 0).all(axis=1), 0] = 1
    return out


_MIX1, _MIX2, _GOLDEN = (np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB),
                         np.uint64(0x9E3779B97F4A7C15))


def _splitmix(z: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser (Steele et al. 2014) on uint64 arrays (wrapping arithmetic)."""
    z = z + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


def _trial_hash(seed: int, first: int, n: int, stream: int, k: int) -> np.ndarray:
    """``(n, k)`` uint64: word ``j`` of trial ``first + i`` a SplitMix64 hash of (seed,
    stream, trial, j)."""
    mask = (1 << 64) - 1
    h = _splitmix(np.array([int(seed) & mask], dtype=np.uint64) ^ _splitmix(
        np.array([int(stream) & mask], dtype=np.uint64)))
    trials = np.arange(first, first + n, dtype=np.uint64)
    h = _splitmix(h ^ _splitmix(trials))[:, None]
    return _splitmix(h ^ _splitmix(np.arange(k, dtype=np.uint64))[None, :])


def trial_uniforms(seed: int, first: int, n: int, stream: int, k: int) -> np.ndarray:
    """``(n, k)`` floats in [0, 1) for trials ``first .. first + n - 1`` of ``seed``: draw
    ``j`` of trial ``i`` a hash of (seed, stream, i, j) only, so a trial draws the same
    numbers whatever batch it is flown in, and ``stream`` keeps users apart (each a
    constant of its own). Vectorised: no Python loop over trials."""
    return (_trial_hash(seed, first, n, stream, k) >> np.uint64(11)).astype(np.float64) * 2.0**-53


# --- per-trial random stream (xoroshiro128+), numba ------------------------------------
@njit(cache=True, error_model="numpy", inline="always")
def _rotl(x, k):
    return (x << _U64(k)) | (x >> _U64(64 - k))


@njit(cache=True, error_model="numpy", inline="always")
def rand_u64(s):
    """The next 64-bit output of the stream ``s`` (uint64[2], updated in place). Its lowest
    bits are the weakest (xoroshiro128+): take what is needed from the top."""
    s0 = s[0]
    s1 = s[1]
    result = s0 + s1
    s1 ^= s0
    s[0] = _rotl(s0, 24) ^ s1 ^ (s1 << _U64(16))
    s[1] = _rotl(s1, 37)
    return result


@njit(cache=True, error_model="numpy", inline="always")
def rand_uniform(s):
    """A float in [0, 1) from the stream ``s`` (uint64[2], updated in place)."""
    return (rand_u64(s) >> _U64(11)) * (1.0 / 9007199254740992.0)


#: The ziggurat's base edge for 256 layers (Marsaglia and Tsang; :func:`_ziggurat`).
_ZIG_R = 3.6541528853610088


def _ziggurat(n: int = 256, r: float = _ZIG_R):
    """The tables of Marsaglia and Tsang's ziggurat for the standard normal (J. Stat.
    Softw. 5(8), 2000) with ``n`` layers of equal area ``v`` under ``f(x) = exp(-x^2/2)``,
    the base layer's edge at ``r``, in 52-bit integer form:
    edges ``x_1 = r > x_2 > ... > x_{n-1}``, ``x_n = 0``, from ``x_i (f(x_{i+1}) - f(x_i))
    = v``; the base is ``[0, r] x [0, f(r)]`` with the tail beyond ``r``, of width ``x_0 =
    v / f(r)``. Layer ``i`` draws ``u`` in [0, 2^52): ``u w_i`` (``w_i = x_i / 2^52``) is
    accepted at once when ``u < k_i = 2^52 x_{i+1} / x_i`` (inside the curve at every
    height of the layer); ``f_i = f(x_i)``."""
    def f(x):
        return math.exp(-0.5 * x * x)

    v = r * f(r) + math.sqrt(math.pi / 2.0) * math.erfc(r / math.sqrt(2.0))
    x = np.empty(n + 1)
    x[0], x[1], x[n] = v / f(r), r, 0.0
    for i in range(1, n - 1):
        x[i + 1] = math.sqrt(-2.0 * math.log(f(x[i]) + v / x[i]))
    scale = 2.0 ** 52
    k = np.array([int(x[i + 1] / x[i] * scale) for i in range(n)], dtype=np.uint64)
    k[0] = int(r / x[0] * scale)
    w = x[:n] / scale
    fx = np.exp(-0.5 * x * x)
    return k, w, fx


_ZIG_K, _ZIG_W, _ZIG_F = _ziggurat()


@njit(cache=True, error_model="numpy", inline="always")
def rand_normal(s):
    """A standard normal draw: the ziggurat (:func:`_ziggurat`; one 64-bit draw and a
    table lookup in 99 % of draws, no transcendental function), layer index and sign from
    the top bits of the draw, the 52-bit abscissa below them; beyond the edge ``r`` the
    tail by Marsaglia's method (1964), in a layer's wedge the exact density."""
    while True:
        u = rand_u64(s)
        i = u >> _U64(56)
        a = (u >> _U64(3)) & _U64(0xFFFFFFFFFFFFF)
        sign = -1.0 if (u >> _U64(55)) & _U64(1) else 1.0
        x = a * _ZIG_W[i]
        if a < _ZIG_K[i]:
            return sign * x
        if i == 0:  # the tail x > r: x = r + e1 / r with 2 e2 > (e1 / r)^2, e exponential
            while True:
                xt = -math.log(1.0 - rand_uniform(s)) / _ZIG_R
                yt = -math.log(1.0 - rand_uniform(s))
                if 2.0 * yt > xt * xt:
                    return sign * (_ZIG_R + xt)
        # the wedge between the layer's rectangle and the curve: the density itself
        if _ZIG_F[i] + rand_uniform(s) * (_ZIG_F[i + 1] - _ZIG_F[i]) < math.exp(-0.5 * x * x):
            return sign * x


@njit(cache=True, error_model="numpy")
def tactile_read(vforce, sp, instrumented, rng, out):
    """Eq. 27: ``out[i] = |gain f_i + noise| > threshold`` on instrumented vertices.

    Without contact force only the noise can fire a sensor: that is drawn as one Bernoulli
    trial with the false-positive rate (the same distribution, 6x fewer draws), and not at
    all when the rate is below 1e-15.
    """
    gain, noise, thr = sp.tactile_gain, sp.tactile_noise_std, sp.tactile_threshold
    p_fp = sp.false_positive_rate
    V = vforce.shape[0]
    for i in range(V):
        out[i] = False
        if not instrumented[i]:
            continue
        if vforce[i, 0] == 0.0 and vforce[i, 1] == 0.0 and vforce[i, 2] == 0.0:
            if p_fp > 1e-15:
                out[i] = rand_uniform(rng) < p_fp
            continue
        b0 = gain * vforce[i, 0] + noise * rand_normal(rng)
        b1 = gain * vforce[i, 1] + noise * rand_normal(rng)
        b2 = gain * vforce[i, 2] + noise * rand_normal(rng)
        out[i] = b0 * b0 + b1 * b1 + b2 * b2 > thr * thr


@njit(cache=True, error_model="numpy")
def mocap_read(x, sp, rng, z):
    """Pose measurement ``z = [p (3), q (4)]`` of the true state row ``x`` with noise."""
    ps, qs = sp.mocap_position_std, sp.mocap_attitude_std
    for i in range(3):
        z[i] = x[i] + ps * rand_normal(rng)
    # attitude: q (x) Exp(n), n ~ N(0, qs^2 I) a body-frame rotation vector
    n0, n1, n2 = qs * rand_normal(rng), qs * rand_normal(rng), qs * rand_normal(rng)
    quat_mul_exp(x[6:10], n0, n1, n2, z[3:7])


@njit(cache=True, error_model="numpy")
def imu_read(x, R, mass, contact_force, sp, rng, gyro, accel):
    """Gyroscope (body rates) and accelerometer (body specific force, contact included)."""
    gs, acs = sp.gyro_noise_std, sp.accel_noise_std
    thrust = x[13] + x[14] + x[15] + x[16]
    for i in range(3):
        gyro[i] = x[10 + i] + gs * rand_normal(rng)
        # R^T f_contact / m, plus the thrust along body z
        fb = R[0, i] * contact_force[0] + R[1, i] * contact_force[1] + R[2, i] * contact_force[2]
        accel[i] = fb / mass + acs * rand_normal(rng)
    accel[2] += thrust / mass
