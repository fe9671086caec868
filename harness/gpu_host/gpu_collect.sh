#!/usr/bin/env bash
# Here, after harness/gpu_host/gpu_regenerate.sh ran on the GPU machine: unpack its tarballs (the
# folder the device tool copied them to) into reports/ and regenerate every report, the
# equal-time study's and the README's results section.
#   Usage: bash harness/gpu_host/gpu_collect.sh DIR
set -euo pipefail
dir=${1:?the folder holding results.tar.gz (and equal-time.tar.gz)}
py=${PYTHON:-.venv/bin/python}
tar xzf "$dir/results.tar.gz" -C reports
for csv in $(tar tzf "$dir/results.tar.gz" | grep '/results.csv$'); do
  "$py" -m harness report "$(dirname "$csv")"
done
if [ -f "$dir/equal-time.tar.gz" ]; then
  tar xzf "$dir/equal-time.tar.gz" -C reports
  "$py" -m harness equal-time --report-only -
fi
if [ -f "$dir/estimators.tar.gz" ]; then
  tar xzf "$dir/estimators.tar.gz" -C reports
  "$py" -m harness estimator-study conference --report-only --out-dir reports/estimators
fi
if [ -f "$dir/cluster.tar.gz" ]; then
  tar xzf "$dir/cluster.tar.gz" -C reports
  "$py" -m harness.studies.cluster_overhead report reports/cluster/results.csv
fi
"$py" -m harness report --readme
