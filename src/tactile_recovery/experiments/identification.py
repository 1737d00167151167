"""Identification of the impulse model's restitution ``e`` and friction ``mu`` (paper section 3).

The paper estimates ``e`` and ``mu`` "by least squares on a dataset of pre- and
post-collision velocities during unactuated impacts". This module makes such a dataset
with the compliant simulator (:func:`generate_collisions`), stores and reads it as Parquet
(:func:`write_parquet`, :func:`read_collisions`) and fits the two numbers
(:func:`identify`). Docs: ``docs/identification.md``.

Dataset columns (one row per collision; all float64 unless noted; world frame, SI units):

=====================  ============================================================
``trial``              int64, the trial index ``k`` the row came from
``v_pre_x/y/z``        velocity of the centre of mass before the contact, m/s
``w_pre_x/y/z``        angular velocity before the contact, **world** frame, rad/s
``q_w/q_x/q_y/q_z``    attitude before the contact (body -> world, scalar first)
``v_post_x/y/z``       velocity after the contact, m/s
``w_post_x/y/z``       angular velocity after the contact, world frame, rad/s
``touched``            uint16 bitmask of the vertices that touched: bit ``i`` = vertex ``i``
``speed``              impact speed, m/s (the generator's nominal ``|v|``)
``contact_duration``   s, length of the contact episode
=====================  ============================================================

Simulated data also carry ``elapsed`` (s, from the pre-state to the post-state); it is
optional and, when present, :func:`identify` removes gravity's share ``g * elapsed`` of the
velocity change (gravity acts during the contact, the impulse model knows nothing of it).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..contact.model import ContactParams
from ..errors import ConfigError
from ..estimation.impulse import IMPULSE_MODELS, impulse_batch
from ..math3d import GRAVITY, quat_from_euler, rotmat
from ..vehicle.dynamics import OMEGA, QUAT
from ..vehicle.params import VehicleParams

_XYZ = ("x", "y", "z")
_STATE_COLUMNS = (
    [f"v_pre_{a}" for a in _XYZ] + [f"w_pre_{a}" for a in _XYZ]
    + ["q_w", "q_x", "q_y", "q_z"]
    + [f"v_post_{a}" for a in _XYZ] + [f"w_post_{a}" for a in _XYZ]
)
#: The columns every dataset must have, in file order.
COLUMNS = ("trial", *_STATE_COLUMNS, "touched", "speed", "contact_duration")
#: Columns a dataset may have in addition.
OPTIONAL_COLUMNS = ("elapsed",)

#: Distance of the shell from the wall at the start of each trial, m.
START_GAP = 0.005


def _random_quaternion(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _cone_direction(rng: np.random.Generator, half_angle: float) -> np.ndarray:
    """A unit vector uniform on the spherical cap of ``half_angle`` (rad) around +x."""
    c = rng.uniform(math.cos(half_angle), 1.0)
    s = math.sqrt(max(0.0, 1.0 - c * c))
    phi = rng.uniform(0.0, 2.0 * math.pi)
    return np.array([c, s * math.cos(phi), s * math.sin(phi)])


def generate_collisions(n: int, seed: int = 0, speeds=(1.0, 8.0),
                        vehicle: VehicleParams | None = None,
                        contact: ContactParams | None = None,
                        cone_deg: float = 30.0, spin_std: float = 3.0,
                        attitude_deg: float | None = 10.0) -> dict:
    """Simulate ``n`` randomised unactuated wall impacts; return the dataset's columns.

    The wall is the plane ``x = 0`` facing ``-x``; no ground. Trial ``k`` draws from
    ``np.random.default_rng([seed, k])``: the impact speed uniform in ``speeds``, the
    approach direction uniform on the cap within ``cone_deg`` of the wall normal, the
    attitude (roll, pitch and yaw each uniform in ``+-attitude_deg``; ``None``: a uniform
    random rotation) and a body spin with ``N(0, spin_std)`` rad/s per axis. Each trial
    starts with its closest vertex ``START_GAP`` from the wall. All trials run in one batch
    at a 2 kHz physics step, every step logged.

    The attitude spread matters: the impulse model assumes the surface normal lies along
    the touched vertex's rod, which holds for a near-level shell hitting a wall but not for
    a random one (the fitted ``e`` falls from 0.78 level to 0 for uniform attitudes;
    ``docs/identification.md``). The default, +-10 deg, is near-level flight.

    Pre-state: the row before the first row with contact; post-state: the row after the
    last row of the first contact episode (first run of consecutive contact rows);
    ``touched``: the vertices in contact during that episode. Trials whose contact never
    began, began in the first row or did not end inside the window are dropped, so fewer
    than ``n`` rows may come back (their ``trial`` says which ones).
    """
    from ..simulation.simulator import SimOptions, hover_state, simulate
    from ..world.obstacles import HalfSpace, World

    vehicle = vehicle or VehicleParams()
    n = int(n)
    if n < 1:
        raise ValueError(f"n: must be >= 1, got {n}")
    lo, hi = (float(s) for s in speeds)
    if not (0.0 < lo <= hi and math.isfinite(hi)):
        raise ValueError(f"speeds: need 0 < min <= max, got ({lo:g}, {hi:g})")
    if vehicle.n_vertices > 16:
        raise ValueError(f"vehicle.vertices: {vehicle.n_vertices} vertices do not fit a uint16 mask")
    half = math.radians(cone_deg)
    x0 = np.empty((n, 17))
    speed = np.empty(n)
    for k in range(n):
        rng = np.random.default_rng([seed, k])
        speed[k] = rng.uniform(lo, hi)
        direction = _cone_direction(rng, half)
        if attitude_deg is None:
            q = _random_quaternion(rng)
        else:
            roll, pitch, yaw = np.radians(rng.uniform(-attitude_deg, attitude_deg, size=3))
            q = quat_from_euler(roll, pitch, yaw)
        omega = rng.normal(0.0, spin_std, size=3)
        reach = (rotmat(q) @ vehicle.vertices.T)[0].max()  # the vertex closest to the wall
        x = hover_state(vehicle, [-reach - START_GAP, 0.0, 0.0], velocity=speed[k] * direction)
        x[QUAT] = q
        x[OMEGA] = omega
        x0[k] = x
    h = 0.0005
    v_normal = lo * math.cos(half)
    duration = 0.08 + 3 * START_GAP / v_normal
    opts = SimOptions(dt=h, substeps=1, log_rate=1.0 / h, duration=duration,
                      end_on_ground_contact=False,
                      bounds=np.array([[-100.0, -100.0, -100.0], [100.0, 100.0, 100.0]]))
    world = World([HalfSpace([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0])], ground=False)
    log = simulate(x0, np.zeros(7), vehicle, world, contact=contact, options=opts, actuated=False)
    return _collisions_from_log(log, speed, h)


def _collisions_from_log(log, speed: np.ndarray, h: float) -> dict:
    """The dataset rows of a log of unactuated impacts, one per trial that qualifies."""
    flags = log.contact_flags  # (T, B, V)
    touching = flags.any(axis=2)  # (T, B)
    T, B = touching.shape
    keep, pre, post, masks = [], [], [], []
    bits = (1 << np.arange(flags.shape[2])).astype(np.uint32)
    for b in range(B):
        rows = np.flatnonzero(touching[:, b])
        if rows.size == 0 or rows[0] == 0:
            continue
        first = rows[0]
        gaps = np.flatnonzero(np.diff(rows) > 1)
        last = rows[gaps[0]] if gaps.size else rows[-1]
        if last + 1 >= T:  # the contact had not ended inside the window
            continue
        if log.status[b] != 1 and log.t_end[b] <= log.time[last + 1]:  # ended early (bounds, NaN)
            continue
        touched = flags[first : last + 1, b].any(axis=0)
        keep.append(b)
        pre.append(first - 1)
        post.append(last + 1)
        masks.append(int(bits[touched].sum()))
    keep = np.asarray(keep, dtype=np.int64)
    pre = np.asarray(pre, dtype=np.int64)
    post = np.asarray(post, dtype=np.int64)
    q_pre = log.quaternion[pre, keep]
    q_post = log.quaternion[post, keep]
    w_pre = np.einsum("bij,bj->bi", rotmat(q_pre), log.omega[pre, keep])
    w_post = np.einsum("bij,bj->bi", rotmat(q_post), log.omega[post, keep])
    v_pre = log.velocity[pre, keep]
    v_post = log.velocity[post, keep]
    cols = {"trial": keep}
    for i, a in enumerate(_XYZ):
        cols[f"v_pre_{a}"] = v_pre[:, i].copy()
    for i, a in enumerate(_XYZ):
        cols[f"w_pre_{a}"] = w_pre[:, i].copy()
    for i, a in enumerate("wxyz"):
        cols[f"q_{a}"] = q_pre[:, i].copy()
    for i, a in enumerate(_XYZ):
        cols[f"v_post_{a}"] = v_post[:, i].copy()
    for i, a in enumerate(_XYZ):
        cols[f"w_post_{a}"] = w_post[:, i].copy()
    cols["touched"] = np.asarray(masks, dtype=np.uint16)
    cols["speed"] = speed[keep].astype(float)
    cols["contact_duration"] = (post - pre - 1) * h
    cols["elapsed"] = log.time[post] - log.time[pre]
    return cols


# Parquet ------------------------------------------------------------------------------------


def write_parquet(columns: dict, path, metadata: dict | None = None) -> Path:
    """Write the dataset ``columns`` (a dict of equal-length 1-D arrays) to a Parquet file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = [c for c in COLUMNS if c in columns] + [c for c in columns if c not in COLUMNS]
    table = pa.table({c: np.asarray(columns[c]) for c in names})
    if metadata:
        table = table.replace_schema_metadata({str(k): str(v) for k, v in metadata.items()})
    path = Path(path)
    pq.write_table(table, path)
    return path


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def read_collisions(path) -> dict:
    """Read and check a dataset written by :func:`write_parquet` (or by your own tools).

    Raises :class:`~tactile_recovery.errors.ConfigError` with one line naming
    the file (and the column) when the file is missing, is not Parquet, lacks a column of
    :data:`COLUMNS`, has a non-numeric column, is empty, or holds NaN/inf.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a readable Parquet file ({_one_line(exc)})") from None
    if table.num_rows == 0:
        raise ConfigError(f"{path}: no rows")
    present = set(table.column_names)
    out = {}
    for name in (*COLUMNS, *OPTIONAL_COLUMNS):
        if name not in present:
            if name in OPTIONAL_COLUMNS:
                continue
            raise ConfigError(f"{path}: column {name!r} is missing")
        col = table.column(name)
        if not (pa.types.is_integer(col.type) or pa.types.is_floating(col.type)):
            raise ConfigError(f"{path}: column {name!r}: expected numbers, got {col.type}")
        if col.null_count:
            raise ConfigError(f"{path}: column {name!r}: {col.null_count} missing value(s)")
        a = col.to_numpy()
        if name in ("trial", "touched"):
            if not pa.types.is_integer(col.type):
                raise ConfigError(f"{path}: column {name!r}: expected integers, got {col.type}")
            if name == "touched" and (a.min() < 0 or a.max() > 0xFFFF):
                raise ConfigError(f"{path}: column 'touched': a bitmask must be in [0, 65535]")
            a = a.astype(np.uint16 if name == "touched" else np.int64)
        else:
            a = a.astype(float)
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                raise ConfigError(f"{path}: column {name!r}: NaN or inf in row {int(bad[0])}")
        out[name] = a
    qn = np.sqrt(sum(out[f"q_{a}"] ** 2 for a in "wxyz"))
    bad = np.flatnonzero(qn < 1e-9)
    if bad.size:
        raise ConfigError(f"{path}: columns 'q_w'..'q_z': zero quaternion in row {int(bad[0])}")
    return out


# The fit ------------------------------------------------------------------------------------


def _stack(columns: dict, prefix: str, axes=_XYZ) -> np.ndarray:
    return np.column_stack([np.asarray(columns[f"{prefix}{a}"], dtype=float) for a in axes])


def touched_mask(touched, n_vertices: int) -> np.ndarray:
    """``(n, V)`` bool from the uint16 bitmasks: entry ``[k, i]`` is bit ``i`` of row ``k``."""
    t = np.asarray(touched).astype(np.int64)
    return ((t[:, None] >> np.arange(n_vertices)) & 1).astype(bool)


def identify(columns: dict, vehicle: VehicleParams | None = None, model: str = "simultaneous",
             e0: float = 0.8, mu0: float = 0.1, gravity: bool = True) -> dict:
    """Least-squares fit of ``e`` in [0, 1] and ``mu`` in [0, 2] to a collision dataset.

    Residual per collision (6 entries): ``v_pre + dv - v_post`` (m/s) and
    ``L (w_pre + dw - w_post)`` with ``L`` = the shell radius (m, 0.123 for the default
    shell), so a body-rate error counts as the speed error it makes at a vertex; ``dv``,
    ``dw`` are :func:`~tactile_recovery.estimation.impulse.impulse_batch`'s prediction for
    ``(e, mu, model)``. With ``gravity`` and an ``elapsed`` column, gravity's
    ``g * elapsed`` is added to the predicted ``v_z``.

    The fit starts from ``(e0, mu0)`` and from ``e0`` with a few other ``mu`` and keeps the
    lowest cost. Returns ``e``, ``mu``, ``e_sd``, ``mu_sd`` (from ``(J^T J)^-1 s^2``, ``s^2`` the residual
    variance), ``rms_v`` (m/s) and ``rms_w`` (rad/s) (root mean square over collisions of
    the norm of the velocity / world angular velocity error at the fit), ``rms_v_null`` and
    ``rms_w_null`` (the same for a prediction of "no change"), ``n``, ``model``,
    ``length_scale``, ``success`` and ``message``.
    """
    from scipy.optimize import least_squares

    if model not in IMPULSE_MODELS:
        raise ValueError(f"model: {model!r} is not one of {list(IMPULSE_MODELS)}")
    vehicle = vehicle or VehicleParams()
    v_pre = _stack(columns, "v_pre_")
    w_pre = _stack(columns, "w_pre_")
    v_post = _stack(columns, "v_post_")
    w_post = _stack(columns, "w_post_")
    q = _stack(columns, "q_", "wxyz")
    q = q / np.linalg.norm(q, axis=1)[:, None]
    n = v_pre.shape[0]
    if n < 2:
        raise ValueError(f"need at least 2 collisions to fit e and mu, got {n}")
    active = touched_mask(columns["touched"], vehicle.n_vertices)
    dv_g = np.zeros_like(v_pre)
    if gravity and "elapsed" in columns:
        dv_g[:, 2] = -GRAVITY * np.asarray(columns["elapsed"], dtype=float)
    L = vehicle.shell_radius

    def errors(p):
        dv, dw = impulse_batch(v_pre, w_pre, q, active, vehicle, p[0], p[1], model)
        return v_pre + dv + dv_g - v_post, w_pre + dw - w_post

    def residual(p):
        ev, ew = errors(p)
        return np.concatenate([ev, L * ew], axis=1).ravel()

    # The residual is flat in mu where friction is capped (the slip stops) at every touch, so
    # a start with too large a mu can stall there: start from a few mu and keep the best.
    sol = None
    for m0 in dict.fromkeys([float(mu0), 0.0, 0.05, 0.2, 0.5]):
        x0 = np.clip([e0, m0], [0.0, 0.0], [1.0, 2.0])
        s = least_squares(residual, x0, bounds=([0.0, 0.0], [1.0, 2.0]), x_scale=[0.1, 0.1],
                          diff_step=1e-4, method="trf")
        if sol is None or s.cost < sol.cost - 1e-12 * max(sol.cost, 1.0):
            sol = s
    J = sol.jac
    dof = max(sol.fun.size - 2, 1)
    s2 = float(sol.fun @ sol.fun) / dof
    try:
        cov = np.linalg.inv(J.T @ J) * s2
        sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        sd = np.full(2, np.inf)
    ev, ew = errors(sol.x)

    def rms(a):
        return float(np.sqrt(np.mean(np.sum(a * a, axis=1))))

    return {
        "e": float(sol.x[0]),
        "mu": float(sol.x[1]),
        "e_sd": float(sd[0]),
        "mu_sd": float(sd[1]),
        "rms_v": rms(ev),
        "rms_w": rms(ew),
        "rms_v_null": rms(v_pre + dv_g - v_post),
        "rms_w_null": rms(w_pre - w_post),
        "n": int(n),
        "model": model,
        "length_scale": float(L),
        "success": bool(sol.success),
        "message": str(sol.message),
    }
