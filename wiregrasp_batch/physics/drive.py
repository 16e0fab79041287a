"""The hooks' drive: each hook's slide joint moves as the lift prescribes, with its velocity and
its acceleration. Pure.

Each hook is a mocap base (its pose in the plane and its start height, per world) carrying a body
on a slide joint along z (``scene.py``): the paper's hook on a prismatic joint. The joint's large
armature (``scene.HOOK_ARMATURE_KG``) makes it a motion source: whatever the part pushes, a
contact force F changes its velocity by F dt / armature in a step. So the contact solver sees
every wire and tip moving as the hooks move, and the part riding on them has no velocity
relative to them: a mocap body, by contrast, has zero velocity in the contact equations, and a
part carried by mocap hooks is dragged against them at the lift speed.

The lift on the timestep grid: step k, from t = k dt to t + dt, moves a hook by
``rise(t + dt) - rise(t)`` (``verdicts.wire_rise``), so its velocity after the step is
``s_k = step_speed(t)``, the mean rise rate over it (MuJoCo's semi-implicit Euler moves the
position by dt times the velocity after the step): the lift speed while rising, 0 at rest, less
over a step of a ramp. The hooks enter step k with
the previous step's velocity ``s_(k-1)`` and change it to ``s_k`` **within** the step, by a
force on the slide joint (``qfrc_applied``: the hook's inertia times the acceleration
``(s_k - s_(k-1)) / dt``, plus its weight). So the solver knows the hooks' acceleration when it
solves the contacts: a part carried through the braking feels the deceleration in its contact
force and stays seated. (Written into the velocity between steps instead, each step's change
would reach the solver as the tips suddenly falling away from the part, and a part resting 0.05
um deep in them hops off at every step of the braking.)

The backends prescribe it: the Warp kernel ``hook_drive`` writes each hook's position, velocity
and force before every step; MuJoCo C writes the position and velocity at the start of each
rollout and the force of every step as a control. The hooks speed up from rest
and brake to rest at the top at a constant rate, each over ``lift_ramp_s``, as a motion
controller moves an axis: stopping dead in one step is a deceleration of the lift speed per
timestep (200 m/s^2 at 0.1 m/s and 0.5 ms), which throws a carried part off the tips and twice
as hard at half the timestep, so that no verdict would survive halving it; starting in one step
is a force of the hooks' inertia times that on the slide joints, which the contact solver cannot
resolve beside the part's 0.1 N contacts.
"""

from __future__ import annotations

import numpy as np

from wiregrasp_batch.physics.verdicts import VerdictParams, brake_time_s, wire_rise


def step_speed(t, dt: float, vp: VerdictParams):
    """The hooks' velocity over the step from time ``t`` (s) to ``t + dt``, m/s: the lift
    speed for a step wholly between the ramps, else the mean speed over the step (0 at
    rest)."""
    t = np.asarray(t, np.float64)
    cruise = (t >= vp.settle_s + vp.lift_ramp_s) & (t + dt <= brake_time_s(vp))
    return np.where(cruise, vp.lift_speed_m_s, (wire_rise(t + dt, vp) - wire_rise(t, vp)) / dt)


def hook_state(t, dt: float, vp: VerdictParams):
    """The slide joints' state for the step starting at time ``t`` (s; any shape), the same for
    the four hooks: position (m, the rise above the start), velocity entering the step (m/s,
    the previous step's) and acceleration over the step (m/s^2)."""
    t = np.asarray(t, np.float64)
    before, now = step_speed(t - dt, dt, vp), step_speed(t, dt, vp)
    return wire_rise(t, vp), before, (now - before) / dt


def hook_force(accel, info):
    """The force on a slide joint (N, along +z) that gives a hook the acceleration ``accel``
    (m/s^2) and carries its weight (``scene.SceneInfo.hook_inertia_kg``, ``hook_weight_n``)."""
    return info.hook_inertia_kg * np.asarray(accel) + info.hook_weight_n


def drive_state(qpos, qvel, qfrc, step, dt: float, vp: VerdictParams, info):
    """Write the hooks' position, velocity and force for the step about to run into world
    states.

    Parameters
    ----------
    qpos, qvel, qfrc : (k, nq), (k, nv), (k, nv) float
        The worlds' positions, velocities and applied forces (``qfrc_applied``), changed in
        place (views into a rollout state work too; ``qfrc`` None: not written).
    step : (k,) int
        The step each world is about to take (its time is ``step * dt``).
    info : scene.SceneInfo
        The hooks' addresses (``hook_qposadr``, ``hook_dofadr``: the four consecutive) and
        their inertia and weight.
    """
    z, v, a = hook_state(np.asarray(step, np.float64) * dt, dt, vp)
    qa, da = info.hook_qposadr, info.hook_dofadr
    qpos[:, qa:qa + 4] = np.asarray(z)[:, None]
    qvel[:, da:da + 4] = np.asarray(v)[:, None]
    if qfrc is not None:
        qfrc[:, da:da + 4] = np.asarray(hook_force(a, info))[:, None]
