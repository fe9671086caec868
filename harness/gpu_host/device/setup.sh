#!/usr/bin/env bash
# On the GPU machine: `source .device-parts/pN/setup.sh [warp] [ray] [mitsuba]` assembles the named
# bundles (none named: every bundle whose chunks are all present) from this part and the ones
# stashed before (stash.sh), checks their sha256, installs them into $HOME/device-site, and sets
# the environment. Later calls on the same machine: `source $HOME/device-site/setup.sh`.
# It puts $HOME/device-site and the project root (the current folder) on PYTHONPATH.
site=$HOME/device-site
d=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
if [ -f "$d/manifest.json" ] && [ "$d" != "$(cd "$site" 2>/dev/null && pwd)" ]; then
  python3 "$d/device_pack.py" setup --here "$d" --site "$site" --cache "$HOME/device-cache" "$@" \
    || { echo "setup.sh: failed (see above)" >&2; return 1 2>/dev/null || exit 1; }
  cp "$d/setup.sh" "$site/setup.sh"
fi
export PYTHONPATH="$site:$PWD${PYTHONPATH:+:$PYTHONPATH}"
export PYTHONUNBUFFERED=1
export WARP_CACHE_PATH=$HOME/warp-cache
