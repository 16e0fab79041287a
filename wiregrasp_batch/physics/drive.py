"""The hooks' drive: each hook's slide joint moves as the lift prescribes, with its velocity. Pure.

Each hook is a mocap base (its pose in the plane and its start height, per world) carrying a body
on a slide joint along z (``scene.py``): the paper's hook on a prismatic joint. The joint's
position is the hooks' rise and its velocity the rise's rate, both prescribed: the backends write
them into the state (the Warp kernel ``hook_drive`` before every step; MuJoCo C at the start of
every rollout, which never spans a change of speed, :func:`speed_changes`), and the joint's large
armature (``scene.HOOK_ARMATURE_KG``) keeps the velocity through a step whatever the part pushes
(a contact force F changes it by F dt / armature). So the contact solver sees every wire and tip
moving at the hooks' speed, as they do, and the part riding on them has no velocity relative to
them: a mocap body, by contrast, has zero velocity in the contact equations, and a part carried
by mocap hooks is dragged against them at the lift speed.

A step from time t to t + dt moves a hook by ``rise(t + dt) - rise(t)``; its velocity over the
step is that over dt (the lift speed while rising, 0 at rest, a fraction at the start and the
stop), so that the position after the step is the rise at t + dt exactly.
"""

from __future__ import annotations

import numpy as np

from wiregrasp_batch.physics.verdicts import VerdictParams, wire_rise


def top_time_s(vp: VerdictParams) -> float:
    """When the hooks reach the top of their rise and stop, s."""
    return vp.settle_s + vp.lift_height_m / vp.lift_speed_m_s


def step_speed(t, dt: float, vp: VerdictParams):
    """The hooks' velocity over the step from time ``t`` (s) to ``t + dt``, m/s: the lift
    speed for a step wholly within the rise, 0 at rest, the mean speed over a step that the
    rise starts or stops in."""
    t = np.asarray(t, np.float64)
    lo = np.maximum(t, vp.settle_s)
    hi = np.minimum(t + dt, top_time_s(vp))
    inside = (t >= vp.settle_s) & (t + dt <= top_time_s(vp))
    part = vp.lift_speed_m_s * np.maximum(hi - lo, 0.0) / dt
    return np.where(inside, vp.lift_speed_m_s, part)


def hook_state(t, dt: float, vp: VerdictParams):
    """The slide joints' position (m, the rise above the start) and velocity (m/s) for the step
    starting at time ``t`` (s; any shape): the same for the four hooks."""
    return wire_rise(t, vp), step_speed(t, dt, vp)


def speed_changes(vp: VerdictParams, dt: float, nstep: int) -> np.ndarray:
    """Step indices k (the step from k dt to (k + 1) dt) at which the hooks' step velocity
    differs from the step before: at most four, where the rise starts and stops. A MuJoCo C
    rollout starting at step s ends before the first of them after s."""
    out = []
    for t in (vp.settle_s, top_time_s(vp)):
        k = int(np.floor(t / dt + 1e-9))
        for s in (k, k + 1):
            if 0 < s < nstep and step_speed(s * dt, dt, vp) != step_speed((s - 1) * dt, dt, vp):
                out.append(s)
    return np.unique(np.asarray(out, np.int64))


def drive_state(qpos, qvel, step, dt: float, vp: VerdictParams, qposadr: int, dofadr: int):
    """Write the hooks' position and velocity for the step about to run into world states.

    Parameters
    ----------
    qpos, qvel : (k, nq), (k, nv) float
        The worlds' positions and velocities, changed in place (views into a rollout state
        work too).
    step : (k,) int
        The step each world is about to take (its time is ``step * dt``).
    qposadr, dofadr : int
        Address of the first hook's slide joint in qpos and qvel (the four are consecutive).
    """
    z, v = hook_state(np.asarray(step, np.float64) * dt, dt, vp)
    qpos[:, qposadr:qposadr + 4] = np.asarray(z)[:, None]
    qvel[:, dofadr:dofadr + 4] = np.asarray(v)[:, None]
