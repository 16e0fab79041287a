"""The ``mujoco`` backend: MuJoCo C on the same MjModel through ``mujoco.rollout``, all cores.

The reference in tests and the baseline in benchmarks. Hook poses per step are given as mocap
controls; verdicts come from the NumPy twin of the Warp kernels (``verdicts.py``), penetration
from contact sensors. Rolled out in time chunks so memory stays bounded for long lifts, and so
that decided worlds drop out of the rollout.
"""

from __future__ import annotations

import copy
import os
import time

import numpy as np

from wiregrasp_batch.physics.scene import PEN_SENSORS
from wiregrasp_batch.physics.types import BatchResult
from wiregrasp_batch.physics.verdicts import (
    VerdictParams,
    VerdictTracker,
    count_verdicts,
    final_verdicts,
    wire_rise,
)
from wiregrasp_batch.planning.hooks import mocap_pose

_TIME_CHUNK = 500


def run_mujoco(mjm, info, hook_xy, hook_yaw, vp: VerdictParams, nstep: int,
               nthread: int | None = None, retire: bool = True, start=None,
               on_steps=None, variation=None) -> BatchResult:
    """Roll out every world in MuJoCo C and judge it.

    Parameters as :class:`~wiregrasp_batch.physics.warp_batch.WarpBatch`; ``nthread`` defaults
    to all cores. With ``retire``, a world whose verdict is decided is no longer rolled out from the
    next time chunk on (the Warp backends park its part instead, every step): the verdicts are
    frozen at the failure either way. Penetration is read from the scene's contact sensors
    (``scene.PEN_SENSORS``); a world whose part went deeper into a wire than the wire is thick
    is untrusted, hence unstable, as on the Warp backends.

    ``start``: a ``types.LiveState`` of these worlds (same order) handed over mid-lift by
    another backend: the rollout continues from its step, physical and verdict state.
    ``on_steps(steps done, worlds decided)``, if given, is called after each time chunk.
    ``variation``: each world's ``variations.WorldVariation`` (trials): the rollout gets one
    model per world, copies of ``mjm`` shared by the worlds of equal variation.
    """
    import mujoco

    # MuJoCo C resets a world whose accelerations blow up and carries on from the start, which
    # would hide the instability from the verdicts. With the reset off, NaN or runaway values
    # stay in the state and the tracker marks the world unstable. On a copy: the caller's model
    # is left as it is (and may be in use by another thread).
    mjm = copy.copy(mjm)
    mjm.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    return _run(mjm, info, hook_xy, hook_yaw, vp, nstep, nthread, retire, start, on_steps,
                variation)


def _run(mjm, info, hook_xy, hook_yaw, vp, nstep, nthread, retire, start, on_steps=None,
         variation=None):
    import mujoco
    from mujoco import rollout

    from wiregrasp_batch.physics.variations import host_models, tip_z

    t0 = time.perf_counter()
    nw = len(hook_xy)
    nthread = nthread or os.cpu_count() or 1
    dt = float(mjm.opt.timestep)
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    spec = mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT
    pos0, quat = mocap_pose(hook_xy, hook_yaw, tip_z(info, variation))
    models, which = (None, None) if variation is None else host_models(mjm, info, variation)
    d0 = mujoco.MjData(mjm)
    state = np.empty((nw, mujoco.mj_stateSize(mjm, full)))
    step0 = 0 if start is None else int(start.step)
    for w in range(nw):
        d0.mocap_pos[:] = pos0[w]  # the hooks' poses of each step come in as controls
        d0.mocap_quat[:] = quat[w]
        if start is not None:
            d0.time = step0 * dt
            d0.qpos[:], d0.qvel[:] = start.qpos[w], start.qvel[w]
        mujoco.mj_getState(mjm, d0, state[w], full)
    qa, da = 1 + info.part_qposadr, 1 + mjm.nq + info.part_dofadr
    sens = _pen_sensor_adr(mjm)
    tracker = VerdictTracker(nw, vp, pos0[:, :, 2].mean(axis=1))
    # Each world's solver warm start, carried across chunks as MuJoCo carries it from step to
    # step (mujoco.rollout otherwise starts every chunk cold).
    warm = np.zeros((nw, mjm.nv))
    untrusted0 = np.zeros(nw, bool)
    if start is not None:
        tracker.load(start)
        warm, untrusted0 = np.array(start.qacc_warmstart), np.asarray(start.untrusted, bool)
    datas = [mujoco.MjData(mjm) for _ in range(nthread)]
    timings = {"allocate": time.perf_counter() - t0}
    t0 = time.perf_counter()
    with rollout.Rollout(nthread=nthread) as r:
        for s0 in range(step0, nstep, _TIME_CHUNK):
            n = min(_TIME_CHUNK, nstep - s0)
            # Retired worlds (verdict decided: frozen) are simply not rolled out any more.
            run = np.flatnonzero(~tracker.decided()) if retire else np.arange(nw)
            if len(run) == 0:
                break
            t_start = (s0 + np.arange(n)) * dt
            z = pos0[run, None, :, 2] + wire_rise(t_start, vp)[None, :, None]
            mp = np.broadcast_to(pos0[run, None], (len(run), n, 4, 3)).copy()
            mp[..., 2] = z
            ctrl = np.concatenate(
                [mp.reshape(len(run), n, 12),
                 np.broadcast_to(quat[run].reshape(len(run), 1, 16), (len(run), n, 16))], axis=2)
            traj, sd = r.rollout(mjm if models is None else [models[i] for i in which[run]],
                                 datas, state[run], ctrl, control_spec=spec, nstep=n,
                                 initial_warmstart=warm[run])
            warm[run] = _last_qacc(traj, mjm, dt, warm[run])
            # Deepest contact per step: -dist of the bed sensor, and of the deepest hook.
            pen = np.stack([-sd[:, :, sens[0]], -sd[:, :, sens[1:]].min(axis=2)], axis=2)
            tracker.update((s0 + 1 + np.arange(n)) * dt, traj[:, :, qa:qa + 3],
                           traj[:, :, qa + 3:qa + 7], traj[:, :, da:da + 6], pen, worlds=run)
            state[run] = traj[:, -1]
            if on_steps is not None:
                on_steps(s0 + n, int(np.count_nonzero(tracker.decided())))
    timings["step"] = time.perf_counter() - t0
    t_end = nstep * dt
    # Penetration deeper than the wire is thick (NaN included), or an earlier backend's overflow
    untrusted = ~(tracker.pen_wire <= 2.0 * info.wire_radius_m) | untrusted0
    code, t_fail = final_verdicts(tracker.code, tracker.t_fail, tracker.rise, t_end, vp,
                                  untrusted)
    res = BatchResult(code=code, t_fail_s=t_fail, max_tilt_rad=tracker.max_tilt,
                      max_slip_m=tracker.max_slip, rise_m=tracker.rise,
                      pen_wire_m=tracker.pen_wire, pen_bed_m=tracker.pen_bed,
                      untrusted=untrusted,
                      counts=count_verdicts(code),
                      timings_s=timings)
    return res


def _last_qacc(traj, mjm, dt, prev):
    """qacc of each rollout's last step, the next step's warm start: with the Euler
    integrator and no damping qvel_next = qvel + dt qacc, so it is the last velocity change
    over dt (the rollout returns states, not accelerations). (k, nv); ``prev`` for a
    one-step chunk."""
    va = 1 + mjm.nq
    if traj.shape[1] < 2:
        return prev
    return (traj[:, -1, va:va + mjm.nv] - traj[:, -2, va:va + mjm.nv]) / dt


def _pen_sensor_adr(mjm):
    """sensordata addresses of the penetration sensors (scene.PEN_SENSORS: bed, 4 hooks)."""
    try:
        return np.array([mjm.sensor_adr[mjm.sensor(n).id] for n in PEN_SENSORS])
    except KeyError as e:
        raise ValueError("the scene has no penetration sensors (build it with "
                         "scene.build_scene)") from e
