#!/usr/bin/env bash
# Runs experiments on the GPU machine and packs their results into $OUT/results.tar.gz.
# Usage (on the device, after the setup scripts): bash harness/gpu_bench.sh EXPERIMENT...
# Set PHOTONBENCH_GIT_COMMIT=$(git rev-parse --short HEAD) in the command: the copy there is no checkout.
set -u
export PYTHONUNBUFFERED=1
export PHOTONBENCH_CACHE=${PHOTONBENCH_CACHE:-$HOME/pbcache}
export PHOTONBENCH_SCENE_PATH=${PHOTONBENCH_SCENE_PATH:-$HOME/scenes}
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
for e in "$@"; do
  echo "== $e $(date +%T)"
  python3 -m harness bench "$e" --resume 2>&1 | grep -v "it/s\]" | tail -n 8
  # after each: a timeout keeps what is done (reports are written here, from the CSVs)
  tar czf "${OUT:-.}/results.tar.gz" $(ls reports/*/results.csv reports/*/images/* 2>/dev/null)
done
ls -la "${OUT:-.}"
