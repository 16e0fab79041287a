"""The ``mujoco`` backend: MuJoCo C on the same MjModel through ``mujoco.rollout``, all cores.

The reference in tests and the baseline in benchmarks. Hook poses per step are given as mocap
controls; verdicts come from the NumPy twin of the Warp kernels (``verdicts.py``). Rolled out in
time chunks so memory stays bounded for long lifts.
"""

from __future__ import annotations

import os
import time

import numpy as np

from wiregrasp_batch.hooks import mocap_pose
from wiregrasp_batch.simulation import BatchResult
from wiregrasp_batch.verdicts import (
    PARK_Z_M,
    VERDICT_NAMES,
    VerdictParams,
    VerdictTracker,
    final_verdicts,
    wire_rise,
)

_TIME_CHUNK = 500


def run_mujoco(mjm, info, hook_xy, hook_yaw, vp: VerdictParams, nstep: int,
               nthread: int | None = None, retire: bool = True) -> BatchResult:
    """Roll out every world in MuJoCo C and judge it.

    Parameters as :class:`~wiregrasp_batch.simulation.WarpBatch`; ``nthread`` defaults to all
    cores. With ``retire``, the part of a world whose verdict is decided is parked at rest at
    ``PARK_Z_M`` between time chunks (as the Warp backends do every step): the verdicts are
    frozen at the failure either way.
    """
    import mujoco

    flags = mjm.opt.disableflags
    # MuJoCo C resets a world whose accelerations blow up and carries on from the start, which
    # would hide the instability from the verdicts. With the reset off, NaN or runaway values
    # stay in the state and the tracker marks the world unstable.
    mjm.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_AUTORESET
    try:
        return _run(mjm, info, hook_xy, hook_yaw, vp, nstep, nthread, retire)
    finally:
        mjm.opt.disableflags = flags


def _run(mjm, info, hook_xy, hook_yaw, vp, nstep, nthread, retire):
    import mujoco
    from mujoco import rollout

    t0 = time.perf_counter()
    nw = len(hook_xy)
    nthread = nthread or os.cpu_count() or 1
    dt = float(mjm.opt.timestep)
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    spec = mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT
    pos0, quat = mocap_pose(hook_xy, hook_yaw, info.tip_z_m)
    d0 = mujoco.MjData(mjm)
    state = np.empty((nw, mujoco.mj_stateSize(mjm, full)))
    for w in range(nw):
        d0.mocap_pos[:] = pos0[w]
        d0.mocap_quat[:] = quat[w]
        mujoco.mj_getState(mjm, d0, state[w], full)
    qa, da = 1 + info.part_qposadr, 1 + mjm.nq + info.part_dofadr
    tracker = VerdictTracker(nw, vp, pos0[:, :, 2].mean(axis=1))
    datas = [mujoco.MjData(mjm) for _ in range(nthread)]
    timings = {"allocate": time.perf_counter() - t0}
    t0 = time.perf_counter()
    with rollout.Rollout(nthread=nthread) as r:
        for s0 in range(0, nstep, _TIME_CHUNK):
            n = min(_TIME_CHUNK, nstep - s0)
            t_start = (s0 + np.arange(n)) * dt
            z = pos0[:, None, :, 2] + wire_rise(t_start, vp)[None, :, None]
            mp = np.broadcast_to(pos0[:, None], (nw, n, 4, 3)).copy()
            mp[..., 2] = z
            ctrl = np.concatenate([mp.reshape(nw, n, 12),
                                   np.broadcast_to(quat.reshape(nw, 1, 16), (nw, n, 16))], axis=2)
            traj, _ = r.rollout(mjm, datas, state, ctrl, control_spec=spec, nstep=n)
            tracker.update((s0 + 1 + np.arange(n)) * dt, traj[:, :, qa:qa + 3],
                           traj[:, :, qa + 3:qa + 7], traj[:, :, da:da + 6])
            state = traj[:, -1].copy()
            if retire:
                gone = tracker.decided()
                state[gone, qa + 2] = PARK_Z_M
                state[gone, da:da + 6] = 0.0
    timings["step"] = time.perf_counter() - t0
    t_end = nstep * dt
    code, t_fail = final_verdicts(tracker.code, tracker.t_fail, tracker.rise, t_end, vp)
    counts = np.bincount(code, minlength=4)
    res = BatchResult(code=code, t_fail_s=t_fail, max_tilt_rad=tracker.max_tilt,
                      max_slip_m=tracker.max_slip, rise_m=tracker.rise, pen_wire_m=None,
                      pen_bed_m=None, untrusted=np.zeros(nw, bool),
                      counts={VERDICT_NAMES[k]: int(v) for k, v in enumerate(counts)},
                      timings_s=timings)
    return res
