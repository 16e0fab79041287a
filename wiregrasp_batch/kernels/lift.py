"""Warp kernels of one batched lift: hook motion, per-step verdicts, penetration, counts.

Every kernel runs over worlds (or contacts) on the device, inside the captured step graph;
the host reads the results once per batch. ``verdicts.verdicts_reference`` is the NumPy twin of
``verdict_step`` that the tests compare against.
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


@wp.func
def _rise(t: float, settle_s: float, speed: float, height: float) -> float:
    return wp.clamp(speed * (t - settle_s), 0.0, height)


@wp.kernel
def hook_motion(
    # Params:
    settle_s: float,
    speed_m_s: float,
    height_m: float,
    # Data in:
    time_in: wp.array(dtype=float),
    hook_z0_in: wp.array2d(dtype=float),
    # Data out:
    mocap_pos_out: wp.array2d(dtype=wp.vec3),
):
    """Set every hook's height for the step about to run (time t, before mjw.step)."""
    worldid, hookid = wp.tid()
    p = mocap_pos_out[worldid, hookid]
    z = hook_z0_in[worldid, hookid] + _rise(time_in[worldid], settle_s, speed_m_s, height_m)
    mocap_pos_out[worldid, hookid] = wp.vec3(p[0], p[1], z)


@wp.kernel
def park_failed(
    # Model:
    qposadr: int,
    dofadr: int,
    # State in:
    code_in: wp.array(dtype=int),
    # Data out:
    qpos_out: wp.array2d(dtype=float),
    qvel_out: wp.array2d(dtype=float),
):
    """Retire a world whose verdict is decided: its part is parked at rest at PARK_Z_M.

    Its verdict and metrics are frozen at the failure (``verdict_step`` returns early), so
    nothing it does from here on is read; parked, it has no contacts and no constraint rows,
    so it costs the batch's collision and solver loops (which run to the slowest world)
    nothing. Launched before each ``mjw.step``.
    """
    worldid = wp.tid()
    if code_in[worldid] == NONE:
        return
    qpos_out[worldid, qposadr + 2] = PARK_Z_M
    for i in range(6):
        qvel_out[worldid, dofadr + i] = 0.0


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
    # Data in:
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
    ref_rel_out: wp.array(dtype=float),
    ref_z_out: wp.array(dtype=float),
    ref_quat_out: wp.array(dtype=wp.vec4),
    rise_out: wp.array(dtype=float),
    overflow_out: wp.array(dtype=int),
):
    """Update one world's verdict from the state after a step (see verdicts.py for the rules).

    A world whose verdict is decided is frozen: its metrics and its overflow bits are those up
    to the failure, whatever it does afterwards (parked or not).
    """
    worldid = wp.tid()
    if code_out[worldid] != NONE:
        return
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
    w = wp.dot(q, ref_quat_out[worldid])
    trace = 4.0 * w * w - 1.0
    ang = wp.acos(wp.clamp(0.5 * (trace - 1.0), -1.0, 1.0))
    max_slip_out[worldid] = wp.max(max_slip_out[worldid], slip)
    max_tilt_out[worldid] = wp.max(max_tilt_out[worldid], ang)
    if rel - ref_rel_out[worldid] > fall_m:  # thrown above the wires: not physical
        code_out[worldid] = UNSTABLE
        t_fail_out[worldid] = t
    elif slip > fall_m:
        code_out[worldid] = FALL
        t_fail_out[worldid] = t
    elif ang > tilt_rad:
        code_out[worldid] = TILT
        t_fail_out[worldid] = t
    rise_out[worldid] = x[2] - ref_z_out[worldid]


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
    if code_in[worldid] != NONE:
        return
    depth = -dist_in[conid]
    g = geom_in[conid]
    if g[0] == bed_geom or g[1] == bed_geom:
        wp.atomic_max(pen_bed_out, worldid, depth)
    else:
        wp.atomic_max(pen_wire_out, worldid, depth)


@wp.kernel
def finalize(
    # Params:
    t_end_s: float,
    min_rise_m: float,
    max_pen_m: float,
    overflow_mask: int,
    # Data in:
    overflow_in: wp.array(dtype=int),
    pen_wire_in: wp.array(dtype=float),
    rise_in: wp.array(dtype=float),
    # State in/out:
    code_out: wp.array(dtype=int),
    t_fail_out: wp.array(dtype=float),
    untrusted_out: wp.array(dtype=int),
    counts_out: wp.array(dtype=int),
):
    """Final verdict per world, then counts_out[verdict] += 1.

    Untrusted (buffer overflow, or penetration deeper than the wire is thick) -> unstable;
    never failed but did not rise with the hooks -> fall.
    """
    worldid = wp.tid()
    c = code_out[worldid]
    untrusted = 0
    if (overflow_in[worldid] & overflow_mask) != 0:
        untrusted = 1
    if not (pen_wire_in[worldid] <= max_pen_m):
        untrusted = 1
    if untrusted == 1:
        if c == NONE:
            t_fail_out[worldid] = t_end_s
        c = UNSTABLE
    elif c == NONE and not (rise_in[worldid] >= min_rise_m):
        c = FALL
        t_fail_out[worldid] = t_end_s
    code_out[worldid] = c
    untrusted_out[worldid] = untrusted
    wp.atomic_add(counts_out, c, 1)
