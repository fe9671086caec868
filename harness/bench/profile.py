"""Traversal kernels for Nsight Compute: trace a scene's frame rays with the given strategies.

    ncu --profile-from-start off --launch-count 1 --section ... \
        python -m harness.bench.profile conference short-stack --ray-types closest

Each STRATEGY[/LAYOUT][:key=value,...] traces the traversal-only rays (harness.bench.frames's
`closest` camera rays, then the `any` shadow rays) once to count its mismatches against
local-stack/uber, then `--launches` times. Only those timed launches run inside the CUDA
profiler range (cuProfilerStart / cuProfilerStop), so `--profile-from-start off` profiles the
strategy's own warm kernel, never the reference walks that make the rays. It prints one line
per strategy and ray type (CUDA events, median of the launches, and the mismatches).
`--offline-arch 90` instead compiles each strategy's trace kernels ahead of time for that
architecture and prints their registers, local and static shared memory
(engine.kernel_info.offline_attributes: no GPU needed, nothing traced).
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import statistics
import sys


@contextlib.contextmanager
def profiler_range(device: str):
    """The CUDA profiler's collection range (a no-op on the CPU)."""
    if not str(device).startswith("cuda"):
        yield
        return
    cu = ctypes.CDLL("libcuda.so.1")
    cu.cuProfilerStart()
    try:
        yield
    finally:
        cu.cuProfilerStop()


def parse_spec(spec: str) -> tuple[str, str, dict, dict, dict]:
    """ALGO[/LAYOUT][:key=value,...]; keys `layout.K` and `kd.K` go to the layout and the
    kd-tree build -> (algo, layout, strategy params, layout params, kd params). Values are
    numbers, true / false, or strings (e.g. `speculative=true,layout.work_fetch=dynamic`)."""
    name, _, params = spec.partition(":")
    algo, _, layout = name.partition("/")
    out = {"": {}, "layout": {}, "kd": {}}
    for item in filter(None, params.split(",")):
        k, _, v = item.partition("=")
        group, _, k = k.rpartition(".")
        try:
            val = {"true": True, "false": False}[v.lower()] if v.lower() in ("true", "false") else (
                float(v) if "." in v else int(v))
        except ValueError:
            val = v
        out[group][k] = val
    return algo, layout or "uber", out[""], out["layout"], out["kd"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.bench.profile", description=__doc__.split("\n")[0])
    ap.add_argument("scene")
    ap.add_argument("strategies", nargs="+", help="ALGO[/LAYOUT][:key=value,...]")
    ap.add_argument("--width", type=int, default=1024)
    ap.add_argument("--height", type=int, default=1024)
    ap.add_argument("--device", default="best")
    ap.add_argument("--launches", type=int, default=5)
    ap.add_argument("--ray-types", default="closest,any")
    ap.add_argument("--ray-order", default="tiles", choices=("rows", "tiles"))
    ap.add_argument("--offline-arch", type=int, default=0, metavar="SM",
                    help="print the trace kernels' registers and local memory from a compile for sm_SM")
    args = ap.parse_args(argv)
    if args.offline_arch:
        return offline(args)

    from engine.layouts import get_layout
    from engine.timing import StageTimer
    from engine.tracer import resolve_device
    from harness.bench.frames import cache_key, cached_tracer, compare_any, compare_hits, device_rays, frame_rays
    device = resolve_device(args.device)
    key = (args.scene, args.width, args.height)
    for spec in args.strategies:
        algo, layout, params, lp, kd = parse_spec(spec)
        kd = cache_key(kd)
        rays = frame_rays(key, device, kd, args.ray_order)
        tr = cached_tracer(key, algo, cache_key(params), device, kd)
        lay = get_layout(layout, lp)
        for kind in args.ray_types.split(","):
            o, d, tm = device_rays(rays["rays"][kind], device)
            t, p = lay.trace(tr, o, d, tm, kind, StageTimer(device, enabled=False))
            t_ref, p_ref = rays["ref"][kind]
            cmp = compare_hits(t.numpy(), p.numpy(), t_ref, p_ref) if kind == "closest" else compare_any(p.numpy(), p_ref)
            times = []
            with profiler_range(device):
                for _ in range(args.launches):
                    timer = StageTimer(device)
                    lay.trace(tr, o, d, tm, kind, timer)
                    times.append(sum(timer.ms().values()))
            med = statistics.median(times)
            print(f"{spec:40s} {kind:8s} {len(tm):9d} rays  {med:8.3f} ms  {len(tm) / med / 1e3:9.1f} Mrays/s  "
                  f"{cmp['mismatches']} mismatches vs local-stack/uber", flush=True)
    return 0


def offline(args) -> int:
    """--offline-arch: registers, local and static shared bytes of each strategy's trace kernels, compiled for
    sm_<arch> on the CPU device (the scene only has to build a tracer)."""
    from engine.kernel_info import offline_attributes
    from engine.layouts import get_layout
    from harness.bench.frames import cache_key, cached_tracer
    key = (args.scene, args.width, args.height)
    for spec in args.strategies:
        algo, layout, params, lp, kd = parse_spec(spec)
        tr = cached_tracer(key, algo, cache_key(params), "cpu", cache_key(kd))
        lay = get_layout(layout, lp)
        for kind in args.ray_types.split(","):
            for k in lay.trace_kernels(tr, kind):
                a = offline_attributes(k, args.offline_arch)
                print(f"{spec:40s} {kind:8s} {a['kernel'][:40]:40s} sm_{args.offline_arch} {a['registers']:4d} registers "
                      f"{a['local_bytes']:5d} B local {a['shared_bytes']:6d} B shared", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
