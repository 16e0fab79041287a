"""Measure how steady grasps are, to choose the early success rule's tolerances.

    python scripts/steady_drift.py PART.stl --reference RUN_DIR [--success-s 2] [--json OUT]
        [-- run options such as --orientation flat]

RUN_DIR is a `run --full-lift --backend mujoco` output of the same part and options (its
combinations.csv gives the grasps and their full-lift verdicts). The same grasps are rolled out
again on MuJoCo C, each world settling on its own as in RUN_DIR, without the early success rule:
full-lift successes for ``--success-s``, failures until they fail. The recorded states are then
judged again by ``VerdictTracker`` with the early success rule at the tolerances of `run` (the
``--steady-*`` options) and at multiples of them.

Printed (and with ``--json`` written), per multiple: how many full-lift successes the rule
proves steady and when (a proof before the hooks' stop makes a world jump to it, one in the hold
decides), and how many full-lift failures it would call a success, which must be none: a
failure before the stop with a proof before it (the jump would skip it), or one after the stop
with a proof in the hold before it. Failures after the stop proven before it are simulated
through the stop by the rule, and counted apart. Also, over the successes' windows after 1 s,
the spread of the four window statistics (their noise floor), and per failure its closest
approach to being called steady: the least, over the tumbling windows of its recording, of the
largest statistic-to-tolerance ratio. Pass ``-- --lift-height-mm 30`` to measure the hold after
the stop (at 0.4 s) within a short recording.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

STATS = ("drift_mm", "rotation_deg", "speed_mm_s", "spin_deg_s")
SCALE = np.array([1e3, np.degrees(1.0), 1e3, np.degrees(1.0)])  # SI -> the options' units
MULTIPLES = (0.1, 0.3, 1.0, 3.0, 10.0)


def read_reference(run_dir: str):
    """(indices (k, 4) int, verdicts (k,) str, t_fail (k,) float s; NaN for successes)."""
    with open(os.path.join(run_dir, "combinations.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    ind = np.array([[int(i) for i in r["indices"].split()] for r in rows])
    verdict = np.array([r["verdict"] for r in rows])
    t_fail = np.array([float(r["t_fail_s"]) if r["t_fail_s"] else np.nan for r in rows])
    return ind, verdict, t_fail


def record(config, mjm, info, poses, success, t_fail):
    """Roll the grasps out without the early success rule; returns the tracker's chunks, each
    (times, pos, quat, vel, pen, bed, worlds) in float32 with the grasps' indices."""
    from wiregrasp_batch.physics.mujoco_c import run_mujoco
    from wiregrasp_batch.physics.types import Lift

    full = dataclasses.replace(config, sim=dataclasses.replace(config.sim, early_success=False))
    lift = Lift.of(full, mjm, info)
    dt = config.sim.timestep_s
    chunks = []
    groups = [(np.flatnonzero(success), config.sim.nstep)]
    if (~success).any():
        last = np.nanmax(t_fail[~success])
        groups.append((np.flatnonzero(~success), int(last / dt) + 2))
    for worlds, nstep in groups:
        if not len(worlds):
            continue

        def keep(times, pos, quat, vel, pen, bed, rows, g=worlds):
            chunks.append(tuple(np.asarray(x, np.float32)
                                for x in (times, pos, quat, vel, pen, bed)) + (g[rows],))

        run_mujoco(lift, poses.xy_m[worlds], poses.yaw_rad[worlds], nstep, on_chunk=keep)
    return chunks


def replay(chunks, lift, nworld, wire_z0):
    """The early success rule on recorded chunks. Returns per world the time of its first
    jump and of its decision (NaN: none), s. After a jump only the world's states from the
    stop on are judged, as the rule then simulates it from shortly before the stop."""
    from wiregrasp_batch.physics.tracker import VerdictTracker

    m = lift.motion
    tr = VerdictTracker(nworld, m, lift.rules, np.full(nworld, wire_z0))
    t_jump = np.full(nworld, np.nan)
    t_stop = m.stop_step * m.timestep_s if m.stop_step else np.inf
    for times, pos, quat, vel, pen, bed, worlds in chunks:
        f = [np.asarray(x, np.float64) for x in (times, pos, quat, vel, pen, bed)]
        times = np.broadcast_to(f[0], pos.shape[:2])
        jumped = np.isfinite(t_jump[worlds])
        k0 = np.where(jumped, np.argmax(times >= t_stop - 1e-9, axis=1), 0)
        k0[jumped & ~(times >= t_stop - 1e-9).any(axis=1)] = times.shape[1]  # none yet
        for start in np.unique(k0):
            rows = np.flatnonzero(k0 == start)
            if start < times.shape[1]:
                tr.update(times[rows, start:], f[1][rows, start:], f[2][rows, start:],
                          f[3][rows, start:], f[4][rows, start:], f[5][rows, start:],
                          worlds=worlds[rows])
                new = rows[(tr.jump_at[worlds[rows]] >= 0) & ~jumped[rows]]
                t_jump[worlds[new]] = times[new, start + tr.jump_at[worlds[new]]]
    return t_jump, np.where(tr.steady, tr.t_decided, np.nan)


def series(chunks, w):
    """Grasp ``w``'s recorded steps: times (n,), pos (n, 3), quat (n, 4), vel (n, 6), float64;
    None if it was not recorded."""
    parts = [(c, np.flatnonzero(c[6] == w)) for c in chunks]
    parts = [(c, r[0]) for c, r in parts if len(r)]
    if not parts:
        return None
    t = np.concatenate([np.broadcast_to(c[0], c[1].shape[:2])[r] for c, r in parts])
    return (t.astype(np.float64),) + tuple(
        np.concatenate([c[i][r] for c, r in parts]).astype(np.float64) for i in (1, 2, 3))


def tumbling(chunks, lift, w):
    """Grasp ``w``'s tumbling windows: end times (m,) s and statistics (m, 4) SI (largest
    change of the position relative to the hooks and of the orientation over the window,
    largest speed relative to the hooks and angular speed in it)."""
    from wiregrasp_batch.physics.verdicts import tilt_angle

    got = series(chunks, w)
    if got is None:
        return np.zeros(0), np.zeros((0, 4))
    t, pos, quat, vel = got
    prel = pos.copy()
    prel[:, 2] -= lift.motion.rise(t)
    vrel = vel[:, :3].copy()
    vrel[:, 2] -= lift.motion.speed(t)
    n = lift.rules.steady_steps
    ends, stats = [], []
    for a in range(0, len(t) - n, n):
        s = slice(a, a + n + 1)
        ends.append(t[a + n])
        stats.append([np.linalg.norm(prel[s] - prel[a], axis=1).max(),
                      tilt_angle(quat[s], quat[a]).max(),
                      np.linalg.norm(vrel[s], axis=1).max(),
                      np.linalg.norm(vel[s, 3:], axis=1).max()])
    return np.array(ends), np.array(stats).reshape(-1, 4)


def closest(chunks, tol_si, lift, failures):
    """Per failure: the least over the tumbling windows of its recording of the largest
    statistic-to-tolerance ratio, and that window's statistics (in the options' units)."""
    out = []
    for w in failures:
        ends, st = tumbling(chunks, lift, w)
        if len(ends):
            r = (st / tol_si).max(axis=1)
            k = int(np.argmin(r))
            out.append({"grasp": int(w), "least_ratio": float(r[k]), "at_s": float(ends[k]),
                        "stats": dict(zip(STATS, (st[k] * SCALE).tolist(), strict=True))})
    return sorted(out, key=lambda c: c["least_ratio"])


def _spread(x):
    x = np.asarray(x)
    return None if not len(x) else {"median": float(np.median(x)),
                                    "p90": float(np.percentile(x, 90)), "max": float(x.max())}


def summarise(chunks, lift, tol_si, success, t_fail, wire_z0):
    """The printed numbers, as a dict."""
    n = len(success)
    motion = lift.motion
    t_stop = motion.stop_step * motion.timestep_s if motion.stop_step else np.inf
    doc = {"n_grasps": n, "n_success_full_lift": int(success.sum()),
           "stop_s": None if motion.stop_step == 0 else t_stop, "multiples": []}
    for m in MULTIPLES:
        rules = dataclasses.replace(lift.rules, steady_drift_m=m * tol_si[0],
                                    steady_rot_rad=m * tol_si[1],
                                    steady_speed_m_s=m * tol_si[2],
                                    steady_spin_rad_s=m * tol_si[3])
        t_jump, t_dec = replay(chunks, dataclasses.replace(lift, rules=rules), n, wire_z0)
        first = np.fmin(t_jump, t_dec)
        with np.errstate(invalid="ignore"):
            before = (t_fail < t_stop) & (first < t_fail)  # the jump skips the failure
            false = ~success & (before | (t_dec < t_fail))
            through = ~success & ~false & (t_jump < t_fail)
        ok = success & np.isfinite(first)
        doc["multiples"].append({
            "multiple": m, "successes_proven": int(ok.sum()),
            "t_first_proof_s": _spread(first[ok]),
            "successes_decided": int((success & np.isfinite(t_dec)).sum()),
            "t_decided_s": _spread(t_dec[success & np.isfinite(t_dec)]),
            "failures_called_success": int(false.sum()),
            "their_t_fail_s": [round(float(x), 4) for x in t_fail[false]],
            "failures_jumped_and_simulated_through_the_stop": int(through.sum())})
    return doc


def floor_after(chunks, lift, success, t0=1.0):
    """Spread of the window statistics over the successes' tumbling windows after ``t0`` s."""
    st = [tumbling(chunks, lift, w) for w in np.flatnonzero(success)]
    st = [s[e > t0] for e, s in st if len(e)]
    if not st:
        return None
    st = np.concatenate(st) * SCALE
    if not len(st):
        return None
    return {s: {"median": float(np.median(st[:, i])), "p99": float(np.percentile(st[:, i], 99)),
                "max": float(st[:, i].max())} for i, s in enumerate(STATS)}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("part")
    ap.add_argument("--reference", required=True, help="a `run --full-lift` output folder")
    ap.add_argument("--success-s", type=float, default=2.0,
                    help="seconds to roll out the full-lift successes")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)

    import wiregrasp_batch as wg
    from wiregrasp_batch.cli import build_parser
    from wiregrasp_batch.options import config_from_args
    from wiregrasp_batch.physics.types import Lift
    from wiregrasp_batch.physics.validate import build_part_scene

    ra = build_parser().parse_args(["run", a.part, "--out", os.devnull, "--backend", "mujoco",
                                    *extra])
    config = config_from_args(ra)
    ind, verdict, t_fail = read_reference(a.reference)
    success = verdict == "success"
    _, plan = wg.plan(a.part, config)
    c = plan.candidates
    prep = wg.prepare(a.part, config, placements=(c.xy_m[ind], c.dir_xy[ind]))
    mjm, info, _ = build_part_scene(prep.part, prep.pieces, prep.poses, config)
    short = dataclasses.replace(config, sim=dataclasses.replace(config.sim,
                                                                lift_s=a.success_s))
    chunks = record(short, mjm, info, prep.poses, success, t_fail)
    lift = Lift.of(config, mjm, info)
    s = config.sim
    tol_si = np.array([s.steady_drift_mm, s.steady_rotation_deg, s.steady_speed_mm_s,
                       s.steady_spin_deg_s]) / SCALE
    doc = summarise(chunks, lift, tol_si, success, t_fail, info.tip_z_m)
    doc["success_windows_after_1s"] = floor_after(chunks, lift, success)
    near = closest(chunks, tol_si, lift, np.flatnonzero(~success))
    for x in near:
        x["t_fail_s"] = float(t_fail[x["grasp"]])
    doc.update(failures_closest_to_steady=near[:10], part=os.path.basename(a.part),
               options=extra, window_s=lift.rules.steady_window_s,
               tolerances=dict(zip(STATS, (tol_si * SCALE).tolist(), strict=True)))
    print(json.dumps(doc, indent=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(doc, f, indent=1)


if __name__ == "__main__":
    main()
