"""photonbench command line: `python -m harness VERB ...` (also installed as `photonbench`).

Every verb has --help. Bad input ends with one line `error: ...` on stderr and exit code 2;
outputs are written atomically, so a failed run leaves no partial file.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import time
from pathlib import Path

log = logging.getLogger("photonbench")


def _add_scene_args(p, resolution=True):
    p.add_argument("scene", help="built-in scene name (see `scenes`), a Mitsuba .xml file, or a .py file exposing `scene` (a dict)")
    if resolution:
        p.add_argument("--width", type=int, default=None, help="film width (default: the scene's)")
        p.add_argument("--height", type=int, default=None, help="film height (default: the scene's)")
    add_tessellation_arg(p)


def add_tessellation_arg(p):
    p.add_argument("--tessellation", type=float, default=None, metavar="REL",
                   help="analytic shapes (sphere, disk, cylinder) become triangles at most REL times "
                        "the scene's bounding-box diagonal from the true surface (default: "
                        "$PHOTONBENCH_TESSELLATION, else 1e-3)")


def _add_strategy_args(p):
    p.add_argument("--strategy", default="local-stack",
                   help="traversal algorithm, or ALGO/LAYOUT (see `strategies`), e.g. short-stack/split")
    p.add_argument("--layout", default=None, help="kernel layout: uber (default), split, multipass")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="strategy parameter, e.g. depth=4 for short-stack, builder=lbvh for warp-bvh (repeatable)")
    p.add_argument("--device", default="best", help="cpu, cuda:0, ... or best (GPU if Warp sees one, else CPU)")
    add_kd_builder_arg(p)


def add_kd_builder_arg(p, what: str = "the kd-tree"):
    p.add_argument("--kd-builder", default=None, metavar="cpu|gpu",
                   help=f"who builds {what}: cpu (numpy), gpu (Warp kernels on the tracer's device, also on "
                        "Warp's CPU device) or auto (the default: gpu on a CUDA device, else cpu)")


def _kd_params(args):
    """KdParams with --kd-builder (an unknown name: one line listing the known ones)."""
    from engine.accel import KdParams
    b = getattr(args, "kd_builder", None)
    return KdParams() if b is None else KdParams(builder=b)


def _strategy(args):
    """-> (algorithm, layout, params) from --strategy/--layout/--param, checked."""
    from engine.errors import PhotonbenchError
    from engine.layouts import get_layout, parse_pair
    from engine.traversal import get_strategy
    algo, layout = parse_pair(args.strategy, args.layout)
    params = {}
    for kv in args.param:
        if "=" not in kv:
            raise PhotonbenchError(f"--param {kv}: expected KEY=VALUE")
        k, v = kv.split("=", 1)
        params[k] = v
    strat = get_strategy(algo, params)
    get_layout(layout)
    if layout not in strat.layouts:
        raise PhotonbenchError(f"{algo} does not run in the {layout} layout (it runs in: {', '.join(strat.layouts)})")
    return algo, layout, params


def _check_out(path: str, suffixes: tuple[str, ...]) -> Path:
    from engine.errors import PhotonbenchError
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise PhotonbenchError(f"--out {path}: expected a {' or '.join(suffixes)} file")
    return p


def _load(args):
    from engine.scene import load_scene
    from engine.tracer import check_resolution
    s = load_scene(args.scene, getattr(args, "width", None), getattr(args, "height", None),
                   tessellation=getattr(args, "tessellation", None))
    check_resolution(s.camera.width, s.camera.height)
    return s


def _print_stages(stages: dict, rays: int | None = None, seconds: float | None = None):
    for k, v in stages.items():
        print(f"  {k:<14s} {v * 1e3:10.2f} ms")
    if rays is not None and seconds:
        print(f"  {'Mrays/s':<14s} {rays / seconds / 1e6:10.2f}   ({rays} rays in {seconds * 1e3:.2f} ms)")


# -- verbs ------------------------------------------------------------------------------
def cmd_scenes(args) -> int:
    from engine import scenes
    for name, status in scenes.available():
        print(f"{name:<20s} {status}")
    return 0


def cmd_trace(args) -> int:
    import numpy as np

    from engine.cache import atomic_save_npz
    from engine.tracer import Tracer
    out = _check_out(args.out, (".npz",))
    t0 = time.perf_counter()
    scene = _load(args)
    stages = {"load scene": time.perf_counter() - t0}
    algo, layout, params = _strategy(args)
    tracer = Tracer(scene, algo, args.device, params, kd_params=_kd_params(args))
    stages.update({k.replace("_s", ""): v for k, v in tracer.timings.items()})
    if layout == "uber":
        res = tracer.trace_primary(stats=args.stats)  # first call compiles
        t0 = time.perf_counter()
        res = tracer.trace_primary(stats=args.stats)
        stages["trace"] = time.perf_counter() - t0
    else:
        res = tracer.trace_primary_layout(layout)
        t0 = time.perf_counter()
        res = tracer.trace_primary_layout(layout)
        stages["trace"] = time.perf_counter() - t0
        if args.stats:  # counters belong to the algorithm: take them from its instrumented walk
            res["counters"] = tracer.trace_primary(stats=True)["counters"]
    atomic_save_npz(out, t=res["t"].astype(np.float32), prim=res["prim"].astype(np.int32),
                    normal=res["normal"].astype(np.float32))
    hits = int((res["prim"] >= 0).sum())
    print(f"{scene.name}: {scene.num_triangles} triangles, {scene.camera.width}x{scene.camera.height}, "
          f"strategy {algo}/{layout} on {tracer.device}; {hits} hits -> {out}")
    _print_stages(stages, res["t"].size, stages["trace"])
    if args.stats:
        c = res["counters"]
        from engine.traversal.common import STAT_NAMES
        print("per-ray counters (mean, then histogram quantiles p50/p90/p99/max):")
        for i, name in enumerate(STAT_NAMES):
            col = c[:, i]
            q = np.percentile(col, [50, 90, 99]).tolist()
            print(f"  {name:<10s} mean {col.mean():8.2f}   p50 {q[0]:6.0f} p90 {q[1]:6.0f} p99 {q[2]:6.0f} max {col.max():6d}")
    return 0


def cmd_render(args) -> int:
    from engine.tracer import Tracer
    from engine.imageio import write_image
    out = _check_out(args.out, (".exr",))
    t0 = time.perf_counter()
    scene = _load(args)
    stages = {"load scene": time.perf_counter() - t0}
    algo, layout, params = _strategy(args)
    kd = _kd_params(args)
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
        what = (f"photon map ({pm.estimator}{f': {est}' if est else ''}): {st['photons_emitted']:,} photons in "
                f"{pm.passes} pass(es), {st['photons_stored']:,} stored, radius {radius:.4g}"
                f"{' (progressive)' if pm.progressive else ''}, {pm.spp} spp")
        rays = st["rays"]
        secs = sum(st.get(f"{k}_s", 0.0) for k in ("emit", "trace", "index", "eye", "gather"))
        stages["frame (sum)"] = secs
        stages["readback"] = st["readback_s"]
        tracer = tracers[0]
    exr, png = write_image(out, img)
    print(f"{scene.name}: {scene.num_triangles} triangles, {scene.camera.width}x{scene.camera.height}, "
          f"{what}, strategy {algo}/{layout} on {', '.join(sorted({tracer.device} | {t.device for t in ([] if args.direct else tracers)}))} -> {exr}, {png}")
    _print_stages(stages, rays, secs)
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


def cmd_strategies(args) -> int:
    from engine.layouts import valid_pairs
    from engine.traversal import STRATEGIES
    print("algorithm/layout pairs (use --strategy ALGO/LAYOUT or --strategy ALGO --layout LAYOUT):")
    for algo, lay in valid_pairs():
        print(f"  {algo}/{lay}")
    print("parameters (--param KEY=VALUE):")
    import dataclasses
    for name, cls in sorted(STRATEGIES.items()):
        fields = [f"{f.name}={f.default}" for f in dataclasses.fields(cls.Params)]
        print(f"  {name:<12s} {', '.join(fields) or '(none)'}")
    return 0


def cmd_kernels(args) -> int:
    from harness.bench.measure import measure_kernels
    algo, layout, params = _strategy(args)
    r = measure_kernels(algo, layout, args.device, ray_type=args.ray_type,
                        kd_params={"builder": args.kd_builder} if args.kd_builder else None)
    print(f"{algo}/{layout} on {r['device_name']} ({args.ray_type} frame):")
    print(f"  {'kernel':<44s} {'regs':>5s} {'local B':>8s} {'occupancy':>9s}")
    for k in r["kernels"]:
        print(f"  {k['kernel']:<44s} {k['registers']:>5} {k['local_bytes']:>8} {k['occupancy']:>9.2f}")
    return 0


# The verbs whose parsers live in their own modules of this package (harness/cli/<verb>.py).
VERBS = ("compare", "equal_time", "estimator_study", "reference", "bench", "report")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="photonbench", description=__doc__.split("\n")[0])
    ap.add_argument("-v", "--verbose", action="store_true", help="more log output")
    sub = ap.add_subparsers(dest="verb", required=True, metavar="VERB")

    p = sub.add_parser("scenes", help="list built-in scenes and the external ones found")
    p.set_defaults(func=cmd_scenes)

    p = sub.add_parser("trace", help="one primary ray per pixel centre -> t, prim, normal (.npz)")
    _add_scene_args(p)
    _add_strategy_args(p)
    p.add_argument("--out", required=True, help="output .npz with t (H,W), prim (H,W), normal (H,W,3)")
    p.add_argument("--stats", action="store_true", help="count per-ray work (nodes, leaves, triangles, ...)")
    p.set_defaults(func=cmd_trace)

    p = sub.add_parser("render", help="photon-mapped render (--estimator direct-vis|nee|final-gather|sppm; or "
                                      "--direct light) to EXR (+ PNG beside it)")
    _add_scene_args(p)
    _add_strategy_args(p)
    p.add_argument("--out", required=True, help="output .exr (a .png is written beside it)")
    p.add_argument("--direct", action="store_true", help="direct light only (point + sampled area lights), no photons")
    p.add_argument("--light-samples", type=int, default=1, help="--direct: area-light samples per hit")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--cluster", metavar="ADDRESS", default=None,
                   help="photon passes on a Ray cluster: local (a Ray instance on this host), auto, "
                        "ray://HOST:PORT or HOST:PORT (see README, 'Running on a Ray cluster')")
    from engine.photon import add_photon_args
    add_photon_args(p)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("strategies", help="list every valid algorithm/layout pair and their parameters")
    p.set_defaults(func=cmd_strategies)

    p = sub.add_parser("kernels", help="registers, local memory and occupancy of a strategy's kernels (GPU)")
    _add_strategy_args(p)
    p.add_argument("--ray-type", default="primary+shadow", choices=["primary", "primary+shadow"])
    p.set_defaults(func=cmd_kernels)

    for verb in VERBS:   # one module per verb, each registering its parser
        importlib.import_module(f"harness.cli.{verb}").add_parser(sub)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(name)s: %(message)s", stream=sys.stderr)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError, RuntimeError, MemoryError) as e:
        if os.environ.get("PHOTONBENCH_DEBUG"):
            raise
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
