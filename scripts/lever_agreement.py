"""How much each speed lever changes the verdicts: MuJoCo C on the same grasps, all cores.

    python scripts/lever_agreement.py OUT_DIR [--part STL] [--n 200] [--lift-s 2]

The levers are the solver, line-search and CCD settings and the decomposition caps. The
verdicts of a lever are compared with the defaults' on the same seeded grasps; the MuJoCo C wall
time gives the CPU cost ratio (the GPU cost comes from scripts/step_profile.py). Writes
lever_agreement.json and prints one line per lever.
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

from wiregrasp_batch.bench import _prepare  # noqa: E402
from wiregrasp_batch.params import Config, SimParams  # noqa: E402
from wiregrasp_batch.planning.hooks import HookPoses  # noqa: E402
from wiregrasp_batch.planning.quadruples import select_subset  # noqa: E402

# name -> (MjModel option changes, SceneParams changes)
LEVERS = {
    "defaults": ({}, {}),
    "tolerance 1e-6": ({"tolerance": 1e-6}, {}),
    "iterations 20": ({"iterations": 20}, {}),  # the default until session 6 (now 8)
    "ls_iterations 10": ({"ls_iterations": 10}, {}),
    "ccd_iterations 12": ({"ccd_iterations": 12}, {}),
    "hull vertices <= 32": ({}, {"max_hull_vertices": 32}),
    "pieces <= 16": ({}, {"max_pieces": 16}),
    "solver CG": ({"solver": 1}, {}),  # mjtSolver: PGS 0, CG 1, Newton 2
    "cone pyramidal": ({"cone": 0}, {}),  # mjtCone: pyramidal 0, elliptic 1
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--part", default=os.path.join(here, "..", "examples", "angle_block.stl"))
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--lift-s", type=float, default=2.0)
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--lever", action="append", default=[], help="only these (and defaults)")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)

    from wiregrasp_batch.physics.mujoco_c import run_mujoco
    from wiregrasp_batch.physics.validate import verdict_params

    base = Config(sim=SimParams(backend="mujoco", lift_s=a.lift_s))
    rows, base_code = [], None
    names = ["defaults"] + a.lever if a.lever else list(LEVERS)
    for name in names:
        mj_over, scene_over = LEVERS[name]
        cfg = dataclasses.replace(base, scene=dataclasses.replace(base.scene, **scene_over))
        _, poses, mjm, info, _ = _prepare(a.part, a.cache_dir, cfg)
        sel = select_subset(len(poses.xy_m), a.n, 0)
        poses = HookPoses(poses.xy_m[sel], poses.yaw_rad[sel])
        for k, v in mj_over.items():
            setattr(mjm.opt, k, v)
        t0 = time.perf_counter()
        res = run_mujoco(mjm, info, poses.xy_m, poses.yaw_rad, verdict_params(cfg, info),
                         cfg.sim.nstep)
        wall = time.perf_counter() - t0
        if base_code is None:
            base_code, base_wall = res.code.copy(), wall
        row = {"lever": name, "n": len(sel), "n_pieces": info.npieces, "wall_s": wall,
               "speedup_cpu": base_wall / wall,
               "agreement": float(np.mean(res.code == base_code)),
               "success_agreement": float(np.mean((res.code == 0) == (base_code == 0))),
               "counts": res.counts}
        print("lever:", json.dumps(row), flush=True)
        rows.append(row)
        with open(os.path.join(a.out, "lever_agreement.json"), "w") as f:
            json.dump({"part": os.path.basename(a.part), "lift_s": a.lift_s, "cpu_cores":
                       os.cpu_count(), "levers": rows}, f, indent=1)


if __name__ == "__main__":
    main()
