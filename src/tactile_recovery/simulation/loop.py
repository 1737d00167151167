"""The batched closed loop, as compiled stages: sense, estimate, reflex, reference, control,
physics, log.

Every trial of a batch owns one row of each array below (a leading batch axis); its
per-step state lives in a row of the structured array ``TrialArrays.loop`` (dtype
:data:`LOOP_STATE`), so the same :func:`trial_step` serves two drivers:

* :func:`simulate_kernel` runs each trial from start to end (in parallel over trials);
* :func:`step_kernel` advances every trial of the batch by one control step and returns,
  the state kept in the arrays between calls (for environments and fault injection).

Trials are independent: a trial's trajectory is bit-identical whether it runs alone or in a
batch of any size, and whether it is stepped or run whole. Each trial ends on its own with
an explicit status:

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

One control step at time ``t`` (:func:`trial_step`):

1. :func:`sense`: gyroscope at ``t``; the tactile domes read the vertex forces of the step
   that just ended (delayed by their latency); a motion-capture pose when one is due
   (delayed by its latency); the accelerometer's specific force of the step that just ended;
2. :func:`estimate` (when on): the prediction from the previous step's commands
   (Eqs. 6-10), with the collision jump when a contact event rises -- the instrumented
   vertices' OR signal going from none to some -- then the motion-capture update;
3. :func:`reflex` (Eq. 11): trigger, hold until settled, then the contact point joins the
   field (section 4.2.2);
4. :func:`reference`: the held recovery point, the path's vector field (Eqs. 12-18) or the
   scenario's line;
5. :func:`control`: the controller (``controller.type``; the cascade) on the estimate (or
   the truth when the estimator is off), the rate loop on the gyroscope (or the true rates);
6. :func:`physics`: ``substeps`` Heun steps with the motor command held, then the sensors
   read what the step did; the trial's end;
7. logging into the row of the log interval (:data:`LOG_FIELDS`).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit, prange

from ..control.cascade import CONTROLLERS, cascade_control, rates_control
from ..control.reflex import (REFLEX_RUNNING, REFLEX_SETTLED, REFLEX_STATE, contact_location,
                              reflex_progress, reflex_trigger)
from ..estimation.kf import (EST_SIZE, JUMP_STATE, N_ERR, filter_predict, jump_start,
                             kf_update_pose)
from ..math3d import quat_to_rotmat
from ..planning.field import reference_step
from ..sensing.sensors import imu_read, mocap_read, tactile_read
from ..sensing.sensors import rand_normal as _normal
from ..vehicle.dynamics import STATE_SIZE, heun_step, make_workspace

CONTROLLER_RATES = CONTROLLERS.index("rates")
STATUS_NAMES = ("running", "completed", "ground_contact", "out_of_bounds", "non_finite")
RUNNING, COMPLETED, GROUND, OUT_OF_BOUNDS, NON_FINITE = range(5)

#: Per-trial state carried from one control step to the next (one row per trial): the
#: filter's pending jump (estimation.kf.JUMP_STATE), the reflex (control.reflex.REFLEX_STATE)
#: and the loop's own.
LOOP_STATE = np.dtype(JUMP_STATE.descr + REFLEX_STATE.descr + [
    ("step", np.int64),  # control steps taken
    ("p_des", np.float64, 3), ("v_des", np.float64, 3),  # the path reference (Eqs. 16-17)
    ("yaw_tau", np.float64, 2),  # its yaw (Eq. 18) and tau_min
    ("speed_cap", np.float64),  # the reference's speed ramp
    ("a_ff", np.float64, 3),  # its acceleration, fed forward
    ("acc", np.float64, 3), ("rate", np.float64, 3), ("f_cmd", np.float64, 4),  # commands
    ("thrust_cmd", np.float64),  # the last collective thrust command, N
    ("tact_seen", np.bool_),  # any instrumented vertex on, as the estimator last saw it
    ("steps_in_row", np.int64), ("events_in_row", np.int64),  # the log row's aggregates
    ("force_sum", np.float64, 3),
])

#: The kernel's view of the vehicle: its scalar record and its arrays. (Records sit in
#: one-element arrays here: numba passes a record inside a tuple by value, and its calls
#: then fail to lower.)
VehicleKernel = namedtuple("VehicleKernel", "rec inertia inertia_inv alloc alloc_inv thrust_min "
                           "thrust_max vertices rod_dirs instrumented")
#: The packed obstacles of every trial (world.obstacles.PackedWorld).
WorldKernel = namedtuple("WorldKernel", "kinds groups prims n_groups ground_group bounds")
#: Each parameter block's kernel record.
ParamsKernel = namedtuple("ParamsKernel", "sim contact controller sensors estimator reflex field")
#: What each trial flies: a line (``ref`` rows) or its path as a vector field.
RouteKernel = namedtuple("RouteKernel", "on_path ref paths")
#: Everything a trial owns and carries from step to step (leading batch axis).
TrialArrays = namedtuple("TrialArrays", "x xe P rng loop status t_end gyro accel command "
                         "tact_now tact_ring active mocap_ring mocap_due vforce_sum flags_max "
                         "events n_events known n_known")
#: The log, one row per log interval (``SimLog`` names them for the user).
LOG_FIELDS = ("state", "acc", "rate", "thrust", "fcmd", "flags", "vforce", "force", "status",
              "est", "pdiag", "tact", "gyro", "accel", "events", "jump", "pfull", "reflex", "ref")
LogArrays = namedtuple("LogArrays", LOG_FIELDS)
#: Per-trial scratch, allocated once per trial by :func:`make_scratch`.
Scratch = namedtuple("Scratch", "ws x_prev Rm Re p_ref v_ref T12 S6 K6 dx12 w_world dw_world "
                     "force_step vforce_step flags_step no_vertex g1 g2 gm")


@njit(cache=True, error_model="numpy")
def make_scratch(n_vertices, n_prims, n_groups):
    return Scratch(make_workspace(n_vertices, n_prims, n_groups), np.empty(STATE_SIZE),
                   np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(3),
                   np.empty((N_ERR, N_ERR)), np.empty((6, 6)), np.empty((N_ERR, 6)),
                   np.empty(N_ERR), np.empty(3), np.zeros(3), np.zeros(3),
                   np.zeros((n_vertices, 3)), np.zeros(n_vertices, dtype=np.int8),
                   np.zeros(n_vertices, dtype=np.bool_), np.zeros(3), np.zeros(3), np.zeros(3))


@njit(cache=True, error_model="numpy")
def _finite(x):
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


@njit(cache=True, error_model="numpy")
def init_trial(b, pr, veh, route, tr, sc):
    """Trial ``b`` before its first step: the IMU at rest, the path reference at the start."""
    st = tr.loop[b]
    xb = tr.x[b]
    st.yaw_tau[0] = route.ref[b, 6]
    quat_to_rotmat(xb[6:10], sc.Rm)
    imu_read(xb, sc.Rm, veh.rec[0].mass, sc.force_step, pr.sensors[0], tr.rng[b], tr.gyro[b],
             tr.accel[b])
    src = tr.xe[b] if pr.sim[0].use_estimator else xb
    for i in range(3):
        st.p_des[i] = src[i]


@njit(cache=True, error_model="numpy")
def sense(b, s, pr, tr):
    """Stage 1: deliver the tactile signal and a motion-capture pose through their delay
    lines. Returns ``(contact event, mocap slot or -1)``; ``tr.active[b]`` holds the
    delivered tactile bits."""
    st = tr.loop[b]
    sp = pr.sensors[0]
    tact_delay = sp.tactile_delay_steps
    ring = tr.tact_ring[b]
    now = tr.tact_now[b]
    active = tr.active[b]
    V = now.shape[0]
    slot = s % (tact_delay + 1)
    for i in range(V):
        ring[slot, i] = now[i]  # read at the end of the previous step
    delivered = (s - tact_delay) % (tact_delay + 1)
    any_on = False
    if s >= tact_delay:
        for i in range(V):
            active[i] = ring[delivered, i]
            any_on = any_on or active[i]
    event = any_on and not st.tact_seen
    st.tact_seen = any_on
    mocap_delay = sp.mocap_delay_steps
    due = tr.mocap_due[b]
    mslot = s % (mocap_delay + 1)
    due[mslot] = False
    if np.floor(s * sp.mocap_per_step) != np.floor((s - 1) * sp.mocap_per_step):
        mocap_read(tr.x[b], sp, tr.rng[b], tr.mocap_ring[b, mslot])  # a sample at mocap_rate
        due[mslot] = True
    mdel = (s - mocap_delay) % (mocap_delay + 1)
    have_mocap = s >= mocap_delay and due[mdel]
    return event, mdel if have_mocap else -1


@njit(cache=True, error_model="numpy")
def estimate(b, s, k, event, mocap_slot, pr, veh, tr, logs, sc):
    """Stage 2: the filter -- the collision jump on a contact event (Eq. 5), spread over the
    jump's steps; the prediction (Eqs. 6-10); the motion-capture update."""
    st = tr.loop[b]
    ep = pr.estimator[0]
    xe_b = tr.xe[b]
    P_b = tr.P[b]
    if event and ep.collision_jump:
        jump_start(st, xe_b, tr.active[b], veh.vertices, veh.rod_dirs, veh.rec[0].mass,
                   veh.inertia_inv, ep, pr.sensors[0].tactile_delay_steps, sc.Re, sc.w_world,
                   sc.dw_world)
        for i in range(3):
            logs.jump[k, b, i] += st.dv[i]
            logs.jump[k, b, 3 + i] += st.dw_body[i]
    if s > 0:
        filter_predict(xe_b, P_b, st, st.acc, st.rate, ep, pr.sim[0].dt, sc.T12)
    if mocap_slot >= 0:
        kf_update_pose(xe_b, P_b, tr.mocap_ring[b, mocap_slot], ep, sc.S6, sc.K6, sc.dx12)


@njit(cache=True, error_model="numpy")
def reflex(b, t, event, pc, vc, speed_before, pr, veh, route, tr, sc):
    """Stage 3: the recovery reflex (Eq. 11) -- trigger, then hold until settled (or timed
    out); a reflex that settled adds its contact location to the trial's field (section
    4.2.2), and on a path the reference restarts where the vehicle is, at rest."""
    st = tr.loop[b]
    rp = pr.reflex[0]
    Re = sc.Re
    events = tr.events[b]
    max_ev = events.shape[0]
    active = tr.active[b]
    if rp.trigger != 0 and pr.sim[0].actuated and reflex_trigger(
            st, rp, rp.trigger, event, active, Re, veh.rod_dirs, tr.accel[b],
            st.thrust_cmd / veh.rec[0].mass, pc, speed_before):
        e = tr.n_events[b]
        if e < max_ev:
            ev = events[e]
            ev.t = t
            bits = 0
            for j in range(active.shape[0]):
                if active[j] and rp.trigger == 1:
                    bits += 1 << j
            ev.vertices = bits
            for i in range(3):
                ev.n_c[i] = st.n_c[i]
                ev.p_rec[i] = st.p_rec[i]
            # the touched vertices locate the contact (the accelerometer knows none)
            contact_location(pc, Re, veh.vertices, active if rp.trigger == 1 else sc.no_vertex,
                             veh.rec[0].shell_radius, st.n_c, ev.location)
            ev.t_end = np.nan
            ev.outcome = 0.0
        tr.n_events[b] = e + 1
    outcome = reflex_progress(st, rp, vc, Re)
    if outcome != REFLEX_RUNNING:
        done = outcome == REFLEX_SETTLED
        e = tr.n_events[b] - 1
        if e < max_ev:
            ev = events[e]
            ev.t_end = t
            ev.outcome = outcome
        if route.on_path:
            known_b = tr.known[b]
            n = tr.n_known[b]
            if done and e < max_ev and n < known_b.shape[0]:
                location = events[e].location
                for i in range(3):
                    known_b[n, i] = location[i]
                tr.n_known[b] = n + 1
            for i in range(3):
                st.p_des[i] = pc[i]
                st.v_des[i] = 0.0
            st.speed_cap = 0.0


@njit(cache=True, error_model="numpy")
def reference(b, t, pr, route, tr, sc):
    """Stage 4: the position reference -- the reflex's recovery point (held, at rest), the
    path's vector field (Eqs. 16-18) or the scenario's line. Returns the yaw reference."""
    st = tr.loop[b]
    p_ref, v_ref = sc.p_ref, sc.v_ref
    if st.reflex_on or st.holding:
        for i in range(3):
            p_ref[i] = st.p_rec[i]
            v_ref[i] = 0.0
            st.a_ff[i] = 0.0
    elif route.on_path:
        st.speed_cap = reference_step(route.paths[b], tr.known[b], tr.n_known[b], pr.field[0],
                                      pr.sim[0].dt, st.p_des, st.v_des, st.yaw_tau, st.speed_cap,
                                      st.a_ff, sc.g1, sc.g2, sc.gm)
        for i in range(3):
            p_ref[i] = st.p_des[i]
            v_ref[i] = st.v_des[i]
    else:
        ref = route.ref
        for i in range(3):
            p_ref[i] = ref[b, i] + ref[b, 3 + i] * t
            v_ref[i] = ref[b, 3 + i]
    return st.yaw_tau[0] if route.on_path else route.ref[b, 6]


@njit(cache=True, error_model="numpy")
def control(b, t, pc, vc, wc, yaw_ref, pr, veh, tr, sc):
    """Stage 5: the controller ``controller.type`` (the contract: docs/extending.md). It
    reads the vehicle as the estimator sees it (``pc``, ``vc``, the attitude ``sc.Re``, the
    rates ``wc``), the reference (``sc.p_ref``, ``sc.v_ref``, the feed-forward ``a_ff``,
    ``yaw_ref``), the time ``t`` and the trial's outside command ``tr.command[b]``; it
    writes the motor commands ``f_cmd`` and the world acceleration ``acc`` and body-rate
    ``rate`` commands the filter predicts with (Eqs. 6-9). Returns the collective thrust."""
    st = tr.loop[b]
    if not pr.sim[0].actuated:
        return 0.0
    cp = pr.controller[0]
    if cp.kind == CONTROLLER_RATES:
        return rates_control(tr.command[b], sc.Re, wc, cp, veh.rec[0].mass, veh.inertia,
                             veh.alloc_inv, veh.thrust_min, veh.thrust_max, st.acc, st.rate,
                             st.f_cmd)
    return cascade_control(pc, vc, sc.Re, wc, sc.p_ref, sc.v_ref, st.a_ff, yaw_ref, cp,
                           veh.rec[0].mass, veh.inertia, veh.alloc_inv, veh.thrust_min,
                           veh.thrust_max, st.acc, st.rate, st.f_cmd)


@njit(cache=True, error_model="numpy")
def physics(b, s, pr, veh, world, tr, sc):
    """Stage 6: a disturbance kick when asked for, ``substeps`` Heun steps with the motor
    command held, then the tactile domes and the IMU read what the step did; the trial's
    end (status, ``t_end``). Adds the step's contact impulse to the row's sums."""
    st = tr.loop[b]
    sim = pr.sim[0]
    xb = tr.x[b]
    rng_b = tr.rng[b]
    if sim.kick_v > 0.0 or sim.kick_w > 0.0:
        for i in range(3):
            xb[3 + i] += sim.kick_v * _normal(rng_b)
            xb[10 + i] += sim.kick_w * _normal(rng_b)
    sc.x_prev[:] = xb
    ground = False
    fstep, vfstep, flstep = sc.force_step, sc.vforce_step, sc.flags_step
    fstep[:] = 0.0
    vfstep[:, :] = 0.0
    flstep[:] = 0
    dt = sim.dt
    h = dt / sim.substeps
    for _ in range(sim.substeps):
        if heun_step(xb, h, st.f_cmd, veh.rec[0], veh.inertia, veh.inertia_inv, veh.alloc,
                     veh.vertices, world.kinds[b], world.groups[b], world.prims[b],
                     world.n_groups, pr.contact[0], world.ground_group, sc.ws, fstep, vfstep,
                     flstep):
            ground = True
    st.steps_in_row += 1
    vsum = tr.vforce_sum[b]
    fmax = tr.flags_max[b]
    for i in range(3):
        st.force_sum[i] += fstep[i]
        fstep[i] /= dt  # the step's mean contact force
    for i in range(vfstep.shape[0]):
        fmax[i] = max(fmax[i], flstep[i])
        for j in range(3):
            vsum[i, j] += vfstep[i, j]
            vfstep[i, j] /= dt
    # the tactile domes and the accelerometer sense this step's contact
    tactile_read(vfstep, pr.sensors[0], veh.instrumented, rng_b, tr.tact_now[b])
    quat_to_rotmat(xb[6:10], sc.Rm)
    imu_read(xb, sc.Rm, veh.rec[0].mass, fstep, pr.sensors[0], rng_b, tr.gyro[b], tr.accel[b])
    # end of this trial?
    if not _finite(xb):
        xb[:] = sc.x_prev
        tr.status[b] = NON_FINITE
    elif ground and sim.end_on_ground:
        tr.status[b] = GROUND
    else:
        bounds = world.bounds
        for i in range(3):
            if xb[i] < bounds[0, i] or xb[i] > bounds[1, i]:
                tr.status[b] = OUT_OF_BOUNDS
    if tr.status[b] != RUNNING:
        tr.t_end[b] = (s + 1) * dt


@njit(cache=True, error_model="numpy")
def log_row_start(b, k, tr, logs):
    """A new log row: the state at its start; the row's aggregates restart."""
    st = tr.loop[b]
    xb = tr.x[b]
    for i in range(STATE_SIZE):
        logs.state[k, b, i] = xb[i]
    logs.status[k, b] = tr.status[b]
    logs.jump[k, b, :] = 0.0  # (a fresh row is zero already; a reused one is not)
    logs.tact[k, b, :] = 0
    st.force_sum[:] = 0.0
    tr.vforce_sum[b][:, :] = 0.0
    tr.flags_max[b][:] = 0
    st.steps_in_row = 0
    st.events_in_row = 0


@njit(cache=True, error_model="numpy")
def log_estimate(b, k, tr, logs):
    """The estimate at the row's time, after this step's update."""
    xe_b = tr.xe[b]
    P_b = tr.P[b]
    for i in range(EST_SIZE):
        logs.est[k, b, i] = xe_b[i]
    full = logs.pfull.shape[0] == logs.state.shape[0]
    for i in range(N_ERR):
        logs.pdiag[k, b, i] = P_b[i, i]
        if full:
            for j in range(N_ERR):
                logs.pfull[k, b, i, j] = P_b[i, j]


@njit(cache=True, error_model="numpy")
def log_commands(b, k, yaw_ref, thrust, tr, logs, sc):
    """The reflex flag, the reference and the commands issued at the row's start."""
    st = tr.loop[b]
    logs.reflex[k, b] = 1 if st.reflex_on else 0
    for i in range(3):
        logs.ref[k, b, i] = sc.p_ref[i]
        logs.ref[k, b, 3 + i] = sc.v_ref[i]
    logs.ref[k, b, 6] = yaw_ref
    logs.ref[k, b, 7] = st.yaw_tau[1]
    for i in range(3):
        logs.acc[k, b, i] = st.acc[i]
        logs.rate[k, b, i] = st.rate[i]
        logs.gyro[k, b, i] = tr.gyro[b, i]
        logs.accel[k, b, i] = tr.accel[b, i]
    logs.thrust[k, b] = thrust
    for i in range(4):
        logs.fcmd[k, b, i] = st.f_cmd[i]


@njit(cache=True, error_model="numpy")
def log_row_end(b, k, dt, tr, logs):
    """The row's aggregates: mean contact forces, contact flags, contact events."""
    st = tr.loop[b]
    inv = 1.0 / (st.steps_in_row * dt)
    for i in range(3):
        logs.force[k, b, i] = st.force_sum[i] * inv
    vsum = tr.vforce_sum[b]
    fmax = tr.flags_max[b]
    for i in range(vsum.shape[0]):
        logs.flags[k, b, i] = fmax[i]
        for j in range(3):
            logs.vforce[k, b, i, j] = vsum[i, j] * inv
    logs.events[k, b] = st.events_in_row


@njit(cache=True, error_model="numpy")
def trial_step(b, s, k, new_row, end_row, pr, veh, world, route, tr, logs, sc):
    """One control step ``s`` of trial ``b``, logged into row ``k`` (``new_row``: the step
    starts it; ``end_row``: the row closes after it unless the trial ends first)."""
    st = tr.loop[b]
    if new_row:
        log_row_start(b, k, tr, logs)
    if tr.status[b] != RUNNING:
        return
    t = s * pr.sim[0].dt
    use_est = pr.sim[0].use_estimator
    xb = tr.x[b]
    xe_b = tr.xe[b]
    event, mocap_slot = sense(b, s, pr, tr)
    # the speed the controller believed before this step's news (Eq. 11's |v|)
    vb = xe_b[3:6] if use_est else xb[3:6]
    speed_before = np.sqrt(vb[0] ** 2 + vb[1] ** 2 + vb[2] ** 2)
    if use_est:
        estimate(b, s, k, event, mocap_slot, pr, veh, tr, logs, sc)
    if event:
        st.events_in_row += 1
    if new_row:
        log_estimate(b, k, tr, logs)
    # the controller's view of the vehicle: the estimate, or the truth without a filter
    if use_est:
        quat_to_rotmat(xe_b[6:10], sc.Re)
        pc, vc, wc = xe_b[0:3], xe_b[3:6], tr.gyro[b]
    else:
        quat_to_rotmat(xb[6:10], sc.Re)
        pc, vc, wc = xb[0:3], xb[3:6], xb[10:13]
    reflex(b, t, event, pc, vc, speed_before, pr, veh, route, tr, sc)
    yaw_ref = reference(b, t, pr, route, tr, sc)
    thrust = control(b, t, pc, vc, wc, yaw_ref, pr, veh, tr, sc)
    st.thrust_cmd = thrust
    if new_row:
        log_commands(b, k, yaw_ref, thrust, tr, logs, sc)
    physics(b, s, pr, veh, world, tr, sc)
    for i in range(veh.vertices.shape[0]):
        if tr.tact_now[b, i]:
            logs.tact[k, b, i] = 1
    if tr.status[b] != RUNNING or end_row:
        log_row_end(b, k, pr.sim[0].dt, tr, logs)
    st.step = s + 1


@njit(cache=True, error_model="numpy")
def _run_trial(b, pr, veh, world, route, tr, logs):
    sc = make_scratch(veh.vertices.shape[0], world.kinds.shape[1], world.n_groups)
    init_trial(b, pr, veh, route, tr, sc)
    n_steps, log_every = pr.sim[0].n_steps, pr.sim[0].log_every
    for s in range(n_steps):
        k = s // log_every
        trial_step(b, s, k, s % log_every == 0,
                   s % log_every == log_every - 1 or s == n_steps - 1,
                   pr, veh, world, route, tr, logs, sc)
    if tr.status[b] == RUNNING:
        tr.status[b] = COMPLETED
        tr.t_end[b] = n_steps * pr.sim[0].dt


@njit(parallel=True, cache=True, error_model="numpy")
def simulate_kernel(pr, veh, world, route, tr, logs):
    """Run every trial of the batch for ``pr.sim[0].n_steps`` control steps, in place."""
    for b in prange(tr.x.shape[0]):
        _run_trial(b, pr, veh, world, route, tr, logs)


@njit(parallel=True, cache=True, error_model="numpy")
def init_kernel(pr, veh, world, route, tr):
    """Prepare every trial of the batch for :func:`step_kernel`."""
    for b in prange(tr.x.shape[0]):
        sc = make_scratch(veh.vertices.shape[0], world.kinds.shape[1], world.n_groups)
        init_trial(b, pr, veh, route, tr, sc)


@njit(parallel=True, cache=True, error_model="numpy")
def step_kernel(pr, veh, world, route, tr, logs):
    """One control step of every running trial, logged into row 0 of ``logs``; a trial
    whose step count reaches ``pr.sim[0].n_steps`` completes."""
    for b in prange(tr.x.shape[0]):
        _step_trial(b, pr, veh, world, route, tr, logs)


@njit(cache=True, error_model="numpy")
def _step_trial(b, pr, veh, world, route, tr, logs):
    if tr.status[b] != RUNNING:
        return
    sc = make_scratch(veh.vertices.shape[0], world.kinds.shape[1], world.n_groups)
    s = tr.loop[b].step
    trial_step(b, s, 0, True, True, pr, veh, world, route, tr, logs, sc)
    if tr.status[b] == RUNNING and s + 1 >= pr.sim[0].n_steps:
        tr.status[b] = COMPLETED
        tr.t_end[b] = (s + 1) * pr.sim[0].dt
