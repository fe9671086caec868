"""`photonbench reference`: render a Mitsuba ground-truth reference (image + variance map)::

    photonbench reference SCENE [--spp N] [--max-depth D] [--width W --height H] [--seed S]
                                [--variant V] [--integrator path|direct] [--chunk-spp C]
                                [--root DIR] [--define NAME=VALUE] [--progress | --no-progress]

The work is reference.render.make_reference (same arguments); this module gives it the git
commit of the code for the sidecar and prints what was written. Errors propagate as
PhotonbenchError (ValueError); harness.cli.main turns them into one line and exit code 2.
"""
from __future__ import annotations

import argparse

from harness.cli.args import add_define_arg, add_tessellation_arg, defines
from reference import store
from reference.render import LANE_BUDGET, make_reference


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``reference`` verb on an argparse subparsers object."""
    p = subparsers.add_parser(
        "reference",
        help="render a Mitsuba ground-truth reference (EXR + variance map + JSON sidecar)",
        description=(
            "Render SCENE with Mitsuba 3 (path or direct integrator, box pixel filter) on the best "
            "variant here (cuda_ad_rgb > llvm_ad_rgb > scalar_rgb) and write "
            "ROOT/<scene>/<settings>.exr (mean of all SPP samples), <settings>_var.exr (variance of "
            "that mean, from SPP/CHUNK_SPP >= 2 independent chunks; chunk k uses seed "
            "SEED*1000003+k), <settings>.png and <settings>.json, e.g. "
            "reference/cornell-box/path_d8_64x64_spp1024_s0.exr. Regenerating with the same "
            "settings, --chunk-spp and variant gives bit-identical pixels (on llvm_ad_rgb with the "
            "default --threads 1)."),
    )
    p.add_argument("scene", help="built-in scene name (see `scenes`), a Mitsuba .xml file, or a .py "
                                 "file exposing `scene` (a dict)")
    p.add_argument("--integrator", choices=store.INTEGRATORS, default="path",
                   help="Mitsuba integrator (default: path)")
    p.add_argument("--max-depth", type=int, default=None,
                   help="path integrator's max_depth (default: the scene's integrator's, 8 for the "
                        "built-ins; -1 = unlimited)")
    p.add_argument("--width", type=int, default=None, help="film width (default: the scene's)")
    p.add_argument("--height", type=int, default=None, help="film height (default: the scene's)")
    p.add_argument("--spp", type=int, default=1024,
                   help="total samples per pixel of the stored image (default 1024)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument("--chunk-spp", type=int, default=None,
                   help="samples per Mitsuba render call; must divide --spp into >= 2 chunks "
                        f"(default: the largest divisor of spp <= spp/2 with W*H*chunk <= {LANE_BUDGET})")
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant, e.g. cuda_ad_rgb, llvm_ad_rgb, scalar_rgb (default: the "
                        "best one that works here)")
    p.add_argument("--threads", type=int, default=1,
                   help="Dr.Jit LLVM worker threads (default 1: bit-for-bit repeatable; 0 = one per "
                        "core, faster, but the last bits of the pixels then vary from run to run)")
    p.add_argument("--root", default=None, metavar="DIR",
                   help=f"folder that holds <scene>/ (default: {store.ROOT})")
    p.add_argument("--as-converted", action="store_true",
                   help="render the scene as the engine sees it (its triangles, analytic shapes "
                        "tessellated, materials and lights, written back as a Mitsuba scene) "
                        f"instead of the scene as written; stored under <scene>{store.CONVERTED_SUFFIX}/")
    add_tessellation_arg(p)
    add_define_arg(p)
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="tqdm progress bar on stderr (default: when stderr is a terminal)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Execute the ``reference`` verb; returns 0. Errors propagate as PhotonbenchError (ValueError)."""
    from harness.provenance import git_commit  # PHOTONBENCH_GIT_COMMIT on a copy that is no checkout
    paths, meta = make_reference(args.scene, integrator=args.integrator, max_depth=args.max_depth,
                                 width=args.width, height=args.height, spp=args.spp, seed=args.seed,
                                 variant=args.variant, chunk_spp=args.chunk_spp, root=args.root,
                                 progress=args.progress, threads=args.threads,
                                 as_converted=args.as_converted, tessellation=args.tessellation,
                                 defines=defines(args), git_commit=git_commit(required=False))
    sizes = ", ".join(f"{p.name} ({p.stat().st_size / 1024:.1f} KiB)" for p in paths.values())
    print(f"{meta['scene']}{' (as converted)' if _as_converted(meta) else ''}: {meta['settings']} on {meta['variant']} (Mitsuba {meta['mitsuba_version']}), "
          f"{meta['chunks']} chunks of {meta['chunk_spp']} spp, rendered in {meta['render_seconds']:.1f} s, "
          f"RMS std. error / mean {meta['rel_rms_stderr']:.2e}")
    print(f"  wrote {store.display_path(paths['image'].parent)}/: {sizes}")
    return 0


def _as_converted(meta: dict) -> bool:
    return meta.get("scene_as") == "converted"
