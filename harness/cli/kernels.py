"""`photonbench kernels`: registers, local memory and occupancy of a strategy's kernels (GPU)."""
from __future__ import annotations

from harness.cli.args import add_strategy_args, parse_strategy


def add_parser(sub):
    p = sub.add_parser("kernels", help="registers, local memory and occupancy of a strategy's kernels (GPU)")
    add_strategy_args(p)
    p.add_argument("--ray-type", default="primary+shadow", choices=["primary", "primary+shadow"])
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from harness.bench.kernels import measure_kernels
    algo, layout, params = parse_strategy(args)
    r = measure_kernels(algo, layout, args.device, ray_type=args.ray_type,
                        kd_params={"builder": args.kd_builder} if args.kd_builder else None)
    print(f"{algo}/{layout} on {r['device_name']} ({args.ray_type} frame):")
    print(f"  {'kernel':<44s} {'regs':>5s} {'local B':>8s} {'occupancy':>9s}")
    for k in r["kernels"]:
        print(f"  {k['kernel']:<44s} {k['registers']:>5} {k['local_bytes']:>8} {k['occupancy']:>9.2f}")
    return 0
