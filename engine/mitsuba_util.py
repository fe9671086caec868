"""Mitsuba variant selection.

Scene conversion always uses `scalar_rgb` (it works everywhere). Reference renders and
`ray_intersect` checks want a vectorised variant: `cuda_ad_rgb` on a GPU, else `llvm_ad_rgb`
when its LLVM loads, else `scalar_rgb`. A broken LLVM (15/16: "Cannot select fminimum")
aborts the whole process, so the LLVM variant is probed once in a subprocess and the answer
is cached for the life of this process.

Dr.Jit finds LLVM by globbing the system's `libLLVM*.so.*` and may pick a broken one where
several are installed (Debian 12 ships 14 and 15 beside 19), so `select_llvm()` points it at
the newest working one (`DRJIT_LIBLLVM_PATH`) before drjit is imported; `make` installs
Debian's `libllvm19` where it is missing and it can (harness/system_deps.sh).
"""
from __future__ import annotations

import functools
import glob
import os
import re
import subprocess
import sys

# LLVM 14 is refused by Dr.Jit 1.5 and 15/16 crash ("Cannot select fminimum"); 19 is the one tested.
MIN_LLVM = 19
LLVM_HINT = ("Mitsuba's llvm_ad_rgb variant needs LLVM >= 19 (Debian: apt-get install libllvm19; "
             "LLVM 14-16 do not work)")
_LLVM_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib",
              "/usr/local/lib")


def llvm_libraries() -> list[tuple[int, str]]:
    """(major version, path) of every libLLVM-N.so* on the system, newest first."""
    found = {}
    for d in _LLVM_DIRS:
        for path in glob.glob(os.path.join(d, "libLLVM*.so*")):
            m = re.match(r"libLLVM(?:-(\d+)|\.so\.(\d+))", os.path.basename(path))
            if m:
                found.setdefault(int(m.group(1) or m.group(2)), path)
    return sorted(found.items(), reverse=True)


def select_llvm() -> str | None:
    """Point Dr.Jit at the newest LLVM it can use (unless the user chose one); -> its path."""
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return os.environ["DRJIT_LIBLLVM_PATH"]
    for major, path in llvm_libraries():
        if major >= MIN_LLVM:
            os.environ["DRJIT_LIBLLVM_PATH"] = path
            return path
    return None

_PROBE = r"""
import mitsuba as mi, drjit as dr
mi.set_variant("{variant}")
x = dr.arange(mi.Float, 16)
s = mi.load_dict({{"type": "scene", "r": {{"type": "rectangle"}}}})
ray = mi.Ray3f(mi.Point3f(x * 0.01, 0, 1), mi.Vector3f(0, 0, -1))
si = s.ray_intersect(ray)
dr.eval(si.t, dr.minimum(x, 3.0))
print(float(dr.sum(si.t)[0] if hasattr(dr.sum(si.t), '__getitem__') else dr.sum(si.t)))
"""


@functools.cache
def variant_works(variant: str) -> bool:
    """True when `variant` exists and runs a tiny ray cast (checked in a subprocess)."""
    if variant == "scalar_rgb":
        return True
    if os.environ.get("PHOTONBENCH_NO_JIT") == "1":
        return False
    try:
        r = subprocess.run([sys.executable, "-c", _PROBE.format(variant=variant)],
                           capture_output=True, timeout=120, text=True)
    except (subprocess.TimeoutExpired, OSError):
        return False
    return r.returncode == 0


def best_variant(prefer_cuda: bool = True) -> str:
    """cuda_ad_rgb (GPU) > llvm_ad_rgb (working LLVM) > scalar_rgb."""
    order = (["cuda_ad_rgb"] if prefer_cuda else []) + ["llvm_ad_rgb", "scalar_rgb"]
    for v in order:
        if variant_works(v):
            return v
    return "scalar_rgb"


def set_variant(variant: str):
    """Set Mitsuba's variant and return the module."""
    import mitsuba as mi
    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi
