#!/usr/bin/env bash
# On the GPU machine, in a call that carries this part (.device-parts/pK): keep its chunks in
# $HOME/device-cache, outside the work tree (copied afresh each call), for setup.sh in a later call.
set -euo pipefail
d=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
mkdir -p "$HOME/device-cache"
shopt -s nullglob
chunks=("$d"/*.[0-9][0-9][0-9])
cp "${chunks[@]}" "$d/manifest.json" "$HOME/device-cache/"
echo "stashed $(basename "$d"): $(cd "$d" && ls *.[0-9][0-9][0-9] | tr '\n' ' ')($(du -ch "${chunks[@]}" | tail -1 | cut -f1))"
