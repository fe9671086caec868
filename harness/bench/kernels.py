"""The `kernels` rows: registers, local memory and occupancy of every kernel of a (strategy,
layout) frame, one row per kernel."""
from __future__ import annotations

from harness.bench import frames
from harness.provenance import device_environment

__all__ = ["measure_kernels"]


def measure_kernels(strategy: str = "local-stack", layout: str = "uber", device: str = "best",
                    scene: str = "cornell-box", ray_type: str = "primary+shadow", kd_params: dict | None = None,
                    defines: dict | None = None, **_ignored) -> dict:
    """Registers, local memory and occupancy of every kernel of a (strategy, layout) frame
    (`defines`: an XML scene's `$name` values, bench --define)."""
    from engine.kernel_info import kernel_attributes
    from engine.layouts import get_layout
    from engine.timing import StageTimer
    from engine.tracer import resolve_device
    device = resolve_device(device)
    tr = frames.cached_tracer(frames.scene_key(scene, 32, 32, defines), strategy, (), device, frames.cache_key(kd_params))
    lay = get_layout(layout)
    lay.frame(tr, ray_type, StageTimer(device, enabled=False))  # compiles and loads every kernel
    rows = [kernel_attributes(k, device) for k in lay.kernels(tr, ray_type)]
    return {"kernels": rows, **device_environment(device)}
