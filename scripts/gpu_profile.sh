#!/usr/bin/env bash
# Second GPU call on a warm machine (after gpu_session.sh): where a step's time goes, and the
# levers (solver, line search, CCD, broadphase) with their verdict agreement. Tables under $OUT.
source .gpuB/install.sh || exit 1
export PYTHONPATH=/tmp/site:. WIREGRASP_CACHE_DIR=$PWD/.wgcache PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
filter() { grep --line-buffered -v -e 'overflow' -e 'limit reached'; }
timeout ${PROFILE_S:-540} python3 scripts/step_profile.py "$OUT/profile" --sizes ${SIZES:-64 300 1024 8192} \
  --levers 2>&1 | filter | tee "$OUT/profile.log"
