"""Do the grasps planned on a toothed rim lift it? Seeded grasps of the tests' synthetic rim
(``tests/shapes.py``: ``toothed_rim``), lifted with its exact convex pieces (its root polygon
and one prism per tooth, so no decomposition is needed).

    python scripts/rim_lift.py [--teeth 40 --pitch-mm 8 --depth-mm 4] [--grasps 64]
        [--lift-s 2] [--feature-scale-mm MM] [--full-lift] [--backend mujoco] [--seed 0]

Prints one JSON line: the rim, whether its plan was refined (``plan.json``'s ``refined``), the
valid quadruples, the verdict counts and the wall time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "tests"))

import shapes  # noqa: E402

from wiregrasp_batch.params import Config, PlanParams, SimParams  # noqa: E402
from wiregrasp_batch.pipeline import prepare, validate  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--teeth", type=int, default=40)
    ap.add_argument("--pitch-mm", type=float, default=8.0)
    ap.add_argument("--depth-mm", type=float, default=4.0)
    ap.add_argument("--grasps", type=int, default=64)
    ap.add_argument("--lift-s", type=float, default=2.0)
    ap.add_argument("--feature-scale-mm", type=float, default=None)
    ap.add_argument("--full-lift", action="store_true")
    ap.add_argument("--backend", default="mujoco")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    rim = dict(teeth=a.teeth, pitch_mm=a.pitch_mm, depth_mm=a.depth_mm)
    cfg = Config(plan=PlanParams(units="mm", feature_scale_mm=a.feature_scale_mm),
                 sim=SimParams(backend=a.backend, lift_s=a.lift_s, max_combinations=a.grasps,
                               seed=a.seed, early_success=not a.full_lift))
    with tempfile.TemporaryDirectory() as d:
        stl = shapes.write_binary_stl(os.path.join(d, "rim.stl"), shapes.toothed_rim(**rim))
        prep = prepare(stl, cfg, decompose=False)
    prep = dataclasses.replace(prep, pieces=shapes.toothed_rim_pieces(**rim))
    t0 = time.perf_counter()
    counts = validate(prep, cfg).result.counts if prep.n_grasps else {}
    doc = {**rim, "feature_scale_mm": a.feature_scale_mm, "refined": prep.plan.refined,
           "n_valid": prep.n_valid, "grasps": prep.n_grasps, "lift_s": a.lift_s,
           "full_lift": a.full_lift, "counts": counts,
           "wall_s": round(time.perf_counter() - t0, 2)}
    print(json.dumps(doc))
    return doc


if __name__ == "__main__":
    main()
