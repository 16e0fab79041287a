"""The box's known grasps on a Warp device against MuJoCo C, full lift and early rule (step 1
of scripts/gpu_bench.sh; writes OUT/check.json).

    python scripts/gpu_check.py cuda|cpu OUT

Exit status 0 if the device gives the known answers and MuJoCo C's verdicts, else 1.
"""
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
import shapes  # noqa: E402

from wiregrasp_batch import Config, SimParams, Verdict  # noqa: E402
from wiregrasp_batch.physics.validate import validate_grasps  # noqa: E402
from wiregrasp_batch.planning.hooks import HookPoses  # noqa: E402
from wiregrasp_batch.planning.part import make_part  # noqa: E402


def main(argv) -> int:
    backend, out = argv
    H = 0.020 + 1.5e-3
    mid = np.array([[H, 0], [-H, 0], [0, H], [0, -H]])
    inward = np.array([np.pi, 0.0, -np.pi / 2, np.pi / 2])
    one_side = np.array([[-H, y] for y in (-0.015, -0.005, 0.005, 0.015)])
    poses = HookPoses(xy_m=np.stack([mid, one_side, mid]),
                      yaw_rad=np.stack([inward, np.zeros(4), inward + np.pi]))
    part = make_part(shapes.square(40.0, 10.0), "mm", "as-is")
    lifts = {"full lift": dict(lift_s=0.35, settle_s=0.05, early_success=False),
             "early rule": dict(lift_s=1.0, settle_s=0.05, lift_height_mm=40.0)}
    doc, ok = {"backend": backend, "lifts": {}}, True
    for name, kw in lifts.items():
        got = {b: validate_grasps(part, poses, Config(sim=SimParams(backend=b, **kw)))
               for b in (backend, "mujoco")}
        w, c = got[backend].result, got["mujoco"].result
        known = (w.code[0] == Verdict.SUCCESS and w.code[1] != Verdict.SUCCESS
                 and w.code[2] == Verdict.FALL and w.rise_m[0] > 0.02)
        same = bool(np.array_equal(w.code, c.code))
        close = bool(abs(w.rise_m[0] - c.rise_m[0]) < 0.05e-3
                     and abs(w.t_decided_s[0] - c.t_decided_s[0]) < 0.05)
        ok &= bool(known and same and close)
        doc["lifts"][name] = {
            "device": got[backend].device, "backend": got[backend].backend,
            "verdicts": [Verdict(int(x)).label for x in w.code],
            "mujoco_verdicts": [Verdict(int(x)).label for x in c.code],
            "t_decided_s": w.t_decided_s.tolist(), "mujoco_t_decided_s": c.t_decided_s.tolist(),
            "rise_mm": (w.rise_m * 1e3).tolist(), "mujoco_rise_mm": (c.rise_m * 1e3).tolist(),
            "known_answers": bool(known), "verdicts_equal_to_mujoco": same, "close": close}
    doc["ok"] = bool(ok)
    with open(os.path.join(out, "check.json"), "w") as f:
        json.dump(doc, f, indent=1)
    print("check:", json.dumps(doc))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
