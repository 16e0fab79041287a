"""How many Newton iterations the batch's solver loop runs, with and without parking failed worlds.

    python scripts/solver_loop.py OUT_DIR [--part STL] [--worlds 64] [--lift-s 2] [--backend cpu]

On CUDA mujoco_warp's Newton loop is a graph-conditional while that runs until the slowest world
of the batch has converged, so a step costs about max(solver_niter) iterations whatever the
mean; on Warp's CPU device the loop always runs its cap but skips converged worlds. This steps a
seeded subset of the part's quadruples eagerly, reads ``d.solver_niter`` after every step, and
reports per run: the sum over steps of the max over worlds (the loop's iterations on CUDA), of
the mean, the constraint rows, and the worlds still undecided. Writes solver_loop.json.
"""

import argparse
import json
import os
import sys
import time

import numpy as np

here = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(here, ".."))

from wiregrasp_batch.bench import _prepare  # noqa: E402
from wiregrasp_batch.params import Config, SimParams  # noqa: E402
from wiregrasp_batch.planning.quadruples import select_subset  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--part", default=os.path.join(here, "..", "examples", "angle_block.stl"))
    ap.add_argument("--worlds", type=int, default=64)
    ap.add_argument("--lift-s", type=float, default=2.0)
    ap.add_argument("--backend", default="cpu")
    ap.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE",
                    help="MjModel option to change first, e.g. tolerance=1e-6 (repeatable)")
    ap.add_argument("--parked-only", action="store_true", help="only the run with parking")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)

    import warp as wp

    from wiregrasp_batch.physics.scene import buffer_sizes
    from wiregrasp_batch.physics.validate import verdict_params
    from wiregrasp_batch.physics.warp_batch import WarpBatch, resolve_device

    config = Config(sim=SimParams(backend=a.backend, lift_s=a.lift_s))
    dev = resolve_device(a.backend)
    plan, poses, mjm, info, _ = _prepare(a.part, None, config)
    for kv in a.opt:
        k, v = kv.split("=", 1)
        setattr(mjm.opt, k, type(getattr(mjm.opt, k))(float(v)))
    sel = select_subset(len(poses.xy_m), a.worlds, 0)
    vp = verdict_params(config, info)
    bufs = buffer_sizes(info, config.sim)
    nstep = config.sim.nstep
    doc = {"part": os.path.basename(a.part), "device": wp.get_device(dev).name,
           "worlds": len(sel), "lift_s": a.lift_s, "nstep": nstep, "opt": a.opt, "runs": []}
    with wp.ScopedDevice(dev):
        for retire in (True,) if a.parked_only else (False, True):
            b = WarpBatch(mjm, info, poses.xy_m[sel], poses.yaw_rad[sel], vp, dev, *bufs,
                          retire=retire)
            niter_max, niter_mean, nefc, live = [], [], [], []
            t0 = time.perf_counter()
            for _ in range(nstep):
                b._steps(1)
                it = b.d.solver_niter.numpy()
                niter_max.append(int(it.max()))
                niter_mean.append(float(it.mean()))
                nefc.append(int(b.d.nefc.numpy().sum()))
                live.append(int((b.code.numpy() == 0).sum()))
            wall = time.perf_counter() - t0
            row = {"retire": retire, "wall_s": wall,
                   "loop_iterations": int(np.sum(niter_max)),
                   "mean_world_iterations": float(np.sum(niter_mean)),
                   "constraint_rows": int(np.sum(nefc)),
                   "undecided_at_end": live[-1],
                   "per_tenth_s": [{"t_s": round((s + 1) * config.sim.timestep_s, 3),
                                    "niter_max": int(np.max(niter_max[s:s + k])),
                                    "niter_mean": float(np.mean(niter_mean[s:s + k])),
                                    "nefc": int(np.mean(nefc[s:s + k])), "undecided": live[s]}
                                   for k in [max(1, int(round(0.1 / config.sim.timestep_s)))]
                                   for s in range(0, nstep, k)]}
            print(json.dumps({k: v for k, v in row.items() if k != "per_tenth_s"}), flush=True)
            doc["runs"].append(row)
            del b
    if len(doc["runs"]) == 2:
        _ratios(doc)
    with open(os.path.join(a.out, "solver_loop.json"), "w") as f:
        json.dump(doc, f, indent=1)


def _ratios(doc):
    r0, r1 = doc["runs"]
    doc["loop_iterations_ratio"] = r0["loop_iterations"] / max(r1["loop_iterations"], 1)
    doc["constraint_rows_ratio"] = r0["constraint_rows"] / max(r1["constraint_rows"], 1)
    print("loop iterations, every world to the end / parked:",
          round(doc["loop_iterations_ratio"], 2), "; constraint rows:",
          round(doc["constraint_rows_ratio"], 2), flush=True)


if __name__ == "__main__":
    main()
