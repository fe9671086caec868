"""`photonbench render`: a photon-mapped render (or direct light only) to EXR, a PNG beside it,
on this host's devices or with its photon passes on a Ray cluster."""
from __future__ import annotations

import time

from harness.cli.args import (add_scene_args, add_strategy_args, check_out, kd_params, load_scene_arg,
                              parse_strategy, print_stages)


# render's estimator: the cleanest image for its time at render's defaults (1M photons, one
# pass, 4 spp), measured on the CPU at cornell-box's 256x256 against a 2048-spp Mitsuba render
# (relMSE): nee 0.0081 in 1.55 s, direct-vis 0.0092 in 1.64 s; progressive nee, 8 passes of
# 128K photons x 1 spp (make demo): 0.0042 in 2.0 s. At 128x128 against a 4096-spp render, at
# about 1.7 s each: progressive nee 0.0024, sppm 0.0026, nee (these defaults) 0.0041, and the
# bidirectional ones well behind on the CPU: vcm (8 passes of 16K light subpaths x 1 spp) 0.0107,
# bdpt 0.0105 (issue 33 re-decides on the GPU). The library and the experiments keep the
# paper's direct visualisation (PhotonParams.estimator).
RENDER_ESTIMATOR = "nee"


def add_parser(sub):
    p = sub.add_parser("render", help="photon-mapped render (--estimator nee (default), direct-vis, final-gather, "
                                      "sppm, vcm, bdpt, bpm, lt; or --direct light) to EXR (+ PNG beside it)")
    add_scene_args(p)
    add_strategy_args(p)
    p.add_argument("--out", required=True, help="output .exr (a .png is written beside it)")
    p.add_argument("--direct", action="store_true", help="direct light only (light and BSDF samples, MIS; every BSDF), no photons")
    p.add_argument("--light-samples", type=int, default=1, help="--direct: area-light samples per hit")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--cluster", metavar="ADDRESS", default=None,
                   help="photon passes on a Ray cluster: local (a Ray instance on this host), auto, "
                        "ray://HOST:PORT or HOST:PORT (see README, 'Running on a Ray cluster')")
    from engine.photon import add_photon_args
    add_photon_args(p, estimator=RENDER_ESTIMATOR)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from engine.tracer import Tracer
    from engine.imageio import write_image
    out = check_out(args.out, (".exr",))
    t0 = time.perf_counter()
    scene = load_scene_arg(args)
    stages = {"load scene": time.perf_counter() - t0}
    algo, layout, params = parse_strategy(args)
    kd = kd_params(args)
    if args.direct and args.cluster:
        from engine.errors import PhotonbenchError
        raise PhotonbenchError("--cluster runs photon passes; --direct renders on this host only")
    if args.direct:
        from engine.direct import render_direct
        tracer = Tracer(scene, algo, args.device, params, kd_params=kd)
        stages.update({k.replace("_s", ""): v for k, v in tracer.timings.items()})
        spp = args.spp or 16
        img, st = render_direct(tracer, spp=spp, light_samples=args.light_samples, seed=args.seed or 0)
        stages["compile"] = st["compile_s"]
        stages["render"] = st["render_s"]
        what, rays, secs = f"{spp} spp, direct light", st["rays"], st["render_s"]
    else:
        from engine.photon import params_from_args, photon_tracers, render_photonmap
        pm = params_from_args(args).replace(layout=layout)
        if args.cluster:  # passes on a Ray cluster (harness/bench/cluster.py); no tracer on this host
            img, st = _render_on_cluster(args, scene, algo, params, pm, kd)
            tracers = [_Where(", ".join(st["devices"]))]
        else:
            tracers = photon_tracers(scene, algo, args.device, strategy_params=params, kd_params=kd)
            stages.update({k.replace("_s", ""): v for k, v in tracers[0].timings.items()})
            img, st = render_photonmap(tracers, pm, progress=not args.quiet)
        for k in ("compile", "emit", "trace", "index", "eye", "gather"):
            if f"{k}_s" in st:
                stages[k] = st[f"{k}_s"]
        radius = st["radius"][0] if st.get("radius") else float("nan")
        est = ", ".join(f"{k}={v}" for k, v in st["estimator_params"].items())
        if "light_paths" in st:  # a bidirectional estimator: subpaths, their kept light vertices
            counts = (f"{st['light_paths']:,} light and {st['camera_paths']:,} camera subpaths in {pm.passes} "
                      f"pass(es), {st['photons_stored']:,} light vertices kept, merging radius {radius:.4g}")
        else:
            counts = (f"{st['photons_emitted']:,} photons in {pm.passes} pass(es), {st['photons_stored']:,} stored, "
                      f"radius {radius:.4g}{' (progressive)' if pm.progressive else ''}")
        what = f"photon map ({pm.estimator}{f': {est}' if est else ''}): {counts}, {pm.spp} spp"
        rays = st["rays"]
        secs = sum(st.get(f"{k}_s", 0.0) for k in ("emit", "trace", "index", "eye", "gather"))
        stages["frame (sum)"] = secs
        stages["readback"] = st["readback_s"]
        tracer = tracers[0]
    exr, png = write_image(out, img)
    print(f"{scene.name}: {scene.num_triangles} triangles, {scene.camera.width}x{scene.camera.height}, "
          f"{what}, strategy {algo}/{layout} on {', '.join(sorted({tracer.device} | {t.device for t in ([] if args.direct else tracers)}))} -> {exr}, {png}")
    print_stages(stages, rays, secs)
    return 0


class _Where:
    """Where a cluster render ran, for the summary line (in place of a local tracer)."""

    def __init__(self, device: str):
        self.device = device


def _render_on_cluster(args, scene, algo, params, pm, kd=None):
    from harness.bench import cluster
    device = "best" if args.device == "all" else args.device
    with cluster.connect(args.cluster, need_gpu=device.startswith("cuda"), device=device):
        return cluster.render(scene, algo, device, params, pm, progress=not args.quiet, kd_params=kd)
