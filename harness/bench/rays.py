"""The `rays` rows: one (strategy, layout) traced on one frame's rays, validated against the
reference strategy on the same rays, then timed (CUDA events around the kernels), with the
kernels' resources and the walk's work counters beside the times; and the parallel preload of
the kernels a list of rays points will launch (PRELOADS in harness.bench.measures)."""
from __future__ import annotations

import statistics
import time

import numpy as np

from engine.errors import PhotonbenchError
from harness.bench import frames
from harness.bench.frames import (MISMATCH_FRACTION, PEER_MISMATCH_FRACTION, PEER_VALIDATION, REFERENCE, T_REL,
                                  T_REL_PEER, TRAVERSAL_RAY_TYPES)
from harness.provenance import device_environment

__all__ = ["measure_rays", "preload_kernels"]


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
                 defines: dict | None = None, **_ignored) -> dict:
    """One (strategy, layout) on one frame's rays; `ray_order` orders the traversal-only rays;
    `defines`: an XML scene's `$name` values (bench --define)."""
    from engine.layouts import RAY_TYPES, get_layout
    from engine.timing import StageTimer
    from engine.tracer import resolve_device
    if ray_type not in RAY_TYPES + TRAVERSAL_RAY_TYPES:
        raise PhotonbenchError(f'ray type "{ray_type}" unknown (known: {", ".join(RAY_TYPES + TRAVERSAL_RAY_TYPES)})')
    device = resolve_device(device)
    key = frames.scene_key(scene, width, height, defines)
    kd = frames.cache_key(kd_params)
    tr = frames.cached_tracer(key, strategy, frames.cache_key(strategy_params), device, kd)
    lp = dict(layout_params or {})
    if layout == "split" and leaf_parts != 1:
        lp["leaf_parts"] = int(leaf_parts)
    lay = get_layout(layout, lp)
    if layout not in tr.strategy.layouts:
        raise PhotonbenchError(f"{strategy} does not run in the {layout} layout")
    sc = tr.scene
    row = {"triangles": sc.num_triangles, "kd_nodes": int(len(tr.tree.node_info)),
           "kd_sah_cost": float(tr.tree.stats.get("sah_cost", float("nan"))), **device_environment(device)}

    # warp-bvh, kd-tree walks with a test that is not watertight, and shadow rays walked another
    # way than as given: validated by the peer rule
    peer = (not tr.strategy.uses_kdtree or not lay.watertight
            or (ray_type in ("any", "primary+shadow") and not tr.strategy.exact_any_hit))
    if ray_type in TRAVERSAL_RAY_TYPES:
        fr_rays = frames.frame_rays(key, device, kd, ray_order)
        o, d, tm = frames.device_rays(fr_rays["rays"][ray_type], device)
        t_ref, p_ref = fr_rays["ref"][ray_type]
        nrays = len(t_ref)
        if nrays == 0:
            raise PhotonbenchError(frames.no_shadow_rays(scene))

        def run(timer):
            return lay.trace(tr, o, d, tm, ray_type, timer)
        t, p = run(StageTimer(device, enabled=False))
        cmp = (frames.compare_hits(t.numpy(), p.numpy(), t_ref, p_ref) if ray_type == "closest"
               else frames.compare_any(p.numpy(), p_ref))
        if peer and ray_type == "closest":
            from harness.bench.agreement import hit_agreement
            ro, rd, _ = fr_rays["rays"][ray_type]
            a = hit_agreement(sc, ro, rd, t_ref, t.numpy(), rel=T_REL_PEER)
            cmp["mismatches"], cmp["cracks_excused"] = a["disagree"], a["excused"]
        cmp["shadow_mismatches"] = 0
    else:
        ref = frames.reference_frame(key, ray_type, device, kd)

        def run(timer):
            return lay.frame(tr, ray_type, timer)
        fr = run(StageTimer(device, enabled=False))
        nrays = fr.rays
        cmp = frames.compare_hits(fr.t.ravel(), fr.prim.ravel(), ref.t.ravel(), ref.prim.ravel())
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
    row.update(frames.timing_summary(times, nrays, walls), timing=frames.timing_method(device, bool(stages[-1])))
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


def preload_kernels(points: list[dict], workers: int | None = None) -> int:
    """Compile the uber kernels of a list of `rays` points (their parameters) before any runs,
    in parallel (wp.force_load, `workers` threads; default one per CPU): one at a time, as each
    point first launches, they take most of a traversal experiment's first trial on the GPU.
    Per device and block size; the instrumented walk of each strategy (the counters) too.
    -> the number of modules. CPU points are left to compile as they run."""
    import os

    import warp as wp

    from engine.layouts import get_layout
    from engine.tracer import primary_kernel, resolve_device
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
        ks = lay.kernels_for(strategy, q.get("ray_type", "primary")) + [primary_kernel(strategy.walk("closest", True))]
        mods = groups.setdefault((device, lay.block_dim), {})
        for k in ks:
            mods[id(k.module)] = k.module
    for (device, block_dim), mods in groups.items():
        wp.force_load(device=device, modules=list(mods.values()), block_dim=block_dim,
                      max_workers=workers or os.cpu_count() or 1)
    return sum(len(m) for m in groups.values())
