"""Compliant point contact at the shell vertices (paper section 6.1.1, Eqs. 28-31).

Per vertex in contact (signed distance ``d < 0`` to an obstacle with outward normal
``n_obs``, penetration ``delta = -d``, vertex velocity ``v_i``):

* normal force (Eq. 29 read as one-sided Kelvin-Voigt; docs/deviations.md):
  ``f_n = max(0, k delta - c (v_i . n_obs)) n_obs`` -- damping resists approach and
  separation and the force never pulls. ``damping_model="printed"`` selects the paper's
  printed ``(k delta - c |v_i . n_obs|) n_obs`` for comparison (it can pull).
* friction (Eq. 30): ``f_t = -mu |f_n| tanh(|v_t| / v_eps) v_t / |v_t|`` with ``v_t`` the
  tangential vertex velocity; the tanh regularises Coulomb friction near zero slip.
* sums (Eq. 31): ``f_c = sum f_i``, ``tau_c = sum (R r_i) x f_i``.
* the core (``vehicle.core_radius``, not in the paper): the same law at a sphere about the
  centre, which obstacles thin enough to pass between the vertices meet
  (:func:`shell_contact`; ``docs/contact.md``).

The defaults were chosen so that an unactuated head-on impact of the tensegrity shell
(two vertices touching) has an effective restitution near the estimator's ``e = 0.8`` and
lasts about 15 ms at any speed (a linear spring-damper's restitution and duration do not
depend on speed); ``docs/contact.md`` lists the measured figures.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..parameters import block, param, record
from ..world.sdf import KIND_NONE, primitive_sdf

DAMPING_MODELS = ("kelvin-voigt", "printed")

#: A contact force beyond the sum of the vertices' by more than this (N) is the core's.
CORE_FORCE_TOL = 1e-6
#: A point whose convex bound (shell_contact) clears every near primitive by more than this
#: (m) is not tested exactly: some 1e4 times the rounding of a distance 100 m from the origin.
CLEAR_MARGIN = 1e-9


@block("contact")
class ContactParams:
    """Per-vertex penalty contact parameters (SI units)."""

    stiffness: float = param(7000.0, "N/m", "normal stiffness per vertex",
                             lo=0, hi=1e9, lo_open=True)
    damping: float = param(5.0, "N s/m", "normal damping per vertex", lo=0, hi=1e7)
    friction: float = param(0.1, "", "Coulomb friction coefficient, vertex on obstacle",
                            lo=0, hi=10)
    slip_velocity: float = param(0.01, "m/s", "slip speed over which friction ramps up to "
                                 "its Coulomb value (tanh)", lo=0, hi=100, lo_open=True)
    damping_model: str = param("kelvin-voigt", "", "one-sided Kelvin-Voigt, or the paper's "
                               "Eq. 29 as printed (it can pull)", kind="choice",
                               choices=DAMPING_MODELS)

    def record(self) -> np.record:
        """What the contact kernels read."""
        return record(stiffness=self.stiffness, damping=self.damping, friction=self.friction,
                      slip_velocity=self.slip_velocity,
                      printed=self.damping_model == "printed")


@njit(cache=True, error_model="numpy", inline="always")
def vertex_contact_force(depth, n0, n1, n2, v0, v1, v2, cp):
    """Contact force ``(fx, fy, fz)`` on one vertex penetrating ``depth > 0`` (Eqs. 28-30)."""
    k, c, mu, v_eps = cp.stiffness, cp.damping, cp.friction, cp.slip_velocity
    vn = v0 * n0 + v1 * n1 + v2 * n2
    if cp.printed:
        fn = k * depth - c * abs(vn)  # Eq. 29 as printed
    else:
        fn = max(0.0, k * depth - c * vn)  # Eq. 29, one-sided Kelvin-Voigt
    f0, f1, f2 = fn * n0, fn * n1, fn * n2
    t0, t1, t2 = v0 - vn * n0, v1 - vn * n1, v2 - vn * n2
    vt = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    if vt > 1e-12:
        s = -mu * abs(fn) * math.tanh(vt / v_eps) / vt  # Eq. 30, regularised Coulomb
        f0 += s * t0
        f1 += s * t1
        f2 += s * t2
    return f0, f1, f2


@njit(cache=True, error_model="numpy", inline="always")
def contact_possible(p, v, dt, max_accel, shell_radius, kinds, prims):
    """The step's broad phase: whether any vertex of a shell centred at ``p`` moving at
    ``v`` can touch an obstacle within ``dt``. Without contact the centre's acceleration is
    at most ``max_accel`` (full thrust plus gravity), so it travels at most
    ``|v| dt + max_accel dt^2 / 2``; every vertex lies within ``shell_radius`` of it, and
    the distances are exact (1-Lipschitz): an obstacle farther from the centre than the
    sum is out of reach for the whole step, whatever the attitude does."""
    reach = shell_radius + math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) * dt + (
        0.5 * max_accel * dt * dt)
    for j in range(kinds.shape[0]):
        if kinds[j] != KIND_NONE:
            dc, _, _, _ = primitive_sdf(kinds[j], prims, j, p[0], p[1], p[2])
            if dc < reach:
                return True
    return False


@njit(cache=True, error_model="numpy", inline="always")
def shell_contact(p, R, v, w_world, vertices, kinds, groups, prims, n_groups, shell_radius,
                  core_radius, cp, ground_group, force, torque, vertex_force, flags, near, best_d,
                  best_n):
    """Sum the contact forces and torques on the shell (Eq. 31), and on its core.

    ``p``, ``R``, ``v``, ``w_world``: pose, velocity and world-frame angular velocity.
    Writes ``force`` (3), ``torque`` (3, world frame, about the centre of mass),
    ``vertex_force`` (V, 3) and ``flags`` (V; 1 in contact with anything, 2 in contact with
    the ground); ``near`` (P, 4), ``best_d`` (G) and ``best_n`` (G, 3) are scratch.
    Each obstacle (group) acts on a vertex at most once: for a compound, the part it
    penetrates deepest. Broad phase: a primitive farther than the shell radius from
    the centre cannot touch any vertex (the distances are exact, hence 1-Lipschitz).
    Per point: every primitive is convex, so its signed distance is a convex function of
    the point (the supremum of its supporting planes' distances) with the normal ``n`` at
    the centre as its gradient there, and lies above that tangent plane: a point ``x`` is
    at least ``dc + n . (x - p)`` from it (``dc`` the centre's distance), inside or out -- for
    a vertex ``dc + (R^T n) . r_i``, three multiply-adds in the body frame. A point that
    bound puts clear of every near primitive (by more than :data:`CLEAR_MARGIN`, far beyond
    the rounding of either expression) touches nothing and is skipped; the others take the
    exact distance as before, so the forces are the same, bit for bit.

    The core (``core_radius > 0``, ``vehicle.core_radius``): a sphere about the centre
    standing for what the rods enclose -- an obstacle thin enough to pass between the
    vertices (a pole under 0.075 m in radius fits through a face of the default shell)
    meets it instead of passing through the vehicle. It touches like a vertex (the same
    force law, at the point of the sphere facing the obstacle) but carries no dome: it adds
    to ``force`` and ``torque``, not to ``vertex_force`` or ``flags``. A plane reaches it
    only after a vertex has gone deeper than the shell's inradius less the core's (4.3 cm
    for the default shell; an unactuated 8 m/s head-on impact presses 3.4 cm), so a wall
    or the ground meets the vertices alone (docs/contact.md). Returns True when any vertex
    (or the core) touches the ground group.
    """
    V = vertices.shape[0]
    P = kinds.shape[0]
    for i in range(3):
        force[i] = 0.0
        torque[i] = 0.0
    for i in range(V):
        flags[i] = 0
        vertex_force[i, 0] = 0.0
        vertex_force[i, 1] = 0.0
        vertex_force[i, 2] = 0.0
    touched_ground = False
    any_near = False
    for j in range(P):
        near[j, 0] = np.inf  # not near
        if kinds[j] != KIND_NONE:
            dc, n0, n1, n2 = primitive_sdf(kinds[j], prims, j, p[0], p[1], p[2])
            if dc < shell_radius:
                any_near = True
                near[j, 0] = dc  # and the normal in the body frame, R^T n
                near[j, 1] = R[0, 0] * n0 + R[1, 0] * n1 + R[2, 0] * n2
                near[j, 2] = R[0, 1] * n0 + R[1, 1] * n1 + R[2, 1] * n2
                near[j, 3] = R[0, 2] * n0 + R[1, 2] * n1 + R[2, 2] * n2
    if not any_near:
        return False
    # the vertices, then (i = V, when core_radius > 0) the core: a point at the centre whose
    # surface lies core_radius out, touching at the point of its sphere facing the obstacle
    for i in range(V + 1 if core_radius > 0.0 else V):
        rad = 0.0 if i < V else core_radius
        possible = False  # the convex bound above: can this point touch a near primitive?
        for j in range(P):
            dc = near[j, 0]
            if dc < shell_radius:
                bound = dc - rad
                if i < V:
                    bound += (near[j, 1] * vertices[i, 0] + near[j, 2] * vertices[i, 1]
                              + near[j, 3] * vertices[i, 2])
                if bound <= CLEAR_MARGIN:
                    possible = True
                    break
        if not possible:
            continue
        r0 = r1 = r2 = 0.0
        if i < V:
            r0 = R[0, 0] * vertices[i, 0] + R[0, 1] * vertices[i, 1] + R[0, 2] * vertices[i, 2]
            r1 = R[1, 0] * vertices[i, 0] + R[1, 1] * vertices[i, 1] + R[1, 2] * vertices[i, 2]
            r2 = R[2, 0] * vertices[i, 0] + R[2, 1] * vertices[i, 1] + R[2, 2] * vertices[i, 2]
        x0, x1, x2 = p[0] + r0, p[1] + r1, p[2] + r2
        for g in range(n_groups):
            best_d[g] = 0.0
        for j in range(P):
            if near[j, 0] < shell_radius:
                d, n0, n1, n2 = primitive_sdf(kinds[j], prims, j, x0, x1, x2)
                d -= rad
                g = groups[j]
                if d < best_d[g]:
                    best_d[g] = d
                    best_n[g, 0] = n0
                    best_n[g, 1] = n1
                    best_n[g, 2] = n2
        fx = fy = fz = 0.0
        for g in range(n_groups):
            if best_d[g] < 0.0:
                n0, n1, n2 = best_n[g, 0], best_n[g, 1], best_n[g, 2]
                c0, c1, c2 = r0 - rad * n0, r1 - rad * n1, r2 - rad * n2  # the touching point
                # its velocity v_i = v + w x (R r_i)  (Eq. 2)
                f0, f1, f2 = vertex_contact_force(
                    -best_d[g], n0, n1, n2, v[0] + w_world[1] * c2 - w_world[2] * c1,
                    v[1] + w_world[2] * c0 - w_world[0] * c2,
                    v[2] + w_world[0] * c1 - w_world[1] * c0, cp)
                fx += f0
                fy += f1
                fz += f2
                torque[0] += c1 * f2 - c2 * f1
                torque[1] += c2 * f0 - c0 * f2
                torque[2] += c0 * f1 - c1 * f0
                if g == ground_group:
                    touched_ground = True
                if i < V:
                    flags[i] = 2 if g == ground_group else max(flags[i], 1)
        if i < V:
            vertex_force[i, 0] = fx
            vertex_force[i, 1] = fy
            vertex_force[i, 2] = fz
        force[0] += fx
        force[1] += fy
        force[2] += fz
    return touched_ground


@njit(cache=True, error_model="numpy", inline="always")
def core_touched(force, vertex_force):
    """Whether the core touched something: the contact ``force`` (3) beyond the sum of the
    vertices' ``vertex_force`` (V, 3) by more than :data:`CORE_FORCE_TOL` (the core has no
    dome, so it is in no flag; :func:`shell_contact`). A plane reaches the core only after a
    vertex has gone 4.3 cm deep (docs/contact.md), so this is an obstacle -- a thin pole
    between the vertices -- unless a vertex is that deep in the ground."""
    r0, r1, r2 = 0.0, 0.0, 0.0
    for i in range(vertex_force.shape[0]):
        r0 += vertex_force[i, 0]
        r1 += vertex_force[i, 1]
        r2 += vertex_force[i, 2]
    r0, r1, r2 = force[0] - r0, force[1] - r1, force[2] - r2
    return math.sqrt(r0 * r0 + r1 * r1 + r2 * r2) > CORE_FORCE_TOL


@njit(cache=True, error_model="numpy", inline="always")
def obstacle_touched(force, vertex_force, flags):
    """Obstacle contact -- anything but the ground pushing the shell: a vertex's flag 1
    (:func:`shell_contact`), or the core (:func:`core_touched`). The simulator's
    ``sim.window_after_contact`` and every metric of obstacle contact read this."""
    for i in range(flags.shape[0]):
        if flags[i] == 1:
            return True
    return core_touched(force, vertex_force)


@njit(cache=True, error_model="numpy")
def contact_rows(force, vertex_force, flags, core, obstacle):
    """Per log row (``force (T, B, 3)``, ``vertex_force (T, B, V, 3)``, ``flags (T, B, V)``):
    ``core (T, B)`` :func:`core_touched`, ``obstacle (T, B)`` :func:`obstacle_touched`."""
    for k in range(force.shape[0]):
        for b in range(force.shape[1]):
            core[k, b] = core_touched(force[k, b], vertex_force[k, b])
            obstacle[k, b] = obstacle_touched(force[k, b], vertex_force[k, b], flags[k, b])
