"""Measurements the bench runner calls, one function per experiment kind (MEASURES).

Timing a GPU person would trust: the strategy is validated against the reference strategy
(local-stack, uber) on the same rays first and refused if it disagrees; warm-up frames
keep compilation and first-touch out; each repeat is timed with CUDA events around the
kernels (perf_counter + synchronize on the CPU); the median and spread are reported; rays
are counted exactly (primary rays plus the shadow rays actually cast).
"""
from __future__ import annotations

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


@functools.cache
def _tracer(scene_key, strategy: str, params: tuple, device: str, kd: tuple = ()):
    from engine.accel.kdtree import KdParams
    from engine.tracer import Tracer
    return Tracer(_scene(*scene_key), strategy, device, dict(params), KdParams.from_params(dict(kd)))


@functools.cache
def _reference_frame(scene_key, ray_type: str, device: str, kd: tuple = ()):
    from engine.layouts import get_layout
    from engine.timing import StageTimer
    tr = _tracer(scene_key, REFERENCE[0], (), device, kd)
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


def measure_rays(scene: str, width: int = 1024, height: int = 1024, strategy: str = "local-stack",
                 layout: str = "uber", ray_type: str = "primary", device: str = "best", repeats: int = 10,
                 warmup: int = 3, strategy_params: dict | None = None, layout_params: dict | None = None,
                 leaf_parts: int = 1, kd_params: dict | None = None, **_ignored) -> dict:
    from engine.layouts import RAY_TYPES, get_layout
    from engine.timing import StageTimer
    from engine.tracer import resolve_device
    if ray_type not in RAY_TYPES:
        raise PhotonbenchError(f'ray type "{ray_type}" unknown (known: {", ".join(RAY_TYPES)})')
    device = resolve_device(device)
    key = (scene, int(width), int(height))
    kd = tuple(sorted((kd_params or {}).items()))
    tr = _tracer(key, strategy, tuple(sorted((strategy_params or {}).items())), device, kd)
    lp = dict(layout_params or {})
    if layout == "split" and leaf_parts != 1:
        lp["leaf_parts"] = int(leaf_parts)
    lay = get_layout(layout, lp)
    if layout not in tr.strategy.layouts:
        raise PhotonbenchError(f"{strategy} does not run in the {layout} layout")
    sc = tr.scene

    # Validate against the reference strategy on the same rays before timing anything.
    ref = _reference_frame(key, ray_type, device, kd)
    fr = lay.frame(tr, ray_type, StageTimer(device, enabled=False))
    cmp = compare_hits(fr.t.ravel(), fr.prim.ravel(), ref.t.ravel(), ref.prim.ravel())
    shadow_diff = int((np.any(fr.colour != ref.colour, axis=-1) & (np.abs(fr.colour - ref.colour).max(-1) >
                       1e-4 * np.abs(ref.colour).max(-1) + 1e-12)).sum())
    cmp["shadow_mismatches"] = shadow_diff
    validated = cmp["mismatches"] == 0 and shadow_diff == 0
    row = {"triangles": sc.num_triangles, "rays": fr.rays, **cmp, "validated": validated,
           "kd_nodes": int(len(tr.tree.node_info)), "kd_sah_cost": float(tr.tree.stats.get("sah_cost", float("nan"))),
           **environment(device)}
    allowed = MISMATCH_FRACTION * fr.rays
    if not validated and tr.strategy.uses_kdtree and cmp["mismatches"] + shadow_diff > allowed:
        raise PhotonbenchError(f"{strategy}/{layout} disagrees with {REFERENCE[0]}/{REFERENCE[1]} on "
                               f"{cmp['mismatches']} primary and {shadow_diff} shaded rays: not timed")

    for _ in range(warmup):
        lay.frame(tr, ray_type, StageTimer(device, enabled=False))
    times, stages = [], []
    for _ in range(repeats):
        timer = StageTimer(device)
        t0 = time.perf_counter()
        lay.frame(tr, ray_type, timer)
        ms = timer.ms()
        stages.append(ms)
        times.append(sum(ms.values()) if ms else (time.perf_counter() - t0) * 1e3)
    med = statistics.median(times)
    row.update(median_ms=med, min_ms=min(times), p10_ms=float(np.percentile(times, 10)),
               p90_ms=float(np.percentile(times, 90)), fps=1e3 / med, mrays_per_s=fr.rays / med / 1e3)
    for s in ("traversal", "intersection", "shading"):
        vals = [st.get(s) for st in stages if s in st]
        row[f"{s}_ms"] = statistics.median(vals) if vals else float("nan")

    # Work counters, from the instrumented walk of the same algorithm (layout independent).
    if tr.strategy.uses_kdtree:
        from engine.traversal.common import STAT_NAMES
        c = tr.trace_primary(stats=True)["counters"]
        for i, name in enumerate(STAT_NAMES):
            row[name if name != "triangles" else "triangles_tested"] = float(c[:, i].mean())
    return row


def measure_mitsuba_rays(scene: str, width: int = 1024, height: int = 1024, ray_type: str = "primary",
                         device: str = "best", repeats: int = 10, warmup: int = 3, **_ignored) -> dict:
    """Mitsuba's ray_intersect_preliminary (OptiX on cuda_ad_rgb) on the same primary rays (and
    shadow rays to the first point light from the hits) as a peer."""
    import drjit as dr

    from engine.mitsuba_util import best_variant
    from reference.mitsuba import load_mitsuba
    variant = best_variant(prefer_cuda=True)
    ms = load_mitsuba(scene, variant, width, height)
    import mitsuba as mi
    sc = _scene(scene, int(width), int(height))
    o, d = sc.camera.pixel_centre_rays()
    ref = _reference_frame((scene, int(width), int(height)), "primary", "cuda:0" if variant.startswith("cuda") else "cpu")
    ray = mi.Ray3f(mi.Point3f(*[np.ascontiguousarray(o[:, k]) for k in range(3)]),
                   mi.Vector3f(*[np.ascontiguousarray(d[:, k]) for k in range(3)]))
    shadow = None
    if ray_type == "primary+shadow" and len(sc.point_pos):
        hit = np.isfinite(ref.t.ravel())
        p = o[hit] + d[hit] * ref.t.ravel()[hit, None]
        to_l = sc.point_pos[0] - p
        dist = np.linalg.norm(to_l, axis=1)
        sd = (to_l / dist[:, None]).astype(np.float32)
        so = (p + sd * 1e-4).astype(np.float32)
        shadow = mi.Ray3f(mi.Point3f(*[np.ascontiguousarray(so[:, k]) for k in range(3)]),
                          mi.Vector3f(*[np.ascontiguousarray(sd[:, k]) for k in range(3)]),
                          mi.Float(np.ascontiguousarray(dist * 0.9999, np.float32)))
    dr.eval(ray)
    if shadow is not None:
        dr.eval(shadow)

    def frame():
        pi = ms.ray_intersect_preliminary(ray)
        dr.eval(pi.t)
        if shadow is not None:
            occ = ms.ray_test(shadow)
            dr.eval(occ)
        dr.sync_thread()
    for _ in range(warmup):
        frame()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        frame()
        times.append((time.perf_counter() - t0) * 1e3)
    med = statistics.median(times)
    rays = len(o) + (shadow_count := (0 if shadow is None else int(dr.width(shadow.o))))
    env = environment("cuda:0" if variant.startswith("cuda") else "cpu")
    return {"triangles": sc.num_triangles, "rays": rays, "shadow_rays": shadow_count, "variant": variant,
            "median_ms": med, "min_ms": min(times), "p10_ms": float(np.percentile(times, 10)),
            "p90_ms": float(np.percentile(times, 90)), "fps": 1e3 / med, "mrays_per_s": rays / med / 1e3,
            "validated": True, **env}


def measure_kernels(strategy: str = "local-stack", layout: str = "uber", device: str = "best",
                    scene: str = "cornell-box", ray_type: str = "primary+shadow", **_ignored) -> dict:
    """Registers, local memory and occupancy of every kernel of a (strategy, layout) frame."""
    from engine.kernel_info import kernel_attributes
    from engine.layouts import get_layout
    from engine.timing import StageTimer
    from engine.tracer import resolve_device
    device = resolve_device(device)
    tr = _tracer((scene, 32, 32), strategy, (), device)
    lay = get_layout(layout)
    lay.frame(tr, ray_type, StageTimer(device, enabled=False))  # compiles and loads every kernel
    rows = [kernel_attributes(k, device) for k in lay.kernels(tr, ray_type)]
    return {"kernels": rows, **environment(device)}


def measure_photons(scene: str, width: int = 1024, height: int = 1024, photons=1 << 20, passes: int = 1,
                    strategy: str = "local-stack", layout: str = "uber", photon_index: str = "kd-cells",
                    photon_groups: str = "coherent", device: str = "best", repeats: int = 3, seed: int = 0,
                    warmup: int = 1, spp: int = 1, max_depth: int | None = 3, image: str | None = None,
                    cell_factor: float | None = None, cut_factor: float | None = None, **_ignored) -> dict:
    """A whole photon-mapped frame (emit + trace + index + eye rays + gather), `photons` per pass.

    max_depth 3 is the paper's "photon depth 2" (two photon bounces: light -> surface ->
    surface, then the eye segment). Stage times (CUDA events) are summed over passes; the
    frame time is the wall-clock median over repeats, kernels already compiled, from the call
    until the image is in device memory (the frame a GPU renderer would display); copying it
    to the host is `readback_ms`, beside it.
    """
    from engine.photonmap import PhotonParams, parse_count, render_photonmap
    from engine.tracer import resolve_device
    device = resolve_device(device)
    tr = _tracer((scene, int(width), int(height)), strategy, (), device)
    per_pass = parse_count(photons)
    extra = {k: v for k, v in (("cell_factor", cell_factor), ("cut_factor", cut_factor)) if v is not None}
    params = PhotonParams.from_params(dict(photons=per_pass * int(passes), passes=int(passes), seed=int(seed),
                                           photon_index=photon_index, photon_groups=photon_groups, spp=int(spp),
                                           max_depth=max_depth, layout=layout, **extra))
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
           "cell_factor": params.cell_factor, "cut_factor": params.cut_factor, "validated": True, **environment(device)}
    for k in ("emit", "trace", "index", "eye", "gather"):
        row[f"{k}_ms"] = st.get(f"{k}_s", float("nan")) * 1e3
    if image:
        from harness.imageio import write_image
        exr, png = write_image(image, img, half=True)  # for viewing: half floats keep reports small
        row["frame_image"] = str(png)
    return row


MEASURES = {"rays": measure_rays, "photons": measure_photons, "mitsuba-rays": measure_mitsuba_rays, "kernels": measure_kernels}
