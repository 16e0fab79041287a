"""Grasp verdicts from part trajectories: the rules, and :class:`StepwiseTracker`, their
specification applied one step at a time. Pure.

Per world and step, after the part has settled (t > settle_s):

* **pick-up**: the part counts as picked up at the step where, for ``pickup_steps`` steps in
  a row, the hooks have carried at least ``pickup_share`` of the part's weight (``rest_load``,
  per world: what the bed carries at rest; 90 % at the defaults) and the bed no more than the
  rest (the run, ``pickup_run``): the tips carry it. The weight is known from the model (a
  trial's density included), not the bed's load measured at one step, which contacts chattering
  in float32 (the GPU) can swell enough that the tips never carry the share. A part a tip's
  impact kicks off the bed is carried by neither while it is in the air, and is not picked up.
  The loads are the vertical forces of the part's contacts with the bed and with the hooks, an
  input per step (``load``). In powder (``scene.py``) the part is released there.
  ``pickup_height``: how far the wires closed in on the part before they carried it, ``ref_rel -
  rel`` then (the tip gap, plus the height of the underside above the tips' start where it is
  curved or chamfered).
* **fall**: after the pick-up, the part's height relative to the mean wire height, ``rel =
  z_part - z_wire``, dropped by more than ``fall_m`` below its value at the pick-up (``slip``;
  the paper's per-step differential summed since the pick-up, so a slow slide that never
  exceeds a per-step threshold is caught too); or, not yet picked up, the hooks have risen by
  more than ``never_m`` (the part's height plus the tip gap and the fall threshold: no tip can
  still reach under it), **never picked up**.
* **tilt**: the angle of R_current R_ref^T (``tilt_angle``) exceeds the threshold; R_ref is the
  settled orientation (in powder, the printed one).
* **unstable**: NaN/Inf in the state, a speed above ``max_speed_m_s``, the part sunk into a wire
  deeper than ``max_penetration_m`` (the wire's thickness; decided at once, as a hook that
  starts inside the part, e.g. a trial's displaced one, would otherwise be simulated to the
  lift's end), or the part thrown up: ``rel`` more than ``fall_m`` *above* its value at the
  pick-up (before it: at the end of settling). Hooks rising at a steady speed can carry a part
  or drop it, never lift it faster than themselves, so that is energy the simulation made up
  (seen with over-stiff contacts), never a success. The MuJoCo C backend runs with MuJoCo's
  auto-reset off, so a blow-up stays in the state and is seen here.

A failure records how fast it came (``fail_speed``): the part's angular speed (rad/s) and its
speed downwards relative to the hooks (m/s) at the failing step, so that a grasp that crept
past a threshold can be told from one that toppled or dropped (``marginal.py``).

The first failure decides a world: it is recorded with its time, and from then on the world is
frozen: ``max_tilt``, ``max_slip``, its penetration and its overflow bits are those up to the
failure, whatever the part does afterwards. So the backends may retire a failed world (park its
part, kernel ``lift_kernels.park_failed``) without changing any verdict, and a grasp that
plainly fell is reported as a fall even if the tumbling part later upsets the simulation. A
world succeeds when nothing failed and the part rose by at least half the hooks' rise.

**Early success** (``VerdictRules.steady_steps`` > 0): a world is also decided, as a success,
once it is proven steady. It must have been picked up and be clear of the bed: the part rose
above its settled height by more than the fall threshold plus the tip gap (``clear_m``). From
the first such step a window of ``steady_steps`` steps opens, its first state the window's
sample. Over the window the part's position relative to the hooks (its x, y and its height
relative to the wires, ``rel``) and its orientation must stay within ``steady_drift_m`` and
``steady_rot_rad`` of the sample, and its speed relative to the hooks (``steady_speed_m_s``)
and its angular speed (``steady_spin_rad_s``) below theirs at every step; a window that leaves
a tolerance starts again at that step, with the state there as its sample (if the part is still
picked up), so a window proves the ``steady_steps`` steps after the last disturbance. At the
window's last step the drift seen over it, extrapolated at its rate over the rest of the lift
(to ``LiftMotion.t_end_s``), must not reach the fall, thrown-up or tilt threshold; then the world
is decided there (``steady``, at ``t_decided``), else the next window starts at that step.

A part carried steadily while the wires rise a window's height is off the bed (every point of it
rose by that height), and in the hooks' frame a lift at constant speed is a hold, so from then
on nothing changes but the height, until the hooks brake to a stop at the top: they slow at a
constant rate over ``lift_ramp_s`` (``LiftMotion.brake_s`` to ``top_s``), a disturbance that can
tip a marginal grasp over (and with ``lift_ramp_s`` 0 a jolt: the part, moving up at the lift
speed, leaves the tips and lands back on them). So a window proven steady while the stop lies
ahead does not decide: the world **jumps** over the steady rise instead, to
``LiftMotion.jump_step`` (shortly before the brake): its time advances and its part rises with
the wires by the hooks' rise in between, its velocities and everything relative to the hooks
unchanged, and it is simulated through the stop until a window in the hold (from ``stop_step``)
proves it steady (no window opens that would straddle the stop). A decided success is frozen
like a failure: its metrics are those up to the decision, and the final rules count
it a success without the half-rise.

Three implementations apply these rules: :class:`StepwiseTracker` (here, one step at a time:
the specification), ``tracker.VerdictTracker`` (its vectorised NumPy twin, the MuJoCo C
backend's, tested against it bit for bit) and the Warp kernels of ``lift_kernels`` (float32,
tested against the twin). The state they keep per world is ``state.FIELDS``; a world's code is
``UNDECIDED`` until a failure rule fires, its ``finish`` ``Finish.STEADY`` once proven steady.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.physics.codes import UNDECIDED, Finish, Verdict
from wiregrasp_batch.physics.drive import LiftMotion
from wiregrasp_batch.physics.state import HostState

SUCCESS, FALL, TILT, UNSTABLE = Verdict.SUCCESS, Verdict.FALL, Verdict.TILT, Verdict.UNSTABLE
PARK_Z_M = 100.0  # a retired world's part is parked at rest this high, m (lift_kernels)


def count_verdicts(code) -> dict:
    """Verdict label -> number of worlds with that code, every verdict present (0 if none).

    Parameters
    ----------
    code : (n,) int
        Verdict codes.
    """
    counts = np.bincount(np.asarray(code, np.int64), minlength=len(Verdict))
    return {v.label: int(counts[v]) for v in Verdict}


def penetration_limit_m(wire_radius_m: float) -> float:
    """The deepest part-wire penetration a trusted simulation may reach, m: the wire's
    thickness (deeper, the part went through the wire)."""
    return 2.0 * wire_radius_m


@dataclass(frozen=True)
class VerdictRules:
    """The verdicts' thresholds, SI units (:meth:`of` makes them from the options; the motion
    they judge against is ``drive.LiftMotion``).

    Attributes
    ----------
    slack_m : float
        The tip gap: how far below the part the tips start, m.
    fall_m : float
        Drop below (or rise above) the wires since the pick-up that fails a world, m.
    tilt_rad : float
        Rotation from the settled orientation that fails a world, rad.
    max_speed_m_s : float
        A part faster than this is unstable, m/s.
    pickup_share : float
        Share of the part's weight (the state's ``rest_load``) the tips take at the pick-up.
    pickup_steps : int
        Steps in a row the hooks must carry ``pickup_share`` of it, and the bed the rest.
    never_m : float
        The hooks' rise beyond which a part not yet picked up is a fall, m.
    steady_steps : int
        Steps of the early success rule's window; 0 turns the rule off.
    steady_window_s : float
        The window's length, s (``steady_steps`` x timestep).
    steady_drift_m, steady_rot_rad : float
        Largest change of the position relative to the hooks (m) and of the orientation (rad)
        over the window.
    steady_speed_m_s, steady_spin_rad_s : float
        Largest speed relative to the hooks (m/s) and angular speed (rad/s) in the window.
    max_penetration_m : float
        Deepest part-wire penetration of a trusted simulation (:func:`penetration_limit_m`):
        deeper (or NaN), the world is unstable at that step.
    """

    slack_m: float
    fall_m: float
    tilt_rad: float
    max_speed_m_s: float
    pickup_share: float = 0.9
    pickup_steps: int = 1
    never_m: float = np.inf
    steady_steps: int = 0
    steady_window_s: float = 0.0
    steady_drift_m: float = 0.0
    steady_rot_rad: float = 0.0
    steady_speed_m_s: float = 0.0
    steady_spin_rad_s: float = 0.0
    max_penetration_m: float = np.inf

    @classmethod
    def of(cls, config, info) -> VerdictRules:
        """The rules of a run (``params.Config``) on a scene (``scene.SceneInfo``: the part's
        height and the wire). A part not picked up by the time the hooks rose past its height,
        the tip gap, the tip's thickness and the fall threshold is never picked up: no tip can
        still reach under it."""
        s = config.sim
        slack, fall = config.scene.tip_gap_mm * 1e-3, s.fall_threshold_mm * 1e-3
        return cls(slack_m=slack, fall_m=fall, tilt_rad=math.radians(s.tilt_threshold_deg),
                   max_speed_m_s=s.max_speed_m_s, pickup_share=s.pickup_share,
                   pickup_steps=s.pickup_steps,
                   never_m=info.part_height_m + slack + 2.0 * info.wire_radius_m + fall,
                   steady_steps=s.steady_steps, steady_window_s=s.steady_steps * s.timestep_s,
                   steady_drift_m=s.steady_drift_mm * 1e-3,
                   steady_rot_rad=math.radians(s.steady_rotation_deg),
                   steady_speed_m_s=s.steady_speed_mm_s * 1e-3,
                   steady_spin_rad_s=math.radians(s.steady_spin_deg_s),
                   max_penetration_m=penetration_limit_m(info.wire_radius_m))

    @property
    def early(self) -> bool:
        """Whether the early success rule is on."""
        return self.steady_steps > 0

    @property
    def clear_m(self) -> float:
        """Rise above the settled height from which a picked-up part is clear of the bed (the
        early success rule's windows may open), m."""
        return self.fall_m + self.slack_m

    @property
    def steady_tolerances(self) -> np.ndarray:
        """(4,) the early success rule's tolerances: drift m, rotation rad, speed m/s, spin
        rad/s."""
        return np.array([self.steady_drift_m, self.steady_rot_rad, self.steady_speed_m_s,
                         self.steady_spin_rad_s])

    def untrusted(self, pen_wire_m, overflow) -> np.ndarray:
        """(n,) bool: worlds whose simulation cannot be trusted, whatever they did: deeper into
        a wire than :attr:`max_penetration_m` (NaN included), or a contact or constraint
        buffer overflowed (``overflow``: the bits that count, nonzero)."""
        return ~(np.asarray(pen_wire_m) <= self.max_penetration_m) | (np.asarray(overflow) != 0)


def relative_rotation(q, q_ref):
    """The relative rotation q q_ref^-1 of unit quats q, q_ref (..., 4) (w, x, y, z): its
    scalar part w = <q, q_ref> and vector part u = w_ref v - w v_ref - v x v_ref, as
    (w, ux, uy, uz), each (...,)."""
    q, q_ref = np.asarray(q, np.float64), np.asarray(q_ref, np.float64)
    w0, x0, y0, z0 = (q[..., i] for i in range(4))
    w1, x1, y1, z1 = (q_ref[..., i] for i in range(4))
    w = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
    ux = w1 * x0 - w0 * x1 - (y0 * z1 - z0 * y1)
    uy = w1 * y0 - w0 * y1 - (z0 * x1 - x0 * z1)
    uz = w1 * z0 - w0 * z1 - (x0 * y1 - y0 * x1)
    return w, ux, uy, uz


def tilt_angle(q, q_ref):
    """Angle (rad) of R(q) R(q_ref)^T; q, q_ref (..., 4) unit quats (w, x, y, z).

    With the relative rotation's scalar part w and vector part u (:func:`relative_rotation`),
    angle = 2 atan2(|u|, |w|): accurate for small angles too (an arccos of the trace loses
    them below ~0.02 degree in float32, where the early success rule's rotation tolerance
    lies).
    """
    return _angle(*relative_rotation(q, q_ref))


def lean_yaw(q, q_ref):
    """The rotation R(q) R(q_ref)^T split about the vertical: (lean, yaw), rad, each (...,).

    ``lean`` is how far it tips the vertical (the angle between R e_z and e_z: a level part's
    tilt off level), ``yaw`` its turn about the vertical (the twist of a swing-twist split of
    the relative quaternion about world z). The paper's total rotation (:func:`tilt_angle`,
    the tilt verdict) is at most their sum; a part turned on level tips is all yaw.
    """
    return _lean_yaw(*relative_rotation(q, q_ref))


def rotation_angles(q, q_ref):
    """(:func:`tilt_angle`, lean, yaw) of :func:`lean_yaw`: the three of one relative
    rotation, rad, each (...,)."""
    r = relative_rotation(q, q_ref)
    return (_angle(*r), *_lean_yaw(*r))


def _angle(w, ux, uy, uz):
    return 2.0 * np.arctan2(np.sqrt(ux * ux + uy * uy + uz * uz), np.abs(w))


def _lean_yaw(w, ux, uy, uz):
    lean = 2.0 * np.arctan2(np.sqrt(ux * ux + uy * uy), np.sqrt(w * w + uz * uz))
    return lean, 2.0 * np.arctan2(np.abs(uz), np.abs(w))


class Tracker(HostState):
    """What both verdict trackers keep: the per-world state (``state.FIELDS``, (nworld, ...)
    arrays; ``steady``: ``finish`` STEADY), the thresholds and the jumps of the last chunk.
    Their ``update(times, pos, quat, vel, pen, load, worlds=None)`` folds in a chunk of
    steps.

    Parameters
    ----------
    nworld : int
    motion : drive.LiftMotion
    rules : VerdictRules
    wire_z0 : (nworld,) float
        Mean wire height at the start, m.
    rest_load : (nworld,) float or float
        The bed's load under each world's part at rest, N (``variations.rest_loads``).

    Attributes
    ----------
    jump_at, jump_by : (nworld,) int
        After ``update``: the chunk step (index along its step axis) at which a world jumped
        over its steady rise (-1: none), and by how many steps; the chunk's later steps of that
        world are not judged, and the backend continues it from its state at that step, moved
        by ``motion.jump`` (its ``step`` too).
    pickup_at : (nworld,) int
        After ``update``: the chunk step at which a world was picked up (-1: not in this
        chunk); in powder the backend releases it from the next step on.
    """

    def __init__(self, nworld: int, motion: LiftMotion, rules: VerdictRules, wire_z0,
                 rest_load=1.0):
        super().__init__(nworld)
        self.motion, self.rules = motion, rules
        self.wire_z0[:] = wire_z0
        self.rest_load[:] = rest_load
        self.jump_at = np.full(nworld, -1, np.int64)
        self.jump_by = np.zeros(nworld, np.int64)
        self.pickup_at = np.full(nworld, -1, np.int64)

    def _begin(self, times, pos, load, worlds):
        """The start of ``update``: a chunk's times as (k, n) and its worlds (default all),
        their jumps and pick-ups of the last chunk cleared. Returns (pos, times, worlds)."""
        if load is None:
            raise ValueError("the verdicts need the bed's and the hooks' load on the part at "
                             "every step")
        pos = np.asarray(pos)
        times = np.broadcast_to(np.asarray(times, np.float64), pos.shape[:2])
        worlds = np.arange(len(self.code)) if worlds is None else np.asarray(worlds)
        self.jump_at[worlds] = -1
        self.pickup_at[worlds] = -1
        return pos, times, worlds

    def snapshot(self, worlds) -> dict:
        """Copies of every field of ``worlds`` (indices), for :meth:`restore`."""
        return {name: np.array(a[worlds]) for name, a in self.values().items()}

    def restore(self, worlds, snap: dict) -> None:
        """Put back the fields of ``worlds`` from a :meth:`snapshot` of them (a chunk judged
        again, as MuJoCo C does for a part released within it)."""
        for name, a in self.values().items():
            a[worlds] = snap[name]


class StepwiseTracker(Tracker):
    """The rules of the module docstring applied one step at a time: the specification of the
    verdicts, written to be read (``tracker.VerdictTracker`` is its vectorised twin, the same
    bits; the Warp kernels in ``lift_kernels`` apply the same rule in float32).

    Each step of each world still undecided: its contacts count towards the penetration; a
    NaN/Inf or runaway state is unstable; while settling, the state is the reference; after
    settling the metrics grow, the failure rules decide (:meth:`_judge`), and the early success
    rule's window takes the step (:meth:`_window`). Vectorised over the worlds only.
    """

    def update(self, times, pos, quat, vel, pen, load, worlds=None) -> None:
        """Fold in a chunk of steps: times (nstep,) or (k, nstep) s after each step, ascending
        (per world when 2-D); pos (k, nstep, 3) m; quat (k, nstep, 4) (w, x, y, z); vel
        (k, nstep, 6) (linear, angular); pen (k, nstep, 2) m or None: the step's deepest
        part-bed and part-wire penetration; load (k, nstep, 2) N: the vertical forces of the
        bed and of the hooks on the part at the step. ``worlds`` (k,) int: the worlds these
        rows are (default: all); the others are left as they are. Every given world's ``step``
        counts the chunk's steps, decided or not (as the Warp kernel counts them)."""
        pos, times, worlds = self._begin(times, pos, load, worlds)
        load = np.asarray(load)
        for s in range(pos.shape[1]):
            self.step[worlds] += 1
            live = ~self.decided()[worlds] & (self.jump_at[worlds] < 0)
            picked = self.t_pickup[worlds] >= 0
            jumped, by = self._step(worlds[live], times[live, s], pos[live, s], quat[live, s],
                                    vel[live, s], None if pen is None else pen[live, s],
                                    load[live, s])
            self.jump_at[jumped], self.jump_by[jumped] = s, by
            now = worlds[~picked & (self.t_pickup[worlds] >= 0)]
            self.pickup_at[now] = s

    def _step(self, w, t, x, q, v, pen, load):
        """One step of undecided worlds ``w``: time (k,), the part's position (k, 3),
        orientation (k, 4), velocity (k, 6), the step's penetration (k, 2) or None and the
        bed's and the hooks' loads (k, 2). Returns the worlds that jump and by how many
        steps."""
        if pen is not None:  # the contacts of every step a world enters undecided count
            self.pen_bed[w] = np.maximum(self.pen_bed[w], pen[:, 0])
            self.pen_wire[w] = np.maximum(self.pen_wire[w], pen[:, 1])
        with np.errstate(invalid="ignore", over="ignore"):
            finite = np.isfinite(x).all(1) & np.isfinite(q).all(1) & np.isfinite(v).all(1)
            speed = np.linalg.norm(np.where(finite[:, None], v[:, :3], 0.0), axis=1)
            shallow = self.pen_wire[w] <= self.rules.max_penetration_m
        ok = finite & (speed <= self.rules.max_speed_m_s) & shallow
        self._fail(w[~ok], UNSTABLE, t[~ok], np.zeros((np.count_nonzero(~ok), 2)))
        w, t, x, q, v, load = (a[ok] for a in (w, t, x, q, v, load))
        rel = x[:, 2] - (self.wire_z0[w] + self.motion.rise(t))  # height relative to the wires
        settling = t <= self.motion.settle_s
        ref = w[settling]  # the state at the end of settling is the reference
        self.ref_rel[ref], self.ref_z[ref], self.ref_quat[ref] = (
            rel[settling], x[settling, 2], q[settling])
        on = ~settling
        return self._judge(w[on], t[on], x[on], q[on], v[on], rel[on], load[on])

    def _judge(self, w, t, x, q, v, rel, load):
        """The pick-up, the metrics and the failure rules of worlds ``w`` after settling, then
        the early success rule for those still undecided. Returns the worlds that jump and by
        how much."""
        rules, motion = self.rules, self.motion
        waiting = self.t_pickup[w] < 0
        light = carried(load[:, 0], load[:, 1], self.rest_load[w], rules.pickup_share)
        self.pickup_run[w[waiting]] = np.where(light, self.pickup_run[w] + 1, 0)[waiting]
        new = waiting & (self.pickup_run[w] >= rules.pickup_steps)
        self.t_pickup[w[new]] = t[new]
        self.pickup_height[w[new]] = self.ref_rel[w[new]] - rel[new]
        picked = self.t_pickup[w] >= 0
        base = self.ref_rel[w] - self.pickup_height[w]  # rel at the pick-up (the settled one)
        slip = np.where(picked, np.maximum(base - rel, 0.0), 0.0)
        up = rel - base
        never = ~picked & (motion.rise(t) > rules.never_m)
        ang, lean, yaw = rotation_angles(q, self.ref_quat[w])
        self.max_slip[w] = np.maximum(self.max_slip[w], slip)
        self.max_tilt[w] = np.maximum(self.max_tilt[w], ang)
        self.max_lean_yaw[w] = np.maximum(self.max_lean_yaw[w], np.stack([lean, yaw], axis=1))
        self.max_spin[w] = np.maximum(self.max_spin[w],
                                      np.where(picked, np.linalg.norm(v[:, 3:6], axis=1), 0.0))
        code = np.select([up > rules.fall_m, (slip > rules.fall_m) | never, ang > rules.tilt_rad],
                         [UNSTABLE, FALL, TILT], UNDECIDED)  # thrown up, fallen, tilted
        failed = code != UNDECIDED
        self._fail(w[failed], code[failed], t[failed],
                   failure_speeds(v[failed], motion.speed(t[failed])))
        self.rise[w] = x[:, 2] - self.ref_z[w]
        if not rules.early:
            return w[:0], np.zeros(0, np.int64)
        go = ~failed
        return self._window(w[go], t[go], x[go], q[go], v[go], rel[go], slip[go], up[go],
                            ang[go], picked[go])

    def _window(self, w, t, x, q, v, rel, slip, up, ang, picked):
        """The early success rule's window of worlds ``w`` at this step: an open window takes
        the step, leaving it (to open again here) where a statistic leaves its tolerance; at
        its last step it decides the world steady, jumps it over its steady rise, or closes to
        open again here; a closed window opens where the part is picked up and clear of the
        bed and a window may start. Returns the worlds that jump and by how many steps."""
        rules, motion = self.rules, self.motion
        count = self.step[w]
        prel = np.stack([x[:, 0], x[:, 1], rel], axis=1)  # position relative to the hooks
        hook_v = np.zeros((len(w), 3))
        hook_v[:, 2] = motion.speed(t)
        vrel = np.linalg.norm(v[:, :3] - hook_v, axis=1)
        spin = np.linalg.norm(v[:, 3:6], axis=1)
        tol = rules.steady_tolerances
        was_open = self.win_n[w] >= 0
        n = self.win_n[w] + 1
        m = np.maximum(self.win_max[w], np.stack([
            np.linalg.norm(prel - self.win_pos[w], axis=1), tilt_angle(q, self.win_quat[w]),
            vrel, spin], axis=1))
        quiet = was_open & (m <= tol).all(axis=1)
        whole = quiet & (n >= rules.steady_steps)
        rate = m[:, :2] / rules.steady_window_s  # drift per second: position, rotation
        rem = motion.t_end_s - t  # the rest of the lift, s
        with np.errstate(invalid="ignore"):
            proven = whole & ((slip + rate[:, 0] * rem < rules.fall_m)
                              & (up + rate[:, 0] * rem < rules.fall_m)
                              & (ang + rate[:, 1] * rem < rules.tilt_rad))
        # the hooks' stop lies ahead of the window (or within it)
        ahead = (motion.stop_step != 0) & (count - rules.steady_steps < motion.stop_step)
        steady = proven & ~ahead
        jump = proven & ahead & (count < motion.jump_step)
        self.finish[w[steady]] = Finish.STEADY
        self.t_decided[w[steady]] = t[steady]
        kept = (quiet & ~whole) | steady  # open on; a decided world keeps its last window
        self.win_n[w[kept]], self.win_max[w[kept]] = n[kept], m[kept]
        again = ~kept & ~jump
        opens = (again & picked & (x[:, 2] - self.ref_z[w] >= rules.clear_m)
                 & motion.may_open(count, rules.steady_steps))
        shut = w[jump | (again & ~opens)]  # a closed window's state is all zeros
        self.win_n[shut], self.win_pos[shut], self.win_quat[shut], self.win_max[shut] = (
            -1, 0.0, 0.0, 0.0)
        o = w[opens]  # the step's state is the new window's sample
        self.win_n[o], self.win_pos[o], self.win_quat[o] = 0, prel[opens], q[opens]
        self.win_max[o] = np.stack([np.zeros(len(o)), np.zeros(len(o)), vrel[opens],
                                    spin[opens]], axis=1)
        return w[jump], motion.jump_step - count[jump]

    def _fail(self, w, code, t, speeds) -> None:
        """Worlds ``w`` fail with ``code`` at times ``t``, at ``speeds`` (k, 2)
        (:func:`failure_speeds`)."""
        self.code[w] = code
        self.t_fail[w] = t
        self.fail_speed[w] = speeds


def carried(bed, hooks, rest_load, share):
    """Whether the tips carry the part: the hooks' vertical load on it at least ``share`` of
    its resting load ``rest_load`` and the bed's no more than the rest (N, any shapes)."""
    return (hooks >= share * rest_load) & (bed <= (1.0 - share) * rest_load)


def failure_speeds(v, hook_speed):
    """How fast a failure came: (k, 2) the part's angular speed (rad/s) and its speed
    downwards relative to the hooks (m/s, 0 if rising faster), from its velocity ``v``
    (k, 6) (linear, angular) and the hooks' speed (k,) m/s at the failing step."""
    v = np.asarray(v, np.float64).reshape(-1, 6)
    drop = np.maximum(np.asarray(hook_speed, np.float64) - v[:, 2], 0.0)
    return np.stack([np.linalg.norm(v[:, 3:6], axis=1), drop], axis=1)


def final_verdicts(code, t_fail, rise_m, t_end_s, motion: LiftMotion, untrusted=None, steady=None,
                   t_decided=None):
    """Final verdicts of the trackers' worlds (the twin of kernel ``collect``'s).

    ``code``: the trackers' codes (``UNDECIDED`` where no failure rule fired). An untrusted
    world (overflow, deep penetration) is unstable whatever it did; an undecided world that
    was not proven steady (``steady``, decided at ``t_decided``) and did not rise by half the
    hooks' rise by ``t_end_s`` (``motion``: the ``drive.LiftMotion``) is a fall at
    ``t_end_s``; the other undecided worlds succeed.

    Returns (code, t_fail) copies.
    """
    code = np.asarray(code, np.int32).copy()
    t_fail = np.asarray(t_fail, np.float64).copy()
    rise = np.asarray(rise_m)
    bad = np.zeros(code.shape, bool) if untrusted is None else np.asarray(untrusted, bool)
    steady = np.zeros(code.shape, bool) if steady is None else np.asarray(steady, bool)
    t_stop = np.full(code.shape, float(t_end_s))
    if t_decided is not None:
        t_stop = np.where(steady, t_decided, t_stop)
    open_ = code == UNDECIDED
    t_fail[bad & open_] = t_stop[bad & open_]
    code[bad] = UNSTABLE
    with np.errstate(invalid="ignore"):
        not_lifted = ~bad & ~steady & open_ & ~(rise >= motion.min_rise_m(t_end_s))
    code[not_lifted] = FALL
    t_fail[not_lifted] = t_end_s
    code[code == UNDECIDED] = SUCCESS
    return code, t_fail


def decision_times(code, t_fail, t_end_s, steady=None, t_decided=None):
    """When each world's final verdict (``code``) was decided, s: its failure (``t_fail``),
    its early success (``t_decided`` where ``steady``), else the lift's end."""
    code = np.asarray(code)
    t = np.full(code.shape, float(t_end_s))
    if steady is not None:
        t = np.where(np.asarray(steady, bool), t_decided, t)
    return np.where(code != SUCCESS, t_fail, t)
