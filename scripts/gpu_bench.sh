#!/usr/bin/env bash
# The GPU rows of docs/performance.md ("Early decision") in one call, on a GPU machine, from the
# repository root with the package's dependencies importable:
#
#     bash scripts/gpu_bench.sh                  # everything under $OUT (default ./gpu_out)
#     bash scripts/gpu_bench.sh --tiny --backend cpu   # the same steps, small, on Warp's CPU
#     bash scripts/gpu_bench.sh --check-only     # step 1 alone
#     bash scripts/gpu_bench.sh -- --rule-combinations 16384   # bench options after --
#
# 1. The CUDA correctness check (check.json): the box of tests/ and its three known grasps
#    (lifted level, all on one side, tips outward), lifted on the device and on MuJoCo C, full
#    lift and early success rule (with the hooks' stop inside the lift): the known answers, and
#    the device's verdicts equal MuJoCo C's.
# 2. bench (bench/bench.json and bench.md, rewritten after every row): throughput at 16384
#    worlds, then for trimesh__octagonal_pocket and trimesh__torus every valid quadruple end to
#    end with the early success rule and with --full-lift (as `run` runs them: `auto`, the pool
#    on the GPU and its tail on MuJoCo C), and a seeded 2048 of them on MuJoCo C with the same
#    rules on all the host's cores.
#
# Exit status: 0, or 1 if the correctness check failed (the bench rows run anyway).
set -euo pipefail

BACKEND=cuda
TINY=0
CHECK_ONLY=0
EXTRA=()
while [ $# -gt 0 ]; do
  case "$1" in
    --backend) BACKEND="$2"; shift 2 ;;
    --tiny) TINY=1; shift ;;
    --check-only) CHECK_ONLY=1; shift ;;
    --) shift; EXTRA=("$@"); break ;;
    *) echo "error: scripts/gpu_bench.sh: unknown option $1 (--backend cuda|cpu, --tiny," \
            "--check-only, -- bench options)" >&2
       exit 2 ;;
  esac
done
OUT="${OUT:-./gpu_out}"
mkdir -p "$OUT"
export PYTHONPATH="${PWD}${PYTHONPATH:+:$PYTHONPATH}"

CHECK=0
python - "$BACKEND" "$OUT" <<'EOF' || CHECK=1
"""The box's known grasps on the Warp device against MuJoCo C (full lift and early rule)."""
import json
import os
import sys

import numpy as np

sys.path.insert(0, "tests")
import shapes  # noqa: E402

from wiregrasp_batch import Config, SimParams, Verdict  # noqa: E402
from wiregrasp_batch.physics.validate import validate_grasps  # noqa: E402
from wiregrasp_batch.planning.hooks import HookPoses  # noqa: E402
from wiregrasp_batch.planning.part import make_part  # noqa: E402

backend, out = sys.argv[1], sys.argv[2]
H = 0.020 + 1.5e-3
mid = np.array([[H, 0], [-H, 0], [0, H], [0, -H]])
inward = np.array([np.pi, 0.0, -np.pi / 2, np.pi / 2])
one_side = np.array([[-H, y] for y in (-0.015, -0.005, 0.005, 0.015)])
poses = HookPoses(xy_m=np.stack([mid, one_side, mid]),
                  yaw_rad=np.stack([inward, np.zeros(4), inward + np.pi]))
part = make_part(shapes.square(40.0, 10.0), "mm", "as-is")
lifts = {"full lift": dict(lift_s=0.3, settle_s=0.05, early_success=False),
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
sys.exit(0 if ok else 1)
EOF

[ "$CHECK_ONLY" = 1 ] && exit "$CHECK"

if [ "$TINY" = 1 ]; then
  python -c "import sys; sys.path.insert(0, 'tests'); import shapes; \
shapes.write_binary_stl(sys.argv[1], shapes.square(40.0, 10.0))" "$OUT/box.stl"
  PARTS=("$OUT/box.stl")
  ARGS=(--sizes 4 --nstep 101 --mujoco-nstep 20 --lift-s 1 --rule-combinations 6
        --mujoco-combinations 3)
else
  PARTS=(scenes/parts/trimesh__octagonal_pocket.stl scenes/parts/trimesh__torus.STL)
  ARGS=(--sizes 16384 --nstep 1001 --mujoco-nstep 200 --mujoco-combinations 2048)
fi
RULES=auto
[ "$BACKEND" = cpu ] && RULES=cpu
python -m wiregrasp_batch bench --backend "$RULES" --parts "${PARTS[@]}" --e2e-combinations 0 \
  "${ARGS[@]}" ${EXTRA[@]+"${EXTRA[@]}"} --out "$OUT/bench"
exit "$CHECK"
