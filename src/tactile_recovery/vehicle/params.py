"""Vehicle parameters: mass, inertia, the tensegrity shell, rotors and motors.

Defaults are SPEC section 3 (the paper's prototype, Table 3). Every field can be overridden
from a scenario's ``[vehicle]`` table. Body axes run along the shell's rods; the body x axis
points forward (toward the two front vertices, 1 and 3), z up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Vertex layout of the icosahedral tensegrity, in units of the rod length (SPEC section 3):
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
        raise ValueError(f"vehicle.rods: vertices {missing} are on no rod")
    return dirs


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


@dataclass
class VehicleParams:
    """Rigid-body, shell and actuator parameters of one vehicle (SI units, body frame)."""

    mass: float = 0.321
    inertia: np.ndarray = field(default_factory=lambda: np.diag([6.21e-4, 9.62e-4, 9.22e-4]))
    rod_length: float = 0.22
    #: (12, 3) shell vertices; ``None`` derives them from ``rod_length``.
    vertices: np.ndarray | None = None
    rods: tuple = ICOSAHEDRON_RODS
    rotor_positions: np.ndarray = field(default_factory=_default_rotors)
    #: +1 where a rotor's reaction yaw torque is +z (body) per newton of thrust, -1 otherwise.
    rotor_spin: np.ndarray = field(default_factory=lambda: np.array([1.0, -1.0, 1.0, -1.0]))
    thrust_min: np.ndarray = field(default_factory=lambda: np.full(4, 0.08))
    thrust_max: np.ndarray = field(default_factory=lambda: np.full(4, 2.6))
    #: Yaw reaction torque per unit thrust, m.
    yaw_torque_coeff: float = 0.009975
    #: First-order motor thrust time constant, s.
    motor_time_constant: float = 0.02

    def __post_init__(self) -> None:
        self.inertia = np.asarray(self.inertia, dtype=float)
        if self.inertia.shape == (3,):
            self.inertia = np.diag(self.inertia)
        if self.vertices is None:
            self.vertices = tensegrity_vertices(self.rod_length)
        self.vertices = np.asarray(self.vertices, dtype=float)
        self.rotor_positions = np.asarray(self.rotor_positions, dtype=float)
        n_rot = self.rotor_positions.shape[0]
        self.rotor_spin = np.asarray(self.rotor_spin, dtype=float)
        self.thrust_min = np.broadcast_to(np.asarray(self.thrust_min, dtype=float), (n_rot,)).copy()
        self.thrust_max = np.broadcast_to(np.asarray(self.thrust_max, dtype=float), (n_rot,)).copy()
        self.rods = tuple(tuple(int(i) for i in r) for r in self.rods)
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field when a parameter is physically impossible."""
        if not (np.isfinite(self.mass) and self.mass > 0):
            raise ValueError(f"vehicle.mass: must be a positive number, got {self.mass}")
        if self.inertia.shape != (3, 3) or not np.isfinite(self.inertia).all():
            raise ValueError("vehicle.inertia: must be 3 positive numbers (diagonal) or a 3x3 matrix")
        if not np.allclose(self.inertia, self.inertia.T) or np.linalg.eigvalsh(self.inertia).min() <= 0:
            raise ValueError("vehicle.inertia: must be symmetric positive definite")
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or len(self.vertices) < 1:
            raise ValueError("vehicle.vertices: must be a list of [x, y, z] points")
        n_rot = self.rotor_positions.shape[0]
        if self.rotor_positions.shape != (4, 3):
            raise ValueError("vehicle.rotor_positions: must be 4 points [x, y, z] (a quadrotor)")
        if self.rotor_spin.shape != (n_rot,) or not np.all(np.abs(self.rotor_spin) == 1):
            raise ValueError("vehicle.rotor_spin: must be 4 values, each +1 or -1")
        if np.any(self.thrust_min < 0) or np.any(self.thrust_max <= self.thrust_min):
            raise ValueError("vehicle.thrust_min/thrust_max: need 0 <= thrust_min < thrust_max")
        if self.thrust_max.sum() <= self.mass * 9.81:
            raise ValueError(
                f"vehicle.thrust_max: total {self.thrust_max.sum():.2f} N cannot lift "
                f"{self.mass} kg"
            )
        if not self.motor_time_constant > 0:
            raise ValueError("vehicle.motor_time_constant: must be > 0 s")
        if not self.yaw_torque_coeff > 0:
            raise ValueError("vehicle.yaw_torque_coeff: must be > 0 m")
        for r in self.rods:
            if len(r) != 2 or not all(0 <= i < len(self.vertices) for i in r):
                raise ValueError(f"vehicle.rods: {list(r)} is not a pair of vertex indices")
        rod_directions(self.vertices, self.rods)  # raises on vertices without a rod
        if np.linalg.matrix_rank(self.allocation_matrix()) < 4:
            raise ValueError("vehicle.rotor_positions/rotor_spin: allocation matrix is singular")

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
        return self.mass * 9.81


def vehicle_preset(name: str) -> VehicleParams:
    """A named vehicle preset. ``tensegrity``: the paper's prototype with sensors everywhere."""
    if name == "tensegrity":
        return VehicleParams()
    raise ValueError(f"vehicle.preset: unknown preset {name!r} (allowed: 'tensegrity')")

