#!/usr/bin/env bash
# One full GPU call: checks, benchmarks, then a step profile in the time left; tables under
# $OUT. Run from the repo root on the GPU machine after .gpuA was copied to /root/gpuA (see the
# developers' brief). TOTAL_S bounds the whole call (the device allows 600 s a command).
# STAGES picks what runs (default all four, in this order): a machine taken back mid-call
# returns nothing, so on a warm machine the stages can go in separate calls, e.g.
# STAGES="bench" then STAGES="crossover profile parts" (installed packages and compiled kernels
# stay on the machine between calls). E2E=0 leaves the end to end out of the bench, so that the
# throughput table comes back from a shorter call (E2E sets its quadruples, default 300).
source .gpuB/install.sh || exit 1
export PYTHONPATH=/tmp/site:. WIREGRASP_CACHE_DIR=$PWD/.wgcache PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
TOTAL_S=${TOTAL_S:-570}
left() { echo $(( TOTAL_S - SECONDS )); }
STAGES=" ${STAGES:-bench crossover profile parts} "
on() { [[ "$STAGES" == *" $1 "* ]]; }
# the time held back for the later stages, only where they run
hold() { local s=0; on crossover && [ "$1" = bench ] && s=$(( s + ${XO_S:-100} ));
  on profile && [ "$1" != profile ] && s=$(( s + ${PROFILE_S:-120} )); on parts && s=$(( s + ${PARTS_S:-60} )); echo $s; }
filter() { grep --line-buffered -v -e 'overflow' -e 'limit reached'; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
nproc | tee -a "$OUT/gpu.txt"
CHECK_S=${CHECK_S:-150}  # 0: skip the box check
[ "$CHECK_S" -gt 0 ] && timeout $CHECK_S python3 scripts/gpu_check.py "$OUT" 2>&1 | filter | tee "$OUT/check.log"
b=$(( $(left) - $(hold bench) ))
echo "bench: $b s"
# First the main part at every size, with the end to end (three ways) right after its rows;
# the other parts come last, into bench_parts/.
on bench && [ $b -gt 30 ] && timeout $b python3 -m wiregrasp_batch bench --parts ${PART:-examples/angle_block.stl} \
  --out "$OUT/bench" --sizes ${SIZES:-8192 16384 32768 65536} --nstep 1001 --mujoco-nstep 200 \
  --e2e-combinations ${E2E:-300} 2>&1 | filter | tee "$OUT/bench.log"
# The end to end on the GPU and on MuJoCo C (16 cores) at growing sizes: where auto's
# crossover lies.
x=$(( $(left) - $(hold crossover) ))
echo "crossover: $x s"
on crossover && [ $x -gt 30 ] && timeout $x python3 scripts/e2e_crossover.py "$OUT/crossover" \
  --sizes ${XSIZES:-1000 3000} 2>&1 | filter | tee "$OUT/crossover.log"
p=$(( $(left) - $(hold profile) ))
echo "profile: $p s"
# "block dims 16" is left out: on the H100 of session 18 it failed to build warp's tile
# Cholesky (libmathdx potrf LTO); LEVERS='--lever "block dims 16"' still runs it
on profile && [ $p -gt 20 ] && timeout $p python3 scripts/step_profile.py "$OUT/profile" \
  --sizes ${PROFILE_SIZES:-300 16384} ${LEVERS:---lever "defaults (rerun)" --lever "iterations 20" --lever "iterations 12" --lever "block dims 128/64"} 2>&1 | filter | tee "$OUT/profile.log"
b=$(( $(left) - 5 ))
echo "bench, other parts: $b s"
on parts && [ $b -gt 30 ] && timeout $b python3 -m wiregrasp_batch bench \
  --parts ${PARTS:-scenes/parts/*.[sS][tT][lL]} --out "$OUT/bench_parts" \
  --sizes ${PART_SIZES:-8192} --nstep 1001 --mujoco-nstep 200 --e2e-combinations 0 \
  2>&1 | filter | tee "$OUT/bench_parts.log"
echo "done in $SECONDS s"
