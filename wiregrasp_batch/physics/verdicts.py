"""Grasp verdicts from part trajectories: the NumPy reference of the Warp kernels. Pure.

Per world and step, after the part has settled (t > settle_s):

* **fall**: the part's height relative to the mean wire height, ``rel = z_part - z_wire``, has
  dropped by more than ``fall_m`` below its value at the end of settling, beyond the initial
  gap between tip and part (``slack_m``). The paper's per-step rule bounds the per-step change
  of ``rel``; summing those changes since pick-up gives this cumulative rule, which also catches
  a slow slide that never exceeds the per-step threshold, and a part the wires never picked up.
* **tilt**: the angle of R_current R_ref^T, from its trace, exceeds the threshold; R_ref is the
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


def wire_rise(t, vp: VerdictParams):
    """Hook rise above the start height at time t (s), m: 0 while settling, then v t, capped."""
    return np.clip(vp.lift_speed_m_s * (np.asarray(t) - vp.settle_s), 0.0, vp.lift_height_m)


def tilt_angle(q, q_ref):
    """Angle (rad) of R(q) R(q_ref)^T from its trace; q, q_ref (..., 4) unit quats (w, x, y, z).

    trace(R_rel) = 4 w_rel^2 - 1 with w_rel = <q, q_ref>, so angle = acos((trace - 1) / 2).
    """
    w = np.sum(np.asarray(q) * np.asarray(q_ref), axis=-1)
    tr = 4.0 * w * w - 1.0
    return np.arccos(np.clip(0.5 * (tr - 1.0), -1.0, 1.0))


class VerdictTracker:
    """Streaming verdicts over chunks of steps (the NumPy twin of kernel ``verdict_step``).

    Parameters
    ----------
    nworld : int
    vp : VerdictParams
    wire_z0 : (nworld,) float
        Mean wire height at the start, m.
    """

    def __init__(self, nworld: int, vp: VerdictParams, wire_z0):
        self.vp = vp
        self.wire_z0 = np.asarray(wire_z0, np.float64)
        self.code = np.zeros(nworld, np.int32)
        self.t_fail = np.zeros(nworld)
        self.max_tilt = np.zeros(nworld)
        self.max_slip = np.zeros(nworld)
        self.ref_rel = np.zeros(nworld)
        self.ref_z = np.zeros(nworld)
        self.ref_q = np.tile([1.0, 0.0, 0.0, 0.0], (nworld, 1))
        self.rise = np.zeros(nworld)
        self.pen_bed = np.zeros(nworld)
        self.pen_wire = np.zeros(nworld)

    def update(self, times, pos, quat, vel, pen=None, worlds=None) -> None:
        """Fold in a chunk: times (nstep,) s after each step, ascending; pos (k, nstep, 3)
        m; quat (k, nstep, 4) (w, x, y, z); vel (k, nstep, 6) (linear, angular);
        pen (k, nstep, 2) m, optional: the step's deepest part-bed and part-wire
        penetration (kernel ``max_penetration``: counted up to and including the step a world
        fails in). ``worlds`` (k,) int: the tracker's worlds these rows are (default: all,
        k = nworld); the others are left as they are.

        Vectorised over the chunk's steps (the step-by-step rules of the module docstring, the
        same bits as applying them one step at a time): the settling steps set the reference,
        then each world's first failing step decides it and bounds its metrics.
        """
        times = np.asarray(times, np.float64)
        worlds = np.arange(len(self.code)) if worlds is None else np.asarray(worlds)
        k = int(np.count_nonzero(times <= self.vp.settle_s))
        parts = [(slice(0, k), True), (slice(k, len(times)), False)]
        for sl, settling in parts:
            if sl.stop > sl.start:
                self._segment(times[sl], pos[:, sl], quat[:, sl], vel[:, sl],
                              None if pen is None else pen[:, sl], settling, worlds)

    def _segment(self, times, pos, quat, vel, pen, settling: bool, worlds) -> None:
        vp = self.vp
        n = pos.shape[1]
        r = np.flatnonzero(self.code[worlds] == NONE)  # decided worlds are frozen
        if len(r) == 0:
            return
        w = worlds[r]
        pos, quat, vel = pos[r], quat[r], vel[r]
        with np.errstate(invalid="ignore", over="ignore"):
            finite = (np.isfinite(pos).all(2) & np.isfinite(quat).all(2)
                      & np.isfinite(vel).all(2))
            speed = np.linalg.norm(np.where(finite[..., None], vel[..., :3], 0.0), axis=2)
        ok = finite & (speed <= vp.max_speed_m_s)
        z = np.where(ok, pos[..., 2], 0.0)
        rel = z - (self.wire_z0[w, None] + wire_rise(times, vp)[None, :])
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
        first = np.where(failed, fails.argmax(axis=1), n)  # the deciding step, n if none
        rows = np.arange(len(w))
        fi = np.minimum(first, n - 1)
        # the last step judged good: the failing one too, unless the state itself was bad
        last = np.where(failed & ~ok[rows, fi], first - 1, fi)
        upto = np.arange(n)[None, :] <= last[:, None]  # good steps up to the decision
        if pen is not None:  # every step the world entered undecided, the failing one too
            seen = np.arange(n)[None, :] <= fi[:, None]
            self.pen_bed[w] = np.maximum(self.pen_bed[w], np.where(seen, pen[r, :, 0],
                                                                    -np.inf).max(axis=1))
            self.pen_wire[w] = np.maximum(self.pen_wire[w], np.where(seen, pen[r, :, 1],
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
            self.rise[w[has]] = z[rows, lg][has] - self.ref_z[w[has]]
            code = np.select([~ok[rows, fi], thrown[rows, fi], fell[rows, fi]],
                             [UNSTABLE, UNSTABLE, FALL], TILT).astype(np.int32)
        self.code[w[failed]] = code[failed]
        self.t_fail[w[failed]] = times[first[failed]]

    def load(self, live) -> None:
        """Continue from another backend's verdict state (a ``types.LiveState`` of
        undecided worlds, in this tracker's world order)."""
        for name in ("t_fail", "max_tilt", "max_slip", "ref_rel", "ref_z", "rise", "pen_bed",
                     "pen_wire"):
            getattr(self, name)[:] = getattr(live, name)
        self.ref_q[:] = live.ref_quat
        self.code[:] = NONE

    def decided(self):
        """(nworld,) bool: worlds whose verdict is decided (frozen from here on)."""
        return self.code != NONE


def final_verdicts(code, t_fail, rise_m, t_end_s, vp: VerdictParams, untrusted=None):
    """Final verdicts (the twin of kernel ``finalize``).

    An untrusted world (overflow, deep penetration) is unstable whatever it did; a world that
    never failed but did not rise by half the hooks' rise is a fall at ``t_end_s``.

    Returns (code, t_fail) copies.
    """
    code = np.asarray(code, np.int32).copy()
    t_fail = np.asarray(t_fail, np.float64).copy()
    rise = np.asarray(rise_m)
    bad = np.zeros(code.shape, bool) if untrusted is None else np.asarray(untrusted, bool)
    t_fail[bad & (code == NONE)] = t_end_s
    code[bad] = UNSTABLE
    with np.errstate(invalid="ignore"):
        not_lifted = ~bad & (code == NONE) & ~(rise >= min_rise_m(t_end_s, vp))
    code[not_lifted] = FALL
    t_fail[not_lifted] = t_end_s
    return code, t_fail


def min_rise_m(t_end_s, vp: VerdictParams) -> float:
    """Least part rise that counts as 'rose with the wires': half the hooks' rise, m."""
    return 0.5 * float(wire_rise(t_end_s, vp))
