#!/usr/bin/env bash
# One full GPU call: checks, then benchmarks, tables under $OUT. Run from the repo root on the
# GPU machine after .gpuA was copied to /root/gpuA (see the developers' brief).
source .gpuB/install.sh || exit 1
export PYTHONPATH=/tmp/site:. WIREGRASP_CACHE_DIR=$PWD/.wgcache PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
filter() { grep --line-buffered -v -e 'overflow' -e 'limit reached'; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
nproc | tee -a "$OUT/gpu.txt"
timeout ${CHECK_S:-200} python3 scripts/gpu_check.py "$OUT" 2>&1 | filter | tee "$OUT/check.log"
timeout ${BENCH_S:-330} python3 -m wiregrasp_batch bench --parts ${PARTS:-examples/angle_block.stl scenes/parts/pybullet__quadruped_microtaur_fr12_h101.stl} \
  --out "$OUT/bench" --sizes ${SIZES:-256 1024 4096 8192 16384} --nstep 1001 --mujoco-nstep 200 \
  --e2e-combinations 300 2>&1 | filter | tee "$OUT/bench.log"
