"""Warp kernels of one batched lift: per-step verdicts, penetration, the loads on the part, and the
world pool (each world's grasp collected when it is over, the next one of the queue started).
The hooks' drive is ``drive_warp.hook_drive``.

Every kernel runs over worlds (or contacts) on the device, inside the captured step graph; the
host reads the queue's progress once per graph and the results once per pool. The per-world
state is ``state.FIELDS``, held as one (rows, nworld) array per kind in a :class:`World`
(``ints``, ``floats``, ``vec2s``, ``vec3s``, ``vec4s``), indexed by field name
(``world_in.floats[Row.max_slip, worldid]``, ``state.Row``); the per-grasp results and the
start state are Worlds too. ``judge_step`` applies the rule of ``verdicts.StepwiseTracker``, the
specification (``tracker.VerdictTracker`` is its NumPy twin, which the tests compare the kernels
against): the failure rules, then the early success rule's window (``_window``), in small
functions that take the values they need and return what they decide.

Parameters are grouped as in mujoco_warp: the model's addresses (:class:`Part`), the lift's
motion (``drive_warp.LiftMotion``), the rules (:class:`VerdictRules`) and the run (:class:`Run`)
first, then what is read (suffix ``_in``), then what is written (``_out``); an ``_in`` is never
written, an ``_out`` never read but by an atomic update, and an in-place update passes one
struct as both (tests/test_kernels.py checks it). The Data a kernel touches is one
:class:`Data` of mujoco_warp's arrays; launches list their arguments (``warp_batch``).
"""

import warp as wp

from wiregrasp_batch.physics import verdicts
from wiregrasp_batch.physics.codes import UNDECIDED, Finish, Verdict
from wiregrasp_batch.physics.drive_warp import LiftMotion, jump, may_open, rise, speed
from wiregrasp_batch.physics.state import Row
from wiregrasp_batch.physics.verdicts import PARK_Z_M


class Window:
    """What the early success rule does with a world's window at a step."""

    KEEP = 0  # the window is open and within tolerance: it goes on
    OPEN = 1  # a window starts here, this step's state its sample
    CLOSE = 2  # no window here (a closed window's state is all zeros)
    DECIDE = 3  # proven steady: a success, the window kept as it stands
    JUMP = 4  # proven steady with the hooks' stop ahead: jump to shortly before it
    FAILED = 5  # not for the window: a failure rule fired at this step


@wp.struct
class World:
    """The per-world state of ``n`` worlds (a pool's, its per-grasp results, or the one start
    state): one (rows, n) array per kind of ``state.KINDS``, its rows the kind's fields in
    ``state.Row`` order."""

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


@wp.struct
class Part:
    """Where the part is in the model (``scene.SceneInfo``): its free joint's first position
    and velocity addresses, the powder's weld (-1: none), the bed's geom, the part's body and
    the model's geom -> body map (which geom of a contact is the part's)."""

    qposadr: int
    dofadr: int
    powder_eq: int
    bed_geom: int
    body: int
    geom_bodyid: wp.array(dtype=int)


def part_of(info, m) -> Part:
    """The :class:`Part` of a ``scene.SceneInfo`` in mujoco_warp's Model ``m``."""
    p = Part()
    p.qposadr, p.dofadr = info.part_qposadr, info.part_dofadr
    p.powder_eq, p.bed_geom = info.powder_eq, info.bed_geom
    p.body, p.geom_bodyid = info.part_body, m.geom_bodyid
    return p


@wp.struct
class Data:
    """The arrays of mujoco_warp's Data the lift's kernels read or write (its contacts' and
    constraints' too), and the bed's and the hooks' vertical loads on the part per world, N
    (kernel ``part_loads`` sums them, ``judge_step`` reads and clears them)."""

    time: wp.array(dtype=float)
    qpos: wp.array2d(dtype=float)
    qvel: wp.array2d(dtype=float)
    qacc_warmstart: wp.array2d(dtype=float)
    cvel: wp.array2d(dtype=wp.spatial_vector)
    mocap_pos: wp.array2d(dtype=wp.vec3)
    mocap_quat: wp.array2d(dtype=wp.quat)
    eq_active: wp.array2d(dtype=bool)
    overflow: wp.array(dtype=int)
    nacon: wp.array(dtype=int)
    contact_dist: wp.array(dtype=float)
    contact_geom: wp.array(dtype=wp.vec2i)
    contact_worldid: wp.array(dtype=int)
    contact_frame: wp.array(dtype=wp.mat33)
    contact_dim: wp.array(dtype=int)
    contact_efc_address: wp.array2d(dtype=int)
    efc_force: wp.array2d(dtype=float)
    bed_load: wp.array(dtype=float)
    hook_load: wp.array(dtype=float)


def data_of(d, bed_load, hook_load) -> Data:
    """The :class:`Data` of mujoco_warp's Data ``d`` and the pool's ``bed_load`` and
    ``hook_load`` arrays."""
    out = Data()
    for name in ("time", "qpos", "qvel", "qacc_warmstart", "cvel", "mocap_pos", "mocap_quat",
                 "eq_active", "overflow", "nacon"):
        setattr(out, name, getattr(d, name))
    out.contact_dist, out.contact_geom = d.contact.dist, d.contact.geom
    out.contact_worldid, out.contact_efc_address = d.contact.worldid, d.contact.efc_address
    out.contact_frame, out.contact_dim = d.contact.frame, d.contact.dim
    out.efc_force, out.bed_load, out.hook_load = d.efc.force, bed_load, hook_load
    return out


@wp.struct
class VerdictRules:
    """``verdicts.VerdictRules`` on the device (float32): its fields, the early success rule's
    tolerances as one vector (drift m, rotation rad, speed m/s, spin rad/s), its window's
    length kept above zero, and the mujoco_warp overflow bits that make a world untrusted."""

    slack_m: float
    fall_m: float
    tilt_rad: float
    max_speed_m_s: float
    pickup_share: float
    pickup_steps: int
    never_m: float
    steady_steps: int
    steady_window_s: float
    steady_tol: wp.vec4
    max_penetration_m: float
    overflow_mask: int


def verdict_rules(rules: verdicts.VerdictRules, overflow_mask: int) -> VerdictRules:
    """The device twin of ``rules``, with the overflow bits that count (``overflow_mask``)."""
    out = VerdictRules()
    for name in ("slack_m", "fall_m", "tilt_rad", "max_speed_m_s", "pickup_share",
                 "pickup_steps", "never_m", "steady_steps", "max_penetration_m"):
        setattr(out, name, getattr(rules, name))
    out.steady_window_s = max(rules.steady_window_s, 1e-9)
    out.steady_tol = wp.vec4(*rules.steady_tolerances)
    out.overflow_mask = overflow_mask
    return out


@wp.struct
class Run:
    """A pool's run: its steps (a world still undecided after them is ENDED), their end (s) and
    the least rise that counts as lifted by then (m); ``retire``: a decided grasp is over (its
    world takes the next one); ``flush``: every decided grasp is collected now (the pool
    stops)."""

    nstep: int
    end_s: float
    min_rise_m: float
    retire: int
    flush: int


@wp.struct
class Pool:
    """The queue of grasps over the pool's worlds: the grasp each world runs (-1: idle),
    whether kernel ``reset`` starts it, the queue's progress [grasps handed out (may count past
    ``ngrasp``), grasps collected] and the verdict counts."""

    slot: wp.array(dtype=int)
    reset: wp.array(dtype=int)
    progress: wp.array(dtype=int)
    counts: wp.array(dtype=int)
    ngrasp: int


@wp.struct
class Start:
    """The state every grasp starts from (the settled world, or the model's initial state):
    mujoco_warp's of one world and its per-world state (``state.start_values``)."""

    time: float
    qpos: wp.array(dtype=float)
    qvel: wp.array(dtype=float)
    qacc_warmstart: wp.array(dtype=float)
    cvel: wp.array(dtype=wp.spatial_vector)
    state: World


@wp.struct
class Queue:
    """Each grasp's four hook bases (mocap poses) and its part's weight at rest (N: the
    pick-up's reference, ``variations.rest_loads``), per grasp."""

    pos: wp.array2d(dtype=wp.vec3)
    quat: wp.array2d(dtype=wp.quat)
    rest_load: wp.array(dtype=float)


@wp.struct
class Observed:
    """A world's part after a step, as the rules see it: the step count and time, its position,
    orientation (w, x, y, z), linear and angular velocity, its height relative to the wires,
    and (after settling) its drop below the wires since the pick-up and rise above them, its
    rotation from the settled orientation, whether it is picked up and clear of the bed."""

    count: int
    t: float
    x: wp.vec3
    q: wp.vec4
    v: wp.vec3
    w: wp.vec3
    rel: float
    slip: float
    up: float
    ang: float
    picked: bool
    clear: bool


# ---- the part, rotations ----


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
def _observe(part: Part, motion: LiftMotion, d_in: Data, world_in: World, worldid: int,
             count: int) -> Observed:
    """A world's part after the step: its state and its height relative to the wires."""
    a, b = part.qposadr, part.dofadr
    s = Observed()
    s.count = count
    s.t = d_in.time[worldid]
    s.x = wp.vec3(d_in.qpos[worldid, a], d_in.qpos[worldid, a + 1], d_in.qpos[worldid, a + 2])
    s.q = wp.vec4(d_in.qpos[worldid, a + 3], d_in.qpos[worldid, a + 4],
                  d_in.qpos[worldid, a + 5], d_in.qpos[worldid, a + 6])
    s.v = wp.vec3(d_in.qvel[worldid, b], d_in.qvel[worldid, b + 1], d_in.qvel[worldid, b + 2])
    s.w = wp.vec3(d_in.qvel[worldid, b + 3], d_in.qvel[worldid, b + 4],
                  d_in.qvel[worldid, b + 5])
    s.rel = s.x[2] - (world_in.floats[Row.wire_z0, worldid] + rise(motion, s.t))
    return s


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
    return (world_in.ints[Row.code, worldid] == UNDECIDED
            and world_in.ints[Row.finish, worldid] == Finish.RUNNING)


# ---- the rules ----


@wp.func
def _trusted(s: Observed, max_speed_m_s: float) -> bool:
    """The state is finite and the part no faster than ``max_speed_m_s`` (else: unstable)."""
    for i in range(3):
        if not wp.isfinite(s.x[i]) or not wp.isfinite(s.v[i]) or not wp.isfinite(s.w[i]):
            return False
    for i in range(4):
        if not wp.isfinite(s.q[i]):
            return False
    return wp.length(s.v) <= max_speed_m_s


@wp.func
def _sunk(world_in: World, worldid: int, rules: VerdictRules) -> bool:
    """The part deeper into a wire than a trusted lift may go, NaN included (else: unstable at
    once); this step's contacts are counted (kernel ``max_penetration`` runs first)."""
    return not (world_in.floats[Row.pen_wire, worldid] <= rules.max_penetration_m)


@wp.func
def _reference(worldid: int, s: Observed, world_out: World):
    """While settling: the state at its end is the reference the rules judge against."""
    world_out.floats[Row.ref_rel, worldid] = s.rel
    world_out.floats[Row.ref_z, worldid] = s.x[2]
    world_out.vec4s[Row.ref_quat, worldid] = s.q


@wp.func
def _pickup(worldid: int, s: Observed, load: wp.vec2, part: Part, rules: VerdictRules,
            world_in: World, d_out: Data, world_out: World):
    """The pick-up rule (``verdicts.carried``): a world not yet picked up is at the step the
    hooks have carried at least ``pickup_share`` of its part's weight (``rest_load``) and the
    bed no more than the rest (``load``: the bed's, the hooks') for ``pickup_steps`` steps in a
    row (in powder, the part is released from the next step on). Returns (its pick-up time, -1:
    none; its pickup_height)."""
    t_pickup = world_in.floats[Row.t_pickup, worldid]
    height = world_in.floats[Row.pickup_height, worldid]
    if t_pickup < 0.0:
        run = 0
        rest = world_in.floats[Row.rest_load, worldid]
        if load[1] >= rules.pickup_share * rest and load[0] <= (
                1.0 - rules.pickup_share) * rest:
            run = world_in.ints[Row.pickup_run, worldid] + 1
        world_out.ints[Row.pickup_run, worldid] = run
        if run >= rules.pickup_steps:
            t_pickup = s.t
            height = world_in.floats[Row.ref_rel, worldid] - s.rel
            world_out.floats[Row.t_pickup, worldid] = t_pickup
            world_out.floats[Row.pickup_height, worldid] = height
            if part.powder_eq >= 0:  # the tips carry it: out of the powder
                d_out.eq_active[worldid, part.powder_eq] = False
    return t_pickup, height


@wp.func
def _measure(worldid: int, s: Observed, t_pickup: float, height: float, rules: VerdictRules,
             world_in: World, world_out: World) -> Observed:
    """The step's drop, rise and rotation, and the metrics they grow (up to the decision).
    Returns ``s`` with them."""
    s.picked = t_pickup >= 0.0
    base = world_in.floats[Row.ref_rel, worldid] - height  # rel at the pick-up (or settled)
    s.slip = wp.where(s.picked, wp.max(base - s.rel, 0.0), 0.0)
    s.up = s.rel - base
    ref_quat = world_in.vec4s[Row.ref_quat, worldid]
    s.ang = _angle(s.q, ref_quat)
    world_out.floats[Row.max_slip, worldid] = wp.max(world_in.floats[Row.max_slip, worldid],
                                                     s.slip)
    world_out.floats[Row.max_tilt, worldid] = wp.max(world_in.floats[Row.max_tilt, worldid],
                                                     s.ang)
    ly = _lean_yaw(s.q, ref_quat)
    m_ly = world_in.vec2s[Row.max_lean_yaw, worldid]
    world_out.vec2s[Row.max_lean_yaw, worldid] = wp.vec2(wp.max(m_ly[0], ly[0]),
                                                        wp.max(m_ly[1], ly[1]))
    if s.picked:
        world_out.floats[Row.max_spin, worldid] = wp.max(world_in.floats[Row.max_spin, worldid],
                                                         wp.length(s.w))
    rise_m = s.x[2] - world_in.floats[Row.ref_z, worldid]
    world_out.floats[Row.rise, worldid] = rise_m
    s.clear = s.picked and rise_m >= rules.fall_m + rules.slack_m
    return s


@wp.func
def _failure(s: Observed, motion: LiftMotion, rules: VerdictRules) -> int:
    """The failure code of a judged step: thrown above the wires (not physical: unstable),
    dropped below them since the pick-up or never picked up (the hooks rose past ``never_m``),
    or turned too far; UNDECIDED if none."""
    if s.up > rules.fall_m:
        return Verdict.UNSTABLE
    if s.slip > rules.fall_m or (not s.picked and rise(motion, s.t) > rules.never_m):
        return Verdict.FALL
    if s.ang > rules.tilt_rad:
        return Verdict.TILT
    return UNDECIDED


@wp.func
def _fail(worldid: int, code: int, t: float, speeds: wp.vec2, world_out: World):
    """A world fails with ``code`` at time t, at ``speeds`` (angular, downwards relative to
    the hooks: verdicts.failure_speeds)."""
    world_out.ints[Row.code, worldid] = code
    world_out.floats[Row.t_fail, worldid] = t
    world_out.vec2s[Row.fail_speed, worldid] = speeds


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
def _proven(s: Observed, m: wp.vec4, motion: LiftMotion, rules: VerdictRules) -> bool:
    """A complete window's drift, extrapolated at its rate over the rest of the lift, reaches
    no failure threshold."""
    rem_s = motion.t_end_s - s.t
    window_s = rules.steady_window_s
    rate = m[0] / window_s
    return (s.slip + rate * rem_s < rules.fall_m and s.up + rate * rem_s < rules.fall_m
            and s.ang + m[1] / window_s * rem_s < rules.tilt_rad)


@wp.func
def _proven_outcome(count: int, motion: LiftMotion, steady_steps: int) -> int:
    """What a window proven steady at step count ``count`` does: decide, unless the hooks'
    stop lies ahead of it (or within it); then jump, if the jump lands ahead; else start
    again."""
    if motion.stop_step == 0 or count - steady_steps >= motion.stop_step:
        return Window.DECIDE
    if count < motion.jump_step:
        return Window.JUMP
    return Window.OPEN


@wp.func
def _outcome(n: int, m: wp.vec4, s: Observed, motion: LiftMotion, rules: VerdictRules) -> int:
    """What the rule does with a world's window after this step: ``n`` its steps (-1: none
    open), ``m`` its maxima with this step. A window out of tolerance, or complete and not
    deciding, starts again here where one may open (the part picked up and clear of the bed,
    and a window may start), as a closed one does."""
    what = Window.OPEN
    if n >= 0 and _within(m, rules.steady_tol):
        what = Window.KEEP
        if n >= rules.steady_steps:
            what = Window.OPEN
            if _proven(s, m, motion, rules):
                what = _proven_outcome(s.count, motion, rules.steady_steps)
    if what == Window.OPEN and not (s.clear and may_open(motion, s.count, rules.steady_steps)):
        what = Window.CLOSE
    return what


@wp.func
def _next_window(what: int, n: int, m: wp.vec4, win_pos: wp.vec3, win_quat: wp.vec4,
                 prel: wp.vec3, q: wp.vec4, vrel: float, spin: float):
    """A world's window after the rule's ``what``: (steps, sample position, sample
    orientation, maxima)."""
    if what == Window.OPEN:
        return 0, prel, q, wp.vec4(0.0, 0.0, vrel, spin)
    if what == Window.CLOSE or what == Window.JUMP:
        return -1, wp.vec3(0.0), wp.vec4(0.0), wp.vec4(0.0)
    return n, win_pos, win_quat, m


@wp.func
def _window(worldid: int, s: Observed, motion: LiftMotion, rules: VerdictRules,
            world_in: World, world_out: World) -> int:
    """The early success rule's window of a world left undecided by the failure rules after
    settling (verdicts.StepwiseTracker._window): the window takes the step, and decides the
    world steady (its finish STEADY), opens, closes or asks for a jump. Returns what it did
    (a :class:`Window` action).

    The window state is ``win_*``; ``rules.steady_tol``: the rule's tolerances (height change
    m, rotation rad, speed relative to the hooks m/s, angular speed rad/s).
    """
    prel = wp.vec3(s.x[0], s.x[1], s.rel)  # position relative to the hooks
    vrel = wp.length(s.v - wp.vec3(0.0, 0.0, speed(motion, s.t)))
    spin = wp.length(s.w)
    n = world_in.ints[Row.win_n, worldid]
    m = world_in.vec4s[Row.win_max, worldid]
    win_pos = world_in.vec3s[Row.win_pos, worldid]
    win_quat = world_in.vec4s[Row.win_quat, worldid]
    if n >= 0:  # an open window takes the step
        n += 1
        m = _widen(m, prel, s.q, vrel, spin, win_pos, win_quat)
    what = _outcome(n, m, s, motion, rules)
    n, win_pos, win_quat, m = _next_window(what, n, m, win_pos, win_quat, prel, s.q, vrel, spin)
    world_out.ints[Row.win_n, worldid] = n
    world_out.vec3s[Row.win_pos, worldid] = win_pos
    world_out.vec4s[Row.win_quat, worldid] = win_quat
    world_out.vec4s[Row.win_max, worldid] = m
    if what == Window.DECIDE:
        world_out.ints[Row.finish, worldid] = Finish.STEADY
        world_out.floats[Row.t_decided, worldid] = s.t
    return what


@wp.func
def _jump(worldid: int, s: Observed, part: Part, motion: LiftMotion, d_out: Data,
          world_out: World):
    """Jump a world over its steady rise to ``motion.jump_step`` (``drive.LiftMotion.jump``):
    its time advances and its part rises with the wires, ahead of the next step."""
    z, t1 = jump(motion, s.x[2], s.t, motion.jump_step - s.count)
    d_out.qpos[worldid, part.qposadr + 2] = z
    d_out.time[worldid] = t1
    world_out.ints[Row.step, worldid] = motion.jump_step


@wp.func
def _judge(worldid: int, s: Observed, load: wp.vec2, part: Part, motion: LiftMotion,
           rules: VerdictRules, world_in: World, d_out: Data, world_out: World) -> int:
    """One step after settling of a world still undecided: the pick-up, the metrics and the
    failure rules, then the early success rule's window (and its jump). Returns the window's
    action, or ``Window.FAILED``."""
    t_pickup, height = _pickup(worldid, s, load, part, rules, world_in, d_out, world_out)
    s = _measure(worldid, s, t_pickup, height, rules, world_in, world_out)
    code = _failure(s, motion, rules)
    if code != UNDECIDED:
        hook_v = speed(motion, s.t)
        _fail(worldid, code, s.t, wp.vec2(wp.length(s.w), wp.max(hook_v - s.v[2], 0.0)),
              world_out)
        return Window.FAILED
    what = Window.KEEP
    if rules.steady_steps > 0:
        what = _window(worldid, s, motion, rules, world_in, world_out)
        if what == Window.JUMP:
            _jump(worldid, s, part, motion, d_out, world_out)
    return what


# ---- kernels ----


@wp.kernel
def park_failed(
    # Model:
    part: Part,
    # World state in:
    world_in: World,
    # Data out:
    d_out: Data,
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
    if part.powder_eq >= 0:
        d_out.eq_active[worldid, part.powder_eq] = False
    d_out.qpos[worldid, part.qposadr + 2] = PARK_Z_M
    for i in range(6):
        d_out.qvel[worldid, part.dofadr + i] = 0.0


@wp.kernel
def max_penetration(
    # Model:
    part: Part,
    # Data in:
    d_in: Data,
    # World state in:
    world_in: World,
    # World state out:
    world_out: World,
):
    """Deepest penetration per world until its verdict is decided, part-on-bed and
    part-on-wire, m. Launched after ``mjw.step`` and before ``judge_step``, so the contacts of
    the step a world fails in still count."""
    conid = wp.tid()
    if conid >= d_in.nacon[0]:  # nacon counts past the buffer on overflow
        return
    worldid = d_in.contact_worldid[conid]
    if not _undecided(world_in, worldid):
        return
    depth = -d_in.contact_dist[conid]
    g = d_in.contact_geom[conid]
    if g[0] == part.bed_geom or g[1] == part.bed_geom:
        wp.atomic_max(world_out.floats, Row.pen_bed, worldid, depth)
    else:
        wp.atomic_max(world_out.floats, Row.pen_wire, worldid, depth)


@wp.kernel
def part_loads(
    # Model:
    part: Part,
    # Data in:
    d_in: Data,
    # World state in:
    world_in: World,
    # Data out (its bed_load and hook_load: summed per world, read and cleared by judge_step):
    d_out: Data,
):
    """The vertical forces on the part per undecided world, N: of its contacts with the bed
    (``bed_load``) and with the hooks (``hook_load``, every other contact of the part): each
    contact's force in its frame (elliptic cone: its constraint rows in order, normal first; a
    contact in the gap, not yet touching, has none) turned into the world frame, on the part
    (MuJoCo applies it to the contact's second geom, against its first), as MuJoCo C's
    netforce contact sensors ``scene.BED_LOAD_SENSOR`` and ``scene.PART_LOAD_SENSOR`` give it.
    Launched after ``mjw.step``: the forces of the step just taken."""
    conid = wp.tid()
    if conid >= d_in.nacon[0]:  # nacon counts past the buffer on overflow
        return
    worldid = d_in.contact_worldid[conid]
    if not _undecided(world_in, worldid):
        return
    frame = d_in.contact_frame[conid]
    fz = float(0.0)  # noqa: UP018 (a Warp variable the loop adds to, not a constant)
    for j in range(wp.min(d_in.contact_dim[conid], 3)):  # normal, then the two tangents
        adr = d_in.contact_efc_address[conid, j]
        if adr < 0 or adr >= d_in.efc_force.shape[1]:
            return
        fz += d_in.efc_force[worldid, adr] * frame[j, 2]
    g = d_in.contact_geom[conid]
    if part.geom_bodyid[g[0]] == part.body:  # the part is the first geom: the force on it is
        fz = -fz  # opposite
    if g[0] == part.bed_geom or g[1] == part.bed_geom:
        wp.atomic_add(d_out.bed_load, worldid, fz)
    else:
        wp.atomic_add(d_out.hook_load, worldid, fz)


@wp.kernel
def judge_step(
    # Model and params:
    part: Part,
    motion: LiftMotion,
    rules: VerdictRules,
    run: Run,
    # Data in, world state in:
    d_in: Data,
    world_in: World,
    # Data out (a world jumping over its steady rise: its time and its part's height; the
    # powder released at the pick-up; the loads cleared for the next step), world state out:
    d_out: Data,
    world_out: World,
):
    """One step of a world's verdict from its state after the step (verdicts.StepwiseTracker):
    its step count; for an undecided world the pick-up (in powder, the part released from the
    next step on), the failure rules and the metrics, then the early success rule's window
    (:func:`_window`); a world undecided after the run's ``nstep`` steps is ENDED.

    A world whose verdict is decided (a failure, or its finish STEADY: an early success, or
    ENDED: its steps done) is frozen: its metrics and its overflow bits are those up to the
    decision, whatever it does afterwards (parked or not); only its step count goes on. A window
    proven steady while the hooks' stop lies ahead makes the world jump over its steady rise to
    ``motion.jump_step``: its time and its part's height advance in place, ahead of the next
    step.
    """
    worldid = wp.tid()
    load = wp.vec2(d_in.bed_load[worldid], d_in.hook_load[worldid])
    d_out.bed_load[worldid] = 0.0
    d_out.hook_load[worldid] = 0.0
    count = world_in.ints[Row.step, worldid] + 1
    world_out.ints[Row.step, worldid] = count
    if not _undecided(world_in, worldid):
        return
    world_out.ints[Row.overflow, worldid] = (world_in.ints[Row.overflow, worldid]
                                             | d_in.overflow[worldid])
    s = _observe(part, motion, d_in, world_in, worldid, count)
    if _sunk(world_in, worldid, rules) or not _trusted(s, rules.max_speed_m_s):
        _fail(worldid, Verdict.UNSTABLE, s.t, wp.vec2(0.0), world_out)
        return
    what = Window.KEEP
    if s.t <= motion.settle_s:
        _reference(worldid, s, world_out)
    else:
        what = _judge(worldid, s, load, part, motion, rules, world_in, d_out, world_out)
    if count >= run.nstep and what != Window.DECIDE and what != Window.FAILED:
        world_out.ints[Row.finish, worldid] = Finish.ENDED


@wp.func
def _untrusted(world_in: World, worldid: int, rules: VerdictRules) -> bool:
    """``verdicts.VerdictRules.untrusted``: an overflow bit that counts, or the part deeper
    into a wire than the limit (NaN included)."""
    return (world_in.ints[Row.overflow, worldid] & rules.overflow_mask) != 0 or _sunk(
        world_in, worldid, rules)


@wp.func
def _final(c: int, steady: bool, untrusted: bool, t_fail: float, t_decided: float,
           rise_m: float, run: Run):
    """A world's final verdict, failure time and decision time (verdicts.final_verdicts and
    verdicts.decision_times): untrusted -> unstable; never failed, not proven steady and not
    risen with the hooks -> fall at the run's end; else undecided -> success."""
    code = c
    t_f = t_fail
    t_stop = run.end_s
    if steady:
        t_stop = t_decided
    if untrusted:
        if code == UNDECIDED:
            t_f = t_stop
        code = Verdict.UNSTABLE
    elif code == UNDECIDED and not steady and not (rise_m >= run.min_rise_m):
        code = Verdict.FALL
        t_f = run.end_s
    if code == UNDECIDED:
        code = Verdict.SUCCESS
    if code != Verdict.SUCCESS:
        t_stop = t_f
    return code, t_f, t_stop


@wp.func
def _next_grasp(worldid: int, ngrasp: int, pool_out: Pool):
    """Hand a world the next grasp of the queue of ``ngrasp`` (kernel ``reset`` starts it), or
    none."""
    k = wp.atomic_add(pool_out.progress, 0, 1)
    if k < ngrasp:
        pool_out.slot[worldid] = k
        pool_out.reset[worldid] = 1
    else:
        pool_out.slot[worldid] = -1
    wp.atomic_add(pool_out.progress, 1, 1)


@wp.kernel
def collect(
    # Params:
    run: Run,
    rules: VerdictRules,
    # Pool in, world state in:
    pool_in: Pool,
    world_in: World,
    # Pool out (the next grasps, the counts, the queue's progress); results out (per grasp:
    # its world's state, the final verdict; whether it is untrusted):
    pool_out: Pool,
    res_out: World,
    res_untrusted_out: wp.array(dtype=int),
):
    """Collect every world whose grasp is over: its state goes to the grasp's results
    (``res_out``), with its final verdict, failure and decision times (``_final``); the
    verdict's count grows, and the world takes the next grasp of the queue or goes idle.

    A grasp is over when its world is decided (failed, or proven steady) and ``run.retire``
    (or ``run.flush``: the pool stops), or when its ``run.nstep`` steps are done. The queue's
    progress is the host's one read per graph of steps.
    """
    worldid = wp.tid()
    g = pool_in.slot[worldid]
    if g < 0:
        return
    done = world_in.ints[Row.step, worldid] >= run.nstep
    if not (done or (not _undecided(world_in, worldid) and (run.retire != 0 or run.flush != 0))):
        return
    _copy(world_in, worldid, res_out, g)
    untrusted = _untrusted(world_in, worldid, rules)
    c, t_fail, t_dec = _final(world_in.ints[Row.code, worldid],
                              world_in.ints[Row.finish, worldid] == Finish.STEADY, untrusted,
                              world_in.floats[Row.t_fail, worldid],
                              world_in.floats[Row.t_decided, worldid],
                              world_in.floats[Row.rise, worldid], run)
    res_out.ints[Row.code, g] = c
    res_out.floats[Row.t_fail, g] = t_fail
    res_out.floats[Row.t_decided, g] = t_dec
    res_untrusted_out[g] = int(untrusted)
    wp.atomic_add(pool_out.counts, c, 1)
    _next_grasp(worldid, pool_in.ngrasp, pool_out)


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
    part: Part,
    # Start in (the same for every grasp), queue in (per grasp), pool in:
    start_in: Start,
    queue_in: Queue,
    pool_in: Pool,
    # Pool out, Data out, world state out:
    pool_out: Pool,
    d_out: Data,
    world_out: World,
):
    """Start the grasp the pool gives every world marked by ``collect`` (``pool_in.reset``):
    the part at the start state (positions, velocities, solver warm start, the bodies'
    com-based velocities, time), held by the powder if the scene has it, the grasp's hook poses,
    mean wire height and part's weight, its state at its start rows (step count and verdict
    references: those of the settled world, or of the model's initial state; the rest at their
    reset values), mujoco_warp's sticky overflow bits cleared."""
    worldid = wp.tid()
    if pool_in.reset[worldid] == 0:
        return
    pool_out.reset[worldid] = 0
    g = pool_in.slot[worldid]
    for i in range(start_in.qpos.shape[0]):
        d_out.qpos[worldid, i] = start_in.qpos[i]
    for i in range(start_in.qvel.shape[0]):
        d_out.qvel[worldid, i] = start_in.qvel[i]
        d_out.qacc_warmstart[worldid, i] = start_in.qacc_warmstart[i]
    for b in range(start_in.cvel.shape[0]):  # read by mujoco_warp's weld rows before the step
        d_out.cvel[worldid, b] = start_in.cvel[b]
    d_out.time[worldid] = start_in.time
    for h in range(4):
        d_out.mocap_pos[worldid, h] = queue_in.pos[g, h]
        d_out.mocap_quat[worldid, h] = queue_in.quat[g, h]
    d_out.overflow[worldid] = 0
    if part.powder_eq >= 0:
        d_out.eq_active[worldid, part.powder_eq] = True
    _copy(start_in.state, 0, world_out, worldid)
    world_out.floats[Row.wire_z0, worldid] = 0.25 * (queue_in.pos[g, 0][2] + queue_in.pos[g, 1][2]
                                                    + queue_in.pos[g, 2][2] + queue_in.pos[g, 3][2])
    world_out.floats[Row.rest_load, worldid] = queue_in.rest_load[g]
