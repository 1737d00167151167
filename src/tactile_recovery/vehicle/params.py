"""Vehicle parameters: mass, inertia, the tensegrity shell, rotors and motors.

Defaults are the paper's prototype (Table 3; shell and rotor geometry of the authors'
prototypes, docs/deviations.md). Every field can be overridden from a scenario's
``[vehicle]`` table. Body axes run along the shell's rods; the body x axis
points forward (toward the two front vertices, 1 and 3), z up.
"""

from __future__ import annotations

import numpy as np

from .. import validate as V
from ..errors import ConfigError
from ..math3d import GRAVITY
from ..parameters import block, derived, param

#: Vertex layout of the icosahedral tensegrity, in units of the rod length:
#: vertex ``i`` sits at ``l * (U[i] - 0.5)``.
ICOSAHEDRON_U = np.array(
    [
        [0, 0.5, 0.25], [1, 0.5, 0.25], [0, 0.5, 0.75], [1, 0.5, 0.75],
        [0.25, 0, 0.5], [0.25, 1, 0.5], [0.75, 0, 0.5], [0.75, 1, 0.5],
        [0.5, 0.25, 0], [0.5, 0.25, 1], [0.5, 0.75, 0], [0.5, 0.75, 1],
    ]
)  # fmt: skip
#: The six rods as vertex pairs: two along x, two along y, two along z.
ICOSAHEDRON_RODS = ((0, 1), (2, 3), (4, 5), (6, 7), (8, 9), (10, 11))


def tensegrity_vertices(rod_length: float) -> np.ndarray:
    """The 12 shell vertices (body frame, m) of an icosahedral tensegrity with this rod length."""
    return rod_length * (ICOSAHEDRON_U - 0.5)


def rod_directions(vertices: np.ndarray, rods) -> np.ndarray:
    """Per vertex, the unit direction of its rod pointing outward through that vertex.

    This is the estimator's assumed contact direction ``n_c`` (toward the obstacle), paper
    section 3: "the surface normal is assumed to align with the tensegrity beam".
    """
    dirs = np.full_like(vertices, np.nan)
    for a, b in rods:
        d = vertices[a] - vertices[b]
        d = d / np.linalg.norm(d)
        dirs[a], dirs[b] = d, -d
    if np.isnan(dirs).any():
        missing = sorted(set(np.nonzero(np.isnan(dirs).any(axis=1))[0].tolist()))
        raise ConfigError(f"vehicle.rods: vertices {missing} are on no rod")
    return dirs


def rod_cage_radius(vertices: np.ndarray, rods) -> float:
    """The rods' least distance from the centre (m): the radius of the sphere about the centre
    the rods enclose (0.25 of the rod length for the icosahedral tensegrity)."""
    v = np.asarray(vertices, dtype=float)
    best = np.inf
    for a, b in rods:
        d = v[b] - v[a]
        t = np.clip(-(v[a] @ d) / (d @ d), 0.0, 1.0)  # the rod's point nearest the centre
        best = min(best, float(np.linalg.norm(v[a] + t * d)))
    return best


def tensegrity_strings(vertices: np.ndarray, rods, per_vertex: int = 4) -> np.ndarray:
    """The strings of a tensegrity shell as vertex pairs ``(S, 2)``, from its geometry alone.

    Each vertex is tied to its ``per_vertex`` nearest vertices, leaving out its own rod and
    the ends of rods parallel to it. For the icosahedral shell these are the 24 edges of the
    icosahedron that do not join the ends of two parallel rods (all of one length,
    ``rod_length * sqrt(3/8)``).
    """
    v = np.asarray(vertices, dtype=float)
    dirs = rod_directions(v, rods)
    n = len(v)
    dist = np.linalg.norm(v[:, None] - v[None], axis=2)
    parallel = np.abs(dirs @ dirs.T) > 1.0 - 1e-9  # same rod or a parallel one (and itself)
    dist[parallel] = np.inf
    pairs = set()
    for i in range(n):
        order = np.argsort(dist[i], kind="stable")[:per_vertex]
        pairs.update((min(i, j), max(i, j)) for j in order if np.isfinite(dist[i, j]))
    return np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)


def _default_rotors() -> np.ndarray:
    # Order: front-left, rear-left, rear-right, front-right (x forward, y left).
    return np.array(
        [[0.0525, 0.040, 0.0], [-0.0525, 0.040, 0.0], [-0.0525, -0.040, 0.0], [0.0525, -0.040, 0.0]]
    )


def _inertia(v, where: str) -> np.ndarray:
    """3 numbers (the diagonal) or a 3x3 matrix, symmetric positive definite."""
    if not (isinstance(v, (list, tuple, np.ndarray)) and len(v) == 3):
        raise ConfigError(f"{where}: expected 3 numbers (the diagonal) or a 3x3 matrix, got {v!r}")
    if all(isinstance(r, (list, tuple, np.ndarray)) for r in v):
        m = np.array(V.matrix(v, where, 3, 3))
    else:
        m = np.diag(V.vector(v, where, 3))
    if not np.allclose(m, m.T) or np.linalg.eigvalsh(m).min() <= 0:
        raise ConfigError(f"{where}: must be symmetric positive definite")
    return m


def _points(rows):
    return lambda v, where: np.array(V.matrix(v, where, 3, rows), dtype=float)


def _rods(v, where: str) -> tuple:
    data = v.tolist() if isinstance(v, np.ndarray) else v
    if not isinstance(data, (list, tuple)) or not data:
        raise ConfigError(f"{where}: expected a list of [i, j] vertex pairs, got {v!r}")
    out = []
    for i, r in enumerate(data):
        if not (isinstance(r, (list, tuple)) and len(r) == 2):
            raise ConfigError(f"{where}[{i}]: expected a pair [i, j], got {r!r}")
        out.append(tuple(V.number(int(x) if isinstance(x, np.integer) else x, f"{where}[{i}]",
                                  0, 10_000, integer=True) for x in r))
    return tuple(out)


def _spin(v, where: str) -> np.ndarray:
    a = np.asarray(v, dtype=float) if isinstance(v, (list, tuple, np.ndarray)) else None
    if a is None or a.shape != (4,) or not np.all(np.abs(a) == 1):
        raise ConfigError(f"{where}: must be 4 values, each +1 or -1, got {v!r}")
    return a


@block("vehicle")
class VehicleParams:
    """Rigid-body, shell and actuator parameters of one vehicle (SI units, body frame; the
    paper's prototype, Table 3)."""

    mass: float = param(0.321, "kg", "mass", lo=0, hi=1000, lo_open=True)
    inertia: np.ndarray = param(np.diag([6.21e-4, 9.62e-4, 9.22e-4]), "kg m^2", "3 numbers "
                                "(the diagonal, body axes along the rods) or a 3x3 matrix",
                                kind="custom", reader=_inertia,
                                range_text="symmetric positive definite")
    rod_length: float = param(0.22, "m", "the shell's rod length; re-derives the 12 vertices "
                              "unless vertices is given", lo=0, hi=100, lo_open=True)
    vertices: np.ndarray | None = param(None, "m", "shell vertices [[x, y, z], ...] (default: "
                                        "the icosahedral tensegrity of rod_length)",
                                        kind="custom", reader=_points(None), optional=True,
                                        range_text="rows of 3 numbers")
    rods: tuple = param(ICOSAHEDRON_RODS, "", "vertex pairs; each vertex's outward rod "
                        "direction is its n_c", kind="custom", reader=_rods,
                        range_text="pairs of vertex indices, every vertex on one")
    rotor_positions: np.ndarray = param(_default_rotors(), "m", "4 rotor centres (front-left, "
                                        "rear-left, rear-right, front-right)", kind="custom",
                                        reader=_points(4), range_text="4 rows of 3 numbers")
    rotor_spin: np.ndarray = param(np.array([1.0, -1.0, 1.0, -1.0]), "", "+1 where a rotor's "
                                   "reaction yaw torque is +z per newton", kind="custom",
                                   reader=_spin, range_text="4 values, each +1 or -1")
    thrust_min: np.ndarray = param(np.full(4, 0.08), "N", "lowest motor thrust, one number "
                                   "or 4", kind="floats", size=4, scalar_ok=True, array=True,
                                   lo=0, hi=1e4)
    thrust_max: np.ndarray = param(np.full(4, 2.6), "N", "highest motor thrust, one number "
                                   "or 4", kind="floats", size=4, scalar_ok=True, array=True,
                                   lo=0, hi=1e4, lo_open=True)
    yaw_torque_coeff: float = param(0.009975, "m", "yaw reaction torque per newton of thrust",
                                    lo=0, hi=10, lo_open=True)
    motor_time_constant: float = param(0.02, "s", "first-order motor thrust lag",
                                       lo=0, hi=10, lo_open=True)
    core_radius: float | None = param(None, "m", "a sphere about the centre that stands for "
                                      "the interior in contact (the frame, motors and "
                                      "propellers the rods enclose): an obstacle thin enough to "
                                      "pass between the vertices meets it (default: the rods' "
                                      "least distance from the centre, 0.055 m for the default "
                                      "shell); 0 = contact at the vertices only (the paper)",
                                      lo=0, hi=100, optional=True)

    def check(self) -> None:
        """The rules that join fields (the shell, the motors' range, the allocation)."""
        # vertices and core_radius left to None are derived (parameters.derived): a copy with
        # another rod_length, vertices or rods derives them again
        if self.vertices is None:
            self.vertices = derived(self, tensegrity_vertices(self.rod_length))
        if np.any(self.thrust_max <= self.thrust_min):
            raise ConfigError("vehicle.thrust_min/thrust_max: need thrust_min < thrust_max")
        if self.thrust_max.sum() <= self.mass * GRAVITY:
            raise ConfigError(
                f"vehicle.thrust_max: total {self.thrust_max.sum():.2f} N cannot lift "
                f"{self.mass} kg"
            )
        for r in self.rods:
            if not all(0 <= i < len(self.vertices) for i in r):
                raise ConfigError(f"vehicle.rods: {list(r)} is not a pair of vertex indices")
        rod_directions(self.vertices, self.rods)  # raises on vertices without a rod
        if self.core_radius is None:
            self.core_radius = derived(self, rod_cage_radius(self.vertices, self.rods))
        elif self.core_radius >= self.shell_radius:
            raise ConfigError(f"vehicle.core_radius: {self.core_radius} m must be less than the "
                              f"shell radius ({self.shell_radius:.3f} m)")
        if np.linalg.matrix_rank(self.allocation_matrix()) < 4:
            raise ConfigError("vehicle.rotor_positions/rotor_spin: allocation matrix is singular")

    # Derived quantities ---------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def vertex_normals(self) -> np.ndarray:
        """Per vertex, the outward rod direction (the estimator's assumed ``n_c``)."""
        return rod_directions(self.vertices, self.rods)

    @property
    def strings(self) -> np.ndarray:
        """The shell's strings as vertex pairs (:func:`tensegrity_strings`)."""
        return tensegrity_strings(self.vertices, self.rods)

    @property
    def shell_radius(self) -> float:
        """Largest vertex distance from the centre of mass (0.123 m for the default shell)."""
        return float(np.linalg.norm(self.vertices, axis=1).max())

    def allocation_matrix(self) -> np.ndarray:
        """Map motor thrusts ``f`` (4,) to ``[collective thrust, tau_x, tau_y, tau_z]`` (body).

        Each rotor pushes along body +z at ``r_i``: torque ``r_i x (0, 0, f_i)`` plus its
        reaction yaw torque ``spin_i * yaw_torque_coeff * f_i``. The plant and the mixer both
        use this one matrix.
        """
        r = self.rotor_positions
        return np.vstack(
            [
                np.ones(len(r)),
                r[:, 1],
                -r[:, 0],
                self.rotor_spin * self.yaw_torque_coeff,
            ]
        )

    def hover_thrust(self) -> float:
        return self.mass * GRAVITY


def vehicle_preset(name: str) -> VehicleParams:
    """A named vehicle preset. ``tensegrity``: the paper's prototype with sensors everywhere."""
    if name == "tensegrity":
        return VehicleParams()
    raise ConfigError(f"vehicle.preset: unknown preset {name!r} (allowed: 'tensegrity')")

