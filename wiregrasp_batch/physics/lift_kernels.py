"""Warp kernels of one batched lift: the hooks' drive, per-step verdicts, penetration, and the
world pool (each world's grasp collected when it is over, the next one of the queue started).

Every kernel runs over worlds (or contacts) on the device, inside the captured step graph; the
host reads the queue's progress once per graph and the results once per pool. The per-world
state is ``state.FIELDS``, held as one (rows, nworld) array per kind in a :class:`World`
(``ints``, ``floats``, ``vec2s``, ``vec3s``, ``vec4s``) whose rows the constants below name;
the per-grasp results and the start state are Worlds too. ``judge_step`` applies the rule of
``verdicts.StepwiseTracker``, the specification (``tracker.VerdictTracker`` is its NumPy twin,
which the tests compare the kernels against): the failure rules, then the early success rule's
window (``_window``), in small functions that take the values they need and return what they
decide; the part's state and its comparison with the settled reference are computed once a
step for both.

Parameters are grouped and suffixed by role as in mujoco_warp: an ``_in`` array is only read,
an ``_out`` array only written, and an in-place update passes one array as both. :func:`launch`
binds every argument by that name, so each kernel's signature is its one argument list.
"""

import functools
import inspect

import warp as wp

from wiregrasp_batch.physics import state
from wiregrasp_batch.physics.codes import UNDECIDED as _UNDECIDED
from wiregrasp_batch.physics.codes import Finish, Verdict
from wiregrasp_batch.physics.verdicts import PARK_Z_M as _PARK_Z_M

# Codes (physics/codes.py) and the parking height (verdicts.PARK_Z_M).
UNDECIDED = wp.constant(_UNDECIDED)
SUCCESS = wp.constant(int(Verdict.SUCCESS))
FALL = wp.constant(int(Verdict.FALL))
TILT = wp.constant(int(Verdict.TILT))
UNSTABLE = wp.constant(int(Verdict.UNSTABLE))
RUNNING = wp.constant(int(Finish.RUNNING))
STEADY = wp.constant(int(Finish.STEADY))
ENDED = wp.constant(int(Finish.ENDED))
PARK_Z_M = wp.constant(float(_PARK_Z_M))  # far above every hook and the bed, m

# Rows of the per-world state (state.ROW) in its kind's array.
CODE = wp.constant(state.ROW["code"])
FINISH = wp.constant(state.ROW["finish"])
STEP = wp.constant(state.ROW["step"])
OVERFLOW = wp.constant(state.ROW["overflow"])
WIN_N = wp.constant(state.ROW["win_n"])
T_FAIL = wp.constant(state.ROW["t_fail"])
T_DECIDED = wp.constant(state.ROW["t_decided"])
MAX_TILT = wp.constant(state.ROW["max_tilt"])
MAX_SLIP = wp.constant(state.ROW["max_slip"])
RISE = wp.constant(state.ROW["rise"])
PEN_WIRE = wp.constant(state.ROW["pen_wire"])
PEN_BED = wp.constant(state.ROW["pen_bed"])
REF_REL = wp.constant(state.ROW["ref_rel"])
REF_Z = wp.constant(state.ROW["ref_z"])
T_PICKUP = wp.constant(state.ROW["t_pickup"])
PICKUP_HEIGHT = wp.constant(state.ROW["pickup_height"])
PICKUP_RUN = wp.constant(state.ROW["pickup_run"])
FAIL_SPEED = wp.constant(state.ROW["fail_speed"])
WIRE_Z0 = wp.constant(state.ROW["wire_z0"])
REST_LOAD = wp.constant(state.ROW["rest_load"])
MAX_LEAN_YAW = wp.constant(state.ROW["max_lean_yaw"])
MAX_SPIN = wp.constant(state.ROW["max_spin"])
WIN_POS = wp.constant(state.ROW["win_pos"])
REF_QUAT = wp.constant(state.ROW["ref_quat"])
WIN_QUAT = wp.constant(state.ROW["win_quat"])
WIN_MAX = wp.constant(state.ROW["win_max"])

# What the early success rule does with a world's window at a step.
_KEEP = wp.constant(0)  # the window is open and within tolerance: it goes on
_OPEN = wp.constant(1)  # a window starts here, this step's state its sample
_CLOSE = wp.constant(2)  # no window here (a closed window's state is all zeros)
_DECIDE = wp.constant(3)  # proven steady: a success, the window kept as it stands
_JUMP = wp.constant(4)  # proven steady with the hooks' stop ahead: jump to shortly before it


@functools.cache
def _parameters(kernel) -> tuple:
    """A kernel's parameter names, in order."""
    return tuple(inspect.signature(kernel.func).parameters)


def launch(kernel, dim, names: dict) -> None:
    """Launch ``kernel`` over ``dim`` with each parameter taken from ``names`` by its name, or
    by its name without an ``_in`` / ``_out`` suffix (so an in-place update gets one array
    twice)."""
    args = []
    for p in _parameters(kernel):
        base = p.rsplit("_", 1)[0] if p.endswith(("_in", "_out")) else p
        key = p if p in names else base
        if key not in names:
            raise KeyError(f"kernel {kernel.key}: no value for parameter {p!r}")
        args.append(names[key])
    wp.launch(kernel, dim=dim, inputs=args)


@wp.struct
class World:
    """The per-world state of ``n`` worlds (a pool's, its per-grasp results, or the one start
    state): one (rows, n) array per kind of ``state.KINDS``, its rows the kind's fields in
    ``state.ROW`` order."""

    ints: wp.array2d(dtype=int)
    floats: wp.array2d(dtype=float)
    vec2s: wp.array2d(dtype=wp.vec2)
    vec3s: wp.array2d(dtype=wp.vec3)
    vec4s: wp.array2d(dtype=wp.vec4)


MEMBERS = {"int": "ints", "float": "floats", "vec2": "vec2s", "vec3": "vec3s", "vec4": "vec4s"}
"""The World member of each kind."""


def world(arrays: dict) -> World:
    """A World of kind -> (rows, n) device arrays (``warp_batch.world_arrays``)."""
    w = World()
    for kind, member in MEMBERS.items():
        setattr(w, member, arrays[kind])
    return w


# ---- the part, the hooks, rotations ----


@wp.func
def _rise(t: float, settle_s: float, speed: float, height: float, ramp: float) -> float:
    """The hooks' rise at time t, m: from ``settle_s`` speeding up at a constant rate to
    ``speed`` over ``ramp`` seconds, rising at it, braking at that rate to rest at ``height``
    (verdicts.wire_rise)."""
    if ramp <= 0.0:
        return wp.clamp(speed * (t - settle_s), 0.0, height)
    since = wp.max(t - settle_s, 0.0)  # time since the start
    left = wp.max(settle_s + height / speed + ramp - t, 0.0)  # time to the top
    if since < ramp:
        return speed * since * since / (2.0 * ramp)
    if left < ramp:
        return height - speed * left * left / (2.0 * ramp)
    return speed * (since - 0.5 * ramp)


@wp.func
def _hook_speed(t: float, settle_s: float, speed: float, height: float, ramp: float) -> float:
    """The hooks' speed at time t: rising linearly to the lift speed over the first ramp, the
    lift speed, falling linearly to 0 over the braking, else 0 (verdicts.wire_speed)."""
    since = t - settle_s
    left = settle_s + height / speed + ramp - t
    if since > 0.0 and left > 0.0:
        if ramp <= 0.0:
            return speed
        return speed * wp.min(wp.min(since, left) / ramp, 1.0)
    return 0.0


@wp.func
def _step_speed(t: float, dt: float, settle_s: float, speed: float, height: float,
                ramp: float) -> float:
    """The hooks' velocity over the step from t to t + dt (drive.step_speed): the lift speed
    for a step wholly between the ramps, the mean speed for one wholly within a ramp (the
    speed at mid-step: in a form float32 keeps exact), else its mean speed over the step from
    the rise (0 at rest)."""
    since = t - settle_s
    left = settle_s + height / speed + ramp - t  # time to the top at t
    if since >= ramp and left - dt >= ramp:
        return speed
    if ramp > 0.0 and since >= 0.0 and since + dt <= ramp:
        return speed * (since + 0.5 * dt) / ramp
    if ramp > 0.0 and left <= ramp and left >= dt:
        return speed * (left - 0.5 * dt) / ramp
    return (_rise(t + dt, settle_s, speed, height, ramp)
            - _rise(t, settle_s, speed, height, ramp)) / dt


@wp.func
def _relative(q: wp.vec4, q_ref: wp.vec4) -> wp.vec4:
    """The relative rotation q q_ref^-1 as (w, ux, uy, uz): its scalar part <q, q_ref> and
    vector part q_ref_w v - q_w v_ref - v x v_ref (verdicts.relative_rotation)."""
    v = wp.vec3(q[1], q[2], q[3])
    v_ref = wp.vec3(q_ref[1], q_ref[2], q_ref[3])
    u = q_ref[0] * v - q[0] * v_ref - wp.cross(v, v_ref)
    return wp.vec4(wp.dot(q, q_ref), u[0], u[1], u[2])


@wp.func
def _angle(q: wp.vec4, q_ref: wp.vec4) -> float:
    """Angle of R(q) R(q_ref)^T, rad: 2 atan2(|vector part|, |scalar part|) of q q_ref^-1
    (verdicts.tilt_angle; accurate for small angles in float32)."""
    r = _relative(q, q_ref)
    return 2.0 * wp.atan2(wp.length(wp.vec3(r[1], r[2], r[3])), wp.abs(r[0]))


@wp.func
def _lean_yaw(q: wp.vec4, q_ref: wp.vec4) -> wp.vec2:
    """(lean, yaw) of R(q) R(q_ref)^T, rad: its tip of the vertical and its turn about it
    (verdicts.lean_yaw)."""
    r = _relative(q, q_ref)
    lean = 2.0 * wp.atan2(wp.sqrt(r[1] * r[1] + r[2] * r[2]), wp.sqrt(r[0] * r[0] + r[3] * r[3]))
    return wp.vec2(lean, 2.0 * wp.atan2(wp.abs(r[3]), wp.abs(r[0])))


@wp.func
def _part(qpos_in: wp.array2d(dtype=float), qvel_in: wp.array2d(dtype=float), worldid: int,
          qposadr: int, dofadr: int):
    """A world's part: position, orientation (w, x, y, z), linear and angular velocity."""
    x = wp.vec3(qpos_in[worldid, qposadr], qpos_in[worldid, qposadr + 1],
                qpos_in[worldid, qposadr + 2])
    q = wp.vec4(qpos_in[worldid, qposadr + 3], qpos_in[worldid, qposadr + 4],
                qpos_in[worldid, qposadr + 5], qpos_in[worldid, qposadr + 6])
    v = wp.vec3(qvel_in[worldid, dofadr], qvel_in[worldid, dofadr + 1],
                qvel_in[worldid, dofadr + 2])
    w = wp.vec3(qvel_in[worldid, dofadr + 3], qvel_in[worldid, dofadr + 4],
                qvel_in[worldid, dofadr + 5])
    return x, q, v, w


@wp.func
def _copy(src_in: World, i: int, dst_out: World, j: int):
    """World ``i`` of ``src_in`` to world ``j`` of ``dst_out``, every row of every kind."""
    for r in range(src_in.ints.shape[0]):
        dst_out.ints[r, j] = src_in.ints[r, i]
    for r in range(src_in.floats.shape[0]):
        dst_out.floats[r, j] = src_in.floats[r, i]
    for r in range(src_in.vec2s.shape[0]):
        dst_out.vec2s[r, j] = src_in.vec2s[r, i]
    for r in range(src_in.vec3s.shape[0]):
        dst_out.vec3s[r, j] = src_in.vec3s[r, i]
    for r in range(src_in.vec4s.shape[0]):
        dst_out.vec4s[r, j] = src_in.vec4s[r, i]


@wp.func
def _undecided(world_in: World, worldid: int) -> bool:
    """Whether a world's verdict is still open: no failure, neither steady nor ended."""
    return world_in.ints[CODE, worldid] == UNDECIDED and world_in.ints[FINISH, worldid] == RUNNING


# ---- the rules ----


@wp.func
def _trusted(x: wp.vec3, q: wp.vec4, v: wp.vec3, w: wp.vec3, max_speed_m_s: float) -> bool:
    """The state is finite and the part no faster than ``max_speed_m_s`` (else: unstable)."""
    for i in range(3):
        if not wp.isfinite(x[i]) or not wp.isfinite(v[i]) or not wp.isfinite(w[i]):
            return False
    for i in range(4):
        if not wp.isfinite(q[i]):
            return False
    return wp.length(v) <= max_speed_m_s


@wp.func
def _failure(up: float, slip: float, never: bool, ang: float, fall_m: float,
             tilt_rad: float) -> int:
    """The failure code of a judged step: thrown above the wires (not physical: unstable),
    dropped below them since the pick-up or never picked up, or turned too far; UNDECIDED if
    none."""
    if up > fall_m:
        return UNSTABLE
    if slip > fall_m or never:
        return FALL
    if ang > tilt_rad:
        return TILT
    return UNDECIDED


@wp.func
def _widen(m: wp.vec4, prel: wp.vec3, q: wp.vec4, vrel: float, spin: float, win_pos: wp.vec3,
           win_quat: wp.vec4) -> wp.vec4:
    """An open window's maxima with this step: its change of position relative to the hooks
    and of orientation from the window's sample, its speeds."""
    return wp.vec4(wp.max(m[0], wp.length(prel - win_pos)), wp.max(m[1], _angle(q, win_quat)),
                   wp.max(m[2], vrel), wp.max(m[3], spin))


@wp.func
def _within(m: wp.vec4, tol: wp.vec4) -> bool:
    """Every statistic of a window within its tolerance."""
    return m[0] <= tol[0] and m[1] <= tol[1] and m[2] <= tol[2] and m[3] <= tol[3]


@wp.func
def _proven(slip: float, up: float, ang: float, m: wp.vec4, rem_s: float, window_s: float,
            fall_m: float, tilt_rad: float) -> bool:
    """A complete window's drift, extrapolated at its rate over the rest of the lift
    (``rem_s``), reaches no failure threshold."""
    rate = m[0] / window_s
    return (slip + rate * rem_s < fall_m and up + rate * rem_s < fall_m
            and ang + m[1] / window_s * rem_s < tilt_rad)


@wp.func
def _proven_outcome(count: int, steady_steps: int, stop_step: int, jump_step: int) -> int:
    """What a window proven steady at step count ``count`` does: decide, unless the hooks'
    stop lies ahead of it (or within it); then jump, if the jump lands ahead; else start
    again."""
    if stop_step == 0 or count - steady_steps >= stop_step:
        return _DECIDE
    if count < jump_step:
        return _JUMP
    return _OPEN


@wp.func
def _may_open(count: int, steady_steps: int, stop_step: int, jump_step: int) -> bool:
    """A window may start at step count ``count``: one straddling the hooks' stop could
    neither decide nor jump (verdicts.may_open)."""
    return stop_step == 0 or count >= stop_step or count + steady_steps < jump_step


@wp.func
def _outcome(n: int, m: wp.vec4, tol: wp.vec4, proven: bool, count: int, steady_steps: int,
             stop_step: int, jump_step: int, can_open: bool) -> int:
    """What the rule does with a world's window after this step: ``n`` its steps (-1: none
    open), ``m`` its maxima with this step. A window out of tolerance, or complete and not
    deciding, starts again here where one may open (``can_open``), as a closed one does."""
    what = _OPEN
    if n >= 0 and _within(m, tol):
        what = _KEEP
        if n >= steady_steps:
            what = _OPEN
            if proven:
                what = _proven_outcome(count, steady_steps, stop_step, jump_step)
    if what == _OPEN and not can_open:
        what = _CLOSE
    return what


@wp.func
def _next_window(what: int, n: int, m: wp.vec4, win_pos: wp.vec3, win_quat: wp.vec4,
                 prel: wp.vec3, q: wp.vec4, vrel: float, spin: float):
    """A world's window after the rule's ``what``: (steps, sample position, sample
    orientation, maxima)."""
    if what == _OPEN:
        return 0, prel, q, wp.vec4(0.0, 0.0, vrel, spin)
    if what == _CLOSE or what == _JUMP:
        return -1, wp.vec3(0.0), wp.vec4(0.0), wp.vec4(0.0)
    return n, win_pos, win_quat, m


@wp.func
def _fail(worldid: int, code: int, t: float, speeds: wp.vec2, world_out: World):
    """A world fails with ``code`` at time t, at ``speeds`` (angular, downwards relative to
    the hooks: verdicts.failure_speeds)."""
    world_out.ints[CODE, worldid] = code
    world_out.floats[T_FAIL, worldid] = t
    world_out.vec2s[FAIL_SPEED, worldid] = speeds


@wp.func
def _jump(worldid: int, count: int, t: float, z: float, qposadr: int, jump_step: int,
          timestep_s: float, settle_s: float, speed: float, height: float, ramp: float,
          time_out: wp.array(dtype=float), qpos_out: wp.array2d(dtype=float), world_out: World):
    """Jump a world over its steady rise to ``jump_step`` (verdicts.jump_state): its time
    advances and its part rises with the wires, ahead of the next step."""
    by = jump_step - count
    t1 = t + float(by) * timestep_s
    qpos_out[worldid, qposadr + 2] = z + (_rise(t1, settle_s, speed, height, ramp)
                                          - _rise(t, settle_s, speed, height, ramp))
    time_out[worldid] = t1
    world_out.ints[STEP, worldid] = jump_step


# ---- kernels ----


@wp.kernel
def hook_drive(
    # Model:
    hook_qposadr: int,
    hook_dofadr: int,
    hook_inertia_kg: float,
    hook_weight_n: float,
    opt_timestep: float,
    # Params:
    settle_s: float,
    lift_speed_m_s: float,
    lift_height_m: float,
    lift_ramp_s: float,
    # Data in:
    time_in: wp.array(dtype=float),
    # Data out:
    qpos_out: wp.array2d(dtype=float),
    qvel_out: wp.array2d(dtype=float),
    qfrc_applied_out: wp.array2d(dtype=float),
):
    """Prescribe every hook's slide joint for the step about to run (time t, before mjw.step):
    its position the rise at t, its velocity the previous step's, and the force that changes it
    to this step's within the step, with the hook's weight (physics/drive.py)."""
    worldid, hookid = wp.tid()
    t = time_in[worldid]
    dt = opt_timestep
    before = _step_speed(t - dt, dt, settle_s, lift_speed_m_s, lift_height_m, lift_ramp_s)
    now = _step_speed(t, dt, settle_s, lift_speed_m_s, lift_height_m, lift_ramp_s)
    qpos_out[worldid, hook_qposadr + hookid] = _rise(t, settle_s, lift_speed_m_s, lift_height_m,
                                                     lift_ramp_s)
    qvel_out[worldid, hook_dofadr + hookid] = before
    qfrc_applied_out[worldid, hook_dofadr + hookid] = (hook_inertia_kg * (now - before) / dt
                                                       + hook_weight_n)


@wp.kernel
def park_failed(
    # Model:
    part_qposadr: int,
    part_dofadr: int,
    powder_eq: int,
    # World state in:
    world_in: World,
    # Data out:
    qpos_out: wp.array2d(dtype=float),
    qvel_out: wp.array2d(dtype=float),
    eq_active_out: wp.array2d(dtype=bool),
):
    """Retire a world whose verdict is decided (failed, proven steady by the early success
    rule, or at the end of its lift): its part is parked at rest at PARK_Z_M.

    Its verdict and metrics are frozen at the decision (``judge_step`` returns early), so
    nothing it does from here on is read; parked, it has no contacts and no constraint rows
    (the powder's weld, if still on, is released), so it costs the batch's collision and
    solver loops (which run to the slowest world) nothing. Launched before each ``mjw.step``.
    """
    worldid = wp.tid()
    if _undecided(world_in, worldid):
        return
    if powder_eq >= 0:
        eq_active_out[worldid, powder_eq] = False
    qpos_out[worldid, part_qposadr + 2] = PARK_Z_M
    for i in range(6):
        qvel_out[worldid, part_dofadr + i] = 0.0


@wp.kernel
def max_penetration(
    # Model:
    bed_geom: int,
    # Data in:
    nacon_in: wp.array(dtype=int),
    contact_dist_in: wp.array(dtype=float),
    contact_geom_in: wp.array(dtype=wp.vec2i),
    contact_worldid_in: wp.array(dtype=int),
    # World state in:
    world_in: World,
    # World state out:
    world_out: World,
):
    """Deepest penetration per world until its verdict is decided, part-on-bed and
    part-on-wire, m. Launched after ``mjw.step`` and before ``judge_step``, so the contacts of
    the step a world fails in still count."""
    conid = wp.tid()
    if conid >= nacon_in[0]:  # nacon counts past the buffer on overflow
        return
    worldid = contact_worldid_in[conid]
    if not _undecided(world_in, worldid):
        return
    depth = -contact_dist_in[conid]
    g = contact_geom_in[conid]
    if g[0] == bed_geom or g[1] == bed_geom:
        wp.atomic_max(world_out.floats, PEN_BED, worldid, depth)
    else:
        wp.atomic_max(world_out.floats, PEN_WIRE, worldid, depth)


@wp.kernel
def part_loads(
    # Model:
    bed_geom: int,
    part_body: int,
    geom_bodyid: wp.array(dtype=int),
    # Data in:
    nacon_in: wp.array(dtype=int),
    contact_geom_in: wp.array(dtype=wp.vec2i),
    contact_worldid_in: wp.array(dtype=int),
    contact_frame_in: wp.array(dtype=wp.mat33),
    contact_dim_in: wp.array(dtype=int),
    contact_efc_address_in: wp.array2d(dtype=int),
    efc_force_in: wp.array2d(dtype=float),
    # World state in:
    world_in: World,
    # Out (per world, summed: kernel judge_step reads them and clears them for the next step):
    bed_load_out: wp.array(dtype=float),
    hook_load_out: wp.array(dtype=float),
):
    """The vertical forces on the part per undecided world, N: of its contacts with the bed
    (``bed_load``) and with the hooks (``hook_load``, every other contact of the part): each
    contact's force in its frame (elliptic cone: its constraint rows in order, normal first; a
    contact in the gap, not yet touching, has none) turned into the world frame, on the part
    (MuJoCo applies it to the contact's second geom, against its first), as MuJoCo C's
    netforce contact sensors ``scene.BED_LOAD_SENSOR`` and ``scene.PART_LOAD_SENSOR`` give it.
    Launched after ``mjw.step``: the forces of the step just taken."""
    conid = wp.tid()
    if conid >= nacon_in[0]:  # nacon counts past the buffer on overflow
        return
    worldid = contact_worldid_in[conid]
    if not _undecided(world_in, worldid):
        return
    frame = contact_frame_in[conid]
    fz = float(0.0)  # noqa: UP018 (a Warp variable the loop adds to, not a constant)
    for j in range(wp.min(contact_dim_in[conid], 3)):  # normal, then the two tangents
        adr = contact_efc_address_in[conid, j]
        if adr < 0 or adr >= efc_force_in.shape[1]:
            return
        fz += efc_force_in[worldid, adr] * frame[j, 2]
    g = contact_geom_in[conid]
    if geom_bodyid[g[0]] == part_body:  # the part is the first geom: the force on it is opposite
        fz = -fz
    if g[0] == bed_geom or g[1] == bed_geom:
        wp.atomic_add(bed_load_out, worldid, fz)
    else:
        wp.atomic_add(hook_load_out, worldid, fz)


@wp.func
def _window(worldid: int, count: int, t: float, x: wp.vec3, q: wp.vec4, v: wp.vec3, w: wp.vec3,
            rel: float, slip: float, up: float, ang: float, clear: bool, settle_s: float,
            lift_speed_m_s: float, lift_height_m: float, lift_ramp_s: float, slack_m: float,
            fall_m: float,
            tilt_rad: float, t_end_s: float, steady_steps: int, steady_window_s: float,
            steady_tol: wp.vec4, stop_step: int, jump_step: int, world_in: World,
            world_out: World) -> int:
    """The early success rule's window of a world left undecided by the failure rules after
    settling (verdicts.StepwiseTracker._window): the window takes the step, and decides the
    world steady (its finish STEADY), opens, closes or asks for a jump. Returns what it did
    (``_KEEP`` ... ``_JUMP``).

    The window state is ``win_*``; ``steady_tol``: the rule's tolerances (height change m,
    rotation rad, speed relative to the hooks m/s, angular speed rad/s); ``clear``: the part
    is picked up and clear of the bed after this step (a window may open).
    """
    prel = wp.vec3(x[0], x[1], rel)  # position relative to the hooks
    vrel = wp.length(v - wp.vec3(0.0, 0.0, _hook_speed(t, settle_s, lift_speed_m_s,
                                                         lift_height_m, lift_ramp_s)))
    spin = wp.length(w)
    n = world_in.ints[WIN_N, worldid]
    m = world_in.vec4s[WIN_MAX, worldid]
    win_pos = world_in.vec3s[WIN_POS, worldid]
    win_quat = world_in.vec4s[WIN_QUAT, worldid]
    if n >= 0:  # an open window takes the step
        n += 1
        m = _widen(m, prel, q, vrel, spin, win_pos, win_quat)
    can_open = clear and _may_open(count, steady_steps, stop_step, jump_step)
    what = _outcome(n, m, steady_tol, _proven(slip, up, ang, m, t_end_s - t, steady_window_s,
                                              fall_m, tilt_rad),
                    count, steady_steps, stop_step, jump_step, can_open)
    n, win_pos, win_quat, m = _next_window(what, n, m, win_pos, win_quat, prel, q, vrel, spin)
    world_out.ints[WIN_N, worldid] = n
    world_out.vec3s[WIN_POS, worldid] = win_pos
    world_out.vec4s[WIN_QUAT, worldid] = win_quat
    world_out.vec4s[WIN_MAX, worldid] = m
    if what == _DECIDE:
        world_out.ints[FINISH, worldid] = STEADY
        world_out.floats[T_DECIDED, worldid] = t
    return what


@wp.kernel
def judge_step(
    # Model:
    part_qposadr: int,
    part_dofadr: int,
    powder_eq: int,
    # Params (verdicts.VerdictParams; steady_steps 0: the early success rule is off):
    settle_s: float,
    lift_speed_m_s: float,
    lift_height_m: float,
    lift_ramp_s: float,
    slack_m: float,
    fall_m: float,
    tilt_rad: float,
    max_speed_m_s: float,
    pickup_share: float,
    pickup_steps: int,
    never_m: float,
    max_pen_m: float,
    t_end_s: float,
    steady_steps: int,
    steady_window_s: float,
    steady_tol: wp.vec4,
    timestep_s: float,
    stop_step: int,
    jump_step: int,
    nstep: int,
    # Data in:
    time_in: wp.array(dtype=float),
    qpos_in: wp.array2d(dtype=float),
    qvel_in: wp.array2d(dtype=float),
    overflow_in: wp.array(dtype=int),
    bed_load_in: wp.array(dtype=float),
    hook_load_in: wp.array(dtype=float),
    # World state in:
    world_in: World,
    # Data out (a world jumping over its steady rise: its time and its part's height; the
    # powder released at the pick-up; the loads cleared for the next step):
    time_out: wp.array(dtype=float),
    qpos_out: wp.array2d(dtype=float),
    eq_active_out: wp.array2d(dtype=bool),
    bed_load_out: wp.array(dtype=float),
    hook_load_out: wp.array(dtype=float),
    # World state out:
    world_out: World,
):
    """One step of a world's verdict from its state after the step (verdicts.StepwiseTracker):
    its step count; for an undecided world the pick-up (in powder, the part released from the
    next step on), the failure rules and the metrics, then the early success rule's window
    (:func:`_window`); a world undecided after its ``nstep`` steps is ENDED.

    A world whose verdict is decided (a failure, or its finish STEADY: an early success, or
    ENDED: its steps done) is frozen: its metrics and its overflow bits are those up to the
    decision, whatever it does afterwards (parked or not); only its step count goes on. A window
    proven steady while the hooks' stop lies ahead makes the world jump over its steady rise to
    ``jump_step``: its time and its part's height advance in place, ahead of the next step.
    """
    worldid = wp.tid()
    bed = bed_load_in[worldid]
    hooks = hook_load_in[worldid]
    bed_load_out[worldid] = 0.0
    hook_load_out[worldid] = 0.0
    count = world_in.ints[STEP, worldid] + 1
    world_out.ints[STEP, worldid] = count
    if not _undecided(world_in, worldid):
        return
    world_out.ints[OVERFLOW, worldid] = world_in.ints[OVERFLOW, worldid] | overflow_in[worldid]
    t = time_in[worldid]
    x, q, v, w = _part(qpos_in, qvel_in, worldid, part_qposadr, part_dofadr)
    deep = not (world_in.floats[PEN_WIRE, worldid] <= max_pen_m)  # this step's contacts counted
    if deep or not _trusted(x, q, v, w, max_speed_m_s):
        _fail(worldid, UNSTABLE, t, wp.vec2(0.0), world_out)
        return
    ref_quat = world_in.vec4s[REF_QUAT, worldid]
    ref_rel = world_in.floats[REF_REL, worldid]
    rel = x[2] - (world_in.floats[WIRE_Z0, worldid]
                  + _rise(t, settle_s, lift_speed_m_s, lift_height_m, lift_ramp_s))
    what = _KEEP
    if t <= settle_s:  # settling: the state at its end is the reference
        world_out.floats[REF_REL, worldid] = rel
        world_out.floats[REF_Z, worldid] = x[2]
        world_out.vec4s[REF_QUAT, worldid] = q
    else:
        t_pickup = world_in.floats[T_PICKUP, worldid]
        height = world_in.floats[PICKUP_HEIGHT, worldid]
        if t_pickup < 0.0:
            run = 0
            rest = world_in.floats[REST_LOAD, worldid]
            if hooks >= pickup_share * rest and bed <= (1.0 - pickup_share) * rest:
                run = world_in.ints[PICKUP_RUN, worldid] + 1
            world_out.ints[PICKUP_RUN, worldid] = run
            if run >= pickup_steps:
                t_pickup = t
                height = ref_rel - rel
                world_out.floats[T_PICKUP, worldid] = t_pickup
                world_out.floats[PICKUP_HEIGHT, worldid] = height
                if powder_eq >= 0:  # the tips carry it: out of the powder
                    eq_active_out[worldid, powder_eq] = False
        picked = t_pickup >= 0.0
        base = ref_rel - height  # rel at the pick-up (before it: the settled one)
        slip = wp.where(picked, wp.max(base - rel, 0.0), 0.0)
        up = rel - base
        never = not picked and _rise(t, settle_s, lift_speed_m_s, lift_height_m,
                                     lift_ramp_s) > never_m
        ang = _angle(q, ref_quat)
        world_out.floats[MAX_SLIP, worldid] = wp.max(world_in.floats[MAX_SLIP, worldid], slip)
        world_out.floats[MAX_TILT, worldid] = wp.max(world_in.floats[MAX_TILT, worldid], ang)
        ly = _lean_yaw(q, ref_quat)
        m_ly = world_in.vec2s[MAX_LEAN_YAW, worldid]
        world_out.vec2s[MAX_LEAN_YAW, worldid] = wp.vec2(wp.max(m_ly[0], ly[0]),
                                                        wp.max(m_ly[1], ly[1]))
        if picked:
            world_out.floats[MAX_SPIN, worldid] = wp.max(world_in.floats[MAX_SPIN, worldid],
                                                         wp.length(w))
        rise = x[2] - world_in.floats[REF_Z, worldid]
        world_out.floats[RISE, worldid] = rise
        code = _failure(up, slip, never, ang, fall_m, tilt_rad)
        if code != UNDECIDED:
            hook_v = _hook_speed(t, settle_s, lift_speed_m_s, lift_height_m, lift_ramp_s)
            _fail(worldid, code, t, wp.vec2(wp.length(w), wp.max(hook_v - v[2], 0.0)),
                  world_out)
            return
        if steady_steps > 0:
            clear = picked and rise >= fall_m + slack_m
            what = _window(worldid, count, t, x, q, v, w, rel, slip, up, ang, clear, settle_s,
                           lift_speed_m_s, lift_height_m, lift_ramp_s, slack_m, fall_m,
                           tilt_rad, t_end_s,
                           steady_steps, steady_window_s, steady_tol, stop_step, jump_step,
                           world_in, world_out)
            if what == _JUMP:
                _jump(worldid, count, t, x[2], part_qposadr, jump_step, timestep_s, settle_s,
                      lift_speed_m_s, lift_height_m, lift_ramp_s, time_out, qpos_out, world_out)
    if count >= nstep and what != _DECIDE:
        world_out.ints[FINISH, worldid] = ENDED


@wp.func
def _final(c: int, steady: bool, untrusted: bool, t_fail: float, t_decided: float,
           rise: float, end_s: float, min_rise_m: float):
    """A world's final verdict, failure time and decision time (verdicts.final_verdicts and
    verdicts.decision_times): untrusted -> unstable; never failed, not proven steady and not
    risen with the hooks -> fall at the lift's end; else undecided -> success."""
    code = c
    t_f = t_fail
    t_stop = end_s
    if steady:
        t_stop = t_decided
    if untrusted:
        if code == UNDECIDED:
            t_f = t_stop
        code = UNSTABLE
    elif code == UNDECIDED and not steady and not (rise >= min_rise_m):
        code = FALL
        t_f = end_s
    if code == UNDECIDED:
        code = SUCCESS
    if code != SUCCESS:
        t_stop = t_f
    return code, t_f, t_stop


@wp.func
def _next_grasp(worldid: int, ngrasp: int, progress_out: wp.array(dtype=int),
                slot_out: wp.array(dtype=int), reset_out: wp.array(dtype=int)):
    """Hand a world the next grasp of the queue (kernel ``reset`` starts it), or none."""
    k = wp.atomic_add(progress_out, 0, 1)
    if k < ngrasp:
        slot_out[worldid] = k
        reset_out[worldid] = 1
    else:
        slot_out[worldid] = -1
    wp.atomic_add(progress_out, 1, 1)


@wp.kernel
def collect(
    # Params:
    ngrasp: int,
    nstep: int,
    retire: int,
    flush: int,
    end_s: float,
    min_rise_m: float,
    max_pen_m: float,
    overflow_mask: int,
    # World state in:
    world_in: World,
    # Pool in/out (the grasp each world runs, -1: idle; whether kernel reset starts it):
    slot_in: wp.array(dtype=int),
    slot_out: wp.array(dtype=int),
    reset_out: wp.array(dtype=int),
    # Results out (per grasp: its world's state, the final verdict) and the queue's
    # progress:
    res_out: World,
    res_untrusted_out: wp.array(dtype=int),
    counts_out: wp.array(dtype=int),
    progress_out: wp.array(dtype=int),
):
    """Collect every world whose grasp is over: its state goes to the grasp's results
    (``res_out``), with its final verdict, failure and decision times (``_final``);
    counts_out[verdict] += 1, and the world takes the next grasp of the queue or goes idle.

    A grasp is over when its world is decided (failed, or proven steady) and ``retire`` (or
    ``flush``: the pool stops), or when its ``nstep`` steps are done. ``progress_out``:
    [grasps handed out (may count past ``ngrasp``), grasps collected], the host's one read per
    graph of steps.
    """
    worldid = wp.tid()
    g = slot_in[worldid]
    if g < 0:
        return
    done = world_in.ints[STEP, worldid] >= nstep
    if not (done or (not _undecided(world_in, worldid) and (retire != 0 or flush != 0))):
        return
    _copy(world_in, worldid, res_out, g)
    untrusted = (world_in.ints[OVERFLOW, worldid] & overflow_mask) != 0 or not (
        world_in.floats[PEN_WIRE, worldid] <= max_pen_m)
    c, t_fail, t_dec = _final(world_in.ints[CODE, worldid],
                              world_in.ints[FINISH, worldid] == STEADY, untrusted,
                              world_in.floats[T_FAIL, worldid], world_in.floats[T_DECIDED, worldid],
                              world_in.floats[RISE, worldid], end_s, min_rise_m)
    res_out.ints[CODE, g] = c
    res_out.floats[T_FAIL, g] = t_fail
    res_out.floats[T_DECIDED, g] = t_dec
    res_untrusted_out[g] = int(untrusted)
    wp.atomic_add(counts_out, c, 1)
    _next_grasp(worldid, ngrasp, progress_out, slot_out, reset_out)


def _reset_rows(dtype):
    """The kernel by which a world starting a grasp takes the grasp's row of a per-world Model
    field of ``dtype`` (the trials' friction, masses, centre of mass:
    ``variations.grasp_fields``), launched before :func:`reset`, which clears the flag. One
    kernel per dtype: a generic (``Any``) one copied vector rows wrongly when replayed from a
    graph on Warp's CPU device."""

    def kernel(
        # Pool in (the grasp each world runs; whether kernel reset starts it this step):
        slot_in: wp.array(dtype=int),
        reset_in: wp.array(dtype=int),
        # In (a per-grasp Model field, one row per grasp):
        rows_in: wp.array2d(dtype=dtype),
        # Model out (the same field, one row per world):
        field_out: wp.array2d(dtype=dtype),
    ):
        worldid, col = wp.tid()
        if reset_in[worldid] == 0:
            return
        field_out[worldid, col] = rows_in[slot_in[worldid], col]

    kernel.__name__ = kernel.__qualname__ = f"reset_rows_{dtype.__name__}"
    return wp.kernel(kernel, module="unique")


RESET_ROWS = {dtype: _reset_rows(dtype) for dtype in (wp.float32, wp.vec2, wp.vec3)}
"""The row-copying kernel of each per-world Model field dtype (``variations.FIELDS``)."""


@wp.kernel
def reset(
    # Model:
    nq: int,
    nv: int,
    nbody: int,
    powder_eq: int,
    # Start (the same for every grasp: the settled world, or the model's initial state; its
    # state one world, state.start_values):
    start_time: float,
    start_qpos_in: wp.array(dtype=float),
    start_qvel_in: wp.array(dtype=float),
    start_warmstart_in: wp.array(dtype=float),
    start_cvel_in: wp.array(dtype=wp.spatial_vector),
    start_in: World,
    # Queue in (per grasp):
    queue_pos_in: wp.array2d(dtype=wp.vec3),
    queue_quat_in: wp.array2d(dtype=wp.quat),
    queue_rest_load_in: wp.array(dtype=float),
    # Pool in/out:
    slot_in: wp.array(dtype=int),
    reset_in: wp.array(dtype=int),
    reset_out: wp.array(dtype=int),
    # Data out:
    qpos_out: wp.array2d(dtype=float),
    qvel_out: wp.array2d(dtype=float),
    qacc_warmstart_out: wp.array2d(dtype=float),
    cvel_out: wp.array2d(dtype=wp.spatial_vector),
    time_out: wp.array(dtype=float),
    mocap_pos_out: wp.array2d(dtype=wp.vec3),
    mocap_quat_out: wp.array2d(dtype=wp.quat),
    overflow_out: wp.array(dtype=int),
    eq_active_out: wp.array2d(dtype=bool),
    # World state out:
    world_out: World,
):
    """Start the grasp ``slot_in`` in every world marked by ``collect`` (``reset_in``): the
    part at the start state (positions, velocities, solver warm start, the bodies' com-based
    velocities, time), held by the powder if the scene has it, the grasp's hook poses, mean
    wire height and part's weight, its state at its start rows (step count and verdict
    references: those of the settled world, or of the model's initial state; the rest at their
    reset values),
    mujoco_warp's sticky overflow bits cleared."""
    worldid = wp.tid()
    if reset_in[worldid] == 0:
        return
    reset_out[worldid] = 0
    g = slot_in[worldid]
    for i in range(nq):
        qpos_out[worldid, i] = start_qpos_in[i]
    for i in range(nv):
        qvel_out[worldid, i] = start_qvel_in[i]
        qacc_warmstart_out[worldid, i] = start_warmstart_in[i]
    for b in range(nbody):  # read by mujoco_warp's weld rows before the step computes them
        cvel_out[worldid, b] = start_cvel_in[b]
    time_out[worldid] = start_time
    for h in range(4):
        mocap_pos_out[worldid, h] = queue_pos_in[g, h]
        mocap_quat_out[worldid, h] = queue_quat_in[g, h]
    overflow_out[worldid] = 0
    if powder_eq >= 0:
        eq_active_out[worldid, powder_eq] = True
    _copy(start_in, 0, world_out, worldid)
    world_out.floats[WIRE_Z0, worldid] = 0.25 * (queue_pos_in[g, 0][2] + queue_pos_in[g, 1][2]
                                                + queue_pos_in[g, 2][2] + queue_pos_in[g, 3][2])
    world_out.floats[REST_LOAD, worldid] = queue_rest_load_in[g]
