"""Warp kernels of one batched lift: the hooks' drive, per-step verdicts, penetration, and the
world pool (each world's grasp collected when it is over, the next one of the queue started).

Every kernel runs over worlds (or contacts) on the device, inside the captured step graph;
the host reads the queue's progress once per graph and the results once per pool.
``verdicts.VerdictTracker`` is the NumPy twin of ``verdict_step`` that the tests compare against.
"""

import warp as wp

from wiregrasp_batch.physics import verdicts

# Verdict codes and the parking height, from the one definition in physics/verdicts.py.
NONE = wp.constant(int(verdicts.Verdict.SUCCESS))
FALL = wp.constant(int(verdicts.Verdict.FALL))
TILT = wp.constant(int(verdicts.Verdict.TILT))
UNSTABLE = wp.constant(int(verdicts.Verdict.UNSTABLE))
# Height a failed world's part is parked at, m: far above every hook and the bed.
PARK_Z_M = wp.constant(float(verdicts.PARK_Z_M))
# A world's finish state besides its failure code: still running, decided a success by the
# early success rule, or at the end of its lift undecided (the final rules judge it).
RUNNING = wp.constant(0)
STEADY = wp.constant(1)
ENDED = wp.constant(2)


@wp.func
def _rise(t: float, settle_s: float, speed: float, height: float) -> float:
    return wp.clamp(speed * (t - settle_s), 0.0, height)


@wp.func
def _hook_speed(t: float, settle_s: float, speed: float, height: float) -> float:
    """The hooks' speed at time t: the lift speed while they rise, else 0 (verdicts.wire_speed)."""
    r = speed * (t - settle_s)
    if r > 0.0 and r < height:
        return speed
    return 0.0


@wp.func
def _angle(q: wp.vec4, q_ref: wp.vec4) -> float:
    """Angle of R(q) R(q_ref)^T, rad: 2 atan2(|vector part|, |scalar part|) of q q_ref^-1
    (verdicts.tilt_angle; accurate for small angles in float32)."""
    w = wp.dot(q, q_ref)
    v = wp.vec3(q[1], q[2], q[3])
    v_ref = wp.vec3(q_ref[1], q_ref[2], q_ref[3])
    u = q_ref[0] * v - q[0] * v_ref - wp.cross(v, v_ref)
    return 2.0 * wp.atan2(wp.length(u), wp.abs(w))


@wp.func
def _step_speed(t: float, dt: float, settle_s: float, speed: float, height: float) -> float:
    """The hooks' velocity over the step from t to t + dt (drive.step_speed): the lift speed
    for a step wholly within the rise, else its mean speed over the step (0 at rest)."""
    t_top = settle_s + height / speed
    if t >= settle_s and t + dt <= t_top:
        return speed
    lo = wp.max(t, settle_s)
    hi = wp.min(t + dt, t_top)
    return speed * wp.max(hi - lo, 0.0) / dt


@wp.kernel
def hook_drive(
    # Model:
    hook_qposadr: int,
    hook_dofadr: int,
    # Params:
    settle_s: float,
    speed_m_s: float,
    height_m: float,
    timestep_s: float,
    # Data in:
    time_in: wp.array(dtype=float),
    # Data out:
    qpos_out: wp.array2d(dtype=float),
    qvel_out: wp.array2d(dtype=float),
):
    """Prescribe every hook's slide joint for the step about to run (time t, before mjw.step):
    its position the rise at t, its velocity the rise's over the step (physics/drive.py)."""
    worldid, hookid = wp.tid()
    t = time_in[worldid]
    qpos_out[worldid, hook_qposadr + hookid] = _rise(t, settle_s, speed_m_s, height_m)
    qvel_out[worldid, hook_dofadr + hookid] = _step_speed(t, timestep_s, settle_s, speed_m_s,
                                                          height_m)


@wp.func
def _lean_yaw(q: wp.vec4, q_ref: wp.vec4) -> wp.vec2:
    """(lean, yaw) of R(q) R(q_ref)^T, rad: its tip of the vertical and its turn about it
    (verdicts.lean_yaw)."""
    w = wp.dot(q, q_ref)
    v = wp.vec3(q[1], q[2], q[3])
    v_ref = wp.vec3(q_ref[1], q_ref[2], q_ref[3])
    u = q_ref[0] * v - q[0] * v_ref - wp.cross(v, v_ref)
    lean = 2.0 * wp.atan2(wp.sqrt(u[0] * u[0] + u[1] * u[1]), wp.sqrt(w * w + u[2] * u[2]))
    return wp.vec2(lean, 2.0 * wp.atan2(wp.abs(u[2]), wp.abs(w)))


@wp.kernel
def park_failed(
    # Model:
    qposadr: int,
    dofadr: int,
    # State in:
    code_in: wp.array(dtype=int),
    finish_in: wp.array(dtype=int),
    # Data out:
    qpos_out: wp.array2d(dtype=float),
    qvel_out: wp.array2d(dtype=float),
):
    """Retire a world whose verdict is decided (failed, proven steady by the early success
    rule, or at the end of its lift): its part is parked at rest at PARK_Z_M.

    Its verdict and metrics are frozen at the decision (``verdict_step`` returns early), so
    nothing it does from here on is read; parked, it has no contacts and no constraint rows,
    so it costs the batch's collision and solver loops (which run to the slowest world)
    nothing. Launched before each ``mjw.step``.
    """
    worldid = wp.tid()
    if code_in[worldid] == NONE and finish_in[worldid] == RUNNING:
        return
    qpos_out[worldid, qposadr + 2] = PARK_Z_M
    for i in range(6):
        qvel_out[worldid, dofadr + i] = 0.0


@wp.func
def _judge(
    qposadr: int,
    dofadr: int,
    settle_s: float,
    speed_m_s: float,
    height_m: float,
    slack_m: float,
    fall_m: float,
    tilt_rad: float,
    max_speed_m_s: float,
    t_end_s: float,
    steady_steps: int,
    steady_window_s: float,
    steady_tol: wp.vec4,
    timestep_s: float,
    stop_step: int,
    jump_step: int,
    count: int,
    worldid: int,
    time_in: wp.array(dtype=float),
    qpos_in: wp.array2d(dtype=float),
    qvel_in: wp.array2d(dtype=float),
    wire_z0_in: wp.array(dtype=float),
    overflow_in: wp.array(dtype=int),
    code_out: wp.array(dtype=int),
    t_fail_out: wp.array(dtype=float),
    max_tilt_out: wp.array(dtype=float),
    max_slip_out: wp.array(dtype=float),
    max_lean_yaw_out: wp.array(dtype=wp.vec2),
    ref_rel_out: wp.array(dtype=float),
    ref_z_out: wp.array(dtype=float),
    ref_quat_out: wp.array(dtype=wp.vec4),
    rise_out: wp.array(dtype=float),
    overflow_out: wp.array(dtype=int),
    finish_out: wp.array(dtype=int),
    t_decided_out: wp.array(dtype=float),
    win_n_out: wp.array(dtype=int),
    win_pos_out: wp.array(dtype=wp.vec3),
    win_quat_out: wp.array(dtype=wp.vec4),
    win_max_out: wp.array(dtype=wp.vec4),
    step_out: wp.array(dtype=int),
):
    """One step of ``verdict_step`` for an undecided world (its step count ``count``): the
    failure rules, then the early success rule's window (arguments as the kernel's)."""
    overflow_out[worldid] = overflow_out[worldid] | overflow_in[worldid]
    t = time_in[worldid]
    x = wp.vec3(qpos_in[worldid, qposadr], qpos_in[worldid, qposadr + 1],
                qpos_in[worldid, qposadr + 2])
    q = wp.vec4(qpos_in[worldid, qposadr + 3], qpos_in[worldid, qposadr + 4],
                qpos_in[worldid, qposadr + 5], qpos_in[worldid, qposadr + 6])
    v = wp.vec3(qvel_in[worldid, dofadr], qvel_in[worldid, dofadr + 1],
                qvel_in[worldid, dofadr + 2])
    finite = True
    for i in range(3):
        if not wp.isfinite(x[i]) or not wp.isfinite(v[i]):
            finite = False
    for i in range(4):
        if not wp.isfinite(q[i]):
            finite = False
    for i in range(3):
        if not wp.isfinite(qvel_in[worldid, dofadr + 3 + i]):
            finite = False
    bad = True
    if finite:
        bad = not (wp.length(v) <= max_speed_m_s)
    if bad:
        code_out[worldid] = UNSTABLE
        t_fail_out[worldid] = t
        return
    rel = x[2] - (wire_z0_in[worldid] + _rise(t, settle_s, speed_m_s, height_m))
    if t <= settle_s:
        ref_rel_out[worldid] = rel
        ref_z_out[worldid] = x[2]
        ref_quat_out[worldid] = q
        return
    slip = wp.max(ref_rel_out[worldid] - rel - slack_m, 0.0)
    ang = _angle(q, ref_quat_out[worldid])
    max_slip_out[worldid] = wp.max(max_slip_out[worldid], slip)
    max_tilt_out[worldid] = wp.max(max_tilt_out[worldid], ang)
    ly = _lean_yaw(q, ref_quat_out[worldid])
    m_ly = max_lean_yaw_out[worldid]
    max_lean_yaw_out[worldid] = wp.vec2(wp.max(m_ly[0], ly[0]), wp.max(m_ly[1], ly[1]))
    up = rel - ref_rel_out[worldid]
    failed = True
    if up > fall_m:  # thrown above the wires: not physical
        code_out[worldid] = UNSTABLE
    elif slip > fall_m:
        code_out[worldid] = FALL
    elif ang > tilt_rad:
        code_out[worldid] = TILT
    else:
        failed = False
    if failed:
        t_fail_out[worldid] = t
    rise = x[2] - ref_z_out[worldid]
    rise_out[worldid] = rise
    if failed or steady_steps <= 0:
        return
    # The early success rule: windows of steady_steps steps from the first picked-up step.
    spin = wp.length(wp.vec3(qvel_in[worldid, dofadr + 3], qvel_in[worldid, dofadr + 4],
                             qvel_in[worldid, dofadr + 5]))
    vrel = wp.length(v - wp.vec3(0.0, 0.0, _hook_speed(t, settle_s, speed_m_s, height_m)))
    lifted = rise >= fall_m + slack_m
    prel = wp.vec3(x[0], x[1], rel)  # position relative to the hooks
    n = win_n_out[worldid]
    if n >= 0:
        n += 1
        m = win_max_out[worldid]
        m = wp.vec4(wp.max(m[0], wp.length(prel - win_pos_out[worldid])),
                    wp.max(m[1], _angle(q, win_quat_out[worldid])), wp.max(m[2], vrel),
                    wp.max(m[3], spin))
        win_max_out[worldid] = m
        win_n_out[worldid] = n
        quiet = (m[0] <= steady_tol[0] and m[1] <= steady_tol[1] and m[2] <= steady_tol[2]
                 and m[3] <= steady_tol[3])
        if not quiet:
            n = -1  # out of tolerance: start again from here
        elif n >= steady_steps:  # a whole window within tolerance
            rem = t_end_s - t
            rate = m[0] / steady_window_s
            if (slip + rate * rem < fall_m and up + rate * rem < fall_m
                    and ang + m[1] / steady_window_s * rem < tilt_rad):
                if stop_step == 0 or count - steady_steps >= stop_step:
                    finish_out[worldid] = STEADY
                    t_decided_out[worldid] = t
                    return
                if count < jump_step:  # jump over the steady rise, to shortly before the stop
                    by = jump_step - count
                    t1 = t + float(by) * timestep_s
                    qpos_in[worldid, qposadr + 2] = x[2] + (
                        _rise(t1, settle_s, speed_m_s, height_m)
                        - _rise(t, settle_s, speed_m_s, height_m))
                    time_in[worldid] = t1
                    step_out[worldid] = jump_step
                    _close(worldid, win_n_out, win_pos_out, win_quat_out, win_max_out)
                    return
            n = -1  # whole but not proving: start again from here
        if n < 0:
            win_n_out[worldid] = -1
    # a window that would straddle the stop could neither decide nor jump (verdicts.may_open)
    may_open = stop_step == 0 or count >= stop_step or count + steady_steps < jump_step
    if n < 0 and lifted and may_open:
        win_n_out[worldid] = 0
        win_pos_out[worldid] = prel
        win_quat_out[worldid] = q
        win_max_out[worldid] = wp.vec4(0.0, 0.0, vrel, spin)
    elif n < 0:
        _close(worldid, win_n_out, win_pos_out, win_quat_out, win_max_out)


@wp.func
def _close(worldid: int, win_n_out: wp.array(dtype=int), win_pos_out: wp.array(dtype=wp.vec3),
           win_quat_out: wp.array(dtype=wp.vec4), win_max_out: wp.array(dtype=wp.vec4)):
    """Close a world's early success window: no sample, no maxima (a closed window's state is
    all zeros, whatever closed it; verdicts.VerdictTracker keeps it so too)."""
    win_n_out[worldid] = -1
    win_pos_out[worldid] = wp.vec3(0.0)
    win_quat_out[worldid] = wp.vec4(0.0)
    win_max_out[worldid] = wp.vec4(0.0)


@wp.kernel
def verdict_step(
    # Model:
    qposadr: int,
    dofadr: int,
    # Params:
    settle_s: float,
    speed_m_s: float,
    height_m: float,
    slack_m: float,
    fall_m: float,
    tilt_rad: float,
    max_speed_m_s: float,
    # Params of the early success rule (verdicts.py; steady_steps 0: off):
    t_end_s: float,
    steady_steps: int,
    steady_window_s: float,
    steady_tol: wp.vec4,
    timestep_s: float,
    stop_step: int,
    jump_step: int,
    nstep: int,
    # Data in (time and part height out too, where a world jumps):
    time_in: wp.array(dtype=float),
    qpos_in: wp.array2d(dtype=float),
    qvel_in: wp.array2d(dtype=float),
    wire_z0_in: wp.array(dtype=float),
    overflow_in: wp.array(dtype=int),
    # State in/out:
    code_out: wp.array(dtype=int),
    t_fail_out: wp.array(dtype=float),
    max_tilt_out: wp.array(dtype=float),
    max_slip_out: wp.array(dtype=float),
    max_lean_yaw_out: wp.array(dtype=wp.vec2),
    ref_rel_out: wp.array(dtype=float),
    ref_z_out: wp.array(dtype=float),
    ref_quat_out: wp.array(dtype=wp.vec4),
    rise_out: wp.array(dtype=float),
    overflow_out: wp.array(dtype=int),
    finish_out: wp.array(dtype=int),
    t_decided_out: wp.array(dtype=float),
    win_n_out: wp.array(dtype=int),
    win_pos_out: wp.array(dtype=wp.vec3),
    win_quat_out: wp.array(dtype=wp.vec4),
    win_max_out: wp.array(dtype=wp.vec4),
    step_out: wp.array(dtype=int),
):
    """Update one world's verdict from the state after a step (see verdicts.py for the rules).

    A world whose verdict is decided (a failure, or ``finish_out`` STEADY: an early success, or
    ENDED: its ``nstep`` steps done) is frozen: its metrics and its overflow bits are those up
    to the decision, whatever it does afterwards (parked or not). ``steady_tol``: the early
    success rule's tolerances (height change m, rotation rad, speed relative to the hooks m/s,
    angular speed rad/s); the window state ``win_*`` is ``VerdictTracker``'s, ``step_out``
    each world's steps done.

    A window proven steady while the hooks' stop lies ahead makes the world jump over its
    steady rise to ``jump_step`` (verdicts.jump_state): its time and its part's height advance
    in place, ahead of the next step.
    """
    worldid = wp.tid()
    count = step_out[worldid] + 1
    step_out[worldid] = count
    if code_out[worldid] != NONE or finish_out[worldid] != RUNNING:
        return
    _judge(qposadr, dofadr, settle_s, speed_m_s, height_m, slack_m, fall_m, tilt_rad,
           max_speed_m_s, t_end_s, steady_steps, steady_window_s, steady_tol, timestep_s,
           stop_step, jump_step, count, worldid, time_in, qpos_in, qvel_in, wire_z0_in,
           overflow_in, code_out, t_fail_out, max_tilt_out, max_slip_out, max_lean_yaw_out,
           ref_rel_out,
           ref_z_out, ref_quat_out, rise_out, overflow_out, finish_out, t_decided_out,
           win_n_out, win_pos_out, win_quat_out, win_max_out, step_out)
    if count >= nstep and code_out[worldid] == NONE and finish_out[worldid] == RUNNING:
        finish_out[worldid] = ENDED


@wp.kernel
def max_penetration(
    # Model:
    bed_geom: int,
    # Data in:
    nacon_in: wp.array(dtype=int),
    dist_in: wp.array(dtype=float),
    geom_in: wp.array(dtype=wp.vec2i),
    worldid_in: wp.array(dtype=int),
    code_in: wp.array(dtype=int),
    finish_in: wp.array(dtype=int),
    # Data out:
    pen_bed_out: wp.array(dtype=float),
    pen_wire_out: wp.array(dtype=float),
):
    """Deepest penetration per world until its verdict is decided, part-on-bed and
    part-on-wire, m. Launched after ``mjw.step`` and before ``verdict_step``, so the contacts of
    the step a world fails in still count."""
    conid = wp.tid()
    if conid >= nacon_in[0]:  # nacon counts past the buffer on overflow
        return
    worldid = worldid_in[conid]
    if code_in[worldid] != NONE or finish_in[worldid] != RUNNING:
        return
    depth = -dist_in[conid]
    g = geom_in[conid]
    if g[0] == bed_geom or g[1] == bed_geom:
        wp.atomic_max(pen_bed_out, worldid, depth)
    else:
        wp.atomic_max(pen_wire_out, worldid, depth)


@wp.func
def _final(c: int, steady: bool, untrusted: bool, t_fail: float, t_decided: float,
           rise: float, t_end_s: float, min_rise_m: float):
    """A world's final verdict, failure time and decision time (verdicts.final_verdicts and
    verdicts.decision_times): untrusted -> unstable; never failed, not proven steady and not
    risen with the hooks -> fall at the lift's end."""
    code = c
    t_f = t_fail
    t_stop = t_end_s
    if steady:
        t_stop = t_decided
    if untrusted:
        if code == NONE:
            t_f = t_stop
        code = UNSTABLE
    elif code == NONE and not steady and not (rise >= min_rise_m):
        code = FALL
        t_f = t_end_s
    if code != NONE:
        t_stop = t_f
    return code, t_f, t_stop


@wp.kernel
def collect(
    # Params:
    ngrasp: int,
    nstep: int,
    retire: int,
    flush: int,
    t_end_s: float,
    min_rise_m: float,
    max_pen_m: float,
    overflow_mask: int,
    # World state in:
    code_in: wp.array(dtype=int),
    finish_in: wp.array(dtype=int),
    step_in: wp.array(dtype=int),
    t_fail_in: wp.array(dtype=float),
    t_decided_in: wp.array(dtype=float),
    max_tilt_in: wp.array(dtype=float),
    max_slip_in: wp.array(dtype=float),
    max_lean_yaw_in: wp.array(dtype=wp.vec2),
    rise_in: wp.array(dtype=float),
    pen_bed_in: wp.array(dtype=float),
    pen_wire_in: wp.array(dtype=float),
    overflow_in: wp.array(dtype=int),
    # World state in/out:
    slot_out: wp.array(dtype=int),
    reset_out: wp.array(dtype=int),
    # Results out (per grasp) and the queue's progress:
    res_code_out: wp.array(dtype=int),
    res_t_fail_out: wp.array(dtype=float),
    res_t_decided_out: wp.array(dtype=float),
    res_max_tilt_out: wp.array(dtype=float),
    res_max_slip_out: wp.array(dtype=float),
    res_max_lean_yaw_out: wp.array(dtype=wp.vec2),
    res_rise_out: wp.array(dtype=float),
    res_pen_bed_out: wp.array(dtype=float),
    res_pen_wire_out: wp.array(dtype=float),
    res_untrusted_out: wp.array(dtype=int),
    res_overflow_out: wp.array(dtype=int),
    counts_out: wp.array(dtype=int),
    progress_out: wp.array(dtype=int),
):
    """Collect every world whose grasp is over: its final verdict (``_final``) and metrics go to
    the grasp's slot (``slot_out``: the grasp a world runs, -1 when idle), counts_out[verdict]
    += 1, and the world takes the next grasp of the queue (``reset_out`` = 1: kernel ``reset``
    starts it) or goes idle.

    A grasp is over when its world is decided (failed, or proven steady) and ``retire`` (or
    ``flush``: the pool stops), or when its ``nstep`` steps are done. ``progress_out``:
    [grasps handed out (may count past ``ngrasp``), grasps collected], the host's one read per
    graph of steps.
    """
    worldid = wp.tid()
    g = slot_out[worldid]
    if g < 0:
        return
    decided = code_in[worldid] != NONE or finish_in[worldid] != RUNNING
    if not (step_in[worldid] >= nstep or (decided and (retire != 0 or flush != 0))):
        return
    untrusted = (overflow_in[worldid] & overflow_mask) != 0 or not (
        pen_wire_in[worldid] <= max_pen_m)
    c, t_fail, t_dec = _final(code_in[worldid], finish_in[worldid] == STEADY, untrusted,
                              t_fail_in[worldid], t_decided_in[worldid], rise_in[worldid],
                              t_end_s, min_rise_m)
    res_code_out[g] = c
    res_t_fail_out[g] = t_fail
    res_t_decided_out[g] = t_dec
    res_max_tilt_out[g] = max_tilt_in[worldid]
    res_max_slip_out[g] = max_slip_in[worldid]
    res_max_lean_yaw_out[g] = max_lean_yaw_in[worldid]
    res_rise_out[g] = rise_in[worldid]
    res_pen_bed_out[g] = pen_bed_in[worldid]
    res_pen_wire_out[g] = pen_wire_in[worldid]
    res_untrusted_out[g] = int(untrusted)
    res_overflow_out[g] = overflow_in[worldid]
    wp.atomic_add(counts_out, c, 1)
    k = wp.atomic_add(progress_out, 0, 1)
    if k < ngrasp:
        slot_out[worldid] = k
        reset_out[worldid] = 1
    else:
        slot_out[worldid] = -1
    wp.atomic_add(progress_out, 1, 1)


@wp.kernel
def reset(
    # Model:
    nq: int,
    nv: int,
    # Start (the same for every grasp: the settled state, or the model's initial state):
    start_time: float,
    start_step: int,
    start_ref_rel: float,
    start_ref_z: float,
    start_ref_quat: wp.vec4,
    start_pen_bed: float,
    start_pen_wire: float,
    start_overflow: int,
    start_qpos_in: wp.array(dtype=float),
    start_qvel_in: wp.array(dtype=float),
    start_warmstart_in: wp.array(dtype=float),
    # Queue in (per grasp):
    queue_pos_in: wp.array2d(dtype=wp.vec3),
    queue_quat_in: wp.array2d(dtype=wp.quat),
    # World state in/out:
    slot_in: wp.array(dtype=int),
    reset_out: wp.array(dtype=int),
    code_out: wp.array(dtype=int),
    finish_out: wp.array(dtype=int),
    step_out: wp.array(dtype=int),
    t_fail_out: wp.array(dtype=float),
    t_decided_out: wp.array(dtype=float),
    max_tilt_out: wp.array(dtype=float),
    max_slip_out: wp.array(dtype=float),
    max_lean_yaw_out: wp.array(dtype=wp.vec2),
    ref_rel_out: wp.array(dtype=float),
    ref_z_out: wp.array(dtype=float),
    ref_quat_out: wp.array(dtype=wp.vec4),
    rise_out: wp.array(dtype=float),
    pen_bed_out: wp.array(dtype=float),
    pen_wire_out: wp.array(dtype=float),
    overflow_out: wp.array(dtype=int),
    win_n_out: wp.array(dtype=int),
    win_pos_out: wp.array(dtype=wp.vec3),
    win_quat_out: wp.array(dtype=wp.vec4),
    win_max_out: wp.array(dtype=wp.vec4),
    wire_z0_out: wp.array(dtype=float),
    # Data out:
    qpos_out: wp.array2d(dtype=float),
    qvel_out: wp.array2d(dtype=float),
    qacc_warmstart_out: wp.array2d(dtype=float),
    time_out: wp.array(dtype=float),
    mocap_pos_out: wp.array2d(dtype=wp.vec3),
    mocap_quat_out: wp.array2d(dtype=wp.quat),
    d_overflow_out: wp.array(dtype=int),
):
    """Start the grasp ``slot_in`` in every world marked by ``collect`` (``reset_out``): the
    part at the start state (positions, velocities, solver warm start, time, step count and
    verdict references: those of the settled world, or of the model's initial state), the
    grasp's hook poses, its verdict state cleared (mujoco_warp's sticky overflow bits too),
    its early success window closed."""
    worldid = wp.tid()
    if reset_out[worldid] == 0:
        return
    reset_out[worldid] = 0
    g = slot_in[worldid]
    for i in range(nq):
        qpos_out[worldid, i] = start_qpos_in[i]
    for i in range(nv):
        qvel_out[worldid, i] = start_qvel_in[i]
        qacc_warmstart_out[worldid, i] = start_warmstart_in[i]
    time_out[worldid] = start_time
    for h in range(4):
        p = queue_pos_in[g, h]
        mocap_pos_out[worldid, h] = p
        mocap_quat_out[worldid, h] = queue_quat_in[g, h]
    wire_z0_out[worldid] = 0.25 * (queue_pos_in[g, 0][2] + queue_pos_in[g, 1][2]
                                   + queue_pos_in[g, 2][2] + queue_pos_in[g, 3][2])
    d_overflow_out[worldid] = 0
    code_out[worldid] = NONE
    finish_out[worldid] = RUNNING
    step_out[worldid] = start_step
    t_fail_out[worldid] = 0.0
    t_decided_out[worldid] = 0.0
    max_tilt_out[worldid] = 0.0
    max_slip_out[worldid] = 0.0
    max_lean_yaw_out[worldid] = wp.vec2(0.0)
    ref_rel_out[worldid] = start_ref_rel
    ref_z_out[worldid] = start_ref_z
    ref_quat_out[worldid] = start_ref_quat
    rise_out[worldid] = 0.0
    pen_bed_out[worldid] = start_pen_bed
    pen_wire_out[worldid] = start_pen_wire
    overflow_out[worldid] = start_overflow
    _close(worldid, win_n_out, win_pos_out, win_quat_out, win_max_out)
