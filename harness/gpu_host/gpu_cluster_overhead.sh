#!/usr/bin/env bash
# Issue 16 on the GPU machine: Conference, 2M photons x 8 passes, `--device cuda:0` against
# `--cluster local` (harness/studies/cluster_overhead.py), REPEATS timed pairs after a warm-up pair, into
# $OUT/cluster/results.csv (+ README.md and the plot, written there from it; copy the folder to
# reports/cluster/ here, or regenerate with `python -m harness.studies.cluster_overhead report CSV`).
# Usage (after `source .device-parts/p4/setup.sh warp ray scenes mitsuba metrics`: the scene loads
# through Mitsuba; or `source $HOME/device-site/setup.sh`):
#   PHOTONBENCH_GIT_COMMIT=<commit> bash harness/gpu_host/gpu_cluster_overhead.sh [REPEATS]
set -euo pipefail
: "${PHOTONBENCH_GIT_COMMIT:?set PHOTONBENCH_GIT_COMMIT=\$(git rev-parse --short HEAD) in the command}"
export PYTHONUNBUFFERED=1
export PHOTONBENCH_CACHE=${PHOTONBENCH_CACHE:-$HOME/pbcache}
export PHOTONBENCH_SCENE_PATH=${PHOTONBENCH_SCENE_PATH:-$HOME/scenes:$PWD/scenes:$PWD/../shared/scenes:$PWD/shared/scenes}
export RAY_USAGE_STATS_ENABLED=0  # no network there
out=$(cd "${OUT:-.}" && pwd)/cluster
mkdir -p "$out"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
python3 -c "import warp, ray; print('warp', warp.__version__, 'ray', ray.__version__)"
python3 -m harness.studies.cluster_overhead run --scene conference --photons 2M --passes 8 --device cuda:0 \
    --repeats "${1:-5}" --warmup 1 --out "$out/results.csv"
python3 -m harness.studies.cluster_overhead report "$out/results.csv"
