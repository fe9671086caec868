"""`photonbench trace`: one primary ray per pixel centre -> t, prim, normal (.npz), with the stage
times and, with --stats, the per-ray work counters."""
from __future__ import annotations

import time

from harness.cli.args import (add_scene_args, add_strategy_args, check_out, kd_params, load_scene_arg,
                              parse_strategy, print_stages)


def add_parser(sub):
    p = sub.add_parser("trace", help="one primary ray per pixel centre -> t, prim, normal (.npz)")
    add_scene_args(p)
    add_strategy_args(p)
    p.add_argument("--out", required=True, help="output .npz with t (H,W), prim (H,W), normal (H,W,3)")
    p.add_argument("--stats", action="store_true", help="count per-ray work (nodes, leaves, triangles, ...)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    import numpy as np

    from engine.cache import atomic_save_npz
    from engine.tracer import Tracer
    out = check_out(args.out, (".npz",))
    t0 = time.perf_counter()
    scene = load_scene_arg(args)
    stages = {"load scene": time.perf_counter() - t0}
    algo, layout, params = parse_strategy(args)
    tracer = Tracer(scene, algo, args.device, params, kd_params=kd_params(args))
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
    print_stages(stages, res["t"].size, stages["trace"])
    if args.stats:
        c = res["counters"]
        from engine.traversal.common import STAT_NAMES
        print("per-ray counters (mean, then histogram quantiles p50/p90/p99/max):")
        for i, name in enumerate(STAT_NAMES):
            col = c[:, i]
            q = np.percentile(col, [50, 90, 99]).tolist()
            print(f"  {name:<10s} mean {col.mean():8.2f}   p50 {q[0]:6.0f} p90 {q[1]:6.0f} p99 {q[2]:6.0f} max {col.max():6d}")
    return 0
