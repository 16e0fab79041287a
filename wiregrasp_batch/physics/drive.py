"""The lift's motion: how the hooks rise, and how their slide joints are driven along it. Pure.

:class:`LiftMotion` is the whole motion of one lift, SI units: the hooks rest while the part
settles, speed up at a constant rate to the lift speed over ``lift_ramp_s``, rise at it, brake
at that rate to rest at the lift height and hold there. It owns everything that follows from
those few numbers: the ramps clipped to fit the rise, the rise and the speed at any time, the
speed over a step of the timestep grid, the step at which the hooks have stopped at the top and
the step a world proven steady jumps to ahead of it (the early success rule, ``verdicts.py``),
and the jump itself. ``drive_warp.py`` is its Warp twin (the same float32 arithmetic in the
kernels, passed to them as one ``wp.struct`` of the same fields).

Each hook is a mocap base (its pose in the plane and its start height, per world) carrying a body
on a slide joint along z (``scene.py``): the paper's hook on a prismatic joint. The joint's large
armature (``scene.HOOK_ARMATURE_KG``) makes it a motion source: whatever the part pushes, a
contact force F changes its velocity by F dt / armature in a step. So the contact solver sees
every wire and tip moving as the hooks move, and the part riding on them has no velocity
relative to them: a mocap body, by contrast, has zero velocity in the contact equations, and a
part carried by mocap hooks is dragged against them at the lift speed.

The lift on the timestep grid: step k, from t = k dt to t + dt, moves a hook by
``rise(t + dt) - rise(t)``, so its velocity after the step is ``s_k = step_speed(t)``, the mean
rise rate over it (MuJoCo's semi-implicit Euler moves the position by dt times the velocity
after the step): the lift speed while rising, 0 at rest, less over a step of a ramp. The hooks
enter step k with the previous step's velocity ``s_(k-1)`` and change it to ``s_k`` **within**
the step, by a force on the slide joint (``qfrc_applied``: the hook's inertia times the
acceleration ``(s_k - s_(k-1)) / dt``, plus its weight), so that the solver knows the hooks'
acceleration when it solves the contacts: a part carried through the braking feels the
deceleration in its contact force and stays seated (docs/performance.md, "The hooks' drive").

The backends prescribe it: the Warp kernel ``drive_warp.hook_drive`` writes each hook's
position, velocity and force before every step; MuJoCo C writes the position and velocity at the
start of each rollout and the force of every step as a control (:func:`drive_state`). The ramps
are there because a motion controller moves an axis so, and because a stop or a start within
one timestep is a jolt no verdict survives (docs/performance.md, "The hooks' drive").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.errors import ParamError

JUMP_LEAD_S = 0.01  # a world jumping over its steady rise lands this long before the brake, s


@dataclass(frozen=True)
class LiftMotion:
    """The hooks' motion over one lift, SI units (:meth:`of` makes it from the options).

    Attributes
    ----------
    settle_s : float
        Time the hooks rest while the part settles, s.
    lift_speed_m_s : float
        The lift speed, m/s.
    lift_height_m : float
        The hooks' whole rise, m; then they hold.
    timestep_s : float
        The physics timestep, s (the grid the hooks are driven on).
    lift_ramp_s : float
        Time of each ramp (speeding up from rest, braking to rest at the top), s: constant
        accelerations, each over ``lift_speed_m_s * lift_ramp_s / 2`` of the rise; 0: within
        one timestep. At most ``lift_height_m / lift_speed_m_s`` (:func:`ramp_time`).
    t_end_s : float
        End of the lift, s.
    stop_step : int
        The first step count at whose end the hooks have stopped at the top (at most the
        lift's steps), where they start braking before the lift's end and the early success
        rule is on; 0: no stop ahead.
    jump_step : int
        The step count a world proven steady before the stop jumps to (the brake's first step
        less ``JUMP_LEAD_S``, at least one step); 0 with ``stop_step``.
    """

    settle_s: float
    lift_speed_m_s: float
    lift_height_m: float
    timestep_s: float
    lift_ramp_s: float = 0.0
    t_end_s: float = 0.0
    stop_step: int = 0
    jump_step: int = 0

    @classmethod
    def of(cls, sim) -> LiftMotion:
        """The motion of ``params.SimParams``: its ramps clipped to the rise, its stop and jump
        steps for the early success rule's window (none with the rule off)."""
        speed, height = sim.lift_speed_mm_s * 1e-3, sim.lift_height_mm * 1e-3
        ramp = ramp_time(sim.lift_ramp_s, speed, height)
        stop, jump = stop_steps(sim.settle_s, speed, height, ramp, sim.timestep_s, sim.nstep,
                                sim.steady_steps)
        return cls(settle_s=sim.settle_s, lift_speed_m_s=speed, lift_height_m=height,
                   lift_ramp_s=ramp, timestep_s=sim.timestep_s,
                   t_end_s=sim.nstep * sim.timestep_s, stop_step=stop, jump_step=jump)

    @property
    def brake_s(self) -> float:
        """When the hooks start braking, s."""
        return self.settle_s + self.lift_height_m / self.lift_speed_m_s

    @property
    def top_s(self) -> float:
        """When the hooks reach the top of their rise and stop, s."""
        return self.settle_s + self.lift_height_m / self.lift_speed_m_s + self.lift_ramp_s

    def rise(self, t):
        """The hooks' rise above their start at time ``t`` (s, any shape), m: 0 while settling,
        then speeding up at the constant rate v / lift_ramp_s to v, rising at v, and braking at
        that rate to rest at the lift height."""
        t = np.asarray(t, np.float64)
        v, h, ramp = self.lift_speed_m_s, self.lift_height_m, self.lift_ramp_s
        if ramp <= 0.0:
            return np.clip(v * (t - self.settle_s), 0.0, h)
        since = np.maximum(t - self.settle_s, 0.0)  # time since the start
        left = np.maximum(self.top_s - t, 0.0)  # time to the top
        cruise = v * (since - 0.5 * ramp)
        return np.where(since < ramp, v * since * since / (2.0 * ramp),
                        np.where(left < ramp, h - v * left * left / (2.0 * ramp), cruise))

    def speed(self, t):
        """The hooks' speed at time ``t`` (s), m/s: rising linearly from 0 to the lift speed
        over the first ramp, the lift speed, falling linearly to 0 over the braking, 0 at
        rest."""
        t = np.asarray(t, np.float64)
        v, ramp = self.lift_speed_m_s, self.lift_ramp_s
        since, left = t - self.settle_s, self.top_s - t
        rising = (since > 0.0) & (left > 0.0)
        if ramp <= 0.0:
            return np.where(rising, v, 0.0)
        return np.where(rising, v * np.minimum(np.minimum(since, left) / ramp, 1.0), 0.0)

    def step_speed(self, t):
        """The hooks' velocity over the step from time ``t`` (s) to ``t + timestep_s``, m/s:
        the lift speed for a step wholly between the ramps, else the mean speed over the step
        (0 at rest)."""
        t = np.asarray(t, np.float64)
        dt = self.timestep_s
        cruise = (t >= self.settle_s + self.lift_ramp_s) & (t + dt <= self.brake_s)
        return np.where(cruise, self.lift_speed_m_s, (self.rise(t + dt) - self.rise(t)) / dt)

    def hook_state(self, t):
        """The slide joints' state for the step starting at time ``t`` (s; any shape), the same
        for the four hooks: position (m, the rise above the start), velocity entering the step
        (m/s, the previous step's) and acceleration over the step (m/s^2)."""
        t = np.asarray(t, np.float64)
        dt = self.timestep_s
        before, now = self.step_speed(t - dt), self.step_speed(t)
        return self.rise(t), before, (now - before) / dt

    def min_rise_m(self, t_end_s: float) -> float:
        """Least part rise by ``t_end_s`` that counts as 'rose with the wires': half the hooks'
        rise then, m."""
        return 0.5 * float(self.rise(t_end_s))

    def may_open(self, count, steady_steps: int):
        """Whether the early success rule's window may start at step count ``count``: one that
        would straddle the hooks' stop (ending after ``jump_step``, starting before
        ``stop_step``) could neither decide nor jump."""
        c = np.asarray(count)
        return (self.stop_step == 0) | (c >= self.stop_step) | (c + steady_steps < self.jump_step)

    def jump(self, z, t_s, by: int):
        """A world's part height (m) and time (s) after jumping ``by`` steps over its steady
        rise from height ``z`` at time ``t_s``: the part rises with the wires."""
        t1 = t_s + by * self.timestep_s
        return z + float(self.rise(t1) - self.rise(t_s)), t1


def ramp_time(lift_ramp_s: float, lift_speed_m_s: float, lift_height_m: float) -> float:
    """The time of each of the hooks' ramps, s: ``lift_ramp_s``, or less where the two ramps
    at the rate it gives would not fit in the rise (``lift_height_m / lift_speed_m_s``: the
    hooks then turn from speeding up to braking halfway, at the lift speed)."""
    return min(float(lift_ramp_s), lift_height_m / lift_speed_m_s)


def stop_steps(settle_s, lift_speed_m_s, lift_height_m, lift_ramp_s, timestep_s, nstep,
               steady_steps):
    """(stop_step, jump_step) of :class:`LiftMotion`: the first step count at whose end the
    hooks are at the top (at most ``nstep``), and the step at which they start braking less
    the jump's lead (``JUMP_LEAD_S``, at least one step); (0, 0) if they start braking no
    earlier than the lift's end or the early success rule is off (``steady_steps`` 0).
    ``lift_ramp_s``: the ramps' time, clipped (:func:`ramp_time`)."""
    top = settle_s + lift_height_m / lift_speed_m_s + lift_ramp_s
    brake = int(np.ceil((top - lift_ramp_s) / timestep_s - 1e-9))
    if steady_steps <= 0 or brake >= nstep:
        return 0, 0
    stop = min(int(np.ceil(top / timestep_s - 1e-9)), nstep)
    return stop, brake - max(1, int(round(JUMP_LEAD_S / timestep_s)))


def check_lift_is_judgeable(config) -> None:
    """The hooks must rise well past the fall threshold, or no verdict can be told apart
    (``config``: a ``params.Config``).

    Raises
    ------
    ParamError
        ``--lift-s`` too short for that.
    """
    s = config.sim
    rise_mm = min(s.lift_speed_mm_s * (s.lift_s - s.settle_s), s.lift_height_mm)
    need = 2.0 * (s.fall_threshold_mm + config.scene.tip_gap_mm)
    if rise_mm < need:
        raise ParamError(f"--lift-s the hooks rise only {rise_mm:.3g} mm; at least {need:.3g} mm "
                         f"(twice fall threshold + tip gap) is needed to judge a grasp")


def hook_force(accel, info):
    """The force on a slide joint (N, along +z) that gives a hook the acceleration ``accel``
    (m/s^2) and carries its weight (``scene.SceneInfo.hook_inertia_kg``, ``hook_weight_n``)."""
    return info.hook_inertia_kg * np.asarray(accel) + info.hook_weight_n


def drive_state(qpos, qvel, qfrc, step, motion: LiftMotion, info):
    """Write the hooks' position, velocity and force for the step about to run into world
    states.

    Parameters
    ----------
    qpos, qvel, qfrc : (k, nq), (k, nv), (k, nv) float
        The worlds' positions, velocities and applied forces (``qfrc_applied``), changed in
        place (views into a rollout state work too; ``qfrc`` None: not written).
    step : (k,) int
        The step each world is about to take (its time is ``step * timestep_s``).
    motion : LiftMotion
    info : scene.SceneInfo
        The hooks' addresses (``hook_qposadr``, ``hook_dofadr``: the four consecutive) and
        their inertia and weight.
    """
    z, v, a = motion.hook_state(np.asarray(step, np.float64) * motion.timestep_s)
    qa, da = info.hook_qposadr, info.hook_dofadr
    qpos[:, qa:qa + 4] = np.asarray(z)[:, None]
    qvel[:, da:da + 4] = np.asarray(v)[:, None]
    if qfrc is not None:
        qfrc[:, da:da + 4] = np.asarray(hook_force(a, info))[:, None]
