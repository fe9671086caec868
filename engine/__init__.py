"""The renderer: scenes, kd-tree, traversal strategies, kernel layouts, photons, gathering."""
import warp as _wp

# Quiet by default: no start-up banner and no per-module load lines on the CLI.
_wp.config.quiet = True
_wp.config.log_level = _wp.LOG_WARNING
# Nothing here is differentiated: no adjoint kernels (about half the compile time).
_wp.config.enable_backward = False

# Before anything imports drjit: pick a libLLVM that Dr.Jit's LLVM back end can use.
from .mitsuba_util import select_llvm as _select_llvm  # noqa: E402

_select_llvm()
