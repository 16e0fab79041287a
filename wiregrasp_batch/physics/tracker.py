"""The verdict rules of ``verdicts.py`` vectorised over a chunk of steps: the NumPy twin that
the MuJoCo C backend judges its rollouts with. Pure.

``VerdictTracker.update`` gives the bits of ``verdicts.StepwiseTracker.update`` (the rules one
step at a time, the specification; tests/test_verdicts.py and tests/test_early_decision.py
check it in any chunking) at a fraction of its cost: each world's first failing step is found
over the whole chunk at once, and the early success rule's windows run event by event
(:class:`_Windows`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.physics.codes import Finish
from wiregrasp_batch.physics.drive import LiftMotion
from wiregrasp_batch.physics.verdicts import (
    FALL,
    TILT,
    UNSTABLE,
    Tracker,
    VerdictRules,
    carried,
    failure_speeds,
    rotation_angles,
    tilt_angle,
)


class VerdictTracker(Tracker):
    """Streaming verdicts over chunks of steps, vectorised (the twin of
    ``verdicts.StepwiseTracker``; parameters and attributes as ``verdicts.Tracker``)."""

    def update(self, times, pos, quat, vel, pen, load, worlds=None) -> None:
        """Fold in a chunk: times (nstep,) or (k, nstep) s after each step, ascending (per
        world when 2-D); pos (k, nstep, 3) m; quat (k, nstep, 4) (w, x, y, z); vel
        (k, nstep, 6) (linear, angular); pen (k, nstep, 2) m or None: the step's deepest
        part-bed and part-wire penetration (kernel ``max_penetration``: counted up to and
        including the step a world is decided in); load (k, nstep, 2) N: the vertical forces of
        the bed and of the hooks on the part at each step. ``worlds`` (k,) int: the tracker's
        worlds these rows are (default: all, k = nworld); the others are left as they are.
        Every given world's ``step`` counts the chunk's steps, decided or not.

        Vectorised over the chunk's steps (the rules of ``verdicts.py``, the same bits as
        applying them one step at a time): the settling steps set the reference, then each
        world's first failing step decides it and bounds its metrics. The early success rule's
        windows run event by event (:class:`_Windows`), vectorised over the worlds.
        """
        pos, times, worlds = self._begin(times, pos, load, worlds)
        load = np.asarray(load, np.float64)
        n = pos.shape[1]
        self.step[worlds] += n
        nset = np.count_nonzero(times <= self.motion.settle_s, axis=1)
        for ks in np.unique(nset):  # worlds whose settling ends at the same step of the chunk
            g = np.flatnonzero(nset == ks)
            for sl, settling in ((slice(0, ks), True), (slice(ks, n), False)):
                if sl.stop > sl.start:
                    self._segment(times[g, sl], pos[g, sl], quat[g, sl], vel[g, sl],
                                  None if pen is None else pen[g, sl], load[g, sl], settling,
                                  worlds[g], sl.start)

    def _segment(self, times, pos, quat, vel, pen, load, settling: bool, worlds,
                 offset) -> None:
        rules, motion = self.rules, self.motion
        n = pos.shape[1]
        r = np.flatnonzero(~self.decided()[worlds]  # not frozen
                           & (self.jump_at[worlds] < 0))  # nor jumped earlier in the chunk
        if len(r) == 0:
            return
        w = worlds[r]
        times, pos, quat, vel, load = times[r], pos[r], quat[r], vel[r], load[r]
        with np.errstate(invalid="ignore", over="ignore"):
            finite = (np.isfinite(pos).all(2) & np.isfinite(quat).all(2)
                      & np.isfinite(vel).all(2))
            speed = np.linalg.norm(np.where(finite[..., None], vel[..., :3], 0.0), axis=2)
        ok = finite & (speed <= rules.max_speed_m_s)
        # sunk deeper into a wire than a trusted lift may (the deepest so far, NaN sticking)
        if pen is not None:
            deepest = np.maximum.accumulate(np.concatenate(
                [self.pen_wire[w, None], pen[r][..., 1]], axis=1), axis=1)[:, 1:]
            with np.errstate(invalid="ignore"):
                bad = ~ok | ~(deepest <= rules.max_penetration_m)
        else:
            with np.errstate(invalid="ignore"):
                bad = ~ok | ~(self.pen_wire[w, None] <= rules.max_penetration_m)
        z = np.where(ok, pos[..., 2], 0.0)
        rel = z - (self.wire_z0[w, None] + motion.rise(times))
        rows = np.arange(len(w))
        if settling:
            fails = bad
        else:
            ref_rel, ref_q = self.ref_rel[w], self.ref_quat[w]
            picked, height, pick, run = self._pickup(w, rel, load, ok)
            base = ref_rel[:, None] - height  # rel at the pick-up (before it: the settled one)
            slip = np.where(picked, np.maximum(base - rel, 0.0), 0.0)
            up = rel - base
            never = ~picked & (motion.rise(times) > rules.never_m)
            ang, lean, yaw = rotation_angles(np.where(ok[..., None], quat, ref_q[:, None]),
                                             ref_q[:, None])
            thrown = ok & (up > rules.fall_m)
            fell = ok & ((slip > rules.fall_m) | never)
            tilted = ok & (ang > rules.tilt_rad)
            fails = bad | thrown | fell | tilted
        failed = fails.any(axis=1)
        first = np.where(failed, fails.argmax(axis=1), n)  # the failing step, n if none
        # the steps the early success rule decides, or jumps at (n if none)
        dec = jmp = np.full(len(w), n)
        if not settling and rules.early:
            prel = np.concatenate([np.where(ok[..., None], pos[..., :2], 0.0), rel[..., None]],
                                  axis=2)  # position relative to the hooks
            dec, jmp, by = self._windows(w, times, z, prel, quat, vel, ok, slip, up, ang,
                                         picked, first)
            jumped = jmp < n
            self.jump_at[w[jumped]] = jmp[jumped] + offset
            self.jump_by[w[jumped]] = by[jumped]
        steady = dec < first
        failed &= ~steady & (jmp >= first)  # a world that jumped first is judged no further
        stop = np.minimum(np.minimum(first, dec), jmp)  # the deciding step, n if none
        fi = np.minimum(stop, n - 1)
        # the last step judged good: the deciding one too, unless the state itself was bad
        last = np.where(failed & bad[rows, fi], stop - 1, fi)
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
            self.ref_quat[w[has]] = quat[rows, lg][has]
            self.fail_speed[w[failed]] = 0.0
        else:
            self.max_slip[w] = np.maximum(self.max_slip[w],
                                          np.where(upto, slip, -np.inf).max(axis=1))
            self.max_tilt[w] = np.maximum(self.max_tilt[w],
                                          np.where(upto, ang, -np.inf).max(axis=1))
            for i, a in enumerate((lean, yaw)):
                self.max_lean_yaw[w, i] = np.maximum(self.max_lean_yaw[w, i],
                                                     np.where(upto, a, -np.inf).max(axis=1))
            spin = np.where(picked, np.linalg.norm(np.where(ok[..., None], vel[..., 3:6], 0.0),
                                                   axis=2), 0.0)
            self.max_spin[w] = np.maximum(self.max_spin[w],
                                          np.where(upto, spin, -np.inf).max(axis=1))
            self.rise[w[has]] = z[rows, lg][has] - self.ref_z[w[has]]
            code = np.select([bad[rows, fi], thrown[rows, fi], fell[rows, fi]],
                             [UNSTABLE, UNSTABLE, FALL], TILT).astype(np.int32)
            # the run as the world's last judged step left it (frozen from the pick-up on)
            waiting = self.t_pickup[w] < 0
            upto_run = np.minimum(pick, last)
            keep = waiting & (upto_run >= 0)
            self.pickup_run[w[keep]] = run[rows[keep], upto_run[keep]]
            # picked up at a step the world still judged (up to its decision)
            got = (pick < n) & (pick <= stop)
            self.t_pickup[w[got]] = times[rows[got], pick[got]]
            self.pickup_height[w[got]] = height[rows[got], pick[got]]
            self.pickup_at[w[got]] = pick[got] + offset
            judged = failed & ~bad[rows, fi]  # a bad state fails at no speed
            self.fail_speed[w[judged]] = failure_speeds(
                vel[rows[judged], fi[judged]], motion.speed(times[rows[judged], fi[judged]]))
        self.code[w[failed]] = code[failed]
        self.t_fail[w[failed]] = times[rows[failed], first[failed]]
        self.finish[w[steady]] = Finish.STEADY
        self.t_decided[w[steady]] = times[rows[steady], dec[steady]]

    def _pickup(self, w, rel, load, ok):
        """The pick-up over a chunk after settling: per step (k, n) whether the world is
        picked up by then, the ``pickup_height`` the rules use then (0 before it) and the run
        of steps the tips carried the part (``pickup_run``: from the last chunk's on);
        per world the chunk step of a new pick-up (n if none: already picked up, or not in
        this chunk). A step with a bad state picks nothing up (it fails the world first)."""
        k, n = rel.shape
        before = self.t_pickup[w] >= 0
        light = ok & carried(load[..., 0], load[..., 1], self.rest_load[w, None],
                             self.rules.pickup_share)
        steps = np.arange(n)[None, :]
        heavy = np.maximum.accumulate(np.where(light, -1, steps), axis=1)  # last heavy step
        run = np.where(heavy >= 0, steps - heavy, self.pickup_run[w, None] + steps + 1)
        hit = light & (run >= self.rules.pickup_steps) & ~before[:, None]
        has = hit.any(axis=1)
        pick = np.where(has, hit.argmax(axis=1), n)
        picked = before[:, None] | (steps >= pick[:, None])
        rows = np.arange(k)
        new = self.ref_rel[w] - rel[rows, np.minimum(pick, n - 1)]  # the spec's arithmetic
        height = np.where(before[:, None], self.pickup_height[w, None],
                          np.where(steps >= pick[:, None], new[:, None], 0.0))
        return picked, height, pick, run

    def _windows(self, w, times, z, prel, quat, vel, ok, slip, up, ang, picked, first):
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
        rules, motion = self.rules, self.motion
        k, n = z.shape
        hook_v = np.zeros(vel.shape[:2] + (3,))
        hook_v[..., 2] = motion.speed(times)
        good = ok[..., None]
        count = np.rint(times / motion.timestep_s).astype(np.int64)  # steps done
        vrel = np.linalg.norm(np.where(good, vel[..., :3] - hook_v, 0.0), axis=2)
        spin = np.linalg.norm(np.where(good, vel[..., 3:6], 0.0), axis=2)
        tol = rules.steady_tolerances
        can_open = (ok & picked & (z - self.ref_z[w, None] >= rules.clear_m)
                    & motion.may_open(count, rules.steady_steps))
        c = _Chunk(times=times, count=count, prel=prel, quat=quat, slip=slip,
                   up=up, ang=ang, vrel=vrel, spin=spin,
                   limit=np.minimum(first, n), tol=tol, can_open=can_open,
                   good_open=can_open & (vrel <= tol[2]) & (spin <= tol[3]))
        st = _Windows(self.win_n[w].copy(), self.win_pos[w].copy(), self.win_quat[w].copy(),
                      self.win_max[w].copy(), n)
        st.skip_to_last_bad_speed(c, rules)
        while True:
            live = st.live(c.limit)
            closed = np.flatnonzero(live & (st.wn < 0))
            if len(closed):
                st.open(closed, c)
            opened = np.flatnonzero(st.live(c.limit) & (st.wn >= 0))
            if not len(opened) and not len(closed):
                break
            if len(opened):
                st.advance(opened, c, motion, rules)
        closed = st.wn < 0  # a closed window's state is all zeros (as the kernel keeps it)
        st.wpos[closed], st.wq[closed], st.wmax[closed] = 0.0, 0.0, 0.0
        self.win_n[w], self.win_pos[w], self.win_quat[w], self.win_max[w] = (
            st.wn, st.wpos, st.wq, st.wmax)
        return st.dec, st.jmp, st.by


@dataclass(frozen=True)
class _Chunk:
    """A chunk's per-step arrays (k, n) for the early success rule's windows (``_Windows``).

    Attributes
    ----------
    times, count : (k, n) float, int
        Time after each step, s, and the steps done then.
    prel, quat : (k, n, 3), (k, n, 4) float
        Position relative to the hooks (m) and orientation.
    slip, up, ang : (k, n) float
        Drop below the wires beyond the tip gap and rise above them (m), rotation (rad).
    vrel, spin : (k, n) float
        Speed relative to the hooks (m/s), angular speed (rad/s).
    limit : (k,) int
        Each world's failing step (n if none): its steps from there on are not seen.
    tol : (4,) float
        The rule's tolerances (drift m, rotation rad, speed m/s, spin rad/s).
    can_open, good_open : (k, n) bool
        Steps where a window may open (picked up, ``verdicts.may_open``), and of those the
        ones with both speeds within tolerance.
    """

    times: np.ndarray
    count: np.ndarray
    prel: np.ndarray
    quat: np.ndarray
    slip: np.ndarray
    up: np.ndarray
    ang: np.ndarray
    vrel: np.ndarray
    spin: np.ndarray
    limit: np.ndarray
    tol: np.ndarray
    can_open: np.ndarray
    good_open: np.ndarray


class _Windows:
    """The early success rule's window state of k worlds over a chunk of n steps, advanced
    event by event (``VerdictTracker._windows``): ``wn``, ``wpos``, ``wq``, ``wmax`` the
    tracker's ``win_n``, ``win_pos``, ``win_quat``, ``win_max``; ``cur`` each world's next step
    to judge, ``dec`` / ``jmp`` the step it was decided / jumped at (n: none) and ``by`` the
    steps jumped."""

    def __init__(self, wn, wpos, wq, wmax, n):
        k = len(wn)
        self.wn, self.wpos, self.wq, self.wmax, self.n = wn, wpos, wq, wmax, n
        self.cur = np.zeros(k, np.int64)
        self.dec = np.full(k, n)
        self.jmp = np.full(k, n)
        self.by = np.zeros(k, np.int64)

    def skip_to_last_bad_speed(self, c: _Chunk, rules: VerdictRules) -> None:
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
        carried = (self.wn >= 0) & (rules.steady_steps - self.wn <= first_bad)
        skip = has & (longest <= rules.steady_steps) & ~carried
        self.cur[skip] = b[skip]
        self.wn[skip] = -1

    def live(self, limit):
        """Worlds with steps left to judge in the chunk (not decided, not jumped)."""
        return (self.cur < limit) & (self.dec == self.n) & (self.jmp == self.n)

    def open(self, rows, c: _Chunk) -> None:
        """Open the windows of worlds ``rows`` (closed) at their first step from ``cur`` where
        the part may be judged and its speeds are in tolerance. If there is none, the window
        the rule opens at each step where one may open leaves its tolerance at the next: what
        remains is the one opened at the world's last judged step (the chunk's last, or the one
        before its failure), if one may open there; it stays open (a next chunk judges it),
        else the window stays closed."""
        steps = np.arange(self.n)[None, :]
        span = (steps >= self.cur[rows, None]) & (steps < c.limit[rows, None])
        g = span & c.good_open[rows]
        has = g.any(axis=1)
        o = np.argmax(g, axis=1)
        at = rows[has]
        self._start(at, o[has], c)
        self.cur[at] = o[has] + 1
        rest = rows[~has]
        last = c.limit[rest] - 1  # the last judged step
        ends = (last >= self.cur[rest]) & c.can_open[rest, np.maximum(last, 0)]
        self._start(rest[ends], last[ends], c)
        self.cur[rest] = c.limit[rest]

    def _start(self, rows, at, c: _Chunk) -> None:
        self.wn[rows] = 0
        self.wpos[rows] = c.prel[rows, at]
        self.wq[rows] = c.quat[rows, at]
        self.wmax[rows] = np.stack([np.zeros(len(rows)), np.zeros(len(rows)),
                                    c.vrel[rows, at], c.spin[rows, at]], axis=1)

    def advance(self, rows, c: _Chunk, motion: LiftMotion, rules: VerdictRules) -> None:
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
        whole = span & ~out & (wn >= rules.steady_steps)
        ev = out | whole
        has = ev.any(axis=1)
        e = np.where(has, np.argmax(ev, axis=1), np.maximum(limit[:, 0] - 1 - c0, 0))
        r = np.arange(len(rows))
        moved = has | (limit[:, 0] > cur[:, 0])
        self.wmax[rows] = np.where(moved[:, None], run[r, e], self.wmax[rows])
        self.wn[rows] = np.where(moved, wn[r, e], self.wn[rows])
        self.cur[rows] = np.where(has, e + c0, limit[:, 0])
        judged = has & whole[r, e]
        self._judge(rows[judged], e[judged] + c0, c, motion, rules)
        self.wn[rows[has & out[r, e]]] = -1  # left a tolerance: opens again from here

    def _judge(self, rows, e, c: _Chunk, motion: LiftMotion, rules: VerdictRules) -> None:
        """Windows of ``rows`` complete at steps ``e``: decide, jump, or close to open again."""
        m = self.wmax[rows]
        rate = m[:, :2] / rules.steady_window_s  # drift per second: position, rotation
        rem = motion.t_end_s - c.times[rows, e]
        with np.errstate(invalid="ignore"):
            proven = ((c.slip[rows, e] + rate[:, 0] * rem < rules.fall_m)
                      & (c.up[rows, e] + rate[:, 0] * rem < rules.fall_m)
                      & (c.ang[rows, e] + rate[:, 1] * rem < rules.tilt_rad))
        cnt = c.count[rows, e]
        # decide unless the hooks' stop lies ahead of the window (or within it)
        done = proven & ((motion.stop_step == 0)
                         | (cnt - rules.steady_steps >= motion.stop_step))
        leap = proven & ~done & (cnt < motion.jump_step)  # jump over the steady rise
        self.dec[rows[done]] = e[done]
        self.jmp[rows[leap]] = e[leap]
        self.by[rows[leap]] = motion.jump_step - cnt[leap]
        self.wn[rows[~done]] = -1
