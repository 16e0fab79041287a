"""The ``mujoco`` backend: MuJoCo C on the same MjModel through ``mujoco.rollout``, all cores.

The reference in tests and the baseline in benchmarks. The hooks' bases are mocap bodies whose
poses come in as (constant) controls; their slide joints' position and velocity are written
into each rollout's start state (``drive.py``) and coast through it on their large armature, so
a rollout never spans a change of the hooks' speed (``_groups``). Verdicts come from the NumPy
twin of the Warp kernels (``tracker.VerdictTracker``), penetration and the bed's load from
contact sensors. The powder's weld (``scene.py``) is a control too (``eq_active``): a world
picked up within a rollout is rolled out again from the rollout's start with the weld switched
off from the step after its pick-up, the same steps up to it (MuJoCo C repeats a rollout bit for
bit), so that its release comes at the step the rule says, as on the Warp backends. Rolled
out in time chunks so memory stays bounded for long lifts, and so that decided worlds (failed,
or proven steady by the early success rule) drop out of the rollout. ``settle_mujoco`` settles
one world, whose state every world can start from. Imports mujoco where it runs, so that the
commands that simulate nothing never load it.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import time

import numpy as np

from wiregrasp_batch.physics.drive import drive_state, hook_force
from wiregrasp_batch.physics.scene import BED_LOAD_SENSOR, PART_LOAD_SENSOR, PEN_SENSORS
from wiregrasp_batch.physics.tracker import VerdictTracker
from wiregrasp_batch.physics.types import BatchResult, Lift, live_state, result_arrays
from wiregrasp_batch.physics.variations import host_models, rest_loads, tip_z
from wiregrasp_batch.physics.verdicts import count_verdicts, decision_times, final_verdicts
from wiregrasp_batch.planning.hooks import mocap_pose

# Steps of one rollout at most: a decided world steps on to the end of its rollout, wasted, so
# short ones (50 ms) suit the early success rule; long ones would save little call overhead.
_TIME_CHUNK = 100
# Distinct rollout phases (step counts modulo _TIME_CHUNK) rolled out apart; more roll together.
_MAX_PHASES = 4


def run_mujoco(lift: Lift, hook_xy, hook_yaw, nstep: int, nthread: int | None = None,
               retire: bool = True, start=None, on_chunk=None, on_steps=None,
               variation=None) -> BatchResult:
    """Roll out every world in MuJoCo C and judge it.

    Parameters as :class:`~wiregrasp_batch.physics.warp_batch.WarpBatch`; ``nthread`` defaults
    to all cores. With ``retire``, a world whose verdict is decided (failed, or proven a success
    by the early success rule) is no longer rolled out from the next time chunk on (the Warp
    backends park its part instead, every step): the verdicts are frozen at the decision either
    way. Penetration is read from the scene's contact sensors (``scene.PEN_SENSORS``); a world
    whose part went deeper into a wire than the wire is thick is untrusted, hence unstable, as
    on the Warp backends.

    ``start``: a ``types.LiveState`` of these worlds (same order), each at its own step: the
    settled state of :func:`settle_mujoco` (settling once for every world), or the undecided
    worlds of another backend handed over mid-lift; the rollout continues from each world's
    step, physical and verdict state. ``on_chunk`` (diagnostics): called with the arguments
    of every ``VerdictTracker.update`` (times, pos, quat, vel, pen, worlds), before it.
    ``on_steps(steps done, worlds decided)``, if given, is called after each round of
    rollouts. ``variation``: each world's ``variations.WorldVariation`` (trials): the rollout
    gets one model per world, copies of the scene's shared by the worlds of equal variation,
    and each world's own tip start heights.
    """
    from mujoco import rollout

    t0 = time.perf_counter()
    c = _context(dataclasses.replace(lift, mjm=no_autoreset(lift.mjm)), hook_xy, hook_yaw,
                 nthread, start, variation)
    c.on_chunk = on_chunk
    timings = {"allocate": time.perf_counter() - t0}
    t0 = time.perf_counter()
    tracker, step = c.tracker, c.step
    with rollout.Rollout(nthread=len(c.datas)) as r:
        while True:
            # Retired worlds (verdict decided: frozen) are simply not rolled out any more.
            run = np.flatnonzero((step < nstep) & (~tracker.decided() if retire else True))
            if len(run) == 0:
                break
            for rows, n in _groups(step[run], nstep):
                _roll(r, c, run[rows], n)
            if on_steps is not None:
                on_steps(int(min(step.max(), nstep)), int(np.count_nonzero(tracker.decided())))
    timings["step"] = time.perf_counter() - t0
    return _result(c, nstep, timings)


def no_autoreset(mjm):
    """A copy of the model with MuJoCo's auto-reset off.

    MuJoCo C resets a world whose accelerations blow up and carries on from the start, which
    would hide the instability from the verdicts. With the reset off, NaN or runaway values
    stay in the state and the tracker marks the world unstable. On a copy: the caller's model
    is left as it is (and may be in use by another thread).
    """
    import mujoco

    mjm = copy.copy(mjm)
    mjm.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    return mjm


def settle_mujoco(lift: Lift, hook_xy, hook_yaw, nsettle: int):
    """Settle one world (hooks ``hook_xy`` (4, 2), ``hook_yaw`` (4,)) for ``nsettle`` steps,
    one ``mj_step`` at a time, so that its solver warm start is MuJoCo's own (what a rollout
    carries from step to step).

    Returns (LiveState of the one world at step ``nsettle``, its verdict code:
    ``UNDECIDED``, or ``UNSTABLE`` if it blew up while settling, with its failure time).
    """
    import mujoco

    mjm, info = no_autoreset(lift.mjm), lift.info
    dt = float(mjm.opt.timestep)
    pos0, quat = mocap_pose(np.asarray(hook_xy)[None], np.asarray(hook_yaw)[None], info.tip_z_m)
    d = mujoco.MjData(mjm)
    d.mocap_pos[:], d.mocap_quat[:] = pos0[0], quat[0]
    qa, da = info.part_qposadr, info.part_dofadr
    sens = contact_sensors(mjm)
    qpos = np.empty((1, nsettle, 7))
    qvel = np.empty((1, nsettle, 6))
    pen = np.empty((1, nsettle, 2))
    load = np.empty((1, nsettle, 2))
    for s in range(nsettle):  # the hooks hold still while settling
        drive_state(d.qpos[None], d.qvel[None], d.qfrc_applied[None], [s], lift.motion, info)
        mujoco.mj_step(mjm, d)
        qpos[0, s], qvel[0, s] = d.qpos[qa:qa + 7], d.qvel[da:da + 6]
        pen[0, s], load[0, s] = contact_readings(d.sensordata, sens)
    tracker = VerdictTracker(1, lift.motion, lift.rules, pos0[:, :, 2].mean(axis=1),
                             info.rest_load_n)
    if nsettle:
        tracker.update((1 + np.arange(nsettle)) * dt, qpos[..., :3], qpos[..., 3:], qvel, pen,
                       load)
    live = live_state(np.zeros(1, np.int64), np.full(1, d.time), d.qpos[None].copy(),
                      d.qvel[None].copy(), d.qacc_warmstart[None].copy(), d.cvel[None].copy(),
                      tracker.values())
    return live, int(tracker.code[0]), float(tracker.t_fail[0])


def _initial_states(mjm, pos0, quat, dt, start):
    """Each world's FULLPHYSICS state to roll out from: the model's initial state with its
    hooks, or ``start``'s positions and velocities at its step."""
    import mujoco

    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d0 = mujoco.MjData(mjm)
    nw = len(pos0)
    state = np.empty((nw, mujoco.mj_stateSize(mjm, full)))
    for w in range(nw):
        d0.mocap_pos[:] = pos0[w]  # the hooks' base poses come in as controls
        d0.mocap_quat[:] = quat[w]
        if start is not None:
            d0.time = int(start.step[w]) * dt
            d0.qpos[:], d0.qvel[:] = start.qpos[w], start.qvel[w]
        mujoco.mj_getState(mjm, d0, state[w], full)
    return state


def _groups(step, nstep: int):
    """The next rollouts for worlds at ``step`` (k,): (rows, steps) each. A world's rollouts end
    at multiples of ``_TIME_CHUNK`` of its own steps (and at its lift's end), wherever it
    started or jumped to, so that its warm start is carried across the same steps in every run
    (``_last_qacc`` rounds it); worlds at the same phase roll out together. With more than
    ``_MAX_PHASES`` phases (a hand-over's worlds, each at its own step) all roll out together,
    up to the first of their ends."""
    step = np.asarray(step)
    phase = step % _TIME_CHUNK
    ends = np.minimum(_TIME_CHUNK - phase, nstep - step)
    phases = np.unique(phase)
    if len(phases) > _MAX_PHASES:
        return [(np.arange(len(step)), int(ends.min()))]
    return [(rows, int(ends[rows].min())) for rows in (np.flatnonzero(phase == p)
                                                       for p in phases)]


@dataclasses.dataclass
class _Ctx:
    """What every rollout of :func:`run_mujoco` reads and updates: the lift (its model with
    MuJoCo's auto-reset off), the hooks' start poses (k, 4, 3) and quaternions (k, 4, 4), the
    tracker (with each world's step count), each world's FULLPHYSICS state and warm start, the
    rollout's MjData (one per thread), the per-world models (trials: the distinct ones and each
    world's, else None) and the diagnostics' callback."""

    lift: Lift
    pos0: np.ndarray
    quat: np.ndarray
    tracker: VerdictTracker
    state: np.ndarray
    warm: np.ndarray
    datas: list
    models: list | None = None
    which: np.ndarray | None = None
    on_chunk: object = None

    def __post_init__(self):
        info, mjm = self.lift.info, self.lift.mjm
        self.mjm, self.info, self.step = mjm, info, self.tracker.step
        # per world: the powder still holds its part (not yet picked up)
        self.held = info.powder & (self.tracker.t_pickup < 0)
        self.qa = 1 + info.part_qposadr
        self.da = 1 + mjm.nq + info.part_dofadr
        self.sens = contact_sensors(mjm)


def _context(lift: Lift, hook_xy, hook_yaw, nthread, start, variation) -> _Ctx:
    """The rollouts' context of worlds ``hook_xy``, ``hook_yaw`` from ``start`` (or the
    model's initial state), ``nthread`` MjData (default: one per core)."""
    import mujoco

    mjm, info = lift.mjm, lift.info
    nw = len(hook_xy)
    nthread = nthread or os.cpu_count() or 1
    pos0, quat = mocap_pose(hook_xy, hook_yaw, tip_z(info, variation))
    models, which = (None, None) if variation is None else host_models(mjm, info, variation)
    state = _initial_states(mjm, pos0, quat, lift.timestep_s, start)
    tracker = VerdictTracker(nw, lift.motion, lift.rules, pos0[:, :, 2].mean(axis=1),
                             rest_loads(info, variation, nw))
    # Each world's solver warm start, carried across chunks as MuJoCo carries it from step to
    # step (mujoco.rollout otherwise starts every chunk cold).
    warm = np.zeros((nw, mjm.nv))
    if start is not None:  # each world's step count and verdict state go on
        tracker.load(start)
        warm = np.array(start.qacc_warmstart)
    datas = [mujoco.MjData(mjm) for _ in range(nthread)]
    return _Ctx(lift, pos0, quat, tracker, state, warm, datas, models, which)


def _roll(r, c: _Ctx, run, n: int) -> None:
    """Roll worlds ``run`` out for ``n`` steps (their hooks' poses as mocap controls), judge
    them and carry their state, warm start and jumps over; a part the tips picked up within the
    rollout (still held by the powder at its start) is rolled out again, released from the
    step after the pick-up."""
    dt = float(c.mjm.opt.timestep)
    t_start = (c.step[run, None] + np.arange(n)[None, :]) * dt  # (k, n)
    before = c.warm[run]
    traj, sd = _rollout(r, c, run, n, t_start)
    snap = c.tracker.snapshot(run) if c.info.powder else None
    c.tracker.update(*_chunk(c, t_start, traj, sd), worlds=run)  # counts the worlds' n steps
    if c.info.powder:
        at = c.tracker.pickup_at[run]
        again = np.flatnonzero(c.held[run] & (at >= 0) & (at < n - 1))
        if len(again):
            rows = run[again]
            c.tracker.restore(rows, {k: v[again] for k, v in snap.items()})
            traj[again], sd[again] = _rollout(r, c, rows, n, t_start[again], at[again])
            c.tracker.update(*_chunk(c, t_start[again], traj[again], sd[again]), worlds=rows)
        c.held[run] &= c.tracker.t_pickup[run] < 0
    if c.on_chunk is not None:
        c.on_chunk(*_chunk(c, t_start, traj, sd), run)
    c.warm[run] = _last_qacc(traj, c.mjm, dt, before)
    c.state[run] = traj[:, -1]
    _apply_jumps(c, run, traj, before, n)


def _rollout(r, c: _Ctx, run, n: int, t_start, release=None):
    """One rollout of worlds ``run`` for ``n`` steps from their state; ``t_start`` (k, n) each
    step's start time. Controls: the hooks' drive force of every step (one row for the
    rollout where nothing changes, as between the ramps), the powder's weld (on while it holds
    the part; ``release`` (k,): off from the step after that chunk step on), the hooks' bases'
    poses. Returns (trajectories (k, n, nstate), sensordata (k, n, nsensor))."""
    import mujoco

    k, nv, motion = len(run), c.mjm.nv, c.lift.motion
    force = hook_force(motion.hook_state(t_start)[2], c.info)  # (k, n)
    held = np.broadcast_to(c.held[run, None], (k, n)).astype(np.float64)
    if release is not None:
        held = held * (np.arange(n)[None, :] <= np.asarray(release)[:, None])
    if np.all(force == force[:, :1]) and np.all(held == held[:, :1]):
        force, held = force[:, :1], held[:, :1]
    m = force.shape[1]
    qfrc = np.zeros((k, m, nv))
    da = c.info.hook_dofadr
    qfrc[:, :, da:da + 4] = force[:, :, None]
    # the controls in mjtState's order: applied forces, equalities' activity, mocap poses
    parts = [qfrc]
    spec = mujoco.mjtState.mjSTATE_QFRC_APPLIED
    if c.mjm.neq:
        eq = np.broadcast_to(c.mjm.eq_active0.astype(np.float64), (k, m, c.mjm.neq)).copy()
        if c.info.powder:
            eq[:, :, c.info.powder_eq] = held
        parts.append(eq)
        spec |= mujoco.mjtState.mjSTATE_EQ_ACTIVE
    parts += [np.broadcast_to(c.pos0[run].reshape(k, 1, 12), (k, m, 12)),
              np.broadcast_to(c.quat[run].reshape(k, 1, 16), (k, m, 16))]
    spec |= mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT
    model = c.mjm if c.models is None else [c.models[i] for i in c.which[run]]
    state = c.state[run]  # a copy: the hooks' position and velocity at the rollout's start go in
    nq = c.mjm.nq
    drive_state(state[:, 1:1 + nq], state[:, 1 + nq:1 + nq + nv], None, c.step[run], motion,
                c.info)
    return r.rollout(model, c.datas, state, np.concatenate(parts, axis=2), control_spec=spec,
                     nstep=n, initial_warmstart=c.warm[run])


def _chunk(c: _Ctx, t_start, traj, sd):
    """A rollout's steps as ``VerdictTracker.update`` takes them: times after each step, the
    part's position, orientation and velocity, the deepest contacts and the bed's load."""
    qa, da = c.qa, c.da
    pen, load = contact_readings(sd, c.sens)
    return (t_start + float(c.mjm.opt.timestep), traj[:, :, qa:qa + 3],
            traj[:, :, qa + 3:qa + 7], traj[:, :, da:da + 6], pen, load)


def _result(c: _Ctx, nstep: int, timings: dict) -> BatchResult:
    """The rollouts' BatchResult: the trackers' state with the final verdicts of a lift of
    ``nstep`` steps."""
    tracker = c.tracker
    t_end = nstep * float(c.mjm.opt.timestep)
    untrusted = c.lift.rules.untrusted(tracker.pen_wire, tracker.overflow)
    values = tracker.values()
    values["code"], values["t_fail"] = final_verdicts(
        tracker.code, tracker.t_fail, tracker.rise, t_end, c.lift.motion, untrusted,
        tracker.steady, tracker.t_decided)
    values["t_decided"] = decision_times(values["code"], values["t_fail"], t_end,
                                         tracker.steady, tracker.t_decided)
    return BatchResult(**result_arrays(values, untrusted), counts=count_verdicts(values["code"]),
                       timings_s=timings)


def _apply_jumps(c: _Ctx, run, traj, before, n: int) -> None:
    """Worlds of ``run`` that jumped over their steady rise in the last chunk of ``n`` steps
    (``tracker.jump_at``): continue each from its state at the jumping step, its time advanced
    and its part raised with the wires (``drive.LiftMotion.jump``), its warm start that step's
    (``before``: the chunk's initial warm starts, rows of ``run``)."""
    tracker, step, mjm = c.tracker, c.step, c.mjm
    rows = np.flatnonzero(tracker.jump_at[run] >= 0)
    dt = float(mjm.opt.timestep)
    for k in rows:
        w, j = run[k], int(tracker.jump_at[run[k]])
        st = traj[k, j].copy()  # FULLPHYSICS: time, qpos, qvel, ...
        at = int(step[w]) - n + j + 1  # the world's step count after the jumping step
        st[c.qa + 2], _ = c.lift.motion.jump(st[c.qa + 2], at * dt, int(tracker.jump_by[w]))
        step[w] = at + int(tracker.jump_by[w])
        st[0] = step[w] * dt
        c.state[w] = st
        c.warm[w] = _last_qacc(traj[k:k + 1, :j + 1], mjm, dt, before[k:k + 1])[0]


def _last_qacc(traj, mjm, dt, prev):
    """qacc of each rollout's last step, the next step's warm start: with the Euler
    integrator and no damping qvel_next = qvel + dt qacc, so it is the last velocity change
    over dt (the rollout returns states, not accelerations). (k, nv); ``prev`` for a
    one-step chunk."""
    va = 1 + mjm.nq
    if traj.shape[1] < 2:
        return prev
    return (traj[:, -1, va:va + mjm.nv] - traj[:, -2, va:va + mjm.nv]) / dt


def contact_sensors(mjm):
    """sensordata addresses of the contact sensors: the penetration sensors
    (scene.PEN_SENSORS: bed, 4 hooks), then the vertical components of the bed's and of all
    contacts' net force."""
    try:
        pen = [mjm.sensor_adr[mjm.sensor(n).id] for n in PEN_SENSORS]
        return np.array(pen + [mjm.sensor_adr[mjm.sensor(n).id] + 2
                               for n in (BED_LOAD_SENSOR, PART_LOAD_SENSOR)])
    except KeyError as e:
        raise ValueError("the scene has no contact sensors (build it with "
                         "scene.build_scene)") from e


def contact_readings(sd, adr):
    """From sensordata (..., nsensor): the deepest contact per step, (..., 2) m (-dist of the
    bed sensor, and of the deepest hook), and the vertical loads on the part, (..., 2) N: the
    bed's and the hooks' (the netforce sensors give the force the part exerts: their
    negative)."""
    pen = np.stack([-sd[..., adr[0]], -sd[..., adr[1:5]].min(axis=-1)], axis=-1)
    bed, every = -sd[..., adr[5]], -sd[..., adr[6]]
    return pen, np.stack([bed, every - bed], axis=-1)
