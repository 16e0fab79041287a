"""The Warp twin of ``drive.py``: the lift's motion in float32, for the kernels, and the kernel
that drives the hooks' slide joints before every step.

:class:`LiftMotion` is ``drive.LiftMotion`` as one ``wp.struct`` of the same fields
(:func:`lift_motion` makes it); the functions here are its methods, the same arithmetic in the
same order (tests/test_drive.py holds them to the host's). Imports warp: loaded where a Warp
backend runs.
"""

import warp as wp

from wiregrasp_batch.physics import drive


@wp.struct
class LiftMotion:
    """``drive.LiftMotion`` on the device (float32, the same fields and meanings)."""

    settle_s: float
    lift_speed_m_s: float
    lift_height_m: float
    timestep_s: float
    lift_ramp_s: float
    t_end_s: float
    stop_step: int
    jump_step: int


def lift_motion(motion: drive.LiftMotion) -> LiftMotion:
    """The device twin of ``motion``."""
    out = LiftMotion()
    for name in LiftMotion.vars:
        setattr(out, name, getattr(motion, name))
    return out


@wp.func
def top_s(m: LiftMotion) -> float:
    """When the hooks reach the top and stop, s (``drive.LiftMotion.top_s``)."""
    return m.settle_s + m.lift_height_m / m.lift_speed_m_s + m.lift_ramp_s


@wp.func
def rise(m: LiftMotion, t: float) -> float:
    """The hooks' rise at time t, m (``drive.LiftMotion.rise``)."""
    ramp = m.lift_ramp_s
    if ramp <= 0.0:
        return wp.clamp(m.lift_speed_m_s * (t - m.settle_s), 0.0, m.lift_height_m)
    since = wp.max(t - m.settle_s, 0.0)  # time since the start
    left = wp.max(top_s(m) - t, 0.0)  # time to the top
    if since < ramp:
        return m.lift_speed_m_s * since * since / (2.0 * ramp)
    if left < ramp:
        return m.lift_height_m - m.lift_speed_m_s * left * left / (2.0 * ramp)
    return m.lift_speed_m_s * (since - 0.5 * ramp)


@wp.func
def speed(m: LiftMotion, t: float) -> float:
    """The hooks' speed at time t, m/s (``drive.LiftMotion.speed``)."""
    since = t - m.settle_s
    left = top_s(m) - t
    if since > 0.0 and left > 0.0:
        if m.lift_ramp_s <= 0.0:
            return m.lift_speed_m_s
        return m.lift_speed_m_s * wp.min(wp.min(since, left) / m.lift_ramp_s, 1.0)
    return 0.0


@wp.func
def step_speed(m: LiftMotion, t: float) -> float:
    """The hooks' velocity over the step from t to t + timestep_s, m/s
    (``drive.LiftMotion.step_speed``): the lift speed for a step wholly between the ramps, the
    mean speed for one wholly within a ramp (the speed at mid-step: in a form float32 keeps
    exact), else the mean speed over the step from the rise (0 at rest)."""
    dt = m.timestep_s
    ramp = m.lift_ramp_s
    since = t - m.settle_s
    left = top_s(m) - t  # time to the top at t
    if since >= ramp and left - dt >= ramp:
        return m.lift_speed_m_s
    if ramp > 0.0 and since >= 0.0 and since + dt <= ramp:
        return m.lift_speed_m_s * (since + 0.5 * dt) / ramp
    if ramp > 0.0 and left <= ramp and left >= dt:
        return m.lift_speed_m_s * (left - 0.5 * dt) / ramp
    return (rise(m, t + dt) - rise(m, t)) / dt


@wp.func
def may_open(m: LiftMotion, count: int, steady_steps: int) -> bool:
    """Whether the early success rule's window may start at step count ``count``
    (``drive.LiftMotion.may_open``)."""
    return m.stop_step == 0 or count >= m.stop_step or count + steady_steps < m.jump_step


@wp.func
def jump(m: LiftMotion, z: float, t: float, by: int):
    """A part's height (m) and time (s) after jumping ``by`` steps over its steady rise from
    height ``z`` at time ``t`` (``drive.LiftMotion.jump``)."""
    t1 = t + float(by) * m.timestep_s
    return z + (rise(m, t1) - rise(m, t)), t1


@wp.struct
class Hooks:
    """Where the hooks' slide joints are in the model (``scene.SceneInfo``) and what moves
    them: their first position and velocity addresses (the four consecutive), their inertia
    (kg) and weight (N)."""

    qposadr: int
    dofadr: int
    inertia_kg: float
    weight_n: float


def hooks_of(info) -> Hooks:
    """The :class:`Hooks` of a ``scene.SceneInfo``."""
    h = Hooks()
    h.qposadr, h.dofadr = info.hook_qposadr, info.hook_dofadr
    h.inertia_kg, h.weight_n = info.hook_inertia_kg, info.hook_weight_n
    return h


@wp.kernel
def hook_drive(
    # Model:
    hooks: Hooks,
    motion: LiftMotion,
    # Data in:
    time_in: wp.array(dtype=float),
    # Data out:
    qpos_out: wp.array2d(dtype=float),
    qvel_out: wp.array2d(dtype=float),
    qfrc_applied_out: wp.array2d(dtype=float),
):
    """Prescribe every hook's slide joint for the step about to run (time t, before mjw.step):
    its position the rise at t, its velocity the previous step's, and the force that changes it
    to this step's within the step, with the hook's weight (``drive.drive_state``)."""
    worldid, hookid = wp.tid()
    t = time_in[worldid]
    dt = motion.timestep_s
    before = step_speed(motion, t - dt)
    now = step_speed(motion, t)
    qpos_out[worldid, hooks.qposadr + hookid] = rise(motion, t)
    qvel_out[worldid, hooks.dofadr + hookid] = before
    qfrc_applied_out[worldid, hooks.dofadr + hookid] = (hooks.inertia_kg * (now - before) / dt
                                                        + hooks.weight_n)
