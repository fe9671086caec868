"""Measurements the bench runner calls, one function per experiment kind (MEASURES).

Timing a GPU person would trust: the strategy is validated against the reference strategy
(local-stack, uber) on the same rays first and refused if it disagrees; warm-up frames
keep compilation and first-touch out; each repeat is timed with CUDA events around the
kernels (perf_counter + synchronize on the CPU); the median and spread are reported; rays
are counted exactly (primary rays plus the shadow rays actually cast).
"""
from __future__ import annotations

import contextlib
import functools
import platform
import statistics
import time

import numpy as np

from engine.errors import PhotonbenchError

REFERENCE = ("local-stack", "uber")
T_REL = 1e-5
# Rays a kd-tree strategy may disagree on and still be timed (reported in `mismatches`):
# about one in a million boundary rays (a shadow ray grazing a cell corner) in practice.
MISMATCH_FRACTION = 2e-6


def environment(device: str) -> dict:
    import warp as wp
    dev = wp.get_device(device)
    env = {"device_name": dev.name if dev.is_cuda else platform.processor() or "cpu",
           "gpu_memory_gb": round(dev.total_memory / 2**30, 1) if dev.is_cuda else float("nan"),
           "warp_version": wp.__version__, "driver_version": ""}
    if dev.is_cuda:
        try:
            env["driver_version"] = ".".join(map(str, wp.get_cuda_driver_version()))
        except Exception:
            pass
    try:
        import mitsuba
        env["mitsuba_version"] = mitsuba.__version__
    except Exception:
        env["mitsuba_version"] = ""
    return env


@functools.cache
def _scene(name: str, width: int, height: int):
    from engine.scene import load_scene
    return load_scene(name, width, height)


def cache_key(params: dict | None) -> tuple:
    """Parameters as the hashable key of the functools.cache'd tracers and frames below."""
    return tuple(sorted((params or {}).items()))


@functools.cache
def _tracer(scene_key, strategy: str, params: tuple, device: str, kd: tuple = ()):
    from engine.accel.kdtree import KdParams
    from engine.tracer import Tracer
    return Tracer(_scene(*scene_key), strategy, device, dict(params), KdParams.from_params(dict(kd)))


def _reference_kd(kd: tuple) -> tuple:
    """The kd parameters of the reference walk for rows built with `kd`: the same, but a tree
    deeper than local-stack's stack (max_depth above 32) is replaced by one at the cap. The
    watertight walks' hits do not depend on the tree (ties go to the lower triangle index)."""
    from engine.accel.kdtree import MAX_STACK_DEPTH
    return tuple((k, min(v, MAX_STACK_DEPTH)) if k == "max_depth" else (k, v) for k, v in kd)


@functools.cache
def _reference_frame(scene_key, ray_type: str, device: str, kd: tuple = ()):
    from engine.layouts import get_layout
    from engine.timing import StageTimer
    tr = _tracer(scene_key, REFERENCE[0], (), device, _reference_kd(kd))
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
def _frame_rays(scene_key, device: str, kd: tuple = (), order: str = "rows") -> dict:
    """{'closest': (o, d, t_max), 'any': (o, d, t_max)} as numpy float32 arrays, and the
    reference strategy's answers {'closest': (t, prim), 'any': (t, prim)} on them. The
    camera rays come in `order` (ray_permutation); the shadow rays follow their hits."""
    import warp as wp

    from engine.layouts import get_layout
    from engine.layouts.common import camera_rays, make_shading, shade_primary
    from engine.timing import StageTimer
    tr = _tracer(scene_key, REFERENCE[0], (), device, _reference_kd(kd))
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
    """(o, d, t_max) numpy arrays of _frame_rays as Warp arrays (vec3, vec3, float32)."""
    import warp as wp
    return tuple(wp.array(a, dtype=wp.vec3 if a.ndim == 2 else wp.float32, device=device) for a in arrays)


def _no_shadow_rays(scene: str) -> str:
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


def _timing_method(device, events: bool) -> str:
    import warp as wp
    return "cuda-events" if events and wp.get_device(device).is_cuda else "host-clock"


def _timing(times: list[float], rays: int, walls: list[float] | None = None) -> dict:
    """median_ms, spread and rates of the kernel times; wall_*_ms of the host clock beside them."""
    med = statistics.median(times)
    out = dict(median_ms=med, min_ms=min(times), p10_ms=float(np.percentile(times, 10)),
               p90_ms=float(np.percentile(times, 90)), fps=1e3 / med, mrays_per_s=rays / med / 1e3,
               repeats_measured=len(times))
    if walls:
        out.update(wall_median_ms=statistics.median(walls), wall_min_ms=min(walls),
                   wall_p10_ms=float(np.percentile(walls, 10)), wall_p90_ms=float(np.percentile(walls, 90)))
    return out


def _refuse_unvalidated(strategy, layout, tr, mismatches: int, shadow: int, rays: int, exact: bool = True):
    """A kd-tree walk that disagrees is not timed: beyond MISMATCH_FRACTION of the rays with the
    watertight test (`exact`), beyond the peers' PEER_MISMATCH_FRACTION with another test."""
    limit = MISMATCH_FRACTION if exact else PEER_MISMATCH_FRACTION
    if tr.strategy.uses_kdtree and mismatches + shadow > limit * rays:
        raise PhotonbenchError(f"{strategy}/{layout} disagrees with {REFERENCE[0]}/{REFERENCE[1]} on "
                               f"{mismatches} primary and {shadow} shaded rays: not timed")


def _kernel_resources(lay, tr, ray_type: str, device) -> dict:
    """registers and local_bytes (the most of any kernel) and occupancy (the least) of the
    kernels the row timed, from the CUDA driver (NaN on the CPU)."""
    from engine.kernel_info import kernel_attributes
    ks = (lay.trace_kernels(tr, ray_type) if ray_type in TRAVERSAL_RAY_TYPES else lay.kernels(tr, ray_type))
    att = [kernel_attributes(k, device, lay.block_dim) for k in ks]
    return {"registers": max(a["registers"] for a in att), "local_bytes": max(a["local_bytes"] for a in att),
            "occupancy": min(a["occupancy"] for a in att)}


def measure_rays(scene: str, width: int = 1024, height: int = 1024, strategy: str = "local-stack",
                 layout: str = "uber", ray_type: str = "primary", device: str = "best", repeats: int = 10,
                 warmup: int = 3, strategy_params: dict | None = None, layout_params: dict | None = None,
                 leaf_parts: int = 1, kd_params: dict | None = None, ray_order: str = "tiles",
                 **_ignored) -> dict:
    """One (strategy, layout) on one frame's rays; `ray_order` orders the traversal-only rays."""
    from engine.layouts import RAY_TYPES, get_layout
    from engine.timing import StageTimer
    from engine.tracer import resolve_device
    if ray_type not in RAY_TYPES + TRAVERSAL_RAY_TYPES:
        raise PhotonbenchError(f'ray type "{ray_type}" unknown (known: {", ".join(RAY_TYPES + TRAVERSAL_RAY_TYPES)})')
    device = resolve_device(device)
    key = (scene, int(width), int(height))
    kd = cache_key(kd_params)
    tr = _tracer(key, strategy, cache_key(strategy_params), device, kd)
    lp = dict(layout_params or {})
    if layout == "split" and leaf_parts != 1:
        lp["leaf_parts"] = int(leaf_parts)
    lay = get_layout(layout, lp)
    if layout not in tr.strategy.layouts:
        raise PhotonbenchError(f"{strategy} does not run in the {layout} layout")
    sc = tr.scene
    row = {"triangles": sc.num_triangles, "kd_nodes": int(len(tr.tree.node_info)),
           "kd_sah_cost": float(tr.tree.stats.get("sah_cost", float("nan"))), **environment(device)}

    # warp-bvh, kd-tree walks with a test that is not watertight, and shadow rays walked another
    # way than as given: validated by the peer rule
    peer = (not tr.strategy.uses_kdtree or not lay.watertight
            or (ray_type in ("any", "primary+shadow") and not tr.strategy.exact_any_hit))
    if ray_type in TRAVERSAL_RAY_TYPES:
        fr_rays = _frame_rays(key, device, kd, ray_order)
        o, d, tm = device_rays(fr_rays["rays"][ray_type], device)
        t_ref, p_ref = fr_rays["ref"][ray_type]
        nrays = len(t_ref)
        if nrays == 0:
            raise PhotonbenchError(_no_shadow_rays(scene))

        def run(timer):
            return lay.trace(tr, o, d, tm, ray_type, timer)
        t, p = run(StageTimer(device, enabled=False))
        cmp = (compare_hits(t.numpy(), p.numpy(), t_ref, p_ref) if ray_type == "closest"
               else compare_any(p.numpy(), p_ref))
        if peer and ray_type == "closest":
            from harness.bench.agreement import hit_agreement
            ro, rd, _ = fr_rays["rays"][ray_type]
            a = hit_agreement(sc, ro, rd, t_ref, t.numpy(), rel=T_REL_PEER)
            cmp["mismatches"], cmp["cracks_excused"] = a["disagree"], a["excused"]
        cmp["shadow_mismatches"] = 0
    else:
        ref = _reference_frame(key, ray_type, device, kd)

        def run(timer):
            return lay.frame(tr, ray_type, timer)
        fr = run(StageTimer(device, enabled=False))
        nrays = fr.rays
        cmp = compare_hits(fr.t.ravel(), fr.prim.ravel(), ref.t.ravel(), ref.prim.ravel())
        shaded = np.any(fr.colour != ref.colour, axis=-1) & (np.abs(fr.colour - ref.colour).max(-1) >
                                                             1e-4 * np.abs(ref.colour).max(-1) + 1e-12)
        if peer:  # the peer rule on the camera rays, as for closest rays; shading judged where both hit
            from harness.bench.agreement import hit_agreement
            co, cd = sc.camera.pixel_centre_rays()
            a = hit_agreement(sc, co, cd, ref.t.ravel(), fr.t.ravel(), rel=T_REL_PEER)
            cmp["mismatches"], cmp["cracks_excused"] = a["disagree"], a["excused"]
            shaded &= (np.isfinite(fr.t) == np.isfinite(ref.t)).reshape(shaded.shape)
        cmp["shadow_mismatches"] = int(shaded.sum())
    # Validate against the reference strategy on the same rays before timing anything.
    if peer:
        validated = cmp["mismatches"] + cmp["shadow_mismatches"] <= PEER_MISMATCH_FRACTION * nrays
        validation = PEER_VALIDATION
    else:
        validated = cmp["mismatches"] == 0 and cmp["shadow_mismatches"] == 0
        validation = f"hits vs {REFERENCE[0]}/{REFERENCE[1]} on the same rays (t within {T_REL:g} relative)"
    row.update(rays=nrays, **cmp, validated=bool(validated), validation=validation)
    _refuse_unvalidated(strategy, layout, tr, cmp["mismatches"], cmp["shadow_mismatches"], nrays, exact=not peer)

    for _ in range(warmup):
        run(StageTimer(device, enabled=False))
    times, walls, stages = [], [], []
    for _ in range(repeats):
        timer = StageTimer(device)
        t0 = time.perf_counter()
        run(timer)
        ms = timer.ms()                       # synchronises: the host clock stops after the kernels
        walls.append((time.perf_counter() - t0) * 1e3)
        stages.append(ms)
        times.append(sum(ms.values()) if ms else walls[-1])
    row.update(_timing(times, nrays, walls), timing=_timing_method(device, bool(stages[-1])))
    for s in ("traversal", "intersection", "shading"):
        vals = [st.get(s) for st in stages if s in st]
        row[f"{s}_ms"] = statistics.median(vals) if vals else float("nan")

    row.update(_kernel_resources(lay, tr, ray_type, device))
    # Work counters, from the instrumented walk of the same algorithm (layout independent).
    if tr.strategy.uses_kdtree:
        from engine.traversal.common import STAT_NAMES
        c = tr.trace_primary(stats=True)["counters"]
        for i, name in enumerate(STAT_NAMES):
            row[name if name != "triangles" else "triangles_tested"] = float(c[:, i].mean())
    return row


def measure_mitsuba_rays(scene: str, width: int = 1024, height: int = 1024, ray_type: str = "primary",
                         device: str = "best", repeats: int = 10, warmup: int = 3, ray_order: str = "tiles",
                         **_ignored) -> dict:
    """Mitsuba's ray_intersect_preliminary (OptiX on cuda_ad_rgb) and ray_test on exactly our
    rays: the camera rays and, for primary+shadow / any, the frame's shadow rays (same
    origins, directions, t_max and count). Validated against the reference strategy's hits."""
    from engine.mitsuba_util import LLVM_HINT, best_variant
    from engine.tracer import resolve_device
    variant = best_variant(prefer_cuda=True)
    if variant.startswith("scalar"):
        raise PhotonbenchError(f"Mitsuba peer rows need a vectorised variant (cuda_ad_rgb or llvm_ad_rgb), "
                               f"only scalar_rgb works here: {LLVM_HINT}")
    import drjit as dr

    from reference.mitsuba import load_mitsuba
    ours = resolve_device("cuda:0" if variant.startswith("cuda") else "cpu")
    key = (scene, int(width), int(height))
    sc = _scene(*key)
    # For primary / primary+shadow the camera rays go in pixel order, as the frame kernels cast them.
    fr = _frame_rays(key, ours, (), ray_order if ray_type in TRAVERSAL_RAY_TYPES else "rows")  # before load_mitsuba: scene conversion sets the scalar variant
    ms = load_mitsuba(scene, variant, width, height)
    import mitsuba as mi

    def mi_rays(o, d, tm):
        r = mi.Ray3f(mi.Point3f(*[np.ascontiguousarray(o[:, k]) for k in range(3)]),
                     mi.Vector3f(*[np.ascontiguousarray(d[:, k]) for k in range(3)]))
        # Set maxt by name: Ray3f(o, d, x) takes x as the time, leaving maxt infinite.
        r.maxt = mi.Float(np.ascontiguousarray(np.minimum(tm, 3.0e38), np.float32))
        return r
    has_shadow = len(fr["rays"]["any"][0]) > 0
    if ray_type == "any" and not has_shadow:
        raise PhotonbenchError(_no_shadow_rays(scene))
    primary = mi_rays(*fr["rays"]["closest"]) if ray_type != "any" else None
    shadow = mi_rays(*fr["rays"]["any"]) if ray_type in ("primary+shadow", "any") and has_shadow else None
    for r in (primary, shadow):
        if r is not None:
            dr.eval(r)

    def frame():
        out = []
        if primary is not None:
            pi = ms.ray_intersect_preliminary(primary)
            dr.eval(pi.t)
            out.append(pi.t)
        if shadow is not None:
            occ = ms.ray_test(shadow)
            dr.eval(occ)
            out.append(occ)
        dr.sync_thread()
        return out
    got = frame()
    cmp = {"mismatches": 0, "shadow_mismatches": 0, "ties": 0, "misses_vs_reference": 0}
    if primary is not None:
        from harness.bench.agreement import hit_agreement
        t = np.array(got[0], np.float32)
        t[~np.isfinite(t) | (t >= 3.0e38)] = np.inf
        t_ref, p_ref = fr["ref"]["closest"]
        o, d, _ = fr["rays"]["closest"]
        a = hit_agreement(sc, o, d, t_ref, t, rel=T_REL_PEER)
        cmp["mismatches"] = a["disagree"]
        cmp["cracks_excused"] = a["excused"]
        cmp["misses_vs_reference"] = int((np.isfinite(t_ref) & ~np.isfinite(t)).sum())
    if shadow is not None:
        occ = np.array(got[-1], bool)
        key_col = "shadow_mismatches" if primary is not None else "mismatches"
        cmp[key_col] = int((occ != (fr["ref"]["any"][1] >= 0)).sum())
    shadow_count = 0 if shadow is None else len(fr["rays"]["any"][0])
    rays = (0 if primary is None else len(fr["rays"]["closest"][0])) + shadow_count
    validated = cmp["mismatches"] + cmp["shadow_mismatches"] <= PEER_MISMATCH_FRACTION * rays
    for _ in range(warmup):
        frame()
    times, walls, kernels = [], [], 0
    with _kernel_history(dr):
        for _ in range(repeats):
            dr.kernel_history()               # reading the history clears it
            t0 = time.perf_counter()
            frame()
            walls.append((time.perf_counter() - t0) * 1e3)
            ks = _traced_kernels(dr, dr.kernel_history())
            kernels = len(ks)
            times.append(sum(float(k["execution_time"]) for k in ks))
    if not kernels:
        raise PhotonbenchError(f"Mitsuba ({variant}) launched no kernel for the {ray_type} rays: nothing to time")
    return {"triangles": sc.num_triangles, "rays": rays, "shadow_rays": shadow_count, "variant": variant,
            **cmp, "validated": bool(validated),
            "validation": PEER_VALIDATION, "timing": "kernel-history", "kernels_timed": kernels,
            **_timing(times, rays, walls), **environment(ours)}


@contextlib.contextmanager
def _kernel_history(dr):
    """Dr.Jit's kernel history on for the timed frames (each launch then records its own GPU time
    with CUDA events, or its execution time on the LLVM backend), restored afterwards."""
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        yield
    finally:
        dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, was)


def _traced_kernels(dr, history: list[dict]) -> list[dict]:
    """The ray kernels of one frame: Dr.Jit's JIT kernels (OptiX launches among them); its
    reductions and copies (KernelType.Reduce/Other) are not part of tracing."""
    return [k for k in history if k.get("type") == dr.KernelType.JIT]


def measure_kernels(strategy: str = "local-stack", layout: str = "uber", device: str = "best",
                    scene: str = "cornell-box", ray_type: str = "primary+shadow", kd_params: dict | None = None,
                    **_ignored) -> dict:
    """Registers, local memory and occupancy of every kernel of a (strategy, layout) frame."""
    from engine.kernel_info import kernel_attributes
    from engine.layouts import get_layout
    from engine.timing import StageTimer
    from engine.tracer import resolve_device
    device = resolve_device(device)
    tr = _tracer((scene, 32, 32), strategy, (), device, cache_key(kd_params))
    lay = get_layout(layout)
    lay.frame(tr, ray_type, StageTimer(device, enabled=False))  # compiles and loads every kernel
    rows = [kernel_attributes(k, device) for k in lay.kernels(tr, ray_type)]
    return {"kernels": rows, **environment(device)}


# Photon rows: the frame's mean against Mitsuba's path tracer at the same max_depth (the
# photon map blurs, so per-pixel error says more about the radius than about correctness;
# the mean is what a wrong emission, power or gather would change). The tolerance is the
# photon map's own noise in the mean (~ 1 / sqrt(photons), three sigma) plus 5% for its bias.
VALIDATION_SPP = 64
VALIDATION_PIXELS = 1 << 16   # the reference renders at most this many pixels (box-downsampled)


@functools.cache
def _path_reference(scene: str, width: int, height: int, max_depth: int | None) -> tuple:
    from engine.mitsuba_util import best_variant
    from reference.mitsuba import load_mitsuba, render
    variant = best_variant(prefer_cuda=True)
    if variant.startswith("scalar"):
        return None, variant
    f = 1
    while (width // f) * (height // f) > VALIDATION_PIXELS and width % (2 * f) == 0 and height % (2 * f) == 0:
        f *= 2
    integ = {"type": "path", "max_depth": -1 if max_depth is None else int(max_depth)}
    img, _ = render(load_mitsuba(scene, variant, width // f, height // f, integ), spp=VALIDATION_SPP, seed=7)
    return img, variant


@functools.cache
def _sees_emitter(scene: str, width: int, height: int, f: int, device: str) -> np.ndarray:
    """Pixels (of the f-times downsampled image) whose 3x3 neighbourhood sees an area light:
    left out of the comparison, since few eye samples point-sample the light's edge where
    Mitsuba integrates the pixel (at 16x16 and 1 spp the mean differs by 2.5x from that alone)."""
    from scipy.ndimage import binary_dilation
    tr = _tracer((scene, width, height), REFERENCE[0], (), device)
    prim = tr.trace_primary()["prim"]
    em = tr.scene.tri_emission.max(axis=1) > 0
    hit = (prim >= 0) & em[np.maximum(prim, 0)]
    hit = hit.reshape(height // f, f, width // f, f).any(axis=(1, 3))
    return binary_dilation(hit, np.ones((3, 3), bool))


def validate_photon_image(img, scene: str, width: int, height: int, max_depth, photons: int,
                          device: str = "cpu") -> dict:
    """-> validated, validation, validation_mean_ratio, validation_tolerance for one photon frame."""
    from engine.mitsuba_util import LLVM_HINT
    ref, variant = _path_reference(scene, width, height, max_depth)
    if ref is None:
        return {"validated": False, "validation": f"not checked: no vectorised Mitsuba variant ({LLVM_HINT})"}
    tol = 0.05 + 3.0 / np.sqrt(max(int(photons), 1))
    img = np.asarray(img, np.float64).reshape(height, width, 3)
    ref = np.asarray(ref, np.float64)
    f = width // ref.shape[1]
    img = img.reshape(ref.shape[0], f, ref.shape[1], f, 3).mean(axis=(1, 3))
    keep = ~_sees_emitter(scene, width, height, f, device)
    mean_ref = float(ref[keep].mean()) if keep.any() else 0.0
    ratio = float(img[keep].mean()) / mean_ref if mean_ref > 0 else float("inf")
    return {"validated": bool(abs(ratio - 1.0) <= tol), "validation_mean_ratio": float(ratio),
            "validation_tolerance": float(tol),
            "validation": (f"mean radiance vs Mitsuba path (max_depth {max_depth}, {VALIDATION_SPP} spp, "
                           f"{variant}) within the tolerance, pixels next to visible lights left out")}


def measure_photons(scene: str, width: int = 1024, height: int = 1024, photons=1 << 20, passes: int = 1,
                    strategy: str = "local-stack", layout: str = "uber", photon_index: str = "kd-cells",
                    photon_groups: str = "coherent", device: str = "best", repeats: int = 3, seed: int = 0,
                    warmup: int = 1, spp: int = 1, max_depth: int | None = 3, image: str | None = None,
                    cell_factor: float | None = None, cut_factor: float | None = None, kd_params: dict | None = None,
                    estimator: str = "direct-vis", estimator_params: dict | None = None, **_ignored) -> dict:
    """A whole photon-mapped frame (emit + trace + index + eye rays + gather), `photons` per pass.

    max_depth 3 is the paper's "photon depth 2" (two photon bounces: light -> surface ->
    surface, then the eye segment). `estimator` (engine.photon.estimators; its parameters in
    `estimator_params`) says how the photon map becomes the image: direct-vis is the paper's.
    Stage times (CUDA events) are summed over passes; the frame time is the wall-clock median
    over repeats, kernels already compiled, from the call
    until the image is in device memory (the frame a GPU renderer would display); copying it
    to the host is `readback_ms`, beside it.
    """
    from engine.photon import PhotonParams, parse_count, render_photonmap
    from engine.tracer import resolve_device
    device = resolve_device(device)
    tr = _tracer((scene, int(width), int(height)), strategy, (), device, cache_key(kd_params))
    per_pass = parse_count(photons)
    extra = {k: v for k, v in (("cell_factor", cell_factor), ("cut_factor", cut_factor)) if v is not None}
    params = PhotonParams.from_params(dict(photons=per_pass * int(passes), passes=int(passes), seed=int(seed),
                                           photon_index=photon_index, photon_groups=photon_groups, spp=int(spp),
                                           max_depth=max_depth, layout=layout, estimator=estimator,
                                           estimator_params=dict(estimator_params or {}) or None, **extra))
    for _ in range(warmup):
        render_photonmap(tr, params, progress=False)
    runs = []
    for _ in range(repeats):
        img, st = render_photonmap(tr, params, progress=False)
        runs.append((st["frame_s"] * 1e3, st, img))
    runs.sort(key=lambda r: r[0])
    total, st, img = runs[len(runs) // 2]
    row = {"triangles": tr.scene.num_triangles, "photons_per_pass": per_pass, "photons_emitted": st["photons_emitted"],
           "photons_stored": st["photons_stored"], "radius": float(st["radius"][0]), "total_ms": total,
           "min_ms": runs[0][0], "fps": 1e3 / total, "readback_ms": st["readback_s"] * 1e3,
           "cell_factor": params.cell_factor, "cut_factor": params.cut_factor,
           **{f"map_{name}_photons": m["photons_stored"] for name, m in st["maps"].items()}, **environment(device)}
    for k in ("emit", "trace", "index", "eye", "gather"):
        row[f"{k}_ms"] = st.get(f"{k}_s", float("nan")) * 1e3
    row.update(validate_photon_image(img, scene, int(width), int(height), max_depth, st["photons_emitted"], device))
    if image:
        from engine.imageio import write_image
        exr, png = write_image(image, img, half=True)  # for viewing: half floats keep reports small
        row["frame_image"] = str(png)
    return row


# Acceleration-structure builders the `build` kind times: our kd-tree builders (engine.accel
# KD_BUILDERS), Warp's BVH constructors (wp.Mesh(bvh_constructor=...), default leaf size) and
# Mitsuba's scene construction (its acceleration structure over one mesh of the same triangles).
BUILD_STRUCTURES = ("kd-cpu", "kd-gpu", "bvh-sah", "bvh-lbvh", "bvh-median", "mitsuba")
MITSUBA_BUILD_RAYS = 32    # the Mitsuba and Warp BVH rows are validated on a 32x32 frame of camera rays
# Where each builder's input is when its clock starts (the row's `timed_from`): our kd-tree
# builders take host arrays (kd-gpu uploads them inside the timed build: ~0.2 GB for 6M
# triangles, a few ms of its seconds), Warp's and Mitsuba's get arrays already on the device.
BUILD_TIMED_FROM = {"kd": "host arrays (upload inside the timed build)", "bvh": "device arrays",
                    "mitsuba": "device arrays"}
SAH_TOLERANCE = 1.05   # a gpu-built kd-tree validates at most 5% above the cpu builder's SAH cost (issue 13)


def _kd_build_row(tree, sc, kd) -> dict:
    from engine.accel.kdtree import structure_problems
    s = tree.stats
    arrays = ("node_split", "node_info", "leaf_begin", "leaf_tris", "leaf_bounds")
    problems = structure_problems(tree, sc.num_triangles, kd)
    return {"sah_cost": s["sah_cost"], "nodes": s["num_nodes"], "leaves": s["num_leaves"],
            "empty_leaves": s["empty_leaves"], "depth": s["max_depth"], "depth_limit": s["max_depth_limit"],
            "refs": s["refs"], "refs_per_triangle": s["refs"] / max(sc.num_triangles, 1),
            "memory_mb": sum(getattr(tree, a).nbytes for a in arrays) / 2 ** 20,
            "structure_problems": "; ".join(problems), "_ok": not problems}


def measure_build(scene: str, builder: str = "kd-gpu", device: str = "best", repeats: int = 3, warmup: int = 1,
                  kd_params: dict | None = None, compare_cpu: bool = True, **_ignored) -> dict:
    """Build time of one acceleration structure on one scene (from where BUILD_TIMED_FROM says
    the triangles are; the kd-trees end in host memory, as the tracer takes them).

    kd-tree rows carry the tree's SAH cost, nodes, leaves, depth, references and memory (the
    arrays of engine.accel.KdTree) and are validated by their structure (structure_problems);
    kd-gpu also against the cpu builder's tree of the same scene and parameters (from the tree
    cache): SAH cost at most SAH_TOLERANCE times its, unless `compare_cpu` is false (scenes
    whose numpy build takes minutes: the structure alone, and the row says so). Warp keeps its
    BVH nodes in native memory: BVH rows, like Mitsuba's, are validated by the built structure's
    closest hits on a small frame against the reference strategy's."""
    import warp as wp

    from engine.accel import KD_BUILDERS, KdParams
    from engine.tracer import kdtree_for, resolve_device
    if builder not in BUILD_STRUCTURES:
        raise PhotonbenchError(f'"{builder}": builder unknown (known: {", ".join(BUILD_STRUCTURES)})')
    device = resolve_device(device)
    kd_in = dict(kd_params or {})
    if "builder" in kd_in:
        raise PhotonbenchError("kind build: the builder is the `builder` parameter (kd-cpu, kd-gpu), "
                               "not kd_params.builder")
    sc = _scene(scene, 16, 16)
    row = {"triangles": sc.num_triangles, "builder": builder, "timed_from": BUILD_TIMED_FROM[builder.partition("-")[0]],
           **environment(device)}
    family, _, name = builder.partition("-")
    if family == "mitsuba":
        fr = _frame_rays((scene, MITSUBA_BUILD_RAYS, MITSUBA_BUILD_RAYS), device)  # before the variant: see below
        build, info = _mitsuba_build(sc, device)
        row.update(info)
    elif family == "kd":
        kd = KdParams.from_params({**kd_in, "builder": name})
        fn = KD_BUILDERS[name]

        def build():
            return fn(sc.v0, sc.v1, sc.v2, kd, device=device)
    else:
        if wp.get_device(device).is_cpu and name == "lbvh":
            raise PhotonbenchError("Warp has no LBVH constructor for CPU trees (it falls back to SAH): bvh-lbvh "
                                   "needs a CUDA device")
        fr = _frame_rays((scene, MITSUBA_BUILD_RAYS, MITSUBA_BUILD_RAYS), device)  # the check's rays and answers
        pts = wp.array(np.stack([sc.v0, sc.v1, sc.v2], 1).reshape(-1, 3), dtype=wp.vec3, device=device)
        idx = wp.array(np.arange(3 * sc.num_triangles, dtype=np.int32), dtype=wp.int32, device=device)

        def build():
            return wp.Mesh(points=pts, indices=idx, bvh_constructor=name)

    def timed():
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        out = build()
        wp.synchronize_device(device)
        return (time.perf_counter() - t0) * 1e3, out

    for _ in range(warmup):            # the gpu builder's first call compiles its kernels
        timed()
    runs = [timed() for _ in range(repeats)]
    times = [ms for ms, _ in runs]
    result = runs[-1][1]
    row.update(build_ms=statistics.median(times), min_ms=min(times), p10_ms=float(np.percentile(times, 10)),
               p90_ms=float(np.percentile(times, 90)), repeats_measured=len(times))
    if family == "kd":
        row.update(_kd_build_row(result, sc, kd))
        ok = row.pop("_ok")
        what = "the tree's structure (links, planes inside their boxes, leaf boxes, leaves tiling the root, depth)"
        if name != "cpu" and not compare_cpu:
            what += " (not compared with the cpu builder's tree: compare_cpu = false)"
        elif name != "cpu":
            ref = kdtree_for(sc, KdParams.from_params({**kd_in, "builder": "cpu"}), device=device)
            row["sah_vs_cpu"] = result.stats["sah_cost"] / ref.stats["sah_cost"] if ref.stats["sah_cost"] else 1.0
            row["same_tree_as_cpu"] = bool(all(np.array_equal(getattr(result, a), getattr(ref, a)) for a in
                                               ("node_info", "node_split", "leaf_begin", "leaf_bounds")))
            ok = ok and row["sah_vs_cpu"] <= SAH_TOLERANCE
            what += f", and SAH cost at most {SAH_TOLERANCE:g}x the cpu builder's"
        row.update(validated=bool(ok), validation=what)
    elif family == "mitsuba":
        from harness.bench.agreement import hit_agreement
        from reference.mitsuba import ray_intersect
        o, d, _ = fr["rays"]["closest"]
        t, _ = ray_intersect(result, o, d)
        a = hit_agreement(sc, o, d, fr["ref"]["closest"][0], t, rel=T_REL_PEER)  # the triangles: any frame size
        row.update(rays=len(o), mismatches=a["disagree"], cracks_excused=a["excused"],
                   validated=bool(a["disagree"] <= PEER_MISMATCH_FRACTION * len(o)),
                   validation=f"the built scene's closest hits on a {MITSUBA_BUILD_RAYS}x{MITSUBA_BUILD_RAYS} frame "
                              f"of camera rays: {PEER_VALIDATION}")
    else:  # Warp's BVH: its nodes are not readable from Python, its hits are
        from harness.bench.agreement import hit_agreement
        from engine.traversal.warp_bvh import closest_t
        o, d, tm = fr["rays"]["closest"]
        a = hit_agreement(sc, o, d, fr["ref"]["closest"][0], closest_t(result, o, d, tm), rel=T_REL_PEER)
        row.update(rays=len(o), mismatches=a["disagree"], cracks_excused=a["excused"],
                   validated=bool(a["disagree"] <= PEER_MISMATCH_FRACTION * len(o)),
                   validation=f"the built BVH's closest hits (mesh_query_ray) on a {MITSUBA_BUILD_RAYS}x"
                              f"{MITSUBA_BUILD_RAYS} frame of camera rays: {PEER_VALIDATION}")
    return row


def _mitsuba_build(sc, device: str):
    """(build, info): `build()` constructs a Mitsuba scene holding one mesh of the triangles of
    `sc` (as given to the other builders: 3 vertices per triangle, on the device already) and
    waits for it, so it times Mitsuba's acceleration structure (OptiX on cuda_ad_rgb, Embree or
    Mitsuba's own kd-tree on the CPU variants); info names the variant and the structure."""
    import warp as wp

    from engine.mitsuba_util import best_variant, set_variant
    # Scene loading sets the scalar variant (engine.scene), so the variant is set after it.
    mi = set_variant(best_variant(prefer_cuda=not wp.get_device(device).is_cpu))
    import drjit as dr
    n = sc.num_triangles
    mesh = mi.Mesh("triangles", vertex_count=3 * n, face_count=n, has_vertex_normals=False,
                   has_vertex_texcoords=False)
    p = mi.traverse(mesh)
    xyz = np.ascontiguousarray(np.stack([sc.v0, sc.v1, sc.v2], 1).reshape(-1), np.float32)
    p["vertex_positions"] = type(p["vertex_positions"])(xyz)
    p["faces"] = type(p["faces"])(np.arange(3 * n, dtype=np.uint32))
    p.update()
    dr.eval()
    dr.sync_thread()
    variant = mi.variant()
    structure = ("OptiX" if variant.startswith("cuda") else
                 "Embree" if getattr(mi, "MI_ENABLE_EMBREE", False) else "Mitsuba's kd-tree")

    def build():
        s = mi.load_dict({"type": "scene", "mesh": mesh})
        dr.sync_thread()
        return s
    return build, {"variant": variant, "structure": structure}


def preload_kernels(points: list[dict], workers: int | None = None) -> int:
    """Compile the uber kernels of a list of `rays` points (their parameters) before any runs,
    in parallel (wp.force_load, `workers` threads; default one per CPU): one at a time, as each
    point first launches, they take most of a traversal experiment's first trial on the GPU.
    Per device and block size; the instrumented walk of each strategy (the counters) too.
    -> the number of modules. CPU points are left to compile as they run."""
    import os

    import warp as wp

    from engine.layouts import get_layout
    from engine.tracer import _primary_kernel, resolve_device
    from engine.traversal import get_strategy
    groups: dict = {}
    for q in points:
        if q.get("layout", "uber") != "uber" or q.get("strategy", "local-stack") == "warp-bvh":
            continue
        device = resolve_device(q.get("device", "best"))
        if not str(device).startswith("cuda"):
            continue
        strategy = get_strategy(q.get("strategy", "local-stack"), q.get("strategy_params"))
        lay = get_layout("uber", q.get("layout_params"))
        ks = lay.kernels_for(strategy, q.get("ray_type", "primary")) + [_primary_kernel(strategy.walk("closest", True))]
        mods = groups.setdefault((device, lay.block_dim), {})
        for k in ks:
            mods[id(k.module)] = k.module
    for (device, block_dim), mods in groups.items():
        wp.force_load(device=device, modules=list(mods.values()), block_dim=block_dim,
                      max_workers=workers or os.cpu_count() or 1)
    return sum(len(m) for m in groups.values())


PRELOADS = {"rays": preload_kernels}  # by point kind: bench.run_experiment calls it before the points run

MEASURES = {"rays": measure_rays, "photons": measure_photons, "mitsuba-rays": measure_mitsuba_rays,
            "kernels": measure_kernels, "build": measure_build}
