#!/usr/bin/env bash
# The GPU's verdicts against MuJoCo C's, in one call on a GPU machine, from the repository root
# with the package's dependencies importable (docs/performance.md, "The GPU's verdicts"):
#
#     bash scripts/gpu_verdicts.sh                      # everything under $OUT (./gpu_out)
#     bash scripts/gpu_verdicts.sh --tiny --backend cpu # the same steps, small, on Warp's CPU
#
# For each part (angle_block and microtaur_fr12 as printed: the parts whose lifts tip and are
# caught, where the backends part ways) the same seeded grasps are lifted (scripts/model_check.py)
# on MuJoCo C on all the host's cores (the reference), on the device twice (its run-to-run
# agreement), on the device with --full-lift (the early rule checked there) and with
# --deterministic at the default pool size (it must run, and what it costs). model_check's
# tables (model_check.json, model_check.md) compare each against MuJoCo C and the pairs
# cuda:cuda-again, cuda:cuda-full-lift, cuda:cuda-deterministic, of all verdicts and of those
# neither run flags marginal; every run's results.json goes into OUT/verdicts.tar.xz.
#
# Then --deterministic at a large pool: angle_block's first DET_GRASPS (8192) seeded grasps,
# 2 s lifts, on the device with and without it (OUT/deterministic.json: wall times, pool notes,
# verdicts equal).
#
# --cache-dir DIR: the decomposition cache to use (e.g. one carried to the machine).
# --no-deterministic: leave out the --deterministic runs (the slowest: ~10x the default mode).
set -euo pipefail

BACKEND=cuda
TINY=0
DETERMINISTIC=1
CACHE=()
while [ $# -gt 0 ]; do
  case "$1" in
    --backend) BACKEND="$2"; shift 2 ;;
    --tiny) TINY=1; shift ;;
    --no-deterministic) DETERMINISTIC=0; shift ;;
    --cache-dir) CACHE=(--cache-dir "$2"); shift 2 ;;
    *) echo "error: scripts/gpu_verdicts.sh: unknown option $1 (--backend cuda|cpu, --tiny," \
            "--no-deterministic, --cache-dir DIR)" >&2
       exit 2 ;;
  esac
done
OUT="${OUT:-./gpu_out}"
mkdir -p "$OUT"
export PYTHONPATH="${PWD}${PYTHONPATH:+:$PYTHONPATH}"

if [ "$BACKEND" = cuda ]; then
  VARIANTS=(default cuda cuda-again cuda-full-lift cuda-deterministic)
  PAIRS=(cuda:cuda-again cuda:cuda-full-lift cuda:cuda-deterministic)
  if [ "$DETERMINISTIC" = 0 ]; then
    VARIANTS=(default cuda cuda-again cuda-full-lift); PAIRS=(cuda:cuda-again cuda:cuda-full-lift)
  fi
else  # the same variants on Warp's CPU device (the script's own test)
  VARIANTS=(default warp-cpu)
  PAIRS=(warp-cpu:default)
fi
if [ "$TINY" = 1 ]; then
  python -c "import sys; sys.path.insert(0, 'tests'); import shapes; \
shapes.write_binary_stl(sys.argv[1], shapes.square(40.0, 10.0))" "$OUT/box.stl"
  PARTS=("$OUT/box.stl")
  SIZE=(--grasps 3 --lift-s 0.3)
  RUN=(--settle-s 0.05 --lift-ramp-s 0.02)
else
  PARTS=(scenes/parts/trimesh__angle_block.STL
         scenes/parts/pybullet__quadruped_microtaur_fr12_h101.stl)
  SIZE=(--grasps "${GRASPS:-1024}" --lift-s 10)
  RUN=()
fi
python scripts/model_check.py --parts "${PARTS[@]}" --out "$OUT/verdicts" "${SIZE[@]}" \
  --variants "${VARIANTS[@]}" --pairs "${PAIRS[@]}" -- ${RUN[@]+"${RUN[@]}"} \
  ${CACHE[@]+"${CACHE[@]}"}
cp "$OUT/verdicts/model_check.json" "$OUT/verdicts/model_check.md" "$OUT/"
tar -C "$OUT" -cJf "$OUT/verdicts.tar.xz" \
  $(cd "$OUT" && find verdicts -name results.json -o -name wall_s.txt)

# --deterministic at a large pool, against the default mode on the same grasps
[ "$DETERMINISTIC" = 0 ] && exit 0
if [ "$TINY" = 1 ]; then DET=(--max-combinations 3 --lift-s 0.3 "${RUN[@]}"); PART="$OUT/box.stl"
else DET=(--max-combinations "${DET_GRASPS:-8192}" --lift-s 2); PART=scenes/parts/trimesh__angle_block.STL; fi
for mode in default deterministic; do
  extra=(); [ "$mode" = deterministic ] && extra=(--deterministic)
  python -m wiregrasp_batch run "$PART" --out "$OUT/det_$mode" --quiet --trials 0 \
    --backend "$BACKEND" "${DET[@]}" ${extra[@]+"${extra[@]}"} ${CACHE[@]+"${CACHE[@]}"} || true
done
python - "$OUT" <<'PY'
import json, os, sys
out = sys.argv[1]
docs = {m: json.load(open(os.path.join(out, f"det_{m}", "results.json")))
        for m in ("default", "deterministic")
        if os.path.exists(os.path.join(out, f"det_{m}", "results.json"))}
row = {m: {k: d["summary"].get(k) for k in ("n_combinations", "simulate_seconds", "wall_seconds",
                                             "grasps_per_s", "backend", "device", "notes")}
       for m, d in docs.items()}
if len(docs) == 2:
    a, b = (docs[m]["combinations"] for m in ("default", "deterministic"))
    row["verdicts_equal"] = sum(x["verdict"] == y["verdict"] for x, y in zip(a, b)) / len(a)
json.dump(row, open(os.path.join(out, "deterministic.json"), "w"), indent=1)
print("deterministic:", json.dumps(row))
PY
