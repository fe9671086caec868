"""What the measures of every row kind share: the cached scenes, tracers and reference frames,
the frame's rays in each ray order with the reference strategy's answers on them, the hit
comparisons and the timing summary.

Timing a GPU person would trust: the strategy is validated against the reference strategy
(local-stack, uber) on the same rays first and refused if it disagrees; warm-up frames
keep compilation and first-touch out; each repeat is timed with CUDA events around the
kernels (perf_counter + synchronize on the CPU); the median and spread are reported; rays
are counted exactly (primary rays plus the shadow rays actually cast).

The caches are functools.cache'd functions of this module; the measures call them as
``frames.frame_rays(...)`` (looked up here at each call), so a test that replaces one here
replaces it for every measure.
"""
from __future__ import annotations

import functools
import statistics

import numpy as np

from engine.errors import PhotonbenchError

__all__ = ["REFERENCE", "T_REL", "MISMATCH_FRACTION", "T_REL_PEER", "PEER_MISMATCH_FRACTION", "PEER_VALIDATION",
           "TRAVERSAL_RAY_TYPES", "RAY_ORDERS", "TILE", "TIMING_METHODS", "cached_scene", "cache_key", "scene_key",
           "cached_tracer", "reference_frame", "compare_hits", "compare_any", "ray_permutation", "frame_rays",
           "device_rays", "no_shadow_rays", "timing_method", "timing_summary"]

REFERENCE = ("local-stack", "uber")
T_REL = 1e-5
# Rays a kd-tree strategy may disagree on and still be timed (reported in `mismatches`):
# about one in a million boundary rays (a shadow ray grazing a cell corner) in practice.
MISMATCH_FRACTION = 2e-6


@functools.cache
def cached_scene(name: str, width: int, height: int, defines: tuple = ()):
    """A scene at a film size, loaded once per process; `defines`: an XML scene's `$name` values
    (bench --define) as a cache_key tuple."""
    from engine.scene import load_scene
    return load_scene(name, width, height, defines=dict(defines) or None)


def cache_key(params: dict | None) -> tuple:
    """Parameters as the hashable key of the functools.cache'd tracers and frames below."""
    return tuple(sorted((params or {}).items()))


def scene_key(scene: str, width: int | None, height: int | None, defines: dict | None = None) -> tuple:
    """The key of a scene at a film size for cached_scene / cached_tracer / the frames:
    (scene, width, height), with the defines (bench --define) as a fourth item where there are any."""
    key = (scene, None if width is None else int(width), None if height is None else int(height))
    return key + (cache_key(defines),) if defines else key


@functools.cache
def cached_tracer(scene_key, strategy: str, params: tuple, device: str, kd: tuple = ()):
    """The tracer of a scene_key ((scene, width, height[, defines])), a strategy with its
    parameters and kd-tree parameters (cache_key tuples) on a device, built once per process."""
    from engine.accel.kdtree import KdParams
    from engine.tracer import Tracer
    return Tracer(cached_scene(*scene_key), strategy, device, dict(params), KdParams.from_params(dict(kd)))


def _reference_kd(kd: tuple) -> tuple:
    """The kd parameters of the reference walk for rows built with `kd`: the same, but a tree
    deeper than local-stack's stack (max_depth above 32) is replaced by one at the cap. The
    watertight walks' hits do not depend on the tree (ties go to the lower triangle index)."""
    from engine.accel.kdtree import MAX_STACK_DEPTH
    return tuple((k, min(v, MAX_STACK_DEPTH)) if k == "max_depth" else (k, v) for k, v in kd)


@functools.cache
def reference_frame(scene_key, ray_type: str, device: str, kd: tuple = ()):
    """The reference strategy's frame (REFERENCE: local-stack/uber) of a ray type, made once per process."""
    from engine.layouts import get_layout
    from engine.timing import StageTimer
    tr = cached_tracer(scene_key, REFERENCE[0], (), device, _reference_kd(kd))
    return get_layout(REFERENCE[1]).frame(tr, ray_type, StageTimer(device, enabled=False))


def compare_hits(t, prim, t_ref, prim_ref) -> dict:
    """Rays whose hit differs: prim differs and t differs by more than T_REL (ties at equal t
    on shared edges are counted apart), or hit/miss differs."""
    fin, fin_r = np.isfinite(t), np.isfinite(t_ref)
    hitmiss = fin != fin_r
    both = fin & fin_r
    rel = np.zeros_like(t)
    rel[both] = np.abs(t[both] - t_ref[both]) / np.maximum(np.abs(t_ref[both]), 1e-30)
    t_bad = both & (rel > T_REL)
    ties = both & ~t_bad & (prim != prim_ref)
    return {"mismatches": int((hitmiss | t_bad).sum()), "ties": int(ties.sum()),
            "misses_vs_reference": int((fin_r & ~fin).sum())}


# Traversal-only ray types: the frame's rays as arrays in device memory, traced by the
# layout's own trace kernels with no shading and no normal: `closest` = the camera rays (one
# per pixel centre), `any` = the frame's shadow rays (origins, directions and t_max exactly as
# the frame kernels spawn them from the reference strategy's hits). The same arrays go to
# warp-bvh (mesh_query_ray in a kernel of the same shape) and to Mitsuba.
TRAVERSAL_RAY_TYPES = ("closest", "any")
# The peers (Mitsuba, and Warp's BVH with mesh_query_ray) intersect with their own
# (non-watertight) tests: their hits agree when t is within T_REL_PEER; a hit/miss difference
# whose hit point lies on a triangle edge (a ray through a ~1-ulp crack of
# mitsuba.cornell_box()'s corners, or exactly through a shared edge) is excused and counted in
# `cracks_excused` (harness.bench.agreement); a peer row validates when at most PEER_MISMATCH_FRACTION
# of its rays disagree otherwise. The kd-tree strategies share one watertight test and must
# agree exactly.
T_REL_PEER = 1e-4
PEER_MISMATCH_FRACTION = 1e-4
PEER_VALIDATION = (f"hits vs {REFERENCE[0]}/{REFERENCE[1]} on the same rays (t within {T_REL_PEER:g} "
                   f"relative, rays through edge cracks excused; at most {PEER_MISMATCH_FRACTION:g} "
                   f"of the rays may differ)")


RAY_ORDERS = ("rows", "tiles", "morton")
TILE = (8, 4)  # one warp of 32 rays per 8x4 pixel tile


def ray_permutation(width: int, height: int, order: str) -> np.ndarray:
    """Pixel index of the k-th ray: row-major ("rows"), tile by tile ("tiles": 8x4 pixel
    tiles in row-major order, row-major inside, so a warp's rays are neighbours in 2D) or along
    the Z curve ("morton": pixels sorted by the Morton code of (x, y); a warp's 32 rays are an
    8x4 block as with tiles, and a block of 256 a 16x16 square instead of a 64x4 strip)."""
    if order not in RAY_ORDERS:
        raise PhotonbenchError(f'ray order "{order}" unknown (known: {", ".join(RAY_ORDERS)})')
    if order == "morton":
        y, x = np.divmod(np.arange(width * height, dtype=np.int64), width)
        return np.argsort(_part1by1(x) | (_part1by1(y) << 1), kind="stable")
    idx = np.arange(width * height).reshape(height, width)
    if order == "rows" or width % TILE[0] or height % TILE[1]:
        return idx.ravel()
    tw, th = TILE
    return idx.reshape(height // th, th, width // tw, tw).transpose(0, 2, 1, 3).ravel()


def _part1by1(v: np.ndarray) -> np.ndarray:
    """The bits of v (< 2**16) spread to the even bit positions (one half of a 2D Morton code)."""
    v = v & 0xFFFF
    v = (v | (v << 8)) & 0x00FF00FF
    v = (v | (v << 4)) & 0x0F0F0F0F
    v = (v | (v << 2)) & 0x33333333
    return (v | (v << 1)) & 0x55555555


@functools.cache
def frame_rays(scene_key, device: str, kd: tuple = (), order: str = "rows") -> dict:
    """{'closest': (o, d, t_max), 'any': (o, d, t_max)} as numpy float32 arrays, and the
    reference strategy's answers {'closest': (t, prim), 'any': (t, prim)} on them. The
    camera rays come in `order` (ray_permutation); the shadow rays follow their hits."""
    import warp as wp

    from engine.layouts import get_layout
    from engine.layouts.common import camera_rays, make_shading, shade_primary
    from engine.timing import StageTimer
    tr = cached_tracer(scene_key, REFERENCE[0], (), device, _reference_kd(kd))
    cam = tr.scene.camera
    n = cam.width * cam.height
    lay = get_layout(REFERENCE[1])
    off = StageTimer(device, enabled=False)
    with wp.ScopedDevice(device):
        o, d, tm = (wp.empty(n, dtype=t) for t in (wp.vec3, wp.vec3, wp.float32))
        wp.launch(camera_rays, n, inputs=[cam.warp_params(), o, d, tm])
        perm = ray_permutation(cam.width, cam.height, order)
        o, d, tm = (wp.array(a.numpy()[perm], dtype=a.dtype) for a in (o, d, tm))
        t, prim = lay.trace(tr, o, d, tm, "closest", off)
        so, sd, st = wp.zeros(n, dtype=wp.vec3), wp.zeros(n, dtype=wp.vec3), wp.zeros(n, dtype=wp.float32)
        colour, count = wp.empty(n, dtype=wp.vec3), wp.zeros(1, dtype=wp.int32)
        wp.launch(shade_primary, n, inputs=[tr.accel, make_shading(tr.scene, device), cam.warp_params(), d, t, prim,
                                            1, colour, so, sd, st, count])
        keep = st.numpy() > 0.0
        shadow = tuple(np.ascontiguousarray(a.numpy()[keep]) for a in (so, sd, st))
        ts, ps = lay.trace(tr, *device_rays(shadow), "any", off)
        rays = {"closest": tuple(a.numpy() for a in (o, d, tm)), "any": shadow}
        ref = {"closest": (t.numpy(), prim.numpy()), "any": (ts.numpy(), ps.numpy())}
    return {"rays": rays, "ref": ref}


def device_rays(arrays, device=None) -> tuple:
    """(o, d, t_max) numpy arrays of frame_rays as Warp arrays (vec3, vec3, float32)."""
    import warp as wp
    return tuple(wp.array(a, dtype=wp.vec3 if a.ndim == 2 else wp.float32, device=device) for a in arrays)


def no_shadow_rays(scene: str) -> str:
    return f'ray type "any" traces the frame\'s shadow rays, and {scene} has no point light (none are cast)'


def compare_any(prim, prim_ref) -> dict:
    """Any-hit rays: the occluded / free answer must agree."""
    bad = (np.asarray(prim) >= 0) != (np.asarray(prim_ref) >= 0)
    return {"mismatches": int(bad.sum()), "ties": 0, "misses_vs_reference": int((bad & (np.asarray(prim_ref) >= 0)).sum())}


# How a row's median_ms was taken: the same way for us and for every peer, the kernels' own GPU
# time (CUDA events around our launches and Warp's; Dr.Jit's kernel history for Mitsuba), with
# the host clock from launch to synchronisation beside it as wall_*_ms (the Python overhead a
# user of each library pays on top).
TIMING_METHODS = {
    "cuda-events": "GPU time of the kernels, CUDA events around the launches",
    "kernel-history": "GPU time of the kernels, summed from Dr.Jit's kernel history (JitFlag.KernelHistory)",
    "host-clock": "host clock from launch to synchronisation (CPU device: no kernel timer)",
}


def timing_method(device, events: bool) -> str:
    import warp as wp
    return "cuda-events" if events and wp.get_device(device).is_cuda else "host-clock"


def timing_summary(times: list[float], rays: int, walls: list[float] | None = None) -> dict:
    """median_ms, spread and rates of the kernel times; wall_*_ms of the host clock beside them."""
    out = _spread_ms(times)
    med = out["median_ms"]
    out.update(fps=1e3 / med, mrays_per_s=rays / med / 1e3, repeats_measured=len(times))
    if walls:
        out.update(_spread_ms(walls, "wall_"))
    return out


def _spread_ms(ms: list[float], prefix: str = "") -> dict:
    return {f"{prefix}median_ms": statistics.median(ms), f"{prefix}min_ms": min(ms),
            f"{prefix}p10_ms": float(np.percentile(ms, 10)), f"{prefix}p90_ms": float(np.percentile(ms, 90))}
