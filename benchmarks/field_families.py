"""Scene families of our own for the path field: is the default "not tuned to the shipped scenes"?

    .venv/bin/python benchmarks/field_families.py [--trials 100] [--quick]
        [--models clearance,paper] [--only NAME,GROUP,...] [--layouts K] [--json OUT.json]

The shipped path scenarios (fig6-ellipse, fig6-concave, fig8-prototype) are one ellipse,
one line into a cup and one lab ellipse. This benchmark flies a second set of scenes that
none of the field's defaults were chosen on, with the *same* defaults: in ``[field]`` only
``speed`` (and ``model``) is set -- no gain, length, sample count or option -- the
``tactile`` preset, the reflex of the shipped path scenarios (``after = "resume"``,
``level_retreat = true``, ``min_height = 0.5``), ``reference.max_known`` at its default
(32), take-off from the path's start jittered in a 50 cm cube, ``end_on_ground_contact``,
``log_rate = 50``. Each family is flown with ``field.model = "clearance"`` (the default)
and ``"paper"`` (Eqs. 12-18 as printed) on the *same* layouts and trial seeds (paired).

Families (poles: vertical cylinders 3 m tall standing on the ground; flight at 1.5 m):

* **poles-dD-rR** (9 families: density D = 0.05, 0.15, 0.3 poles per m^2 x radius R =
  0.05, 0.1, 0.2 m): a closed spline through 6 random waypoints (a ring of radius 4.5-8 m,
  anisotropic, about 30-50 m long, tightest turn >= 2.5 m radius), 2 laps at 3 m/s; poles
  scattered uniformly (no overlaps) in the band within 3 m of the path, at density D over
  the band's area, none within 2.5 m of the take-off point, plus 2 placed on the path
  (offset +-0.1 m) so every layout has some (the scatter puts more there by chance).
* **path shapes** (4 m/s unless said, 3 poles of 0.1 m on the path and 3 near it, 0.5-1.5
  m to either side, at random stratified places along the path; 2 laps when closed):
  ``spline`` (a closed spline through 6-8 random waypoints), ``lissajous-8`` (the planar
  figure eight x = A cos 2 pi tau, y = B sin 4 pi tau, A 8-10 m, B 3-4 m, closed: it
  crosses itself, 3 m/s), ``line-long`` (60 m straight, 4 on + 4 near), ``ellipse-small``
  (3 m x 2 m at 1.5 m/s -- at 4 m/s its 0.67 m turns would need 24 m/s^2 --, 1 on + 1
  near), ``ellipse-large`` (20 m x 12 m).
* **speed-V** (V = 1, 2, 4, 6 m/s): one ellipse of 18 m x 14 m (tightest turn 5.4 m,
  6.6 m/s^2 at 6 m/s), random yaw, 3 on + 3 near poles of 0.1 m, 2 laps.
* **wall-line**: a 24 m line at 4 m/s across which stands a wall (box 0.1 m thick, 4 m
  wide, 3 m tall, from the ground) 10-14 m along, its centre up to 1 m to the side and
  turned up to 30 deg from square.
* **cube-curve**: an ellipse of 12 m x 7 m at 3 m/s, 2 laps, a 1 m cube centred on the
  path (+-0.2 m) at the far end of the major axis (the tightest turn, 2 m radius).

Randomisation: each family draws ``--layouts`` layouts (default: trials / 5, at most 20;
the path where the family randomises it, and the obstacles) from a fixed seed per family
and layout, and flies ``trials / layouts`` trials of each (take-off jitter and the
simulator's per-trial noise differ between them). No obstacle ``jitter`` is used: the
layouts are the randomisation. The same layouts and scenario seeds are flown with both
models. Duration per layout: path length / speed x laps + 4 s per obstacle on the path
(axis within R + shell radius + 0.15 m of it; the wall counts 3, the cube 1) + 5 s.

Per family and model the table gives: success (no ground contact, ran to the end, path
completed), no ground contact, path completed, recollision-free, mean collisions, mean
time to complete (completed trials only), wall time (that model's flights and metrics);
then per row the failure causes (``benchmarks/fig6_anatomy.py``'s classification), how
many ground contacts came with the body spinning above 15 rad/s about z in its last 0.5 s
(a glancing pole impact spins the shell up; "ground, no impact in the 2 s before" is
mostly that: a tumble 2-3 s after the impact), non-finite trials and trials whose known
points filled ``max_known``. The figures come from ``metrics.path_records``, which tracks
each logged position's nearest point from the previous row's (so a self-crossing path is
scored along the branch flown); the extra ``(tracked)`` row of the self-crossing
``lissajous-8`` is an independent check of that (:func:`tracked_laps`, written before
``path_records`` tracked; the JSON counts the trials where the two disagree).
``--json OUT`` writes all figures, per layout and per trial as well, and the git state
(HEAD, modified library files and their hashes).

Default run: 100 trials per family, 20 families x 2 models = 4,000 trials, about 10
minutes on a 2-core machine (all 20 families kept; ``--only`` picks families or groups:
poles, shapes, speeds, blocks); ``--quick`` flies 10 trials per family (about a minute).

Measured: see README
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fig6_anatomy import anatomy

from tactile_recovery.experiments.metrics import path_records
from tactile_recovery.experiments.scenario import scenario_from_dict
from tactile_recovery.planning.paths import PATH_TYPES
from tactile_recovery.vehicle.params import VehicleParams

SHELL = float(VehicleParams().shell_radius)
Z = 1.5  # flight altitude, m
POLE_LENGTH = 3.0  # poles stand on the ground: centre at 1.5 m
MAX_ACCEL = 8.0  # the field's default turn limit (field.max_accel), for the path checks
BASE_SEED = 20261217
MODELS = ("clearance", "paper")


# --- geometry ----------------------------------------------------------------------------
class Geo:
    """Dense samples of a path: points, unit tangents, horizontal left normals, arc length,
    the tightest turn's radius."""

    def __init__(self, kind: str, kw: dict, n: int = 4000):
        self.path = PATH_TYPES[kind](**kw)
        tau = np.linspace(0.0, 1.0, n)
        h, d1, d2 = self.path.evaluate(tau)
        self.tau, self.p = tau, h
        sp = np.linalg.norm(d1, axis=1)
        self.t = d1 / sp[:, None]
        nl = np.stack([-self.t[:, 1], self.t[:, 0], np.zeros(n)], axis=1)
        self.n = nl / np.maximum(np.linalg.norm(nl, axis=1), 1e-12)[:, None]
        self.s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(h, axis=0), axis=1))])
        self.length = float(self.s[-1])
        curv = np.linalg.norm(np.cross(d1, d2), axis=1) / sp ** 3
        self.min_radius = float(1.0 / curv.max()) if curv.max() > 1e-9 else math.inf
        self.closed = bool(self.path.closed)
        self._tree = None

    def dist(self, pts) -> np.ndarray:
        """Horizontal distance of each point (N, 2 or 3) to the path."""
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.p[:, :2])
        pts = np.atleast_2d(np.asarray(pts, dtype=float))[:, :2]
        return self._tree.query(pts)[0]

    def at_arc(self, s: float) -> int:
        return int(np.clip(np.searchsorted(self.s, s), 0, self.tau.size - 1))

    def start_yaw_deg(self) -> float:
        return math.degrees(math.atan2(self.t[0, 1], self.t[0, 0]))


def _pole(xy, radius: float) -> dict:
    return {"type": "cylinder", "center": [float(xy[0]), float(xy[1]), POLE_LENGTH / 2],
            "radius": float(radius), "length": POLE_LENGTH}


def _stratified_arcs(rng, geo: Geo, n: int, lo: float = 0.1, hi: float = 0.92) -> list[float]:
    """``n`` arc positions, one in the middle half of each of ``n`` equal stretches of
    [lo, hi] of the path's length (never at the take-off point)."""
    edges = np.linspace(lo, hi, n + 1) * geo.length
    w = np.diff(edges)
    return [float(edges[k] + w[k] * rng.uniform(0.25, 0.75)) for k in range(n)]


def poles_on_and_near(rng, geo: Geo, n_on: int, n_near: int, radius: float = 0.1,
                      near=(0.5, 1.5)) -> list[dict]:
    """``n_on`` poles on the path (+-0.1 m) and ``n_near`` beside it (``near`` m to either
    side, kept ``near[0]`` clear of every part of the path), interleaved along it."""
    arcs = _stratified_arcs(rng, geo, n_on + n_near)
    kinds = ["on"] * n_on + ["near"] * n_near
    order = np.argsort(rng.permutation(len(kinds)))  # interleave at random
    kinds = [kinds[i] for i in order]
    out = []
    for s, kind in zip(arcs, kinds):
        i = geo.at_arc(s)
        for _ in range(200):
            if kind == "on":
                off = rng.uniform(-0.1, 0.1)
            else:
                off = rng.choice([-1.0, 1.0]) * rng.uniform(*near)
            xy = geo.p[i, :2] + off * geo.n[i, :2]
            if kind == "on" or geo.dist(xy)[0] >= near[0] - 1e-6:
                break
        out.append(_pole(xy, radius))
    return out


def pole_field(rng, geo: Geo, density: float, radius: float, band: float = 3.0,
               keep_clear: float = 2.5, n_on: int = 2) -> list[dict]:
    """Poles at ``density`` per m^2 uniformly in the band within ``band`` m of the path (no
    overlaps, none within ``keep_clear`` of the take-off), plus ``n_on`` on the path."""
    lo = geo.p[:, :2].min(axis=0) - band
    hi = geo.p[:, :2].max(axis=0) + band
    box = float(np.prod(hi - lo))
    probe = rng.uniform(lo, hi, size=(4000, 2))
    area = box * float(np.mean(geo.dist(probe) <= band))  # the band's area, overlaps once
    start = geo.p[0, :2]
    poles = [np.asarray(p["center"][:2]) for p in poles_on_and_near(rng, geo, n_on, 0, radius)]
    target = round(density * area) + n_on
    gap = 2.0 * radius + 0.05
    for _ in range(50):  # candidates in batches, kept in draw order when they fit
        if len(poles) >= target:
            break
        cand = rng.uniform(lo, hi, size=(2000, 2))
        ok = (np.linalg.norm(cand - start, axis=1) >= keep_clear) & (geo.dist(cand) <= band)
        for xy in cand[ok]:
            if len(poles) >= target:
                break
            if not poles or np.min(np.linalg.norm(np.asarray(poles) - xy, axis=1)) >= gap:
                poles.append(xy)
    return [_pole(xy, radius) for xy in poles]


def random_closed_spline(rng, n_pts=(6, 6), ring=(4.5, 8.0), min_radius: float = 2.5):
    """A closed spline through random waypoints on a ring (angles jittered, radii random,
    stretched), redrawn until its tightest turn is at least ``min_radius``."""
    for _ in range(1000):
        n = int(rng.integers(n_pts[0], n_pts[1] + 1))
        ang = 2 * math.pi * (np.arange(n) + rng.uniform(-0.25, 0.25, n)) / n + rng.uniform(0, 2 * math.pi)
        rad = rng.uniform(*ring, n)
        sx, sy = rng.uniform(0.8, 1.25, 2)
        wp = np.stack([sx * rad * np.cos(ang), sy * rad * np.sin(ang), np.full(n, Z)], axis=1)
        kw = {"waypoints": wp.tolist(), "closed": True}
        geo = Geo("spline", kw)
        if geo.min_radius >= min_radius:
            return kw, geo
    raise RuntimeError("no closed spline with a wide enough turn")


# --- families ----------------------------------------------------------------------------
def base(name: str, kind: str, kw: dict, geo: Geo, speed: float, obstacles: list[dict],
         n_on_path: float, laps: int = 2) -> dict:
    """A scenario dict with the shipped path scenarios' settings and the field's defaults."""
    laps = laps if geo.closed else 1
    duration = geo.length / speed * laps + 4.0 * n_on_path + 5.0
    d = {
        "name": name,
        "preset": "tactile",
        "sim": {"duration": round(duration, 1), "log_rate": 50, "end_on_ground_contact": True},
        "initial": {"position": [float(x) for x in geo.p[0]],
                    "attitude_rpy_deg": [0.0, 0.0, geo.start_yaw_deg()],
                    "position_jitter": [0.25, 0.25, 0.25]},
        "reference": {"type": "path"},
        "path": {"type": kind, **kw},
        "field": {"speed": float(speed)},
        "reflex": {"after": "resume", "level_retreat": True, "min_height": 0.5},
        "obstacles": obstacles,
    }
    if geo.closed:
        d["reference"]["laps"] = laps
    return d


def count_on_path(geo: Geo, obstacles: list[dict]) -> int:
    """Poles whose axis is within radius + shell + 0.15 m of the path."""
    poles = [o for o in obstacles if o["type"] == "cylinder"]
    if not poles:
        return 0
    xy = np.array([o["center"][:2] for o in poles])
    r = np.array([o["radius"] for o in poles])
    return int(np.sum(geo.dist(xy) < r + SHELL + 0.15))


def fam_poles(density: float, radius: float):
    def make(rng, name):
        kw, geo = random_closed_spline(rng)
        obs = pole_field(rng, geo, density, radius)
        n_on = count_on_path(geo, obs)
        return base(name, "spline", kw, geo, 3.0, obs, n_on), geo, n_on
    return make


def fam_spline(rng, name):
    kw, geo = random_closed_spline(rng, n_pts=(6, 8), ring=(4.0, 9.0), min_radius=2.5)
    obs = poles_on_and_near(rng, geo, 3, 3)
    n_on = count_on_path(geo, obs)
    return base(name, "spline", kw, geo, 4.0, obs, n_on), geo, n_on


def fam_lissajous(rng, name):
    a, b = rng.uniform(8.0, 10.0), rng.uniform(3.0, 4.0)
    kw = {"center": [0.0, 0.0, Z], "amplitude": [a, b, 0.0], "frequency": [1.0, 2.0, 0.0],
          "phase": [math.pi / 2, 0.0, 0.0]}  # x = A cos(2 pi tau), y = B sin(4 pi tau)
    geo = Geo("lissajous", kw)
    obs = poles_on_and_near(rng, geo, 3, 3)
    n_on = count_on_path(geo, obs)
    return base(name, "lissajous", kw, geo, 3.0, obs, n_on), geo, n_on


def fam_line(rng, name):
    kw = {"start": [0.0, 0.0, Z], "end": [60.0, 0.0, Z]}
    geo = Geo("line", kw)
    obs = poles_on_and_near(rng, geo, 4, 4)
    n_on = count_on_path(geo, obs)
    return base(name, "line", kw, geo, 4.0, obs, n_on), geo, n_on


def fam_ellipse(semi, speed, n_on, n_near, near=(0.5, 1.5)):
    def make(rng, name):
        kw = {"center": [0.0, 0.0, Z], "semi_axes": list(semi),
              "yaw_deg": float(rng.uniform(-180, 180))}
        geo = Geo("ellipse", kw)
        obs = poles_on_and_near(rng, geo, n_on, n_near, near=near)
        k = count_on_path(geo, obs)
        return base(name, "ellipse", kw, geo, speed, obs, k), geo, k
    return make


def fam_wall(rng, name):
    kw = {"start": [0.0, 0.0, Z], "end": [24.0, 0.0, Z]}
    geo = Geo("line", kw)
    wall = {"type": "box", "center": [float(rng.uniform(10.0, 14.0)), float(rng.uniform(-1, 1)), 1.5],
            "size": [0.1, 4.0, 3.0], "rotation_deg": [float(rng.uniform(-30, 30)), 0.0, 0.0]}
    return base(name, "line", kw, geo, 4.0, [wall], 3), geo, 1


def fam_cube(rng, name):
    kw = {"center": [0.0, 0.0, Z], "semi_axes": [6.0, 3.5], "yaw_deg": float(rng.uniform(-180, 180))}
    geo = Geo("ellipse", kw)
    i = geo.at_arc(0.5 * geo.length)  # the far end of the major axis
    off = rng.uniform(-0.2, 0.2, 2)
    cube = {"type": "box", "center": [float(geo.p[i, 0] + off[0]), float(geo.p[i, 1] + off[1]), Z],
            "size": [1.0, 1.0, 1.0], "rotation_deg": [float(rng.uniform(0, 90)), 0.0, 0.0]}
    return base(name, "ellipse", kw, geo, 3.0, [cube], 1), geo, 1


def families() -> dict:
    """name -> (group, maker(rng, name) -> (scenario dict, Geo, obstacles on the path))."""
    out = {}
    for dens in (0.05, 0.15, 0.3):
        for r in (0.05, 0.1, 0.2):
            out[f"poles-d{dens:g}-r{r:g}"] = ("poles", fam_poles(dens, r))
    out["spline"] = ("shapes", fam_spline)
    out["lissajous-8"] = ("shapes", fam_lissajous)
    out["line-long"] = ("shapes", fam_line)
    out["ellipse-small"] = ("shapes", fam_ellipse((1.5, 1.0), 1.5, 1, 1, near=(0.5, 0.8)))
    out["ellipse-large"] = ("shapes", fam_ellipse((10.0, 6.0), 4.0, 3, 3))
    for v in (1, 2, 4, 6):
        out[f"speed-{v}"] = ("speeds", fam_ellipse((9.0, 7.0), float(v), 3, 3))
    out["wall-line"] = ("blocks", fam_wall)
    out["cube-curve"] = ("blocks", fam_cube)
    return out


def tracked_laps(geo: Geo, pos: np.ndarray, window: float = 0.03, slack: float = 0.5,
                 n: int = 2000) -> np.ndarray:
    """Laps along a closed path per log row, the nearest point *followed* from row to row
    (searched within ``window`` of tau around the previous one; the global nearest only when
    it is ``slack`` m nearer). ``metrics.path_progress`` takes the global nearest point of
    each row on its own, which on a path that crosses itself jumps between the branches at
    the crossing (0.5 of a lap, unwrapped either way), so its laps are wrong there."""
    idx = np.linspace(0, geo.tau.size - 1, n + 1).astype(int)[:-1]
    P = geo.p[idx]
    d2 = (pos ** 2).sum(1)[:, None] + (P ** 2).sum(1)[None, :] - 2.0 * pos @ P.T
    D = np.sqrt(np.maximum(d2, 0.0))
    w = max(1, int(window * n))
    offs = np.arange(-w, w + 1)
    out = np.empty(pos.shape[0])
    prev = int(np.argmin(D[0]))
    out[0] = 0.0
    unw = 0.0
    for k in range(1, pos.shape[0]):
        row = D[k]
        loc = (prev + offs) % n
        il = int(loc[np.argmin(row[loc])])
        ig = int(np.argmin(row))
        i = il if row[il] <= row[ig] + slack else ig
        step = (i - prev) / n
        step -= round(step)
        unw += step
        out[k] = unw
        prev = i
    return out


def tracked_completion(log, geo: Geo, laps: int) -> list[tuple[bool, float]]:
    """Per trial (completed ``laps`` laps before it ended, time it did) by :func:`tracked_laps`."""
    from tactile_recovery.experiments.metrics import alive_rows

    out = []
    for b in range(log.n_trials):
        prog = tracked_laps(geo, log.position[:, b])
        done = np.flatnonzero((prog >= laps) & alive_rows(log, b))
        out.append((bool(done.size), float(log.time[done[0]]) if done.size else math.nan))
    return out


#: Families whose path crosses itself: completion is also measured by :func:`tracked_laps`.
CROSSING = {"lissajous-8"}


#: A ground contact with the body spinning faster than this about its z axis (rad/s, peak
#: of the last 0.5 s) is counted as a spin-up tumble (impacts on a pole's side spin the shell).
SPIN = 15.0


def _end_spin(log) -> list[tuple[float, float | None]]:
    """Per trial: the peak |body z rate| of its last 0.5 s, and the time from its last
    obstacle impact to its end (None without an impact)."""
    from tactile_recovery.experiments.metrics import collision_onsets

    out = []
    for b in range(log.n_trials):
        te = float(log.t_end[b])
        sel = (log.time >= te - 0.5) & (log.time < te)
        w = float(np.abs(log.omega[sel, b, 2]).max()) if sel.any() else 0.0
        on = collision_onsets(log, b)
        out.append((w, float(te - log.time[on[-1]]) if on.size else None))
    return out


# --- flying ------------------------------------------------------------------------------
def _split(n: int, k: int) -> list[int]:
    return [n // k + (1 if i < n % k else 0) for i in range(k)]


def _rate(recs, key) -> float:
    return float(np.mean([bool(r[key]) for r in recs])) if recs else math.nan


def _mean(vals) -> float:
    v = [float(x) for x in vals if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


def fly_family(name: str, maker, trials: int, layouts: int, models) -> dict:
    fam_seed = zlib.crc32(name.encode())
    counts = [c for c in _split(trials, layouts) if c > 0]
    built = []
    for k, n in enumerate(counts):
        rng = np.random.default_rng([BASE_SEED, fam_seed, k])
        d, geo, n_on = maker(rng, f"{name}-{k}")
        d["trials"], d["seed"] = n, int((fam_seed * 1000 + k) % (2 ** 62))
        built.append((d, geo, n_on, n))
    info = {
        "layouts": len(built),
        "trials": trials,
        "speed": built[0][0]["field"]["speed"],
        "path_type": built[0][0]["path"]["type"],
        "laps": built[0][0]["reference"].get("laps", 1),
        "path_length_m": [round(g.length, 2) for _, g, _, _ in built],
        "min_turn_radius_m": [round(g.min_radius, 2) for _, g, _, _ in built],
        "obstacles": [len(d["obstacles"]) for d, _, _, _ in built],
        "on_path": [k for _, _, k, _ in built],
        "duration_s": [d["sim"]["duration"] for d, _, _, _ in built],
    }
    res = {"info": info, "models": {}}
    for model in models:
        t0 = time.perf_counter()
        recs_all, causes, per_layout = [], {}, []
        n_nonfinite = n_full = 0
        for k, (d, geo, n_on, n) in enumerate(built):
            dd = json.loads(json.dumps(d))
            dd["field"]["model"] = model
            sc = scenario_from_dict(dd, dd["name"])
            log = sc.run(n)
            recs = path_records(log, sc)
            rows = anatomy(log, sc, recs)
            tracked = (tracked_completion(log, geo, int(sc.reference.get("laps", 1)))
                       if name in CROSSING else [(None, None)] * len(recs))
            max_known = int(sc.reference.get("max_known", 32))
            n_full += int(np.sum(log.n_known >= max_known))
            n_nonfinite += int(np.sum([r["status"] == "non_finite" for r in recs]))
            spin = _end_spin(log)
            for r, a, (tc, tt), (w_end, since) in zip(recs, rows, tracked, spin):
                causes[a["cause"]] = causes.get(a["cause"], 0) + 1
                recs_all.append({"layout": k, "trial": int(r["trial"]) if "trial" in r else a["trial"],
                                 "cause": a["cause"], "status": r["status"],
                                 "success": bool(r["success"]),
                                 "success_paper": bool(r["success_paper"]),
                                 "path_completed": bool(r["path_completed"]),
                                 "recollision_free": bool(r["recollision_free"]),
                                 "collisions": int(r["collisions"]),
                                 "collisions_known": int(r["collisions_known"]),
                                 "laps_flown": float(r["laps_flown"]),
                                 "time_to_complete": (None if not np.isfinite(r["time_to_complete"])
                                                      else float(r["time_to_complete"])),
                                 "n_known": int(log.n_known[a["trial"]]),
                                 "yaw_rate_at_end": w_end, "s_since_last_impact": since})
                if tc is not None:
                    recs_all[-1].update(
                        path_completed_tracked=tc,
                        success_tracked=bool(r["success_paper"] and tc),
                        time_to_complete_tracked=None if not np.isfinite(tt) else tt)
            per_layout.append({"layout": k, "trials": n, "success": _rate(recs, "success"),
                               "collisions": _mean([r["collisions"] for r in recs])})
        wall = time.perf_counter() - t0
        R = recs_all
        res["models"][model] = {
            "trials": len(R),
            "success": _rate(R, "success"),
            "no_ground_contact": _rate(R, "success_paper"),
            "path_completed": _rate(R, "path_completed"),
            "recollision_free": _rate(R, "recollision_free"),
            "mean_collisions": _mean([r["collisions"] for r in R]),
            "mean_collisions_known": _mean([r["collisions_known"] for r in R]),
            "mean_time_to_complete": _mean([r["time_to_complete"] for r in R]),
            "mean_laps_flown": _mean([r["laps_flown"] for r in R]),
            "causes": dict(sorted(causes.items(), key=lambda kv: -kv[1])),
            "non_finite": n_nonfinite,
            "ground_spinning": int(sum(r["status"] == "ground_contact"
                                       and r["yaw_rate_at_end"] > SPIN for r in R)),
            "known_points_full": n_full,
            "wall_s": wall,
            "per_layout": per_layout,
            "per_trial": R,
        }
        if name in CROSSING:
            res["models"][model]["tracked"] = {
                "success": _rate(R, "success_tracked"),
                "path_completed": _rate(R, "path_completed_tracked"),
                "mean_time_to_complete": _mean([r["time_to_complete_tracked"] for r in R]),
                "disagree_with_path_records": int(sum(r["path_completed"] != r["path_completed_tracked"]
                                                      for r in R))}
    return res


def _pct(x) -> str:
    return "  -" if not np.isfinite(x) else f"{100 * x:3.0f}"


def _num(x, f="{:5.2f}") -> str:
    return "    -" if not np.isfinite(x) else f.format(x)


HEADER = (f"{'family':<20} {'model':<9} {'n':>4} {'succ%':>5} {'noGnd%':>6} {'compl%':>6} "
          f"{'reColFree%':>10} {'coll':>5} {'t_compl':>7} {'wall_s':>6}")

SHORT = {"success": "ok", "timeout (path not completed)": "timeout",
         "ground, no impact in the 2 s before": "gnd-no-impact",
         "ground after banked impact (known obstacle)": "gnd-bank-known",
         "ground after banked impact (new obstacle)": "gnd-bank-new",
         "ground after level impact (known obstacle)": "gnd-level-known",
         "ground after level impact (new obstacle)": "gnd-level-new",
         "out of bounds": "oob", "non-finite": "nonfinite", "other": "other"}


def row(name, model, m) -> str:
    return (f"{name:<20} {model:<9} {m['trials']:>4} {_pct(m['success']):>5} "
            f"{_pct(m['no_ground_contact']):>6} {_pct(m['path_completed']):>6} "
            f"{_pct(m['recollision_free']):>10} {_num(m['mean_collisions']):>5} "
            f"{_num(m['mean_time_to_complete'], '{:7.1f}'):>7} {m['wall_s']:6.1f}")


def _git_state() -> dict:
    """HEAD and the library files that differ from it (the numbers depend on them)."""
    import subprocess

    def git(*args):
        try:
            return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=False,
                                  timeout=10).stdout.strip()
        except Exception:  # noqa: BLE001 - no git: no record
            return ""
    import hashlib

    modified = git("status", "--short", "--", "src").splitlines()
    sha = {}
    for line in modified:
        f = ROOT / line.split()[-1]
        if f.is_file():
            sha[line.split()[-1]] = hashlib.sha1(f.read_bytes()).hexdigest()[:12]
    return {"head": git("rev-parse", "HEAD"), "modified_src": modified,
            "modified_sha1": sha}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=100, help="trials per family and model")
    ap.add_argument("--quick", action="store_true", help="10 trials per family")
    ap.add_argument("--layouts", type=int, default=None,
                    help="layouts per family (default: trials / 5, at most 20)")
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--only", default="", help="comma-separated family names or groups")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    trials = 10 if a.quick else a.trials
    layouts = a.layouts or max(1, min(20, trials // 5))
    layouts = min(layouts, trials)
    models = [m.strip() for m in a.models.split(",") if m.strip()]
    fams = families()
    if a.only:
        want = {w.strip() for w in a.only.split(",")}
        fams = {k: v for k, v in fams.items() if k in want or v[0] in want}
    t_all = time.perf_counter()
    out = {"trials": trials, "layouts": layouts, "models": models, "git": _git_state(),
           "families": {}}
    g = out["git"]
    print(f"field families: {len(fams)} families x {models}, {trials} trials each "
          f"({layouts} layouts), field defaults except speed; git {g['head'][:10]}"
          + (f" + modified {', '.join(x.split()[-1] for x in g['modified_src'])}"
             if g["modified_src"] else ""))
    print(HEADER)
    for name, (group, maker) in fams.items():
        res = fly_family(name, maker, trials, layouts, models)
        res["group"] = group
        out["families"][name] = res
        for model in models:
            print(row(name, model, res["models"][model]), flush=True)
        for model in models:
            tr = res["models"][model].get("tracked")
            if tr:
                m = dict(res["models"][model], **{k: tr[k] for k in
                                                 ("success", "path_completed", "mean_time_to_complete")})
                print(row(name + " (tracked)", model, m), flush=True)
    wall = time.perf_counter() - t_all
    out["wall_s"] = wall
    print(f"\ntotal wall time {wall:.0f} s")
    print("\nfailure causes (fig6_anatomy classification), non-finite trials, known points full:")
    for name, res in out["families"].items():
        for model in models:
            m = res["models"][model]
            c = ", ".join(f"{SHORT.get(k, k)} {v}" for k, v in m["causes"].items())
            print(f"  {name:<20} {model:<9} {c}"
                  + (f"; ground contacts spinning > {SPIN:g} rad/s: {m['ground_spinning']}"
                     if m["ground_spinning"] else "")
                  + (f"; NON-FINITE {m['non_finite']}" if m["non_finite"] else "")
                  + (f"; max_known full {m['known_points_full']}" if m["known_points_full"] else ""))
    print("\nfamilies (per layout: path length m, tightest turn m, obstacles, on the path, duration s):")
    for name, res in out["families"].items():
        i = res["info"]
        print(f"  {name:<20} {i['path_type']} {i['speed']:g} m/s laps {i['laps']}: "
              f"length {min(i['path_length_m']):.0f}-{max(i['path_length_m']):.0f}, "
              f"turn >= {min(i['min_turn_radius_m']):.1f} m, obstacles "
              f"{min(i['obstacles'])}-{max(i['obstacles'])}, on path "
              f"{min(i['on_path'])}-{max(i['on_path'])}, duration "
              f"{min(i['duration_s']):.0f}-{max(i['duration_s']):.0f}")
    if a.json:
        from tactile_recovery.experiments.metrics import json_safe

        Path(a.json).write_text(json.dumps(json_safe(out), indent=1))
    return out


if __name__ == "__main__":
    main()
