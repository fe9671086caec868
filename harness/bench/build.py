"""The `build` rows: the build time of one acceleration structure on one scene (our kd-tree
builders, Warp's BVH constructors, Mitsuba's scene construction), each validated: kd-trees by
their structure (and kd-gpu against the cpu builder's SAH cost), the others by their hits."""
from __future__ import annotations

import statistics
import time

import numpy as np

from engine.errors import PhotonbenchError
from harness.bench import frames
from harness.bench.frames import PEER_MISMATCH_FRACTION, PEER_VALIDATION, T_REL_PEER
from harness.provenance import device_environment

__all__ = ["BUILD_STRUCTURES", "MITSUBA_BUILD_RAYS", "BUILD_TIMED_FROM", "SAH_TOLERANCE", "measure_build",
           "mitsuba_build"]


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
                  kd_params: dict | None = None, compare_cpu: bool = True, defines: dict | None = None,
                  **_ignored) -> dict:
    """Build time of one acceleration structure on one scene (from where BUILD_TIMED_FROM says
    the triangles are; the kd-trees end in host memory, as the tracer takes them).

    kd-tree rows carry the tree's SAH cost, nodes, leaves, depth, references and memory (the
    arrays of engine.accel.KdTree) and are validated by their structure (structure_problems);
    kd-gpu also against the cpu builder's tree of the same scene and parameters (from the tree
    cache): SAH cost at most SAH_TOLERANCE times its, unless `compare_cpu` is false (scenes
    whose numpy build takes minutes: the structure alone, and the row says so). Warp keeps its
    BVH nodes in native memory: BVH rows, like Mitsuba's, are validated by the built structure's
    closest hits on a small frame against the reference strategy's. `defines`: an XML scene's
    `$name` values (bench --define; Mitsuba's build takes our triangles of that scene)."""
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
    sc = frames.cached_scene(*frames.scene_key(scene, 16, 16, defines))
    check_key = frames.scene_key(scene, MITSUBA_BUILD_RAYS, MITSUBA_BUILD_RAYS, defines)  # the checks' frame
    row = {"triangles": sc.num_triangles, "builder": builder, "timed_from": BUILD_TIMED_FROM[builder.partition("-")[0]],
           **device_environment(device)}
    family, _, name = builder.partition("-")
    if family == "mitsuba":
        fr = frames.frame_rays(check_key, device)  # before the variant: see below
        build, info = mitsuba_build(sc, device)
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
        fr = frames.frame_rays(check_key, device)  # the check's rays and answers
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


def mitsuba_build(sc, device: str):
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
