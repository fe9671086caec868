#!/usr/bin/env bash
# On the GPU machine (after the set-up scripts): the data of every report in one session, from
# one commit: every experiment (harness/gpu_host/gpu_bench.sh: $OUT/results.tar.gz, resumable across
# calls on the same machine), the equal-time study with every estimator
# ($OUT/equal-time.tar.gz), the Conference estimator study ($OUT/estimators.tar.gz) and, where
# Ray is installed, the cluster overhead ($OUT/cluster.tar.gz). Back here: bash harness/gpu_host/gpu_collect.sh FILES_AT
#   Usage: PHOTONBENCH_GIT_COMMIT=<short sha> bash harness/gpu_host/gpu_regenerate.sh
# In parts (short device leases): EXPERIMENTS="traversal table1" (empty: none) picks the
# experiments (default: all, the traversal ones first so that a lease cut short keeps them),
# STUDIES=0 skips the studies, CLUSTER=0 the cluster overhead.
set -u
here=$(cd "$(dirname "$0")" && pwd)
: "${PHOTONBENCH_GIT_COMMIT:?set PHOTONBENCH_GIT_COMMIT to the commit of this working tree}"
export PHOTONBENCH_CACHE=${PHOTONBENCH_CACHE:-$HOME/pbcache} PHOTONBENCH_SCENE_PATH=${PHOTONBENCH_SCENE_PATH:-$HOME/scenes}
bash "$here/gpu_bench.sh" ${EXPERIMENTS-traversal-goal traversal-scenes table1 traversal scaling registers photons photon-cells stages split-vs-multipass stack-depth build}
[ "${STUDIES:-1}" = 0 ] && exit 0
et=$HOME/results/equal-time
if [ ! -f "$et/cornell-glass.csv" ]; then
  mkdir -p "$et"
  python3 -m harness equal-time cornell-box cornell-glass --estimators all --device cuda:0 --ref-spp 32768 \
    --out-dir "$et" 2>&1 | grep -v "it/s\]" | tail -n 4
fi
(cd "$HOME/results" && tar czf "${OUT:-.}/equal-time.tar.gz" equal-time/*.csv)
# Issue 14's Conference goal: every estimator within 1 s against the committed reference (needs
# the metrics bundle: harness/gpu_host/gpu_estimator_study.sh).
bash "$here/gpu_estimator_study.sh" 1.0
# Issue 16's cluster overhead (needs the ray bundle), packed as one file ($OUT holds at most 8).
if [ "${CLUSTER:-1}" != 0 ] && python3 -c "import ray" 2>/dev/null; then
  if [ ! -f "$HOME/results/cluster/results.csv" ]; then
    OUT=$HOME/results bash "$here/gpu_cluster_overhead.sh" 2>&1 | grep -v "it/s\]" | tail -n 6
  fi
  (cd "$HOME/results" && tar czf "${OUT:-.}/cluster.tar.gz" cluster)
fi
