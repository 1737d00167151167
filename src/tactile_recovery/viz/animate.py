"""Animations of one trial of a :class:`~tactile_recovery.simulation.SimLog`: GIF or MP4.

:func:`animate` draws, frame by frame with matplotlib's 3D axes (Agg, headless): the
tensegrity shell (rods, strings, the vertices lit red while they touch something), the
rotors, the obstacles, the path (or the line reference) and the contact points known to the
field, the trail of past positions and a time stamp. One figure is made and its artists
are updated for every frame. GIFs are written with Pillow (a matplotlib dependency), MP4s
with imageio-ffmpeg when it is installed (``pip install 'tactile-recovery[video]'``).

Frame ``k`` shows the simulation at ``start + k * speed / fps``; a vertex is lit when the
log has it in contact at any row since the previous frame, so contacts shorter than a
frame still show.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..math3d import rotmat
from ..vehicle.dynamics import POS, QUAT
from ..world.sdf import KIND_BOX, KIND_CYLINDER, KIND_HALFSPACE, KIND_SPHERE

DEFAULT_FPS = 20.0
DEFAULT_SIZE = (640, 480)
#: Most frames one animation may have (a GIF keeps every frame in memory while it is written).
MAX_FRAMES = 1200
SUFFIXES = (".gif", ".mp4")
CAMERAS = ("follow", "fit")
LIT_SOURCES = ("contact", "tactile")

#: Colours. Nothing but a lit vertex is drawn in saturated red.
LIT_COLOR = "#ff0000"
VERTEX_COLOR = "#303030"
ROD_COLOR = "#5b3b1c"
STRING_COLOR = "#8c8c8c"
ROTOR_COLOR = "#1f5fbf"
ARM_COLOR = "#202020"
TRAIL_COLOR = "#ff8c00"
PATH_COLOR = "#2b2b2b"
KNOWN_COLOR = "#8e24aa"
OBSTACLE_FACE = (0.62, 0.71, 0.79, 0.85)
OBSTACLE_EDGE = (0.30, 0.42, 0.50, 1.0)
GROUND_FACE = (0.95, 0.94, 0.90, 1.0)
GROUND_LINE = "#cfcabb"


def frame_count(start: float, end: float, fps: float, speed: float = 1.0) -> int:
    """Frames of an animation of the simulated window ``[start, end)`` s."""
    return max(1, int(round((end - start) * fps / speed)))


def animate(
    log,
    out_path,
    trial: int = 0,
    *,
    fps: float = DEFAULT_FPS,
    start: float | None = None,
    end: float | None = None,
    speed: float = 1.0,
    size: tuple[int, int] = DEFAULT_SIZE,
    camera: str = "follow",
    view: float = 1.2,
    trail: float = 3.0,
    lit: str = "contact",
    elev: float = 20.0,
    azim: float | None = None,
    title: str | None = None,
) -> Path:
    """Write an animation of trial ``trial`` of ``log`` (a :class:`SimLog` or the path of a
    saved one) to ``out_path`` (``.gif`` or ``.mp4``) and return the path.

    ``start``/``end``: the simulated window, s (default: the whole trial; ``end`` is
    clamped to the trial's end). ``speed``: simulated seconds per second of video (0.25 is
    four times slower than real time). The animation has
    :func:`frame_count` ``(start, end, fps, speed)`` frames of ``size = (width, height)``
    pixels. ``camera``: ``"follow"`` keeps the vehicle in the centre of a cube of ``view``
    m; ``"fit"`` holds a view of the whole window's flight. ``trail``: seconds of past
    positions drawn (``math.inf``: all). ``lit``: light a vertex on physical contact
    (``"contact"``, the log's ``contact_flags``) or on its touch sensor's signal
    (``"tactile"``). ``elev``/``azim``: camera angles, degrees (``azim`` by default looks
    along the window's direction of travel from behind and to the right). Bad arguments raise
    :class:`~tactile_recovery.errors.ConfigError` (a ``ValueError``).
    """
    from ..simulation.simulator import SimLog

    out = Path(out_path)
    suffix = out.suffix.lower()
    if suffix not in SUFFIXES:
        raise ConfigError(f"out: {out.name}: unknown format "
                          f"{repr(out.suffix) if out.suffix else '(no suffix)'} (allowed: .gif, .mp4)")
    if not out.parent.is_dir():
        raise ConfigError(f"out: folder {out.parent} does not exist")
    width, height = _check_size(size)
    if suffix == ".mp4":
        if width % 2 or height % 2:
            raise ConfigError(f"size: MP4 needs an even width and height, got {width}x{height}")
        _ffmpeg()  # fail before rendering
    if not isinstance(log, SimLog):
        log = load_log(log)
    _check_number("fps", fps, 1.0, 60.0)
    _check_number("speed", speed, 1e-3, 100.0)
    _check_number("view", view, 0.1, 1000.0)
    _check_number("elev", elev, -90.0, 90.0)
    if azim is not None:
        _check_number("azim", azim, -360.0, 360.0)
    if not (isinstance(trail, (int, float)) and trail >= 0 and not math.isnan(trail)):
        raise ConfigError(f"trail: must be >= 0 s, got {trail!r}")
    if camera not in CAMERAS:
        raise ConfigError(f"camera: {camera!r} is not one of {', '.join(CAMERAS)}")
    if lit not in LIT_SOURCES:
        raise ConfigError(f"lit: {lit!r} is not one of {', '.join(LIT_SOURCES)}")
    if not (isinstance(trial, (int, np.integer)) and 0 <= trial < log.n_trials):
        raise ConfigError(f"trial: {trial} is not a trial of the log (0..{log.n_trials - 1})")
    data = _TrialData(log, int(trial), lit)
    t_last = data.t_end
    for name, v in (("start", start), ("end", end)):
        if v is not None and not (isinstance(v, (int, float)) and not math.isnan(v)):
            raise ConfigError(f"{name}: must be a number of seconds, got {v!r}")
    t0 = 0.0 if start is None else float(start)
    t1 = t_last if end is None else min(float(end), t_last)
    if not 0.0 <= t0 < t_last:
        raise ConfigError(f"start: {t0:g} s is outside trial {trial} (0 to {t_last:g} s)")
    if not t1 > t0:
        raise ConfigError(f"end: {t1:g} s is not after start {t0:g} s")
    n = frame_count(t0, t1, fps, speed)
    if n > MAX_FRAMES:
        raise ConfigError(f"end: {t0:g} to {t1:g} s at {fps:g} fps (speed {speed:g}) is {n} frames, "
                          f"more than {MAX_FRAMES}; shorten the window or lower fps")
    step = speed / fps
    times = t0 + step * np.arange(n)
    scene = _Scene(data, times, step, (width, height), camera, view, trail, elev, azim,
                   title if title is not None else str(log.meta.get("scenario", "")), speed)
    frames = (scene.render(k) for k in range(n))
    try:
        if suffix == ".gif":
            picks = sorted({0, n // 2, n - 1, *data.lit_frames(times, step)})
            _write_gif(out, frames, [scene.render(k) for k in picks], fps)
        else:
            _write_mp4(out, frames, (width, height), fps)
    finally:
        scene.close()
    return out


def load_log(path):
    """:meth:`SimLog.load` with one-line :class:`ConfigError` messages (a folder: its log.npz)."""
    import zipfile

    from ..simulation.simulator import SimLog

    p = Path(path)
    if p.is_dir():
        p = p / "log.npz"
    if not p.is_file():
        raise ConfigError(f"{p}: no such file")
    try:
        return SimLog.load(p)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except (ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        msg = str(exc)
        if not msg.startswith("not a simulation log"):
            msg = "not a simulation log (not a readable .npz archive)"
        raise ConfigError(f"{p}: {msg}") from None


# -- input checks ------------------------------------------------------------------------
def _check_number(name: str, v, lo: float, hi: float) -> None:
    if not (isinstance(v, (int, float, np.floating, np.integer)) and lo <= v <= hi):
        raise ConfigError(f"{name}: must be a number in [{lo:g}, {hi:g}], got {v!r}")


def _check_size(size) -> tuple[int, int]:
    try:
        w, h = (int(s) for s in size)
        ok = all(float(s) == int(s) for s in size)
    except (TypeError, ValueError):
        ok = False
    if not ok or not (32 <= w <= 4096 and 32 <= h <= 4096):
        raise ConfigError(f"size: must be width x height pixels, each in [32, 4096], got {size!r}")
    return w, h


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)`` (the command line's ``--size``)."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"expected WIDTHxHEIGHT in pixels, e.g. 640x480, got {text!r}")
    return int(parts[0]), int(parts[1])


def _ffmpeg():
    try:
        import imageio_ffmpeg
    except ImportError:
        raise ConfigError("out: MP4 needs imageio-ffmpeg: pip install 'tactile-recovery[video]' "
                          "(or write a .gif)") from None
    return imageio_ffmpeg


# -- the trial's data, resampled at the frame times -----------------------------------------
class _TrialData:
    def __init__(self, log, b: int, lit: str):
        self.trial = b
        self.t_end = float(log.t_end[b])
        n = max(1, int(np.searchsorted(log.time, self.t_end, side="left")))  # rows of the trial
        self.row_time = np.asarray(log.time[:n], dtype=float)
        # samples: the state at each row's start, and the final state at the trial's end
        self.ts = np.append(self.row_time, self.t_end)
        self.pos = np.vstack([log.position[:n, b], log.final_state[b, POS]])
        q = np.vstack([log.quaternion[:n, b], log.final_state[b, QUAT]])
        self.quat = q / np.linalg.norm(q, axis=1, keepdims=True)
        flags = (log.contact_flags if lit == "contact" else log.tactile)[:n, b] > 0
        self.lit_cum = np.vstack([np.zeros((1, flags.shape[1]), dtype=np.int64),
                                  np.cumsum(flags, axis=0)])
        self.reflex = np.asarray(log.reflex_active[:n, b]) > 0
        self.ref = np.asarray(log.ref_position[:n, b], dtype=float)
        self.vertices = np.asarray(log.vertices, dtype=float)
        self.rods = np.asarray(log.rods, dtype=np.int64)
        self.rotors = np.asarray(log.rotor_positions, dtype=float)
        from ..vehicle.params import tensegrity_strings

        try:
            self.strings = tensegrity_strings(self.vertices, self.rods)
        except ValueError:  # a shell that is not a tensegrity: rods only
            self.strings = np.zeros((0, 2), dtype=np.int64)
        self.path = None
        if log.path.shape[1] > 0:
            from ..planning.paths import sample_points

            self.path = sample_points(log.path[b], 800)
        self.known, self.known_since = self._known_points(log, b)
        self.packed = log.packed_world()
        self.b_world = b if self.packed.n_trials > 1 else 0

    @staticmethod
    def _known_points(log, b):
        """The trial's known contact points and when each became known (-inf: before the flight)."""
        k = int(log.n_known[b])
        pts = np.asarray(log.known_points[b, :k], dtype=float)
        ev = np.asarray(log.reflex_events[b, : int(min(log.n_reflex_events[b], log.reflex_events.shape[1]))])
        learned = ev["t_end"][ev["outcome"] == 1.0] if ev.size else np.zeros(0)
        n_prior = max(0, k - len(learned))
        since = np.full(k, -np.inf)
        since[n_prior:] = learned[: k - n_prior]
        return pts, since

    def row_of(self, t):
        return np.clip(np.searchsorted(self.row_time, t, side="right") - 1, 0, len(self.row_time) - 1)

    def lit_at(self, t: float, step: float) -> np.ndarray:
        """Vertices in contact at any row since the previous frame (``t - step``, ``t``]."""
        r1 = int(self.row_of(t))
        r0 = min(int(np.searchsorted(self.row_time, t - step, side="right")), r1)
        return (self.lit_cum[r1 + 1] - self.lit_cum[r0]) > 0

    def lit_frames(self, times, step) -> list[int]:
        """A few frame indices with lit vertices (so the GIF palette sees the lit colour)."""
        ks = [k for k, t in enumerate(times) if self.lit_at(t, step).any()]
        return ks[:: max(1, len(ks) // 3)][:3]

    def approach(self, t0: float, t1: float) -> np.ndarray:
        """The displacement over the 0.3 s before the window's first contact (or over the
        whole window when it has none): the direction the camera looks along."""
        r0, r1 = int(self.row_of(t0)), int(self.row_of(t1))
        hit = np.flatnonzero(np.diff(self.lit_cum[r0 : r1 + 2].sum(axis=1)) > 0)
        if hit.size:
            t1 = float(self.row_time[r0 + hit[0]])
            t0 = max(0.0, t1 - 0.3)
        return self.state_at(t1)[0] - self.state_at(t0)[0]

    def state_at(self, t: float):
        i = int(np.clip(np.searchsorted(self.ts, t, side="right") - 1, 0, len(self.ts) - 2))
        dt = self.ts[i + 1] - self.ts[i]
        a = float(np.clip((t - self.ts[i]) / dt, 0.0, 1.0)) if dt > 0 else 0.0
        p = self.pos[i] + a * (self.pos[i + 1] - self.pos[i])
        q0, q1 = self.quat[i], self.quat[i + 1]
        if q0 @ q1 < 0:
            q1 = -q1
        q = q0 + a * (q1 - q0)
        return p, rotmat(q / np.linalg.norm(q))

    def trail(self, t: float, length: float):
        """Positions from ``t - length`` to ``t`` (the rows between, then the point at ``t``)."""
        p, _ = self.state_at(t)
        lo = np.searchsorted(self.ts, t - length, side="left") if math.isfinite(length) else 0
        hi = np.searchsorted(self.ts, t, side="left")
        return np.vstack([self.pos[lo:hi], p])


# -- geometry of the obstacles ------------------------------------------------------------
def _box_faces(c, R, h):
    faces = []
    for a in range(3):
        u, v = [i for i in range(3) if i != a]
        for side in (-1.0, 1.0):
            quad = []
            for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                s = np.zeros(3)
                s[a], s[u], s[v] = side, su, sv
                quad.append(c + R @ (s * h))
            faces.append(np.array(quad))
    return faces


def _cylinder_faces(c, R, radius, half, n=28):
    ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)])
    top = c + (ring + [0, 0, half]) @ R.T
    bot = c + (ring - [0, 0, half]) @ R.T
    faces = [np.array([bot[i], bot[(i + 1) % n], top[(i + 1) % n], top[i]]) for i in range(n)]
    return faces + [top, bot[::-1]]


def _sphere_faces(c, radius, n_lat=10, n_lon=20):
    th = np.linspace(0.0, np.pi, n_lat + 1)
    ph = np.linspace(0.0, 2 * np.pi, n_lon + 1)
    P = c + radius * np.stack([np.outer(np.sin(th), np.cos(ph)), np.outer(np.sin(th), np.sin(ph)),
                               np.outer(np.cos(th), np.ones_like(ph))], axis=-1)
    return [np.array([P[i, j], P[i + 1, j], P[i + 1, j + 1], P[i, j + 1]])
            for i in range(n_lat) for j in range(n_lon)]


def _plane_in_box(point, normal, lo, hi):
    """The polygon where the plane through ``point`` with ``normal`` cuts the box [lo, hi]."""
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    s = (corners - point) @ normal
    pts = []
    for i in range(8):
        for j in range(i + 1, 8):
            if bin(i ^ j).count("1") != 1:  # not a box edge
                continue
            if s[i] == 0:
                pts.append(corners[i])
            if s[i] * s[j] < 0:
                pts.append(corners[i] + (corners[j] - corners[i]) * s[i] / (s[i] - s[j]))
    if len(pts) < 3:
        return None
    pts = np.unique(np.round(np.array(pts), 9), axis=0)
    if len(pts) < 3:
        return None
    centre = pts.mean(axis=0)
    e1 = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    d = pts - centre
    return pts[np.argsort(np.arctan2(d @ e2, d @ e1))]


def _nice_step(span: float) -> float:
    raw = span / 6
    mag = 10 ** math.floor(math.log10(raw))
    for m in (1, 2, 5, 10):
        if raw <= m * mag:
            return m * mag
    return 10 * mag  # pragma: no cover


def _segments(points: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Line segments between ``points[pairs]`` as one polyline with NaN breaks."""
    if len(pairs) == 0:
        return np.full((1, 3), np.nan)
    seg = np.full((len(pairs), 3, 3), np.nan)
    seg[:, 0] = points[pairs[:, 0]]
    seg[:, 1] = points[pairs[:, 1]]
    return seg.reshape(-1, 3)


# -- the figure ------------------------------------------------------------------------------
class _Scene:
    def __init__(self, data: _TrialData, times, step, size, camera, view, trail, elev, azim, title,
                 speed):
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the 3d projection)
        from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

        self.data, self.times, self.step, self.trail_s = data, times, step, trail
        self.size = size
        width, height = size
        dpi = 100
        scale = min(width / 640, height / 480)
        fs = max(6.0, 9.0 * scale)
        self.fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.fig.add_axes((0, 0, 1, 1), projection="3d", computed_zorder=False)
        self.ax = ax
        ax.set_proj_type("ortho")
        ax.set_axis_off()
        ax.set_box_aspect((1, 1, 1), zoom=1.35)

        # the flight in the window, the camera and the scene box the static objects fill
        lo_i = np.searchsorted(data.ts, times[0], side="left")
        hi_i = np.searchsorted(data.ts, times[-1], side="right")
        now = np.array([data.state_at(t)[0] for t in times])
        flown = np.vstack([data.pos[lo_i:hi_i], now])
        if azim is None:  # behind the vehicle and to its right, along its approach
            move = data.approach(times[0], times[-1])
            heading = math.degrees(math.atan2(move[1], move[0])) if np.hypot(*move[:2]) > 1e-3 else 60.0
            azim = (heading - 120.0 + 180.0) % 360.0 - 180.0
        ax.view_init(elev=elev, azim=azim)
        self.camera = camera
        if camera == "fit":
            lo, hi = flown.min(axis=0), flown.max(axis=0)
            half = max(0.5 * float(np.max(hi - lo)) + 0.35, 0.5)
            self.fixed_centre = 0.5 * (lo + hi)
            view = 2 * half
        self.half = view / 2
        margin = 5.0 * view  # the ground reaches the frame's edges at any camera angle
        lo = flown.min(axis=0) - margin
        hi = flown.max(axis=0) + margin
        packed, bw = data.packed, data.b_world
        kinds, groups, prims = packed.kinds[bw], packed.groups[bw], packed.prims[bw]
        ground_z = None
        if packed.ground_group >= 0:
            j = np.nonzero((groups == packed.ground_group) & (kinds == KIND_HALFSPACE))[0]
            if len(j):
                ground_z = float(prims[j[0], 2])
                lo[2] = ground_z
        hi[2] = max(flown[:, 2].max() + view, lo[2] + 0.5)  # walls: not much above the flight

        # static: ground (a plane with a grid), obstacles, path, reference
        if ground_z is not None:
            g = np.array([[lo[0], lo[1], ground_z], [hi[0], lo[1], ground_z],
                          [hi[0], hi[1], ground_z], [lo[0], hi[1], ground_z]])
            ax.add_collection3d(Poly3DCollection([g], facecolors=[GROUND_FACE], edgecolors="none",
                                                 zorder=1))
            st = _nice_step(view)
            while max(hi[0] - lo[0], hi[1] - lo[1]) / st > 200:  # a long flight: fewer lines
                st *= 2
            xs = np.arange(math.ceil(lo[0] / st), math.floor(hi[0] / st) + 1) * st
            ys = np.arange(math.ceil(lo[1] / st), math.floor(hi[1] / st) + 1) * st
            lines = [[(x, lo[1], ground_z), (x, hi[1], ground_z)] for x in xs]
            lines += [[(lo[0], y, ground_z), (hi[0], y, ground_z)] for y in ys]
            ax.add_collection3d(Line3DCollection(lines, colors=GROUND_LINE, linewidths=0.7 * scale,
                                                 zorder=1.5))
        faces = []
        for j in range(len(kinds)):
            if packed.ground_group >= 0 and groups[j] == packed.ground_group:
                continue
            c, R, dims = prims[j, 0:3], prims[j, 3:12].reshape(3, 3), prims[j, 12:15]
            if kinds[j] == KIND_BOX:
                faces += _box_faces(c, R, dims)
            elif kinds[j] == KIND_CYLINDER:
                faces += _cylinder_faces(c, R, dims[0], dims[1])
            elif kinds[j] == KIND_SPHERE:
                faces += _sphere_faces(c, dims[0])
            elif kinds[j] == KIND_HALFSPACE:
                poly = _plane_in_box(c, R[:, 2], lo, hi)
                if poly is not None:
                    faces.append(poly)
        if faces:
            ax.add_collection3d(Poly3DCollection(faces, facecolors=[OBSTACLE_FACE],
                                                 edgecolors=[OBSTACLE_EDGE], linewidths=0.6 * scale,
                                                 zorder=2))
        path = data.path
        label = "path"
        if path is None:  # a line reference: where the reference went over the trial
            path, label = data.ref, "reference"
        ax.plot(path[:, 0], path[:, 1], path[:, 2], ls="--", color=PATH_COLOR, lw=1.1 * scale,
                zorder=3, label=label)

        # dynamic
        self.trail_line, = ax.plot([], [], [], color=TRAIL_COLOR, lw=1.6 * scale, zorder=4,
                                   label="trail")
        self.known_line, = ax.plot([], [], [], ls="none", marker="x", ms=7 * scale, mew=2 * scale,
                                   color=KNOWN_COLOR, zorder=5,
                                   label="known contact points" if len(data.known) else None)
        self.strings_line, = ax.plot([], [], [], color=STRING_COLOR, lw=0.8 * scale, zorder=6)
        self.arms_line, = ax.plot([], [], [], color=ARM_COLOR, lw=1.2 * scale, zorder=6.5)
        self.rotor_line, = ax.plot([], [], [], color=ROTOR_COLOR, lw=1.4 * scale, zorder=7)
        self.rods_line, = ax.plot([], [], [], color=ROD_COLOR, lw=3.0 * scale,
                                  solid_capstyle="round", zorder=8)
        self.vert_line, = ax.plot([], [], [], ls="none", marker="o", ms=4 * scale, color=VERTEX_COLOR,
                                  zorder=9)
        self.lit_line, = ax.plot([], [], [], ls="none", marker="o", ms=9 * scale, mfc=LIT_COLOR,
                                 mec=LIT_COLOR, zorder=10)
        for artist in ax.get_children():  # the whole figure is the viewport, not the axes box
            if artist is not ax.patch:
                artist.set_clip_on(False)
        ax.legend(loc="lower left", fontsize=fs * 0.85, framealpha=0.85)
        box = dict(boxstyle="round,pad=0.3", facecolor="white", edgecolor="none", alpha=0.8)
        self.clock = self.fig.text(0.015, 0.975, "", ha="left", va="top", fontsize=fs * 1.15,
                                   family="monospace", bbox=box)
        head = f"{title}  trial {data.trial}" if title else f"trial {data.trial}"
        self.fig.text(0.985, 0.975, head, ha="right", va="top", fontsize=fs, bbox=box)
        self.fig.text(0.985, 0.02, "red: vertex in contact", ha="right", va="bottom",
                      fontsize=fs * 0.85, bbox=box)
        self.decimals = int(np.clip(math.ceil(-math.log10(step)) + 1, 2, 6))
        self.speed_note = "" if speed == 1 else f"  (x{speed:g})"

        # rotors in the body frame: circles and arms
        rot = data.rotors
        d = np.linalg.norm(rot[:, None] - rot[None], axis=2)
        r = 0.4 * (d[d > 0].min() if np.any(d > 0) else 0.05)
        ang = np.linspace(0.0, 2 * np.pi, 25)
        circ = np.full((len(rot), 26, 3), np.nan)
        circ[:, :25] = rot[:, None] + np.stack([r * np.cos(ang), r * np.sin(ang), 0 * ang], axis=-1)
        self.rotor_body = circ.reshape(-1, 3)
        arms = np.full((len(rot), 3, 3), np.nan)
        arms[:, 0] = 0.0
        arms[:, 1] = rot
        self.arms_body = arms.reshape(-1, 3)
        self.rod_idx = data.rods

    def render(self, k: int) -> np.ndarray:
        d, t = self.data, float(self.times[k])
        p, R = d.state_at(t)
        V = p + d.vertices @ R.T
        lit = d.lit_at(t, self.step)
        self.rods_line.set_data_3d(*_segments(V, self.rod_idx).T)
        self.strings_line.set_data_3d(*_segments(V, d.strings).T)
        self.vert_line.set_data_3d(*V[~lit].T)
        self.lit_line.set_data_3d(*V[lit].T)
        self.rotor_line.set_data_3d(*(p + self.rotor_body @ R.T).T)
        self.arms_line.set_data_3d(*(p + self.arms_body @ R.T).T)
        self.trail_line.set_data_3d(*d.trail(t, self.trail_s).T)
        self.known_line.set_data_3d(*d.known[d.known_since <= t].reshape(-1, 3).T)
        c = p if self.camera == "follow" else self.fixed_centre
        h = self.half
        self.ax.set_xlim3d(c[0] - h, c[0] + h)
        self.ax.set_ylim3d(c[1] - h, c[1] + h)
        self.ax.set_zlim3d(c[2] - h, c[2] + h)
        lines = [f"t = {t:.{self.decimals}f} s{self.speed_note}"]
        on = np.nonzero(lit)[0]
        if len(on):
            lines.append("contact: " + ", ".join(str(i) for i in on))
        if d.reflex[d.row_of(t)]:
            lines.append("reflex")
        self.clock.set_text("\n".join(lines))
        self.canvas.draw()
        img = np.asarray(self.canvas.buffer_rgba())[:, :, :3]
        w, h_px = self.size
        if img.shape[:2] != (h_px, w):  # float rounding of the figure size: pad or crop
            out = np.full((h_px, w, 3), 255, dtype=np.uint8)
            hh, ww = min(h_px, img.shape[0]), min(w, img.shape[1])
            out[:hh, :ww] = img[:hh, :ww]
            return out
        return np.array(img)

    def close(self) -> None:
        self.fig.clear()


# -- writers -----------------------------------------------------------------------------------
def _palette(samples) -> "Image.Image":  # noqa: F821
    """One 256-colour palette for every frame: 232 from sample frames, then the key colours."""
    from matplotlib.colors import to_rgb
    from PIL import Image

    img = Image.fromarray(np.concatenate(samples, axis=0))
    adaptive = img.quantize(colors=232, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    pal = list(adaptive.getpalette()[: 232 * 3])
    pal += [0] * (232 * 3 - len(pal))
    keys = [LIT_COLOR, VERTEX_COLOR, ROD_COLOR, STRING_COLOR, ROTOR_COLOR, ARM_COLOR, TRAIL_COLOR,
            PATH_COLOR, KNOWN_COLOR, "#ffffff", "#000000", GROUND_LINE]
    for key in keys:
        pal += [int(round(255 * x)) for x in to_rgb(key)]
    pal += [255] * (256 * 3 - len(pal))
    out = Image.new("P", (1, 1))
    out.putpalette(pal)
    return out


def _write_gif(out: Path, frames, samples, fps: float) -> None:
    from PIL import Image

    pal = _palette(samples)

    def quantized():
        for f in frames:
            yield Image.fromarray(f).quantize(palette=pal, dither=Image.Dither.NONE)

    it = quantized()
    first = next(it)
    first.save(out, save_all=True, append_images=it, duration=int(round(1000 / fps)), loop=0,
               optimize=False)


def _write_mp4(out: Path, frames, size, fps: float) -> None:
    ffmpeg = _ffmpeg()
    writer = ffmpeg.write_frames(str(out), size, fps=fps, codec="libx264", pix_fmt_in="rgb24",
                                 pix_fmt_out="yuv420p", quality=7, macro_block_size=1,
                                 ffmpeg_log_level="error")
    writer.send(None)
    try:
        for f in frames:
            writer.send(np.ascontiguousarray(f))
    finally:
        writer.close()
