"""Grasp verdicts from part trajectories: the NumPy reference of the Warp kernels. Pure.

Per world and step, after the part has settled (t > settle_s):

* **fall**: the part's height relative to the mean wire height, ``rel = z_part - z_wire``, has
  dropped by more than ``fall_m`` below its value at the end of settling, beyond the initial
  gap between tip and part (``slack_m``). The paper's per-step rule bounds the per-step change
  of ``rel``; summing those changes since pick-up gives this cumulative rule, which also catches
  a slow slide that never exceeds the per-step threshold, and a part the wires never picked up.
* **tilt**: the angle of R_current R_ref^T (``tilt_angle``) exceeds the threshold; R_ref is the
  settled orientation.
* **unstable**: NaN/Inf in the state, a speed above ``max_speed_m_s``, or the part thrown up:
  ``rel`` more than ``fall_m`` *above* its settled value. Hooks rising at a steady speed can
  carry a part or drop it, never lift it faster than themselves, so that is energy the
  simulation made up (seen with over-stiff contacts), never a success. The MuJoCo C backend
  runs with MuJoCo's auto-reset off, so a blow-up stays in the state and is seen here.

The first failure decides a world: it is recorded with its time, and from then on the world is
frozen: ``max_tilt``, ``max_slip``, its penetration and its overflow bits are those up to the
failure, whatever the part does afterwards. So the backends may retire a failed world (park its
part, see kernel ``park_failed``) without changing any verdict, and a grasp that plainly fell
is reported as a fall even if the tumbling part later upsets the simulation. A world succeeds
when nothing failed and the part rose by at least half the hooks' rise.

**Early success** (``VerdictParams.steady_steps`` > 0): a world is also decided, as a success,
once it is proven steady. It must have been picked up: the part rose above its settled height by
more than the fall threshold plus the tip gap (a part left on the bed is a fall by then). From
the first such step a window of ``steady_steps`` steps opens, its first state the window's
sample. Over the window the part's position relative to the hooks (its x, y and its height
relative to the wires, ``rel``) and its orientation must stay within ``steady_drift_m`` and
``steady_rot_rad`` of the sample, and its speed relative to the hooks (``steady_speed_m_s``)
and its angular speed (``steady_spin_rad_s``) below theirs at every step; a window that leaves
a tolerance starts again at that step, with the state there as its sample (if the part is still
picked up), so a window proves the ``steady_steps`` steps after the last disturbance. At the
window's last step the drift seen over it, extrapolated at its rate over the rest of the lift
(to ``t_end_s``), must not reach the fall, thrown-up or tilt threshold; then the world is
decided there (``steady``, at ``t_decided``), else the next window starts at that step.

A part carried steadily while the wires rise a window's height is off the bed (every point of it
rose by that height), and in the hooks' frame a lift at constant speed is a hold, so from then
on nothing changes but the height, until the hooks stop at the top (``stop_step``): there the
part, moving up at the lift speed, leaves the tips and lands back on them, a jolt that can tip a
marginal grasp over. So a window proven steady while a stop lies ahead does not decide: the world
**jumps** over the steady rise instead, to ``jump_step`` (shortly before the stop): its time
advances and its part rises with the wires by the hooks' rise in between, its velocities and
everything relative to the hooks unchanged, and it is simulated through the stop until a window
in the hold proves it steady (no window opens that would straddle the stop). A decided success
is frozen like a failure: its metrics are those up to the decision, and the final rules count
it a success without the half-rise.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


class Verdict(enum.IntEnum):
    """A grasp's verdict code, the same in the Warp kernels (``kernels.lift`` derives its
    constants from this class), the NumPy twin and the MuJoCo C backend."""

    SUCCESS = 0
    """No failure. While the lift runs: not decided yet; after the final rules, a success."""
    FALL = 1
    """The part dropped below the wires by more than the fall threshold, or never rose."""
    TILT = 2
    """The part turned from its settled orientation by more than the tilt threshold."""
    UNSTABLE = 3
    """The simulation is not trustworthy for this world: NaN/Inf, runaway speed, part thrown
    above the wires, a contact or constraint buffer overflow, or penetration deeper than the
    wire is thick."""

    @property
    def label(self) -> str:
        """The verdict's name in results files and summaries ('success', 'fall', ...)."""
        return self.name.lower()


# The kernels' names for the codes: NONE reads "no failure (yet)".
NONE, FALL, TILT, UNSTABLE = Verdict.SUCCESS, Verdict.FALL, Verdict.TILT, Verdict.UNSTABLE
PARK_Z_M = 100.0  # a retired world's part is parked at rest this high, m (kernels.lift too)
JUMP_LEAD_S = 0.01  # a world jumping over its steady rise lands this long before the stop, s


def stop_steps(settle_s, lift_speed_m_s, lift_height_m, timestep_s, nstep, steady_steps):
    """(stop_step, jump_step) of ``VerdictParams``: the first step count at whose end the
    hooks are at the top, and that less the jump's lead (``JUMP_LEAD_S``, at least one step);
    (0, 0) if the hooks stop no earlier than the lift's end or the rule is off."""
    stop = int(np.ceil((settle_s + lift_height_m / lift_speed_m_s) / timestep_s - 1e-9))
    if steady_steps <= 0 or stop >= nstep:
        return 0, 0
    return stop, stop - max(1, int(round(JUMP_LEAD_S / timestep_s)))


def count_verdicts(code) -> dict:
    """Verdict label -> number of worlds with that code, every verdict present (0 if none).

    Parameters
    ----------
    code : (n,) int
        Verdict codes.
    """
    counts = np.bincount(np.asarray(code, np.int64), minlength=len(Verdict))
    return {v.label: int(counts[v]) for v in Verdict}


@dataclass(frozen=True)
class VerdictParams:
    """Thresholds of the verdicts, SI units."""

    settle_s: float
    lift_speed_m_s: float
    lift_height_m: float
    slack_m: float
    fall_m: float
    tilt_rad: float
    max_speed_m_s: float
    t_end_s: float = 0.0
    """End of the lift, s (for the early success rule's extrapolation)."""
    steady_steps: int = 0
    """Steps of the early success rule's window; 0 turns the rule off."""
    steady_window_s: float = 0.0
    """The window's length, s (``steady_steps`` x timestep)."""
    steady_drift_m: float = 0.0
    """Largest change of the position relative to the hooks over the window, m."""
    steady_rot_rad: float = 0.0
    """Largest rotation over the window, rad."""
    steady_speed_m_s: float = 0.0
    """Largest speed relative to the hooks in the window, m/s."""
    steady_spin_rad_s: float = 0.0
    """Largest angular speed in the window, rad/s."""
    timestep_s: float = 0.0
    """The physics timestep, s (step counts from times)."""
    stop_step: int = 0
    """The first step at whose end the hooks have stopped at the top, if that comes before
    the lift's end; 0: no stop ahead in the lift."""
    jump_step: int = 0
    """The step a world proven steady before the stop jumps to (``stop_step`` less a lead)."""

    @property
    def early(self) -> bool:
        """Whether the early success rule is on."""
        return self.steady_steps > 0

    @property
    def pickup_m(self) -> float:
        """Rise above the settled height from which a part counts as picked up, m."""
        return self.fall_m + self.slack_m


def wire_rise(t, vp: VerdictParams):
    """Hook rise above the start height at time t (s), m: 0 while settling, then v t, capped."""
    return np.clip(vp.lift_speed_m_s * (np.asarray(t) - vp.settle_s), 0.0, vp.lift_height_m)


def may_open(count, vp: VerdictParams):
    """Whether a window may start at step count ``count``: one that would straddle the hooks'
    stop (ending after ``jump_step``, starting before ``stop_step``) could neither decide nor
    jump."""
    c = np.asarray(count)
    return (vp.stop_step == 0) | (c >= vp.stop_step) | (c + vp.steady_steps < vp.jump_step)


def jump_state(qpos_z, t_s, by: int, vp: VerdictParams):
    """A world's part height (m) and time (s) after jumping ``by`` steps over its steady
    rise from height ``qpos_z`` at time ``t_s``: the part rises with the wires."""
    t1 = t_s + by * vp.timestep_s
    return qpos_z + float(wire_rise(t1, vp) - wire_rise(t_s, vp)), t1


def wire_speed(t, vp: VerdictParams):
    """Hook speed at time t (s), m/s: the lift speed while the hooks rise, else 0."""
    rise = vp.lift_speed_m_s * (np.asarray(t) - vp.settle_s)
    return np.where((rise > 0.0) & (rise < vp.lift_height_m), vp.lift_speed_m_s, 0.0)


def tilt_angle(q, q_ref):
    """Angle (rad) of R(q) R(q_ref)^T; q, q_ref (..., 4) unit quats (w, x, y, z).

    The relative rotation q q_ref^-1 has scalar part w = <q, q_ref> and vector part
    u = w_ref v - w v_ref - v x v_ref, and angle = 2 atan2(|u|, |w|): accurate for small
    angles too (an arccos of the trace loses them below ~0.02 degree in float32, where the
    early success rule's rotation tolerance lies).
    """
    q, q_ref = np.asarray(q, np.float64), np.asarray(q_ref, np.float64)
    w0, x0, y0, z0 = (q[..., i] for i in range(4))
    w1, x1, y1, z1 = (q_ref[..., i] for i in range(4))
    w = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
    ux = w1 * x0 - w0 * x1 - (y0 * z1 - z0 * y1)
    uy = w1 * y0 - w0 * y1 - (z0 * x1 - x0 * z1)
    uz = w1 * z0 - w0 * z1 - (x0 * y1 - y0 * x1)
    return 2.0 * np.arctan2(np.sqrt(ux * ux + uy * uy + uz * uz), np.abs(w))


def lean_yaw(q, q_ref):
    """The rotation R(q) R(q_ref)^T split about the vertical: (lean, yaw), rad, each (...,).

    ``lean`` is how far it tips the vertical (the angle between R e_z and e_z: a level part's
    tilt off level), ``yaw`` its turn about the vertical (the twist of a swing-twist split of
    the relative quaternion about world z). The paper's total rotation (:func:`tilt_angle`,
    the tilt verdict) is at most their sum; a part turned on level tips is all yaw.
    """
    q, q_ref = np.asarray(q, np.float64), np.asarray(q_ref, np.float64)
    w0, x0, y0, z0 = (q[..., i] for i in range(4))
    w1, x1, y1, z1 = (q_ref[..., i] for i in range(4))
    w = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
    ux = w1 * x0 - w0 * x1 - (y0 * z1 - z0 * y1)
    uy = w1 * y0 - w0 * y1 - (z0 * x1 - x0 * z1)
    uz = w1 * z0 - w0 * z1 - (x0 * y1 - y0 * x1)
    lean = 2.0 * np.arctan2(np.sqrt(ux * ux + uy * uy), np.sqrt(w * w + uz * uz))
    return lean, 2.0 * np.arctan2(np.abs(uz), np.abs(w))


class VerdictTracker:
    """Streaming verdicts over chunks of steps (the NumPy twin of kernel ``verdict_step``).

    Parameters
    ----------
    nworld : int
    vp : VerdictParams
    wire_z0 : (nworld,) float
        Mean wire height at the start, m.

    Attributes
    ----------
    code : (nworld,) int32
        Failure code (``NONE``: no failure so far).
    max_lean_yaw : (nworld, 2) float
        Largest lean and yaw (:func:`lean_yaw`) since settling, rad, up to the decision.
    steady : (nworld,) bool
        Decided a success by the early success rule (frozen from then on).
    t_fail, t_decided : (nworld,) float
        Time of the failure, of the early success decision, s.
    win_n : (nworld,) int
        Steps of the early success rule's open window since its sample (-1: no window open).
    win_pos, win_q : (nworld, 3), (nworld, 4) float
        The window's sample: position relative to the hooks (x, y, height relative to the
        wires; m) and orientation.
    win_max : (nworld, 4) float
        Largest change of that position (m), rotation (rad), speed relative to the hooks (m/s)
        and angular speed (rad/s) in the window so far.
    jump_at, jump_by : (nworld,) int
        After ``update``: the chunk step (index along its step axis) at which a world jumped
        over its steady rise (-1: none), and by how many steps; the chunk's later steps of that
        world are not judged, and the backend continues it from its state at that step, moved
        by :func:`jump_state`.
    """

    STATE = ("code", "t_fail", "max_tilt", "max_slip", "max_lean_yaw", "ref_rel", "ref_z",
             "ref_q", "rise", "pen_bed", "pen_wire", "steady", "t_decided", "win_n", "win_pos",
             "win_q", "win_max")

    def __init__(self, nworld: int, vp: VerdictParams, wire_z0):
        self.vp = vp
        self.wire_z0 = np.asarray(wire_z0, np.float64)
        self.code = np.zeros(nworld, np.int32)
        self.t_fail = np.zeros(nworld)
        self.max_tilt = np.zeros(nworld)
        self.max_slip = np.zeros(nworld)
        self.max_lean_yaw = np.zeros((nworld, 2))
        self.ref_rel = np.zeros(nworld)
        self.ref_z = np.zeros(nworld)
        self.ref_q = np.tile([1.0, 0.0, 0.0, 0.0], (nworld, 1))
        self.rise = np.zeros(nworld)
        self.pen_bed = np.zeros(nworld)
        self.pen_wire = np.zeros(nworld)
        self.steady = np.zeros(nworld, bool)
        self.t_decided = np.zeros(nworld)
        self.win_n = np.full(nworld, -1, np.int64)
        self.win_pos = np.zeros((nworld, 3))
        self.win_q = np.zeros((nworld, 4))  # a closed window's state is all zeros
        self.win_max = np.zeros((nworld, 4))
        self.jump_at = np.full(nworld, -1, np.int64)
        self.jump_by = np.zeros(nworld, np.int64)

    def update(self, times, pos, quat, vel, pen=None, worlds=None) -> None:
        """Fold in a chunk: times (nstep,) or (k, nstep) s after each step, ascending (per
        world when 2-D); pos (k, nstep, 3) m; quat (k, nstep, 4) (w, x, y, z); vel
        (k, nstep, 6) (linear, angular); pen (k, nstep, 2) m, optional: the step's deepest
        part-bed and part-wire penetration (kernel ``max_penetration``: counted up to and
        including the step a world is decided in). ``worlds`` (k,) int: the tracker's worlds
        these rows are (default: all, k = nworld); the others are left as they are.

        Vectorised over the chunk's steps (the step-by-step rules of the module docstring, the
        same bits as applying them one step at a time): the settling steps set the reference,
        then each world's first failing step decides it and bounds its metrics. The early
        success rule's window runs step by step, vectorised over the worlds.
        """
        pos = np.asarray(pos)
        k, n = pos.shape[:2]
        times = np.broadcast_to(np.asarray(times, np.float64), (k, n))
        worlds = np.arange(len(self.code)) if worlds is None else np.asarray(worlds)
        self.jump_at[worlds] = -1
        nset = np.count_nonzero(times <= self.vp.settle_s, axis=1)
        for ks in np.unique(nset):  # worlds whose settling ends at the same step of the chunk
            g = np.flatnonzero(nset == ks)
            for sl, settling in ((slice(0, ks), True), (slice(ks, n), False)):
                if sl.stop > sl.start:
                    self._segment(times[g, sl], pos[g, sl], quat[g, sl], vel[g, sl],
                                  None if pen is None else pen[g, sl], settling, worlds[g],
                                  sl.start)

    def _segment(self, times, pos, quat, vel, pen, settling: bool, worlds, offset) -> None:
        vp = self.vp
        n = pos.shape[1]
        r = np.flatnonzero((self.code[worlds] == NONE) & ~self.steady[worlds]  # not frozen
                           & (self.jump_at[worlds] < 0))  # nor jumped earlier in the chunk
        if len(r) == 0:
            return
        w = worlds[r]
        times, pos, quat, vel = times[r], pos[r], quat[r], vel[r]
        with np.errstate(invalid="ignore", over="ignore"):
            finite = (np.isfinite(pos).all(2) & np.isfinite(quat).all(2)
                      & np.isfinite(vel).all(2))
            speed = np.linalg.norm(np.where(finite[..., None], vel[..., :3], 0.0), axis=2)
        ok = finite & (speed <= vp.max_speed_m_s)
        z = np.where(ok, pos[..., 2], 0.0)
        rel = z - (self.wire_z0[w, None] + wire_rise(times, vp))
        rows = np.arange(len(w))
        if settling:
            fails = ~ok
        else:
            ref_rel, ref_q = self.ref_rel[w], self.ref_q[w]
            slip = np.maximum(ref_rel[:, None] - rel - vp.slack_m, 0.0)
            ang = tilt_angle(np.where(ok[..., None], quat, ref_q[:, None]), ref_q[:, None])
            thrown = ok & (rel - ref_rel[:, None] > vp.fall_m)
            fell = ok & (slip > vp.fall_m)
            tilted = ok & (ang > vp.tilt_rad)
            fails = ~ok | thrown | fell | tilted
        failed = fails.any(axis=1)
        first = np.where(failed, fails.argmax(axis=1), n)  # the failing step, n if none
        # the steps the early success rule decides, or jumps at (n if none)
        dec = jmp = np.full(len(w), n)
        if not settling and vp.early:
            prel = np.concatenate([np.where(ok[..., None], pos[..., :2], 0.0), rel[..., None]],
                                  axis=2)  # position relative to the hooks
            dec, jmp, by = self._windows(w, times, z, rel, prel, quat, vel, ok, slip, ang,
                                         first)
            jumped = jmp < n
            self.jump_at[w[jumped]] = jmp[jumped] + offset
            self.jump_by[w[jumped]] = by[jumped]
        steady = dec < first
        failed &= ~steady
        stop = np.minimum(np.minimum(first, dec), jmp)  # the deciding step, n if none
        fi = np.minimum(stop, n - 1)
        # the last step judged good: the deciding one too, unless the state itself was bad
        last = np.where(failed & ~ok[rows, fi], stop - 1, fi)
        upto = np.arange(n)[None, :] <= last[:, None]  # good steps up to the decision
        if pen is not None:  # every step the world entered undecided, the deciding one too
            seen = np.arange(n)[None, :] <= fi[:, None]
            pen = pen[r]
            self.pen_bed[w] = np.maximum(self.pen_bed[w], np.where(seen, pen[..., 0],
                                                                    -np.inf).max(axis=1))
            self.pen_wire[w] = np.maximum(self.pen_wire[w], np.where(seen, pen[..., 1],
                                                                      -np.inf).max(axis=1))
        has = last >= 0
        lg = np.maximum(last, 0)
        if settling:
            code = np.full(len(w), UNSTABLE, np.int32)
            self.ref_rel[w[has]] = rel[rows, lg][has]
            self.ref_z[w[has]] = z[rows, lg][has]
            self.ref_q[w[has]] = quat[rows, lg][has]
        else:
            self.max_slip[w] = np.maximum(self.max_slip[w],
                                          np.where(upto, slip, -np.inf).max(axis=1))
            self.max_tilt[w] = np.maximum(self.max_tilt[w],
                                          np.where(upto, ang, -np.inf).max(axis=1))
            lean, yaw = lean_yaw(np.where(ok[..., None], quat, ref_q[:, None]), ref_q[:, None])
            for i, a in enumerate((lean, yaw)):
                self.max_lean_yaw[w, i] = np.maximum(self.max_lean_yaw[w, i],
                                                     np.where(upto, a, -np.inf).max(axis=1))
            self.rise[w[has]] = z[rows, lg][has] - self.ref_z[w[has]]
            code = np.select([~ok[rows, fi], thrown[rows, fi], fell[rows, fi]],
                             [UNSTABLE, UNSTABLE, FALL], TILT).astype(np.int32)
        self.code[w[failed]] = code[failed]
        self.t_fail[w[failed]] = times[rows[failed], first[failed]]
        self.steady[w[steady]] = True
        self.t_decided[w[steady]] = times[rows[steady], dec[steady]]

    def _windows(self, w, times, z, rel, prel, quat, vel, ok, slip, ang, first):
        """The early success rule's windows over a chunk (a world's steps from its failing
        step ``first`` on are not seen). Updates the window state; returns per world the
        deciding step and the jumping step (n if none) and the steps jumped.

        Event by event rather than step by step, vectorised over the worlds and the chunk's
        steps: each round takes every world to its next event (its window opens, leaves a
        tolerance or completes; or the chunk ends), with the bits of the kernel's step-by-step
        rule. A window opened where the speeds are out of tolerance leaves it at the next step
        and opens again there: so after such steps the window that can last opens at the first
        step where the part may be judged and its speeds are in tolerance.
        """
        vp = self.vp
        k, n = z.shape
        hook_v = np.zeros(vel.shape[:2] + (3,))
        hook_v[..., 2] = wire_speed(times, vp)
        good = ok[..., None]
        c = _Chunk(
            times=times, count=np.rint(times / vp.timestep_s).astype(np.int64),  # steps done
            prel=prel, quat=quat, slip=slip, up=rel - self.ref_rel[w, None], ang=ang,
            vrel=np.linalg.norm(np.where(good, vel[..., :3] - hook_v, 0.0), axis=2),
            spin=np.linalg.norm(np.where(good, vel[..., 3:6], 0.0), axis=2),
            lifted=ok & (z - self.ref_z[w, None] >= vp.pickup_m), limit=np.minimum(first, n))
        c.can_open = c.lifted & may_open(c.count, vp)
        tol = c.tol = np.array([vp.steady_drift_m, vp.steady_rot_rad, vp.steady_speed_m_s,
                                vp.steady_spin_rad_s])
        c.good_open = c.can_open & (c.vrel <= tol[2]) & (c.spin <= tol[3])
        st = _Windows(self.win_n[w].copy(), self.win_pos[w].copy(), self.win_q[w].copy(),
                      self.win_max[w].copy(), n)
        st.skip_to_last_bad_speed(c, vp)
        while True:
            live = st.live(c.limit)
            closed = np.flatnonzero(live & (st.wn < 0))
            if len(closed):
                st.open(closed, c)
            opened = np.flatnonzero(st.live(c.limit) & (st.wn >= 0))
            if not len(opened) and not len(closed):
                break
            if len(opened):
                st.advance(opened, c, vp)
        closed = st.wn < 0  # a closed window's state is all zeros (as the kernel keeps it)
        st.wpos[closed], st.wq[closed], st.wmax[closed] = 0.0, 0.0, 0.0
        self.win_n[w], self.win_pos[w], self.win_q[w], self.win_max[w] = (
            st.wn, st.wpos, st.wq, st.wmax)
        return st.dec, st.jmp, st.by

    def load(self, live) -> None:
        """Continue from another backend's verdict state (a ``types.LiveState`` of
        undecided worlds, in this tracker's world order)."""
        for name in ("t_fail", "max_tilt", "max_slip", "ref_rel", "ref_z", "rise", "pen_bed",
                     "pen_wire"):
            getattr(self, name)[:] = getattr(live, name)
        self.win_pos[:] = live.win_pos
        self.max_lean_yaw[:] = live.max_lean_yaw
        self.ref_q[:] = live.ref_quat
        self.win_n[:] = live.win_n
        self.win_q[:] = live.win_quat
        self.win_max[:] = live.win_max
        self.code[:] = NONE
        self.steady[:] = False

    def decided(self):
        """(nworld,) bool: worlds whose verdict is decided (frozen from here on): failed, or
        proven a success by the early success rule."""
        return (self.code != NONE) | self.steady


class _Chunk:
    """A chunk's per-step arrays (k, n) for the early success rule's windows (``_Windows``)."""

    def __init__(self, **arrays):
        self.__dict__.update(arrays)


class _Windows:
    """The early success rule's window state of k worlds over a chunk of n steps, advanced
    event by event (``VerdictTracker._windows``): ``wn``, ``wpos``, ``wq``, ``wmax`` as the
    tracker's, ``cur`` each world's next step to judge, ``dec`` / ``jmp`` the step it was
    decided / jumped at (n: none) and ``by`` the steps jumped."""

    def __init__(self, wn, wpos, wq, wmax, n):
        k = len(wn)
        self.wn, self.wpos, self.wq, self.wmax, self.n = wn, wpos, wq, wmax, n
        self.cur = np.zeros(k, np.int64)
        self.dec = np.full(k, n)
        self.jmp = np.full(k, n)
        self.by = np.zeros(k, np.int64)

    def skip_to_last_bad_speed(self, c: _Chunk, vp: VerdictParams) -> None:
        """Start each world at its chunk's last step with a speed out of tolerance, closed: any
        window open there leaves its tolerance there, so what went before cannot matter, unless
        a window could complete before it (``steady_steps`` + 1 steps in a row with the speeds
        in tolerance, or fewer for the window open at the chunk's start)."""
        steps = np.arange(self.n)[None, :]
        bad = (steps < c.limit[:, None]) & ~((c.vrel <= c.tol[2]) & (c.spin <= c.tol[3]))
        has = bad.any(axis=1)
        b = self.n - 1 - np.argmax(bad[:, ::-1], axis=1)
        # the run of good steps up to each step (from the step after the last bad one)
        run = steps - np.maximum.accumulate(np.where(bad, steps, -1), axis=1)
        longest = np.where(~bad & (steps < b[:, None]), run, 0).max(axis=1)
        first_bad = np.argmax(bad, axis=1)
        carried = (self.wn >= 0) & (vp.steady_steps - self.wn <= first_bad)
        skip = has & (longest <= vp.steady_steps) & ~carried
        self.cur[skip] = b[skip]
        self.wn[skip] = -1

    def live(self, limit):
        """Worlds with steps left to judge in the chunk (not decided, not jumped)."""
        return (self.cur < limit) & (self.dec == self.n) & (self.jmp == self.n)

    def open(self, rows, c: _Chunk) -> None:
        """Open the windows of worlds ``rows`` (closed) at their first step from ``cur`` where
        the part may be judged and its speeds are in tolerance; if there is none, a window
        opened at the chunk's last step stays open into the next chunk (it is judged there),
        else the window stays closed to the chunk's end."""
        steps = np.arange(self.n)[None, :]
        span = (steps >= self.cur[rows, None]) & (steps < c.limit[rows, None])
        g = span & c.good_open[rows]
        has = g.any(axis=1)
        o = np.argmax(g, axis=1)
        at = rows[has]
        self._start(at, o[has], c)
        self.cur[at] = o[has] + 1
        rest = rows[~has]
        last = span[~has] & c.can_open[rest]
        ends = last[:, -1] & (c.limit[rest] == self.n)  # opens at the last step
        self._start(rest[ends], np.full(int(ends.sum()), self.n - 1), c)
        self.cur[rest] = c.limit[rest]

    def _start(self, rows, at, c: _Chunk) -> None:
        self.wn[rows] = 0
        self.wpos[rows] = c.prel[rows, at]
        self.wq[rows] = c.quat[rows, at]
        self.wmax[rows] = np.stack([np.zeros(len(rows)), np.zeros(len(rows)),
                                    c.vrel[rows, at], c.spin[rows, at]], axis=1)

    def advance(self, rows, c: _Chunk, vp: VerdictParams) -> None:
        """Run the open windows of worlds ``rows`` to their next event: the first step at which
        a statistic leaves its tolerance (the window closes there, to open again) or the
        window completes (decided, jumping, or closed to open again); else to the chunk's end
        or the world's failing step."""
        c0 = int(self.cur[rows].min())  # the steps from here on (columns j - c0)
        steps = np.arange(c0, self.n)[None, :]
        cur, limit = self.cur[rows, None], c.limit[rows, None]
        span = (steps >= cur) & (steps < limit)
        q = c.quat[rows, c0:]
        dev = np.stack([np.linalg.norm(c.prel[rows, c0:] - self.wpos[rows, None], axis=2),
                        tilt_angle(q, self.wq[rows, None]), c.vrel[rows, c0:],
                        c.spin[rows, c0:]], axis=2)
        run = np.maximum(self.wmax[rows, None], np.maximum.accumulate(
            np.where(span[..., None], dev, 0.0), axis=1))  # (r, n - c0, 4) maxima so far
        wn = self.wn[rows, None] + (steps - cur + 1)
        out = span & (run > c.tol).any(axis=2)
        whole = span & ~out & (wn >= vp.steady_steps)
        ev = out | whole
        has = ev.any(axis=1)
        e = np.where(has, np.argmax(ev, axis=1), np.maximum(limit[:, 0] - 1 - c0, 0))
        r = np.arange(len(rows))
        moved = has | (limit[:, 0] > cur[:, 0])
        self.wmax[rows] = np.where(moved[:, None], run[r, e], self.wmax[rows])
        self.wn[rows] = np.where(moved, wn[r, e], self.wn[rows])
        self.cur[rows] = np.where(has, e + c0, limit[:, 0])
        judged = has & whole[r, e]
        self._judge(rows[judged], e[judged] + c0, c, vp)
        self.wn[rows[has & out[r, e]]] = -1  # left a tolerance: opens again from here

    def _judge(self, rows, e, c: _Chunk, vp: VerdictParams) -> None:
        """Windows of ``rows`` complete at steps ``e``: decide, jump, or close to open again."""
        m = self.wmax[rows]
        rate = m[:, :2] / vp.steady_window_s  # drift per second: position, rotation
        rem = vp.t_end_s - c.times[rows, e]
        with np.errstate(invalid="ignore"):
            proven = ((c.slip[rows, e] + rate[:, 0] * rem < vp.fall_m)
                      & (c.up[rows, e] + rate[:, 0] * rem < vp.fall_m)
                      & (c.ang[rows, e] + rate[:, 1] * rem < vp.tilt_rad))
        cnt = c.count[rows, e]
        # decide unless the hooks' stop lies ahead of the window (or within it)
        done = proven & ((vp.stop_step == 0) | (cnt - vp.steady_steps >= vp.stop_step))
        leap = proven & ~done & (cnt < vp.jump_step)  # jump over the steady rise
        self.dec[rows[done]] = e[done]
        self.jmp[rows[leap]] = e[leap]
        self.by[rows[leap]] = vp.jump_step - cnt[leap]
        self.wn[rows[~done]] = -1


def final_verdicts(code, t_fail, rise_m, t_end_s, vp: VerdictParams, untrusted=None,
                   steady=None, t_decided=None):
    """Final verdicts (the twin of kernel ``finalize``).

    An untrusted world (overflow, deep penetration) is unstable whatever it did; a world that
    never failed, was not proven steady (``steady``, decided at ``t_decided``) and did not
    rise by half the hooks' rise is a fall at ``t_end_s``.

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
    t_fail[bad & (code == NONE)] = t_stop[bad & (code == NONE)]
    code[bad] = UNSTABLE
    with np.errstate(invalid="ignore"):
        not_lifted = ~bad & ~steady & (code == NONE) & ~(rise >= min_rise_m(t_end_s, vp))
    code[not_lifted] = FALL
    t_fail[not_lifted] = t_end_s
    return code, t_fail


def decision_times(code, t_fail, t_end_s, steady=None, t_decided=None):
    """When each world's final verdict was decided, s: its failure (``t_fail`` of a final
    failure code), its early success (``t_decided`` where ``steady``), else the lift's end."""
    code = np.asarray(code)
    t = np.full(code.shape, float(t_end_s))
    if steady is not None:
        t = np.where(np.asarray(steady, bool), t_decided, t)
    return np.where(code != NONE, t_fail, t)


def min_rise_m(t_end_s, vp: VerdictParams) -> float:
    """Least part rise that counts as 'rose with the wires': half the hooks' rise, m."""
    return 0.5 * float(wire_rise(t_end_s, vp))
