"""Scenario files (TOML): what to fly, where, how long, how many trials.

The format, every key optional unless marked (README "Scenario format" lists them all)::

    name = "wall-4ms"          # defaults to the file's stem
    description = "..."
    trials = 1                  # trials in the batch, [1, 1000000]
    seed = 0                    # per-trial randomness derives from (seed, trial index)

    [sim] [vehicle] [contact] [controller] [sensors] [estimator] [reflex] [field] [faults]
                 the parameter blocks: every key is its block's declaration
                 (tactile_recovery.parameters; README "Keys of the parameter tables"),
                 plus sim.actuated, vehicle.preset and estimator.enabled
    preset = "agnostic" | "accelerometer" | "tactile"   (sets estimator.collision_jump and
                 reflex.trigger; keys given in [estimator] / [reflex] still win)
    [initial]    position, velocity, speed, attitude_rpy_deg, omega, position_jitter,
                 velocity_jitter, yaw_jitter_deg
    [reference]  type = "hover" (position, yaw_deg) or "line" (start, velocity, speed, yaw_deg)
                 (speed: the velocity's direction at this magnitude) or "path" (laps,
                 max_known: the path of [path] flown as the vector field of [field]) or
                 "turn" (target, heading_deg, speed, bank_deg, lead_time, lead_deg, yaw_deg:
                 a level coordinated turn through target; the trial starts on it, see
                 :func:`turn_start`)
    [path]       type = "line" (start, end) | "ellipse" (center, semi_axes, yaw_deg) |
                 "spline" (waypoints, closed) | "polynomial" (coefficients) |
                 "lissajous" (center, amplitude, frequency, phase)
    [world]      ground = true, ground_height = 0.0
    [[obstacles]] type = "wall" | "halfspace" | "box" | "cylinder" | "sphere" | "compound",
                 its geometry, and jitter = [dx, dy, dz] (uniform per-trial offset)

Loading validates everything and raises :class:`ConfigError` with one line naming the key.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, fields

import numpy as np

from .. import validate as V
from ..contact.model import ContactParams
from ..control.cascade import ControllerParams
from ..control.reflex import PRESETS, ReflexParams
from ..errors import ConfigError
from ..estimation.kf import EstimatorParams
from ..planning.field import FieldParams
from ..planning.paths import PATH_TYPES
from ..sensing.sensors import SensorParams, trial_uniforms
from ..math3d import GRAVITY, quat_from_euler, rotmat
from ..simulation.faults import FaultParams
from ..simulation.simulator import (Batch, SimLog, SimOptions, check_log_size, hover_state,
                                    simulate)
from ..vehicle.dynamics import OMEGA, POS, QUAT, VEL
from ..vehicle.params import VehicleParams, vehicle_preset
from ..world.obstacles import (Box, Compound, Cylinder, HalfSpace, PackedWorld, Sphere, World,
                               pack, rotation_zyx)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

TOP_KEYS = ("name", "description", "trials", "seed", "preset", "sim", "vehicle", "contact",
            "controller", "sensors", "estimator", "reflex", "initial", "reference", "path",
            "field", "faults", "world", "obstacles")
MAX_TRIALS = 1_000_000


# --- sections read by their parameter block's own declaration (tactile_recovery.parameters)
#: scenario table -> its parameter block
BLOCKS = {"sim": SimOptions, "vehicle": VehicleParams, "contact": ContactParams,
          "controller": ControllerParams, "sensors": SensorParams, "estimator": EstimatorParams,
          "reflex": ReflexParams, "field": FieldParams, "faults": FaultParams}
#: keys of a block's table that are not fields of its block
EXTRA_KEYS = {"sim": ("actuated",), "vehicle": ("preset",), "estimator": ("enabled",)}


#: [reference] of type "turn": a level coordinated turn at constant speed whose bank the
#: controller itself commands, meeting ``target`` at ``heading_deg``.
TURN_SPEC = {
    "type": lambda v, w: v,
    "target": lambda v, w: V.vector(v, w),
    "heading_deg": lambda v, w: V.number(v, w, -360, 360),
    "speed": lambda v, w: V.number(v, w, 0, 100, lo_open=True),
    "bank_deg": lambda v, w: V.number(v, w, -80, 80),
    "lead_time": lambda v, w: V.number(v, w, 0, 60, lo_open=True),
    "lead_deg": lambda v, w: V.number(v, w, 0, 180, lo_open=True),
    "yaw_deg": lambda v, w: V.number(v, w, -360, 360),
}
#: The stream of :func:`trial_uniforms` the jitters draw from.
JITTER_STREAM = 0x717E
#: [initial] keys a turn sets itself (its jitters still apply)
TURN_SETS = ("position", "velocity", "speed", "attitude_rpy_deg", "omega")


def turn_rate(speed: float, bank: float) -> float:
    """The rate (rad/s, left positive) of a level coordinated turn at ``speed`` banked by
    ``bank`` (rad): ``g tan(bank) / speed``."""
    return GRAVITY * math.tan(bank) / speed


def turn_start(target, heading, speed, bank, lead_time=0.5, lead_angle=math.pi / 2,
               yaw=0.0, mass=None):
    """Where a level coordinated turn starts: ``(reference row (8,), initial state (17,))``,
    or ``(B, 8), (B, 17)`` for ``B`` targets ``(B, 3)`` and/or yaws ``(B,)``.

    The turn (rate ``w = g tan(bank) / speed``, left for a positive bank) passes ``target``
    at ``heading`` (rad, the direction of travel) after ``lead_time``, or after turning by
    ``lead_angle`` if that comes first (so a tight turn comes from outside, not around, what
    it meets). The vehicle starts on it in the turn's steady state: velocity tangent, body z
    along the thrust direction ``a_c + g e3`` (``a_c = w e3 x v``, the bank), yaw ``yaw``
    (rad) from the heading and held relative to it, body rates ``w R^T e3``, motors at the
    thrust the turn needs (``mass`` given) -- the state a controller flying it settles in,
    so its bank at ``target`` is its own.
    """
    from ..simulation.loop import turn_reference

    target = np.asarray(target, dtype=float)
    yaw = np.asarray(yaw, dtype=float)
    single = target.ndim == 1 and yaw.ndim == 0
    target = np.atleast_2d(target)
    B = max(target.shape[0], yaw.size)
    w = turn_rate(speed, bank)
    t0 = lead_time if w == 0.0 else min(lead_time, lead_angle / abs(w))
    vt = speed * np.array([math.cos(heading), math.sin(heading), 0.0])
    # the turn from the target back to its start, t0 earlier (a translation moves it along)
    p, v, a = np.empty(3), np.empty(3), np.zeros(3)
    if w == 0.0:
        p[:] = -vt * t0
        v[:] = vt
    else:
        turn_reference(np.array([0.0, 0.0, 0.0, *vt, 0.0, w]), -t0, p, v, a)
    yaw0 = np.broadcast_to(heading + yaw - w * t0, (B,))
    row = np.empty((B, 8))
    row[:, 0:3], row[:, 3:6], row[:, 6], row[:, 7] = target + p, v, yaw0, w
    # the bank: body z along a + g e3, seen in the yawed frame (z-y-x Euler angles)
    c, sn = np.cos(yaw0), np.sin(yaw0)
    ax, ay = c * a[0] + sn * a[1], -sn * a[0] + c * a[1]
    roll = np.arctan2(-ay, np.hypot(ax, GRAVITY))
    pitch = np.arctan2(ax, GRAVITY)
    x = np.zeros((B, 17))
    x[:, POS], x[:, VEL] = row[:, 0:3], v
    x[:, QUAT] = quat_from_euler(roll, pitch, yaw0)
    x[:, OMEGA] = w * rotmat(x[:, QUAT])[:, 2, :]  # R^T (0, 0, w): w times R's last row
    if mass is not None:
        x[:, 13:17] = mass * math.hypot(math.hypot(a[0], a[1]), GRAVITY) / 4
    return (row[0], x[0]) if single else (row, x)


def _read_fields(table: dict, where: str, spec: dict) -> dict:
    """Read ``table`` against ``spec = {key: reader}``; unknown keys are an error."""
    V.check_keys(table, spec, where)
    return {k: spec[k](v, f"{where}.{k}") for k, v in table.items()}


def _num(**kw):
    return lambda v, w: V.number(v, w, **kw)


def _read_block(d: dict, name: str, p: str, **base):
    """Table ``name`` of document ``d`` as its parameter block, and the table itself (for
    the keys of :data:`EXTRA_KEYS`, which the caller reads)."""
    table = V.get_table(d, name, p)
    return BLOCKS[name].from_table(table, f"{p}{name}", EXTRA_KEYS.get(name, ()), **base), table


PATH_SPEC = {
    "line": {"start": V.vector, "end": V.vector},
    "ellipse": {"center": V.vector, "semi_axes": lambda v, w: V.vector(v, w, 2),
                "yaw_deg": _num(lo=-360, hi=360)},
    "spline": {"waypoints": lambda v, w: V.matrix(v, w, 3), "closed": V.boolean},
    "polynomial": {"coefficients": lambda v, w: V.matrix(v, w, 3)},
    "lissajous": {"center": V.vector, "amplitude": V.vector, "frequency": V.vector,
                  "phase": V.vector},
}
INITIAL_SPEC = {
    "position": V.vector,
    "velocity": V.vector,
    "speed": _num(lo=0, hi=1000),
    "attitude_rpy_deg": V.vector,
    "omega": V.vector,
    "position_jitter": lambda v, w: [V.number(x, f"{w}[{i}]", 0) for i, x in
                                     enumerate(V.vector(v, w))],
    "velocity_jitter": lambda v, w: [V.number(x, f"{w}[{i}]", 0) for i, x in
                                     enumerate(V.vector(v, w))],
    "yaw_jitter_deg": _num(lo=0, hi=180),
}


# --- obstacles --------------------------------------------------------------------------
OBSTACLE_KEYS = {
    "wall": ("point", "normal"),
    "halfspace": ("point", "normal"),
    "box": ("center", "size", "rotation_deg"),
    "cylinder": ("center", "radius", "length", "axis"),
    "sphere": ("center", "radius"),
    "compound": ("parts",),
}


def _primitive(t: dict, where: str, allow_compound: bool = True):
    if not isinstance(t, dict):
        raise ConfigError(f"{where}: expected a table, got {t!r}")
    kinds = list(OBSTACLE_KEYS) if allow_compound else [k for k in OBSTACLE_KEYS if k != "compound"]
    if "type" not in t:
        raise ConfigError(f"{where}.type: missing (one of {kinds})")
    kind = V.choice(t["type"], f"{where}.type", kinds)
    extra = ("jitter",) if allow_compound else ()
    V.check_keys(t, ("type",) + OBSTACLE_KEYS[kind] + extra, where)

    def need(key):
        if key not in t:
            raise ConfigError(f"{where}.{key}: missing (a {kind} needs {list(OBSTACLE_KEYS[kind])})")
        return t[key]

    try:
        if kind in ("wall", "halfspace"):
            normal = V.vector(need("normal"), f"{where}.normal")
            if np.linalg.norm(normal) < 1e-9:
                raise ConfigError(f"{where}.normal: must be non-zero")
            return HalfSpace(V.vector(need("point"), f"{where}.point"), normal)
        if kind == "box":
            size = [V.number(x, f"{where}.size[{i}]", 0, lo_open=True)
                    for i, x in enumerate(V.vector(need("size"), f"{where}.size"))]
            ypr = V.vector(t.get("rotation_deg", [0, 0, 0]), f"{where}.rotation_deg")
            return Box(V.vector(need("center"), f"{where}.center"), size, rotation_zyx(*ypr))
        if kind == "cylinder":
            axis = V.vector(t.get("axis", [0, 0, 1]), f"{where}.axis")
            if np.linalg.norm(axis) < 1e-9:
                raise ConfigError(f"{where}.axis: must be non-zero")
            return Cylinder(
                V.vector(need("center"), f"{where}.center"),
                V.number(need("radius"), f"{where}.radius", 0, lo_open=True),
                V.number(need("length"), f"{where}.length", 0, lo_open=True),
                axis,
            )
        if kind == "sphere":
            return Sphere(V.vector(need("center"), f"{where}.center"),
                          V.number(need("radius"), f"{where}.radius", 0, lo_open=True))
        parts = need("parts")
        if not isinstance(parts, list) or not parts:
            raise ConfigError(f"{where}.parts: expected a non-empty list of primitives")
        return Compound([_primitive(p, f"{where}.parts[{i}]", False) for i, p in enumerate(parts)])
    except ValueError as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{where}: {exc}") from None


# --- the scenario -----------------------------------------------------------------------
@dataclass
class Scenario:
    """A validated scenario. :meth:`build` draws the per-trial arrays; :meth:`run` flies them."""

    name: str = "scenario"
    description: str = ""
    trials: int = 1
    seed: int = 0
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    contact: ContactParams = field(default_factory=ContactParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    sim: SimOptions = field(default_factory=SimOptions)
    sensors: SensorParams = field(default_factory=SensorParams)
    #: ``None``: the controller flies on the true state.
    estimator: EstimatorParams | None = field(default_factory=EstimatorParams)
    reflex: ReflexParams = field(default_factory=ReflexParams)
    actuated: bool = True
    initial: dict = field(default_factory=dict)
    reference: dict = field(default_factory=lambda: {"type": "hover"})
    #: The path of a ``reference.type = "path"`` scenario, and its field.
    path: object = None
    field_params: FieldParams = field(default_factory=FieldParams)
    ground: bool = True
    ground_height: float = 0.0
    obstacles: list = field(default_factory=list)  # (obstacle, jitter) pairs
    #: Sensor and motor faults to inject (``[faults]``; simulation.faults).
    faults: FaultParams = field(default_factory=FaultParams)

    def build(self, trials: int | None = None, first: int = 0):
        """Per-trial ``(initial_state (B, 17), reference (B, 7), world)`` for trials
        ``first .. first + B - 1`` (a turn's reference rows have its rate as an 8th
        column; ``world`` a :class:`PackedWorld` of ``B`` rows when an obstacle has a
        jitter, one shared row otherwise). Built as arrays for the whole batch: the jitters
        are uniform draws of :func:`trial_uniforms` (a hash of the seed and the trial's
        index, one column per jittered number, so adding a jitter reshuffles nothing else
        and a trial is the same in any batch)."""
        B = self.trials if trials is None else trials
        ini = self.initial
        pos0 = np.array(ini.get("position", [0.0, 0.0, 1.0]))
        vel0 = np.array(ini.get("velocity", [0.0, 0.0, 0.0]))
        rpy = np.radians(ini.get("attitude_rpy_deg", [0.0, 0.0, 0.0]))
        omega0 = np.array(ini.get("omega", [0.0, 0.0, 0.0]))
        pj = np.array(ini.get("position_jitter", [0.0, 0.0, 0.0]))
        vj = np.array(ini.get("velocity_jitter", [0.0, 0.0, 0.0]))
        yj = math.radians(ini.get("yaw_jitter_deg", 0.0))
        ref = self.reference
        turn = ref["type"] == "turn"
        u = 2.0 * trial_uniforms(self.seed, first, B, JITTER_STREAM,
                                 7 + 3 * len(self.obstacles)) - 1.0
        dp, dv, dyaw = u[:, 0:3] * pj, u[:, 3:6] * vj, u[:, 6] * yj
        if turn:  # starts on the turn: the position jitter moves it, the yaw one the body
            refs, x0 = turn_start(
                np.asarray(ref["target"]) + dp, math.radians(ref["heading_deg"]),
                ref["speed"], math.radians(ref["bank_deg"]), ref["lead_time"],
                math.radians(ref["lead_deg"]), math.radians(ref["yaw_deg"]) + dyaw,
                self.vehicle.mass)
            x0[:, VEL] += dv
        else:
            x0 = np.repeat(hover_state(self.vehicle, pos0)[None], B, axis=0)
            x0[:, POS] += dp
            x0[:, VEL] = vel0 + dv
            x0[:, QUAT] = quat_from_euler(rpy[0], rpy[1], rpy[2] + dyaw)
            x0[:, OMEGA] = omega0
            refs = np.empty((B, 7))
            if ref["type"] in ("hover", "path"):
                p_ref = (np.array(ref["position"]) if "position" in ref
                         else pos0 + dp if ref["type"] == "hover" else x0[:, POS])
                v_ref = np.zeros(3)
            else:
                p_ref = np.array(ref["start"]) if "start" in ref else x0[:, POS]
                v_ref = np.array(ref["velocity"])
            refs[:, 0:3], refs[:, 3:6] = p_ref, v_ref
            refs[:, 6] = math.radians(ref.get("yaw_deg", 0.0))
            if ref["type"] == "path":
                refs[:, 6] = rpy[2] + dyaw  # the initial heading; then along the field
        world = pack(World([o for o, _ in self.obstacles], ground=self.ground,
                           ground_height=self.ground_height))
        jittered = [k for k, (_, j) in enumerate(self.obstacles) if np.any(j)]
        if jittered:  # each obstacle's primitives moved by its trial's offset
            kinds, groups, prims = world.broadcast(B)
            first_group = 1 if self.ground else 0
            for k in jittered:
                off = u[:, 7 + 3 * k: 10 + 3 * k] * np.asarray(self.obstacles[k][1])
                mine = groups[0] == first_group + k
                prims[:, mine, 0:3] += off[:, None, :]
            world = PackedWorld(kinds, groups, prims, world.n_groups, world.ground_group)
        return x0, refs, world

    def _kwargs(self, trials: int | None, first: int, log_rows: int | None = None) -> dict:
        check_log_size(self.sim, self.vehicle, self.trials if trials is None else trials,
                       log_rows)  # a log that cannot fit is refused before any trial is built
        x0, refs, world = self.build(trials, first)
        return dict(initial_state=x0, reference=refs, vehicle=self.vehicle, world=world,
                    controller=self.controller, contact=self.contact, options=self.sim,
                    actuated=self.actuated, sensors=self.sensors, estimator=self.estimator,
                    seed=self.seed, first_trial=first, reflex=self.reflex, path=self.path,
                    field_params=self.field_params,
                    max_known=self.reference.get("max_known", 32), faults=self.faults)

    def run(self, trials: int | None = None, first: int = 0, log_buffer=None) -> SimLog:
        """Fly trials ``first .. first + trials - 1`` (all of them by default); ``log_buffer``
        as :func:`~tactile_recovery.simulation.simulator.simulate` takes it."""
        log = simulate(**self._kwargs(trials, first), log_buffer=log_buffer)
        log.meta.update(scenario=self.name, seed=self.seed)
        return log

    def batch(self, trials: int | None = None, first: int = 0) -> Batch:
        """The same trials as :meth:`run`, as a :class:`Batch` to advance step by step."""
        return Batch(**self._kwargs(trials, first, log_rows=1))


def _scaled(velocity, speed: float, where: str) -> list[float]:
    """``velocity``'s direction at magnitude ``speed``."""
    if velocity is None or np.linalg.norm(velocity) < 1e-12:
        raise ConfigError(f"{where}.speed: needs a non-zero {where.split(': ')[-1]}.velocity "
                          "for its direction")
    v = np.asarray(velocity, dtype=float)
    return (v / np.linalg.norm(v) * speed).tolist()


def scenario_from_dict(d: dict, where: str = "scenario") -> Scenario:
    """Validate a parsed TOML document and build the :class:`Scenario`."""
    p = f"{where}: "
    V.check_keys(d, TOP_KEYS, where)
    name = d.get("name", "scenario")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{p}name: expected a non-empty string, got {name!r}")
    desc = d.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError(f"{p}description: expected a string, got {desc!r}")
    trials = V.number(d.get("trials", 1), f"{p}trials", 1, MAX_TRIALS, integer=True)
    seed = V.number(d.get("seed", 0), f"{p}seed", 0, 2**63 - 1, integer=True)

    vt = V.get_table(d, "vehicle", p)
    preset = V.choice(vt.get("preset", "tensegrity"), f"{p}vehicle.preset", ["tensegrity"])
    base = vehicle_preset(preset)
    vkw = {f.name: getattr(base, f.name) for f in fields(VehicleParams)}  # (its derived
    # vertices and core radius are derived again from the table's shell: parameters.derived)
    vehicle, _ = _read_block(d, "vehicle", p, **vkw)
    contact, _ = _read_block(d, "contact", p)
    controller, _ = _read_block(d, "controller", p)
    sensors, _ = _read_block(d, "sensors", p)
    faults, _ = _read_block(d, "faults", p)
    try:
        faults.masks(sensors.instrumented(vehicle.n_vertices))
    except ConfigError as exc:
        raise ConfigError(f"{p}{exc}") from None
    preset = d.get("preset")
    if preset is not None:
        preset = V.choice(preset, f"{p}preset", PRESETS)
    jump, trig = PRESETS[preset] if preset else (True, "none")
    estimator, table = _read_block(d, "estimator", p, collision_jump=jump)
    enabled = V.boolean(table.get("enabled", True), f"{p}estimator.enabled")
    reflex, _ = _read_block(d, "reflex", p, trigger=trig)
    estimator = estimator if enabled else None
    sim, table = _read_block(d, "sim", p)
    actuated = V.boolean(table.get("actuated", True), f"{p}sim.actuated")

    initial = _read_fields(V.get_table(d, "initial", p), f"{p}initial", INITIAL_SPEC)
    if "speed" in initial:
        initial["velocity"] = _scaled(initial.get("velocity"), initial.pop("speed"),
                                      f"{p}initial")

    rt = V.get_table(d, "reference", p)
    rtype = V.choice(rt.get("type", "hover"), f"{p}reference.type",
                     ["hover", "line", "path", "turn"])
    path, (fieldp, _) = None, _read_block(d, "field", p)
    if rtype != "path" and "path" in d:
        raise ConfigError(f"{p}path: only with reference.type = \"path\"")
    if rtype == "hover":
        V.check_keys(rt, ("type", "position", "yaw_deg"), f"{p}reference")
    elif rtype == "path":
        V.check_keys(rt, ("type", "laps", "max_known"), f"{p}reference")
        path = _read_path(V.get_table(d, "path", p), p)
    elif rtype == "turn":
        turn = _read_fields(rt, f"{p}reference", TURN_SPEC)
        for key in ("target", "heading_deg", "speed", "bank_deg"):
            if key not in turn:
                raise ConfigError(f"{p}reference.{key}: missing (a turn needs target, "
                                  "heading_deg, speed and bank_deg)")
        for key in TURN_SETS:
            if key in V.get_table(d, "initial", p):
                raise ConfigError(f"{p}initial.{key}: a turn sets it (it starts on the "
                                  "turn); only the jitters apply")
        rate = abs(turn_rate(turn["speed"], math.radians(turn["bank_deg"])))
        if rate > controller.max_rate:
            raise ConfigError(
                f"{p}reference: a turn at {turn['speed']:g} m/s and {turn['bank_deg']:g} deg "
                f"of bank turns at {rate:.3g} rad/s, more than controller.max_rate "
                f"({controller.max_rate:g} rad/s)")
    else:
        V.check_keys(rt, ("type", "start", "velocity", "speed", "yaw_deg"), f"{p}reference")
        if "velocity" not in rt:
            raise ConfigError(f"{p}reference.velocity: missing (a line needs its velocity)")
    reference = {"type": rtype}
    if rtype == "turn":
        reference = {"lead_time": 0.5, "lead_deg": 90.0, "yaw_deg": 0.0, **turn}
        rt = {}
    if rtype == "path":
        reference["laps"] = V.number(rt.get("laps", 1), f"{p}reference.laps", 1, 10_000,
                                     integer=True)
        reference["max_known"] = V.number(rt.get("max_known", 32), f"{p}reference.max_known",
                                          1, 10_000, integer=True)
    for key in ("position", "start", "velocity"):
        if key in rt:
            reference[key] = V.vector(rt[key], f"{p}reference.{key}")
    if "speed" in rt:
        reference["velocity"] = _scaled(reference["velocity"],
                                        V.number(rt["speed"], f"{p}reference.speed", 0, 1000),
                                        f"{p}reference")
    if "yaw_deg" in rt:
        reference["yaw_deg"] = V.number(rt["yaw_deg"], f"{p}reference.yaw_deg", -360, 360)

    wt = V.get_table(d, "world", p)
    V.check_keys(wt, ("ground", "ground_height"), f"{p}world")
    ground = V.boolean(wt.get("ground", True), f"{p}world.ground")
    ground_height = V.number(wt.get("ground_height", 0.0), f"{p}world.ground_height", -1e4, 1e4)

    obs_list = d.get("obstacles", [])
    if not isinstance(obs_list, list):
        raise ConfigError(f"{p}obstacles: expected an array of tables ([[obstacles]])")
    obstacles = []
    for i, t in enumerate(obs_list):
        w = f"{p}obstacles[{i}]"
        ob = _primitive(t, w)
        jitter = [V.number(x, f"{w}.jitter[{k}]", 0) for k, x in
                  enumerate(V.vector(t.get("jitter", [0, 0, 0]), f"{w}.jitter"))]
        obstacles.append((ob, jitter))

    return Scenario(name=name, description=desc, trials=trials, seed=seed, vehicle=vehicle,
                    contact=contact, controller=controller, sim=sim, sensors=sensors,
                    estimator=estimator, reflex=reflex, actuated=actuated,
                    initial=initial, reference=reference, path=path, field_params=fieldp, ground=ground,
                    ground_height=ground_height, obstacles=obstacles, faults=faults)


def _read_path(t: dict, p: str):
    """The [path] table -> a :class:`~tactile_recovery.planning.paths.Path`."""
    where = f"{p}path"
    if "type" not in t:
        raise ConfigError(f"{where}.type: missing (one of {list(PATH_SPEC)})")
    kind = V.choice(t["type"], f"{where}.type", PATH_SPEC)
    kw = _read_fields({k: v for k, v in t.items() if k != "type"}, where, PATH_SPEC[kind])
    try:
        path = PATH_TYPES[kind](**kw)
        path.pack()  # validates the geometry
    except ValueError as exc:
        raise ConfigError(f"{p}{exc}") from None
    return path


def load_scenario(path, overrides: dict | None = None) -> Scenario:
    """Read and validate a scenario file (or the bundled scenario of that name, e.g.
    ``"wall-4ms"``); :class:`ConfigError` names the file and the key. ``overrides``:
    dotted paths of the document set before it is validated, as a campaign's grid sets
    them (``{"initial.speed": 6.0, "reference.speed": 6.0}``)."""
    from .bundled import scenario_path

    path = scenario_path(path)
    try:
        d = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None
    d.setdefault("name", path.stem)
    if overrides:
        from .campaign import set_dotted

        if not isinstance(overrides, dict):
            raise ConfigError(f"{path}: overrides: expected a table of dotted paths, got "
                              f"{type(overrides).__name__}")
        for key, value in overrides.items():
            set_dotted(d, key, value, f"{path}: overrides")
    return scenario_from_dict(d, str(path))


# --- the README's key tables -----------------------------------------------------------------
def readme_key_tables(text: str) -> str:
    """``text`` (the README) with every block's key table between its markers
    ``<!-- keys:NAME -->`` and ``<!-- /keys:NAME -->`` regenerated from the declarations."""
    from ..parameters import markdown_table

    for name, cls in BLOCKS.items():
        start, end = f"<!-- keys:{name} -->", f"<!-- /keys:{name} -->"
        i, j = text.find(start), text.find(end)
        if i < 0 or j < i:
            raise ValueError(f"README: no {start} ... {end} markers")
        text = text[: i + len(start)] + "\n" + markdown_table(cls) + "\n" + text[j:]
    return text

