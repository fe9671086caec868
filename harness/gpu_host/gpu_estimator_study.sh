#!/usr/bin/env bash
# Issue 14's Conference goal on the GPU machine (after `source .device-parts/p4/setup.sh warp ray
# scenes mitsuba metrics` or `source $HOME/device-site/setup.sh`): every estimator within BUDGET s
# of GPU time against the committed reference. Its metrics need OpenEXR, flip-evaluator and
# colour-science, which the machine lacks: the `metrics` bundle of harness/gpu_host/device_pack.sh. Writes
# $OUT/estimators.tar.gz (results.csv, README.md, the PNGs and the panel; the EXRs stay there).
# Resumable like gpu_bench.sh: where $HOME/results/estimators/results.csv exists it only packs it.
# Back here: bash harness/gpu_host/gpu_collect.sh FILES_AT
#   Usage: PHOTONBENCH_GIT_COMMIT=<commit> bash harness/gpu_host/gpu_estimator_study.sh [BUDGET]
set -euo pipefail
: "${PHOTONBENCH_GIT_COMMIT:?set PHOTONBENCH_GIT_COMMIT to the commit of this working tree}"
export PYTHONUNBUFFERED=1 PHOTONBENCH_CACHE=${PHOTONBENCH_CACHE:-$HOME/pbcache}
export PHOTONBENCH_SCENE_PATH=${PHOTONBENCH_SCENE_PATH:-$HOME/scenes}
python3 -c "import OpenEXR, flip_evaluator, colour" 2>/dev/null \
  || { echo "gpu_estimator_study.sh: OpenEXR, flip-evaluator or colour-science missing: set up the metrics bundle" >&2; exit 1; }
res=$HOME/results
mkdir -p "$res"
if [ ! -f "$res/estimators/results.csv" ]; then
  python3 -m harness estimator-study conference --device cuda:0 --budget "${1:-1.0}" --out-dir "$res/estimators" 2>&1 \
    | grep -v "it/s\]"
fi
(cd "$res" && tar czf "$(cd "${OUT:-.}" && pwd)/estimators.tar.gz" estimators/*.csv estimators/*.png estimators/README.md)
