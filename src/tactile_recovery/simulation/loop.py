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

One control step at time ``t``:

1. sensors: gyroscope at ``t``; the tactile domes read the vertex forces of the step that
   just ended (delayed by their latency); a motion-capture pose when one is due (delayed
   by its latency); the accelerometer's specific force of the step that just ended;
2. estimator (when on): the prediction from the previous step's commands (Eqs. 6-10), with
   the collision jump when a contact event rises -- the instrumented vertices' OR signal
   going from none to some -- then the motion-capture update;
3. controller: position and attitude loops on the estimate (or the truth when the
   estimator is off), the rate loop on the gyroscope (or the true rates);
4. physics: ``substeps`` Heun steps with the motor command held.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..control.cascade import cascade_control
from ..control.reflex import (accel_excess_direction, contact_location, recovery_point,
                              settle_count, tactile_direction)
from ..estimation.impulse import predict_impulse
from ..estimation.kf import EST_SIZE, N_ERR, jump_share, kf_predict, kf_update_pose
from ..math3d import quat_to_rotmat
from ..planning.field import reference_step
from ..sensing.sensors import imu_read, mocap_read, tactile_read
from ..sensing.sensors import rand_normal as _normal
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
def _run_trial(b, x, status, t_end, n_steps, dt, n_sub, log_every, veh, world, cp, ground_group,
               cpar, ref, bounds, end_on_ground, actuated, use_est, sp, ep, rp, rng, xe, P, logs,
               events, n_events, route):
    scal, inertia, inertia_inv, alloc, alloc_inv, fmin, fmax, vertices, rod_dirs = veh
    kinds, groups, prims, n_groups = world
    (L_state, L_acc, L_rate, L_thrust, L_fcmd, L_flags, L_vforce, L_force, L_status, L_est,
     L_pdiag, L_tact, L_gyro, L_accel, L_events, L_jump, L_pfull, L_reflex, L_ref) = logs
    # the reference: a line (ref rows) or a path flown as a vector field (Eqs. 12-18)
    on_path, paths, fp, known, n_known = route
    path_b = paths[b]
    known_b = known[b]
    p_des = np.zeros(3)
    v_des = np.zeros(3)
    yaw_tau = np.zeros(2)
    yaw_tau[0] = ref[b, 6]
    speed_cap = 0.0
    g1 = np.zeros(3)
    g2 = np.zeros(3)
    gm = np.zeros(3)
    log_full_p = L_pfull.shape[0] == L_state.shape[0]
    V = vertices.shape[0]
    ws = make_workspace(V, kinds.shape[1], n_groups)
    xb = x[b]
    # per-trial views made once, not every step (each view costs a reference count)
    kinds_b, groups_b, prims_b = kinds[b], groups[b], prims[b]
    p_b, v_b, q_b, w_b = xb[0:3], xb[3:6], xb[6:10], xb[10:13]
    rng_b = rng[b]
    xe_b = xe[b]
    P_b = P[b]
    pe_b, ve_b, qe_b, we_b = xe_b[0:3], xe_b[3:6], xe_b[6:10], xe_b[10:13]
    x_prev = np.empty(STATE_SIZE)
    Rm = np.empty((3, 3))
    Re = np.empty((3, 3))
    p_ref = np.empty(3)
    v_ref = np.empty(3)
    a_ff = np.zeros(3)
    acc = np.zeros(3)
    rate = np.zeros(3)
    fcmd = np.zeros(4)
    facc = np.zeros(3)
    vfacc = np.zeros((V, 3))
    flacc = np.zeros(V, dtype=np.int8)
    fstep = np.zeros(3)
    vfstep = np.zeros((V, 3))
    flstep = np.zeros(V, dtype=np.int8)
    # sensors and their delay lines
    gyro = np.zeros(3)
    accel = np.zeros(3)
    tact_now = np.zeros(V, dtype=np.bool_)
    tact_delay = int(sp[3])
    # disturbance kicks per step (std of dv, domega); packed after the vertex mask
    dist_v = sp[sp.shape[0] - 2]
    dist_w = sp[sp.shape[0] - 1]
    tact_ring = np.zeros((tact_delay + 1, V), dtype=np.bool_)
    tact_seen = False  # any instrumented vertex on, as the estimator last saw it
    mocap_delay = int(sp[7])
    mocap_ring = np.zeros((mocap_delay + 1, 7))
    mocap_due = np.zeros(mocap_delay + 1, dtype=np.bool_)
    # estimator scratch
    T12 = np.empty((N_ERR, N_ERR))
    S6 = np.empty((6, 6))
    K6 = np.empty((N_ERR, 6))
    dx12 = np.empty(N_ERR)
    dv = np.zeros(3)
    dw_world = np.zeros(3)
    dw_body = np.zeros(3)
    dv_step = np.zeros(3)
    dw_step = np.zeros(3)
    w_world = np.empty(3)
    active = np.zeros(V, dtype=np.bool_)
    acc_prev = np.zeros(3)
    rate_prev = np.zeros(3)
    ramp_left = 0  # steps of the current jump still to apply
    ramp_first = 0
    # reflex (Eq. 11)
    trigger = int(rp[0])
    reflex_on = False
    holding = False
    settle = 0
    reflex_steps = 0
    no_vertex = np.zeros(V, dtype=np.bool_)
    p_rec = np.zeros(3)
    n_c = np.zeros(3)
    T_prev = 0.0
    max_ev = events.shape[1]
    jump_steps = int(ep[12])
    quat_to_rotmat(q_b, Rm)
    imu_read(xb, Rm, scal[0], fstep, sp, rng_b, gyro, accel)  # at rest: thrust only
    h = dt / n_sub
    for i in range(3):
        p_des[i] = pe_b[i] if use_est else p_b[i]
    steps_in_row = 0
    events_in_row = 0
    for s in range(n_steps):
        k = s // log_every
        new_row = s % log_every == 0
        if new_row:
            # a new log row: the state at its start and the commands issued then
            for i in range(STATE_SIZE):
                L_state[k, b, i] = xb[i]
            L_status[k, b] = status[b]
            facc[:] = 0.0
            vfacc[:, :] = 0.0
            flacc[:] = 0
            steps_in_row = 0
            events_in_row = 0
        if status[b] != RUNNING:
            continue
        t = s * dt
        # 1. sensors (gyroscope and accelerometer were read at the end of the last step)
        slot = s % (tact_delay + 1)
        for i in range(V):
            tact_ring[slot, i] = tact_now[i]  # read at the end of the previous step
        delivered = (s - tact_delay) % (tact_delay + 1)
        any_on = False
        if s >= tact_delay:
            for i in range(V):
                active[i] = tact_ring[delivered, i]
                any_on = any_on or active[i]
        event = any_on and not tact_seen
        tact_seen = any_on
        mslot = s % (mocap_delay + 1)
        mocap_due[mslot] = False
        if np.floor(s * sp[4]) != np.floor((s - 1) * sp[4]):  # a sample at mocap_rate
            mocap_read(xb, sp, rng_b, mocap_ring[mslot])
            mocap_due[mslot] = True
        mdel = (s - mocap_delay) % (mocap_delay + 1)
        have_mocap = s >= mocap_delay and mocap_due[mdel]
        # the speed the controller believed before this step's news (Eq. 11's |v|)
        if use_est:
            speed_before = np.sqrt(ve_b[0] ** 2 + ve_b[1] ** 2 + ve_b[2] ** 2)
        else:
            speed_before = np.sqrt(v_b[0] ** 2 + v_b[1] ** 2 + v_b[2] ** 2)
        # 2. estimator
        if use_est:
            if event and ep[0] != 0.0:
                # the impulse model's jump from the pre-collision estimate (Eq. 5), applied
                # over the next jump_steps predictions (1: all at once, as the paper)
                quat_to_rotmat(qe_b, Re)
                for i in range(3):
                    w_world[i] = Re[i, 0] * we_b[0] + Re[i, 1] * we_b[1] + Re[i, 2] * we_b[2]
                predict_impulse(ve_b, w_world, Re, active, vertices, rod_dirs, scal[0],
                                inertia_inv, ep[1], ep[2], ep[3] != 0.0, dv, dw_world)
                for i in range(3):
                    dw_body[i] = (Re[0, i] * dw_world[0] + Re[1, i] * dw_world[1]
                                  + Re[2, i] * dw_world[2])
                    L_jump[k, b, i] += dv[i]
                    L_jump[k, b, 3 + i] += dw_body[i]
                ramp_left = jump_steps
                # the contact began about one step plus the tactile latency ago: the shares
                # of those steps come at once
                ramp_first = min(tact_delay + 1, jump_steps - 1)
            if s > 0:
                if ramp_left > 0:
                    share, used = jump_share(jump_steps, ramp_left, ramp_first)
                    ramp_left -= used - 1  # and the one below, after the prediction
                    for i in range(3):
                        dv_step[i] = share * dv[i]
                        dw_step[i] = share * dw_body[i]
                kf_predict(xe_b, P_b, acc_prev, rate_prev, ramp_left > 0, dv_step, dw_step, ep,
                           dt, T12)
                if ramp_left > 0:
                    ramp_left -= 1
            if have_mocap:
                kf_update_pose(xe_b, P_b, mocap_ring[mdel], ep, S6, K6, dx12)
        if event:
            events_in_row += 1
        if new_row:  # the estimate at the row's time, after this step's update
            for i in range(EST_SIZE):
                L_est[k, b, i] = xe_b[i]
            for i in range(N_ERR):
                L_pdiag[k, b, i] = P_b[i, i]
                if log_full_p:
                    for j in range(N_ERR):
                        L_pfull[k, b, i, j] = P_b[i, j]
        # the controller's view of the vehicle: the estimate, or the truth without a filter
        if use_est:
            quat_to_rotmat(qe_b, Re)
            pc, vc, wc = pe_b, ve_b, gyro
        else:
            quat_to_rotmat(q_b, Re)
            pc, vc, wc = p_b, v_b, w_b
        # 2b. reflex trigger (Eq. 11)
        if trigger != 0 and not reflex_on and actuated:
            fire = False
            if trigger == 1 and event:
                tactile_direction(Re, rod_dirs, active, n_c)
                fire = True
            elif trigger == 2:
                fire = accel_excess_direction(Re, accel, T_prev / scal[0], rp[1], n_c)
            if fire and recovery_point(pc, speed_before, n_c, rp[2], rp[8] != 0.0, p_rec):
                reflex_on = True
                holding = rp[7] == 0.0
                settle = 0
                reflex_steps = 0
                e = n_events[b]
                if e < max_ev:
                    events[b, e, 0] = t
                    bits = 0
                    for j in range(V):
                        if active[j] and trigger == 1:
                            bits += 1 << j
                    events[b, e, 10] = bits
                    for i in range(3):
                        events[b, e, 1 + i] = n_c[i]
                        events[b, e, 4 + i] = p_rec[i]
                    # the touched vertices locate the contact (the accelerometer knows none)
                    contact_location(pc, Re, vertices, active if trigger == 1 else no_vertex,
                                     scal[1], n_c, events[b, e, 7:10])
                    events[b, e, 11] = np.nan
                    events[b, e, 12] = 0.0
                n_events[b] = e + 1
        if reflex_on:
            reflex_steps += 1
            settle = settle_count(vc, Re, rp[3], rp[4], settle)
            done = settle >= int(rp[5])
            if done or reflex_steps >= int(rp[6]):
                reflex_on = False
                e = n_events[b] - 1
                if e < max_ev:
                    events[b, e, 11] = t
                    events[b, e, 12] = 1.0 if done else 2.0
                if on_path:
                    # section 4.2.2: a reflex that succeeded adds its contact location to
                    # the field; either way the reference restarts here, at rest
                    if done and e < max_ev and n_known[b] < known_b.shape[0]:
                        for i in range(3):
                            known_b[n_known[b], i] = events[b, e, 7 + i]
                        n_known[b] += 1
                    for i in range(3):
                        p_des[i] = pc[i]
                        v_des[i] = 0.0
                    speed_cap = 0.0
        if new_row:
            L_reflex[k, b] = 1 if reflex_on else 0
        # 3. controller
        if reflex_on or holding:
            for i in range(3):
                p_ref[i] = p_rec[i]
                v_ref[i] = 0.0
                a_ff[i] = 0.0
        elif on_path:
            speed_cap = reference_step(path_b, known_b, n_known[b], fp, dt, p_des, v_des,
                                       yaw_tau, speed_cap, a_ff, g1, g2, gm)
            for i in range(3):
                p_ref[i] = p_des[i]
                v_ref[i] = v_des[i]
        else:
            for i in range(3):
                p_ref[i] = ref[b, i] + ref[b, 3 + i] * t
                v_ref[i] = ref[b, 3 + i]
        yaw_ref = yaw_tau[0] if on_path else ref[b, 6]
        if new_row:
            for i in range(3):
                L_ref[k, b, i] = p_ref[i]
                L_ref[k, b, 3 + i] = v_ref[i]
            L_ref[k, b, 6] = yaw_ref
            L_ref[k, b, 7] = yaw_tau[1]
        T = 0.0
        if actuated:
            T = cascade_control(pc, vc, Re, wc, p_ref, v_ref, a_ff, yaw_ref, cpar, scal[0],
                                inertia, alloc_inv, fmin, fmax, acc, rate, fcmd)
        T_prev = T
        for i in range(3):
            acc_prev[i] = acc[i]
            rate_prev[i] = rate[i]
        if new_row:
            for i in range(3):
                L_acc[k, b, i] = acc[i]
                L_rate[k, b, i] = rate[i]
                L_gyro[k, b, i] = gyro[i]
                L_accel[k, b, i] = accel[i]
            L_thrust[k, b] = T
            for i in range(4):
                L_fcmd[k, b, i] = fcmd[i]
        # 4. physics (after a random disturbance kick, when asked for)
        if dist_v > 0.0 or dist_w > 0.0:
            for i in range(3):
                xb[3 + i] += dist_v * _normal(rng_b)
                xb[10 + i] += dist_w * _normal(rng_b)
        x_prev[:] = xb
        ground = False
        fstep[:] = 0.0
        vfstep[:, :] = 0.0
        flstep[:] = 0
        for _ in range(n_sub):
            if heun_step(xb, h, fcmd, scal, inertia, inertia_inv, alloc, vertices, kinds_b,
                         groups_b, prims_b, n_groups, cp, ground_group, ws, fstep, vfstep,
                         flstep):
                ground = True
        steps_in_row += 1
        for i in range(3):
            facc[i] += fstep[i]
            fstep[i] /= dt  # the step's mean contact force
        for i in range(V):
            flacc[i] = max(flacc[i], flstep[i])
            for j in range(3):
                vfacc[i, j] += vfstep[i, j]
                vfstep[i, j] /= dt
        # the tactile domes and the accelerometer sense this step's contact
        tactile_read(vfstep, sp, rng_b, tact_now)
        quat_to_rotmat(q_b, Rm)
        imu_read(xb, Rm, scal[0], fstep, sp, rng_b, gyro, accel)
        for i in range(V):
            if tact_now[i]:
                L_tact[k, b, i] = 1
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
            L_events[k, b] = events_in_row
    if status[b] == RUNNING:
        status[b] = COMPLETED
        t_end[b] = n_steps * dt


@njit(parallel=True, cache=True, error_model="numpy")
def simulate_kernel(x, status, t_end, n_steps, dt, n_sub, log_every, veh, world, cp,
                    ground_group, cpar, ref, bounds, end_on_ground, actuated, use_est, sp, ep,
                    rp, rng, xe, P, logs, events, n_events, route):
    """Run every trial of the batch ``x (B, 17)`` for ``n_steps`` control steps, in place."""
    for b in prange(x.shape[0]):
        _run_trial(b, x, status, t_end, n_steps, dt, n_sub, log_every, veh, world, cp,
                   ground_group, cpar, ref, bounds, end_on_ground, actuated, use_est, sp, ep,
                   rp, rng, xe, P, logs, events, n_events, route)
