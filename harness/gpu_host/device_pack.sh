#!/usr/bin/env bash
# Packs what the GPU machine lacks (Python 3.12, x86-64): warp-lang, pydantic with its dependencies,
# mitsuba + drjit, ray[client] with its dependencies, the external meshes and the metric libraries
# (OpenEXR, flip-evaluator, colour-science), into parts that each fit one call beside the work tree:
#   PART = PART_MIB (default 64: one transfer's limit) - (tracked + untracked-not-ignored files) - MARGIN_MIB (default 7).
# Run from the project root:   bash harness/gpu_host/device_pack.sh
# Writes (git-ignored via .git/info/exclude) .device-parts/p0 ... pN, each with its chunk files,
# manifest.json, device_pack.py, setup.sh and stash.sh (README, "GPU machine set-up", says which
# call carries which part). Pack again whenever the tree grows past the margin: the parts are cut
# for the tree's size now. Downloads are cached in ~/.cache/device-pack/ (warp and mitsuba
# tarballs: ../shared/device/pack.sh's, run first where they are missing).
# BUNDLES picks the bundles (default: all six). py (pydantic, which every bench run reads its
# experiment file through) is added to any choice: BUNDLES="warp scenes mitsuba" is what the ray
# experiments (traversal-goal, table1, ...) need, and packs warp, py, scenes and mitsuba.
set -euo pipefail
py=${PYTHON:-python3}
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
BUNDLES=$($py "$here/device_pack.py" bundles ${BUNDLES:-}) || exit 2   # checked, py added, in pack order
want() { [[ " $BUNDLES " == *" $1 "* ]]; }
WARP=${WARP_VERSION:-1.19.0}; MI=${MITSUBA_VERSION:-3.9.1}; DRJIT=${DRJIT_VERSION:-1.5.0}; RAY=${RAY_VERSION:-2.40.0}
EXR=${OPENEXR_VERSION:-3.5.3}; FLIP=${FLIP_VERSION:-1.7}; COLOUR=${COLOUR_VERSION:-0.4.7}
root=$(git rev-parse --show-toplevel); cd "$root"
venv_py=${VENV_PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo ../main/.venv/bin/python )}
cache=${XDG_CACHE_HOME:-$HOME/.cache}/device-pack
wm=$cache/warp$WARP-mi$MI-drjit$DRJIT
if [ ! -f "$wm/warp.tar.xz" ] || [ ! -f "$wm/mitsuba.tar.xz" ]; then
  WARP_VERSION=$WARP MITSUBA_VERSION=$MI DRJIT_VERSION=$DRJIT bash ../shared/device/pack.sh
fi
exclude=$(git rev-parse --git-path info/exclude)
grep -qx '/.device-parts/' "$exclude" 2>/dev/null || echo '/.device-parts/' >> "$exclude"

# ray[client] and every dependency, at the versions the local .venv runs (pip freeze)
rc=$cache/ray$RAY
if want ray && [ ! -f "$rc/ray.tar.xz" ]; then
  mkdir -p "$rc/whl"
  "$venv_py" -m pip freeze > "$rc/pins.txt" 2>/dev/null || : > "$rc/pins.txt"
  $py harness/gpu_host/device_pack.py wheels "ray[client]==$RAY" --dest "$rc/whl" --pins "$rc/pins.txt" --json "$rc/wheels.json"
  # ray/jars: Ray's Java workers; ray/rllib: reinforcement learning. Neither is imported here.
  $py harness/gpu_host/device_pack.py dists-bundle --wheels-json "$rc/wheels.json" --dest "$rc/whl" --out "$rc/ray.tar.xz" \
      --exclude ray/jars/ --exclude ray/rllib/
fi

# pydantic (harness.bench.schema: the experiment files' models) and its dependencies (pydantic-core,
# annotated-types, typing-extensions, typing-inspection), at the .venv's versions (pip freeze)
PYD=${PYDANTIC_VERSION:-$("$venv_py" -c 'import pydantic; print(pydantic.VERSION)' 2>/dev/null || echo 2.14.4)}
pc=$cache/pydantic$PYD
if want py && [ ! -f "$pc/py.tar.xz" ]; then
  mkdir -p "$pc/whl"
  "$venv_py" -m pip freeze > "$pc/pins.txt" 2>/dev/null || : > "$pc/pins.txt"
  $py harness/gpu_host/device_pack.py wheels "pydantic==$PYD" --dest "$pc/whl" --pins "$pc/pins.txt" --json "$pc/wheels.json"
  $py harness/gpu_host/device_pack.py dists-bundle --wheels-json "$pc/wheels.json" --dest "$pc/whl" --out "$pc/py.tar.xz"
fi

# the external meshes the experiments read (not in the repository), for $HOME/scenes there:
# Conference, the chair of chairs-N and cornell-chair, Sponza, the Cornell-box OBJs (~1.8 MB)
sc=$cache/scenes-v2.tar.xz
if want scenes && [ ! -f "$sc" ]; then
  tar -C ../shared/scenes --dereference -cf - conference chair sponza cornell-box README.md \
    | xz -T0 -9 > "$sc.tmp" && mv "$sc.tmp" "$sc"
fi

# the estimator study's metric libraries, which the machine lacks (it has scipy and scikit-image):
# OpenEXR, flip-evaluator and colour-science at the .venv's versions, unpacked flat into the site
mt=$cache/metrics-exr$EXR-flip$FLIP-colour$COLOUR.tar.xz
if want metrics && [ ! -f "$mt" ]; then
  rm -rf "$cache/mw" "$cache/mx" && mkdir -p "$cache/mw" "$cache/mx"
  $py -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
      --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
      -d "$cache/mw" "OpenEXR==$EXR" "flip-evaluator==$FLIP" "colour-science==$COLOUR"
  $py -c 'import sys, zipfile; [zipfile.ZipFile(w).extractall(sys.argv[1]) for w in sys.argv[2:]]' "$cache/mx" "$cache"/mw/*.whl
  (cd "$cache/mx" && tar -cf - .) | xz -T0 -6 > "$mt.tmp" && mv "$mt.tmp" "$mt"; rm -rf "$cache/mx"
fi

# the files a call carries: tracked and untracked-not-ignored ones that are there (a tracked file
# deleted but not yet committed is not carried)
tree=$(git ls-files -z --cached --others --exclude-standard | $py -c 'import os, sys
print(sum(os.lstat(p).st_size for p in sys.stdin.buffer.read().split(b"\0") if p and os.path.lexists(p)))')
# MARGIN_MIB: room for the tree to grow (new reports) before the parts must be cut again
part=$(( ${PART_MIB:-64} * 1024 * 1024 - tree - ${MARGIN_MIB:-7} * 1024 * 1024 ))
echo "tree $tree bytes -> part size $part bytes"
declare -A spec=([warp]="$wm/warp.tar.xz" [py]="$pc/py.tar.xz:$pc/wheels.json" [ray]="$rc/ray.tar.xz:$rc/wheels.json"
                 [scenes]="$sc@scenes" [mitsuba]="$wm/mitsuba.tar.xz" [metrics]="$mt")
args=(); for b in $BUNDLES; do args+=("$b=${spec[$b]}"); done
$py harness/gpu_host/device_pack.py split --out .device-parts --part-size "$part" "${args[@]}"
