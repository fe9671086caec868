#!/usr/bin/env bash
# On the GPU machine (after the setup scripts): time the traversal-only kernels of each
# STRATEGY spec (harness/bench/profile.py syntax) and profile the first NCU specs (default 3) with
# Nsight Compute (stall reasons, memory, occupancy sections; NCU_ARGS=--set full for all); writes $OUT/timings.txt and $OUT/ncu-<n>.txt.
#   Usage: NCU=3 bash harness/gpu_host/gpu_profile.sh SPEC...
set -u
export PYTHONUNBUFFERED=1
export PHOTONBENCH_CACHE=${PHOTONBENCH_CACHE:-$HOME/pbcache}
export PHOTONBENCH_SCENE_PATH=${PHOTONBENCH_SCENE_PATH:-$HOME/scenes}
scene=${SCENE:-conference}
out=${OUT:-.}
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader | tee "$out/device.txt"
python3 -m harness.bench.profile "$scene" "$@" 2>&1 | grep -v "^Module\|^Warp" | tee "$out/timings.txt"
i=0
for s in "$@"; do
  i=$((i + 1))
  [ "$i" -gt "${NCU:-3}" ] && break
  # Only the timed launches run inside harness.bench.profile's profiler range: the first is the strategy's warm kernel.
  ncu --profile-from-start off --launch-count 1 ${NCU_ARGS:---section SpeedOfLight --section WarpStateStats --section MemoryWorkloadAnalysis --section Occupancy --section LaunchStats --section SchedulerStats --section ComputeWorkloadAnalysis --section SourceCounters} \
    python3 -m harness.bench.profile "$scene" "$s" --launches 2 --ray-types "${RAY_TYPES:-closest}" > "$out/ncu-$i.txt" 2>&1
  echo "$i $s: $(grep -E ' Duration|Registers Per Thread|Achieved Occupancy|L1/TEX Hit Rate|L2 Hit Rate' "$out/ncu-$i.txt" | tr -s ' ' | tr '\n' ';')"
done
