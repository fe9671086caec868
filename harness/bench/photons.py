"""The `photons` rows: a whole photon-mapped frame (emit, trace, index, eye rays, gather) timed
over repeats, and validated by its mean radiance against Mitsuba's path tracer."""
from __future__ import annotations

import functools

import numpy as np

from harness.bench import frames
from harness.bench.frames import REFERENCE
from harness.provenance import device_environment

__all__ = ["VALIDATION_SPP", "VALIDATION_PIXELS", "path_reference", "validate_photon_image", "measure_photons"]


# Photon rows: the frame's mean against Mitsuba's path tracer at the same max_depth (the
# photon map blurs, so per-pixel error says more about the radius than about correctness;
# the mean is what a wrong emission, power or gather would change). The tolerance is the
# photon map's own noise in the mean (~ 1 / sqrt(photons), three sigma) plus 5% for its bias.
VALIDATION_SPP = 64
VALIDATION_PIXELS = 1 << 16   # the reference renders at most this many pixels (box-downsampled)


@functools.cache
def path_reference(scene: str, width: int, height: int, max_depth: int | None, defines: tuple = ()) -> tuple:
    """(Mitsuba's path-traced image of the scene, box-downsampled to at most VALIDATION_PIXELS, or
    None on scalar_rgb; the variant). `defines`: an XML scene's `$name` values as a cache_key tuple."""
    from engine.mitsuba_util import best_variant
    from reference.mitsuba import load_mitsuba, render
    variant = best_variant(prefer_cuda=True)
    if variant.startswith("scalar"):
        return None, variant
    f = 1
    while (width // f) * (height // f) > VALIDATION_PIXELS and width % (2 * f) == 0 and height % (2 * f) == 0:
        f *= 2
    integ = {"type": "path", "max_depth": -1 if max_depth is None else int(max_depth)}
    ms = load_mitsuba(scene, variant, width // f, height // f, integ, defines=dict(defines) or None)
    img, _ = render(ms, spp=VALIDATION_SPP, seed=7)
    return img, variant


@functools.cache
def _sees_emitter(scene: str, width: int, height: int, f: int, device: str, defines: tuple = ()) -> np.ndarray:
    """Pixels (of the f-times downsampled image) whose 3x3 neighbourhood sees an area light:
    left out of the comparison, since few eye samples point-sample the light's edge where
    Mitsuba integrates the pixel (at 16x16 and 1 spp the mean differs by 2.5x from that alone)."""
    from scipy.ndimage import binary_dilation
    tr = frames.cached_tracer(frames.scene_key(scene, width, height, dict(defines)), REFERENCE[0], (), device)
    prim = tr.trace_primary()["prim"]
    em = tr.scene.tri_emission.max(axis=1) > 0
    hit = (prim >= 0) & em[np.maximum(prim, 0)]
    hit = hit.reshape(height // f, f, width // f, f).any(axis=(1, 3))
    return binary_dilation(hit, np.ones((3, 3), bool))


def validate_photon_image(img, scene: str, width: int, height: int, max_depth, photons: int,
                          device: str = "cpu", defines: dict | None = None) -> dict:
    """-> validated, validation, validation_mean_ratio, validation_tolerance for one photon frame
    (`defines`: the XML scene's `$name` values it was rendered with, for Mitsuba's render too)."""
    from engine.mitsuba_util import LLVM_HINT
    d = frames.cache_key(defines)
    ref, variant = path_reference(scene, width, height, max_depth, d)
    if ref is None:
        return {"validated": False, "validation": f"not checked: no vectorised Mitsuba variant ({LLVM_HINT})"}
    tol = 0.05 + 3.0 / np.sqrt(max(int(photons), 1))
    img = np.asarray(img, np.float64).reshape(height, width, 3)
    ref = np.asarray(ref, np.float64)
    f = width // ref.shape[1]
    img = img.reshape(ref.shape[0], f, ref.shape[1], f, 3).mean(axis=(1, 3))
    keep = ~_sees_emitter(scene, width, height, f, device, d)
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
                    estimator: str = "direct-vis", estimator_params: dict | None = None, defines: dict | None = None,
                    **_ignored) -> dict:
    """A whole photon-mapped frame (emit + trace + index + eye rays + gather), `photons` per pass.

    max_depth 3 is the paper's "photon depth 2" (two photon bounces: light -> surface ->
    surface, then the eye segment). `estimator` (engine.photon.estimators; its parameters in
    `estimator_params`) says how the photon map becomes the image: direct-vis is the paper's.
    Stage times (CUDA events) are summed over passes; the frame time is the wall-clock median
    over repeats, kernels already compiled, from the call
    until the image is in device memory (the frame a GPU renderer would display); copying it
    to the host is `readback_ms`, beside it. `defines`: an XML scene's `$name` values (bench
    --define), for the frame and Mitsuba's validation render alike.
    """
    from engine.photon import PhotonParams, parse_count, render_photonmap
    from engine.tracer import resolve_device
    device = resolve_device(device)
    tr = frames.cached_tracer(frames.scene_key(scene, width, height, defines), strategy, (), device,
                              frames.cache_key(kd_params))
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
           **{f"map_{name}_photons": m["photons_stored"] for name, m in st["maps"].items()}, **device_environment(device)}
    for k in ("emit", "trace", "index", "eye", "gather"):
        row[f"{k}_ms"] = st.get(f"{k}_s", float("nan")) * 1e3
    row.update(validate_photon_image(img, scene, int(width), int(height), max_depth, st["photons_emitted"], device,
                                     defines))
    if image:
        from engine.imageio import write_image
        exr, png = write_image(image, img, half=True)  # for viewing: half floats keep reports small
        row["frame_image"] = str(png)
    return row
