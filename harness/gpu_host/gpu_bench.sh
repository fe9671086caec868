#!/usr/bin/env bash
# Runs experiments on the GPU machine into $HOME/results/<experiment>/results.csv (resumable
# across calls on the same machine: the work tree there is copied afresh each call) and packs
# them into $OUT/results.tar.gz; the reports are written back here from the CSVs.
# Usage (on the device, after the setup scripts): bash harness/gpu_host/gpu_bench.sh EXPERIMENT...
# Set PHOTONBENCH_GIT_COMMIT=$(git rev-parse --short HEAD) in the command: the copy there is no
# checkout (the bench refuses to run without a commit).
set -u
export PYTHONUNBUFFERED=1
export PHOTONBENCH_CACHE=${PHOTONBENCH_CACHE:-$HOME/pbcache}
export PHOTONBENCH_SCENE_PATH=${PHOTONBENCH_SCENE_PATH:-$HOME/scenes}
res=$HOME/results
out=$(cd "${OUT:-.}" && pwd)
pack() { (cd "$res" && tar czf "$out/.results.tar.gz" */results.csv $(ls -d */images 2>/dev/null) 2>/dev/null \
          && mv "$out/.results.tar.gz" "$out/results.tar.gz"); }
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
for e in "$@"; do
  echo "== $e $(date +%T)"
  mkdir -p "$res/$e"
  python3 -m harness bench "$e" --resume ${BENCH_ARGS:-} --out "$res/$e/results.csv" 2>&1 | grep -v "it/s\]" | tail -n 8 &
  bench=$!
  # pack every 15 s while it runs: a timeout keeps what is done
  while kill -0 $bench 2>/dev/null; do sleep 15; pack; done
  wait $bench; pack
done
ls -la "$out"
