"""The `mitsuba-rays` rows: the Mitsuba peer on exactly our rays (the camera rays and the frame's
shadow rays), validated by the peer rule against the reference strategy's answers and timed by
its own kernels (Dr.Jit's kernel history), the host clock beside them."""
from __future__ import annotations

import contextlib
import time

import numpy as np

from engine.errors import PhotonbenchError
from harness.bench import frames
from harness.bench.frames import PEER_MISMATCH_FRACTION, PEER_VALIDATION, T_REL_PEER, TRAVERSAL_RAY_TYPES
from harness.provenance import device_environment

__all__ = ["measure_mitsuba_rays"]


def measure_mitsuba_rays(scene: str, width: int = 1024, height: int = 1024, ray_type: str = "primary",
                         device: str = "best", repeats: int = 10, warmup: int = 3, ray_order: str = "tiles",
                         defines: dict | None = None, **_ignored) -> dict:
    """Mitsuba's ray_intersect_preliminary (OptiX on cuda_ad_rgb) and ray_test on exactly our
    rays: the camera rays and, for primary+shadow / any, the frame's shadow rays (same
    origins, directions, t_max and count). Validated against the reference strategy's hits.
    `defines`: an XML scene's `$name` values (bench --define), for our scene and Mitsuba's alike."""
    from engine.mitsuba_util import LLVM_HINT, best_variant
    from engine.tracer import resolve_device
    variant = best_variant(prefer_cuda=True)
    if variant.startswith("scalar"):
        raise PhotonbenchError(f"Mitsuba peer rows need a vectorised variant (cuda_ad_rgb or llvm_ad_rgb), "
                               f"only scalar_rgb works here: {LLVM_HINT}")
    import drjit as dr

    from reference.mitsuba import load_mitsuba
    ours = resolve_device("cuda:0" if variant.startswith("cuda") else "cpu")
    key = frames.scene_key(scene, width, height, defines)
    sc = frames.cached_scene(*key)
    # For primary / primary+shadow the camera rays go in pixel order, as the frame kernels cast them.
    fr = frames.frame_rays(key, ours, (), ray_order if ray_type in TRAVERSAL_RAY_TYPES else "rows")  # before load_mitsuba: scene conversion sets the scalar variant
    ms = load_mitsuba(scene, variant, width, height, defines=defines)
    import mitsuba as mi

    def mi_rays(o, d, tm):
        r = mi.Ray3f(mi.Point3f(*[np.ascontiguousarray(o[:, k]) for k in range(3)]),
                     mi.Vector3f(*[np.ascontiguousarray(d[:, k]) for k in range(3)]))
        # Set maxt by name: Ray3f(o, d, x) takes x as the time, leaving maxt infinite.
        r.maxt = mi.Float(np.ascontiguousarray(np.minimum(tm, 3.0e38), np.float32))
        return r
    has_shadow = len(fr["rays"]["any"][0]) > 0
    if ray_type == "any" and not has_shadow:
        raise PhotonbenchError(frames.no_shadow_rays(scene))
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
            **frames.timing_summary(times, rays, walls), **device_environment(ours)}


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
