#!/usr/bin/env bash
# The GPU rows of docs/performance.md ("Early decision") in one call, on a GPU machine, from the
# repository root with the package's dependencies importable:
#
#     bash scripts/gpu_bench.sh                  # everything under $OUT (default ./gpu_out)
#     bash scripts/gpu_bench.sh --tiny --backend cpu   # the same steps, small, on Warp's CPU
#     bash scripts/gpu_bench.sh --check-only     # step 1 alone
#     bash scripts/gpu_bench.sh --sweep-only     # step 3 alone
#     bash scripts/gpu_bench.sh -- --rule-combinations 16384   # bench options after --
#
# 1. The CUDA correctness check (scripts/gpu_check.py, check.json): the box of tests/ and its
#    three known grasps (lifted level, all on one side, tips outward), lifted on the device
#    and on MuJoCo C, full lift and early success rule (with the hooks' stop inside the lift):
#    the known answers, and the device's verdicts equal MuJoCo C's.
# 2. bench (bench/bench.json and bench.md, rewritten after every row): throughput at 16384
#    worlds, then for trimesh__octagonal_pocket and trimesh__torus every valid quadruple end to
#    end with the early success rule and with --full-lift (as `run` runs them: `auto`, the pool
#    on the GPU and its tail on MuJoCo C), and a seeded 2048 of them on MuJoCo C with the same
#    rules on all the host's cores.
# 3. The sweep row (sweep/sweep_rate.json, scripts/sweep_rate.py): `sweep` over the 11 shipped
#    configurations at the defaults (scenes/parts/, and angle_block laid flat: a sweep of its
#    own), cold (an empty --cache-dir: every CoACD decomposition computed) then warm (the same
#    cache again, into new folders), each sweep's rate (its OUT/sweep.json: parts/h, grasps/s,
#    the validating device's busy share) side by side and in all. --tiny: a box, small. A sweep
#    killed midway (a time limit) keeps in its sweep.json the figures of the parts it stored:
#    `python scripts/sweep_rate.py $OUT/sweep` tabulates them afterwards, marked unfinished.
#
# Exit status: 0, or 1 if the correctness check failed or a sweep left no rate (the other
# rows run anyway).
set -euo pipefail

BACKEND=cuda
TINY=0
CHECK_ONLY=0
SWEEP_ONLY=0
EXTRA=()
while [ $# -gt 0 ]; do
  case "$1" in
    --backend) BACKEND="$2"; shift 2 ;;
    --tiny) TINY=1; shift ;;
    --check-only) CHECK_ONLY=1; shift ;;
    --sweep-only) SWEEP_ONLY=1; shift ;;
    --) shift; EXTRA=("$@"); break ;;
    *) echo "error: scripts/gpu_bench.sh: unknown option $1 (--backend cuda|cpu, --tiny," \
            "--check-only, --sweep-only, -- bench options)" >&2
       exit 2 ;;
  esac
done
OUT="${OUT:-./gpu_out}"
mkdir -p "$OUT"
export PYTHONPATH="${PWD}${PYTHONPATH:+:$PYTHONPATH}"

CHECK=0
RULES=auto
[ "$BACKEND" = cpu ] && RULES=cpu
if [ "$SWEEP_ONLY" = 0 ]; then
  python scripts/gpu_check.py "$BACKEND" "$OUT" || CHECK=1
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
  python -m wiregrasp_batch bench --backend "$RULES" --parts "${PARTS[@]}" \
    --e2e-combinations 0 "${ARGS[@]}" ${EXTRA[@]+"${EXTRA[@]}"} --out "$OUT/bench"
fi

# the sweep row: a fresh folder and an empty cache, then the same cache again
SW="$OUT/sweep"
rm -rf "$SW"
mkdir -p "$SW/in"
if [ "$TINY" = 1 ]; then
  python -c "import sys; sys.path.insert(0, 'tests'); import shapes; \
shapes.write_binary_stl(sys.argv[1], shapes.square(40.0, 10.0))" "$SW/in/box.stl"
  SWEPT="$SW/in"
  FLAT="$SW/in/box.stl"
  SWEEP_ARGS=(--max-combinations 4 --lift-s 0.3 --settle-s 0.05 --lift-ramp-s 0.02 --trials 2
              --fixed-trials --workers 1)
else
  SWEPT=scenes/parts
  FLAT=scenes/parts/trimesh__angle_block.STL
  SWEEP_ARGS=()
fi
for PHASE in cold warm; do
  python -m wiregrasp_batch sweep "$SWEPT" --out "$SW/$PHASE/parts" --cache-dir "$SW/cache" \
    --backend "$RULES" --quiet ${SWEEP_ARGS[@]+"${SWEEP_ARGS[@]}"} || true
  python -m wiregrasp_batch sweep "$FLAT" --out "$SW/$PHASE/angle_block_flat" \
    --orientation flat --cache-dir "$SW/cache" --backend "$RULES" --quiet \
    ${SWEEP_ARGS[@]+"${SWEEP_ARGS[@]}"} || true
done
python scripts/sweep_rate.py "$SW" || CHECK=1
exit "$CHECK"
