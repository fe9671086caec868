"""Render a Mitsuba ground-truth reference (image + variance map): :func:`make_reference`.

Renders a scene with Mitsuba's ``path`` (default) or ``direct`` integrator on the best variant
here (cuda_ad_rgb > llvm_ad_rgb > scalar_rgb) and writes, into ``ROOT/<scene>/`` (default: the
project's ``reference/``), ``<settings>.exr`` (the mean of all N samples per pixel),
``<settings>_var.exr`` (variance of that mean), ``<settings>.png`` (preview) and
``<settings>.json`` (sidecar); see :mod:`reference.store` for the naming, the chunk/seed scheme
and the variance estimator. Everything is rendered first and then staged as hidden temporary
files that are renamed into place only when all of them are complete (the sidecar last), so
a failure or Ctrl-C leaves no partial file and never a mixed old/new set that
:func:`reference.store.load_reference` would accept.

:func:`make_reference` returns the written paths and the sidecar dict; the caller passes the
sidecar's ``git_commit`` in (this package imports nothing from harness). The command line is
``photonbench reference`` (harness/cli/reference.py), with the same arguments.
"""
from __future__ import annotations

import contextlib
import datetime
import json
import os
import platform
import secrets
import subprocess
import sys
import time
from pathlib import Path

from engine.errors import PhotonbenchError
from reference import store
from reference.store import Settings

__all__ = ["make_reference", "default_chunk_spp", "photonbench_version", "LANE_BUDGET"]

# Samples per Mitsuba render call when --chunk-spp is not given: at most this many, so that
# a 1024x1024 reference on a GPU renders 4 spp per call and a 64x64 one up to 1024.
LANE_BUDGET = 1 << 22


def default_chunk_spp(spp: int, width: int, height: int) -> int:
    """The largest divisor of spp that is <= spp/2 and <= LANE_BUDGET / (width*height) (>= 1)."""
    cap = max(1, min(spp // 2, LANE_BUDGET // max(1, width * height)))
    return next(d for d in range(cap, 0, -1) if spp % d == 0)


def photonbench_version() -> str:
    try:
        import tomllib
        return tomllib.loads((store.PROJECT / "pyproject.toml").read_text())["project"]["version"]
    except (OSError, KeyError, ValueError):
        from importlib.metadata import PackageNotFoundError, version
        try:
            return version("photonbench")
        except PackageNotFoundError:
            return "unknown"


def _cpuinfo(field: str) -> str | None:
    """The first /proc/cpuinfo line of `field` (its value), or None where there is none."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(field):
                return line.split(":", 1)[1].strip()
    return None


def _cpu_name() -> str:
    return _cpuinfo("model name") or platform.processor() or platform.machine()


def _cpu_simd() -> str:
    """The widest x86 vector extension here: Dr.Jit's LLVM backend sizes its packets by it (16
    lanes with AVX-512, 8 with AVX2), which moves the last bits of llvm_ad_rgb renders."""
    flags = _cpuinfo("flags")
    if flags is None:
        return platform.machine()
    return next((f for f in ("avx512f", "avx2", "avx", "sse4_2") if f in flags.split()), "none")


def _gpu_name() -> str | None:
    with contextlib.suppress(Exception):
        r = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader", "-i", "0"],
                           capture_output=True, text=True, timeout=10)
        if r.returncode == 0:
            return r.stdout.strip() or None
    return None


def _choose_variant(variant: str | None) -> str:
    from engine.mitsuba_util import best_variant, variant_works
    if variant is None:
        return best_variant()
    import mitsuba as mi
    if variant not in mi.variants():
        raise PhotonbenchError(f'"{variant}": Mitsuba variant unknown (known: {", ".join(mi.variants())})')
    if not variant_works(variant):
        raise PhotonbenchError(f"Mitsuba variant {variant} does not work on this machine "
                               f"(no GPU / no working LLVM); best here: {best_variant()}")
    return variant


def _commit_files(staged: list[tuple[Path, Path]]):
    """Rename every staged temp file onto its target, in order (the sidecar comes last)."""
    for tmp, target in staged:
        os.replace(tmp, target)


def make_reference(spec: str, *, integrator: str = "path", max_depth: int | None = None,
                   width: int | None = None, height: int | None = None, spp: int = 1024,
                   seed: int = 0, variant: str | None = None, chunk_spp: int | None = None,
                   root=None, progress: bool | None = None, threads: int = 1,
                   as_converted: bool = False, tessellation: float | None = None,
                   defines: dict[str, str] | None = None, git_commit: str | None = None) -> tuple[dict, dict]:
    """Render and write one reference; returns ({"image"|"variance"|"preview"|"sidecar": Path}, meta).

    `git_commit`: the commit of the code that renders, recorded in the sidecar (None: not
    known; the CLI passes the project's). `defines`: an XML scene's `$name` values (--define),
    recorded in the sidecar and its command.

    `threads`: Dr.Jit's LLVM worker threads (0 = one per core). The default 1 makes the
    pixels a function of the settings alone: with several threads the work is cut into
    blocks whose size follows the thread count, a pixel's samples can straddle two blocks,
    and their film scatter-adds then land in whatever order the threads run, so the float
    sums differ in the last bits between runs and between machines with other core counts.

    `as_converted`: Mitsuba renders the scene as the engine sees it (the converted triangles,
    materials and lights, analytic shapes tessellated to `tessellation`; see
    reference.mitsuba.converted_dict) rather than the scene as written. Such a reference is
    written to ``<root>/<scene>+converted/`` (same file names), so that it never replaces the
    as-written one; the sidecar's "scene_as" says which ("written" or "converted").
    """
    if threads < 0:
        raise PhotonbenchError(f"--threads must be >= 0 (got {threads})")
    from engine.imageio import write_exr, write_png
    from reference.mitsuba import load_mitsuba, render_chunked
    from tqdm import tqdm

    t_start = time.perf_counter()
    from engine.scene import load_scene
    scene = load_scene(spec, width, height, tessellation=tessellation, defines=defines)
    settings, scene_hash = store.resolve_settings(spec, integrator=integrator, max_depth=max_depth,
                                                  width=width, height=height, spp=spp, seed=seed,
                                                  scene=scene)
    if chunk_spp is None:
        chunk_spp = default_chunk_spp(settings.spp, settings.width, settings.height)
    elif chunk_spp < 1 or settings.spp % chunk_spp or settings.spp // chunk_spp < 2:
        raise PhotonbenchError(f"--chunk-spp {chunk_spp} must divide --spp {settings.spp} into "
                               f"at least 2 chunks")
    from engine.tracer import check_resolution
    check_resolution(settings.width, settings.height)
    variant = _choose_variant(variant)
    exr = store.reference_path(spec, settings, root=root, as_converted=as_converted)

    import drjit as dr
    import mitsuba as mi
    if variant.startswith("llvm"):
        dr.set_thread_count(threads or os.cpu_count() or 1)
    t0 = time.perf_counter()
    mscene = load_mitsuba(spec, variant, settings.width, settings.height, settings.integrator_dict(),
                          as_converted=as_converted, tessellation=tessellation, defines=defines)
    load_s = time.perf_counter() - t0
    name = f"{exr.parent.name}/{settings.string()}"
    show = sys.stderr.isatty() if progress is None else progress
    with tqdm(total=settings.spp, unit="spp", desc=name, disable=not show, file=sys.stderr,
              dynamic_ncols=True, leave=True) as bar:
        img, var, render_s = render_chunked(mscene, settings.spp, chunk_spp, settings.seed,
                                            on_chunk=lambda k, n: bar.update(n),
                                            seed_stride=store.SEED_STRIDE)
    del mscene
    import numpy as np
    if not (np.isfinite(img).all() and np.isfinite(var).all()):
        raise PhotonbenchError(f"{name}: Mitsuba returned NaN/inf pixels; not writing a reference")

    paths = {"image": exr, "variance": store.variance_path(exr), "preview": store.preview_path(exr),
             "sidecar": store.sidecar_path(exr)}
    exr.parent.mkdir(parents=True, exist_ok=True)
    tag = f"{os.getpid()}.{secrets.token_hex(4)}"
    tmp = {k: p.with_name(f".{p.name}.{tag}.tmp") for k, p in paths.items()}
    try:
        write_exr(tmp["variance"], var)
        write_exr(tmp["image"], img)
        write_png(tmp["preview"], img)
        n_chunks = settings.spp // chunk_spp
        meta = {
            "format": store.FORMAT,
            "scene": store.scene_dir_name(spec),
            "scene_spec": spec,
            "scene_hash": scene_hash,
            "scene_as": "converted" if as_converted else "written",
            "tessellation": scene.tessellation,  # None: no analytic shapes
            "defines": dict(defines or {}),
            "settings": settings.string(),
            "integrator": settings.integrator,
            "max_depth": settings.max_depth,
            "width": settings.width,
            "height": settings.height,
            "resolution": [settings.width, settings.height],
            "spp": settings.spp,
            "seed": settings.seed,
            "chunk_spp": chunk_spp,
            "chunks": n_chunks,
            "chunk_seeds": f"seed * {store.SEED_STRIDE} + k, k = 0..{n_chunks - 1}",
            "image": "mean of all spp samples per pixel (box filter), linear RGB float32",
            "variance": ("per pixel-channel variance of the stored mean, unbiased between-chunk "
                         "estimate sum_k (c_k - m)^2 / (K (K - 1)); K = 2 gives (a - b)^2 / 4"),
            "variant": variant,
            "threads": threads if variant.startswith("llvm") else None,
            "mitsuba_version": mi.__version__,
            "drjit_version": dr.__version__,
            "photonbench_version": photonbench_version(),
            "git_commit": git_commit,
            "host": {"cpu": _cpu_name(), "simd": _cpu_simd(), "machine": platform.machine(),
                     "gpu": _gpu_name() if variant.startswith("cuda") else None},
            "render_seconds": round(render_s, 3),
            "load_seconds": round(load_s, 3),
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "mean_rgb": [float(x) for x in img.reshape(-1, 3).mean(0)],
            "rel_rms_stderr": float(np.sqrt(var.mean()) / max(float(img.mean()), 1e-30)),  # sqrt(mean var) / mean img
            "files": {"image": {"name": exr.name, "sha256": store.file_sha256(tmp["image"])},
                      "variance": {"name": paths["variance"].name,
                                   "sha256": store.file_sha256(tmp["variance"])}},
            "command": store.regenerate_command(spec, settings, root=root, variant=variant,
                                                chunk_spp=chunk_spp,
                                                threads=threads if variant.startswith("llvm") else 1,
                                                as_converted=as_converted, defines=defines)
                       + (f" --tessellation {tessellation!r}" if tessellation is not None else ""),
        }
        from engine.imageio import write_atomic_text
        write_atomic_text(tmp["sidecar"], json.dumps(meta, indent=1) + "\n")
        _commit_files([(tmp[k], paths[k]) for k in ("variance", "image", "preview", "sidecar")])
    except BaseException:
        for p in tmp.values():
            with contextlib.suppress(OSError):
                p.unlink()
        raise
    meta["total_seconds"] = time.perf_counter() - t_start
    return paths, meta
