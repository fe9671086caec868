#!/usr/bin/env bash
# Packs what the GPU machine lacks (Python 3.12, x86-64): warp-lang, mitsuba + drjit, ray[client]
# with its dependencies, the external meshes and the metric libraries (OpenEXR, flip-evaluator,
# colour-science), into parts that each fit one call beside the work tree:
#   PART = 64 MiB - (tracked + untracked-not-ignored files) - MARGIN_MIB (default 7 MiB).
# Run from the project root:   bash harness/gpu_host/device_pack.sh
# Writes (git-ignored via .git/info/exclude) .device-parts/p0 ... pN, each with its chunk files,
# manifest.json, device_pack.py, setup.sh and stash.sh (README, "GPU machine set-up", says which
# call carries which part). Pack again whenever the tree grows past the margin: the parts are cut
# for the tree's size now. Downloads are cached in ~/.cache/device-pack/ (warp and mitsuba
# tarballs: ../shared/device/pack.sh's, run first where they are missing).
# BUNDLES picks the bundles (default: all five). BUNDLES="warp scenes mitsuba" is what the ray
# experiments (traversal-goal, table1, ...) need: four parts instead of five, one call fewer.
set -euo pipefail
BUNDLES=${BUNDLES:-warp ray scenes mitsuba metrics}
want() { [[ " $BUNDLES " == *" $1 "* ]]; }
for b in $BUNDLES; do
  case $b in warp|ray|scenes|mitsuba|metrics) ;; *) echo "device_pack.sh: unknown bundle '$b' (warp ray scenes mitsuba metrics)" >&2; exit 2;; esac
done
WARP=${WARP_VERSION:-1.19.0}; MI=${MITSUBA_VERSION:-3.9.1}; DRJIT=${DRJIT_VERSION:-1.5.0}; RAY=${RAY_VERSION:-2.40.0}
EXR=${OPENEXR_VERSION:-3.5.3}; FLIP=${FLIP_VERSION:-1.7}; COLOUR=${COLOUR_VERSION:-0.4.7}
root=$(git rev-parse --show-toplevel); cd "$root"
py=${PYTHON:-python3}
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

# --files0-from: one du over every file (xargs may split the list and print several totals)
tree=$(git ls-files -z --cached --others --exclude-standard | du -cb --files0-from=- | tail -1 | cut -f1)
# MARGIN_MIB: room for the tree to grow (new reports) before the parts must be cut again
part=$(( 64 * 1024 * 1024 - tree - ${MARGIN_MIB:-7} * 1024 * 1024 ))
echo "tree $tree bytes -> part size $part bytes"
declare -A spec=([warp]="$wm/warp.tar.xz" [ray]="$rc/ray.tar.xz:$rc/wheels.json" [scenes]="$sc@scenes"
                 [mitsuba]="$wm/mitsuba.tar.xz" [metrics]="$mt")
args=(); for b in warp ray scenes mitsuba metrics; do want $b && args+=("$b=${spec[$b]}"); done
$py harness/gpu_host/device_pack.py split --out .device-parts --part-size "$part" "${args[@]}"
