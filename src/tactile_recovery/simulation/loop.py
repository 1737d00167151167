"""The batched closed loop: controller at the control rate, physics substeps in between.

One compiled kernel runs every trial of a batch from start to end (in parallel over
trials). Trials are independent: a trial's trajectory is bit-identical whether it runs alone
or in a batch of any size. Each trial ends on its own with an explicit status:

============= ===== ===========================================================
status        value meaning
============= ===== ===========================================================
running       0     (only inside the kernel)
completed     1     reached the scenario's duration
ground        2     a shell vertex touched the ground plane (``end_on_ground_contact``)
out_of_bounds 3     the centre of mass left the bounds box
non_finite    4     the state became NaN/inf; the last finite state is kept
============= ===== ===========================================================

The default control step is 2 ms (500 Hz, the prototype's onboard rate) with 4 physics
substeps of 0.5 ms. A default contact (k = 7000 N/m per vertex, the two front vertices of a
head-on impact sharing the 0.321 kg) oscillates at about 210 rad/s, so one substep spans
0.1 rad of it: Heun's amplitude error per substep is ``(w h)^4 / 8 ~ 1e-5`` and the contact
is resolved by some 30 substeps. ``tests/test_convergence.py`` checks that halving the step
changes the rebound speed of a 4 m/s head-on impact by less than 2 %.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..control.cascade import cascade_control
from ..math3d import quat_to_rotmat
from ..vehicle.dynamics import STATE_SIZE, heun_step, make_workspace

STATUS_NAMES = ("running", "completed", "ground_contact", "out_of_bounds", "non_finite")
RUNNING, COMPLETED, GROUND, OUT_OF_BOUNDS, NON_FINITE = range(5)


@njit(cache=True, error_model="numpy")
def _finite(x):
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


@njit(cache=True, error_model="numpy")
def _run_trial(b, x, status, t_end, n_steps, dt, n_sub, log_every, scal, inertia, inertia_inv,
               alloc, alloc_inv, fmin, fmax, vertices, kinds, groups, prims, n_groups, cp,
               ground_group, cpar, ref, bounds, end_on_ground, actuated, L_state, L_acc, L_rate,
               L_thrust, L_fcmd, L_flags, L_vforce, L_force, L_status):
    V = vertices.shape[0]
    ws = make_workspace(V, kinds.shape[1], n_groups)
    xb = x[b]
    # per-trial views made once, not every step (each view costs a reference count)
    kinds_b, groups_b, prims_b = kinds[b], groups[b], prims[b]
    p_b, v_b, q_b, w_b = xb[0:3], xb[3:6], xb[6:10], xb[10:13]
    x_prev = np.empty(STATE_SIZE)
    Rm = np.empty((3, 3))
    p_ref = np.empty(3)
    v_ref = np.empty(3)
    a_ff = np.zeros(3)
    acc = np.zeros(3)
    rate = np.zeros(3)
    fcmd = np.zeros(4)
    facc = np.zeros(3)
    vfacc = np.zeros((V, 3))
    flacc = np.zeros(V, dtype=np.int8)
    h = dt / n_sub
    steps_in_row = 0
    for s in range(n_steps):
        k = s // log_every
        if s % log_every == 0:
            # a new log row: the state at its start and the commands issued then
            for i in range(STATE_SIZE):
                L_state[k, b, i] = xb[i]
            L_status[k, b] = status[b]
            facc[:] = 0.0
            vfacc[:, :] = 0.0
            flacc[:] = 0
            steps_in_row = 0
        if status[b] != RUNNING:
            continue
        t = s * dt
        for i in range(3):
            p_ref[i] = ref[b, i] + ref[b, 3 + i] * t
            v_ref[i] = ref[b, 3 + i]
        T = 0.0
        if actuated:
            quat_to_rotmat(q_b, Rm)
            T = cascade_control(p_b, v_b, Rm, w_b, p_ref, v_ref, a_ff, ref[b, 6],
                                cpar, scal[0], inertia, alloc_inv, fmin, fmax, acc, rate, fcmd)
        if s % log_every == 0:
            for i in range(3):
                L_acc[k, b, i] = acc[i]
                L_rate[k, b, i] = rate[i]
            L_thrust[k, b] = T
            for i in range(4):
                L_fcmd[k, b, i] = fcmd[i]
        x_prev[:] = xb
        ground = False
        for _ in range(n_sub):
            if heun_step(xb, h, fcmd, scal, inertia, inertia_inv, alloc, vertices, kinds_b,
                         groups_b, prims_b, n_groups, cp, ground_group, ws, facc, vfacc, flacc):
                ground = True
        steps_in_row += 1
        # end of this trial?
        if not _finite(xb):
            xb[:] = x_prev
            status[b] = NON_FINITE
        elif ground and end_on_ground:
            status[b] = GROUND
        else:
            for i in range(3):
                if xb[i] < bounds[0, i] or xb[i] > bounds[1, i]:
                    status[b] = OUT_OF_BOUNDS
        if status[b] != RUNNING:
            t_end[b] = (s + 1) * dt
        if status[b] != RUNNING or s % log_every == log_every - 1 or s == n_steps - 1:
            inv = 1.0 / (steps_in_row * dt)
            for i in range(3):
                L_force[k, b, i] = facc[i] * inv
            for i in range(V):
                L_flags[k, b, i] = flacc[i]
                for j in range(3):
                    L_vforce[k, b, i, j] = vfacc[i, j] * inv
    if status[b] == RUNNING:
        status[b] = COMPLETED
        t_end[b] = n_steps * dt


@njit(parallel=True, cache=True, error_model="numpy")
def simulate_kernel(x, status, t_end, n_steps, dt, n_sub, log_every, scal, inertia, inertia_inv,
                    alloc, alloc_inv, fmin, fmax, vertices, kinds, groups, prims, n_groups, cp,
                    ground_group, cpar, ref, bounds, end_on_ground, actuated, L_state, L_acc, L_rate,
                    L_thrust, L_fcmd, L_flags, L_vforce, L_force, L_status):
    """Run every trial of the batch ``x (B, 17)`` for ``n_steps`` control steps, in place."""
    for b in prange(x.shape[0]):
        _run_trial(b, x, status, t_end, n_steps, dt, n_sub, log_every, scal, inertia,
                   inertia_inv, alloc, alloc_inv, fmin, fmax, vertices, kinds, groups, prims,
                   n_groups, cp, ground_group, cpar, ref, bounds, end_on_ground, actuated, L_state, L_acc,
                   L_rate, L_thrust, L_fcmd, L_flags, L_vforce, L_force, L_status)
