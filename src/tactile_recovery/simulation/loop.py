"""The batched closed loop: sense, estimate, reflex, reference, control, physics, log.

Every trial of a batch owns one row of each array below (a leading batch axis); its
per-step state lives in a row of the structured array ``TrialArrays.loop`` (dtype
:data:`LOOP_STATE`), so the one step of :func:`run_steps` serves two drivers:

* :func:`simulate_kernel` runs each trial from start to end (in parallel over trials);
* :func:`step_kernel` advances every trial of the batch by some control steps and returns,
  the state kept in the arrays between calls (``simulation.Batch``: environments, fault
  injection, outer loops).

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

With ``sim.window_after_contact`` a trial also completes that long after its first obstacle
contact (or, without one, that long before its duration).

The default control step is 2 ms (500 Hz, the prototype's onboard rate) with 4 physics
substeps of 0.5 ms. A default contact (k = 7000 N/m per vertex, the two front vertices of a
head-on impact sharing the 0.321 kg) oscillates at about 210 rad/s, so one substep spans
0.1 rad of it: Heun's amplitude error per substep is ``(w h)^4 / 8 ~ 1e-5`` and the contact
is resolved by some 30 substeps. ``tests/test_convergence.py`` checks that halving the step
changes the rebound speed of a 4 m/s head-on impact by less than 2 %.

One control step at time ``t``, the numbered sections of :func:`run_steps`, each a call of
the compiled rules it is made of (the same ones the Python classes for one's own loop call):

1. sense: gyroscope at ``t``; the tactile domes read the vertex forces of the step that
   just ended (delayed by their latency); a motion-capture pose when one is due (delayed by
   its latency); the accelerometer's specific force of the step that just ended;
2. estimate (when on): ``jump_start`` when a contact event rises -- the instrumented
   vertices' OR signal going from none to some --, ``filter_predict`` from the previous
   step's commands (Eqs. 6-10), ``kf_update_rates`` on the gyroscope (unless
   ``estimator.gyro_update = false``, the paper's filter), ``kf_update_pose_delayed`` on a
   motion-capture pose, against the estimate of the time it was taken
   (``estimator.mocap_stamped``, ``mocap_delay``; ``CollisionAwareFilter``);
3. reflex (Eq. 11): ``reflex_trigger``, ``reflex_progress`` (``Reflex``); a settled one's
   contact point joins the field (section 4.2.2);
4. reference: the held recovery point, ``reference_step`` on the path's vector field
   (Eqs. 12-18; ``FieldReference``) or the scenario's line;
5. control: the controller ``controller.type`` (``cascade_control``, ``rates_control`` or
   ``acceleration_control``;
   the contract in docs/extending.md; while a reflex runs the cascade is
   ``recovery_control``, unless ``reflex.recovery = "paper"``; with ``controller.righting =
   "predicted"`` its braked turn's constants come from ``predict_righting``) on the estimate
   (or the truth when the estimator is off), the rate loop on the gyroscope (or the true
   rates);
6. physics: ``substeps`` ``heun_step`` with the motor command held (one call of
   ``heun_steps``), then the sensors read what the step did; the trial's end;
7. log: into the row of the log interval (:data:`LOG_FIELDS`).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit, prange

from ..contact.model import contact_possible, obstacle_touched
from ..control.cascade import (CONTROLLERS, RIGHTING_PREDICTED, STAGE_BRAKING,
                               acceleration_control, cascade_control, motor_model_step,
                               predict_righting, rates_control, recovery_control)
from ..control.reflex import (RECOVERIES, REFLEX_RUNNING, REFLEX_SETTLED, REFLEX_STATE,
                              reflex_progress, reflex_trigger)
from ..estimation.kf import (EST_SIZE, JUMP_STATE, N_ERR, filter_predict, jump_start,
                             kf_update_pose_delayed, kf_update_rates, pose_gate,
                             pose_history_store)
from ..math3d import quat_to_rotmat
from ..planning.clearance import learn_point
from ..planning.field import reference_step
from ..sensing.sensors import imu_read, mocap_read, rand_uniform, tactile_read
from ..sensing.sensors import rand_normal as _normal
from ..sensing.touch import drop_stuck, touch_confirmed
from ..vehicle.dynamics import STATE_SIZE, heun_steps, make_workspace
from .faults import (POSE_REJECTED, POSE_RESET, STUCK_DETECTED, TOUCH_REJECTED, faults_start,
                     imu_faults, log_fault, mocap_available, mocap_faults, motor_faults,
                     tactile_faults)

CONTROLLER_RATES = CONTROLLERS.index("rates")
CONTROLLER_ACCELERATION = CONTROLLERS.index("acceleration")
RECOVERY_UPRIGHT = RECOVERIES.index("upright")
STATUS_NAMES = ("running", "completed", "ground_contact", "out_of_bounds", "non_finite")
RUNNING, COMPLETED, GROUND, OUT_OF_BOUNDS, NON_FINITE = range(5)

#: Per-trial state carried from one control step to the next (one row per trial): the
#: filter's pending jump (estimation.kf.JUMP_STATE), the reflex (control.reflex.REFLEX_STATE)
#: and the loop's own. (The step count comes first: a record whose first fields are another
#: record's is taken by numba as a subtype of it, an experimental feature it warns about.)
LOOP_STATE = np.dtype([("step", np.int64)] + JUMP_STATE.descr + REFLEX_STATE.descr + [
    ("p_des", np.float64, 3), ("v_des", np.float64, 3),  # the path reference (Eqs. 16-17)
    ("yaw_tau", np.float64, 2),  # its yaw (Eq. 18) and tau_min
    ("speed_cap", np.float64),  # the reference's speed ramp
    ("a_ff", np.float64, 3),  # its acceleration, fed forward
    ("acc", np.float64, 3), ("rate", np.float64, 3), ("f_cmd", np.float64, 4),  # commands
    ("f_model", np.float64, 4),  # the controller's model of the motors' thrusts
    ("thrust_cmd", np.float64),  # the last collective thrust command, N
    ("recovery_stage", np.int64),  # the recovery controller's stage (control.cascade)
    ("righting_law", np.int64),  # the row of controller.righting_policies the braked turn flies
    ("replan_at", np.int64),  # the step its prediction is next checked at (righting = "predicted")
    ("yaw_hold", np.float64),  # a line's or turn's yaw at the last reflex's trigger
    ("tact_seen", np.bool_),  # any instrumented vertex on, as the estimator last saw it
    ("steps_in_row", np.int64), ("events_in_row", np.int64),  # the log row's aggregates
    ("force_sum", np.float64, 3),
    # injected faults (simulation.faults): the false touch under way and the next one's
    # time, and which one-off faults have been logged
    ("ft_next", np.float64), ("ft_end", np.float64), ("ft_vertex", np.int64),
    ("stuck_logged", np.bool_), ("outage_logged", np.bool_), ("outlier_done", np.bool_),
    ("sat_logged", np.bool_),
    # touch conditioning (sensing.touch) and the gate's limit on rejections
    ("touch_pending", np.int64),  # steps left for the accelerometer to confirm a touch
    ("rejected", np.int64),  # motion-capture poses the gate rejected in a row
    ("mocap_last", np.int64),  # the step the last pose sent arrives at (faults.mocap_jitter)
    ("contact_began", np.int64),  # the step the last contact jump's contact began (est.)
    ("window_end", np.int64),  # sim.window_after_contact: the step the trial ends at (0: no contact yet)
])

#: The kernel's view of the vehicle: its scalar record and its arrays. (Records sit in
#: one-element arrays here: numba passes a record inside a tuple by value, and its calls
#: then fail to lower.)
VehicleKernel = namedtuple("VehicleKernel", "rec inertia inertia_inv alloc alloc_inv thrust_min "
                           "thrust_max vertices rod_dirs instrumented stuck dead")
#: The packed obstacles of every trial (world.obstacles.PackedWorld).
WorldKernel = namedtuple("WorldKernel", "kinds groups prims n_groups ground_group bounds")
#: Each parameter block's kernel record.
ParamsKernel = namedtuple("ParamsKernel", "sim contact controller sensors estimator reflex field "
                          "faults")
#: What each trial flies: a line (``ref`` rows) or its path as a vector field.
RouteKernel = namedtuple("RouteKernel", "on_path ref paths")
#: Everything a trial owns and carries from step to step (leading batch axis).
TrialArrays = namedtuple("TrialArrays", "x xe P rng loop status t_end gyro accel command "
                         "tact_now tact_ring active mocap_ring mocap_due pose_hist vforce_sum "
                         "flags_max events n_events known known_meta n_known fault_events "
                         "n_fault_events fault_counts tact_on_steps tact_dropped touch_set")
#: The log, one row per log interval (``SimLog`` names them for the user).
LOG_FIELDS = ("state", "acc", "rate", "thrust", "fcmd", "flags", "vforce", "force", "status",
              "est", "pdiag", "tact", "gyro", "accel", "events", "jump", "pfull", "reflex", "ref")
LogArrays = namedtuple("LogArrays", LOG_FIELDS)


@njit(cache=True, error_model="numpy", inline="always")
def turn_reference(ref, t, p, v, a):
    """A coordinated turn at constant speed: ``ref = [p0, v0, yaw0, w]``, the horizontal
    velocity rotating about world z at ``w`` (rad/s, left positive), the vertical one kept.
    Writes the position ``p``, velocity ``v`` and acceleration ``a`` (``w e3 x v``, fed
    forward) at time ``t``."""
    w = ref[7]
    c, s = np.cos(w * t), np.sin(w * t)
    vx, vy = ref[3], ref[4]
    v[0] = c * vx - s * vy
    v[1] = s * vx + c * vy
    v[2] = ref[5]
    p[0] = ref[0] + (s * vx - (1.0 - c) * vy) / w
    p[1] = ref[1] + ((1.0 - c) * vx + s * vy) / w
    p[2] = ref[2] + ref[5] * t
    a[0] = -w * v[1]
    a[1] = w * v[0]
    a[2] = 0.0


@njit(cache=True, error_model="numpy")
def _finite(x):
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


#: Scratch of :func:`run_steps` (:func:`make_scratch`): written before it is read in every
#: step, so one set serves any number of trials in turn -- one per trial in
#: :func:`simulate_kernel`, one per chunk of trials in :func:`step_kernel`.
Scratch = namedtuple("Scratch", "ws x_prev Rm Re p_ref v_ref T12 S6 K6 dx12 w_world dw_world "
                     "fstep vfstep flstep g1 g2 gm f_act x_start x_pred R_pred f_pred zd")


@njit(cache=True, error_model="numpy")
def make_scratch(n_vertices, n_prims, n_groups):
    return Scratch(make_workspace(n_vertices, n_prims, n_groups), np.empty(STATE_SIZE),
                   np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(3),
                   np.empty((N_ERR, N_ERR)), np.empty((6, 6)), np.empty((N_ERR, 6)),
                   np.empty(N_ERR), np.empty(3), np.zeros(3), np.zeros(3),
                   np.zeros((n_vertices, 3)), np.zeros(n_vertices, dtype=np.int8),
                   np.zeros(3), np.zeros(3), np.zeros(3),
                   np.zeros(4), np.empty(STATE_SIZE), np.empty(STATE_SIZE), np.empty((3, 3)),
                   np.empty(4), np.empty(7))


@njit(cache=True, error_model="numpy")
def init_trial(b, pr, veh, route, tr):
    """Trial ``b`` before its first step: the IMU at rest, the path reference at the start."""
    st = tr.loop[b]
    x = tr.x[b]
    st.yaw_tau[0] = route.ref[b, 6]
    st.mocap_last = -1  # no pose sent yet
    for i in range(4):  # the motors start at the thrusts the trial starts them at
        st.f_model[i] = x[13 + i]
    if route.on_path:
        st.yaw_tau[1] = -1.0  # the first step searches the whole path for the nearest point
    R = np.empty((3, 3))
    quat_to_rotmat(x[6:10], R)
    imu_read(x, R, veh.rec[0].mass, np.zeros(3), pr.sensors[0], tr.rng[b], tr.gyro[b],
             tr.accel[b])  # no contact force yet
    fr = pr.faults[b % pr.faults.shape[0]]
    if fr.on:
        faults_start(fr, veh.instrumented, veh.stuck, veh.dead, tr.rng[b], st, tr.fault_events[b],
                     tr.n_fault_events, b, tr.fault_counts[b])
        imu_faults(0.0, fr, st, tr.gyro[b], tr.accel[b], tr.fault_events[b], tr.n_fault_events, b,
                   tr.fault_counts[b])
    src = tr.xe[b] if pr.sim[0].use_estimator else x
    for i in range(3):
        st.p_des[i] = src[i]


@njit(cache=True, error_model="numpy")
def run_steps(b0, b1, n_more, one_row, pr, veh, world, route, tr, logs, scratch):
    """Trials ``b0 .. b1 - 1`` through up to ``n_more`` control steps each, from the step
    each has reached (``tr.loop[b].step``) to at most ``n_steps``, each step the stages in
    order, logged into the rows of their log interval (``one_row``: every step into row 0,
    for :func:`step_kernel`), with the scratch arrays ``scratch`` (:func:`make_scratch`). A
    trial still running at ``n_steps`` completes.

    The stages are sections of this one function, each a call of the compiled rules it is
    made of (the ones the Python classes call too). They are not functions of their own
    because of what that measured: numba counts references to every array a function is
    handed, and a stage handed its arrays every step made the loop 20 % (one core) to 3x
    (two cores, one shared count per array) slower; here each array is taken out of its
    tuple and viewed once per trial. For the same reason the loop over trials is in here:
    handed its ~110 arrays once per trial, a call of one step at 1,024 trials spent about
    2 us a trial counting their references (measured with perf).
    """
    sim, cpr, ctl, sp, ep = pr.sim[0], pr.contact[0], pr.controller[0], pr.sensors[0], pr.estimator[0]
    rp, fp, vrec = pr.reflex[0], pr.field[0], veh.rec[0]
    mass, shell_radius = vrec.mass, vrec.shell_radius
    inertia, inertia_inv, alloc, alloc_inv = veh.inertia, veh.inertia_inv, veh.alloc, veh.alloc_inv
    thrust_min, thrust_max, vertices, rod_dirs = veh.thrust_min, veh.thrust_max, veh.vertices, veh.rod_dirs
    instrumented, stuck, dead = veh.instrumented, veh.stuck, veh.dead
    n_groups, ground_group, bounds = world.n_groups, world.ground_group, world.bounds
    on_path = route.on_path
    n_mocap_slots, max_ev = tr.mocap_ring.shape[1], tr.events.shape[1]
    status, t_end, n_events, n_known = tr.status, tr.t_end, tr.n_events, tr.n_known
    L_state, L_acc, L_rate, L_thrust, L_fcmd = logs.state, logs.acc, logs.rate, logs.thrust, logs.fcmd
    L_flags, L_vforce, L_force, L_status, L_est = logs.flags, logs.vforce, logs.force, logs.status, logs.est
    L_pdiag, L_tact, L_gyro, L_accel, L_events = logs.pdiag, logs.tact, logs.gyro, logs.accel, logs.events
    L_jump, L_pfull, L_reflex, L_ref = logs.jump, logs.pfull, logs.reflex, logs.ref
    log_full_p = L_pfull.shape[0] == L_state.shape[0]
    (ws, x_prev, Rm, Re, p_ref, v_ref, T12, S6, K6, dx12, w_world, dw_world, fstep, vfstep,
     flstep, g1, g2, gm, f_act, x_start, x_pred, R_pred, f_pred, zd) = scratch
    dt, n_steps, log_every, use_est = sim.dt, sim.n_steps, sim.log_every, sim.use_estimator
    actuated, h = sim.actuated, sim.dt / sim.substeps
    # the fastest turn one free-flight step of dt may take: Heun's rotation error per unit
    # time, ~(w h)^3 / h, no worse than the substeps' at the rate limit: w <= max_rate / n^(2/3)
    free_rate2 = (ctl.max_rate / sim.substeps ** (2.0 / 3.0)) ** 2
    V = vertices.shape[0]
    tact_delay, mocap_delay = sp.tactile_delay_steps, sp.mocap_delay_steps
    for b in range(b0, b1):
        fr = pr.faults[b % pr.faults.shape[0]]  # one record per trial when ranges were drawn
        faults_on = fr.on
        f_events, n_f_events, f_counts = tr.fault_events[b], tr.n_fault_events, tr.fault_counts[b]
        tact_on_steps, tact_dropped, touch_set = tr.tact_on_steps[b], tr.tact_dropped[b], tr.touch_set[b]
        kinds, groups, prims = world.kinds[b], world.groups[b], world.prims[b]
        ref, path = route.ref[b], route.paths[b]
        st, x, xe, P, rng = tr.loop[b], tr.x[b], tr.xe[b], tr.P[b], tr.rng[b]
        x_p, x_v, x_q, x_w = x[0:3], x[3:6], x[6:10], x[10:13]
        xe_p, xe_v, xe_q = xe[0:3], xe[3:6], xe[6:10]
        gyro, accel, command = tr.gyro[b], tr.accel[b], tr.command[b]
        tact_now, tact_ring, active = tr.tact_now[b], tr.tact_ring[b], tr.active[b]
        mocap_ring, mocap_due, pose_hist = tr.mocap_ring[b], tr.mocap_due[b], tr.pose_hist[b]
        vforce_sum, flags_max, events, known = tr.vforce_sum[b], tr.flags_max[b], tr.events[b], tr.known[b]
        known_meta = tr.known_meta[b]
        # the lowest the recovery controller lets the centre fall: the shell on the ground,
        # plus controller.floor_margin (a barrier aimed at the ground itself grazes it)
        ground_z = prims[0, 2] if ground_group == 0 else -np.inf
        floor = ground_z + shell_radius + ctl.floor_margin
        s0 = st.step
        s1 = min(s0 + n_more, n_steps)
        for s in range(s0, s1):
            k = 0 if one_row else s // log_every
            new_row = one_row or s % log_every == 0
            if new_row:
                # a new log row: the state at its start; the row's aggregates restart
                for i in range(STATE_SIZE):
                    L_state[k, b, i] = x[i]
                L_status[k, b] = status[b]
                for i in range(6):
                    L_jump[k, b, i] = 0.0  # (a fresh row is zero already; a reused one is not)
                for i in range(3):
                    st.force_sum[i] = 0.0
                for i in range(V):
                    L_tact[k, b, i] = 0
                    flags_max[i] = 0
                    for j in range(3):
                        vforce_sum[i, j] = 0.0
                st.steps_in_row = 0
                st.events_in_row = 0
            if status[b] != RUNNING:
                continue
            t = s * dt

            # 1. sense: the tactile signal and a motion-capture pose through their delay lines
            slot = s % (tact_delay + 1)
            for i in range(V):
                tact_ring[slot, i] = tact_now[i]  # read at the end of the previous step
            delivered = (s - tact_delay) % (tact_delay + 1)
            any_on = False
            if s >= tact_delay:
                for i in range(V):
                    active[i] = tact_ring[delivered, i]
                # touch conditioning (sensing.touch): stuck domes dropped from the signal
                if ep.stuck_steps > 0 and drop_stuck(active, tact_on_steps, tact_dropped,
                                                     ep.stuck_steps) >= 0:
                    for i in range(V):
                        if tact_dropped[i] and tact_on_steps[i] == ep.stuck_steps + 1:
                            log_fault(f_events, n_f_events, b, t, STUCK_DETECTED, i, 0.0, f_counts)
                for i in range(V):
                    any_on = any_on or active[i]
            # ... and a touch confirmed by the accelerometer (``touched``: its domes)
            touched = active
            event = any_on and not st.tact_seen
            st.tact_seen = any_on
            if ep.confirm_steps > 0:
                touched = touch_set
                if event:
                    st.touch_pending = ep.confirm_steps
                    for i in range(V):
                        touch_set[i] = False
                event = False
                if st.touch_pending > 0:
                    for i in range(V):
                        touch_set[i] = touch_set[i] or active[i]
                    if touch_confirmed(accel, st.thrust_cmd / mass, ep.confirm_accel):
                        event = True
                        st.touch_pending = 0
                    else:
                        st.touch_pending -= 1
                        if st.touch_pending == 0:
                            log_fault(f_events, n_f_events, b, t, TOUCH_REJECTED, -1, 0.0, f_counts)
            # a pose sampled at mocap_rate goes into the ring at the step it arrives
            # (mocap_delay later, and up to jitter_steps more, never before the last pose sent);
            # the pose due at this step is read from its slot, which is then freed
            if np.floor(s * sp.mocap_per_step) != np.floor((s - 1) * sp.mocap_per_step) and (
                    not faults_on or mocap_available(t, fr, st, f_events, n_f_events, b, f_counts)):
                arrive = s + mocap_delay
                if faults_on and fr.jitter_steps > 0:
                    arrive += min(int(rand_uniform(rng) * (fr.jitter_steps + 1)), fr.jitter_steps)
                    arrive = max(arrive, st.mocap_last + 1)
                    st.mocap_last = arrive
                wslot = arrive % n_mocap_slots
                mocap_read(x, sp, rng, mocap_ring[wslot])
                mocap_ring[wslot, 7] = s  # its stamp
                if faults_on:
                    mocap_faults(t, fr, rng, st, mocap_ring[wslot], f_events, n_f_events, b, f_counts)
                mocap_due[wslot] = True
            mdel = s % n_mocap_slots
            have_mocap = mocap_due[mdel]
            mocap_due[mdel] = False
            # the speed the controller believed before this step's news (Eq. 11's |v|)
            if use_est:
                speed_before = np.sqrt(xe_v[0] ** 2 + xe_v[1] ** 2 + xe_v[2] ** 2)
            else:
                speed_before = np.sqrt(x_v[0] ** 2 + x_v[1] ** 2 + x_v[2] ** 2)

            # 2. estimate: the collision jump on a contact event (Eq. 5), the prediction
            # (Eqs. 6-10) with its share, the motion-capture update
            if use_est:
                if event and ep.collision_jump:
                    jump_start(st, xe, touched, vertices, rod_dirs, mass, inertia_inv, ep, tact_delay,
                               Re, w_world, dw_world)
                    st.contact_began = s - tact_delay - 1
                    for i in range(3):
                        L_jump[k, b, i] += st.dv[i]
                        L_jump[k, b, 3 + i] += st.dw_body[i]
                if s > 0:
                    filter_predict(xe, P, st, st.acc, st.rate, ep, dt, T12)
                if ep.gyro_update:
                    kf_update_rates(xe, P, gyro, ep, S6, K6, dx12, T12)
                if pose_hist.shape[0] > 1:  # (the estimate before this step's pose, for later ones)
                    pose_history_store(pose_hist, s, xe)
                if have_mocap:
                    # the gate, open while a jump is under way or a reflex runs (kf.pose_gate);
                    # the pose against the estimate of the time it was taken: its stamp's, or
                    # estimator.mocap_delay ago
                    gate, forced = pose_gate(ep, st.rejected, st.ramp_left > 0, st.reflex_on)
                    age = s - int(mocap_ring[mdel, 7]) if ep.stamped else ep.delay_steps
                    nis = kf_update_pose_delayed(xe, P, mocap_ring[mdel], pose_hist, s, age,
                                                 st.contact_began, ep, S6, K6, dx12, zd, Re, gate)
                    if nis >= 0.0:
                        if forced:
                            log_fault(f_events, n_f_events, b, t, POSE_RESET, -1, nis, f_counts)
                        st.rejected = 0
                    else:
                        if st.rejected == 0:  # a run of rejections begins (its first NIS)
                            log_fault(f_events, n_f_events, b, t, POSE_REJECTED, -1, -nis, f_counts)
                        st.rejected += 1
            if event:
                st.events_in_row += 1
            if new_row:  # the estimate at the row's time, after this step's update
                for i in range(EST_SIZE):
                    L_est[k, b, i] = xe[i]
                for i in range(N_ERR):
                    L_pdiag[k, b, i] = P[i, i]
                    if log_full_p:
                        for j in range(N_ERR):
                            L_pfull[k, b, i, j] = P[i, j]
            # the controller's view of the vehicle: the estimate, or the truth without a filter
            if use_est:
                pc, vc, qc, wc = xe_p, xe_v, xe_q, gyro
            else:
                pc, vc, qc, wc = x_p, x_v, x_q, x_w
            quat_to_rotmat(qc, Re)

            # 3. reflex (Eq. 11): trigger, hold until settled; a settled one's contact location
            # joins the field (section 4.2.2) and on a path the reference restarts here, at rest
            if rp.trigger != 0 and actuated and reflex_trigger(
                    st, rp, rp.trigger, event, touched, Re, rod_dirs, vertices, shell_radius, accel,
                    st.thrust_cmd / mass, pc, speed_before, floor):
                st.recovery_stage = 0
                st.righting_law = 0  # the braked turn's own constants
                st.replan_at = 0
                st.yaw_hold = ref[6] + ref[7] * t  # a turn's yaw stops turning while held
                e = n_events[b]
                if e < max_ev:
                    ev = events[e]
                    ev.t = t
                    bits = 0
                    for j in range(V):
                        if touched[j] and rp.trigger == 1:
                            bits += 1 << j
                    ev.vertices = bits
                    for i in range(3):
                        ev.n_c[i] = st.n_c[i]
                        ev.p_rec[i] = st.p_rec[i]
                        ev.location[i] = st.location[i]
                    ev.t_end = np.nan
                    ev.outcome = 0.0
                n_events[b] = e + 1
            outcome = reflex_progress(st, rp, pc, vc, Re, shell_radius)
            if outcome != REFLEX_RUNNING:
                e = n_events[b] - 1
                if e < max_ev:
                    ev = events[e]
                    ev.t_end = t
                    ev.outcome = outcome
                if on_path:
                    n = n_known[b]
                    if outcome == REFLEX_SETTLED and e < max_ev and n < known.shape[0]:
                        n_known[b] = learn_point(path, known, known_meta, n, events[e].location, fp)
                    for i in range(3):
                        st.p_des[i] = pc[i]
                        st.v_des[i] = 0.0
                    st.speed_cap = 0.0
                    if rp.resume:  # the restart searches the whole path for the nearest point
                        st.yaw_tau[1] = -1.0

            # 4. reference: the held recovery point, the path's vector field (Eqs. 16-18), the
            # line ref = [p0, velocity, yaw, 0] or the turn [p0, velocity, yaw, turn rate]
            if st.reflex_on or st.holding:
                for i in range(3):
                    p_ref[i] = st.p_rec[i]
                    v_ref[i] = 0.0
                    st.a_ff[i] = 0.0
            elif on_path:
                st.speed_cap = reference_step(path, known, known_meta, n_known[b], fp, dt, st.p_des,
                                              st.v_des,
                                              st.yaw_tau, st.speed_cap, st.a_ff, g1, g2, gm)
                for i in range(3):
                    p_ref[i] = st.p_des[i]
                    v_ref[i] = st.v_des[i]
            elif ref[7] == 0.0:
                for i in range(3):
                    p_ref[i] = ref[i] + ref[3 + i] * t
                    v_ref[i] = ref[3 + i]
            else:
                turn_reference(ref, t, p_ref, v_ref, st.a_ff)
            if on_path:
                yaw_ref = st.yaw_tau[0]
            elif st.reflex_on or st.holding:
                yaw_ref = st.yaw_hold
            else:
                yaw_ref = ref[6] + ref[7] * t

            # 5. control: controller.type (the contract: docs/extending.md) on the controller's
            # view; writes the motor commands and the acc and rate commands the filter predicts
            # with (Eqs. 6-9); returns the collective thrust
            thrust = 0.0
            if actuated:
                if ctl.kind == CONTROLLER_RATES:
                    thrust = rates_control(command, Re, wc, ctl, mass, inertia, alloc_inv,
                                           thrust_min, thrust_max, st.acc, st.rate, st.f_cmd)
                elif ctl.kind == CONTROLLER_ACCELERATION:
                    thrust = acceleration_control(command, Re, wc, ctl, mass, inertia, alloc_inv,
                                                  thrust_min, thrust_max, st.acc, st.rate, st.f_cmd)
                elif st.reflex_on and rp.recovery == RECOVERY_UPRIGHT:
                    before = st.recovery_stage
                    thrust, st.recovery_stage = recovery_control(
                        pc, vc, Re, wc, p_ref, v_ref, st.a_ff, yaw_ref, ctl, mass, inertia,
                        alloc_inv, thrust_min, thrust_max, floor, before, st.f_model,
                        ctl.righting_policies[st.righting_law], st.acc, st.rate, st.f_cmd)
                    # the predicted righting: on entering the braked turn and every
                    # controller.righting_check in it, its constants checked by flying them
                    # forward from the controller's view (free flight above the ground: not
                    # while a dome reports a contact, which the prediction does not know); a
                    # new choice is flown from this step on
                    if (ctl.righting == RIGHTING_PREDICTED and st.recovery_stage == STAGE_BRAKING
                            and ground_group == 0):
                        if before != STAGE_BRAKING:
                            st.replan_at = s
                        if s >= st.replan_at and not any_on:
                            for i in range(3):
                                x_start[i] = pc[i]
                                x_start[3 + i] = vc[i]
                                x_start[10 + i] = wc[i]
                            for i in range(4):
                                x_start[6 + i] = qc[i]
                                x_start[13 + i] = st.f_model[i]
                            law = predict_righting(
                                x_start, st.righting_law, ctl, ground_z, dt, vrec,
                                inertia, inertia_inv, alloc, vertices, kinds[0:0], groups[0:0],
                                prims[0:0], cpr, thrust_min, thrust_max, ws, x_pred, R_pred,
                                f_pred, fstep, vfstep, flstep)
                            st.replan_at = s + ctl.righting_check_steps
                            if law != st.righting_law:
                                st.righting_law = law
                                thrust, st.recovery_stage = recovery_control(
                                    pc, vc, Re, wc, p_ref, v_ref, st.a_ff, yaw_ref, ctl, mass,
                                    inertia, alloc_inv, thrust_min, thrust_max, floor, before,
                                    st.f_model, ctl.righting_policies[law], st.acc, st.rate,
                                    st.f_cmd)
                else:
                    thrust = cascade_control(pc, vc, Re, wc, p_ref, v_ref, st.a_ff, yaw_ref, ctl,
                                             mass, inertia, alloc_inv, thrust_min, thrust_max,
                                             st.acc, st.rate, st.f_cmd)
            st.thrust_cmd = thrust
            motor_model_step(st.f_model, st.f_cmd, ctl.motor_decay)
            if new_row:  # the reflex flag, the reference and the commands issued at the row's start
                L_reflex[k, b] = 1 if st.reflex_on else 0
                for i in range(3):
                    L_ref[k, b, i] = p_ref[i]
                    L_ref[k, b, 3 + i] = v_ref[i]
                    L_acc[k, b, i] = st.acc[i]
                    L_rate[k, b, i] = st.rate[i]
                    L_gyro[k, b, i] = gyro[i]
                    L_accel[k, b, i] = accel[i]
                L_ref[k, b, 6] = yaw_ref
                L_ref[k, b, 7] = st.yaw_tau[1]
                L_thrust[k, b] = thrust
                for i in range(4):
                    L_fcmd[k, b, i] = st.f_cmd[i]

            # 6. physics: a disturbance kick when asked for, substeps Heun steps with the motor
            # command held; the tactile domes and the IMU read what the step did; the trial's end
            if sim.kick_v > 0.0 or sim.kick_w > 0.0:
                for i in range(3):
                    x[3 + i] += sim.kick_v * _normal(rng)
                    x[10 + i] += sim.kick_w * _normal(rng)
            # (element by element: as slice fills they were a call of memset for each row of
            # vfstep and one for each of the others, ~5 % of a free-flight step under perf)
            for i in range(STATE_SIZE):
                x_prev[i] = x[i]
            for i in range(3):
                fstep[i] = 0.0
            for i in range(V):
                vfstep[i, 0] = 0.0
                vfstep[i, 1] = 0.0
                vfstep[i, 2] = 0.0
                flstep[i] = 0
            if faults_on:  # what the motors can give of the command
                motor_faults(t, fr, thrust_min, thrust_max, st.f_cmd, f_act)
            else:
                for i in range(4):
                    f_act[i] = st.f_cmd[i]
            # contact-adaptive: one Heun step of the same integrator for a step in which no
            # contact is possible and the body turns slowly enough, the substeps otherwise
            n_sub, h_sub = sim.substeps, h
            if sim.adaptive and n_sub > 1 and (
                    x_w[0] * x_w[0] + x_w[1] * x_w[1] + x_w[2] * x_w[2] <= free_rate2) and not (
                    contact_possible(x_p, x_v, dt, vrec.max_accel, shell_radius, kinds, prims)):
                n_sub, h_sub = 1, dt
            ground = heun_steps(x, n_sub, h_sub, f_act, vrec, inertia, inertia_inv, alloc,
                                vertices, kinds, groups, prims, n_groups, cpr, ground_group, ws,
                                fstep, vfstep, flstep)
            st.steps_in_row += 1
            for i in range(3):
                st.force_sum[i] += fstep[i]
                fstep[i] /= dt  # the step's mean contact force
            for i in range(V):
                if flstep[i] != 0:  # (a vertex without a contact flag has no force)
                    flags_max[i] = max(flags_max[i], flstep[i])
                    for j in range(3):
                        vforce_sum[i, j] += vfstep[i, j]
                        vfstep[i, j] /= dt
            tactile_read(vfstep, sp, instrumented, rng, tact_now)
            quat_to_rotmat(x_q, Rm)
            imu_read(x, Rm, mass, fstep, sp, rng, gyro, accel)
            if faults_on:  # what the faulty sensors deliver of the step that just ended
                tactile_faults(t + dt, fr, instrumented, stuck, dead, rng, st, tact_now, f_events,
                               n_f_events, b, f_counts)
                imu_faults(t + dt, fr, st, gyro, accel, f_events, n_f_events, b, f_counts)
            for i in range(V):
                if tact_now[i]:
                    L_tact[k, b, i] = 1
            if not _finite(x):
                x[:] = x_prev
                status[b] = NON_FINITE
            elif ground and sim.end_on_ground:
                status[b] = GROUND
            else:
                for i in range(3):
                    if x[i] < bounds[0, i] or x[i] > bounds[1, i]:
                        status[b] = OUT_OF_BOUNDS
            if status[b] == RUNNING and sim.window_steps > 0:
                # sim.window_after_contact: each trial ends the same time after its first
                # obstacle contact, counted from the start of the log row it falls in (where
                # the metrics find it; stepped or run whole alike); one without any by
                # duration less the window ends then
                if st.window_end == 0 and obstacle_touched(fstep, vfstep, flstep):
                    st.window_end = s - s % log_every + sim.window_steps
                if s + 1 >= (st.window_end if st.window_end > 0
                             else n_steps - sim.window_steps):
                    status[b] = COMPLETED
            if status[b] != RUNNING:
                t_end[b] = (s + 1) * dt

            # 7. log: the row's aggregates -- mean contact forces, contact flags, contact events
            if status[b] != RUNNING or one_row or s % log_every == log_every - 1 or s == n_steps - 1:
                inv = 1.0 / (st.steps_in_row * dt)
                for i in range(3):
                    L_force[k, b, i] = st.force_sum[i] * inv
                for i in range(V):
                    L_flags[k, b, i] = flags_max[i]
                    for j in range(3):
                        L_vforce[k, b, i, j] = vforce_sum[i, j] * inv
                L_events[k, b] = st.events_in_row
            st.step = s + 1
        if status[b] == RUNNING and s1 >= n_steps:
            status[b] = COMPLETED
            t_end[b] = n_steps * dt


@njit(parallel=True, cache=True, error_model="numpy")
def simulate_kernel(pr, veh, world, route, tr, logs):
    """Run every trial of the batch for ``n_steps`` control steps, in place."""
    for b in prange(tr.x.shape[0]):
        init_trial(b, pr, veh, route, tr)  # (its loop state at step 0)
        run_steps(b, b + 1, pr.sim[0].n_steps, False, pr, veh, world, route, tr, logs,
                  make_scratch(veh.vertices.shape[0], world.kinds.shape[1], world.n_groups))


@njit(parallel=True, cache=True, error_model="numpy")
def init_kernel(pr, veh, route, tr):
    """Prepare every trial of the batch for :func:`step_kernel`."""
    for b in prange(tr.x.shape[0]):
        init_trial(b, pr, veh, route, tr)


@njit(cache=True, error_model="numpy", inline="always")
def step_chunk(c, n_chunks, n, pr, veh, world, route, tr, logs):
    """Chunk ``c`` of ``n_chunks`` of the batch's trials through ``n`` control steps (up to
    ``n_steps``), the last logged into row 0 of ``logs``, with one scratch for the chunk
    (allocated per trial instead, a call of one step at 1,024 trials took 10.4 ms against
    8.2 ms; 5.8 ms a step in calls of 100 steps)."""
    B = tr.x.shape[0]
    scratch = make_scratch(veh.vertices.shape[0], world.kinds.shape[1], world.n_groups)
    run_steps(c * B // n_chunks, (c + 1) * B // n_chunks, n, True, pr, veh, world, route, tr,
              logs, scratch)


@njit(parallel=True, cache=True, error_model="numpy")
def step_kernel(n, n_chunks, pr, veh, world, route, tr, logs):
    """``n`` control steps of every running trial, the trials in ``n_chunks`` chunks run in
    parallel (:func:`step_chunk`)."""
    n_chunks = max(1, min(tr.x.shape[0], n_chunks))
    for c in prange(n_chunks):
        step_chunk(c, n_chunks, n, pr, veh, world, route, tr, logs)


@njit(cache=True, error_model="numpy")
def step_kernel_serial(n, pr, veh, world, route, tr, logs):
    """:func:`step_kernel` on the calling thread, for calls too small to pay for waking the
    worker threads (``simulation.Batch.step`` decides)."""
    step_chunk(0, 1, n, pr, veh, world, route, tr, logs)
