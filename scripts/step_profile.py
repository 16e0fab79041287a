"""Where a batched step's time goes, and what each solver/collision lever buys.

    python scripts/step_profile.py OUT_DIR [--part STL] [--sizes 64 1024 8192] [--levers]

For one part's scene, per nworld: kernel launches per step (counted), mean Newton iterations,
contacts and constraint rows per world, graph-replayed world-steps/s of the full step and of
``mjw.step`` alone (the share of our hook and verdict kernels), and on CUDA a per-function GPU
time trace of mujoco_warp's step (``EventTracer``). With ``--levers``: world-steps/s at the
largest size for each lever (solver iterations and tolerance, line search, CCD iterations,
broadphase) and how many verdicts of a 2 s lift change against the defaults (``--lever NAME``:
only some; the lever "defaults (rerun)" runs the defaults again: the run-to-run agreement a
lever's must be read against, since GPU contact order is not deterministic). With
``--repeatability``, after the levers: the same grasps twice with mujoco_warp's deterministic
mode on (``opt.deterministic``): equal verdicts, and the cost in world-steps/s.
Throughput is of the raw physics (failed worlds not parked); verdict runs park them as users do.
Writes step_profile.json into OUT_DIR and prints one line per measurement.
"""

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

here = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(here, ".."))

from wiregrasp_batch.bench import _prepare, _tile  # noqa: E402
from wiregrasp_batch.params import Config, SimParams  # noqa: E402

# name -> (MjModel option changes, mujoco_warp-only option changes, SceneParams changes[,
# contact and constraint buffer scale])
LEVERS = {
    "defaults": ({}, {}, {}),
    "defaults (rerun)": ({}, {}, {}),  # the same run again: the run-to-run agreement
    "buffers / 4": ({}, {}, {}, 0.25),
    "buffers_x3.5": ({}, {}, {}, 3.5),  # angle_block: the buffers of sessions 1-3 (168 / 504)
    "ccd_iterations 12": ({"ccd_iterations": 12}, {}, {}),
    "hull vertices <= 32": ({}, {}, {"max_hull_vertices": 32}),
    "tolerance 1e-6": ({"tolerance": 1e-6}, {}, {}),
    "iterations 20": ({"iterations": 20}, {}, {}),  # the default until session 6
    "iterations 12": ({"iterations": 12}, {}, {}),
    "ls_iterations 10": ({"ls_iterations": 10}, {}, {}),
    "broadphase sap_tile": ({}, {"broadphase": 1}, {}),
    "no graph_conditional": ({}, {"graph_conditional": False}, {}),
    # Newton starts from the warm start; the step skips qacc_smooth and factorising M
    "no qacc_smooth": ({}, {"run_qacc_smooth": False}, {}),
    # tiled solver kernels' threads per world: WarpBatch sets 32 (SOLVE_BLOCK_DIMS, kept in
    # session 6); this lever puts back mujoco_warp's defaults; block_dim.* keys set m.block_dim
    "block dims 128/64": ({}, {"block_dim.update_gradient_JTDAJ_dense": 128,
                               "block_dim.update_gradient_cholesky": 64}, {}),
    "block dims 16": ({}, {"block_dim.update_gradient_JTDAJ_dense": 16,
                           "block_dim.update_gradient_cholesky": 16}, {}),
    "solver CG": ({"solver": 1}, {}, {}),
    "cone pyramidal": ({"cone": 0}, {}, {}),
}


def make_batch(mjm, info, poses, n, vp, dev, bufs, mj_over=None, mjw_over=None, retire=False):
    """A WarpBatch of n tiled grasps; by default failed worlds are not parked (raw physics)."""
    from wiregrasp_batch.physics.warp_batch import WarpBatch

    saved = {k: getattr(mjm.opt, k) for k in (mj_over or {})}
    for k, v in (mj_over or {}).items():
        setattr(mjm.opt, k, v)
    try:
        b = WarpBatch(mjm, info, *_tile(poses, n), vp, dev, *bufs, retire=retire)
    finally:
        for k, v in saved.items():
            setattr(mjm.opt, k, v)
    for k, v in (mjw_over or {}).items():
        obj, k = (b.m.block_dim, k[10:]) if k.startswith("block_dim.") else (b.m.opt, k)
        setattr(obj, k, v)
    return b


def count_launches(b) -> int:
    """Kernel launches of one eager step (hook motion + mjw.step + our verdict kernels)."""
    import warp as wp

    n = [0]
    orig = wp.launch, wp.launch_tiled

    def launch(*a, **k):
        n[0] += 1
        return orig[0](*a, **k)

    def launch_tiled(*a, **k):
        n[0] += 1
        return orig[1](*a, **k)

    wp.launch, wp.launch_tiled = launch, launch_tiled
    try:
        b._steps(1)
        wp.synchronize()
    finally:
        wp.launch, wp.launch_tiled = orig
    return n[0]


def graph_rate(b, nstep: int, full: bool) -> float:
    """World-steps/s of replayed graphs: the full step (``full``) or ``mjw.step`` alone."""
    import mujoco_warp as mjw
    import warp as wp

    chunk = 100 if b.device != "cpu" else 2
    with wp.ScopedCapture() as cap:
        if full:
            b._steps(chunk)
        else:
            for _ in range(chunk):
                mjw.step(b.m, b.d)
    reps = max(1, nstep // chunk)
    wp.capture_launch(cap.graph)
    wp.synchronize()
    t0 = time.perf_counter()
    for _ in range(reps):
        wp.capture_launch(cap.graph)
    wp.synchronize()
    return b.nworld * reps * chunk / (time.perf_counter() - t0)


def trace(b, nstep: int) -> dict:
    """Mean GPU ms per step of each mujoco_warp function (eager steps, CUDA events)."""
    import mujoco_warp as mjw
    import warp as wp
    from mujoco_warp._src.warp_util import EventTracer

    total = {}

    def add(prefix, tr):
        for k, (events, sub) in tr.items():
            total[prefix + k] = total.get(prefix + k, 0.0) + float(sum(events))
            add(prefix + k + ".", sub)

    for _ in range(nstep):
        with EventTracer() as tracer:
            mjw.step(b.m, b.d)
            wp.synchronize()
            add("", tracer.trace())
    return {k: v / nstep for k, v in sorted(total.items(), key=lambda kv: -kv[1])}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--part", default=os.path.join(here, "..", "examples", "angle_block.stl"))
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 1024, 8192])
    ap.add_argument("--nstep", type=int, default=500)
    ap.add_argument("--levers", action="store_true", help="every lever")
    ap.add_argument("--lever", action="append", default=[], help="only these levers")
    ap.add_argument("--repeatability", action="store_true",
                    help="the same grasps twice with mujoco_warp's deterministic mode: equal "
                    "verdicts, and at what rate? (after the levers)")
    ap.add_argument("--agree-worlds", type=int, default=512)
    ap.add_argument("--agree-lift-s", type=float, default=2.0)
    ap.add_argument("--backend", default="auto")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)

    import warp as wp

    from wiregrasp_batch.physics.scene import buffer_sizes
    from wiregrasp_batch.physics.validate import verdict_params
    from wiregrasp_batch.physics.warp_batch import resolve_device

    config = Config(sim=SimParams(backend=a.backend))
    dev = resolve_device(a.backend)
    plan, poses, mjm, info, _ = _prepare(a.part, None, config)
    vp = verdict_params(config, info)
    bufs = buffer_sizes(info, config.sim)
    doc = {"part": os.path.basename(a.part), "device": wp.get_device(dev).name,
           "n_pieces": info.npieces, "nconmax": bufs[0], "njmax": bufs[1], "sizes": []}
    path = os.path.join(a.out, "step_profile.json")

    def save():
        with open(path, "w") as f:
            json.dump(doc, f, indent=1)

    with wp.ScopedDevice(dev):
        for n in a.sizes:
            b = make_batch(mjm, info, poses, n, vp, dev, bufs)
            b._steps(300)  # settle and lift off: contacts as during the lift
            wp.synchronize()
            row = {"nworld": n, "launches_per_step": count_launches(b),
                   "solver_niter_mean": float(b.d.solver_niter.numpy().mean()),
                   "solver_niter_max": int(b.d.solver_niter.numpy().max()),
                   "nacon_per_world": int(b.d.nacon.numpy()[0]) / n,
                   "nefc_mean": float(b.d.nefc.numpy().mean()),
                   "full_world_steps_per_s": graph_rate(b, a.nstep, True),
                   "mjw_step_world_steps_per_s": graph_rate(b, a.nstep, False)}
            if dev != "cpu":
                row["trace_ms"] = trace(b, 20)
            print("profile:", json.dumps({k: v for k, v in row.items() if k != "trace_ms"}),
                  flush=True)
            if "trace_ms" in row:
                print("  top:", {k: round(v, 4) for k, v in list(row["trace_ms"].items())[:12]},
                      flush=True)
            doc["sizes"].append(row)
            save()
            del b
        n_big = max(a.sizes)
        nagree = int(round(a.agree_lift_s / config.sim.timestep_s))
        def rate_of(lmjm, linfo, lposes, mj_over, mjw_over, lbufs=bufs):
            """Graph-replayed world-steps/s at n_big worlds, after 300 settling steps."""
            b = make_batch(lmjm, linfo, lposes, n_big, vp, dev, lbufs, mj_over, mjw_over)
            b._steps(300)
            return graph_rate(b, a.nstep, True)

        def verdicts_of(lmjm, linfo, lposes, mj_over, mjw_over, lbufs=bufs):
            """(BatchResult, wall s) of the agreement grasps' lift, failed worlds parked."""
            b = make_batch(lmjm, linfo, lposes, a.agree_worlds, vp, dev, lbufs, mj_over,
                           mjw_over, retire=True)
            t0 = time.perf_counter()
            res = b.run(nagree)
            return res, time.perf_counter() - t0

        names = list(LEVERS) if a.levers else ["defaults"] + a.lever if a.lever else []
        doc["levers"] = []
        base_code = None
        for name in names:
            mj_over, mjw_over, scene_over, *scale = LEVERS[name]
            lbufs = tuple(max(8, int(x * scale[0])) for x in bufs) if scale else bufs
            if scene_over:
                cfg = dataclasses.replace(
                    config, scene=dataclasses.replace(config.scene, **scene_over))
                _, lposes, lmjm, linfo, _ = _prepare(a.part, None, cfg)
            else:
                lposes, lmjm, linfo = poses, mjm, info
            row = {"lever": name, "nworld": n_big}
            try:
                rate = rate_of(lmjm, linfo, lposes, mj_over, mjw_over, lbufs)
                res, wall = verdicts_of(lmjm, linfo, lposes, mj_over, mjw_over, lbufs)
            except Exception as e:  # noqa: BLE001 - one lever failing must not end the rest
                # session 18, H100: "block dims 16" fails to build warp's tile Cholesky
                # (libmathdx potrf LTO); the row says so and the next lever runs
                row["error"] = f"{type(e).__name__}: {e}"
            else:
                code = res.code
                if base_code is None:
                    base_code = code
                row.update({
                    "world_steps_per_s": rate, "agree_worlds": a.agree_worlds,
                    "agree_wall_s": wall, "agreement": float(np.mean(code == base_code)),
                    "success_agreement": float(np.mean((code == 0) == (base_code == 0))),
                    "counts": res.counts, "nconmax_njmax": list(lbufs),
                    "untrusted": int(np.count_nonzero(res.untrusted)),
                    "max_pen_wire_mm": float(1e3 * np.max(res.pen_wire_m))})
            print("lever:", json.dumps(row), flush=True)
            doc["levers"].append(row)
            save()
        if a.repeatability:
            doc["repeatability"] = []
            for det in (7,):  # mjw.DeterminismType.ALL (NONE: the "defaults (rerun)" lever)
                over = {"deterministic": det}
                rate = rate_of(mjm, info, poses, None, over)
                runs = [verdicts_of(mjm, info, poses, None, over) for _ in range(2)]
                (r0, w0), (r1, w1) = runs
                row = {"deterministic": det, "nworld": n_big, "world_steps_per_s": rate,
                       "agree_worlds": a.agree_worlds, "wall_s": [w0, w1],
                       "rerun_agreement": float(np.mean(r0.code == r1.code)),
                       "rerun_success_agreement": float(np.mean((r0.code == 0) ==
                                                                (r1.code == 0)))}
                print("repeat:", json.dumps(row), flush=True)
                doc["repeatability"].append(row)
                save()


if __name__ == "__main__":
    main()
